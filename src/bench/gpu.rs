//! `airis bench --backend gpu`: the fused random rollout (policy and step on the device, one
//! submission of `steps` dispatches) and the host-loop `step` contract path.

use super::{time_host_steps, BenchResult};
use crate::config::Config;
use crate::env::{BatchSpec, StepBackend, StepInput, StepOutput};
use crate::gpu::buffers::STATE_FIELDS;
use crate::gpu::{AdapterChoice, GpuBackend};
use crate::policy::{PolicyKind, PolicyRunner};
use anyhow::Result;
use serde::Serialize;

/// GPU-specific bench numbers.
#[derive(Clone, Debug, Serialize)]
pub struct GpuBenchInfo {
    pub adapter: String,
    pub device_type: String,
    /// The driver's name and version string as wgpu reports them (`scripts/gpu-check` records them).
    pub driver: String,
    pub driver_info: String,
    /// The graphics API wgpu chose (Vulkan, Metal, Dx12, Gl).
    pub api: String,
    /// Whether the adapter has TIMESTAMP_QUERY (then `fused_gpu_env_steps_per_s` is set).
    pub timestamp_query: bool,
    /// Fused random policy + step, wall clock from submit to completion.
    pub fused_wall_env_steps_per_s: f64,
    /// Fused random policy + step, GPU time from timestamp queries.
    pub fused_gpu_env_steps_per_s: Option<f64>,
    pub fused_steps: usize,
    /// Host-loop `step` contract with the policy on the host: download the state, draw random
    /// actions, upload them, one dispatch, read every output back (env-steps/s).
    pub step_contract_env_steps_per_s: f64,
    pub step_contract_steps: usize,
    /// Every buffer the backend allocated (readback included) / N.
    pub device_bytes_per_env: f64,
    /// Buffers bound by the kernels (no readback) / N.
    pub resident_bytes_per_env: f64,
    /// Workgroups (x, y) of one dispatch (64 invocations each).
    pub grid: (u32, u32),
}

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
