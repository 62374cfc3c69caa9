//! `airis report DIR`: the paper's Section V figures and Table 4 from sweep results (and
//! training metrics) found under DIR.
//!
//! It reads every `results.json` of a complete sweep below DIR (shard directories, whose
//! `manifest.json` names a shard, are skipped: merge them first), the trajectories they point
//! to, and the `metrics.csv` of their learned runs, and writes SVG + PNG figures, `table4.md`
//! (the paper's published Table 4, labelled "paper", next to ours) and `report.md` (what was
//! drawn from what, and what was skipped for lack of data).

pub mod curves;
pub mod plot;
pub mod traj;

use crate::sweep::{Manifest, ResultRow, Results, TrajectoryMeta};
use anyhow::{Context, Result};
use clap::Args;
use plot::{color_of, line_chart, LineChart, Series};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ReportArgs {
    /// Directory holding sweep output directories (searched three levels deep).
    pub dir: PathBuf,
    /// Where to write figures and tables (default: DIR/report).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One row of the paper's Table 4 (MADDPOC, P2, the paper's unpublished GN layout).
pub struct PaperRow {
    pub index: u32,
    pub e_mmax: f64,
    pub e_amax: f64,
    pub n_tau: u32,
    pub charges: &'static str,
    pub e_m: &'static str,
    pub e_a: &'static str,
    pub throughput: f64,
    pub ee: f64,
}

macro_rules! paper {
    ($($i:expr, $em:expr, $ea:expr, $n:expr, $c:expr, $m:expr, $a:expr, $t:expr, $ee:expr;)*) => {
        &[$(PaperRow { index: $i, e_mmax: $em, e_amax: $ea, n_tau: $n, charges: $c, e_m: $m,
            e_a: $a, throughput: $t, ee: $ee }),*]
    };
}

/// Reference data: the paper's published Table 4 (MADDPOC), transcribed from maddpoc.tex.
pub const PAPER_TABLE4: &[PaperRow] = paper! {
    1, 30000.0, 15000.0, 270, "2", "5.05%", "<1%", 3563.0, 0.0792;
    2, 32500.0, 15000.0, 291, "3", "<1%", "15.03%", 3762.0, 0.0792;
    3, 35000.0, 15000.0, 316, "3", "<1%", "1.2%", 4263.0, 0.0853;
    4, 37500.0, 15000.0, 317, "3", "7.39%", "1.40%", 4187.0, 0.0798;
    4, 37500.0, 15000.0, 318, "4", "<1%", "17.37%", 4151.0, 0.0791;
    5, 40000.0, 15000.0, 340, "4", "<1%", "8.57%", 4449.0, 0.0809;
    6, 42500.0, 15000.0, 358, "4", "3.67%", "2.31%", 4620.0, 0.0803;
    7, 45000.0, 15000.0, 368, "5", "1.25%", "13.53%", 4773.0, 0.0796;
    8, 45000.0, 12500.0, 365, "5", "<1%", "<1%", 4725.0, 0.0822;
    9, 45000.0, 10000.0, 343, "5", "5.80%", "<1%", 4439.0, 0.0807;
    10, 45000.0, 7500.0, 338, "6", "<1%", "12.76%", 4389.0, 0.0836;
    11, 45000.0, 5000.0, 187, "10-13", "\\", "\\", 2299.0, 0.0460;
};

/// A result row with the sweep directory it came from.
#[derive(Clone, Debug)]
pub struct Located {
    pub dir: PathBuf,
    pub row: ResultRow,
    pub recipe: Recipe,
}

/// How a row's policy came about: a built-in policy, or a training run with or without the
/// teacher's aids (read from the run's own config.toml, so older sweeps are labelled too).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Recipe {
    Builtin,
    PureRl,
    TeacherAided,
}

impl Recipe {
    /// The recipe of a row of the sweep in `dir`.
    pub fn of(dir: &Path, row: &ResultRow) -> Result<Recipe> {
        if row.run_dir.is_empty() {
            return Ok(Recipe::Builtin);
        }
        let p = dir.join(&row.run_dir).join("config.toml");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        // The number of environments only rescales a legacy key the aids do not depend on.
        let cfg = crate::learn::train::config_of_run(&text, 1)
            .with_context(|| format!("reading the training config {}", p.display()))?;
        Ok(if cfg.train.aids_on() {
            Recipe::TeacherAided
        } else {
            Recipe::PureRl
        })
    }

    /// The words a label carries after the scenario ("" for built-in policies).
    pub fn words(self) -> &'static str {
        match self {
            Recipe::Builtin => "",
            Recipe::PureRl => "pure RL",
            Recipe::TeacherAided => "teacher-aided",
        }
    }
}

/// Finds the complete sweep result directories under `dir` (depth ≤ 3), in sorted order.
pub fn find_sweeps(dir: &Path) -> Result<(Vec<PathBuf>, Vec<String>)> {
    let mut found = Vec::new();
    let mut notes = Vec::new();
    fn walk(d: &Path, depth: u32, found: &mut Vec<PathBuf>, notes: &mut Vec<String>) -> Result<()> {
        if d.join("results.json").is_file() {
            let m: Option<Manifest> = std::fs::read_to_string(d.join("manifest.json"))
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok());
            match m {
                Some(m) if m.shard.is_some() => notes.push(format!(
                    "skipped {} (shard {}/{} of sweep {}: merge the shards with `airis sweep merge`)",
                    d.display(),
                    m.shard.map_or(0, |s| s.index),
                    m.shard.map_or(0, |s| s.count),
                    m.sweep
                )),
                _ => found.push(d.to_path_buf()),
            }
            // A sweep directory's subfolders (train/, trajectories/, …) hold no sweeps.
            return Ok(());
        }
        if depth == 0 {
            return Ok(());
        }
        let mut subs: Vec<PathBuf> = match std::fs::read_dir(d) {
            Ok(rd) => rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir())
                .filter(|p| {
                    let n = p.file_name().map(|n| n.to_string_lossy().into_owned());
                    !n.is_some_and(|n| n.starts_with('.'))
                })
                .collect(),
            Err(_) => vec![],
        };
        subs.sort();
        for s in subs {
            walk(&s, depth - 1, found, notes)?;
        }
        Ok(())
    }
    walk(dir, 3, &mut found, &mut notes)?;
    Ok((found, notes))
}

/// All rows of the sweeps, the first occurrence of each grid point and algorithm kept.
pub fn load_rows(sweeps: &[PathBuf]) -> Result<Vec<Located>> {
    let mut out: Vec<Located> = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    for d in sweeps {
        let p = d.join("results.json");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        let res: Results =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
        for row in res.rows {
            let recipe = Recipe::of(d, &row)?;
            let key = (
                recipe,
                row.algorithm.clone(),
                row.scenario.clone(),
                row.e_mmax.to_bits(),
                row.e_amax.to_bits(),
                row.k,
                row.layout.clone(),
            );
            if seen.insert(key) {
                out.push(Located {
                    dir: d.clone(),
                    row,
                    recipe,
                });
            }
        }
    }
    Ok(out)
}

/// (episode, return) of a training run's `metrics.csv` (column "return", else "option_return").
pub fn read_returns(path: &Path) -> Result<Vec<(f64, f64)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(|h| h.trim().to_string())
        .collect();
    let find = |n: &str| header.iter().position(|h| h == n);
    let ep = find("episode").with_context(|| format!("{}: no episode column", path.display()))?;
    let ret = find("return")
        .or_else(|| find("option_return"))
        .with_context(|| format!("{}: no return column", path.display()))?;
    let mut out = Vec::new();
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let c: Vec<&str> = line.split(',').collect();
        if let (Some(Ok(x)), Some(Ok(y))) = (
            c.get(ep).map(|s| s.trim().parse::<f64>()),
            c.get(ret).map(|s| s.trim().parse::<f64>()),
        ) {
            out.push((x, y));
        }
    }
    Ok(out)
}

/// Trailing moving average over `w` points.
pub fn moving_average(pts: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    let w = w.max(1);
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(pts.len());
    for (i, p) in pts.iter().enumerate() {
        sum += p.1;
        if i >= w {
            sum -= pts[i - w].1;
        }
        out.push((p.0, sum / (i + 1).min(w) as f64));
    }
    out
}

fn label(r: &Located) -> String {
    match r.recipe {
        Recipe::Builtin => format!("{} ({})", r.row.algorithm, r.row.scenario),
        rc => format!("{} ({}, {})", r.row.algorithm, r.row.scenario, rc.words()),
    }
}

/// Groups rows by "algorithm (scenario)", keeping first-seen order.
fn group<'a>(rows: impl Iterator<Item = &'a Located>) -> Vec<(String, Vec<&'a Located>)> {
    let mut out: Vec<(String, Vec<&Located>)> = Vec::new();
    for r in rows {
        let l = label(r);
        match out.iter_mut().find(|(k, _)| *k == l) {
            Some((_, v)) => v.push(r),
            None => out.push((l, vec![r])),
        }
    }
    out
}

/// What the report wrote, and what it skipped.
#[derive(Default, Debug)]
pub struct ReportOutput {
    pub figures: Vec<(String, String)>,
    pub notes: Vec<String>,
    pub table4: String,
}

const DEFAULT_E: (f64, f64) = (35000.0, 15000.0);

fn return_label(w: usize) -> String {
    if w == 1 {
        "episode return (sum of r)".into()
    } else {
        format!("episode return (sum of r), mean of last {w} episodes")
    }
}

/// Moving-average reward curves of the runs' `metrics.csv`, one window for all of them (1/50 of
/// the longest run, 1 to 50 episodes). Returns the series and the window.
fn reward_curves(
    rows: &[&Located],
    series_name: &dyn Fn(&Located) -> String,
) -> Result<(Vec<Series>, usize)> {
    let mut runs = Vec::new();
    for r in rows {
        let p = r.dir.join(&r.row.run_dir).join("metrics.csv");
        runs.push((r, read_returns(&p)?));
    }
    let longest = runs.iter().map(|(_, p)| p.len()).max().unwrap_or(0);
    let w = (longest / 50).clamp(1, 50);
    let mut out = Vec::new();
    for (i, (r, pts)) in runs.iter().enumerate() {
        if pts.is_empty() {
            continue;
        }
        let name = series_name(r);
        let mut s = Series::new(&name, color_of(&name, i), moving_average(pts, w));
        s.markers = false;
        out.push(s);
    }
    Ok((out, w))
}

/// Renders everything it has data for into `out`.
pub fn render_all(dir: &Path, out: &Path) -> Result<ReportOutput> {
    let (sweeps, mut notes) = find_sweeps(dir)?;
    let rows = load_rows(&sweeps)?;
    let mut rep = ReportOutput::default();
    if sweeps.is_empty() {
        notes.push(format!(
            "no sweep results (results.json) under {}",
            dir.display()
        ));
    }
    let fig = |name: &str| out.join(name);

    // Fig. 6: reward convergence of every learned algorithm at the default point.
    let learned: Vec<&Located> = rows
        .iter()
        .filter(|r| {
            !r.row.run_dir.is_empty()
                && r.row.layout == "base"
                && (r.row.e_mmax, r.row.e_amax) == DEFAULT_E
        })
        .collect();
    let (mut curves, w6) = reward_curves(&learned, &label)?;
    if !curves.is_empty() {
        // The built-in policies' episode return at the same point, as flat reference lines.
        let xs = curves.iter().flat_map(|c| c.points.iter().map(|p| p.0));
        let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        for r in rows.iter().filter(|r| {
            r.row.run_dir.is_empty()
                && r.row.layout == "base"
                && (r.row.e_mmax, r.row.e_amax) == DEFAULT_E
        }) {
            if let Some(ret) = r.row.episode_return {
                let name = format!("{} (reference)", label(r));
                let mut s = Series::new(&name, color_of(&label(r), 0), vec![(x0, ret), (x1, ret)]);
                s.dashed = true;
                s.markers = false;
                curves.push(s);
            }
        }
    }
    if curves.is_empty() {
        notes.push(
            "Fig. 6 (reward convergence) skipped: no training runs (metrics.csv of learned \
             algorithms at E_Mmax 35000 J, E_Amax 15000 J) under the directory"
                .into(),
        );
    } else {
        line_chart(
            &fig("fig6_reward_convergence"),
            &LineChart {
                title: "Reward convergence in training (E_Mmax 35000 J, E_Amax 15000 J)".into(),
                x_label: "episode".into(),
                y_label: return_label(w6),
                series: curves,
                headroom: 0.3,
            },
        )?;
        rep.figures
            .push(("fig6_reward_convergence".into(), "Fig. 6".into()));
    }

    // Fig. 7: throughput vs K over seeded random layouts.
    let random_layouts: Vec<&Located> = rows
        .iter()
        .filter(|r| r.row.layout.starts_with('s'))
        .collect();
    let energies: Vec<(f64, f64)> = {
        let mut v: Vec<(f64, f64)> = Vec::new();
        for r in &random_layouts {
            let e = (r.row.e_mmax, r.row.e_amax);
            if !v.contains(&e) {
                v.push(e);
            }
        }
        v
    };
    if let Some(&e7) = energies
        .iter()
        .find(|&&e| e == DEFAULT_E)
        .or(energies.first())
    {
        let mut series = Vec::new();
        let pts = random_layouts
            .iter()
            .copied()
            .filter(|r| (r.row.e_mmax, r.row.e_amax) == e7);
        for (i, (name, g)) in group(pts).into_iter().enumerate() {
            let mut by_k: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
            for r in g {
                by_k.entry(r.row.k).or_default().push(r.row.throughput);
            }
            let mean: Vec<(f64, f64)> = by_k
                .iter()
                .map(|(k, v)| (*k as f64, v.iter().sum::<f64>() / v.len() as f64))
                .collect();
            let band = by_k
                .iter()
                .map(|(k, v)| {
                    let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
                    let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    (*k as f64, lo, hi)
                })
                .collect();
            let n_layouts = by_k.values().map(|v| v.len()).max().unwrap_or(0);
            let mut s = Series::new(
                &format!("{name}, mean of {n_layouts} layouts"),
                color_of(&name, i),
                mean,
            );
            s.band = band;
            series.push(s);
        }
        line_chart(
            &fig("fig7_throughput_vs_k"),
            &LineChart {
                title: format!(
                    "Accumulated throughput vs number of GNs (E_Mmax {} J, E_Amax {} J)",
                    e7.0, e7.1
                ),
                x_label: "number of GNs K (random layouts; band: min-max)".into(),
                y_label: "accumulated throughput (bit/Hz)".into(),
                series,
                headroom: 0.3,
            },
        )?;
        rep.figures
            .push(("fig7_throughput_vs_k".into(), "Fig. 7".into()));
    } else {
        notes
            .push("Fig. 7 (throughput vs K) skipped: no sweep over random layouts (grid.k)".into());
    }

    // Fig. 8: throughput vs E_Mmax at E_Amax 15000 J (base layout), with the paper's MADDPOC.
    let paper_series = |filter: &dyn Fn(&PaperRow) -> bool, x: &dyn Fn(&PaperRow) -> f64| {
        let mut pts: Vec<(f64, f64)> = Vec::new();
        for p in PAPER_TABLE4.iter().filter(|p| filter(p)) {
            // Table 4 lists two runs at 37500 J; the figure uses the first.
            if !pts.iter().any(|q| q.0 == x(p)) {
                pts.push((x(p), p.throughput));
            }
        }
        let mut s = Series::new("maddpoc (P2), paper Table 4", color_of("paper", 0), pts);
        s.dashed = true;
        s
    };
    let energy_plot = |name: &str,
                       title: &str,
                       x_label: &str,
                       sel: &dyn Fn(&ResultRow) -> bool,
                       x: &dyn Fn(&ResultRow) -> f64,
                       paper: Series|
     -> Result<bool> {
        let pts = rows
            .iter()
            .filter(|r| r.row.layout == "base" && sel(&r.row));
        let mut series = Vec::new();
        for (i, (label, g)) in group(pts).into_iter().enumerate() {
            let mut p: Vec<(f64, f64)> = g.iter().map(|r| (x(&r.row), r.row.throughput)).collect();
            p.sort_by(|a, b| a.0.total_cmp(&b.0));
            if p.len() >= 2 {
                series.push(Series::new(&label, color_of(&label, i), p));
            }
        }
        if series.is_empty() {
            return Ok(false);
        }
        series.push(paper);
        line_chart(
            &fig(name),
            &LineChart {
                title: title.into(),
                x_label: x_label.into(),
                y_label: "accumulated throughput (bit/Hz)".into(),
                series,
                headroom: 0.3,
            },
        )?;
        Ok(true)
    };
    if energy_plot(
        "fig8_throughput_vs_emmax",
        "Accumulated throughput vs MUAV's max energy (E_Amax 15000 J)",
        "E_Mmax (J)",
        &|r| r.e_amax == 15000.0,
        &|r| r.e_mmax,
        paper_series(&|p| p.e_amax == 15000.0, &|p| p.e_mmax),
    )? {
        rep.figures
            .push(("fig8_throughput_vs_emmax".into(), "Fig. 8".into()));
    } else {
        notes.push(
            "Fig. 8 (throughput vs E_Mmax) skipped: fewer than two E_Mmax values at E_Amax 15000 J"
                .into(),
        );
    }
    // Companion of Fig. 9 for the built-in policies: throughput vs E_Amax at E_Mmax 45000 J.
    if energy_plot(
        "fig9b_throughput_vs_eamax",
        "Accumulated throughput vs AUAV's max energy (E_Mmax 45000 J)",
        "E_Amax (J)",
        &|r| r.e_mmax == 45000.0,
        &|r| r.e_amax,
        paper_series(&|p| p.e_mmax == 45000.0, &|p| p.e_amax),
    )? {
        rep.figures.push((
            "fig9b_throughput_vs_eamax".into(),
            "Fig. 9 companion (final throughput per E_Amax)".into(),
        ));
    } else {
        notes.push("Fig. 9b (throughput vs E_Amax) skipped: fewer than two E_Amax values at E_Mmax 45000 J".into());
    }

    // Fig. 9: MADDPOC reward curves for several E_Amax at E_Mmax 45000 J.
    // One recipe per figure: pure RL where it was run, else the teacher-aided variant.
    let at45 = |r: &&Located| {
        r.row.algorithm == "maddpoc"
            && !r.row.run_dir.is_empty()
            && r.row.layout == "base"
            && r.row.e_mmax == 45000.0
    };
    let recipe9 = rows.iter().filter(at45).map(|r| r.recipe).min();
    let runs9: Vec<&Located> = rows
        .iter()
        .filter(at45)
        .filter(|r| Some(r.recipe) == recipe9)
        .collect();
    let (curves9, w9) = reward_curves(&runs9, &|r| format!("E_Amax = {} J", r.row.e_amax))?;
    if curves9.len() >= 2 {
        let words = recipe9.map_or("", Recipe::words);
        line_chart(
            &fig("fig9_reward_vs_eamax"),
            &LineChart {
                title: format!(
                    "MADDPOC ({words}) reward curves for different AUAV max energy (E_Mmax 45000 J)"
                ),
                x_label: "episode".into(),
                y_label: return_label(w9),
                series: curves9,
                headroom: 0.3,
            },
        )?;
        rep.figures
            .push(("fig9_reward_vs_eamax".into(), "Fig. 9".into()));
    } else {
        notes.push(
            "Fig. 9 (reward curves per E_Amax) skipped: needs maddpoc training runs (metrics.csv) \
             at E_Mmax 45000 J for at least two E_Amax values"
                .into(),
        );
    }

    // Fig. 10 / 11: trajectories.
    let mut n_traj = [0usize; 2];
    for r in rows.iter().filter(|r| !r.row.trajectory.is_empty()) {
        let csv = r.dir.join(&r.row.trajectory);
        let meta_path = csv.with_extension("json");
        let text = std::fs::read_to_string(&meta_path)
            .with_context(|| format!("reading {}", meta_path.display()))?;
        let meta: TrajectoryMeta = serde_json::from_str(&text)
            .with_context(|| format!("parsing {}", meta_path.display()))?;
        let pts = traj::read_trajectory(&csv)?;
        // The scenario the episode was flown in (CT-MADDPG flies P1 rules at a P2 grid point).
        let p1 = meta.scenario == "P1";
        let (num, what) = if p1 {
            (10, "non-charging scenario P1")
        } else {
            (11, "charging scenario P2")
        };
        let name = format!(
            "fig{num}_trajectory_{}_{}_em{}_ea{}",
            meta.scenario, r.row.algorithm, r.row.e_mmax, r.row.e_amax
        );
        traj::trajectory_figure(
            &fig(&name),
            &traj::TrajFigure {
                title: format!("Trajectories, {what}: {}", r.row.algorithm),
                meta: &meta,
                rows: &pts,
            },
        )?;
        n_traj[p1 as usize] += 1;
        rep.figures.push((
            name,
            format!(
                "Fig. {num} ({}, E_Mmax {} J, E_Amax {} J)",
                r.row.algorithm, r.row.e_mmax, r.row.e_amax
            ),
        ));
    }
    if n_traj[1] == 0 {
        notes.push("Fig. 10 (P1 trajectory) skipped: no P1 trajectory (grid.trajectories with scenario P1)".into());
    }
    if n_traj[0] == 0 {
        notes.push("Fig. 11 (P2 trajectories) skipped: no P2 trajectory (grid.trajectories with scenario P2)".into());
    }

    rep.table4 = table4_markdown(&rows);
    crate::io::write_atomic(&out.join("table4.md"), rep.table4.as_bytes())?;
    rep.notes = notes;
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
    crate::io::write_atomic(&out.join("report.md"), md.as_bytes())?;
    Ok(rep)
}

fn pct(v: f64) -> String {
    if v < 1.0 {
        format!("{v:.2}% (<1%)")
    } else {
        format!("{v:.2}%")
    }
}

/// Table 4 as Markdown: for each of the paper's energy points, the paper's row and ours (P2,
/// base layout) for every algorithm that ran there.
pub fn table4_markdown(rows: &[Located]) -> String {
    let mut s = String::new();
    s.push_str(
        "| # | E_Mmax (J) | E_Amax (J) | source | N_tau | charging count | E_M[N_tau] | E_A[N_tau] | \
         throughput (bit/Hz) | energy efficiency (bit/Hz/J) | crashed |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut done: Vec<(f64, f64)> = Vec::new();
    for p in PAPER_TABLE4 {
        let _ = writeln!(
            s,
            "| {} | {} | {} | **paper** (MADDPOC) | {} | {} | {} | {} | {} | {:.4} | |",
            p.index, p.e_mmax, p.e_amax, p.n_tau, p.charges, p.e_m, p.e_a, p.throughput, p.ee
        );
        let e = (p.e_mmax, p.e_amax);
        if done.contains(&e) {
            continue;
        }
        done.push(e);
        // No policy can do better on the canonical layout (src/bound.rs).
        let mut cfg = crate::config::Config::default_paper();
        (cfg.scenario.e_mmax, cfg.scenario.e_amax) = (p.e_mmax, p.e_amax);
        let b = crate::bound::throughput_bound(&cfg);
        let _ = writeln!(
            s,
            "| {} | {} | {} | upper bound (`airis bound`) | {} | {} | | | **{:.0}** | {:.4} | |",
            p.index,
            p.e_mmax,
            p.e_amax,
            b.slots,
            b.charges,
            b.throughput,
            b.throughput / (p.e_mmax + p.e_amax)
        );
        for (r, recipe) in rows
            .iter()
            .map(|r| (&r.row, r.recipe))
            .filter(|(r, _)| r.scenario == "P2" && r.layout == "base" && (r.e_mmax, r.e_amax) == e)
        {
            let src = if r.episodes > 1 {
                format!("ours: {} (mean of {})", r.algorithm, r.episodes)
            } else if recipe == Recipe::Builtin {
                format!("ours: {}", r.algorithm)
            } else {
                format!("ours: {}, {}", r.algorithm, recipe.words())
            };
            let ints = r.episodes == 1;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} | {:.4} | {} |",
                p.index,
                r.e_mmax,
                r.e_amax,
                src,
                if ints {
                    format!("{}", r.n_tau)
                } else {
                    format!("{:.1}", r.n_tau)
                },
                if ints {
                    format!("{}", r.charges)
                } else {
                    format!("{:.2}", r.charges)
                },
                pct(r.e_m_pct),
                pct(r.e_a_pct),
                r.throughput,
                r.energy_efficiency,
                if ints {
                    if r.crashed > 0.0 {
                        "yes".to_string()
                    } else {
                        "no".to_string()
                    }
                } else {
                    format!("{:.0}%", 100.0 * r.crashed)
                }
            );
        }
    }
    s.push_str(
        "\n\"paper\" rows are the published Table 4 of the paper (MADDPOC on its unpublished GN \
         layout), reference data; \"ours\" rows are measured by `airis sweep` on the canonical \
         layout of docs/MODEL.md §1.3 (charging scenario P2); \"upper bound\" rows are `airis bound` on that \
         layout (the slot and charge counts of its relaxed schedule). Energy efficiency = \
         throughput / (E_Mmax + E_Amax).\n",
    );
    s
}

pub fn run(args: ReportArgs) -> Result<()> {
    anyhow::ensure!(args.dir.is_dir(), "{}: not a directory", args.dir.display());
    let out = args.out.unwrap_or_else(|| args.dir.join("report"));
    let t = std::time::Instant::now();
    let rep = render_all(&args.dir, &out)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_table_is_consistent() {
        // EE = throughput / (E_Mmax + E_Amax), as MODEL.md §5 says the paper's column is.
        for p in PAPER_TABLE4 {
            let ee = p.throughput / (p.e_mmax + p.e_amax);
            assert!(
                (ee - p.ee).abs() < 6e-4,
                "row {}: {ee} vs {}",
                p.index,
                p.ee
            );
        }
        assert_eq!(PAPER_TABLE4.len(), 12);
    }

    #[test]
    fn moving_average_is_trailing() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        let m = moving_average(&pts, 2);
        assert_eq!(m[0].1, 0.0);
        assert_eq!(m[1].1, 0.5);
        assert_eq!(m[4].1, 3.5);
    }
}
