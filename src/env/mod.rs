//! The batched environment: struct-of-arrays state for N environments and one `step` contract
//! ([`StepBackend`]) with a CPU backend ([`cpu::CpuBackend`]) and a wgpu backend behind it.
//!
//! Contract of one `step` (MODEL.md §3–5), for every environment i at once:
//! * in: `options[i]` ∈ {CHARGE, COMM, TERM} and `actions[i]` = (v_M, az_M, p_t, v_A, az_A) in
//!   physical units (use [`actions_from_unit`] for actor outputs in [−1, 1]);
//! * out: the observation of the next decision, the shared reward r, the option reward r_ω,
//!   done, valid, the rate, the executed option, and on `done` the terminal observation and the
//!   finished episode's metrics — the environment has already been reset (auto-reset), so
//!   `obs[i]` is the first observation of the next episode; with it the rest of what the next
//!   decision needs (`prev_option`, `returning`), so that no policy has to read the state.
//!
//! Non-finite action components are replaced by 0 before they touch the state, and counted.

pub mod cpu;
pub mod dist;
pub mod episode;
pub mod lanes;
pub mod runner;
pub mod slot;
pub mod state;

use crate::config::Config;
use crate::scenario::{Layout, Scenario, MAX_GNS};
use bytemuck::{Pod, Zeroable};

pub use state::{flags, BatchState, BatchView, EnvState, STATE_BYTES_PER_ENV, STATE_WORDS};

pub const CHARGE: u32 = 0;
pub const COMM: u32 = 1;
pub const TERM: u32 = 2;
pub const OBS_DIM: usize = 12;
pub const ACT_DIM: usize = 5;

crate::wgsl_record! {
    /// Per-environment scenario parameters (sweeps and scenario distributions give every
    /// environment its own).
    #[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, serde::Serialize, serde::Deserialize)]
    pub struct EnvParams {
        pub e_mmax: f32,
        pub e_amax: f32,
        /// Index into the layout table.
        pub layout_id: u32,
        pub _pad: u32,
    }
}

/// Ground-node tours, one fixed-size row of [`MAX_GNS`] points per layout.
#[derive(Clone, Debug, PartialEq)]
pub struct LayoutTable {
    /// Row `id`: layout id's tour, padded with zeros to [`MAX_GNS`] points.
    pub tours: Vec<[[f32; 2]; MAX_GNS]>,
    pub k: Vec<u32>,
}

impl LayoutTable {
    pub fn new(layouts: &[Layout]) -> LayoutTable {
        let mut tours = vec![[[0.0; 2]; MAX_GNS]; layouts.len()];
        let mut k = Vec::with_capacity(layouts.len());
        for (row, l) in tours.iter_mut().zip(layouts) {
            assert!(!l.tour.is_empty() && l.tour.len() <= MAX_GNS);
            row[..l.tour.len()].copy_from_slice(&l.tour);
            k.push(l.tour.len() as u32);
        }
        LayoutTable { tours, k }
    }

    /// The tour of layout `id`.
    #[inline(always)]
    pub fn tour(&self, id: u32) -> &[[f32; 2]] {
        let i = id as usize;
        &self.tours[i][..self.k[i] as usize]
    }

    /// The GN linked at slot n: `tour[(n / N_u) mod K]`.
    #[inline(always)]
    pub fn linked(&self, sc: &Scenario, id: u32, n: u32) -> [f32; 2] {
        let i = id as usize;
        let k = self.k[i];
        self.tours[i][((n / sc.n_u) % k) as usize]
    }

    pub fn len(&self) -> usize {
        self.k.len()
    }

    pub fn is_empty(&self) -> bool {
        self.k.is_empty()
    }

    /// Replaces row `id` with `layout`'s tour.
    pub fn set_row(&mut self, id: u32, layout: &Layout) {
        let (i, t) = (id as usize, &layout.tour);
        assert!(!t.is_empty() && t.len() <= MAX_GNS);
        self.tours[i] = [[0.0; 2]; MAX_GNS];
        self.tours[i][..t.len()].copy_from_slice(t);
        self.k[i] = t.len() as u32;
    }
}

/// Everything that defines a batch: shared constants, layouts and per-env parameters.
#[derive(Clone, Debug)]
pub struct BatchSpec {
    pub scenario: Scenario,
    pub layouts: LayoutTable,
    pub params: Vec<EnvParams>,
    /// Seed of the per-environment random streams of policies run on this batch.
    pub seed: u64,
}

impl BatchSpec {
    /// The batch a config describes: N copies of its scenario, or with `env_dist.enabled` one
    /// draw of the distribution per environment (env i from its own stream under `seed`).
    pub fn of_config(cfg: &Config, n: usize, seed: u64) -> BatchSpec {
        match dist::ScenarioDist::of(cfg) {
            Some(d) => d.spec(cfg, n, seed).0,
            None => BatchSpec::uniform(cfg, n, seed),
        }
    }

    /// Refuses env `i`'s new params unless they point at its own layout row, row i: a
    /// distribution's batch ([`dist::ScenarioDist::spec`]) has one row per environment.
    pub fn check_own_row(&self, i: usize, p: &EnvParams) -> anyhow::Result<()> {
        anyhow::ensure!(
            i < self.num_envs() && p.layout_id as usize == i && i < self.layouts.len(),
            "env {i}: a scenario can only be set on a batch with one layout row per environment \
             (env i on row i), not on row {} of {} layouts for {} envs",
            p.layout_id,
            self.layouts.len(),
            self.num_envs()
        );
        Ok(())
    }

    /// N copies of one config's scenario.
    pub fn uniform(cfg: &Config, n: usize, seed: u64) -> BatchSpec {
        let p = EnvParams {
            e_mmax: cfg.scenario.e_mmax as f32,
            e_amax: cfg.scenario.e_amax as f32,
            layout_id: 0,
            _pad: 0,
        };
        BatchSpec {
            scenario: Scenario::from_config(cfg),
            layouts: LayoutTable::new(&[Layout::from_config(cfg)]),
            params: vec![p; n],
            seed,
        }
    }

    pub fn num_envs(&self) -> usize {
        self.params.len()
    }
}

crate::wgsl_record! {
    /// Metrics of one finished episode (MODEL.md §5); the GPU writes the same struct.
    #[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Default)]
    pub struct EpisodeMetrics {
        pub n_tau: u32,
        pub charges: u32,
        pub crashed: u32,
        pub cross_border: u32,
        pub invalid: u32,
        pub nonfinite: u32,
        pub e_m: f32,
        pub e_a: f32,
        pub throughput: f32,
        pub e_mmax: f32,
        pub e_amax: f32,
        /// 1: the return guard ended the episode (MODEL.md §3.5; every P1 episode).
        pub guarded: u32,
    }
}

impl EpisodeMetrics {
    pub fn e_m_pct(&self) -> f64 {
        100.0 * self.e_m as f64 / self.e_mmax as f64
    }
    pub fn e_a_pct(&self) -> f64 {
        100.0 * self.e_a as f64 / self.e_amax as f64
    }
    /// throughput / (E_Mmax + E_Amax) [bit/Hz/J].
    pub fn energy_efficiency(&self) -> f64 {
        self.throughput as f64 / (self.e_mmax as f64 + self.e_amax as f64)
    }
}

/// A lower bound on the host memory that a batch of `n` environments takes: its parameters,
/// state, one step's input and output (with the trace, if asked for) and one observation.
pub fn batch_bytes(n: usize, trace: bool) -> u128 {
    use std::mem::size_of;
    let input = size_of::<u32>() + size_of::<[f32; ACT_DIM]>();
    let output = 2 * size_of::<[f32; OBS_DIM]>()
        + 7 * size_of::<u32>()
        + size_of::<bool>()
        + size_of::<EpisodeMetrics>()
        + if trace { size_of::<SlotTrace>() } else { 0 };
    let per_env =
        size_of::<EnvParams>() + STATE_BYTES_PER_ENV + input + output + size_of::<[f32; OBS_DIM]>();
    n as u128 * per_env as u128
}

/// This machine's available host memory in bytes (`MemAvailable` of /proc/meminfo), where the
/// system says; what a request that would not fit is refused against, before it is allocated.
pub fn available_memory() -> Option<u128> {
    let t = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = t.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u128 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Host inputs of one step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepInput {
    pub options: Vec<u32>,
    pub actions: Vec<[f32; ACT_DIM]>,
}

impl StepInput {
    pub fn new(n: usize) -> StepInput {
        StepInput {
            options: vec![COMM; n],
            actions: vec![[0.0; ACT_DIM]; n],
        }
    }
}

/// Outputs of one step (see the module docs). `terminal_obs` and `episode` are meaningful only
/// where `done[i] == 1`; `trace` (actions as applied, end-of-slot positions and energies) is
/// filled only when enabled, for trajectory files. `obs`, `prev_option` and `returning` describe
/// the next decision (after any auto-reset).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepOutput {
    pub obs: Vec<[f32; OBS_DIM]>,
    /// The option the next decision follows (COMM at the start of an episode).
    pub prev_option: Vec<u32>,
    /// The environment is returning: its next slots execute TERM whatever is asked.
    pub returning: Vec<bool>,
    pub reward: Vec<f32>,
    pub reward_option: Vec<f32>,
    pub done: Vec<u32>,
    pub valid: Vec<u32>,
    pub rate: Vec<f32>,
    pub option: Vec<u32>,
    pub terminal_obs: Vec<[f32; OBS_DIM]>,
    pub episode: Vec<EpisodeMetrics>,
    pub trace: Option<Vec<SlotTrace>>,
}

crate::wgsl_record! {
    /// What happened in one slot of one environment, for trajectory files and replay tests.
    #[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Default)]
    pub struct SlotTrace {
        /// (v_M, az_M, p_t, v_A, az_A) as applied: clipped COMM actions, or the fixed
        /// CHARGE/TERM policy's speeds and headings (p_t = 0).
        pub applied: [f32; ACT_DIM],
        /// x_M, y_M, x_A, y_A, E_M, E_A at the end of the slot (before any auto-reset).
        pub end: [f32; 6],
    }
}

impl StepOutput {
    pub fn new(n: usize, trace: bool) -> StepOutput {
        StepOutput {
            obs: vec![[0.0; OBS_DIM]; n],
            prev_option: vec![COMM; n],
            returning: vec![false; n],
            reward: vec![0.0; n],
            reward_option: vec![0.0; n],
            done: vec![0; n],
            valid: vec![0; n],
            rate: vec![0.0; n],
            option: vec![0; n],
            terminal_obs: vec![[0.0; OBS_DIM]; n],
            episode: vec![EpisodeMetrics::default(); n],
            trace: trace.then(|| vec![SlotTrace::default(); n]),
        }
    }

    pub fn len(&self) -> usize {
        self.obs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    pub fn view(&mut self) -> OutputView<'_> {
        OutputView {
            obs: &mut self.obs,
            prev_option: &mut self.prev_option,
            returning: &mut self.returning,
            reward: &mut self.reward,
            reward_option: &mut self.reward_option,
            done: &mut self.done,
            valid: &mut self.valid,
            rate: &mut self.rate,
            option: &mut self.option,
            terminal_obs: &mut self.terminal_obs,
            episode: &mut self.episode,
            trace: self.trace.as_deref_mut(),
        }
    }

    /// Indices of the environments that finished an episode in this step.
    pub fn finished(&self) -> impl Iterator<Item = usize> + '_ {
        self.done
            .iter()
            .enumerate()
            .filter(|(_, d)| **d != 0)
            .map(|(i, _)| i)
    }
}

/// Mutable borrowed chunk of a [`StepOutput`].
pub struct OutputView<'a> {
    pub obs: &'a mut [[f32; OBS_DIM]],
    pub prev_option: &'a mut [u32],
    pub returning: &'a mut [bool],
    pub reward: &'a mut [f32],
    pub reward_option: &'a mut [f32],
    pub done: &'a mut [u32],
    pub valid: &'a mut [u32],
    pub rate: &'a mut [f32],
    pub option: &'a mut [u32],
    pub terminal_obs: &'a mut [[f32; OBS_DIM]],
    pub episode: &'a mut [EpisodeMetrics],
    pub trace: Option<&'a mut [SlotTrace]>,
}

impl<'a> OutputView<'a> {
    pub fn split_at(self, mid: usize) -> (OutputView<'a>, OutputView<'a>) {
        let (obs0, obs1) = self.obs.split_at_mut(mid);
        let (p0, p1) = self.prev_option.split_at_mut(mid);
        let (ret0, ret1) = self.returning.split_at_mut(mid);
        let (r0, r1) = self.reward.split_at_mut(mid);
        let (ro0, ro1) = self.reward_option.split_at_mut(mid);
        let (d0, d1) = self.done.split_at_mut(mid);
        let (v0, v1) = self.valid.split_at_mut(mid);
        let (ra0, ra1) = self.rate.split_at_mut(mid);
        let (o0, o1) = self.option.split_at_mut(mid);
        let (t0, t1) = self.terminal_obs.split_at_mut(mid);
        let (e0, e1) = self.episode.split_at_mut(mid);
        let (tr0, tr1) = match self.trace {
            Some(t) => {
                let (a, b) = t.split_at_mut(mid);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        (
            OutputView {
                obs: obs0,
                prev_option: p0,
                returning: ret0,
                reward: r0,
                reward_option: ro0,
                done: d0,
                valid: v0,
                rate: ra0,
                option: o0,
                terminal_obs: t0,
                episode: e0,
                trace: tr0,
            },
            OutputView {
                obs: obs1,
                prev_option: p1,
                returning: ret1,
                reward: r1,
                reward_option: ro1,
                done: d1,
                valid: v1,
                rate: ra1,
                option: o1,
                terminal_obs: t1,
                episode: e1,
                trace: tr1,
            },
        )
    }
}

/// Maps actor outputs u ∈ [−1, 1] to physical actions (MODEL.md §4).
#[inline(always)]
pub fn actions_from_unit(sc: &Scenario, u: [f32; ACT_DIM]) -> [f32; ACT_DIM] {
    let pi = std::f32::consts::PI;
    [
        (u[0] + 1.0) * 0.5 * sc.v_max,
        pi * u[1],
        (u[2] + 1.0) * 0.5 * sc.p_tmax,
        (u[3] + 1.0) * 0.5 * sc.v_max,
        pi * u[4],
    ]
}

/// Both backends refuse a step whose inputs or outputs are not sized for their N environments.
pub fn check_state_size(n: usize, state: &BatchState) -> anyhow::Result<()> {
    anyhow::ensure!(
        state.holds(n),
        "a saved state of {} environments does not fit a batch of {n}",
        state.len()
    );
    Ok(())
}

/// Refuses step buffers whose sizes differ from the batch's.
pub fn check_step_sizes(n: usize, input: &StepInput, out: &StepOutput) -> anyhow::Result<()> {
    anyhow::ensure!(
        input.options.len() == n && input.actions.len() == n,
        "step input has {} options and {} actions for {n} environments",
        input.options.len(),
        input.actions.len()
    );
    anyhow::ensure!(
        out.len() == n,
        "step output sized for {} environments, not {n}",
        out.len()
    );
    Ok(())
}

/// The step contract shared by the CPU and GPU backends.
pub trait StepBackend {
    fn spec(&self) -> &BatchSpec;
    fn num_envs(&self) -> usize {
        self.spec().num_envs()
    }
    /// Puts every environment at the start of an episode.
    fn reset(&mut self);
    /// Current observations (for the first decision after `reset`; a download on the GPU).
    fn observe(&mut self) -> anyhow::Result<Vec<[f32; OBS_DIM]>>;
    /// One slot for every environment.
    fn step(&mut self, input: &StepInput, out: &mut StepOutput) -> anyhow::Result<()>;
    /// A copy of the full state (a download for the GPU backend).
    fn state(&mut self) -> anyhow::Result<BatchState>;
    /// Replaces the state of every environment (a resumed training run continues from the
    /// saved state). Refused when the sizes differ from the batch's.
    fn restore(&mut self, state: &BatchState) -> anyhow::Result<()>;
    /// Gives env `i` new scenario parameters and writes `layout`'s tour into its layout row
    /// (`params.layout_id`, which no other env may share); its state is left as it is.
    fn set_scenario(&mut self, i: usize, params: EnvParams, layout: &Layout) -> anyhow::Result<()>;
    /// Puts env `i` alone at the start of an episode under its current params and returns its
    /// first observation (a distribution's redraw after the auto-reset).
    fn reset_env(&mut self, i: usize) -> anyhow::Result<[f32; OBS_DIM]>;
    /// The state for reading between steps, with the spec (a policy that plans on the state
    /// needs both while the view borrows the backend): borrowed where the state already is host
    /// memory (CPU), otherwise a downloaded copy.
    fn state_view(&mut self) -> anyhow::Result<(&BatchSpec, std::borrow::Cow<'_, BatchState>)> {
        let state = self.state()?;
        Ok((self.spec(), std::borrow::Cow::Owned(state)))
    }
    /// Human-readable name (`"cpu"`, `"gpu: <adapter>"`).
    fn name(&self) -> String;
}
