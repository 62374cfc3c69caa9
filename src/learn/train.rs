//! `airis train`: one loop for every algorithm, read top to bottom in [`train`]:
//!
//! 1. start a [`Run`] (or load one from its checkpoint, bit for bit);
//! 2. each batched step: decide (warm-up: random options held for `train.warmup_hold` slots on
//!    average and random actions until D_Ω holds `train.warmup` transitions; then the agent with
//!    per-env exploration), step every environment, record [`Transition`]s into D_A / D_Ω,
//!    write a metrics row per finished episode;
//! 3. `train.utd` gradient updates per environment step;
//! 4. periodic greedy evaluations (`train.eval_every`, best policy in `DIR/best/`) and
//!    checkpoints (every `train.checkpoint_secs` and at the end).
//!
//! Schedules count episodes finished since the policy started acting. A run asked for E episodes
//! ends with the batched step in which the E-th episode finishes and counts every episode that
//! step finishes, so a run stopped and resumed passes through exactly the states of one that ran
//! on. Same seed, N and backend (CPU) ⇒ the same `metrics.csv`, resumed or not.

use super::acting::{self, Chosen};
use super::action_head::ActionHead;
use super::features::Features;
use super::nets::{AdamState, Dev};
use super::noise;
use super::options::{random_option, Mask};
use super::replay::{da, dw, Replay};
use super::transitions::{NStep, Recorder, Transition};
use super::{build_agent, Agent, Algo, Explore, Losses};
use crate::backend::{make_backend, BackendKind};
use crate::config::{Config, TrainCfg};
use crate::env::dist::{Redraw, RedrawState, ScenarioDist};
use crate::env::runner::Runner;
use crate::env::{BatchSpec, BatchState, EpisodeMetrics, StepBackend, ACT_DIM, COMM, OBS_DIM};
use crate::io::write_atomic;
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

/// How a run starts: new, from the checkpoint in its output folder (optionally to another
/// episode count than it was started with), or forked from another run's checkpoint into a new
/// folder with some training keys changed (a staged recipe, e.g. a price raised after 1000
/// episodes).
pub enum Start<'a> {
    New {
        args: TrainArgs,
        cfg: &'a Config,
    },
    Resume {
        episodes: Option<u64>,
    },
    Fork {
        from: &'a Path,
        episodes: Option<u64>,
        sets: &'a [String],
    },
}

pub use crate::config::FORKABLE_KEYS;

/// `checkpoint/state.json`: the run's counters and arguments (also read by `airis eval`).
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
    /// Crashed scenarios of the best evaluation (`train.eval_envs` > 1: fewest crashes first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_crashes: Option<u32>,
    /// `episodes_done` when the policy started acting (warm-up over); schedules count from here.
    #[serde(default)]
    pub acting_from: Option<u64>,
    /// The run this one was forked from (`train --from`), and at which episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub forked_from: Option<(String, u64)>,
    /// How many of `train.stages` the run has entered (their sets are in `config_toml`).
    #[serde(default)]
    pub stages_done: u32,
}

/// The training loop's own state between slots (the environments and the next observations are
/// the backend's and the runner's; [`LoopFile`] adds them at a checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct LoopState {
    recorders: Vec<Recorder>,
    /// Per-env exploration level (`train.noise = "per_env"`).
    levels: Vec<f32>,
    losses: LossAcc,
    /// Last finite value of each loss (f32 bits: NaN = none yet).
    last_loss_bits: [u32; 4],
}

/// `checkpoint/loop.json`: the loop at a step boundary, with the environments' state and the next
/// decision's observations (as the learners see them) taken from the backend and the runner.
#[derive(Serialize, Deserialize)]
struct LoopFile {
    env: BatchState,
    obs: Vec<[f32; OBS_DIM]>,
    /// The scenario redraw's streams and the scenarios being flown (`env_dist`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    scenarios: Option<RedrawState>,
    #[serde(flatten)]
    lp: LoopState,
}

pub const METRICS_HEADER: &str = "episode,return,option_return,throughput,n_tau,charges,crashed,critic_loss,actor_loss,q_omega_loss,beta_loss,sigma_v_m,env_steps,updates";
/// `timing.csv` (wall-clock, so not part of the reproducible `metrics.csv`).
pub const TIMING_HEADER: &str = "episode,env_steps,updates,wall_s";
/// `eval.csv`: the periodic greedy evaluation (`train.eval_every`): `[scenario]`, or the means
/// over the validation set (`train.eval_envs`).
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

/// Mean of the finite values of each loss since the last metrics row.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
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

fn fmt_loss(v: f32) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v}")
    }
}

pub fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// A warm-up option: COMM, except that a uniformly random allowed option is taken with
/// probability 1/`hold` per slot, so random CHARGE/TERM decisions interrupt tours that run their
/// course (a new random option every slot means CHARGE half the time, and most warm-up
/// episodes then end before the second GN). CT-MADDPG (P1) always asks for COMM.
pub fn warmup_option(
    algo: Algo,
    o: &[f32; OBS_DIM],
    mask: &Mask,
    hold: f64,
    rng: &mut Pcg32,
) -> u32 {
    if !algo.hierarchical() {
        return COMM;
    }
    if hold <= 1.0 || (rng.uniform() as f64) < 1.0 / hold {
        random_option(o, mask, rng)
    } else {
        COMM
    }
}

/// Per-slot state of a run's loop plus the text of its CSV files.
pub struct Run {
    pub args: TrainArgs,
    pub cfg: Config,
    pub st: CheckpointState,
    out: PathBuf,
    spec: BatchSpec,
    env: Box<dyn StepBackend>,
    runner: Runner,
    agent: Box<dyn Agent>,
    buf_a: Replay,
    buf_w: Replay,
    rng: Pcg32,
    sample_rng: Pcg32,
    lp: LoopState,
    mask: Mask,
    head: ActionHead,
    metrics: String,
    timing: String,
    evals: String,
}

impl Run {
    /// A new run into `out` (written only from the first checkpoint on).
    pub fn new(args: TrainArgs, cfg: &Config, kind: BackendKind, out: &Path) -> Result<Run> {
        ensure!(args.envs >= 1, "--envs must be at least 1");
        let cfg = effective_config(args.algo, cfg);
        cfg.check_trainable("the training config")?;
        let t = &cfg.train;
        let spec = BatchSpec::of_config(&cfg, args.envs, args.seed);
        let mut env = make_backend(kind, spec.clone())?;
        env.reset();
        let dev = Dev::seed_from_u64(args.seed);
        let agent = build_agent(args.algo, &cfg, &dev)?;
        let mut rng = Pcg32::for_env(args.seed, 0x7a11);
        let sample_rng = Pcg32::for_env(args.seed, 0x5a3b);
        let levels = if noise::per_env(t) {
            (0..args.envs)
                .map(|_| noise::draw_level(t, &mut rng))
                .collect()
        } else {
            vec![1.0; args.envs]
        };
        let runner = training_runner(&cfg, env.as_mut(), training_redraw(&cfg, &args))?;
        let lp = LoopState {
            recorders: vec![Recorder::default(); args.envs],
            levels,
            losses: LossAcc::default(),
            last_loss_bits: [f32::NAN.to_bits(); 4],
        };
        let st = CheckpointState {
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
            best_crashes: None,
            acting_from: None,
            forked_from: None,
            stages_done: 0,
        };
        Ok(Run {
            mask: super::maddpoc::mask_of(&cfg, args.algo != Algo::MaddpocNm),
            head: ActionHead::of(&cfg.train),
            buf_a: Replay::new(da::WIDTH, t.buffer as usize),
            buf_w: Replay::new(dw::WIDTH, t.buffer as usize),
            metrics: format!("{METRICS_HEADER}\n"),
            timing: format!("{TIMING_HEADER}\n"),
            evals: format!("{EVAL_HEADER}\n"),
            out: out.to_path_buf(),
            args,
            cfg,
            st,
            spec,
            env,
            runner,
            agent,
            rng,
            sample_rng,
            lp,
        })
    }

    /// The run in `src` as of its last checkpoint, continued into `out` (`src` itself, or a
    /// fork's new folder with the training keys `sets` changed) to `episodes` (default: the
    /// count it was started with).
    pub fn resume(
        src: &Path,
        out: &Path,
        kind: BackendKind,
        episodes: Option<u64>,
        sets: &[String],
    ) -> Result<Run> {
        let (dir, st) = load_state(src)?;
        ensure!(
            dir == checkpoint_dir(src),
            "{} is not a training output folder with a checkpoint/",
            src.display()
        );
        let parent = config_from_state(&st)?;
        let cfg = if sets.is_empty() {
            parent
        } else {
            let cfg = config_of_run_with(&st.config_toml, st.args.envs, sets)?;
            check_forkable(&parent, &cfg)?;
            cfg
        };
        let mut args = st.args.clone();
        if let Some(e) = episodes {
            args.episodes = e;
        }
        let mut run = Run::new(args.clone(), &cfg, kind, out)?;
        super::ddpg::load_all(&dir, run.agent.persist())?;
        load_optimizers(&dir, run.agent.as_mut())?;
        run.buf_a = Replay::from_bytes(&std::fs::read(dir.join("replay_a.bin"))?)?;
        run.buf_w = Replay::from_bytes(&std::fs::read(dir.join("replay_w.bin"))?)?;
        let lp_path = dir.join("loop.json");
        let saved: LoopFile = serde_json::from_str(
            &std::fs::read_to_string(&lp_path)
                .with_context(|| format!("reading {}", lp_path.display()))?,
        )
        .with_context(|| format!("parsing {}", lp_path.display()))?;
        // The scenarios and the env state first: the runner reads each env's option and
        // return flag from the state it is built over.
        let mut redraw = training_redraw(&run.cfg, &run.args);
        match (&mut redraw, &saved.scenarios) {
            (Some(r), Some(s)) => r.restore(s, run.env.as_mut())?,
            (None, None) => {}
            _ => bail!(
                "{}: the checkpoint and the config disagree on env_dist.enabled",
                lp_path.display()
            ),
        }
        run.env.restore(&saved.env)?;
        run.runner = training_runner(&run.cfg, run.env.as_mut(), redraw)?.with_obs(saved.obs)?;
        run.lp = saved.lp;
        run.rng = Pcg32 {
            state: st.rng.0,
            inc: st.rng.1,
        };
        run.sample_rng = Pcg32 {
            state: st.sample_rng.0,
            inc: st.sample_rng.1,
        };
        let rows = st.metrics_rows as usize + 1;
        let keep = |name: &str, rows: usize| -> String {
            let old = std::fs::read_to_string(src.join(name)).unwrap_or_default();
            old.lines().take(rows).map(|l| format!("{l}\n")).collect()
        };
        run.metrics = keep("metrics.csv", rows);
        run.timing = keep("timing.csv", rows);
        // Evaluations up to the checkpoint (the header, then rows by episode).
        let old = std::fs::read_to_string(src.join("eval.csv")).unwrap_or_default();
        run.evals = old
            .lines()
            .filter(|l| {
                let ep = l.split(',').next().and_then(|e| e.parse::<u64>().ok());
                ep.is_none_or(|e| e <= st.episodes_done)
            })
            .map(|l| format!("{l}\n"))
            .collect();
        run.st = if src == out {
            CheckpointState { args, ..st }
        } else {
            // A fork keeps the parent's counters, clock and curves; its best/ is its own.
            CheckpointState {
                args,
                config_toml: run.cfg.to_toml(),
                best_throughput: None,
                best_crashes: None,
                forked_from: Some((src.display().to_string(), st.episodes_done)),
                ..st
            }
        };
        Ok(run)
    }

    /// The sets of the `train.stages` that are due (their episode reached, not yet entered), and
    /// the count entered once they are.
    fn due_stages(&self) -> (Vec<String>, u32) {
        let stages = self.cfg.train.stage_list();
        let due: Vec<String> = stages
            .iter()
            .skip(self.st.stages_done as usize)
            .take_while(|s| s.at <= self.st.episodes_done)
            .map(|s| s.set.clone())
            .collect();
        let done = self.st.stages_done + due.len() as u32;
        (due, done)
    }

    /// Enters the stages that are due: a checkpoint, then the run resumed in place with their
    /// sets, which is what a `train --from` fork of that checkpoint does (so a staged run is its
    /// chain of forks bit for bit); the run keeps its folder, curves and `best/` (chosen anew
    /// from there on when the stage changes the validation set, as a fork's is).
    fn enter_due_stages(mut self, kind: BackendKind, wall: f64) -> Result<Run> {
        let (sets, done) = self.due_stages();
        if sets.is_empty() {
            return Ok(self);
        }
        self.checkpoint(wall)?;
        let out = self.out.clone();
        let mut next = Run::resume(&out, &out, kind, Some(self.args.episodes), &sets)?;
        next.st.config_toml = next.cfg.to_toml();
        next.st.stages_done = done;
        // Scores on another validation set do not compare: best/ starts over, as in a fork.
        let (a, b) = (&self.cfg.train, &next.cfg.train);
        if (a.eval_envs, a.eval_canonical) != (b.eval_envs, b.eval_canonical) {
            next.st.best_throughput = None;
            next.st.best_crashes = None;
        }
        write_atomic(&out.join("config.toml"), next.st.config_toml.as_bytes())?;
        eprintln!(
            "train.stages: from episode {} on, {}",
            next.st.episodes_done,
            sets.join(" ")
        );
        Ok(next)
    }

    fn n_step(&self) -> NStep {
        NStep::of(&self.cfg)
    }

    /// Options and unit actions of every environment for the runner's next decision.
    fn decide(&mut self) -> (Vec<u32>, Vec<[f32; ACT_DIM]>) {
        let t = &self.cfg.train;
        let n = self.args.envs;
        let next = self.runner.next();
        if self.buf_w.len() < t.warmup as usize {
            let (algo, hold) = (self.args.algo, t.warmup_hold);
            let opts = (0..n)
                .map(|i| warmup_option(algo, &next.obs[i], &self.mask, hold, &mut self.rng))
                .collect();
            let units = (0..n)
                .map(|_| std::array::from_fn(|_| self.rng.symmetric()))
                .collect();
            return (opts, units);
        }
        let acting_from = *self.st.acting_from.get_or_insert(self.st.episodes_done);
        let (sigma, option_eps) =
            noise::levels(t, self.st.episodes_done - acting_from, &self.lp.levels);
        let ex = Explore {
            sigma,
            option_eps,
            wraps: self.head.wraps(),
            joint: t.joint_noise as f32,
        };
        self.agent
            .act(&next.obs, &next.prev_option, Some(&ex), &mut self.rng)
    }

    /// The metrics row of an episode that env `i` just finished.
    fn episode_row(&mut self, i: usize, m: &EpisodeMetrics, wall: f64) {
        let st = &mut self.st;
        st.episodes_done += 1;
        let l = self.lp.losses.take();
        for (k, v) in l.iter().enumerate() {
            if v.is_finite() {
                self.lp.last_loss_bits[k] = v.to_bits();
            }
        }
        let last = self.lp.last_loss_bits.map(f32::from_bits);
        let sigma_v = match st.acting_from {
            None => 1.0,
            Some(_) if noise::per_env(&self.cfg.train) => {
                noise::sigma0(&self.cfg.train)[0] * self.lp.levels[i]
            }
            Some(a) => noise::sigma(&self.cfg.train, st.episodes_done - 1 - a)[0],
        };
        let rec = &self.lp.recorders[i];
        let _ = writeln!(
            self.metrics,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            st.episodes_done,
            rec.ret,
            rec.ret_opt,
            m.throughput,
            m.n_tau,
            m.charges,
            m.crashed,
            fmt_loss(last[0]),
            fmt_loss(last[1]),
            fmt_loss(last[2]),
            fmt_loss(last[3]),
            sigma_v,
            st.env_steps,
            st.updates,
        );
        let _ = writeln!(
            self.timing,
            "{},{},{},{wall:.3}",
            st.episodes_done, st.env_steps, st.updates
        );
        st.metrics_rows += 1;
    }

    /// `train.utd` updates per environment step of this batched step.
    fn update(&mut self) {
        let t = &self.cfg.train;
        let warm = self.buf_w.len() >= t.warmup as usize;
        if !(warm || self.buf_a.len() >= t.batch as usize) {
            return;
        }
        self.st.update_credit += t.utd * self.args.envs as f64;
        let batch = t.batch as usize;
        let (agent, st, lp) = (&mut self.agent, &mut self.st, &mut self.lp);
        let (buf_a, buf_w, rng) = (&self.buf_a, &self.buf_w, &mut self.sample_rng);
        // The pool's other threads poll between the updates' parallel parts instead of sleeping.
        super::busy_pool::with_busy_pool(|| {
            while st.update_credit >= 1.0 {
                st.update_credit -= 1.0;
                let l = agent.update(buf_a, buf_w, batch, rng);
                if l.nonfinite {
                    st.nonfinite_updates += 1;
                    if st.nonfinite_updates == 1 || st.nonfinite_updates % 1000 == 0 {
                        eprintln!(
                            "warning: {} updates with a non-finite loss (steps skipped)",
                            st.nonfinite_updates
                        );
                    }
                }
                lp.losses.add(&l);
                st.updates += 1;
            }
        });
    }

    /// Writes the CSV files and the checkpoint (networks, optimisers, replay, loop state).
    fn checkpoint(&mut self, wall: f64) -> Result<()> {
        self.st.wall_s = wall;
        self.st.rng = (self.rng.state, self.rng.inc);
        self.st.sample_rng = (self.sample_rng.state, self.sample_rng.inc);
        write_atomic(&self.out.join("metrics.csv"), self.metrics.as_bytes())?;
        write_atomic(&self.out.join("timing.csv"), self.timing.as_bytes())?;
        write_atomic(&self.out.join("eval.csv"), self.evals.as_bytes())?;
        let scenarios = self.runner.redraw_mut().map(|r| r.save(self.env.spec()));
        let lp = serde_json::to_string(&LoopFile {
            env: self.env.state()?,
            obs: self.runner.next().obs.clone(),
            scenarios,
            lp: self.lp.clone(),
        })?;
        save_checkpoint(
            &self.out,
            "checkpoint",
            self.agent.as_mut(),
            &self.st,
            Some((&self.buf_a, &self.buf_w, &lp)),
        )
    }

    /// One greedy episode on each scenario of the validation set (CPU): `[scenario]`, or with
    /// `train.eval_envs` > 1 and `env_dist` that many fixed draws of the training distribution
    /// (`train.eval_canonical` of them on the canonical layout when it is set).
    /// Appends the row to `eval.csv` (means over the set, `crashed` the number of crashed
    /// scenarios) and, when it is the best so far, saves the policy to `out/best/`: one scenario
    /// must fly crash-free and beat the best throughput; a set is ranked by fewest crashes, then
    /// mean throughput.
    fn evaluate(&mut self, wall: f64) -> Result<Option<f32>> {
        let n = self.cfg.train.eval_envs.max(1) as usize;
        let spec = match ScenarioDist::of(&self.cfg) {
            Some(d) if n > 1 => {
                let share = self.cfg.train.eval_canonical;
                let d = if share >= 0.0 {
                    d.with_canonical(share as f32)
                } else {
                    d
                };
                d.spec(&self.cfg, n, validation_seed(self.args.seed)).0
            }
            _ => BatchSpec::uniform(&self.cfg, n, self.args.seed),
        };
        let (res, _) = super::eval::rollout(
            self.agent.as_mut(),
            &self.cfg,
            spec,
            BackendKind::Cpu,
            false,
            self.args.seed,
        )?;
        let eps = &res.episodes;
        let k = eps.len() as f64;
        let mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| eps.iter().map(f).sum::<f64>() / k;
        let thr = mean(&|m| m.throughput as f64) as f32;
        let crashes = eps.iter().filter(|m| m.crashed != 0).count() as u32;
        let st = &mut self.st;
        let fmt = |v: f64| {
            if n == 1 {
                format!("{}", v as f32)
            } else {
                format!("{v:.3}")
            }
        };
        let _ = writeln!(
            self.evals,
            "{},{},{},{},{},{},{},{},{},{:.3}",
            st.episodes_done,
            st.env_steps,
            st.updates,
            thr,
            fmt(mean(&|m| m.n_tau as f64)),
            fmt(mean(&|m| m.charges as f64)),
            crashes,
            mean(&|m| m.e_m_pct()),
            mean(&|m| m.e_a_pct()),
            wall
        );
        write_atomic(&self.out.join("eval.csv"), self.evals.as_bytes())?;
        let better = if n == 1 {
            crashes == 0 && st.best_throughput.is_none_or(|b| thr > b)
        } else {
            match (st.best_crashes, st.best_throughput) {
                (Some(c), Some(b)) => crashes < c || (crashes == c && thr > b),
                _ => true,
            }
        };
        if better {
            st.best_throughput = Some(thr);
            st.best_crashes = (n > 1).then_some(crashes);
            st.wall_s = wall;
            save_checkpoint(&self.out, "best", self.agent.as_mut(), st, None)?;
            return Ok(Some(thr));
        }
        Ok(None)
    }

    /// The labelled aids before interaction: teacher demonstrations and pretraining on them.
    fn prefill_with_aids(&mut self, wall: impl Fn() -> f64) -> Result<()> {
        let t = self.cfg.train.clone();
        if t.demo_episodes > 0 {
            let eps = super::aids::collect_demos(
                &self.cfg,
                t.demo_episodes as usize,
                self.args.seed,
                &mut self.buf_a,
                &mut self.buf_w,
            )?;
            let mean = eps.iter().map(|e| e.throughput as f64).sum::<f64>() / eps.len() as f64;
            self.buf_a.protect();
            self.buf_w.protect();
            let crashed = eps.iter().filter(|e| e.crashed != 0).count();
            eprintln!(
                "AID: {} teacher demonstration episodes (noise-free {:.0}, mean {mean:.0} bit/Hz, {crashed} crashed) -> D_A {} / D_Ω {} rows",
                eps.len(),
                eps[0].throughput,
                self.buf_a.len(),
                self.buf_w.len()
            );
        }
        if t.pretrain_updates > 0 {
            ensure!(
                !self.buf_a.is_empty() && !self.buf_w.is_empty(),
                "train.pretrain_updates needs demonstrations (train.demo_episodes > 0)"
            );
            for _ in 0..t.pretrain_updates {
                let l = self.agent.update(
                    &self.buf_a,
                    &self.buf_w,
                    t.batch as usize,
                    &mut self.sample_rng,
                );
                self.st.updates += 1;
                self.st.nonfinite_updates += l.nonfinite as u64;
            }
            if t.eval_every > 0 {
                self.evaluate(wall())?;
            }
        }
        Ok(())
    }
}

/// Runs (or continues) a training run into `out`.
pub fn train(
    start: Start<'_>,
    kind: BackendKind,
    out: &Path,
    progress: bool,
) -> Result<CheckpointState> {
    // The whole run inside one rayon pool of the usual size (RAYON_NUM_THREADS, else every
    // core): the learners' products are then called from a pool thread, which hands work to the
    // other threads without the cold injection and wake-up of a call from outside the pool
    // (docs/PERFORMANCE.md, "The learner"). The same threads do the same work, so every bit of
    // the run is as it was.
    let pool = rayon::ThreadPoolBuilder::new()
        .build()
        .context("building the thread pool")?;
    pool.install(|| train_in_pool(start, kind, out, progress))
}

fn train_in_pool(
    start: Start<'_>,
    kind: BackendKind,
    out: &Path,
    progress: bool,
) -> Result<CheckpointState> {
    // Wall time counts demonstrations and pretraining too (time to solution); a resumed run
    // continues its clock.
    let t_begin = Instant::now();
    let mut run = match start {
        Start::New { args, cfg } => Run::new(args, cfg, kind, out)?,
        Start::Resume { episodes } => {
            let r = Run::resume(out, out, kind, episodes, &[])?;
            eprintln!(
                "resuming {} at episode {} ({} updates)",
                out.display(),
                r.st.episodes_done,
                r.st.updates
            );
            r
        }
        Start::Fork {
            from,
            episodes,
            sets,
        } => {
            ensure!(
                from != out,
                "train --from needs a new --out folder (to continue {} itself, use --resume)",
                from.display()
            );
            let r = Run::resume(from, out, kind, episodes, sets)?;
            eprintln!(
                "forking {} at episode {} ({} updates) into {}",
                from.display(),
                r.st.episodes_done,
                r.st.updates,
                out.display()
            );
            std::fs::create_dir_all(out)?;
            write_atomic(&out.join("config.toml"), r.cfg.to_toml().as_bytes())?;
            r
        }
    };
    let wall0 = run.st.wall_s;
    let wall = || wall0 + t_begin.elapsed().as_secs_f64();
    std::fs::create_dir_all(out)?;
    if run.st.env_steps == 0 && run.st.updates == 0 {
        write_atomic(&out.join("config.toml"), run.cfg.to_toml().as_bytes())?;
        run.prefill_with_aids(wall)?;
    }
    // A resumed run killed between a stage's checkpoint and its start enters it now.
    run = run.enter_due_stages(kind, wall())?;
    let stages = run.cfg.train.stage_list();
    for (i, s) in stages.iter().enumerate().skip(run.st.stages_done as usize) {
        if s.at >= run.args.episodes {
            eprintln!(
                "warning: train.stages[{i}] ({}) starts at episode {}, not before the run's end \
                 ({} episodes): it is not reached",
                s.set, s.at, run.args.episodes
            );
        }
    }
    let mut t: TrainCfg = run.cfg.train.clone();
    let n = run.args.envs;
    let bar = progress.then(|| progress_bar(run.args.episodes, run.st.episodes_done));
    let mut last_ckpt = Instant::now();
    let (steps0, upd0) = (run.st.env_steps, run.st.updates);
    let mut recent_thr = std::collections::VecDeque::new();
    let dagger = t.dagger;
    while run.st.episodes_done < run.args.episodes {
        // 1. Decide (the runner makes returning envs execute TERM whatever is asked). Only the
        // DAgger labels need the teacher, which plans on the state.
        let labels = if dagger {
            let (spec, state) = run.env.state_view()?;
            Some(super::aids::teacher_labels(
                &run.cfg,
                spec,
                &state,
                &run.runner.next().obs,
            ))
        } else {
            None
        };
        let (opts, units) = run.decide();
        // 2. Step and record.
        let ns = run.n_step();
        let mut chosen = Chosen {
            options: &opts,
            units: &units,
            head: run.head,
            scenario: &run.spec.scenario,
        };
        let slot = run.runner.step(run.env.as_mut(), &mut chosen)?;
        let mut finished: Vec<(usize, EpisodeMetrics)> = Vec::new();
        for i in 0..n {
            let tr = Transition::of_slot(&slot, i, units[i], labels.as_ref().map(|l| l[i]));
            run.lp.recorders[i].record(&tr, ns, &mut run.buf_a, &mut run.buf_w);
            if tr.done {
                finished.push((i, slot.out.episode[i]));
            }
        }
        run.st.env_steps += n as u64;
        let mut eval_due = false;
        for (i, m) in finished {
            run.episode_row(i, &m, wall());
            run.lp.recorders[i].end_episode();
            if noise::per_env(&t) {
                run.lp.levels[i] = noise::draw_level(&t, &mut run.rng);
            }
            eval_due |= t.eval_every > 0 && run.st.episodes_done % t.eval_every as u64 == 0;
            recent_thr.push_back(m.throughput as f64);
            if recent_thr.len() > 20 {
                recent_thr.pop_front();
            }
        }
        // 3. Learn.
        run.update();
        // 4. Evaluate, report, checkpoint.
        if eval_due {
            let best = run.evaluate(wall())?;
            if let (Some(b), Some(v)) = (&bar, best) {
                b.println(format!(
                    "episode {}: greedy eval {v:.0} bit/Hz (new best)",
                    run.st.episodes_done
                ));
            }
        }
        if let Some(b) = &bar {
            let el = (wall() - wall0).max(1e-9);
            let k = recent_thr.len().max(1) as f64;
            b.set_position(run.st.episodes_done);
            b.set_message(format!(
                "thr {:.0} | {:.0} steps/s {:.1} upd/s",
                recent_thr.iter().sum::<f64>() / k,
                (run.st.env_steps - steps0) as f64 / el,
                (run.st.updates - upd0) as f64 / el,
            ));
        }
        let finished = run.st.episodes_done >= run.args.episodes;
        if finished || last_ckpt.elapsed().as_secs_f64() >= t.checkpoint_secs {
            run.checkpoint(wall())?;
            last_ckpt = Instant::now();
        }
        if !finished && !run.due_stages().0.is_empty() {
            run = run.enter_due_stages(kind, wall())?;
            t = run.cfg.train.clone();
            last_ckpt = Instant::now();
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    Ok(run.st)
}

/// The training batch's scenario redraw at every reset, when the config has an `env_dist` (its
/// streams continue after the batch's first draws, [`BatchSpec::of_config`]).
fn training_redraw(cfg: &Config, args: &TrainArgs) -> Option<Redraw> {
    ScenarioDist::of(cfg).map(|d| Redraw::new(d, args.envs, args.seed))
}

/// The episode runner of a training batch over `env` as it is now: the learners' view and the
/// redraw. It reads each env's option and return flag from the env's state, so a resumed run
/// builds it after restoring that state.
fn training_runner(
    cfg: &Config,
    env: &mut dyn StepBackend,
    redraw: Option<Redraw>,
) -> Result<Runner> {
    let view = acting::view(Features::of(&cfg.train));
    let runner = Runner::new(env, false)?.with_view(env, view);
    Ok(match redraw {
        Some(r) => runner.with_redraw(r),
        None => runner,
    })
}

/// The seed of the periodic evaluation's scenarios: fixed per run, apart from the training
/// batch's streams (which use the run's seed), and never a held-out layout (the draws come from
/// the training distribution).
pub fn validation_seed(seed: u64) -> u64 {
    seed ^ 0x0a11_da7e
}

fn progress_bar(len: u64, pos: u64) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} ep  {msg}  ETA {eta}",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    b.set_position(pos);
    b
}

/// Writes the networks, `state.json` and (optionally) the optimisers, replay buffers and loop
/// state to `out/name/`, atomically: the previous copy stays intact until the new one is
/// complete.
fn save_checkpoint(
    out: &Path,
    name: &str,
    agent: &mut dyn Agent,
    st: &CheckpointState,
    resumable: Option<(&Replay, &Replay, &str)>,
) -> Result<()> {
    let dir = out.join(name);
    let tmp = out.join(format!("{name}.tmp"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    super::ddpg::save_all(&tmp, agent.persist())?;
    if let Some((buf_a, buf_w, lp)) = resumable {
        for (k, s) in agent.optimizers() {
            std::fs::write(tmp.join(format!("{k}.adam")), s.to_bytes())?;
        }
        std::fs::write(tmp.join("replay_a.bin"), buf_a.to_bytes())?;
        std::fs::write(tmp.join("replay_w.bin"), buf_w.to_bytes())?;
        std::fs::write(tmp.join("loop.json"), lp)?;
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

fn load_optimizers(dir: &Path, agent: &mut dyn Agent) -> Result<()> {
    for (k, s) in agent.optimizers() {
        let p = dir.join(format!("{k}.adam"));
        *s = AdamState::from_bytes(
            &std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?,
        )
        .with_context(|| format!("reading {}", p.display()))?;
    }
    Ok(())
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

/// Parses a checkpoint's config text. Checkpoints written before `train.utd` replaced
/// `train.updates_per_step` (updates per *batched* step) are read with the equivalent UTD.
pub fn config_from_state(st: &CheckpointState) -> Result<Config> {
    config_of_run(&st.config_toml, st.args.envs)
}

/// The config a training run saved (its `config.toml` or `state.json`'s copy), keys of older
/// versions migrated: `train.updates_per_step` (per batched step of `envs` environments) becomes
/// `train.utd` (per environment step).
pub fn config_of_run(saved: &str, envs: usize) -> Result<Config> {
    config_of_run_with(saved, envs, &[])
}

/// [`config_of_run`] with `--set KEY=VALUE` overrides on top.
pub fn config_of_run_with(saved: &str, envs: usize, sets: &[String]) -> Result<Config> {
    let mut text = saved.to_string();
    let mut table: toml::Table = text.parse().context("parsing the checkpoint's config")?;
    if let Some(train) = table.get_mut("train").and_then(|t| t.as_table_mut()) {
        if let Some(v) = train.remove("updates_per_step") {
            let per_step = v
                .as_float()
                .or(v.as_integer().map(|i| i as f64))
                .unwrap_or(1.0);
            train.insert(
                "utd".into(),
                toml::Value::Float(per_step / envs.max(1) as f64),
            );
            text = toml::to_string(&table)?;
        }
    }
    Ok(Config::load_text(
        Some(("the checkpoint's config", &text)),
        sets,
    )?)
}

/// Refuses a fork whose config differs from its parent's in a key outside [`FORKABLE_KEYS`].
fn check_forkable(parent: &Config, fork: &Config) -> Result<()> {
    let (a, b): (toml::Table, toml::Table) = (
        toml::from_str(&parent.to_toml())?,
        toml::from_str(&fork.to_toml())?,
    );
    for (section, ta) in &a {
        let (Some(ta), Some(tb)) = (ta.as_table(), b.get(section).and_then(|t| t.as_table()))
        else {
            continue;
        };
        for (key, va) in ta {
            let dotted = format!("{section}.{key}");
            if tb.get(key) != Some(va) && !FORKABLE_KEYS.contains(&dotted.as_str()) {
                bail!(
                    "train --from cannot change {dotted} (from {va} to {}): it changes the \
                     networks, the buffers or the scenario; a fork may change {}",
                    tb.get(key).map(|v| v.to_string()).unwrap_or_default(),
                    FORKABLE_KEYS.join(", ")
                );
            }
        }
    }
    Ok(())
}
