//! `airis report`: figures (valid PNG + SVG with readable text) and Table 4 from sweep output.

mod common;
use common::cli::{airis, s, text};
use std::path::Path;

/// Width and height from a PNG's IHDR chunk (after checking the signature).
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

fn sweep(dir: &Path, name: &str, body: &str) {
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg, body).unwrap();
    let o = airis(&[
        "sweep",
        "--config",
        s(&cfg),
        "--out",
        s(&dir.join(format!("runs/{name}"))),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
}

#[test]
fn report_draws_the_section_v_figures_and_table_4() {
    let d = tempfile::tempdir().unwrap();
    sweep(
        d.path(),
        "energy",
        r#"
[sweep]
name = "energy"
scenarios = ["P1", "P2"]
algorithms = ["heuristic", "random"]
[grid]
energy = [[30000, 15000], [35000, 15000], [45000, 15000], [45000, 7500]]
trajectories = [[35000, 15000], [45000, 7500]]
[random]
episodes = 2
"#,
    );
    sweep(
        d.path(),
        "gns",
        r#"
[sweep]
name = "gns"
scenarios = ["P2"]
[grid]
k = [2, 5, 8]
layout_seeds = [1, 2]
"#,
    );
    // A shard directory is not a result: it is skipped with a note.
    let cfg = d.path().join("gns.toml");
    let o = airis(&[
        "sweep",
        "--config",
        s(&cfg),
        "--shard",
        "0/2",
        "--out",
        s(&d.path().join("runs/gns-shard0")),
    ]);
    assert!(o.status.success());

    let runs = d.path().join("runs");
    let out = d.path().join("fig");
    let o = airis(&["report", s(&runs), "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(err.contains("Fig. 6 (reward convergence) skipped"), "{err}");
    assert!(
        err.contains("skipped") && err.contains("gns-shard0"),
        "{err}"
    );

    for f in [
        "fig7_throughput_vs_k",
        "fig8_throughput_vs_emmax",
        "fig9b_throughput_vs_eamax",
        "fig10_trajectory_P1_heuristic_em35000_ea15000",
        "fig11_trajectory_P2_heuristic_em35000_ea15000",
        "fig11_trajectory_P2_heuristic_em45000_ea7500",
        "fig11_trajectory_P2_random_em35000_ea15000",
    ] {
        let png = std::fs::read(out.join(format!("{f}.png"))).unwrap_or_else(|_| panic!("{f}.png"));
        let (w, h) = png_size(&png);
        assert!(w >= 800 && h >= 600, "{f}: {w}x{h}");
        let svg = std::fs::read_to_string(out.join(format!("{f}.svg"))).unwrap();
        assert!(svg.starts_with("<svg"), "{f}");
        assert!(svg.contains("<text"), "{f}: no text");
    }
    let svg = std::fs::read_to_string(out.join("fig8_throughput_vs_emmax.svg")).unwrap();
    for label in [
        "E_Mmax (J)",
        "accumulated throughput (bit/Hz)",
        "heuristic (P2)",
        "paper Table 4",
    ] {
        assert!(svg.contains(label), "fig8 lacks {label:?}");
    }
    let svg =
        std::fs::read_to_string(out.join("fig11_trajectory_P2_heuristic_em35000_ea15000.svg"))
            .unwrap();
    for label in [
        "charging point",
        "station l_C",
        "MUAV",
        "AUAV (IRS)",
        "E_M ",
        "C1",
    ] {
        assert!(svg.contains(label), "fig11 lacks {label:?}");
    }
    // No trajectory of P1 at (45000, 7500)? There is one: both scenarios were traced.
    assert!(out
        .join("fig10_trajectory_P1_heuristic_em45000_ea7500.png")
        .exists());

    let t4 = std::fs::read_to_string(out.join("table4.md")).unwrap();
    assert!(
        t4.contains(
            "| 3 | 35000 | 15000 | **paper** (MADDPOC) | 316 | 3 | <1% | 1.2% | 4263 | 0.0853 | |"
        ),
        "{t4}"
    );
    assert!(
        t4.contains("| 3 | 35000 | 15000 | ours: heuristic |"),
        "{t4}"
    );
    assert!(t4.contains("ours: random (mean of 2)"), "{t4}");
    // Every "ours" row has a paper row of the same energies just above it.
    assert_eq!(t4.matches("ours: heuristic").count(), 4);
    assert_eq!(t4.matches("**paper**").count(), 12);
    // The upper bound once per grid point (Table 4 lists 37500 J twice): `airis bound` at the
    // default point is 5843 bit/Hz (docs/RESULTS.md).
    assert_eq!(t4.matches("upper bound (`airis bound`)").count(), 11);
    assert!(
        t4.contains("| 3 | 35000 | 15000 | upper bound (`airis bound`) |")
            && t4.contains("**5843**"),
        "{t4}"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("fig7_throughput_vs_k.png"));
}

#[test]
fn reward_figures_come_from_training_metrics() {
    let d = tempfile::tempdir().unwrap();
    // A hand-made sweep directory with two learned rows and their metrics.csv.
    let dir = d.path().join("train");
    let mut rows = Vec::new();
    // Each run's config.toml says its recipe: the teacher-aided run sits beside the pure-RL run
    // at the same point, and both keep their rows, labelled.
    let aided = "[train]\ndemo_episodes = 8\nbc_weight = 1.0\n";
    // A pure-RL run with stages is labelled apart from the one-stage pure-RL run.
    let staged = "[train]\nstages = [\"100 train.option_eps=0\"]\n";
    // A CT-MADDPG run records the P1 rules it trains under (charging off) in its config.toml.
    let p1_rules = "[scenario]\ncharging = false\n";
    for (job, (algo, em, ea, config)) in [
        ("maddpoc", 35000.0, 15000.0, ""),
        ("ddpoc", 35000.0, 15000.0, ""),
        ("maddpoc", 45000.0, 7500.0, ""),
        ("maddpoc", 45000.0, 15000.0, ""),
        ("maddpoc", 35000.0, 15000.0, aided),
        ("maddpoc", 35000.0, 15000.0, staged),
        ("ct-maddpg", 35000.0, 15000.0, p1_rules),
    ]
    .iter()
    .enumerate()
    {
        let run_dir = format!("train/{algo}_{em}_{ea}_{job}");
        let mut m = String::from("episode,return,option_return\n");
        for i in 1..=200 {
            m.push_str(&format!(
                "{i},{},{}\n",
                (i as f64).ln() * 100.0 - job as f64 * 50.0,
                i
            ));
        }
        std::fs::create_dir_all(dir.join(&run_dir)).unwrap();
        std::fs::write(dir.join(&run_dir).join("metrics.csv"), m).unwrap();
        std::fs::write(dir.join(&run_dir).join("config.toml"), config).unwrap();
        rows.push(serde_json::json!({
            "job": job, "algorithm": algo, "scenario": "P2", "e_mmax": em, "e_amax": ea, "k": 10,
            "layout": "base", "episodes": 1, "n_tau": 300.0, "charges": 3.0, "e_m_pct": 1.0,
            "e_a_pct": 2.0, "throughput": 4000.0, "throughput_std": 0.0,
            "energy_efficiency": 0.08, "crashed": 0.0, "trajectory": "", "run_dir": run_dir
        }));
    }
    // A built-in row at the default point: its episode return is drawn as a reference line.
    rows.push(serde_json::json!({
        "job": 7, "algorithm": "heuristic", "scenario": "P2", "e_mmax": 35000.0, "e_amax": 15000.0,
        "k": 10, "layout": "base", "episodes": 1, "n_tau": 384.0, "charges": 3.0, "e_m_pct": 0.3,
        "e_a_pct": 1.5, "throughput": 5254.0, "throughput_std": 0.0, "energy_efficiency": 0.105,
        "crashed": 0.0, "episode_return": 520.0, "trajectory": "", "run_dir": ""
    }));
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string(&serde_json::json!({"sweep": "train", "rows": rows})).unwrap(),
    )
    .unwrap();
    let out = d.path().join("fig");
    let o = airis(&["report", s(d.path()), "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let svg = std::fs::read_to_string(out.join("fig6_reward_convergence.svg")).unwrap();
    assert!(svg.contains("maddpoc (P2, pure RL)") && svg.contains("ddpoc (P2, pure RL)"));
    assert!(svg.contains("maddpoc (P2, teacher-aided)"), "{svg}");
    assert!(svg.contains("heuristic (P2) (reference)"));
    let svg = std::fs::read_to_string(out.join("fig9_reward_vs_eamax.svg")).unwrap();
    assert!(svg.contains("E_Amax = 7500 J") && svg.contains("E_Amax = 15000 J"));
    assert!(svg.contains("MADDPOC (pure RL)"));
    png_size(&std::fs::read(out.join("fig9_reward_vs_eamax.png")).unwrap());
    let t4 = std::fs::read_to_string(out.join("table4.md")).unwrap();
    assert!(t4.contains("| ours: maddpoc, pure RL |"), "{t4}");
    assert!(t4.contains("| ours: maddpoc, teacher-aided |"), "{t4}");
    assert!(t4.contains("| ours: maddpoc, pure RL, staged |"), "{t4}");
    let svg = std::fs::read_to_string(out.join("fig6_reward_convergence.svg")).unwrap();
    assert!(svg.contains("maddpoc (P2, pure RL, staged)"), "{svg}");
    // CT-MADDPG flies P1 rules at a P2 grid point, and its labels say so.
    assert!(svg.contains("ct-maddpg (P1, pure RL)"), "{svg}");
    assert!(
        t4.contains("| ours: ct-maddpg (P1 rules), pure RL |"),
        "{t4}"
    );
}

#[test]
fn report_of_an_empty_directory_says_so() {
    let d = tempfile::tempdir().unwrap();
    let o = airis(&["report", s(d.path())]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("no sweep results"),
        "{}",
        text(&o.stderr)
    );
    let t4 = std::fs::read_to_string(d.path().join("report/table4.md")).unwrap();
    assert_eq!(t4.matches("**paper**").count(), 12);
    let o = airis(&["report", s(&d.path().join("nope"))]);
    assert!(!o.status.success());
}

/// Regression (one figure overwritten by another): the same algorithm's trajectories at the same
/// point from two recipes' sweeps (pure RL staged, teacher-aided) are two figures, each named and
/// titled by its recipe.
#[test]
fn learned_trajectories_of_two_recipes_are_two_figures() {
    let d = tempfile::tempdir().unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/sweep-pure-staged");
    let job = "maddpoc_P2_em35000_ea15000_k10_base";
    for (sweep, config) in [
        ("staged", "[train]\nstages = [\"100 train.option_eps=0\"]\n"),
        ("aided", "[train]\ndemo_episodes = 8\nbc_weight = 1.0\n"),
    ] {
        let dir = d.path().join(sweep);
        std::fs::create_dir_all(dir.join("trajectories")).unwrap();
        std::fs::create_dir_all(dir.join("train").join(job)).unwrap();
        std::fs::write(dir.join("train").join(job).join("config.toml"), config).unwrap();
        std::fs::write(
            dir.join("train").join(job).join("metrics.csv"),
            "episode,return\n1,1.0\n2,2.0\n",
        )
        .unwrap();
        for ext in ["csv", "json"] {
            let name = format!("trajectories/{job}.{ext}");
            std::fs::copy(shipped.join(&name), dir.join(&name)).unwrap();
        }
        let row = serde_json::json!({
            "job": 0, "algorithm": "maddpoc", "scenario": "P2", "e_mmax": 35000.0,
            "e_amax": 15000.0, "k": 10, "layout": "base", "episodes": 1, "n_tau": 363.0,
            "charges": 3.0, "e_m_pct": 4.0, "e_a_pct": 5.0, "throughput": 4380.0,
            "throughput_std": 0.0, "energy_efficiency": 0.088, "crashed": 0.0,
            "trajectory": format!("trajectories/{job}.csv"), "run_dir": format!("train/{job}")
        });
        std::fs::write(
            dir.join("results.json"),
            serde_json::json!({"sweep": sweep, "rows": [row]}).to_string(),
        )
        .unwrap();
    }
    let out = d.path().join("fig");
    let o = airis(&["report", s(d.path()), "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    for (slug, words) in [
        ("pure-rl-staged", "maddpoc (pure RL, staged)"),
        ("teacher-aided", "maddpoc (teacher-aided)"),
    ] {
        let svg = out.join(format!(
            "fig11_trajectory_P2_maddpoc_{slug}_em35000_ea15000.svg"
        ));
        let svg = std::fs::read_to_string(&svg).unwrap_or_else(|e| panic!("{e}: {svg:?}"));
        assert!(svg.contains(words), "{slug}");
    }
}

/// `airis report` gives Table 4 a "one policy" row at every point: the mean over the committed
/// generalists' best/ policies flown on the Table-4 benchmark (specialists flown there, final/
/// policies and single-scenario evaluations are not such rows).
#[test]
fn report_has_one_policy_rows_from_the_table4_benchmark() {
    let md = table4_of("results/generalist");
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.contains("**one policy**"))
        .collect();
    let runs: Vec<_> = std::fs::read_dir("results/generalist")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("best/heldout-table4/scenarios.csv").is_file())
        .collect();
    assert!(runs.len() >= 2, "{runs:?}");
    // Table 4 lists 37500 J twice (two paper runs); ours is printed once per point.
    assert_eq!(rows.len(), 11, "{md}");
    for r in &rows {
        assert!(r.contains(&format!("best/ of {} runs", runs.len())), "{r}");
    }
    // The row at 35000 / 15000: the mean of the runs' best/ throughputs there.
    let mean = canonical_mean(&runs);
    let at = rows
        .iter()
        .find(|r| r.contains("| 35000 | 15000 |"))
        .unwrap();
    let cells: Vec<&str> = at.split('|').map(str::trim).collect();
    assert_eq!(cells[9], format!("{mean:.0}"), "{at}");
}

/// Regression: the report pooled every return-guard generalist under `results/` into one "one
/// policy" row per point (the guard, link-clock and 1024-env recipes' nine seeds as one mean).
/// Each recipe's folder is a row of its own, the mean of its own runs' best/ policies.
#[test]
fn one_policy_rows_keep_each_recipe_apart() {
    let md = table4_of("results");
    let mut recipes = 0;
    for recipe in [
        "generalist-guard",
        "generalist-clock",
        "generalist-parallel",
        "generalist-frame",
        "generalist-frame-9k",
        "generalist-frame-9kv",
        "generalist-frame-9kc",
        "generalist-frame-long",
    ] {
        let runs: Vec<_> = std::fs::read_dir(Path::new("results").join(recipe))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.join("best/heldout-table4/scenarios.csv").is_file())
            .collect();
        if runs.is_empty() {
            continue;
        }
        let at: Vec<&str> = md
            .lines()
            .filter(|l| l.contains("| 35000 | 15000 |") && l.contains(&format!("(`{recipe}`,")))
            .collect();
        assert_eq!(at.len(), 1, "{recipe}: {at:?}");
        assert!(
            at[0].contains(&format!("best/ of {} run", runs.len())),
            "{}",
            at[0]
        );
        let mean = canonical_mean(&runs);
        let cells: Vec<&str> = at[0].split('|').map(str::trim).collect();
        assert_eq!(cells[9], format!("{mean:.0}"), "{}", at[0]);
        recipes += 1;
    }
    assert!(recipes >= 2, "{recipes} recipes found");
}

/// `--one-policy RECIPE` keeps that recipe's one-policy rows and drops the others' (the
/// specialists and the paper stay); a recipe with no runs is refused, exit 2, nothing written.
#[test]
fn one_policy_filter_keeps_only_the_recipes_named() {
    let md = table4_of_with("results", &["--one-policy", "generalist-frame-long"]);
    let one: Vec<&str> = md
        .lines()
        .filter(|l| l.contains("**one policy**"))
        .collect();
    assert_eq!(one.len(), 11, "{one:?}");
    assert!(
        one.iter().all(|l| l.contains("(`generalist-frame-long`,")),
        "{one:?}"
    );
    assert!(md.contains("paper"), "the paper's rows stay");
    assert!(md.contains("pure RL, staged"), "the specialists stay");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rep");
    let o = airis(&[
        "report",
        "results",
        "--out",
        s(&out),
        "--one-policy",
        "no-such-recipe",
    ]);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--one-policy = no-such-recipe"), "{err}");
    assert!(
        err.contains("generalist-frame-long"),
        "lists the recipes there: {err}"
    );
    assert!(!out.exists(), "wrote {}", out.display());
}

/// `airis report DIR`'s table4.md.
fn table4_of(dir: &str) -> String {
    table4_of_with(dir, &[])
}

/// `airis report DIR EXTRA...`'s table4.md.
fn table4_of_with(dir: &str, extra: &[&str]) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rep");
    let mut args = vec!["report", dir, "--out", s(&out)];
    args.extend(extra);
    let o = airis(&args);
    assert!(o.status.success(), "{}", text(&o.stderr));
    std::fs::read_to_string(out.join("table4.md")).unwrap()
}

/// The mean throughput of the runs' best/ policies at 35000 / 15000 J on the Table-4 benchmark.
fn canonical_mean(runs: &[std::path::PathBuf]) -> f64 {
    runs.iter()
        .map(|p| {
            let csv = std::fs::read_to_string(p.join("best/heldout-table4/scenarios.csv")).unwrap();
            let row = csv
                .lines()
                .find(|l| l.split(',').nth(3) == Some("35000"))
                .unwrap();
            row.split(',').nth(5).unwrap().parse::<f64>().unwrap()
        })
        .sum::<f64>()
        / runs.len() as f64
}

/// `airis curves` draws both charts of a run's `eval.csv`. The bugs: an `--out` with `.png`
/// wrote both charts to that one file (the second over the first), and a damaged `eval.csv`
/// (a row that is not numbers, a header without the columns) was plotted without a word, its
/// rows skipped.
#[test]
fn curves_draw_both_charts_and_refuse_a_damaged_eval_csv() {
    let d = tempfile::tempdir().unwrap();
    let run = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/results/generalist-frame-long/maddpoc-s3"
    );
    let out = d.path().join("c.png");
    let o = airis(&[
        "curves",
        "--run",
        &format!("s3={run}"),
        "--reference",
        "paper MADDPOC=4263",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    for name in ["c_wall.png", "c_episode.png"] {
        let png = std::fs::read(d.path().join(name)).unwrap();
        assert!(png_size(&png).0 > 0, "{name}");
        assert!(d.path().join(name.replace(".png", ".svg")).exists());
    }
    assert!(!out.exists(), "nothing under the extension given");

    let bad = d.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let header =
        "episode,env_steps,updates,throughput,n_tau,charges,crashed,e_m_pct,e_a_pct,wall_s";
    for (csv, why) in [
        (
            format!("{header}\n100,1,1,4000,300,3,0,1,1,10\nx,y\n"),
            "eval.csv:3",
        ),
        (
            "episode,wall_s\n1,2\n".to_string(),
            "no column \"throughput\"",
        ),
        (String::new(), "empty"),
    ] {
        std::fs::write(bad.join("eval.csv"), &csv).unwrap();
        let o = airis(&[
            "curves",
            "--run",
            &format!("b={}", s(&bad)),
            "--out",
            s(&d.path().join("b")),
        ]);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{csv:?}: {err}");
        assert!(err.contains(why), "{csv:?}: {err}");
        assert!(!d.path().join("b_wall.png").exists());
    }
}
