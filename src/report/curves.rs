//! `airis curves`: learning curves of training runs — each run's periodic greedy evaluations
//! (`eval.csv`) against wall time and against episodes, with the paper's MADDPOC, the heuristic
//! and the throughput bound as reference lines.

use super::plot::{color_of, line_chart, LineChart, Series};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct CurvesArgs {
    /// Training output folders, each as NAME=DIR (NAME labels the line).
    #[arg(long = "run", value_name = "NAME=DIR", required = true)]
    pub runs: Vec<String>,
    /// Horizontal reference lines as NAME=VALUE (bit/Hz), e.g. "paper MADDPOC=4263".
    #[arg(long = "reference", value_name = "NAME=VALUE")]
    pub references: Vec<String>,
    /// Output path: writes OUT_wall.{png,svg} and OUT_episode.{png,svg} (an extension .png or
    /// .svg on OUT is dropped; with it kept, both charts were written to the one OUT.png).
    #[arg(long)]
    pub out: PathBuf,
}

/// (episode, wall s, throughput) of every crash-free greedy evaluation; a crashed one counts 0.
/// Columns are found by name in the header (`EVAL_HEADER`); a file without them or with a row
/// that is not numbers is refused with its path and line (such rows used to be skipped, so a
/// damaged file plotted a curve with holes and no word).
pub fn read_evals(dir: &Path) -> Result<Vec<(f64, f64, f64)>> {
    let p = dir.join("eval.csv");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        bail!("{}: empty (not even a header)", p.display());
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        names.iter().position(|c| *c == name).with_context(|| {
            format!(
                "{}: no column {name:?} in the header {header:?}",
                p.display()
            )
        })
    };
    let cols = [
        col("episode")?,
        col("wall_s")?,
        col("throughput")?,
        col("crashed")?,
    ];
    let mut out = Vec::new();
    for (i, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let mut v = [0.0; 4];
        for (x, &k) in v.iter_mut().zip(&cols) {
            *x = cells
                .get(k)
                .and_then(|c| c.parse::<f64>().ok())
                .with_context(|| {
                    format!(
                        "{}:{}: {:?} has no number in column {:?}",
                        p.display(),
                        i + 1,
                        line,
                        names[k]
                    )
                })?;
        }
        let [ep, wall, thr, crashed] = v;
        out.push((ep, wall, if crashed == 0.0 { thr } else { 0.0 }));
    }
    Ok(out)
}

fn pair(s: &str) -> Result<(String, String)> {
    match s.split_once('=') {
        Some((a, b)) if !a.is_empty() && !b.is_empty() => Ok((a.to_string(), b.to_string())),
        _ => bail!("expected NAME=VALUE, got {s:?}"),
    }
}

pub fn run(args: CurvesArgs) -> Result<()> {
    let mut runs = Vec::new();
    for r in &args.runs {
        let (name, dir) = pair(r)?;
        runs.push((name, read_evals(Path::new(&dir))?));
    }
    let mut refs = Vec::new();
    for r in &args.references {
        let (name, v) = pair(r)?;
        let v: f64 = v
            .parse()
            .with_context(|| format!("--reference {r}: not a number"))?;
        refs.push((name, v));
    }
    let out = match args.out.extension().and_then(|e| e.to_str()) {
        Some("png" | "svg") => args.out.with_extension(""),
        _ => args.out.clone(),
    };
    if let Some(parent) = out.parent() {
        std::fs::create_dir_all(parent)?;
    }
    for (axis, label, pick) in [
        ("wall", "wall time [s]", 1usize),
        ("episode", "training episodes", 0),
    ] {
        let mut series = Vec::new();
        let mut x_max: f64 = 1.0;
        for (i, (name, ev)) in runs.iter().enumerate() {
            let pts: Vec<(f64, f64)> = ev
                .iter()
                .map(|e| (if pick == 1 { e.1 } else { e.0 }, e.2))
                .collect();
            x_max = pts.iter().map(|p| p.0).fold(x_max, f64::max);
            let mut s = Series::new(name, color_of(name, i), pts);
            s.markers = false;
            series.push(s);
        }
        for (j, (name, v)) in refs.iter().enumerate() {
            let mut s = Series::new(
                name,
                color_of(name, runs.len() + j),
                vec![(0.0, *v), (x_max, *v)],
            );
            s.markers = false;
            s.dashed = true;
            series.push(s);
        }
        let base = PathBuf::from(format!("{}_{axis}", out.display()));
        line_chart(
            &base,
            &LineChart {
                title: "Greedy evaluation during training (crashed = 0)".into(),
                x_label: label.into(),
                y_label: "throughput [bit/Hz]".into(),
                series,
                headroom: 0.25,
            },
        )?;
    }
    Ok(())
}
