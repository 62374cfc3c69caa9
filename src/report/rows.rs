//! The data a report reads: the complete sweeps under a directory, their result rows (with the
//! recipe behind each learned row) and training runs' reward curves.

use crate::sweep::{Manifest, ResultRow, Results};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// A result row with the sweep directory it came from.
#[derive(Clone, Debug)]
pub struct Located {
    pub dir: PathBuf,
    pub row: ResultRow,
    pub recipe: Recipe,
    /// The rules the row's policy flew ("P1" or "P2"): a learned row's own run config says
    /// (CT-MADDPG flies P1 rules at any grid point, MODEL.md §6), else the sweep's scenario.
    pub flown: String,
    /// A "one policy" row's recipe: the folder that holds its runs (`results/generalist-clock`
    /// → "generalist-clock"), so two recipes' seeds are two rows, not one mean; "" otherwise.
    pub name: String,
}

impl Located {
    /// A row of the sweep in `dir`, with its recipe and rules read from its run's config.toml
    /// (so older sweeps are labelled too).
    pub fn of(dir: &Path, row: ResultRow) -> Result<Located> {
        let (recipe, flown) = if row.run_dir.is_empty() {
            (Recipe::Builtin, row.scenario.clone())
        } else {
            let p = dir.join(&row.run_dir).join("config.toml");
            let text =
                std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
            // The number of environments only rescales a legacy key the aids do not depend on.
            let cfg = crate::learn::train::config_of_run(&text, 1)
                .with_context(|| format!("reading the training config {}", p.display()))?;
            let flown = if cfg.scenario.charging { "P2" } else { "P1" };
            (Recipe::of_config(&cfg), flown.to_string())
        };
        Ok(Located {
            dir: dir.to_path_buf(),
            row,
            recipe,
            flown,
            name: String::new(),
        })
    }
}

/// How a row's policy came about: a built-in policy, or a training run with or without the
/// teacher's aids (read from the run's own config.toml, [`Located::of`]). A
/// pure-RL run with `train.stages` is its own recipe, so the staged grid and the one-stage grid
/// at the same points both keep their rows; it sorts first, so figures that draw one recipe
/// draw it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Recipe {
    Builtin,
    PureRlStaged,
    PureRl,
    TeacherAided,
    /// One policy trained once over a scenario distribution, flown at each point (`airis eval
    /// --config configs/heldout-table4.toml`), the mean over the seeds found.
    OnePolicy,
    /// The same, trained and flown with `scenario.return_guard` (MODEL.md §3.5; a departure).
    OnePolicyGuarded,
}

impl Recipe {
    /// The recipe of a training run with config `cfg`.
    pub fn of_config(cfg: &crate::config::Config) -> Recipe {
        if cfg.train.aids_on() {
            Recipe::TeacherAided
        } else if !cfg.train.stages.is_empty() {
            Recipe::PureRlStaged
        } else {
            Recipe::PureRl
        }
    }

    /// The recipe in a file name ("" for built-in policies).
    pub fn slug(self) -> &'static str {
        match self {
            Recipe::Builtin => "",
            Recipe::PureRlStaged => "pure-rl-staged",
            Recipe::PureRl => "pure-rl",
            Recipe::TeacherAided => "teacher-aided",
            Recipe::OnePolicy => "one-policy",
            Recipe::OnePolicyGuarded => "one-policy-guard",
        }
    }

    /// The words a label carries after the scenario ("" for built-in policies).
    pub fn words(self) -> &'static str {
        match self {
            Recipe::Builtin => "",
            Recipe::PureRlStaged => "pure RL, staged",
            Recipe::PureRl => "pure RL",
            Recipe::TeacherAided => "teacher-aided",
            Recipe::OnePolicy => "one policy for every scenario",
            Recipe::OnePolicyGuarded => "one policy for every scenario, return guard",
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
            let loc = Located::of(d, row)?;
            let r = &loc.row;
            let key = (
                loc.recipe,
                r.algorithm.name(),
                r.scenario.clone(),
                r.e_mmax.to_bits(),
                r.e_amax.to_bits(),
                r.k,
                r.layout.clone(),
            );
            if seen.insert(key) {
                out.push(loc);
            }
        }
    }
    Ok(out)
}

/// The "one policy" rows: every `airis eval` output under `dir` (depth ≤ 4, a folder with
/// `scenarios.json` and `scenarios.csv`) of a run's `best/` policy trained over a scenario
/// distribution, flown over a distribution whose scenarios all have the base layout (the Table-4
/// benchmark, `configs/heldout-table4.toml`, in `RUN/best/heldout-table4/`; a specialist flown
/// there is no such row), averaged per algorithm and energy point over the
/// evaluations found (one per seed): `episodes` is their count, `crashed` the crashed fraction.
pub fn load_one_policy(dir: &Path) -> Result<Vec<Located>> {
    fn walk(d: &Path, depth: u32, found: &mut Vec<PathBuf>) {
        if d.join("scenarios.json").is_file() && d.join("scenarios.csv").is_file() {
            found.push(d.to_path_buf());
            return;
        }
        if depth == 0 {
            return;
        }
        let mut subs: Vec<PathBuf> = std::fs::read_dir(d)
            .map(|rd| {
                rd.filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.is_dir())
                    .collect()
            })
            .unwrap_or_default();
        subs.sort();
        for s in subs {
            walk(&s, depth - 1, found);
        }
    }
    let mut found = Vec::new();
    walk(dir, 4, &mut found);
    // (recipe, its folder's name, algorithm, e_mmax bits, e_amax bits) -> sums of the columns,
    // the count, the first folder.
    type Point = (Recipe, String, String, u64, u64);
    let mut acc: std::collections::BTreeMap<Point, (Vec<f64>, u32, PathBuf)> = Default::default();
    for d in found {
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(d.join("scenarios.json"))
                .with_context(|| format!("reading {}", d.display()))?,
        )
        .with_context(|| format!("parsing {}/scenarios.json", d.display()))?;
        // Policies trained over a distribution, flown over one; the best/ policy of each run
        // (as the sweeps score their learned points), so a run counts once.
        let of_best = d
            .parent()
            .and_then(|p| p.file_name())
            .is_some_and(|n| n == "best");
        if summary["one_policy"].as_bool() != Some(true)
            || summary["distribution"].as_bool() != Some(true)
            || !of_best
        {
            continue;
        }
        let algo = summary["algorithm"]
            .as_str()
            .unwrap_or("maddpoc")
            .to_string();
        // A policy trained with the return guard is a row of its own recipe when flown with it;
        // flown without it (a diagnostic: how often it would crash alone), or a policy trained
        // without it flown with it, is no row.
        let flown_guard = summary["return_guard"].as_bool() == Some(true);
        let trained_guard = trained_with_return_guard(d.parent().unwrap_or(&d));
        let recipe = match (trained_guard, flown_guard) {
            (false, false) => Recipe::OnePolicy,
            (true, true) => Recipe::OnePolicyGuarded,
            _ => continue,
        };
        // RECIPE/RUN/best/BENCH: the recipe's folder names the row.
        let name = d
            .ancestors()
            .nth(3)
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let text = std::fs::read_to_string(d.join("scenarios.csv"))?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
        let col = |n: &str| header.iter().position(|h| *h == n);
        let cols = [
            "e_mmax",
            "e_amax",
            "throughput",
            "n_tau",
            "charges",
            "e_m_pct",
            "e_a_pct",
            "crashed",
        ];
        let (Some(layout), Some(idx)) = (
            col("layout"),
            cols.iter().map(|c| col(c)).collect::<Option<Vec<usize>>>(),
        ) else {
            continue;
        };
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        if rows.is_empty() || rows.iter().any(|r| r.get(layout) != Some(&"base")) {
            continue;
        }
        for r in rows {
            let v: Vec<f64> = idx
                .iter()
                .map(|&i| r[i].parse().unwrap_or(f64::NAN))
                .collect();
            let e = acc
                .entry((
                    recipe,
                    name.clone(),
                    algo.clone(),
                    v[0].to_bits(),
                    v[1].to_bits(),
                ))
                .or_insert_with(|| (vec![0.0; v.len()], 0, d.clone()));
            e.0.iter_mut().zip(&v).for_each(|(a, x)| *a += x);
            e.1 += 1;
        }
    }
    let mut out = Vec::new();
    for ((recipe, name, algo, _, _), (sum, n, d)) in acc {
        let m: Vec<f64> = sum.iter().map(|x| x / n as f64).collect();
        let Some(algorithm) = crate::sweep::SweepAlgo::parse(&algo) else {
            continue;
        };
        out.push(Located {
            dir: d,
            row: ResultRow {
                job: 0,
                algorithm,
                scenario: "P2".into(),
                e_mmax: m[0],
                e_amax: m[1],
                k: 0,
                layout: "base".into(),
                episodes: n,
                n_tau: m[3],
                charges: m[4],
                e_m_pct: m[5],
                e_a_pct: m[6],
                throughput: m[2],
                throughput_std: 0.0,
                energy_efficiency: m[2] / (m[0] + m[1]),
                crashed: m[7],
                episode_return: None,
                trajectory: String::new(),
                run_dir: String::new(),
            },
            recipe,
            flown: if algo == "ct-maddpg" { "P1" } else { "P2" }.into(),
            name,
        });
    }
    Ok(out)
}

/// Whether the policy in `dir` (its `state.json`) was trained with `scenario.return_guard`.
fn trained_with_return_guard(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("state.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|st| st["config_toml"].as_str().map(str::to_string))
        .and_then(|c| c.parse::<toml::Table>().ok())
        .and_then(|c| c.get("scenario")?.get("return_guard")?.as_bool())
        .unwrap_or(false)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_average_is_trailing() {
        let pts: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        let m = moving_average(&pts, 2);
        assert_eq!(m[0].1, 0.0);
        assert_eq!(m[1].1, 0.5);
        assert_eq!(m[4].1, 3.5);
    }
}
