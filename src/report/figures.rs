//! The paper's Section V figures, one function per figure: each draws its figure (PNG + SVG)
//! into `out` when the rows hold its data, else adds a note saying what was missing.

use super::plot::{color_of, line_chart, LineChart, Series};
use super::rows::{moving_average, read_returns, Located, Recipe};
use super::table4::{PaperRow, PAPER_TABLE4};
use super::traj;
use super::ReportOutput;
use crate::learn::Algo;
use crate::sweep::{ResultRow, SweepAlgo, TrajectoryMeta};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::Path;

fn label(r: &Located) -> String {
    match r.recipe {
        Recipe::Builtin => format!("{} ({})", r.row.algorithm, r.flown.as_str()),
        rc if r.name.is_empty() => {
            format!("{} ({}, {})", r.row.algorithm, r.flown.as_str(), rc.words())
        }
        rc => format!(
            "{} ({}, {}, {})",
            r.row.algorithm,
            r.flown.as_str(),
            rc.words(),
            r.name
        ),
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

/// Fig. 6: reward convergence of every learned algorithm at the default point.
pub(super) fn fig6_reward_convergence(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
) -> Result<()> {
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
        rep.notes.push(
            "Fig. 6 (reward convergence) skipped: no training runs (metrics.csv of learned \
             algorithms at E_Mmax 35000 J, E_Amax 15000 J) under the directory"
                .into(),
        );
    } else {
        line_chart(
            &out.join("fig6_reward_convergence"),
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
    Ok(())
}

/// Fig. 7: throughput vs K over seeded random layouts.
pub(super) fn fig7_throughput_vs_k(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
) -> Result<()> {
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
            &out.join("fig7_throughput_vs_k"),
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
        rep.notes
            .push("Fig. 7 (throughput vs K) skipped: no sweep over random layouts (grid.k)".into());
    }
    Ok(())
}

/// The paper's MADDPOC throughput of Table 4 along one energy axis, as a dashed series.
fn paper_series(filter: &dyn Fn(&PaperRow) -> bool, x: &dyn Fn(&PaperRow) -> f64) -> Series {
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
}

/// A throughput-vs-energy figure over the base layout's rows that `sel` keeps, with its caption
/// in the report and the note when it is skipped.
struct EnergyPlot<'a> {
    name: &'a str,
    title: &'a str,
    x_label: &'a str,
    sel: &'a dyn Fn(&ResultRow) -> bool,
    x: &'a dyn Fn(&ResultRow) -> f64,
    paper: Series,
    caption: &'a str,
    skipped: &'a str,
}

/// Draws `plot` when some group has at least two points, else notes it as skipped.
fn energy_plot(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
    plot: EnergyPlot,
) -> Result<()> {
    let EnergyPlot {
        name,
        title,
        x_label,
        sel,
        x,
        paper,
        caption,
        skipped,
    } = plot;
    let pts = rows
        .iter()
        .filter(|r| r.row.layout == "base" && sel(&r.row));
    let mut series = Vec::new();
    // The return-guard recipes are shaded by their rank among themselves, not by the series
    // index, so that each gets its own shade however the other series interleave.
    let mut guards = 0;
    for (i, (label, g)) in group(pts).into_iter().enumerate() {
        let mut p: Vec<(f64, f64)> = g.iter().map(|r| (x(&r.row), r.row.throughput)).collect();
        p.sort_by(|a, b| a.0.total_cmp(&b.0));
        if p.len() >= 2 {
            let shade = if label.contains("return guard") {
                guards += 1;
                guards - 1
            } else {
                i
            };
            series.push(Series::new(&label, color_of(&label, shade), p));
        }
    }
    if series.is_empty() {
        rep.notes.push(skipped.into());
        return Ok(());
    }
    series.push(paper);
    line_chart(
        &out.join(name),
        &LineChart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: "accumulated throughput (bit/Hz)".into(),
            series,
            headroom: 0.3,
        },
    )?;
    rep.figures.push((name.into(), caption.into()));
    Ok(())
}

/// Fig. 8: throughput vs E_Mmax at E_Amax 15000 J (base layout), with the paper's MADDPOC.
pub(super) fn fig8_throughput_vs_emmax(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
) -> Result<()> {
    let plot = EnergyPlot {
        name: "fig8_throughput_vs_emmax",
        title: "Accumulated throughput vs MUAV's max energy (E_Amax 15000 J)",
        x_label: "E_Mmax (J)",
        sel: &|r| r.e_amax == 15000.0,
        x: &|r| r.e_mmax,
        paper: paper_series(&|p| p.e_amax == 15000.0, &|p| p.e_mmax),
        caption: "Fig. 8",
        skipped: "Fig. 8 (throughput vs E_Mmax) skipped: fewer than two E_Mmax values at E_Amax \
                  15000 J",
    };
    energy_plot(rows, out, rep, plot)
}

/// Companion of Fig. 9 for the built-in policies: throughput vs E_Amax at E_Mmax 45000 J.
pub(super) fn fig9b_throughput_vs_eamax(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
) -> Result<()> {
    let plot = EnergyPlot {
        name: "fig9b_throughput_vs_eamax",
        title: "Accumulated throughput vs AUAV's max energy (E_Mmax 45000 J)",
        x_label: "E_Amax (J)",
        sel: &|r| r.e_mmax == 45000.0,
        x: &|r| r.e_amax,
        paper: paper_series(&|p| p.e_mmax == 45000.0, &|p| p.e_amax),
        caption: "Fig. 9 companion (final throughput per E_Amax)",
        skipped: "Fig. 9b (throughput vs E_Amax) skipped: fewer than two E_Amax values at E_Mmax \
                  45000 J",
    };
    energy_plot(rows, out, rep, plot)
}

/// Fig. 9: MADDPOC reward curves for several E_Amax at E_Mmax 45000 J; one recipe per figure: pure
/// RL where it was run, else the teacher-aided variant.
pub(super) fn fig9_reward_vs_eamax(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
) -> Result<()> {
    let at45 = |r: &&Located| {
        r.row.algorithm == SweepAlgo::Learned(Algo::Maddpoc)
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
            &out.join("fig9_reward_vs_eamax"),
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
        rep.notes.push(
            "Fig. 9 (reward curves per E_Amax) skipped: needs maddpoc training runs (metrics.csv) \
             at E_Mmax 45000 J for at least two E_Amax values"
                .into(),
        );
    }
    Ok(())
}

/// Figs. 10 / 11: every trajectory the sweeps wrote, P1 (Fig. 10) and P2 (Fig. 11).
pub(super) fn fig10_11_trajectories(
    rows: &[Located],
    out: &Path,
    rep: &mut ReportOutput,
) -> Result<()> {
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
        // A learned row's name carries its recipe: the same algorithm at the same point from
        // two recipes' sweeps would otherwise overwrite one figure.
        let (who, words) = match r.recipe {
            Recipe::Builtin => (r.row.algorithm.to_string(), r.row.algorithm.to_string()),
            rc => (
                format!("{}_{}", r.row.algorithm, rc.slug()),
                format!("{} ({})", r.row.algorithm, rc.words()),
            ),
        };
        let name = format!(
            "fig{num}_trajectory_{}_{who}_em{}_ea{}",
            meta.scenario, r.row.e_mmax, r.row.e_amax
        );
        traj::trajectory_figure(
            &out.join(&name),
            &traj::TrajFigure {
                title: format!("Trajectories, {what}: {words}"),
                meta: &meta,
                rows: &pts,
            },
        )?;
        n_traj[p1 as usize] += 1;
        rep.figures.push((
            name,
            format!(
                "Fig. {num} ({words}, E_Mmax {} J, E_Amax {} J)",
                r.row.e_mmax, r.row.e_amax
            ),
        ));
    }
    if n_traj[1] == 0 {
        rep.notes.push("Fig. 10 (P1 trajectory) skipped: no P1 trajectory (grid.trajectories with scenario P1)".into());
    }
    if n_traj[0] == 0 {
        rep.notes.push("Fig. 11 (P2 trajectories) skipped: no P2 trajectory (grid.trajectories with scenario P2)".into());
    }
    Ok(())
}
