//! Parameter sweeps over the paper's Section V grids (`airis sweep`).
//!
//! A sweep is a list of **jobs**, one per (algorithm, scenario, E_Mmax, E_Amax, layout), in a
//! fixed order (algorithms, then scenarios, then layouts, then energies). `--shard i/n` runs the
//! jobs whose index is i mod n; [`merge`] puts the shards of one sweep back together, and the
//! merged `results.csv` / `results.json` are byte for byte those of the unsharded run (every
//! job's result depends on the job alone, not on which other jobs share its batch).
//!
//! * `heuristic`, `teacher` and `random` jobs run in-process, all jobs of a scenario in **one batched CPU
//!   simulation** whose per-environment parameters ([`EnvParams`]) and layout table cover the
//!   grid. A random job runs `random.episodes` environments, each with its own stream
//!   `Pcg32::for_env(sweep.seed, job << 20 | replicate)`; its row holds the means.
//! * learned algorithms run as subprocesses of this binary (or of `$AIRIS_EXE`):
//!   `train --algo A --config POINT.toml --envs N --episodes M --seed S --out DIR/train/JOB`,
//!   then `eval --checkpoint DIR/train/JOB[/best] --episodes E --out DIR/train/JOB/eval` (`/best`
//!   with `train.checkpoint = "best"`), whose
//!   `summary.json` gives the row; `metrics.csv` stays for the report's reward curves.
//!
//! Output directory: `results.csv`, `results.json` (the rows), `sweep.toml` (the sweep file as
//! given), `base.toml` (the resolved base config), `manifest.json` (shard, jobs, wall time),
//! `trajectories/JOB.csv` (the rollout format) with `trajectories/JOB.json` (GN layout, station,
//! area) for the energy points named in `grid.trajectories`, and `train/JOB/` for learned jobs.

pub mod cli;
pub mod spec;

use crate::config::Config;
use crate::env::cpu::CpuBackend;
use crate::env::{
    BatchSpec, EnvParams, EpisodeMetrics, LayoutTable, StepBackend, StepInput, StepOutput,
};
use crate::io::write_atomic;
use crate::policy::{heuristic, random, teacher, PolicyKind};
use crate::rng::Pcg32;
use crate::rollout::{max_episode_slots, trajectory_csv, TrajectoryRow};
use crate::scenario::{Layout, Scenario};
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use spec::{ScenarioKind, SweepSpec, BUILTIN};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// A GN layout of the grid: the base config's, or K seeded random points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayoutId {
    Base,
    Random { k: u32, seed: u64 },
}

impl LayoutId {
    /// "base" or "s<seed>" (the `layout` column).
    pub fn tag(self) -> String {
        match self {
            LayoutId::Base => "base".into(),
            LayoutId::Random { seed, .. } => format!("s{seed}"),
        }
    }
}

/// One job of the sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    pub index: usize,
    pub algorithm: String,
    pub scenario: ScenarioKind,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub layout: LayoutId,
    /// Number of GNs of the layout.
    pub k: u32,
    /// Write this job's trajectory.
    pub trajectory: bool,
}

impl Job {
    /// A file-name-safe unique key, e.g. `heuristic_P2_em35000_ea15000_k10_base`.
    pub fn key(&self) -> String {
        format!(
            "{}_{}_em{}_ea{}_k{}_{}",
            self.algorithm,
            self.scenario.name(),
            self.e_mmax,
            self.e_amax,
            self.k,
            self.layout.tag()
        )
    }
}

/// The grid's layouts, in job order.
pub fn layouts(spec: &SweepSpec) -> Vec<LayoutId> {
    if spec.k.is_empty() {
        return vec![LayoutId::Base];
    }
    spec.k
        .iter()
        .flat_map(|&k| {
            spec.layout_seeds
                .iter()
                .map(move |&seed| LayoutId::Random { k, seed })
        })
        .collect()
}

/// Every job of the sweep, in order.
pub fn jobs(spec: &SweepSpec) -> Vec<Job> {
    let mut out = Vec::new();
    let lays = layouts(spec);
    for algo in &spec.algorithms {
        for &scenario in &spec.scenarios {
            for (li, &layout) in lays.iter().enumerate() {
                for e in &spec.energy {
                    out.push(Job {
                        index: out.len(),
                        algorithm: algo.clone(),
                        scenario,
                        e_mmax: e[0],
                        e_amax: e[1],
                        layout,
                        k: match layout {
                            LayoutId::Base => spec.base.scenario.k,
                            LayoutId::Random { k, .. } => k,
                        },
                        trajectory: li == 0 && spec.trajectories.contains(e),
                    });
                }
            }
        }
    }
    out
}

/// The full config of a job's grid point.
pub fn point_config(spec: &SweepSpec, job: &Job) -> Result<Config> {
    let mut cfg = spec.base.clone();
    cfg.scenario.charging = job.scenario.charging();
    cfg.scenario.e_mmax = job.e_mmax;
    cfg.scenario.e_amax = job.e_amax;
    if let LayoutId::Random { k, seed } = job.layout {
        cfg.scenario.k = k;
        cfg.scenario.gn_layout = vec![];
        cfg.scenario.gn_seed = seed;
    }
    cfg.validate()
        .with_context(|| format!("{}: grid point {}", spec.source, job.key()))?;
    Ok(cfg)
}

/// `--shard i/n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let bad = || format!("--shard {s:?}: expected i/n with 0 ≤ i < n, e.g. 0/8");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };
    pub fn owns(&self, job: usize) -> bool {
        job % self.count == self.index
    }
}

/// One row of `results.csv` / `results.json`: a job's result at its grid point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResultRow {
    pub job: usize,
    pub algorithm: String,
    pub scenario: String,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub k: u32,
    /// "base" (the base config's layout) or "s<seed>" (K seeded random points).
    pub layout: String,
    /// Episodes behind the row (means over them).
    pub episodes: u32,
    pub n_tau: f64,
    pub charges: f64,
    pub e_m_pct: f64,
    pub e_a_pct: f64,
    /// Accumulated throughput [bit/Hz] (mean).
    pub throughput: f64,
    /// Standard deviation of the throughput over the episodes (0 for one episode).
    pub throughput_std: f64,
    /// throughput / (E_Mmax + E_Amax) [bit/Hz/J].
    pub energy_efficiency: f64,
    /// Fraction of the episodes in which a UAV ran out of energy.
    pub crashed: f64,
    /// Episode return Σ r (the agents' shared reward, MODEL.md §4), mean over the episodes; the
    /// level a learned curve's `return` column is compared with. None for learned rows (their
    /// curves are in `metrics.csv`).
    pub episode_return: Option<f64>,
    /// Trajectory file (relative to the sweep directory), if written.
    pub trajectory: String,
    /// Training directory (relative), for learned algorithms.
    pub run_dir: String,
}

impl ResultRow {
    /// The job's identity columns; no episodes, no metrics, no files yet.
    fn of_job(job: &Job, k: u32) -> ResultRow {
        ResultRow {
            job: job.index,
            algorithm: job.algorithm.clone(),
            scenario: job.scenario.name().into(),
            e_mmax: job.e_mmax,
            e_amax: job.e_amax,
            k,
            layout: job.layout.tag(),
            episodes: 0,
            n_tau: 0.0,
            charges: 0.0,
            e_m_pct: 0.0,
            e_a_pct: 0.0,
            throughput: 0.0,
            throughput_std: 0.0,
            energy_efficiency: 0.0,
            crashed: 0.0,
            episode_return: None,
            trajectory: String::new(),
            run_dir: String::new(),
        }
    }
}

pub const RESULTS_HEADER: &str = "job,algorithm,scenario,e_mmax,e_amax,k,layout,episodes,n_tau,charges,e_m_pct,e_a_pct,throughput,throughput_std,energy_efficiency,crashed,episode_return,trajectory,run_dir";

pub fn results_csv(rows: &[ResultRow]) -> String {
    let mut s = String::from(RESULTS_HEADER);
    s.push('\n');
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.job,
            r.algorithm,
            r.scenario,
            r.e_mmax,
            r.e_amax,
            r.k,
            r.layout,
            r.episodes,
            r.n_tau,
            r.charges,
            r.e_m_pct,
            r.e_a_pct,
            r.throughput,
            r.throughput_std,
            r.energy_efficiency,
            r.crashed,
            r.episode_return.map(|v| v.to_string()).unwrap_or_default(),
            r.trajectory,
            r.run_dir
        );
    }
    s
}

/// `results.json`: the sweep's name and its rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Results {
    pub sweep: String,
    pub rows: Vec<ResultRow>,
}

/// `manifest.json`: which shard of which sweep a directory holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub sweep: String,
    /// FNV-1a hash of the sweep file's text: shards of one sweep share it.
    pub sweep_hash: String,
    pub shard: Option<Shard>,
    pub jobs_total: usize,
    pub jobs: Vec<usize>,
    pub wall_s: f64,
    pub merged_from: Vec<String>,
}

fn fnv1a(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Meta data next to a trajectory file: what the figures draw besides the paths.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryMeta {
    pub algorithm: String,
    pub scenario: String,
    pub e_mmax: f64,
    pub e_amax: f64,
    /// GN positions in tour (link) order.
    pub gns: Vec<[f32; 2]>,
    pub station: [f32; 2],
    pub x_range: [f32; 2],
    pub y_range: [f32; 2],
    pub l_min: f32,
}

fn aggregate(job: &Job, k: u32, eps: &[EpisodeMetrics], returns: &[f64]) -> ResultRow {
    let n = eps.len() as f64;
    let mean = |f: &dyn Fn(&EpisodeMetrics) -> f64| eps.iter().map(f).sum::<f64>() / n;
    let tp = mean(&|e| e.throughput as f64);
    let var = eps
        .iter()
        .map(|e| (e.throughput as f64 - tp).powi(2))
        .sum::<f64>()
        / n;
    ResultRow {
        episodes: eps.len() as u32,
        n_tau: mean(&|e| e.n_tau as f64),
        charges: mean(&|e| e.charges as f64),
        e_m_pct: mean(&|e| e.e_m_pct()),
        e_a_pct: mean(&|e| e.e_a_pct()),
        throughput: tp,
        throughput_std: var.sqrt(),
        energy_efficiency: mean(&|e| e.energy_efficiency()),
        crashed: mean(&|e| (e.crashed != 0) as u32 as f64),
        episode_return: Some(returns.iter().sum::<f64>() / returns.len() as f64),
        ..ResultRow::of_job(job, k)
    }
}

/// The layout a job flies (the base config's, or its seeded random one).
fn job_layout(spec: &SweepSpec, job: &Job) -> Result<Layout> {
    Ok(Layout::from_config(&point_config(spec, job)?))
}

fn traj_meta(spec: &SweepSpec, job: &Job, sc: &Scenario, layout: &Layout) -> TrajectoryMeta {
    TrajectoryMeta {
        algorithm: job.algorithm.clone(),
        scenario: job.scenario.name().into(),
        e_mmax: job.e_mmax,
        e_amax: job.e_amax,
        gns: layout.tour.clone(),
        station: [sc.station_x, sc.station_y],
        x_range: [sc.x_min, sc.x_max],
        y_range: [sc.y_min, sc.y_max],
        l_min: spec.base.power.l_min as f32,
    }
}

/// Runs the built-in jobs of one scenario as one batched simulation. Returns rows in job order.
fn run_builtin(spec: &SweepSpec, jobs: &[&Job], out: &Path) -> Result<Vec<ResultRow>> {
    let Some(first) = jobs.first() else {
        return Ok(vec![]);
    };
    let scenario = Scenario::from_config(&point_config(spec, first)?);
    // Layout table: one entry per distinct layout of these jobs.
    let mut layout_ids: Vec<LayoutId> = Vec::new();
    let mut table: Vec<Layout> = Vec::new();
    let mut params = Vec::new();
    // Per env: (position in `jobs`, replicate).
    let mut owner: Vec<(usize, u32)> = Vec::new();
    let mut rngs = Vec::new();
    for (ji, job) in jobs.iter().enumerate() {
        debug_assert_eq!(Scenario::from_config(&point_config(spec, job)?), scenario);
        let li = match layout_ids.iter().position(|l| *l == job.layout) {
            Some(i) => i,
            None => {
                layout_ids.push(job.layout);
                table.push(job_layout(spec, job)?);
                table.len() - 1
            }
        };
        let reps = if job.algorithm == "random" {
            spec.random_episodes
        } else {
            1
        };
        for r in 0..reps {
            params.push(EnvParams {
                e_mmax: job.e_mmax as f32,
                e_amax: job.e_amax as f32,
                layout: li as u32,
                _pad: 0,
            });
            owner.push((ji, r));
            rngs.push(Pcg32::for_env(
                spec.seed,
                ((job.index as u64) << 20) | r as u64,
            ));
        }
    }
    let kinds: Vec<PolicyKind> = owner
        .iter()
        .map(|&(ji, _)| jobs[ji].algorithm.parse().expect("a built-in policy"))
        .collect();
    let batch = BatchSpec {
        scenario,
        layouts: LayoutTable::new(&table),
        params,
        seed: spec.seed,
    };
    let n = batch.num_envs();
    let traced: Vec<bool> = owner
        .iter()
        .map(|&(ji, r)| jobs[ji].trajectory && r == 0)
        .collect();
    let any_trace = traced.iter().any(|&t| t);
    let limit = max_episode_slots(&batch);
    let mut backend = CpuBackend::new(batch.clone());
    let mut input = StepInput::new(n);
    let mut output = StepOutput::new(n, any_trace);
    let mut first: Vec<Option<EpisodeMetrics>> = vec![None; n];
    // Σ r over each environment's first episode (f64, in slot order).
    let mut returns = vec![0.0f64; n];
    let mut rows_of: BTreeMap<usize, Vec<TrajectoryRow>> = BTreeMap::new();
    let mut left = n;
    let mut slot = 0u64;
    let sc = &batch.scenario;
    while left > 0 {
        if slot > limit {
            bail!("{left} environments did not finish within {limit} slots");
        }
        let state = backend.state_ref();
        let slots: Vec<u32> = state.slot.clone();
        for i in 0..n {
            let s = state.load(i);
            let p = &batch.params[i];
            let (o, a) = match kinds[i] {
                PolicyKind::Random => random::act(sc, p, &s, &mut rngs[i]),
                PolicyKind::Heuristic => heuristic::act(sc, &batch.layouts, p, &s),
                PolicyKind::Teacher => teacher::act(sc, &batch.layouts, p, &s),
            };
            input.options[i] = o;
            input.actions[i] = a;
        }
        backend.step(&input, &mut output)?;
        for i in 0..n {
            if first[i].is_none() {
                returns[i] += output.reward[i] as f64;
            }
        }
        if any_trace {
            let trace = output.trace.as_ref().expect("trace enabled");
            for i in (0..n).filter(|&i| traced[i] && first[i].is_none()) {
                rows_of.entry(i).or_default().push(TrajectoryRow {
                    slot: slots[i],
                    option: output.option[i],
                    trace: trace[i],
                    gn: batch.layouts.linked(sc, batch.params[i].layout, slots[i]),
                    rate: output.rate[i],
                    valid: output.valid[i] != 0,
                    reward: output.reward[i],
                    reward_option: output.reward_option[i],
                });
            }
        }
        for i in output.finished() {
            if first[i].is_none() {
                first[i] = Some(output.episode[i]);
                left -= 1;
            }
        }
        slot += 1;
    }
    let mut rows = Vec::with_capacity(jobs.len());
    for (ji, job) in jobs.iter().enumerate() {
        let eps: Vec<EpisodeMetrics> = (0..n)
            .filter(|&i| owner[i].0 == ji)
            .map(|i| first[i].expect("finished"))
            .collect();
        let li = batch.params[owner.iter().position(|o| o.0 == ji).expect("env")].layout;
        let k = batch.layouts.k[li as usize];
        let rets: Vec<f64> = (0..n)
            .filter(|&i| owner[i].0 == ji)
            .map(|i| returns[i])
            .collect();
        let mut row = aggregate(job, k, &eps, &rets);
        if job.trajectory {
            let env = owner.iter().position(|&o| o == (ji, 0)).expect("env");
            let key = job.key();
            let rel = format!("trajectories/{key}.csv");
            write_atomic(&out.join(&rel), trajectory_csv(&rows_of[&env]).as_bytes())?;
            let meta = traj_meta(spec, job, sc, &table[li as usize]);
            write_atomic(
                &out.join(format!("trajectories/{key}.json")),
                serde_json::to_string_pretty(&meta)?.as_bytes(),
            )?;
            row.trajectory = rel;
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The executable that runs `train` / `eval`: `$AIRIS_EXE` if set, else this binary.
pub fn learner_exe() -> Result<PathBuf> {
    match std::env::var_os("AIRIS_EXE") {
        Some(p) if !p.is_empty() => Ok(PathBuf::from(p)),
        _ => std::env::current_exe().context("locating the airis executable"),
    }
}

fn run_checked(cmd: &mut Command, what: &str) -> Result<()> {
    let shown = format!("{cmd:?}");
    eprintln!("sweep: {what}: {shown}");
    let status = cmd.status().with_context(|| format!("starting {shown}"))?;
    ensure!(status.success(), "{what} failed ({status}): {shown}");
    Ok(())
}

/// `summary.json` of `airis eval` (the fields a row needs; others are ignored). Its top-level
/// metrics are those of the first evaluation episode, and so is the row (`episodes` = 1): the
/// greedy policy on identical environments repeats that episode.
#[derive(Deserialize)]
struct EvalSummary {
    n_tau: f64,
    charges: f64,
    e_m_pct: f64,
    e_a_pct: f64,
    throughput: f64,
    energy_efficiency: f64,
    crashed: bool,
}

/// Trains and evaluates one learned job through subprocesses.
fn run_learned(spec: &SweepSpec, job: &Job, out: &Path, exe: &Path) -> Result<ResultRow> {
    let cfg = point_config(spec, job)?;
    let k = cfg.scenario.k;
    let key = job.key();
    let rel = format!("train/{key}");
    let dir = out.join(&rel);
    let cfg_path = out.join(format!("configs/{key}.toml"));
    write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
    let t = &spec.train;
    let mut train = Command::new(exe);
    train
        .arg("train")
        .args(["--algo", &job.algorithm])
        .arg("--config")
        .arg(&cfg_path);
    for s in &t.sets {
        train.args(["--set", s]);
    }
    train
        .args(["--envs", &t.envs.to_string()])
        .args(["--episodes", &t.episodes.to_string()])
        .args(["--seed", &t.seed.to_string()])
        .arg("--out")
        .arg(&dir);
    let eval_dir = dir.join("eval");
    let eval_of = |policy: &Path| {
        let mut c = Command::new(exe);
        c.arg("eval")
            .arg("--checkpoint")
            .arg(policy)
            .args(["--episodes", &t.eval_episodes.to_string()])
            .arg("--out")
            .arg(&eval_dir);
        c
    };
    let policy = if t.checkpoint == "best" {
        dir.join("best")
    } else {
        dir.clone()
    };
    let mut eval = eval_of(&policy);
    // A job finished by an earlier run of the same sweep (same config, same arguments) is not
    // trained again: a killed array task picks up where it stopped.
    let args = |c: &Command| {
        c.get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join(" ")
    };
    let stamp = format!(
        "train {}\neval {}\n{}",
        args(&train),
        args(&eval),
        cfg.to_toml()
    );
    let stamp_path = dir.join("sweep-job.txt");
    let path = eval_dir.join("summary.json");
    let done = path.is_file() && std::fs::read_to_string(&stamp_path).is_ok_and(|old| old == stamp);
    if done {
        eprintln!(
            "sweep: {key}: finished by an earlier run ({} matches), reused",
            stamp_path.display()
        );
    } else {
        std::fs::remove_file(&stamp_path).ok();
        run_checked(&mut train, &format!("train {key}"))?;
        if !policy.join("state.json").is_file() {
            // No periodic evaluation was crash-free, so there is no best/: score the final
            // policy (its row then shows the crash) instead of failing the whole shard.
            eprintln!(
                "sweep: {key}: no crash-free evaluation (no best/), scoring the final policy"
            );
            eval = eval_of(&dir);
        }
        run_checked(&mut eval, &format!("eval {key}"))?;
        write_atomic(&stamp_path, stamp.as_bytes())?;
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let s: EvalSummary =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut row = ResultRow {
        episodes: 1,
        n_tau: s.n_tau,
        charges: s.charges,
        e_m_pct: s.e_m_pct,
        e_a_pct: s.e_a_pct,
        throughput: s.throughput,
        throughput_std: 0.0,
        energy_efficiency: s.energy_efficiency,
        crashed: s.crashed as u32 as f64,
        run_dir: rel,
        ..ResultRow::of_job(job, k)
    };
    if job.trajectory {
        let src = eval_dir.join("trajectory.csv");
        if src.exists() {
            let trel = format!("trajectories/{key}.csv");
            let bytes =
                std::fs::read(&src).with_context(|| format!("reading {}", src.display()))?;
            write_atomic(&out.join(&trel), &bytes)?;
            let sc = Scenario::from_config(&cfg);
            let mut meta = traj_meta(spec, job, &sc, &Layout::from_config(&cfg));
            // The learner may fly other rules than the grid point's (CT-MADDPG: P1 rules on any
            // scenario); its eval/config.toml says which.
            if let Some(charging) = std::fs::read_to_string(eval_dir.join("config.toml"))
                .ok()
                .and_then(|t| t.parse::<toml::Table>().ok())
                .and_then(|t| t.get("scenario")?.get("charging")?.as_bool())
            {
                meta.scenario = if charging { "P2" } else { "P1" }.into();
            }
            write_atomic(
                &out.join(format!("trajectories/{key}.json")),
                serde_json::to_string_pretty(&meta)?.as_bytes(),
            )?;
            row.trajectory = trel;
        }
    }
    Ok(row)
}

fn write_results(out: &Path, name: &str, rows: Vec<ResultRow>) -> Result<()> {
    write_atomic(&out.join("results.csv"), results_csv(&rows).as_bytes())?;
    let res = Results {
        sweep: name.to_string(),
        rows,
    };
    write_atomic(
        &out.join("results.json"),
        serde_json::to_string_pretty(&res)?.as_bytes(),
    )?;
    Ok(())
}

/// What [`run`] did.
pub struct RunReport {
    pub rows: Vec<ResultRow>,
    pub wall_s: f64,
}

/// Runs the jobs of `shard` and writes the output directory.
pub fn run(spec: &SweepSpec, shard: Shard, out: &Path) -> Result<RunReport> {
    let t0 = Instant::now();
    let all = jobs(spec);
    let mine: Vec<&Job> = all.iter().filter(|j| shard.owns(j.index)).collect();
    write_atomic(&out.join("sweep.toml"), spec.text.as_bytes())?;
    write_atomic(&out.join("base.toml"), spec.base.to_toml().as_bytes())?;
    let mut rows: Vec<ResultRow> = Vec::new();
    for &scen in &spec.scenarios {
        let builtin: Vec<&Job> = mine
            .iter()
            .copied()
            .filter(|j| j.scenario == scen && BUILTIN.contains(&j.algorithm.as_str()))
            .collect();
        let t = Instant::now();
        rows.extend(run_builtin(spec, &builtin, out)?);
        if !builtin.is_empty() {
            eprintln!(
                "sweep: {} built-in jobs of {} in one batch: {:.2} s",
                builtin.len(),
                scen.name(),
                t.elapsed().as_secs_f64()
            );
        }
    }
    let learned: Vec<&Job> = mine
        .iter()
        .copied()
        .filter(|j| !BUILTIN.contains(&j.algorithm.as_str()))
        .collect();
    if !learned.is_empty() {
        let exe = learner_exe()?;
        for job in learned {
            rows.push(run_learned(spec, job, out, &exe)?);
        }
    }
    rows.sort_by_key(|r| r.job);
    write_results(out, &spec.name, rows.clone())?;
    let wall_s = t0.elapsed().as_secs_f64();
    let manifest = Manifest {
        sweep: spec.name.clone(),
        sweep_hash: fnv1a(&spec.text),
        shard: (shard != Shard::WHOLE).then_some(shard),
        jobs_total: all.len(),
        jobs: mine.iter().map(|j| j.index).collect(),
        wall_s,
        merged_from: vec![],
    };
    write_atomic(
        &out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    Ok(RunReport { rows, wall_s })
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Copies every file under `src` to the same relative place under `dst` (atomically each).
fn copy_tree(src: &Path, dst: &Path) -> Result<()> {
    if !src.is_dir() {
        return Ok(());
    }
    for entry in std::fs::read_dir(src).with_context(|| format!("listing {}", src.display()))? {
        let entry = entry?;
        let p = entry.path();
        let name = entry.file_name();
        if name.to_string_lossy().ends_with(".tmp") {
            continue;
        }
        if p.is_dir() {
            copy_tree(&p, &dst.join(&name))?;
        } else {
            let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
            write_atomic(&dst.join(&name), &bytes)?;
        }
    }
    Ok(())
}

/// Merges the shard directories of one sweep into `out`. Refuses shards of different sweeps,
/// missing or duplicated jobs.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Vec<ResultRow>> {
    ensure!(!dirs.is_empty(), "sweep merge: no directories given");
    let mut rows: Vec<ResultRow> = Vec::new();
    let mut first: Option<(Manifest, String, Vec<u8>)> = None;
    let mut seen: BTreeMap<usize, String> = BTreeMap::new();
    let mut wall = 0.0;
    for d in dirs {
        let m: Manifest = read_json(&d.join("manifest.json"))?;
        let res: Results = read_json(&d.join("results.json"))?;
        let text = std::fs::read(d.join("sweep.toml"))
            .with_context(|| format!("reading {}", d.join("sweep.toml").display()))?;
        if let Some((f, fdir, _)) = &first {
            ensure!(
                m.sweep_hash == f.sweep_hash && m.jobs_total == f.jobs_total,
                "{} holds sweep {:?} ({}), but {} holds sweep {:?} ({}): not shards of one sweep",
                d.display(),
                m.sweep,
                m.sweep_hash,
                fdir,
                f.sweep,
                f.sweep_hash
            );
        }
        let row_jobs: Vec<usize> = res.rows.iter().map(|r| r.job).collect();
        ensure!(
            row_jobs == m.jobs,
            "{}: results.json has jobs {:?} but manifest.json lists {:?} (an unfinished shard?)",
            d.display(),
            row_jobs,
            m.jobs
        );
        for r in res.rows {
            if let Some(prev) = seen.insert(r.job, d.display().to_string()) {
                bail!(
                    "job {} is in both {} and {}: give each shard once",
                    r.job,
                    prev,
                    d.display()
                );
            }
            rows.push(r);
        }
        wall += m.wall_s;
        if first.is_none() {
            first = Some((m, d.display().to_string(), text));
        }
    }
    let (m0, _, text) = first.expect("at least one dir");
    let missing: Vec<usize> = (0..m0.jobs_total)
        .filter(|j| !seen.contains_key(j))
        .collect();
    ensure!(
        missing.is_empty(),
        "sweep {:?}: jobs {:?} are in none of the given directories (a shard is missing)",
        m0.sweep,
        missing
    );
    for d in dirs {
        for sub in ["trajectories", "train", "configs"] {
            copy_tree(&d.join(sub), &out.join(sub))?;
        }
    }
    write_atomic(&out.join("sweep.toml"), &text)?;
    let base = std::fs::read(dirs[0].join("base.toml"))
        .with_context(|| format!("reading {}", dirs[0].join("base.toml").display()))?;
    write_atomic(&out.join("base.toml"), &base)?;
    rows.sort_by_key(|r| r.job);
    write_results(out, &m0.sweep, rows.clone())?;
    let manifest = Manifest {
        sweep: m0.sweep.clone(),
        sweep_hash: m0.sweep_hash.clone(),
        shard: None,
        jobs_total: m0.jobs_total,
        jobs: (0..m0.jobs_total).collect(),
        wall_s: wall,
        merged_from: dirs.iter().map(|d| d.display().to_string()).collect(),
    };
    write_atomic(
        &out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_parses_and_partitions() {
        assert_eq!(
            "3/8".parse::<Shard>().unwrap(),
            Shard { index: 3, count: 8 }
        );
        assert!("8/8".parse::<Shard>().is_err());
        assert!("1".parse::<Shard>().is_err());
        assert!("0/0".parse::<Shard>().is_err());
        let s: Vec<Shard> = (0..3).map(|i| Shard { index: i, count: 3 }).collect();
        for job in 0..20 {
            assert_eq!(s.iter().filter(|sh| sh.owns(job)).count(), 1);
        }
    }

    #[test]
    fn jobs_cover_the_grid_in_order() {
        let spec = SweepSpec::parse(
            "[sweep]\nalgorithms = [\"heuristic\", \"random\"]\nscenarios = [\"P1\", \"P2\"]\n\
             [grid]\nenergy = [[30000, 15000], [35000, 15000]]\nk = [2, 4]\nlayout_seeds = [1, 2, 3]\n\
             trajectories = [[35000, 15000]]\n",
            "t.toml",
            Path::new("."),
        )
        .unwrap();
        let js = jobs(&spec);
        assert_eq!(js.len(), 2 * 2 * 6 * 2);
        assert!(js.iter().enumerate().all(|(i, j)| j.index == i));
        // Trajectories only for the first layout of the named energy point.
        let traced: Vec<&Job> = js.iter().filter(|j| j.trajectory).collect();
        assert_eq!(traced.len(), 4);
        assert!(traced
            .iter()
            .all(|j| j.e_mmax == 35000.0 && j.layout == LayoutId::Random { k: 2, seed: 1 }));
        let keys: std::collections::BTreeSet<String> = js.iter().map(|j| j.key()).collect();
        assert_eq!(keys.len(), js.len(), "keys are unique");
        let cfg = point_config(&spec, &js[5]).unwrap();
        assert!(cfg.scenario.gn_layout.is_empty());
    }
}
