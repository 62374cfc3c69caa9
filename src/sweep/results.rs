//! What a sweep writes and reads back: result rows (`results.csv` / `results.json`), the
//! manifest, trajectory metadata, and [`merge`] of the shards of one sweep.

use super::jobs::{Job, Shard};
use super::spec::{SweepAlgo, SweepSpec};
use crate::io::write_atomic;
use crate::scenario::{Layout, Scenario};
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One row of `results.csv` / `results.json`: a job's result at its grid point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResultRow {
    pub job: usize,
    pub algorithm: SweepAlgo,
    pub scenario: String,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub k: u32,
    /// `"base"` (the base config's layout) or `"s<seed>"` (K seeded random points).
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
    pub(super) fn of_job(job: &Job, k: u32) -> ResultRow {
        ResultRow {
            job: job.index,
            algorithm: job.algorithm,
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

pub(super) fn fnv1a(text: &str) -> String {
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
    pub algorithm: SweepAlgo,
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

pub(super) fn traj_meta(
    spec: &SweepSpec,
    job: &Job,
    sc: &Scenario,
    layout: &Layout,
) -> TrajectoryMeta {
    TrajectoryMeta {
        algorithm: job.algorithm,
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

pub(super) fn write_results(out: &Path, name: &str, rows: Vec<ResultRow>) -> Result<()> {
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
/// missing or duplicated jobs, and directories whose shard has not finished (no
/// `manifest.json`, which a run writes last), naming each.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Vec<ResultRow>> {
    ensure!(!dirs.is_empty(), "sweep merge: no directories given");
    let unfinished: Vec<String> = dirs
        .iter()
        .filter(|d| !d.join("manifest.json").is_file())
        .map(|d| {
            if d.is_dir() {
                format!(
                    "{} has no manifest.json (its `airis sweep --shard` failed, was killed or is still running)",
                    d.display()
                )
            } else {
                format!("{} does not exist (its shard never ran)", d.display())
            }
        })
        .collect();
    ensure!(
        unfinished.is_empty(),
        "sweep merge: not every shard has finished: {}; run such a shard again (it resumes where \
         it stopped) and merge then",
        unfinished.join("; ")
    );
    let mut rows: Vec<ResultRow> = Vec::new();
    let mut first: Option<(Manifest, String, Vec<u8>)> = None;
    let mut seen: BTreeMap<usize, String> = BTreeMap::new();
    let mut counts: BTreeSet<usize> = BTreeSet::new();
    let mut wall = 0.0;
    for d in dirs {
        let m: Manifest = read_json(&d.join("manifest.json"))?;
        counts.insert(m.shard.map_or(1, |s| s.count));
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
    // Shards of one count n: name the missing ones (job j belongs to shard j mod n).
    let which = match counts.iter().collect::<Vec<_>>()[..] {
        [&n] => {
            let shards: BTreeSet<usize> = missing.iter().map(|j| j % n).collect();
            let names: Vec<String> = shards.iter().map(|i| format!("{i}/{n}")).collect();
            let (s, are) = if names.len() > 1 {
                ("s", "are")
            } else {
                ("", "is")
            };
            format!(": shard{s} {} {are} missing", names.join(", "))
        }
        _ => " (a shard is missing)".to_string(),
    };
    ensure!(
        missing.is_empty(),
        "sweep {:?}: jobs {:?} are in none of the given directories{}",
        m0.sweep,
        missing,
        which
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
    use super::super::{run, spec::SweepSpec, Shard};
    use super::*;

    /// A failed or never-run shard stops the merge with its directory named, and a shard left
    /// out is named as `i/n`; nothing is written.
    #[test]
    fn merge_names_unfinished_and_missing_shards() {
        let spec = SweepSpec::parse(
            "[sweep]\nname = \"m\"\nalgorithms = [\"heuristic\"]\n\
             [grid]\nenergy = [[30000, 15000], [35000, 15000], [40000, 15000]]\n",
            "m.toml",
            Path::new("."),
        )
        .unwrap();
        let d = tempfile::tempdir().unwrap();
        let dirs: Vec<PathBuf> = (0..3)
            .map(|i| {
                let p = d.path().join(format!("shard-{i}"));
                run(&spec, Shard { index: i, count: 3 }, &p).unwrap();
                p
            })
            .collect();
        assert_eq!(merge(&dirs, &d.path().join("all")).unwrap().len(), 3);
        let out = d.path().join("merged");
        let e = merge(&[dirs[2].clone(), dirs[0].clone()], &out)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("jobs [1] are in none") && e.contains("shard 1/3 is missing"),
            "{e}"
        );
        std::fs::remove_file(dirs[1].join("manifest.json")).unwrap();
        let never = d.path().join("shard-3");
        let mut given = dirs.clone();
        given.push(never.clone());
        let e = merge(&given, &out).unwrap_err().to_string();
        assert!(
            e.contains(&format!("{} has no manifest.json", dirs[1].display()))
                && e.contains(&format!("{} does not exist", never.display()))
                && !e.contains(&format!("{} has", dirs[0].display())),
            "{e}"
        );
        assert!(!out.exists(), "a refused merge writes nothing");
    }
}
