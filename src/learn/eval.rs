//! `airis eval`: a trained checkpoint's policies with σ = 0 over E environments (one episode
//! each), written like `airis rollout` (trajectory.csv of env 0, summary.json, Table-4 row).
//! Option termination is greedy (keep ω^{n−1} iff β ≤ ½) unless `stochastic_beta`, which samples
//! it as in training (then the E episodes differ). On the GPU backend the greedy policy runs
//! fused on the device ([`crate::gpu::LearnedPolicy`]: networks, options, action head and step in
//! one submission per 64 slots); `stochastic_beta` draws from the host's stream, so it steps the
//! GPU from the host.

use super::acting::{self, AgentPolicy};
use super::action_head::ActionHead;
use super::features::Features;
use super::nets::Dev;
use super::train::{config_from_state, load_state};
use super::{build_agent, Agent, Algo, Explore};
use crate::backend::{make_backend, BackendKind};
use crate::config::Config;
use crate::env::runner::FirstEpisodes;
use crate::env::{BatchSpec, StepBackend};
use crate::rng::Pcg32;
use crate::rollout::RolloutResult;
use anyhow::Result;
use std::path::Path;

pub struct Evaluated {
    pub result: RolloutResult,
    pub algo: Algo,
    pub config: Config,
    pub backend: String,
}

pub fn eval(
    checkpoint: &Path,
    episodes: usize,
    kind: BackendKind,
    stochastic_beta: bool,
    seed: u64,
) -> Result<Evaluated> {
    let (dir, st) = load_state(checkpoint)?;
    let cfg = config_from_state(&st)?;
    if !stochastic_beta {
        let spec = BatchSpec::uniform(&cfg, episodes.max(1), seed);
        if let Some(mut g) = crate::backend::make_gpu_backend(kind, &spec)? {
            let nets = crate::gpu::LearnedNets::load(&dir, st.args.algo, &cfg)?;
            let policy = crate::gpu::LearnedPolicy::new(&g, &nets)?;
            return Ok(Evaluated {
                result: policy.run_first_episodes(&mut g, true)?,
                algo: st.args.algo,
                config: cfg,
                backend: format!("{} (fused)", g.name()),
            });
        }
    }
    let dev = Dev::seed_from_u64(seed);
    let mut agent = build_agent(st.args.algo, &cfg, &dev)?;
    super::ddpg::load_all(&dir, agent.persist())?;
    let (result, backend) = rollout(agent.as_mut(), &cfg, episodes, kind, stochastic_beta, seed)?;
    Ok(Evaluated {
        result,
        algo: st.args.algo,
        config: cfg,
        backend,
    })
}

/// `agent`'s policies with σ = 0 for one episode on each of `episodes` environments (see the
/// module doc); also the periodic evaluation of `airis train`.
pub fn rollout(
    agent: &mut dyn Agent,
    cfg: &Config,
    episodes: usize,
    kind: BackendKind,
    stochastic_beta: bool,
    seed: u64,
) -> Result<(RolloutResult, String)> {
    let spec = BatchSpec::uniform(cfg, episodes.max(1), seed);
    let mut env = make_backend(kind, spec)?;
    let result = rollout_on(agent, cfg, env.as_mut(), stochastic_beta, seed)?;
    Ok((result, env.name()))
}

/// [`rollout`] on a given backend (reset first), one episode per environment.
pub fn rollout_on(
    agent: &mut dyn Agent,
    cfg: &Config,
    env: &mut dyn StepBackend,
    stochastic_beta: bool,
    seed: u64,
) -> Result<RolloutResult> {
    let mut rng = Pcg32::for_env(seed, 0xe7a1);
    let ex = Explore::none(env.num_envs());
    let scenario = env.spec().scenario;
    let mut policy = AgentPolicy {
        agent,
        explore: stochastic_beta.then_some(&ex),
        rng: &mut rng,
        head: ActionHead::of(&cfg.train),
        scenario: &scenario,
    };
    let view = acting::view(Features::of(&cfg.train));
    Ok(FirstEpisodes::start(env, &[0], Some(view))?
        .run(env, &mut policy)?
        .into_rollout())
}
