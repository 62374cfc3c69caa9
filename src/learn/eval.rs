//! `airis eval`: a trained checkpoint's policies with σ = 0 over E environments (one episode
//! each), written like `airis rollout` (trajectory.csv of env 0, summary.json, Table-4 row).
//! Option termination is greedy (keep ω^{n−1} iff β ≤ ½) unless `stochastic_beta`, which samples
//! it as in training (then the E episodes differ).

use super::nets::Dev;
use super::train::{config_from_state, load_state};
use super::{build_agent, Agent, Algo, Explore};
use crate::backend::{make_backend, BackendKind};
use crate::config::Config;
use crate::env::{flags, BatchSpec, EpisodeMetrics, StepInput, StepOutput, TERM};
use crate::rng::Pcg32;
use crate::rollout::{max_episode_slots, RolloutResult, TrajectoryRow};
use anyhow::{bail, Result};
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
    let n = spec.num_envs();
    let mut env = make_backend(kind, spec.clone())?;
    env.reset();
    let features = super::features::Features::of(&cfg.train);
    let mut obs = env.observe();
    features.apply_all(&mut obs);
    let mut input = StepInput::new(n);
    let mut out = StepOutput::new(n, true);
    let mut finished: Vec<Option<EpisodeMetrics>> = vec![None; n];
    let mut trajectory = Vec::new();
    let mut rng = Pcg32::for_env(seed, 0xe7a1);
    let ex = Explore::none(n);
    let head = super::action_head::ActionHead::of(&cfg.train);
    let limit = max_episode_slots(&spec);
    for slot in 0.. {
        if finished.iter().all(|f| f.is_some()) {
            break;
        }
        if slot > limit {
            bail!("episodes did not finish within {limit} slots");
        }
        let state = env.state();
        let explore = stochastic_beta.then_some(&ex);
        let (opts, units) = agent.act(&obs, &state.prev_opt, explore, &mut rng);
        for i in 0..n {
            let returning = state.flags[i] & flags::RETURNING != 0;
            input.options[i] = if returning { TERM } else { opts[i] };
            input.actions[i] = head.to_physical(&spec.scenario, units[i], &obs[i]);
        }
        env.step(&input, &mut out)?;
        features.apply_step(&mut out);
        if finished[0].is_none() {
            let s0 = state.slot[0];
            trajectory.push(TrajectoryRow::env0(&spec, s0, &out));
        }
        for i in out.finished() {
            if finished[i].is_none() {
                finished[i] = Some(out.episode[i]);
            }
        }
        obs.clone_from(&out.obs);
    }
    Ok((
        RolloutResult {
            trajectory,
            episodes: finished.into_iter().map(|e| e.expect("finished")).collect(),
        },
        env.name(),
    ))
}
