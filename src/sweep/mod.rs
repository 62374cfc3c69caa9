//! Parameter sweeps over the paper's Section V grids (`airis sweep`).
//!
//! A sweep is a list of **jobs**, one per (algorithm, scenario, E_Mmax, E_Amax, layout), in a
//! fixed order (algorithms, then scenarios, then layouts, then energies). `--shard i/n` runs the
//! jobs whose index is i mod n; [`merge`] puts the shards of one sweep back together, and the
//! merged `results.csv` / `results.json` are byte for byte those of the unsharded run (every
//! job's result depends on the job alone, not on which other jobs share its batch).
//!
//! * `heuristic`, `teacher` and `random` jobs run in-process, all jobs of a scenario in **one batched CPU
//!   simulation** whose per-environment parameters ([`EnvParams`](crate::env::EnvParams)) and layout table cover the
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
//!
//! Files: `jobs` (the job list, grid points, shards), `builtin` (the batched
//! built-in run), `learned` (train/eval subprocesses), `results` (rows, manifest, merge), `run`.

mod builtin;
pub mod cli;
mod jobs;
mod learned;
mod results;
mod run;
pub mod spec;

pub use jobs::{jobs, layouts, point_config, Job, LayoutId, Shard};
pub use learned::learner_exe;
pub use results::{
    merge, results_csv, Manifest, ResultRow, Results, TrajectoryMeta, RESULTS_HEADER,
};
pub use run::{run, RunReport};
pub use spec::SweepAlgo;
