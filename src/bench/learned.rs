//! `airis bench --checkpoint DIR`: greedy env-steps/s of a trained policy, fused on the GPU
//! ([`crate::gpu::LearnedPolicy`]: networks, options, head and step in one submission) against
//! the host-stepped path of `airis eval --backend cpu` (dfdx forward, the episode runner, the
//! CPU step).

use crate::config::Config;
use crate::env::cpu::CpuBackend;
use crate::env::runner::Runner;
use crate::env::{BatchSpec, StepBackend};
use crate::gpu::{AdapterChoice, GpuBackend, LearnedNets, LearnedPolicy};
use crate::learn::acting::{self, AgentPolicy};
use crate::learn::features::Features;
use crate::learn::nets::Dev;
use crate::rng::Pcg32;
use anyhow::{ensure, Result};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct LearnedBench {
    pub algo: String,
    pub envs: usize,
    pub steps: usize,
    pub adapter: String,
    /// Fused on the device, submit to completion (after a warm-up slot that compiles the kernel).
    pub fused_env_steps_per_s: f64,
    /// dfdx forward + runner + CPU step, `threads` CPU threads.
    pub host_env_steps_per_s: f64,
    pub host_backend: String,
}

impl LearnedBench {
    pub fn text(&self) -> String {
        format!(
            "{} greedy, {} envs, {} slots\n  fused on {}: {:.3e} env-steps/s\n  host-stepped ({}): {:.3e} env-steps/s",
            self.algo,
            self.envs,
            self.steps,
            self.adapter,
            self.fused_env_steps_per_s,
            self.host_backend,
            self.host_env_steps_per_s
        )
    }
}

pub fn run(
    checkpoint: &Path,
    choice: AdapterChoice,
    envs: usize,
    steps: usize,
    threads: Option<usize>,
) -> Result<LearnedBench> {
    ensure!(envs > 0 && steps > 0, "--envs and --steps must be positive");
    let (dir, st) = crate::learn::train::load_state(checkpoint)?;
    let cfg: Config = crate::learn::train::config_from_state(&st)?;
    let nets = LearnedNets::load(&dir, st.args.algo, &cfg)?;
    let spec = BatchSpec::uniform(&cfg, envs, 1);

    let mut g = GpuBackend::new(spec.clone(), choice)?;
    let lp = LearnedPolicy::new(&g, &nets)?;
    lp.step_many(&mut g, 1, false)?;
    let t = lp.step_many(&mut g, steps as u32, false)?;
    let fused = (envs * steps) as f64 / t.wall_s;

    let mut agent = crate::learn::build_agent(st.args.algo, &cfg, &Dev::seed_from_u64(0))?;
    crate::learn::ddpg::load_all(&dir, agent.persist())?;
    let mut cpu = CpuBackend::new(spec.clone());
    if let Some(t) = threads {
        cpu = cpu.with_threads(t);
    }
    cpu.reset();
    let mut rng = Pcg32::for_env(0, 0);
    let mut policy = AgentPolicy::greedy(agent.as_mut(), &mut rng, &cfg.train, &spec.scenario);
    let mut runner =
        Runner::new(&mut cpu, false)?.with_view(&cpu, acting::view(Features::of(&cfg.train)));
    runner.step(&mut cpu, &mut policy)?;
    let t0 = Instant::now();
    for _ in 0..steps {
        runner.step(&mut cpu, &mut policy)?;
    }
    let host = (envs * steps) as f64 / t0.elapsed().as_secs_f64();
    Ok(LearnedBench {
        algo: st.args.algo.name().to_string(),
        envs,
        steps,
        adapter: g.name(),
        fused_env_steps_per_s: fused,
        host_env_steps_per_s: host,
        host_backend: cpu.name(),
    })
}
