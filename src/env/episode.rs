//! What a first-episode rollout yields: env 0's slot rows, the episodes, and the bound on an
//! episode's slots. Here, below both, so the host runner ([`super::runner`]) and the GPU's fused
//! rollout share them.

use super::{BatchSpec, EpisodeMetrics, SlotTrace, StepOutput};
use anyhow::{bail, Result};
use bytemuck::{Pod, Zeroable};

crate::wgsl_record! {
    /// One slot of env 0, as written to `trajectory.csv` (the GPU's fused rollout writes the same
    /// record).
    #[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
    pub struct TrajectoryRow {
        pub slot: u32,
        pub option: u32,
        pub trace: SlotTrace,
        /// The linked GN.
        pub gn: [f32; 2],
        pub rate: f32,
        /// 1 where the slot was a valid COMM slot.
        pub valid: u32,
        pub reward: f32,
        pub reward_option: f32,
    }
}

impl TrajectoryRow {
    /// Env `i`'s row for the slot `slot` that `out` (a traced step) just executed.
    pub fn of(spec: &BatchSpec, i: usize, slot: u32, out: &StepOutput) -> TrajectoryRow {
        TrajectoryRow {
            slot,
            option: out.option[i],
            trace: out.trace.as_ref().expect("step traced")[i],
            gn: spec
                .layouts
                .linked(&spec.scenario, spec.params[i].layout_id, slot),
            rate: out.rate[i],
            valid: out.valid[i],
            reward: out.reward[i],
            reward_option: out.reward_option[i],
        }
    }
}

/// What running every environment to the end of its first episode yields
/// (`runner::FirstEpisodes`, `GpuBackend::run_first_episodes`).
pub struct RolloutResult {
    /// Env 0's slots, in order (if requested).
    pub trajectory: Vec<TrajectoryRow>,
    /// The first finished episode of every environment.
    pub episodes: Vec<EpisodeMetrics>,
}

/// Upper bound on an episode's length: the MUAV pays at least δ·min P(v) every flying slot.
pub fn max_episode_slots(spec: &BatchSpec) -> u64 {
    let e_max = spec
        .params
        .iter()
        .map(|p| p.e_mmax.max(p.e_amax))
        .fold(0.0f32, f32::max);
    max_episode_slots_at(&spec.scenario, e_max)
}

/// [`max_episode_slots`] of a batch whose largest battery is `e_max` (J).
pub fn max_episode_slots_at(sc: &crate::scenario::Scenario, e_max: f32) -> u64 {
    let p_min = crate::physics::propulsion_power(sc, sc.v_eco);
    let area = ((sc.x_max - sc.x_min).powi(2) + (sc.y_max - sc.y_min).powi(2)).sqrt();
    (e_max / (sc.dt * p_min)) as u64 + (area / sc.step_mee) as u64 + 16
}

/// Refuses a rollout that has run `slots` slots with `left` environments still in their first
/// episode, once that is more than [`max_episode_slots`] allows.
pub fn ensure_finished_within(slots: u64, left: usize, limit: u64) -> Result<()> {
    if left > 0 && slots > limit {
        bail!("{left} environments did not finish within {limit} slots");
    }
    Ok(())
}
