//! The wgpu backend: the slot kernel of `src/env/slot.rs` as WGSL compute shaders
//! (`shaders/*.wgsl`), with the batch state resident on the GPU.
//!
//! * **Layout.** One invocation per environment (workgroups of 64 on a 2-D grid, so more than
//!   65535 · 64 environments fit). The state is struct-of-arrays in one storage buffer (field f of
//!   env i at word f·n + i, so neighbouring invocations touch neighbouring words); per-env
//!   parameters, the layout table, step inputs and outputs are arrays of [`records`] in further
//!   storage buffers ([`buffers`]), read and written whole on both sides. The explicit b-bit IRS gain sums its 8 × 16 phasors inside the env's own
//!   invocation, in the CPU's order: deterministic, no atomics, no cross-lane reduction (see
//!   docs/PERFORMANCE.md for the measurement and why this is the layout for N ≳ 3e5).
//! * **[`StepBackend::step`](crate::env::StepBackend::step)** uploads options/actions, runs one dispatch and reads back the
//!   outputs (observations, rewards, done, valid, rate, option, terminal observations and episode
//!   metrics, and on request the per-env [`SlotTrace`](crate::env::SlotTrace)). Auto-reset happens on the GPU.
//! * **[`GpuBackend::step_many`]** runs k slots with the built-in heuristic or random policy
//!   evaluated on the GPU (`shaders/policy.wgsl`): one submission of ⌈k / 16⌉ dispatches, each
//!   invocation running 16 slots of its env with the state in registers, no host round trip per
//!   slot; first-episode metrics, finished-episode counts and summed throughput are
//!   accumulated on the GPU and read back once ([`GpuBackend::read_accumulators`]). Env 0's
//!   first-episode trajectory can be recorded too ([`GpuBackend::read_trajectory`]).
//!
//! Files: `adapter` (instance, adapter, device), `backend` ([`GpuBackend`] and its step
//! contract), `fused` (the fused rollouts), `learned` (a trained policy in the fused
//! rollout, [`LearnedPolicy`]), [`buffers`] with [`records`] and `pack` (the buffers, their
//! records and the conversions to the host's types), [`shader`] (the WGSL program),
//! [`irs_layouts`] (a measurement). The GPU bench is in `src/bench/gpu.rs`.

mod adapter;
mod backend;
pub mod buffers;
mod fused;
pub mod irs_layouts;
mod learned;
mod pack;
pub mod records;
pub mod shader;

pub use adapter::{pick_adapter, AdapterChoice};
pub use backend::GpuBackend;
pub use buffers::check_fits;
pub use fused::{EnvAccumulator, FusedTiming, FUSED_INNER, ROLLOUT_CHUNK};
pub use learned::{LearnedCfg, LearnedNets, LearnedPolicy, Probe};
pub use shader::shader_source;

/// Invocations per workgroup (`@workgroup_size` in kernels.wgsl).
pub const WG_SIZE: u32 = 64;

#[cfg(test)]
mod tests {
    use super::*;
    use wgpu::naga;

    pub(super) fn module(src: &str) -> naga::Module {
        let m = naga::front::wgsl::parse_str(src)
            .unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&m)
        .unwrap_or_else(|e| panic!("{e:?}"));
        m
    }

    pub(super) fn struct_span(m: &naga::Module, name: &str) -> u32 {
        m.types
            .iter()
            .find_map(|(_, t)| match (&t.name, &t.inner) {
                (Some(n), naga::TypeInner::Struct { span, .. }) if n == name => Some(*span),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no struct {name}"))
    }

    /// The shaders parse and validate without any adapter (naga, as wgpu does); the records'
    /// layouts are compared in tests/wgsl_records.rs.
    #[test]
    fn shaders_validate() {
        let m = module(&shader_source());
        for entry in ["step_kernel", "fused_kernel"] {
            assert!(m.entry_points.iter().any(|e| e.name == entry), "{entry}");
        }
        module(irs_layouts::SOURCE);
    }
}
