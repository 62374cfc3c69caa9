//! `airis report DIR`: the paper's Section V figures and Table 4 from sweep results (and
//! training metrics) found under DIR.
//!
//! It reads every `results.json` of a complete sweep below DIR (shard directories, whose
//! `manifest.json` names a shard, are skipped: merge them first), the trajectories they point
//! to, and the `metrics.csv` of their learned runs, and writes SVG + PNG figures, `table4.md`
//! (the paper's published Table 4, labelled "paper", next to ours) and `report.md` (what was
//! drawn from what, and what was skipped for lack of data).

//!
//! Files: `rows` (finding sweeps, loading rows), `figures` (one function per figure), `table4`,
//! and `plot` / `traj` / `curves` (the drawing).

pub mod curves;
mod figures;
pub mod plot;
mod rows;
mod table4;
pub mod traj;

pub use rows::{find_sweeps, load_rows, moving_average, read_returns, Located, Recipe};
pub use table4::{table4_markdown, PaperRow, PAPER_TABLE4};

use crate::config::ConfigError;
use crate::io::write_atomic;
use anyhow::Result;
use clap::Args;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ReportArgs {
    /// Directory holding sweep output directories (searched three levels deep).
    pub dir: PathBuf,
    /// Where to write figures and tables (default: DIR/report).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Only this recipe's "one policy" rows (a folder of one-policy runs under DIR, e.g.
    /// generalist-frame-long); repeatable. Default: every recipe found.
    #[arg(long = "one-policy", value_name = "RECIPE")]
    pub one_policy: Vec<String>,
}

/// What the report wrote, and what it skipped.
#[derive(Default, Debug)]
pub struct ReportOutput {
    pub figures: Vec<(String, String)>,
    pub notes: Vec<String>,
    pub table4: String,
}

/// Renders everything it has data for into `out`.
pub fn render_all(dir: &Path, out: &Path) -> Result<ReportOutput> {
    render_with(dir, out, &[])
}

/// [`render_all`] with the "one policy" rows of the recipes named in `one_policy` only (all
/// when it is empty). A name with no one-policy runs under `dir` is refused before anything
/// is written.
pub fn render_with(dir: &Path, out: &Path, one_policy: &[String]) -> Result<ReportOutput> {
    let (sweeps, notes) = find_sweeps(dir)?;
    let mut rows = load_rows(&sweeps)?;
    let mut one = rows::load_one_policy(dir)?;
    if !one_policy.is_empty() {
        let mut found: Vec<&str> = one.iter().map(|r| r.name.as_str()).collect();
        found.sort_unstable();
        found.dedup();
        if let Some(bad) = one_policy.iter().find(|n| !found.contains(&n.as_str())) {
            return Err(ConfigError {
                source: "the command line".into(),
                key: "--one-policy".into(),
                value: bad.clone(),
                reason: format!(
                    "no one-policy runs in {}; the recipes there: {}",
                    dir.join(bad).display(),
                    found.join(", ")
                ),
            }
            .into());
        }
        one.retain(|r| one_policy.contains(&r.name));
    }
    rows.extend(one);
    let mut rep = ReportOutput {
        notes,
        ..Default::default()
    };
    if sweeps.is_empty() {
        rep.notes.push(format!(
            "no sweep results (results.json) under {}",
            dir.display()
        ));
    }
    figures::fig6_reward_convergence(&rows, out, &mut rep)?;
    figures::fig7_throughput_vs_k(&rows, out, &mut rep)?;
    figures::fig8_throughput_vs_emmax(&rows, out, &mut rep)?;
    figures::fig9b_throughput_vs_eamax(&rows, out, &mut rep)?;
    figures::fig9_reward_vs_eamax(&rows, out, &mut rep)?;
    figures::fig10_11_trajectories(&rows, out, &mut rep)?;
    rep.table4 = table4_markdown(&rows);
    write_atomic(&out.join("table4.md"), rep.table4.as_bytes())?;
    write_atomic(&out.join("report.md"), report_md(&sweeps, &rep).as_bytes())?;
    Ok(rep)
}

/// `report.md`: the sweeps read, the figures drawn, what was skipped, and Table 4.
fn report_md(sweeps: &[PathBuf], rep: &ReportOutput) -> String {
    let mut md = String::from("# airis report\n\n");
    let _ = writeln!(
        md,
        "Sweeps read: {}\n",
        if sweeps.is_empty() {
            "none".into()
        } else {
            sweeps
                .iter()
                .map(|d| format!("`{}`", d.display()))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
    md.push_str("## Figures\n\n");
    for (f, what) in &rep.figures {
        let _ = writeln!(md, "- {what}: `{f}.png`, `{f}.svg`");
    }
    if !rep.notes.is_empty() {
        md.push_str("\n## Skipped\n\n");
        for n in &rep.notes {
            let _ = writeln!(md, "- {n}");
        }
    }
    md.push_str("\n## Table 4\n\n");
    md.push_str(&rep.table4);
    md
}

pub fn run(args: ReportArgs) -> Result<()> {
    anyhow::ensure!(args.dir.is_dir(), "{}: not a directory", args.dir.display());
    let out = args.out.unwrap_or_else(|| args.dir.join("report"));
    let t = std::time::Instant::now();
    let rep = render_with(&args.dir, &out, &args.one_policy)?;
    for n in &rep.notes {
        eprintln!("note: {n}");
    }
    eprintln!(
        "report: {} figures (PNG + SVG), table4.md, report.md in {:.2} s -> {}",
        rep.figures.len(),
        t.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}
