//! The committed results stay true: every trained policy under `results/` still flies, on the
//! current simulator, exactly the episode its row (and so docs/RESULTS.md and docs/SWEEPS.md)
//! reports. Regression guard for the previous session's knife-edge checkpoints, whose numbers
//! moved when the simulator changed at the ulp level after training.

use airis::backend::BackendKind;
use airis::learn::eval::eval;
use std::path::Path;

/// The policy in `dir` flies, greedily, the episode its committed `summary` (an `airis eval`
/// summary.json) reports: throughput, slots and crash.
fn flies_its_summary(dir: &Path, summary: &Path) {
    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap();
    let m = eval(dir, 1, BackendKind::Cpu, false, 0)
        .unwrap()
        .result
        .episodes[0];
    let what = dir.display().to_string();
    assert_eq!(
        m.throughput as f64,
        want["throughput"].as_f64().unwrap(),
        "{what}"
    );
    assert_eq!(m.n_tau as f64, want["n_tau"].as_f64().unwrap(), "{what}");
    assert_eq!(m.crashed != 0, want["crashed"].as_bool().unwrap(), "{what}");
}

#[test]
fn committed_policies_reproduce_their_rows() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("results");
    let mut checked = 0;
    for sweep in [
        "sweep-train-energy",
        "sweep-train",
        "sweep-pure-energy",
        "sweep-pure-staged",
        "sweep-pure-train",
        "sweep-pure-ct",
    ] {
        let dir = root.join(sweep);
        let text = std::fs::read_to_string(dir.join("results.json")).unwrap();
        let res: serde_json::Value = serde_json::from_str(&text).unwrap();
        for row in res["rows"].as_array().unwrap() {
            // The best crash-free policy, or the final one where no evaluation was crash-free.
            let run = dir.join(row["run_dir"].as_str().unwrap());
            let best = run.join("best");
            let has_best = best.is_dir();
            let policy = if has_best {
                best
            } else {
                run.join("checkpoint")
            };
            let ev = eval(&policy, 1, BackendKind::Cpu, false, 0).unwrap();
            let m = ev.result.episodes[0];
            let what = format!("{sweep}/{}", row["run_dir"]);
            assert_eq!(
                m.throughput as f64,
                row["throughput"].as_f64().unwrap(),
                "{what}"
            );
            assert_eq!(m.n_tau as f64, row["n_tau"].as_f64().unwrap(), "{what}");
            assert_eq!(m.charges as f64, row["charges"].as_f64().unwrap(), "{what}");
            let row_crashed = row["crashed"].as_f64().unwrap() != 0.0;
            assert_eq!(m.crashed != 0, row_crashed, "{what}");
            // best/ holds a crash-free policy by construction.
            assert!(!(has_best && row_crashed), "{what}");
            checked += 1;
        }
    }
    assert_eq!(checked, 11 + 4 + 11 + 11 + 3 + 1);
    // The pure-RL runs (results/pure/NAME/{best,final}): each policy flies exactly the
    // episode of its committed `eval/summary.json`, which docs/RESULTS.md reports.
    let pure = root.join("pure");
    let mut n_pure = 0;
    for run in std::fs::read_dir(&pure).unwrap() {
        let run = run.unwrap().path();
        for which in ["best", "final"] {
            let dir = run.join(which);
            flies_its_summary(&dir, &dir.join("eval/summary.json"));
            let what = dir.display().to_string();
            // Pure RL: every labelled aid was off in the run that produced the policy.
            let st: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap())
                    .unwrap();
            let cfg: toml::Table = st["config_toml"].as_str().unwrap().parse().unwrap();
            let t = &cfg["train"];
            assert_eq!(t["demo_episodes"].as_integer(), Some(0), "{what}");
            assert_eq!(t["pretrain_updates"].as_integer(), Some(0), "{what}");
            assert_eq!(t["bc_weight"].as_float(), Some(0.0), "{what}");
            assert_eq!(t["demo_margin"].as_float(), Some(0.0), "{what}");
            assert_eq!(t["dagger"].as_bool(), Some(false), "{what}");
            n_pure += 1;
        }
    }
    assert_eq!(n_pure, 2 * 75);
    // The previous session's pure-RL runs with the paper's settings.
    for (run, throughput) in [("maddpoc-pure", 32.0), ("ct-maddpg-p1", 1624.0)] {
        let ev = eval(&root.join(run), 1, BackendKind::Cpu, false, 0).unwrap();
        let m = ev.result.episodes[0];
        assert_eq!(m.throughput.round(), throughput, "{run}");
        assert_eq!(m.crashed, 0, "{run}");
    }
}

/// The committed generalists (results/generalist*/NAME/{best,final}, one policy trained once over
/// configs/generalist*.toml): pure RL, and each flies on the current simulator exactly the rows of
/// its committed benchmark files: the whole Table-4 grid, and the first 24 held-out scenarios
/// (env i's scenario depends on i alone, so a shorter run flies the same first rows), each with
/// the return guard where its `scenarios.json` says it was flown with it.
#[test]
fn committed_generalists_reproduce_their_benchmark_rows() {
    use airis::learn::eval::{eval_with, EvalRequest};
    let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("results");
    let mut checked = 0;
    let runs = [
        "generalist",
        "generalist-guard",
        "generalist-clock",
        "generalist-parallel",
        "generalist-frame",
        "generalist-frame-9k",
        "generalist-frame-9kv",
        "generalist-frame-9kc",
        "generalist-frame-long",
        "generalist-ct",
        "generalist-ct-clock",
    ]
    .iter()
    .map(|r| results.join(r))
    .filter(|r| r.is_dir())
    .flat_map(|root| std::fs::read_dir(root).unwrap());
    for run in runs {
        let run = run.unwrap().path();
        if !run.join("best").is_dir() {
            continue; // results/generalist/specialists: evaluations of other runs
        }
        for which in ["best", "final"] {
            let dir = run.join(which);
            flies_its_summary(&dir, &dir.join("eval/summary.json"));
            let st: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap())
                    .unwrap();
            let cfg: toml::Table = st["config_toml"].as_str().unwrap().parse().unwrap();
            let t = &cfg["train"];
            assert_eq!(t["demo_episodes"].as_integer(), Some(0));
            assert_eq!(t["bc_weight"].as_float(), Some(0.0));
            assert_eq!(t["dagger"].as_bool(), Some(false));
            assert_eq!(cfg["env_dist"]["enabled"].as_bool(), Some(true));
            for bench in [
                "heldout-table4",
                "heldout",
                "heldout-p1",
                "heldout-table4-unguarded",
                "heldout-unguarded",
            ] {
                let Ok(summary) = std::fs::read_to_string(dir.join(bench).join("scenarios.json"))
                else {
                    continue;
                };
                let summary: serde_json::Value = serde_json::from_str(&summary).unwrap();
                let envs = if bench.starts_with("heldout-table4") {
                    11
                } else {
                    24
                };
                let config = Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("configs")
                    .join(format!("{}.toml", bench.trim_end_matches("-unguarded")));
                let guard = summary["return_guard"].as_bool() == Some(true);
                let sets = [format!("scenario.return_guard={guard}")];
                let req = EvalRequest {
                    config: Some(&config),
                    sets: &sets,
                    envs,
                };
                let ev = eval_with(&dir, &req, BackendKind::Cpu, false, 0).unwrap();
                let text = std::fs::read_to_string(dir.join(bench).join("scenarios.csv")).unwrap();
                for (i, line) in text.lines().skip(1).take(envs).enumerate() {
                    let c: Vec<&str> = line.split(',').collect();
                    let m = &ev.result.episodes[i];
                    let what = format!("{}/{bench} env {i}", dir.display());
                    assert_eq!(m.throughput.to_string(), c[5], "{what}");
                    assert_eq!(
                        (m.crashed != 0) as u8,
                        c[6].parse::<u8>().unwrap(),
                        "{what}"
                    );
                    assert_eq!(m.n_tau.to_string(), c[7], "{what}");
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 2 * 2 * 2, "{checked} benchmark files checked");
}
