//! Learned algorithms' jobs: `train` then `eval` as subprocesses of this binary (or of
//! `$AIRIS_EXE`), the row read from the evaluation's `summary.json`.

use super::jobs::{point_config, Job};
use super::results::{traj_meta, ResultRow};
use super::spec::SweepSpec;
use crate::io::write_atomic;
use crate::scenario::{Layout, Scenario};
use anyhow::{ensure, Context, Result};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::Command;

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
pub(super) fn run_learned(
    spec: &SweepSpec,
    job: &Job,
    out: &Path,
    exe: &Path,
) -> Result<ResultRow> {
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
        .args(["--algo", job.algorithm.name()])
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
    let policy = if t.checkpoint == super::spec::CheckpointChoice::Best {
        dir.join("best")
    } else {
        dir.clone()
    };
    let mut eval = eval_of(&policy);
    // A job finished by an earlier run of the same sweep (same config, same arguments) is not
    // trained again, and one killed part-way resumes from its last checkpoint: a killed array
    // task picks up where it stopped.
    let args = |c: &Command| {
        c.get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join(" ")
    };
    // Paths inside the output directory are recorded relative to it ($OUT), so a moved or
    // copied output directory (a partial sweep committed under results/) is still reused.
    let stamp = format!(
        "train {}\neval {}\n{}",
        args(&train),
        args(&eval),
        cfg.to_toml()
    )
    .replace(&out.display().to_string(), "$OUT");
    let stamp_path = dir.join("sweep-job.txt");
    // Written when the job's training starts: a job killed part-way with this stamp resumes.
    let started_path = dir.join("sweep-job.started");
    let path = eval_dir.join("summary.json");
    // Records written before the $OUT form named the paths as given or absolute; read them in
    // today's form, or a finished job would be cleared and trained again.
    let as_recorded_today = |old: String| {
        let old = match out.canonicalize() {
            Ok(abs) => old.replace(&abs.display().to_string(), "$OUT"),
            Err(_) => old,
        };
        old.replace(&out.display().to_string(), "$OUT")
    };
    let matches =
        |p: &Path| std::fs::read_to_string(p).is_ok_and(|old| as_recorded_today(old) == stamp);
    let done = path.is_file() && matches(&stamp_path);
    if done {
        eprintln!(
            "sweep: {key}: finished by an earlier run ({} matches), reused",
            stamp_path.display()
        );
    } else {
        if matches(&started_path) && dir.join("checkpoint/state.json").is_file() {
            // Resumed training is the uninterrupted run bit for bit (`train --resume`).
            let mut resume = Command::new(exe);
            resume.arg("train").arg("--resume").arg(&dir);
            run_checked(&mut resume, &format!("resume {key}"))?;
        } else {
            // A fresh start: nothing of an earlier job in this folder may be resumed or scored.
            if dir.exists() {
                std::fs::remove_dir_all(&dir)
                    .with_context(|| format!("clearing {}", dir.display()))?;
            }
            std::fs::create_dir_all(&dir)?;
            write_atomic(&started_path, stamp.as_bytes())?;
            run_checked(&mut train, &format!("train {key}"))?;
        }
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
