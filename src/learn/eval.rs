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
use super::train::{config_from_state, load_state, CheckpointState};
use super::{build_agent, Agent, Algo, Explore};
use crate::backend::{make_backend, BackendKind};
use crate::config::Config;
use crate::env::dist::{Drawn, ScenarioDist};
use crate::env::runner::FirstEpisodes;
use crate::env::{BatchSpec, StepBackend};
use crate::rng::Pcg32;
use crate::rollout::RolloutResult;
use anyhow::Result;
use std::path::Path;

pub struct Evaluated {
    pub result: RolloutResult,
    pub algo: Algo,
    /// The config flown: the checkpoint's training keys over the scenario asked for.
    pub config: Config,
    pub backend: String,
    /// The batch flown (env i's scenario), for the per-scenario rows.
    pub spec: BatchSpec,
    /// Env i's drawn scenario, where a distribution drew them.
    pub drawn: Option<Vec<Drawn>>,
    /// The policy was trained over a scenario distribution (`env_dist`): one policy for every
    /// scenario, not a specialist of its `[scenario]`.
    pub one_policy: bool,
}

/// What `airis eval` flies. The scenario given is the scenario flown: without `config` the
/// checkpoint's own `[scenario]` (its training distribution off), with `sets` on top; with
/// `config` that file's scenario sections and `[env_dist]` under the checkpoint's `[train]`.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalRequest<'a> {
    pub config: Option<&'a Path>,
    pub sets: &'a [String],
    /// Environments, one greedy episode each (each its own scenario under a distribution).
    pub envs: usize,
}

/// The config an evaluation of the checkpoint `st` flies for `req` (see [`EvalRequest`]).
pub fn eval_config(st: &CheckpointState, req: &EvalRequest<'_>) -> Result<Config> {
    if let Some(bad) = req
        .sets
        .iter()
        .find(|s| s.trim_start().starts_with("train."))
    {
        return Err(crate::config::ConfigError {
            source: format!("--set {bad}"),
            key: bad.split('=').next().unwrap_or("").trim().to_string(),
            value: bad.split_once('=').map(|x| x.1).unwrap_or("").to_string(),
            reason: "a policy is flown with the training keys of its checkpoint".into(),
        }
        .into());
    }
    let trained = config_from_state(st)?;
    let cfg = match req.config {
        Some(path) => {
            let mut c = Config::load(Some(path), req.sets)?;
            c.train = trained.train;
            c
        }
        None => {
            let mut base = trained;
            base.env_dist.enabled = false;
            Config::load_text(Some(("the checkpoint's config", &base.to_toml())), req.sets)?
        }
    };
    Ok(super::train::effective_config(st.args.algo, &cfg))
}

pub fn eval(
    checkpoint: &Path,
    episodes: usize,
    kind: BackendKind,
    stochastic_beta: bool,
    seed: u64,
) -> Result<Evaluated> {
    let req = EvalRequest {
        envs: episodes,
        ..Default::default()
    };
    eval_with(checkpoint, &req, kind, stochastic_beta, seed)
}

/// [`eval`] of the scenarios `req` asks for; env i of a distribution flies draw i under `seed`.
pub fn eval_with(
    checkpoint: &Path,
    req: &EvalRequest<'_>,
    kind: BackendKind,
    stochastic_beta: bool,
    seed: u64,
) -> Result<Evaluated> {
    let (dir, st) = load_state(checkpoint)?;
    let cfg = eval_config(&st, req)?;
    let one_policy = config_from_state(&st)?.env_dist.enabled;
    let n = req.envs.max(1);
    let (spec, drawn) = match ScenarioDist::of(&cfg) {
        Some(d) => {
            let (spec, drawn) = d.spec(&cfg, n, seed);
            (spec, Some(drawn))
        }
        None => (BatchSpec::uniform(&cfg, n, seed), None),
    };
    if !stochastic_beta {
        if let Some(mut g) = crate::backend::make_gpu_backend(kind, &spec)? {
            let nets = crate::gpu::LearnedNets::load(&dir, st.args.algo, &cfg)?;
            let policy = crate::gpu::LearnedPolicy::new(&g, &nets)?;
            return Ok(Evaluated {
                result: policy.run_first_episodes(&mut g, true)?,
                algo: st.args.algo,
                config: cfg,
                backend: format!("{} (fused)", g.name()),
                spec,
                drawn,
                one_policy,
            });
        }
    }
    let dev = Dev::seed_from_u64(seed);
    let mut agent = build_agent(st.args.algo, &cfg, &dev)?;
    super::ddpg::load_all(&dir, agent.persist())?;
    let (result, backend) = rollout(
        agent.as_mut(),
        &cfg,
        spec.clone(),
        kind,
        stochastic_beta,
        seed,
    )?;
    Ok(Evaluated {
        result,
        algo: st.args.algo,
        config: cfg,
        backend,
        spec,
        drawn,
        one_policy,
    })
}

/// `agent`'s policies with σ = 0 for one episode on each environment of `spec` (see the
/// module doc); also the periodic evaluation of `airis train`.
pub fn rollout(
    agent: &mut dyn Agent,
    cfg: &Config,
    spec: BatchSpec,
    kind: BackendKind,
    stochastic_beta: bool,
    seed: u64,
) -> Result<(RolloutResult, String)> {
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
