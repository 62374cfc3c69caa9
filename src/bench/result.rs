//! What `airis bench` measured, as text or JSON.

use serde::Serialize;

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
    pub gpu: Option<GpuBenchInfo>,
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
