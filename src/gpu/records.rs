//! The records of the wgpu backend's buffers, each the twin of the WGSL struct of the same name in
//! `shaders/common.wgsl` (see [`crate::record`]). The records the CPU backend shares
//! (`EnvParams`, `EpisodeMetrics`, `SlotTrace`, `TrajectoryRow`, `EnvState`) are in `crate::env`,
//! `Scenario` in `crate::scenario`.

use crate::env::{EpisodeMetrics, ACT_DIM, OBS_DIM};
use crate::scenario::MAX_GNS;
use bytemuck::{Pod, Zeroable};

crate::wgsl_record! {
    /// The per-dispatch control uniform.
    #[derive(Clone, Copy, Debug, Pod, Zeroable)]
    pub struct Control {
        pub n_envs: u32,
        /// Invocations per row of the 2-D dispatch grid (groups_x · WG_SIZE).
        pub row: u32,
        /// Step kernel: write the per-env `SlotTrace`. Fused kernel: write env 0's trajectory.
        pub trace: u32,
        /// Fused kernel: 0 = heuristic, 1 = random (informational: each fused pipeline fixes its
        /// policy with the POLICY override constant).
        pub policy: u32,
        /// Capacity (rows) of the fused trajectory buffer.
        pub trace_cap: u32,
        /// Fused kernel: slots each invocation runs, state held in registers in between.
        pub inner: u32,
        pub _pad0: u32,
        pub _pad1: u32,
    }
}

crate::wgsl_record! {
    /// One row of the layout table: K, the tour, and the heuristic's exit point from the disc of
    /// every tour position (computed on the host, so that both backends use the same bits).
    #[derive(Clone, Copy, Debug, Pod, Zeroable)]
    pub struct LayoutRow {
        pub k: u32,
        pub tour: [[f32; 2]; MAX_GNS],
        pub exit: [[f32; 2]; MAX_GNS],
    }
}

crate::wgsl_record! {
    /// One env's step input.
    #[derive(Clone, Copy, Debug, Pod, Zeroable, Default)]
    pub struct StepIn {
        pub option: u32,
        /// (v_M, az_M, p_t, v_A, az_A).
        pub action: [f32; ACT_DIM],
    }
}

crate::wgsl_record! {
    /// One env's step output (after any auto-reset: `obs`, `prev_option` and `returning`
    /// describe the next decision).
    #[derive(Clone, Copy, Debug, Pod, Zeroable, Default)]
    pub struct StepOut {
        pub obs: [f32; OBS_DIM],
        pub reward: f32,
        pub reward_option: f32,
        pub rate: f32,
        pub done: u32,
        pub valid: u32,
        /// The option executed.
        pub option: u32,
        pub prev_option: u32,
        pub returning: u32,
    }
}

crate::wgsl_record! {
    /// What the step kernel writes for an env whose episode ended in the slot.
    #[derive(Clone, Copy, Debug, Pod, Zeroable, Default)]
    pub struct TermRecord {
        pub obs: [f32; OBS_DIM],
        pub episode: EpisodeMetrics,
    }
}

crate::wgsl_record! {
    /// What the fused kernel accumulates per env besides the finished-episode count (a buffer of
    /// its own, so that the rollout's progress checks download 4 B/env).
    #[derive(Clone, Copy, Debug, Pod, Zeroable, Default)]
    pub struct Accumulator {
        /// Metrics of the first finished episode.
        pub first: EpisodeMetrics,
        /// Throughput summed over the finished episodes [bit/Hz].
        pub throughput_sum: f32,
    }
}
