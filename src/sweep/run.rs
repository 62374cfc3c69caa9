//! Runs one shard of a sweep: the built-in jobs of each scenario as one batch, then the learned
//! jobs one by one, and writes the shard's results and manifest.

use super::builtin::run_builtin;
use super::jobs::{jobs, Job, Shard};
use super::learned::{learner_exe, run_learned};
use super::results::{fnv1a, write_results, Manifest, ResultRow};
use super::spec::{SweepAlgo, SweepSpec};
use crate::io::write_atomic;
use anyhow::Result;
use std::path::Path;
use std::time::Instant;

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
            .filter(|j| j.scenario == scen && matches!(j.algorithm, SweepAlgo::Builtin(_)))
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
        .filter(|j| matches!(j.algorithm, SweepAlgo::Learned(_)))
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
