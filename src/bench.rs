//! `airis bench`: env-steps/s of the batched step with random actions.

pub mod gpu;
pub mod learned;

use crate::backend::BackendKind;
use crate::config::Config;
use crate::env::cpu::CpuBackend;
use crate::env::{BatchSpec, StepBackend, StepInput, StepOutput, STATE_BYTES_PER_ENV};
use crate::policy::{PolicyKind, PolicyRunner};
use anyhow::{bail, Result};
use serde::Serialize;
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub backend: String,
    pub envs: usize,
    pub steps: usize,
    pub irs_bits: u32,
    /// Env-steps/s of `step` alone (actions drawn beforehand).
    pub step_env_steps_per_s: f64,
    /// Env-steps/s of drawing random actions plus `step`.
    pub full_env_steps_per_s: f64,
    /// Share of executed CHARGE / COMM / TERM slots in the timed steps (the random policy's mix
    /// decides how much of the work is the rate evaluation).
    pub option_mix: [f64; 3],
    pub state_bytes_per_env: usize,
    /// State + per-env parameters + step inputs and outputs (GPU: every kernel-bound buffer).
    pub total_bytes_per_env: usize,
    /// GPU backend only: fused-rollout and timestamp numbers, device memory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gpu: Option<gpu::GpuBenchInfo>,
}

impl BenchResult {
    pub fn text(&self) -> String {
        if let Some(g) = &self.gpu {
            return format!(
                "backend {}  envs {}  irs_bits {}  grid {}x{} workgroups\n  fused random + step ({} slots, one submission): {:.3e} env-steps/s wall, {}\n  step contract (host policy, upload, readback; {} steps): {:.3e} env-steps/s, step alone {:.3e}\n  option mix (contract steps): CHARGE {:.2} COMM {:.2} TERM {:.2}\n  device memory {:.0} B/env ({:.0} B/env bound by the kernels, the rest readback)",
                self.backend,
                self.envs,
                self.irs_bits,
                g.grid.0,
                g.grid.1,
                g.fused_steps,
                g.fused_wall_env_steps_per_s,
                match g.fused_gpu_env_steps_per_s {
                    Some(v) => format!("{v:.3e} env-steps/s GPU time (timestamp queries)"),
                    None => "no timestamp queries on this adapter".to_string(),
                },
                g.step_contract_steps,
                g.step_contract_env_steps_per_s,
                self.step_env_steps_per_s,
                self.option_mix[0],
                self.option_mix[1],
                self.option_mix[2],
                g.device_bytes_per_env,
                g.resident_bytes_per_env,
            );
        }
        format!(
            "backend {}  envs {}  irs_bits {}  steps {}\n  step only      : {:.3e} env-steps/s\n  random + step  : {:.3e} env-steps/s\n  option mix     : CHARGE {:.2} COMM {:.2} TERM {:.2}\n  state {} B/env, with params and step I/O {} B/env",
            self.backend,
            self.envs,
            self.irs_bits,
            self.steps,
            self.step_env_steps_per_s,
            self.full_env_steps_per_s,
            self.option_mix[0],
            self.option_mix[1],
            self.option_mix[2],
            self.state_bytes_per_env,
            self.total_bytes_per_env
        )
    }
}

/// Per-env bytes of the step's inputs and outputs (options, actions, obs, rewards, flags).
pub const IO_BYTES_PER_ENV: usize = 4 + 5 * 4 + 12 * 4 + 4 * 4 + 3 * 4;

pub fn run(
    cfg: &Config,
    kind: BackendKind,
    envs: usize,
    steps: usize,
    threads: Option<usize>,
) -> Result<BenchResult> {
    if envs == 0 || steps == 0 {
        bail!("--envs and --steps must be positive");
    }
    match kind {
        BackendKind::Gpu => return gpu::run(cfg, crate::gpu::AdapterChoice::Any, envs, steps),
        BackendKind::Auto
            if crate::gpu::pick_adapter(crate::gpu::AdapterChoice::RealGpu).is_some() =>
        {
            return gpu::run(cfg, crate::gpu::AdapterChoice::RealGpu, envs, steps)
        }
        _ => {}
    }
    let spec = BatchSpec::uniform(cfg, envs, 1);
    let mut be = CpuBackend::new(spec.clone());
    if let Some(t) = threads {
        be = be.with_threads(t);
    }
    let mut runner = PolicyRunner::new(PolicyKind::Random, &spec);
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

/// Timings of [`time_host_steps`].
pub(crate) struct HostTiming {
    /// Seconds inside `step`.
    pub step_s: f64,
    /// Seconds for policy + `step` (state read, actions drawn, step).
    pub full_s: f64,
    /// Share of executed CHARGE / COMM / TERM slots.
    pub option_mix: [f64; 3],
}

/// `steps` slots of the host-side random policy on any backend: the state is read
/// (`state_view`: borrowed on the CPU, downloaded on the GPU), actions drawn, `step` timed.
pub(crate) fn time_host_steps(
    be: &mut dyn StepBackend,
    spec: &BatchSpec,
    runner: &mut PolicyRunner,
    input: &mut StepInput,
    out: &mut StepOutput,
    steps: usize,
) -> Result<HostTiming> {
    let (mut step_s, mut count_s) = (0.0, 0.0);
    let mut mix = [0u64; 3];
    let t0 = Instant::now();
    for _ in 0..steps {
        runner.act(spec, &be.state_view()?.1, input);
        let t1 = Instant::now();
        be.step(input, out)?;
        step_s += t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        for &o in &out.option {
            mix[o.min(2) as usize] += 1;
        }
        count_s += t2.elapsed().as_secs_f64();
    }
    let total = mix.iter().sum::<u64>().max(1) as f64;
    Ok(HostTiming {
        step_s,
        full_s: t0.elapsed().as_secs_f64() - count_s,
        option_mix: mix.map(|m| m as f64 / total),
    })
}
