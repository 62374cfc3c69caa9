//! `airis bench --backend gpu`: the fused random rollout (policy and step on the device, one
//! submission of `steps` dispatches) and the host-loop `step` contract path.

use crate::bench::host_steps::time_host_steps;
use crate::bench::result::{BenchResult, GpuBenchInfo};
use crate::config::Config;
use crate::env::{BatchSpec, StepBackend, StepInput, StepOutput};
use crate::gpu::buffers::STATE_FIELDS;
use crate::gpu::{AdapterChoice, GpuBackend};
use crate::policy::{PolicyKind, PolicyRunner};
use anyhow::Result;

/// Host-loop `step` calls timed (each reads back ~170 B/env, so fewer than the fused steps).
const CONTRACT_STEPS: usize = 10;

pub fn run(cfg: &Config, choice: AdapterChoice, envs: usize, steps: usize) -> Result<BenchResult> {
    let spec = BatchSpec::uniform(cfg, envs, 1);
    let mut be = GpuBackend::new(spec.clone(), choice)?;
    // Warm-up: pipelines compiled, buffers touched, a steady mix of options reached.
    be.step_many(10.min(steps as u32), PolicyKind::Random, false)?;
    let t = be.step_many(steps as u32, PolicyKind::Random, false)?;
    let work = (envs * steps) as f64;
    let fused_wall = work / t.wall_s;
    let fused_gpu = t.gpu_s.filter(|s| *s > 0.0).map(|s| work / s);

    // The contract path: random actions drawn on the host from the downloaded state.
    let n_contract = CONTRACT_STEPS.min(steps);
    let mut runner = PolicyRunner::new(PolicyKind::Random, &spec);
    let mut input = StepInput::new(envs);
    let mut out = StepOutput::new(envs, false);
    be.reset();
    // One untimed call: the first submission of the step pipeline pays for its compilation.
    runner.act(&spec, &be.state()?, &mut input);
    be.step(&input, &mut out)?;
    let t = time_host_steps(
        &mut be,
        &spec,
        &mut runner,
        &mut input,
        &mut out,
        n_contract,
    )?;
    let contract = (envs * n_contract) as f64;
    let info = be.adapter_info().clone();
    Ok(BenchResult {
        backend: be.name(),
        envs,
        steps,
        irs_bits: cfg.irs.phase_bits,
        step_env_steps_per_s: contract / t.step_s,
        full_env_steps_per_s: fused_wall,
        // Executed options in the contract-path steps (the fused kernel does not report them;
        // it runs the same random policy from the same reset).
        option_mix: t.option_mix,
        state_bytes_per_env: STATE_FIELDS * 4,
        total_bytes_per_env: be.resident_bytes_per_env().round() as usize,
        gpu: Some(GpuBenchInfo {
            adapter: info.name.clone(),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            api: format!("{:?}", info.backend),
            timestamp_query: be.has_timestamps(),
            fused_wall_env_steps_per_s: fused_wall,
            fused_gpu_env_steps_per_s: fused_gpu,
            fused_steps: steps,
            step_contract_env_steps_per_s: contract / t.full_s,
            step_contract_steps: n_contract,
            device_bytes_per_env: be.device_bytes_per_env(),
            resident_bytes_per_env: be.resident_bytes_per_env(),
            grid: be.grid(),
        }),
    })
}
