//! `airis train`: batched rollouts on any [`StepBackend`], replay, updates, metrics, checkpoints.
//!
//! One loop serves every algorithm. Each batched step: observe → decide (random options and
//! actions until D_Ω holds `train.warmup` transitions, then the agent with exploration) → step →
//! store transitions (D_A: COMM slots; D_Ω: every decision, a TERM decision as one SMDP transition
//! whose r_ω sums the return slots) → `train.updates_per_step` updates.
//! Schedules count finished episodes over all environments. Same seed, N and backend (CPU) ⇒ the
//! same `metrics.csv`.

use super::nets::Dev;
use super::noise::sigma;
use super::options::random_option;
use super::replay::{da, dw, Replay};
use super::{build_agent, Agent, Algo, Explore, Losses};
use crate::backend::{make_backend, BackendKind};
use crate::config::Config;
use crate::env::{
    flags, BatchSpec, StepBackend, StepInput, StepOutput, ACT_DIM, COMM, OBS_DIM, TERM,
};
use crate::io::write_atomic;
use crate::policy::teacher;
use crate::rng::Pcg32;
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Everything `airis train` was asked for.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainArgs {
    pub algo: Algo,
    pub envs: usize,
    pub episodes: u64,
    pub seed: u64,
    pub backend: String,
}

/// `checkpoint/state.json`: what is needed to continue (and to evaluate).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointState {
    pub args: TrainArgs,
    pub config_toml: String,
    pub episodes_done: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub metrics_rows: u64,
    pub wall_s: f64,
    pub rng: (u32, u32),
    pub sample_rng: (u32, u32),
    pub update_credit: f64,
    pub nonfinite_updates: u64,
    /// Best greedy-evaluation throughput so far without a crash (`train.eval_every`; the policy
    /// is in `DIR/best/`).
    #[serde(default)]
    pub best_throughput: Option<f32>,
}

pub const METRICS_HEADER: &str = "episode,return,option_return,throughput,n_tau,charges,crashed,critic_loss,actor_loss,q_omega_loss,beta_loss,sigma_v_m,env_steps,updates";
/// `timing.csv` (wall-clock, so not part of the reproducible `metrics.csv`).
pub const TIMING_HEADER: &str = "episode,env_steps,updates,wall_s";
/// `eval.csv`: the periodic greedy evaluation (`train.eval_every`) on the canonical layout.
pub const EVAL_HEADER: &str =
    "episode,env_steps,updates,throughput,n_tau,charges,crashed,e_m_pct,e_a_pct,wall_s";

/// The config a run actually uses: CT-MADDPG runs P1 rules (no charging) on any scenario.
pub fn effective_config(algo: Algo, cfg: &Config) -> Config {
    let mut c = cfg.clone();
    if algo == Algo::CtMaddpg {
        c.scenario.charging = false;
    }
    c
}

/// Unit actor outputs that reproduce physical actions (inverse of `actions_from_unit`).
pub fn unit_from_actions(cfg: &Config, a: [f32; ACT_DIM]) -> [f32; ACT_DIM] {
    let pi = std::f32::consts::PI;
    let vm = cfg.power.v_max as f32;
    let pm = cfg.power.p_tmax as f32;
    let wrap = |az: f32| {
        let t = std::f32::consts::TAU;
        az - t * (az / t).round()
    };
    [
        (2.0 * a[0] / vm - 1.0).clamp(-1.0, 1.0),
        (wrap(a[1]) / pi).clamp(-1.0, 1.0),
        (2.0 * a[2] / pm - 1.0).clamp(-1.0, 1.0),
        (2.0 * a[3] / vm - 1.0).clamp(-1.0, 1.0),
        (wrap(a[4]) / pi).clamp(-1.0, 1.0),
    ]
}

/// Per-environment bookkeeping between decisions.
#[derive(Clone, Copy, Default)]
struct Pending {
    /// An open TERM transition: (o, ω^{n−1}, Σ r_ω so far, teacher label).
    term: Option<([f32; OBS_DIM], u32, f32, Option<Label>)>,
    ret: f32,
    ret_opt: f32,
}

/// The teacher's choice for one decision: (option, unit action).
pub type Label = (u32, [f32; ACT_DIM]);

/// The teacher's labels for every environment of a batch (AID, `learn::teacher`).
pub fn teacher_labels(
    cfg: &Config,
    spec: &BatchSpec,
    state: &crate::env::BatchState,
) -> Vec<Label> {
    (0..state.len())
        .map(|i| {
            let (o, a) = teacher::act(
                &spec.scenario,
                &spec.layouts,
                &spec.params[i],
                &state.load(i),
            );
            (o, unit_from_actions(cfg, a))
        })
        .collect()
}

/// Pushes one slot's transitions of env i. `o` is the decision's observation, `u` the unit action,
/// `prev` the previous option, `returning` whether the env was returning before the slot, `label`
/// the teacher's choice at `o` (taught rows).
#[allow(clippy::too_many_arguments)]
fn record(
    buf_a: &mut Replay,
    buf_w: &mut Replay,
    pend: &mut Pending,
    o: &[f32; OBS_DIM],
    u: &[f32; ACT_DIM],
    prev: u32,
    returning: bool,
    out: &StepOutput,
    i: usize,
    label: Option<Label>,
) {
    let done = out.done[i] != 0;
    let o2 = if done {
        out.terminal_obs[i]
    } else {
        out.obs[i]
    };
    let d = done as u32 as f32;
    pend.ret += out.reward[i];
    pend.ret_opt += out.reward_option[i];
    if returning {
        if let Some((o0, p0, r, l0)) = pend.term {
            let r = r + out.reward_option[i];
            if done {
                push_w(buf_w, &o0, TERM, p0, r, &o2, 1.0, l0);
                pend.term = None;
            } else {
                pend.term = Some((o0, p0, r, l0));
            }
        }
        return;
    }
    let executed = out.option[i];
    if executed == COMM {
        let mut row = [0.0f32; da::WIDTH];
        row[da::O..da::O + OBS_DIM].copy_from_slice(o);
        row[da::A..da::A + ACT_DIM].copy_from_slice(u);
        row[da::R] = out.reward[i];
        row[da::O2..da::O2 + OBS_DIM].copy_from_slice(&o2);
        row[da::DONE] = d;
        if let Some((_, lu)) = label {
            row[da::TAUGHT] = 1.0;
            row[da::LABEL..da::LABEL + ACT_DIM].copy_from_slice(&lu);
        }
        buf_a.push(&row);
    }
    if executed == TERM && !done {
        pend.term = Some((*o, prev, out.reward_option[i], label));
    } else {
        push_w(
            buf_w,
            o,
            executed,
            prev,
            out.reward_option[i],
            &o2,
            d,
            label,
        );
    }
}

#[allow(clippy::too_many_arguments)]
fn push_w(
    buf: &mut Replay,
    o: &[f32; OBS_DIM],
    opt: u32,
    prev: u32,
    r: f32,
    o2: &[f32; OBS_DIM],
    done: f32,
    label: Option<Label>,
) {
    let mut row = [0.0f32; dw::WIDTH];
    row[dw::O..dw::O + OBS_DIM].copy_from_slice(o);
    row[dw::OPT] = opt as f32;
    row[dw::PREV] = prev as f32;
    row[dw::R] = r;
    row[dw::O2..dw::O2 + OBS_DIM].copy_from_slice(o2);
    row[dw::DONE] = done;
    if let Some((lo, _)) = label {
        row[dw::TAUGHT] = 1.0;
        row[dw::LABEL] = lo as f32;
    }
    buf.push(&row);
}

/// Largest demonstration noise, as a fraction of σ0.
pub const DEMO_NOISE: f32 = 0.5;

/// AID (not in the paper): `n` teacher episodes (`learn::teacher`), run on `n` environments with
/// Gaussian noise of σ0 · DEMO_NOISE · i/n on env i's actions (env 0 noise-free), stored as
/// demonstrations labelled with the teacher's *noise-free* choice at every visited state (as in
/// DART), so that imitation also learns how to recover from a perturbation.
pub fn collect_demos(
    cfg: &Config,
    n: usize,
    seed: u64,
    buf_a: &mut Replay,
    buf_w: &mut Replay,
) -> Result<Vec<crate::env::EpisodeMetrics>> {
    let spec = BatchSpec::uniform(cfg, n, seed ^ 0xdead_beef);
    let mut env = crate::env::cpu::CpuBackend::new(spec.clone()).with_threads(1);
    env.reset();
    let mut input = StepInput::new(n);
    let mut out = StepOutput::new(n, false);
    let mut obs = env.observe();
    let mut pend = vec![Pending::default(); n];
    let mut finished = vec![None; n];
    let mut rng = Pcg32::for_env(seed, 0xd3e0);
    let s0 = super::noise::sigma0(&cfg.train);
    let limit = crate::rollout::max_episode_slots(&spec);
    let sc = spec.scenario;
    for _ in 0..=limit {
        if finished.iter().all(|f: &Option<_>| f.is_some()) {
            break;
        }
        let st = env.state();
        let mut units = vec![[0.0f32; ACT_DIM]; n];
        let mut labels = Vec::with_capacity(n);
        for (i, unit) in units.iter_mut().enumerate() {
            let (opt, physical) = teacher::act(&sc, &spec.layouts, &spec.params[i], &st.load(i));
            let clean = unit_from_actions(cfg, physical);
            labels.push((opt, clean));
            input.options[i] = opt;
            input.actions[i] = physical;
            if i > 0 {
                let sig = s0.map(|s| s * DEMO_NOISE * i as f32 / n as f32);
                *unit = super::noise::perturb(clean, &sig, &mut rng);
                input.actions[i] = crate::env::actions_from_unit(&sc, *unit);
            } else {
                *unit = clean;
            }
        }
        env.step(&input, &mut out)?;
        for i in 0..n {
            if finished[i].is_some() {
                continue;
            }
            let returning = st.flags[i] & flags::RETURNING != 0;
            record(
                buf_a,
                buf_w,
                &mut pend[i],
                &obs[i],
                &units[i],
                st.prev_opt[i],
                returning,
                &out,
                i,
                Some(labels[i]),
            );
            if out.done[i] != 0 {
                finished[i] = Some(out.episode[i]);
            }
        }
        obs.clone_from(&out.obs);
    }
    finished
        .into_iter()
        .map(|f| f.context("a demonstration episode did not finish"))
        .collect()
}

fn fmt_loss(v: f32) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v}")
    }
}

/// Mean of the finite values of each loss over an interval.
#[derive(Default)]
struct LossAcc {
    sum: [f64; 4],
    n: [u64; 4],
}

impl LossAcc {
    fn add(&mut self, l: &Losses) {
        for (k, v) in [l.critic, l.actor, l.q_omega, l.beta].iter().enumerate() {
            if v.is_finite() {
                self.sum[k] += *v as f64;
                self.n[k] += 1;
            }
        }
    }
    fn take(&mut self) -> [f32; 4] {
        let r = std::array::from_fn(|k| {
            if self.n[k] == 0 {
                f32::NAN
            } else {
                (self.sum[k] / self.n[k] as f64) as f32
            }
        });
        *self = LossAcc::default();
        r
    }
}

pub fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// Writes the networks, `state.json` and (optionally) the replay buffers to `out/name/`,
/// atomically: the previous copy stays intact until the new one is complete.
fn save_checkpoint(
    out: &Path,
    name: &str,
    agent: &mut dyn Agent,
    st: &CheckpointState,
    replay: Option<(&Replay, &Replay)>,
) -> Result<()> {
    let dir = out.join(name);
    let tmp = out.join(format!("{name}.tmp"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    super::ddpg::save_all(&tmp, agent.persist())?;
    if let Some((buf_a, buf_w)) = replay {
        std::fs::write(tmp.join("replay_a.bin"), buf_a.to_bytes())?;
        std::fs::write(tmp.join("replay_w.bin"), buf_w.to_bytes())?;
    }
    std::fs::write(tmp.join("state.json"), serde_json::to_string_pretty(st)?)?;
    // Swap directories: the old checkpoint stays intact until the new one is complete.
    let old = out.join(format!("{name}.old"));
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    if dir.exists() {
        std::fs::rename(&dir, &old)?;
    }
    std::fs::rename(&tmp, &dir)?;
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    Ok(())
}

/// One greedy episode on the canonical layout (CPU); appends its row to `evals` and, when it is
/// the best so far without a crash, saves the policy to `out/best/`. Returns the new best.
fn periodic_eval(
    out: &Path,
    agent: &mut dyn Agent,
    cfg: &Config,
    st: &mut CheckpointState,
    evals: &mut String,
    wall: f64,
) -> Result<Option<f32>> {
    let (res, _) = super::eval::rollout(agent, cfg, 1, BackendKind::Cpu, false, st.args.seed)?;
    let m = &res.episodes[0];
    let _ = writeln!(
        evals,
        "{},{},{},{},{},{},{},{},{},{:.3}",
        st.episodes_done,
        st.env_steps,
        st.updates,
        m.throughput,
        m.n_tau,
        m.charges,
        m.crashed,
        m.e_m_pct(),
        m.e_a_pct(),
        wall
    );
    write_atomic(&out.join("eval.csv"), evals.as_bytes())?;
    if m.crashed == 0 && st.best_throughput.is_none_or(|b| m.throughput > b) {
        st.best_throughput = Some(m.throughput);
        st.wall_s = wall;
        save_checkpoint(out, "best", agent, st, None)?;
        return Ok(Some(m.throughput));
    }
    Ok(None)
}

/// Loads `DIR/checkpoint/state.json` (or `DIR/state.json`).
pub fn load_state(dir: &Path) -> Result<(PathBuf, CheckpointState)> {
    let cands = [checkpoint_dir(dir), dir.to_path_buf()];
    for c in cands {
        let p = c.join("state.json");
        if p.exists() {
            let s: CheckpointState = serde_json::from_str(&std::fs::read_to_string(&p)?)
                .with_context(|| format!("parsing {}", p.display()))?;
            return Ok((c, s));
        }
    }
    bail!("no checkpoint (state.json) under {}", dir.display())
}

/// Parses a checkpoint's config text.
pub fn config_from_state(st: &CheckpointState) -> Result<Config> {
    let tmp = std::env::temp_dir().join(format!("airis-ckpt-{}.toml", std::process::id()));
    std::fs::write(&tmp, &st.config_toml)?;
    let c = Config::load(Some(&tmp), &[]);
    let _ = std::fs::remove_file(&tmp);
    Ok(c?)
}

/// Runs (or, with `resume`, continues) a training run into `out`.
pub fn train(
    args: TrainArgs,
    cfg: &Config,
    kind: BackendKind,
    out: &Path,
    resume: bool,
    progress: bool,
) -> Result<CheckpointState> {
    let (args, cfg, resumed) = if resume {
        let (_, st) = load_state(out)?;
        let c = config_from_state(&st)?;
        let mut a = st.args.clone();
        a.episodes = a.episodes.max(args.episodes);
        (a, c, Some(st))
    } else {
        let c = effective_config(args.algo, cfg);
        (args, c, None)
    };
    ensure!(args.envs >= 1, "--envs must be at least 1");
    // Wall time counts demonstrations and pretraining too (time to solution).
    let t_begin = Instant::now();
    let t = cfg.train.clone();
    std::fs::create_dir_all(out)?;
    let spec = BatchSpec::uniform(&cfg, args.envs, args.seed);
    let mut env: Box<dyn StepBackend> = make_backend(kind, spec.clone())?;
    let n = args.envs;
    let dev = Dev::seed_from_u64(args.seed);
    let mut agent = build_agent(args.algo, &cfg, &dev)?;
    let mut buf_a = Replay::new(da::WIDTH, t.buffer as usize);
    let mut buf_w = Replay::new(dw::WIDTH, t.buffer as usize);
    let mut rng = Pcg32::for_env(args.seed, 0x7a11);
    let mut sample_rng = Pcg32::for_env(args.seed, 0x5a3b);
    let mask = super::maddpoc::mask_of(&cfg, args.algo != Algo::MaddpocNm);
    let mut st = CheckpointState {
        args: args.clone(),
        config_toml: cfg.to_toml(),
        episodes_done: 0,
        env_steps: 0,
        updates: 0,
        metrics_rows: 0,
        wall_s: 0.0,
        rng: (rng.state, rng.inc),
        sample_rng: (sample_rng.state, sample_rng.inc),
        update_credit: 0.0,
        nonfinite_updates: 0,
        best_throughput: None,
    };
    let eval_path = out.join("eval.csv");
    let mut evals = String::new();
    let metrics_path = out.join("metrics.csv");
    let mut metrics = String::new();
    let timing_path = out.join("timing.csv");
    let mut timing = String::new();
    if let Some(prev) = resumed {
        let dir = checkpoint_dir(out);
        super::ddpg::load_all(&dir, agent.persist())?;
        buf_a = Replay::from_bytes(&std::fs::read(dir.join("replay_a.bin"))?)?;
        buf_w = Replay::from_bytes(&std::fs::read(dir.join("replay_w.bin"))?)?;
        rng = Pcg32 {
            state: prev.rng.0,
            inc: prev.rng.1,
        };
        sample_rng = Pcg32 {
            state: prev.sample_rng.0,
            inc: prev.sample_rng.1,
        };
        let old = std::fs::read_to_string(&metrics_path).unwrap_or_default();
        for line in old.lines().take(prev.metrics_rows as usize + 1) {
            metrics.push_str(line);
            metrics.push('\n');
        }
        let old = std::fs::read_to_string(&timing_path).unwrap_or_default();
        for line in old.lines().take(prev.metrics_rows as usize + 1) {
            timing.push_str(line);
            timing.push('\n');
        }
        // Evaluations up to the checkpoint (the header, then rows by episode).
        let old = std::fs::read_to_string(&eval_path).unwrap_or_default();
        for line in old.lines() {
            let ep = line.split(',').next().and_then(|e| e.parse::<u64>().ok());
            if ep.is_none_or(|e| e <= prev.episodes_done) {
                evals.push_str(line);
                evals.push('\n');
            }
        }
        st = CheckpointState {
            args: args.clone(),
            ..prev
        };
        eprintln!(
            "resuming {} at episode {} ({} updates); unfinished episodes restart",
            out.display(),
            st.episodes_done,
            st.updates
        );
    } else {
        metrics.push_str(METRICS_HEADER);
        metrics.push('\n');
        timing.push_str(TIMING_HEADER);
        timing.push('\n');
        evals.push_str(EVAL_HEADER);
        evals.push('\n');
        if t.demo_episodes > 0 {
            let eps = collect_demos(
                &cfg,
                t.demo_episodes as usize,
                args.seed,
                &mut buf_a,
                &mut buf_w,
            )?;
            let mean = eps.iter().map(|e| e.throughput as f64).sum::<f64>() / eps.len() as f64;
            buf_a.protect();
            buf_w.protect();
            let crashed = eps.iter().filter(|e| e.crashed != 0).count();
            eprintln!(
                "AID: {} teacher demonstration episodes (noise-free {:.0}, mean {mean:.0} bit/Hz, {crashed} crashed) -> D_A {} / D_Ω {} rows",
                eps.len(),
                eps[0].throughput,
                buf_a.len(),
                buf_w.len()
            );
        }
        if t.pretrain_updates > 0 {
            ensure!(
                !buf_a.is_empty() && !buf_w.is_empty(),
                "train.pretrain_updates needs demonstrations (train.demo_episodes > 0)"
            );
            let t0 = Instant::now();
            for k in 0..t.pretrain_updates {
                let l = agent.update(&buf_a, &buf_w, t.batch as usize, &mut sample_rng);
                st.updates += 1;
                if l.nonfinite {
                    st.nonfinite_updates += 1;
                }
                if (k + 1) % 5000 == 0 {
                    eprintln!(
                        "pretrain {}/{}: critic {:.4} actor {:.4} Q_Ω {:.4} β {:.4} ({:.0} upd/s)",
                        k + 1,
                        t.pretrain_updates,
                        l.critic,
                        l.actor,
                        l.q_omega,
                        l.beta,
                        (k + 1) as f64 / t0.elapsed().as_secs_f64()
                    );
                }
            }
        }
        write_atomic(&out.join("config.toml"), cfg.to_toml().as_bytes())?;
        if t.eval_every > 0 && t.pretrain_updates > 0 {
            let wall = t_begin.elapsed().as_secs_f64();
            periodic_eval(out, agent.as_mut(), &cfg, &mut st, &mut evals, wall)?;
        }
    }

    let bar = progress.then(|| {
        let b = indicatif::ProgressBar::new(args.episodes);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} ep  {msg}  ETA {eta}",
            )
            .expect("template")
            .progress_chars("=> "),
        );
        b.set_position(st.episodes_done);
        b
    });

    env.reset();
    let mut obs = env.observe();
    let mut input = StepInput::new(n);
    let mut step_out = StepOutput::new(n, false);
    let mut pend = vec![Pending::default(); n];
    let mut losses = LossAcc::default();
    let mut last = [f32::NAN; 4];
    let start = Instant::now();
    // A resumed run continues its clock; a new one counts demonstrations and pretraining.
    let wall0 = if resume {
        st.wall_s
    } else {
        t_begin.elapsed().as_secs_f64()
    };
    let mut last_ckpt = Instant::now();
    let (mut recent_ret, mut recent_thr) = (
        std::collections::VecDeque::new(),
        std::collections::VecDeque::new(),
    );
    let steps0 = st.env_steps;
    let upd0 = st.updates;
    while st.episodes_done < args.episodes {
        let state = env.state();
        let returning: Vec<bool> = state
            .flags
            .iter()
            .map(|f| f & flags::RETURNING != 0)
            .collect();
        let warm = buf_w.len() >= t.warmup as usize;
        let (opts, units) = if warm {
            let ex = Explore {
                sigma: sigma(&t, st.episodes_done),
                option_eps: t.option_eps as f32,
            };
            agent.act(&obs, &state.prev_opt, Some(&ex), &mut rng)
        } else {
            // Warm-up: random options (TERM only where allowed) and random actions.
            let opts = (0..n)
                .map(|i| {
                    if args.algo.hierarchical() {
                        random_option(&obs[i], &mask, &mut rng)
                    } else {
                        COMM
                    }
                })
                .collect();
            let units = (0..n)
                .map(|_| std::array::from_fn(|_| rng.symmetric()))
                .collect();
            (opts, units)
        };
        for i in 0..n {
            input.options[i] = if returning[i] { TERM } else { opts[i] };
            input.actions[i] = crate::env::actions_from_unit(&spec.scenario, units[i]);
        }
        // AID (DAgger): what the teacher would have done in the states the agent visits.
        let labels = t.dagger.then(|| teacher_labels(&cfg, &spec, &state));
        env.step(&input, &mut step_out)?;
        st.env_steps += n as u64;
        let mut eval_due = false;
        for i in 0..n {
            record(
                &mut buf_a,
                &mut buf_w,
                &mut pend[i],
                &obs[i],
                &units[i],
                state.prev_opt[i],
                returning[i],
                &step_out,
                i,
                labels.as_ref().map(|l| l[i]),
            );
            if step_out.done[i] != 0 && st.episodes_done < args.episodes {
                let m = step_out.episode[i];
                st.episodes_done += 1;
                eval_due |= t.eval_every > 0 && st.episodes_done % t.eval_every as u64 == 0;
                let l = losses.take();
                for k in 0..4 {
                    if l[k].is_finite() {
                        last[k] = l[k];
                    }
                }
                let _ = writeln!(
                    metrics,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    st.episodes_done,
                    pend[i].ret,
                    pend[i].ret_opt,
                    m.throughput,
                    m.n_tau,
                    m.charges,
                    m.crashed,
                    fmt_loss(last[0]),
                    fmt_loss(last[1]),
                    fmt_loss(last[2]),
                    fmt_loss(last[3]),
                    if warm {
                        sigma(&t, st.episodes_done - 1)[0]
                    } else {
                        1.0
                    },
                    st.env_steps,
                    st.updates,
                );
                let _ = writeln!(
                    timing,
                    "{},{},{},{:.3}",
                    st.episodes_done,
                    st.env_steps,
                    st.updates,
                    wall0 + start.elapsed().as_secs_f64()
                );
                st.metrics_rows += 1;
                recent_ret.push_back(pend[i].ret as f64);
                recent_thr.push_back(m.throughput as f64);
                if recent_ret.len() > 20 {
                    recent_ret.pop_front();
                    recent_thr.pop_front();
                }
                pend[i].ret = 0.0;
                pend[i].ret_opt = 0.0;
            }
        }
        obs.clone_from(&step_out.obs);
        if warm || buf_a.len() >= t.batch as usize {
            st.update_credit += t.updates_per_step;
            while st.update_credit >= 1.0 {
                st.update_credit -= 1.0;
                let l = agent.update(&buf_a, &buf_w, t.batch as usize, &mut sample_rng);
                if l.nonfinite {
                    st.nonfinite_updates += 1;
                    if st.nonfinite_updates == 1 || st.nonfinite_updates % 1000 == 0 {
                        eprintln!(
                            "warning: {} updates with a non-finite loss (steps skipped)",
                            st.nonfinite_updates
                        );
                    }
                }
                losses.add(&l);
                st.updates += 1;
            }
        }
        if eval_due {
            let wall = wall0 + start.elapsed().as_secs_f64();
            let best = periodic_eval(out, agent.as_mut(), &cfg, &mut st, &mut evals, wall)?;
            if let (Some(b), Some(v)) = (&bar, best) {
                b.println(format!(
                    "episode {}: greedy eval {v:.0} bit/Hz (new best)",
                    st.episodes_done
                ));
            }
        }
        if let Some(b) = &bar {
            let el = start.elapsed().as_secs_f64().max(1e-9);
            let k = recent_ret.len().max(1) as f64;
            b.set_position(st.episodes_done);
            b.set_message(format!(
                "ret {:.0} thr {:.0} | {:.0} steps/s {:.1} upd/s",
                recent_ret.iter().sum::<f64>() / k,
                recent_thr.iter().sum::<f64>() / k,
                (st.env_steps - steps0) as f64 / el,
                (st.updates - upd0) as f64 / el,
            ));
        }
        let finished = st.episodes_done >= args.episodes;
        if finished || last_ckpt.elapsed().as_secs_f64() >= t.checkpoint_secs {
            st.wall_s = wall0 + start.elapsed().as_secs_f64();
            st.rng = (rng.state, rng.inc);
            st.sample_rng = (sample_rng.state, sample_rng.inc);
            write_atomic(&metrics_path, metrics.as_bytes())?;
            write_atomic(&timing_path, timing.as_bytes())?;
            write_atomic(&eval_path, evals.as_bytes())?;
            save_checkpoint(
                out,
                "checkpoint",
                agent.as_mut(),
                &st,
                Some((&buf_a, &buf_w)),
            )?;
            last_ckpt = Instant::now();
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    Ok(st)
}
