//! `airis sweep` and `airis sweep merge` (the command-line side of [`super`]).

use super::spec::SweepSpec;
use super::{jobs, merge, point_config, run as run_sweep, Shard};
use anyhow::Result;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub sub: Option<SweepSub>,
    /// Sweep config, e.g. configs/sweep-energy.toml.
    #[arg(long, required = true)]
    pub config: Option<PathBuf>,
    /// Run only the jobs with index ≡ i (mod n), e.g. --shard 3/8 (a Slurm array task).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Output directory (default: out/sweep-NAME, or out/sweep-NAME/shard-I-of-N).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum SweepSub {
    /// Merge shard directories of one sweep into one result directory.
    Merge {
        /// The shard directories (each written by `airis sweep --shard i/n`), in any order.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// The merged result directory.
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(args: SweepArgs) -> Result<()> {
    if let Some(SweepSub::Merge { dirs, out }) = args.sub {
        let rows = merge(&dirs, &out)?;
        eprintln!(
            "merged {} directories ({} jobs) -> {}",
            dirs.len(),
            rows.len(),
            out.display()
        );
        return Ok(());
    }
    let path = args.config.expect("clap requires --config");
    let spec = SweepSpec::load(&path)?;
    // Every grid point must be a valid config before anything runs.
    for job in jobs(&spec) {
        point_config(&spec, &job)?;
    }
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let out = args.out.unwrap_or_else(|| {
        let base = PathBuf::from(format!("out/sweep-{}", spec.name));
        if shard == Shard::WHOLE {
            base
        } else {
            base.join(format!("shard-{}-of-{}", shard.index, shard.count))
        }
    });
    let rep = run_sweep(&spec, shard, &out)?;
    eprintln!(
        "sweep {}: {} jobs in {:.2} s -> {}",
        spec.name,
        rep.rows.len(),
        rep.wall_s,
        out.display()
    );
    Ok(())
}
