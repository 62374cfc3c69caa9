//! What a first-episode rollout yields: env 0's slot rows, the episodes, and the bound on an
//! episode's slots. Here, below both, so the host rollout and the GPU's fused one share them.

use super::{BatchSpec, EpisodeMetrics, SlotTrace, StepOutput};

/// One slot of env 0, as written to `trajectory.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryRow {
    pub slot: u32,
    pub option: u32,
    pub trace: SlotTrace,
    pub gn: [f32; 2],
    pub rate: f32,
    pub valid: bool,
    pub reward: f32,
    pub reward_option: f32,
}

impl TrajectoryRow {
    /// Env 0's row for the slot `slot` that `out` (a traced step) just executed.
    pub fn env0(spec: &BatchSpec, slot: u32, out: &StepOutput) -> TrajectoryRow {
        TrajectoryRow {
            slot,
            option: out.option[0],
            trace: out.trace.as_ref().expect("step traced")[0],
            gn: spec
                .layouts
                .linked(&spec.scenario, spec.params[0].layout, slot),
            rate: out.rate[0],
            valid: out.valid[0] != 0,
            reward: out.reward[0],
            reward_option: out.reward_option[0],
        }
    }
}

/// What running every environment to the end of its first episode yields
/// (`rollout::run_first_episodes`, `GpuBackend::run_first_episodes`).
pub struct RolloutResult {
    /// Env 0's slots, in order (if requested).
    pub trajectory: Vec<TrajectoryRow>,
    /// The first finished episode of every environment.
    pub episodes: Vec<EpisodeMetrics>,
}

/// Upper bound on an episode's length: the MUAV pays at least δ·min P(v) every flying slot.
pub fn max_episode_slots(spec: &BatchSpec) -> u64 {
    let sc = &spec.scenario;
    let e_max = spec
        .params
        .iter()
        .map(|p| p.e_mmax.max(p.e_amax))
        .fold(0.0f32, f32::max);
    let p_min = crate::physics::propulsion_power(sc, sc.v_eco);
    let area = ((sc.x_max - sc.x_min).powi(2) + (sc.y_max - sc.y_min).powi(2)).sqrt();
    (e_max / (sc.dt * p_min)) as u64 + (area / sc.step_mee) as u64 + 16
}
