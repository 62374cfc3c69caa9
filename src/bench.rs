//! `airis bench`: env-steps/s of the batched step with random actions.

pub mod gpu;
mod host_steps;
pub mod learned;
mod result;

pub use result::{BenchResult, GpuBenchInfo};

use crate::backend::BackendKind;
use crate::config::Config;
use crate::env::cpu::{CpuBackend, Kernel};
use crate::env::{BatchSpec, StepBackend, StepInput, StepOutput, STATE_BYTES_PER_ENV};
use crate::policy::{PolicyKind, PolicyRunner};
use anyhow::{bail, Result};
use host_steps::time_host_steps;

/// Per-env bytes of the step's inputs and outputs (options, actions, obs, rewards, flags).
pub const IO_BYTES_PER_ENV: usize = 4 + 5 * 4 + 12 * 4 + 4 * 4 + 3 * 4;

pub fn run(
    cfg: &Config,
    kind: BackendKind,
    envs: usize,
    steps: usize,
    threads: Option<usize>,
    kernel: Option<Kernel>,
) -> Result<BenchResult> {
    if envs == 0 || steps == 0 {
        bail!("--envs and --steps must be positive");
    }
    if kernel.is_some() && kind == BackendKind::Gpu {
        bail!("--kernel picks the CPU kernel; it does not apply to --backend gpu");
    }
    match kind {
        BackendKind::Gpu => return gpu::run(cfg, crate::gpu::AdapterChoice::Any, envs, steps),
        // A CPU kernel named with `auto` asks for the CPU: it would be ignored on a GPU.
        BackendKind::Auto
            if kernel.is_none()
                && crate::gpu::pick_adapter(crate::gpu::AdapterChoice::RealGpu).is_some() =>
        {
            return gpu::run(cfg, crate::gpu::AdapterChoice::RealGpu, envs, steps)
        }
        _ => {}
    }
    let spec = BatchSpec::uniform(cfg, envs, 1);
    let mut be = CpuBackend::new(spec.clone());
    let mut runner = PolicyRunner::new(PolicyKind::Random, &spec);
    if let Some(t) = threads {
        (be, runner) = (be.with_threads(t), runner.with_threads(t));
    }
    if let Some(k) = kernel {
        be = be.with_kernel(k);
    }
    let mut input = StepInput::new(envs);
    let mut out = StepOutput::new(envs, false);
    // Warm up (page in buffers, reach a steady mix of options).
    for _ in 0..10.min(steps) {
        runner.act(&spec, be.state_ref(), &mut input);
        be.step(&input, &mut out)?;
    }
    let t = time_host_steps(&mut be, &spec, &mut runner, &mut input, &mut out, steps)?;
    let work = (envs * steps) as f64;
    Ok(BenchResult {
        backend: be.name(),
        envs,
        steps,
        irs_bits: cfg.irs.phase_bits,
        step_env_steps_per_s: work / t.step_s,
        full_env_steps_per_s: work / t.full_s,
        option_mix: t.option_mix,
        state_bytes_per_env: STATE_BYTES_PER_ENV,
        total_bytes_per_env: STATE_BYTES_PER_ENV + 16 + IO_BYTES_PER_ENV,
        gpu: None,
    })
}
