//! The built-in policies' jobs (heuristic, teacher, random): all jobs of one scenario run as one
//! batched CPU simulation over per-environment parameters and a shared layout table.

use super::jobs::{job_layout, point_config, Job, LayoutId};
use super::results::{traj_meta, ResultRow};
use super::spec::{SweepAlgo, SweepSpec};
use crate::env::cpu::CpuBackend;
use crate::env::runner::FirstEpisodes;
use crate::env::{BatchSpec, EnvParams, EpisodeMetrics, LayoutTable};
use crate::io::write_atomic;
use crate::policy::{PolicyKind, PolicyRunner};
use crate::rng::Pcg32;
use crate::rollout::trajectory_csv;
use crate::scenario::{Layout, Scenario};
use anyhow::Result;
use std::path::Path;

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

/// Runs the built-in jobs of one scenario as one batched simulation. Returns rows in job order.
pub(super) fn run_builtin(spec: &SweepSpec, jobs: &[&Job], out: &Path) -> Result<Vec<ResultRow>> {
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
        let reps = if job.algorithm == SweepAlgo::Builtin(PolicyKind::Random) {
            spec.random_episodes
        } else {
            1
        };
        for r in 0..reps {
            params.push(EnvParams {
                e_mmax: job.e_mmax as f32,
                e_amax: job.e_amax as f32,
                layout_id: li as u32,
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
        .map(|&(ji, _)| match jobs[ji].algorithm {
            SweepAlgo::Builtin(p) => p,
            SweepAlgo::Learned(a) => unreachable!("learner {a} among the built-in jobs"),
        })
        .collect();
    let batch = BatchSpec {
        scenario,
        layouts: LayoutTable::new(&table),
        params,
        seed: spec.seed,
    };
    let n = batch.num_envs();
    let traced: Vec<usize> = (0..n)
        .filter(|&i| jobs[owner[i].0].trajectory && owner[i].1 == 0)
        .collect();
    let mut backend = CpuBackend::new(batch.clone());
    let mut policy = PolicyRunner::mixed(kinds, rngs);
    let done = FirstEpisodes::start(&mut backend, &traced, None)?.run(&mut backend, &mut policy)?;
    let sc = &batch.scenario;
    let mut rows = Vec::with_capacity(jobs.len());
    for (ji, job) in jobs.iter().enumerate() {
        let eps: Vec<EpisodeMetrics> = (0..n)
            .filter(|&i| owner[i].0 == ji)
            .map(|i| done.episodes[i])
            .collect();
        let li = batch.params[owner.iter().position(|o| o.0 == ji).expect("env")].layout_id;
        let k = batch.layouts.k[li as usize];
        let rets: Vec<f64> = (0..n)
            .filter(|&i| owner[i].0 == ji)
            .map(|i| done.returns[i])
            .collect();
        let mut row = aggregate(job, k, &eps, &rets);
        if job.trajectory {
            let env = owner.iter().position(|&o| o == (ji, 0)).expect("env");
            let key = job.key();
            let rel = format!("trajectories/{key}.csv");
            write_atomic(
                &out.join(&rel),
                trajectory_csv(done.trajectory(env).expect("traced")).as_bytes(),
            )?;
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
