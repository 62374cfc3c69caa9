//! End-to-end behaviour of the `airis` binary.

mod common;
use common::cli::{airis, text, wait_for_checkpoint};
use std::path::Path;

#[test]
fn rollout_writes_trajectory_summary_and_table_row() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = airis(&[
        "rollout",
        "--policy",
        "heuristic",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let row = text(&o.stdout);
    // | E_Mmax | E_Amax | N_tau | charges | E_M % | E_A % | throughput | EE |
    let cells: Vec<&str> = row
        .trim()
        .trim_matches('|')
        .split('|')
        .map(str::trim)
        .collect();
    assert_eq!(cells.len(), 8, "{row}");
    assert_eq!(cells[0], "35000");
    assert_eq!(cells[1], "15000");
    assert!(cells[4].ends_with('%') && cells[5].ends_with('%'));
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "slot,option,v_m,az_m,p_t,v_a,az_a,x_m,y_m,x_a,y_a,e_m,e_a,gn_x,gn_y,rate,valid,reward,reward_option"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for key in [
        "n_tau",
        "charges",
        "e_m_pct",
        "e_a_pct",
        "throughput",
        "energy_efficiency",
        "crashed",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(rows.len() as u64, summary["n_tau"].as_u64().unwrap());
    assert_eq!(cells[2], summary["n_tau"].to_string());
    let thr: f64 = rows
        .iter()
        .filter(|r| r[16] == 1.0)
        .map(|r| 0.5 * r[15])
        .sum();
    assert!((thr - summary["throughput"].as_f64().unwrap()).abs() < 0.05 * 1e-2 * thr);
    assert_eq!(summary["crashed"], false);
    assert!(summary["throughput"].as_f64().unwrap() >= 4400.0);
    // The legs partition the trajectory, a new one wherever the linked GN (columns 13, 14)
    // changes, and each leg's throughput is its own valid slots'.
    let legs = summary["gn_visits"].as_array().unwrap();
    let mut starts: Vec<usize> = vec![0];
    starts.extend((1..rows.len()).filter(|&k| rows[k][13..15] != rows[k - 1][13..15]));
    assert_eq!(legs.len(), starts.len());
    assert!(legs.len() >= 4, "{} legs", legs.len());
    for (k, leg) in legs.iter().enumerate() {
        let end = starts.get(k + 1).copied().unwrap_or(rows.len());
        let own = &rows[starts[k]..end];
        assert_eq!(leg["first_slot"].as_f64().unwrap(), own[0][0]);
        assert_eq!(leg["slots"].as_u64().unwrap(), own.len() as u64);
        assert_eq!(leg["gn"][0].as_f64().unwrap(), own[0][13]);
        let valid = own.iter().filter(|r| r[16] == 1.0).count() as u64;
        assert_eq!(leg["valid"].as_u64().unwrap(), valid);
        let thr: f64 = own
            .iter()
            .filter(|r| r[16] == 1.0)
            .map(|r| 0.5 * r[15])
            .sum();
        assert!((leg["throughput"].as_f64().unwrap() - thr).abs() < 1e-3 * (1.0 + thr));
        let v_a: f64 = own.iter().map(|r| r[5]).sum::<f64>() / own.len() as f64;
        assert!((leg["v_a_mean"].as_f64().unwrap() - v_a).abs() < 1e-3);
        let sep = own
            .iter()
            .map(|r| (r[7] - r[9]).hypot(r[8] - r[10]))
            .sum::<f64>();
        assert!((leg["separation_mean"].as_f64().unwrap() - sep / own.len() as f64).abs() < 1e-3);
    }
}

#[test]
fn rollout_random_with_overrides_and_p1_config() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let o = airis(&[
        "rollout",
        "--config",
        "configs/p1.toml",
        "--policy",
        "random",
        "--seed",
        "3",
        "--envs",
        "8",
        "--set",
        "scenario.e_mmax=40000",
        "--set",
        "irs.phase_bits=2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).starts_with("| 40000 | 15000 |"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["envs"], 8);
    assert_eq!(s["charges"], 0, "P1 never charges");
}

#[test]
fn rollout_teacher_and_unknown_policy() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t");
    let o = airis(&[
        "rollout",
        "--policy",
        "teacher",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["policy"], "teacher");
    assert!(s["throughput"].as_f64().unwrap() > 4700.0, "{s}");
    let o = airis(&["rollout", "--policy", "dqn", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("invalid value 'dqn' for '--policy <POLICY>'")
            && text(&o.stderr).contains("[possible values: heuristic, random, teacher]"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn bad_config_is_refused_with_exit_2_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let out = dir.path().join("never");
    for (contents, key, value) in [
        ("[scenario]\ne_mmax = -5.0\n", "scenario.e_mmax", "-5"),
        // The refusal says how to fly K random points instead of the canonical layout.
        ("[scenario]\nk = 3\n", "scenario.gn_layout", "[10 points]"),
        (
            "[scenario]\nk = 3\n",
            "scenario.gn_layout = [] draws",
            "[10 points]",
        ),
        ("[scenario]\nh_a = 120.0\n", "scenario.h_m", "100"),
        ("[power]\nvmax = 20.0\n", "power.vmax", "20"),
        (
            "[scenario]\ncharging = \"yes\"\n",
            "scenario.charging",
            "\"yes\"",
        ),
    ] {
        std::fs::write(&bad, contents).unwrap();
        let o = airis(&[
            "rollout",
            "--config",
            bad.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{contents}: {}", text(&o.stderr));
        let err = text(&o.stderr);
        assert!(err.contains("bad.toml"), "names the file: {err}");
        assert!(err.contains(key), "names the key {key}: {err}");
        assert!(err.contains(value), "names the value {value}: {err}");
        assert!(!Path::new(&out).exists(), "nothing written");
    }
    let o = airis(&[
        "rollout",
        "--set",
        "scenario.k=0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("--set scenario.k=0"));
    let o = airis(&["rollout", "--config", "/nonexistent.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("/nonexistent.toml"));
}

/// `airis bench-learn --gemm-peak` alone times the learner's library on one 2048³ product and
/// prints only that (no batch sizes unless `--batch` is given), as one JSON object with `--json`:
/// bench/peers/learn_side_by_side.py reads it as the peak beside PyTorch's. It names the kernels
/// gemm 0.19 runs (AVX-512 only where the build has `learner-avx512` and the CPU AVX-512F).
#[test]
fn bench_learn_gemm_peak_prints_one_json_line() {
    let o = airis(&["bench-learn", "--gemm-peak", "--threads", "1", "--json"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(v["gemm_peak"]["n"], 2048, "{out}");
    assert_eq!(v["gemm_peak"]["threads"], 1, "{out}");
    assert!(v["gemm_peak"]["gflops"].as_f64().unwrap() > 0.0, "{out}");
    #[cfg(target_arch = "x86_64")]
    {
        let want = if cfg!(feature = "learner-avx512") && std::is_x86_feature_detected!("avx512f") {
            "avx512f"
        } else if std::is_x86_feature_detected!("fma") {
            "fma"
        } else {
            "scalar"
        };
        assert_eq!(v["gemm_peak"]["kernels"], want, "{out}");
    }
}

/// Regression: a count flag of 0 was an error with exit 1 (`rollout --envs 0`), or quietly
/// taken as 1 (`eval --envs 0`, `bench --threads 0`). Every one is now a usage error, exit 2,
/// the flag and the value named, nothing written; and a battery the f32 charge cannot resolve
/// (`scenario.e_mmax=1e12`, whose episode never ended) is refused the same way, as is a learner
/// too large for memory (`train.buffer = 4000000000` aborted on a 608 GB allocation).
#[test]
fn zero_counts_and_unresolvable_batteries_are_refused_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let o_ = out.to_str().unwrap();
    for args in [
        &["rollout", "--envs", "0", "--out", o_][..],
        &["train", "--envs", "0", "--out", o_],
        &["eval", "--checkpoint", o_, "--envs", "0", "--out", o_],
        &["bench", "--steps", "0"],
        &["bench", "--threads", "0"],
        &["bench-learn", "--batch", "0"],
        &["bench-learn", "--threads", "0"],
    ] {
        let o = airis(args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("invalid value '0'") && err.contains("must be at least 1"),
            "{args:?}: {err}"
        );
        assert!(!out.exists(), "{args:?}: nothing written");
    }
    // A learner that cannot fit in memory (a 1 TB replay) is refused before it allocates, and a
    // battery the f32 charge cannot resolve before anything runs.
    for (args, want) in [
        (
            &[
                "train",
                "--envs",
                "2",
                "--set",
                "train.buffer=4000000000",
                "--out",
                o_,
            ][..],
            "train.buffer = 4000000000: the learner needs at least",
        ),
        (
            &["rollout", "--set", "scenario.e_mmax=1e12", "--out", o_],
            "scenario.e_mmax = 1000000000000: at most 1.05",
        ),
    ] {
        let o = airis(args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(want), "{err}");
        assert!(!out.exists());
    }
}

/// Regression: `--envs 4000000000` aborted with a 64 GB allocation failure and a backtrace. A
/// batch that cannot fit is refused up front (exit 2), saying how many bytes it would need.
#[test]
fn batch_too_large_for_memory_is_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    for cmd in ["rollout", "train"] {
        let o = airis(&[
            cmd,
            "--backend",
            "cpu",
            "--envs",
            "1000000000000000",
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd}: {err}");
        assert!(err.contains("--envs = 1000000000000000"), "{cmd}: {err}");
        assert!(err.contains("bytes"), "{cmd}: {err}");
        assert!(!err.contains("backtrace"), "{cmd}: {err}");
        assert!(!out.exists(), "{cmd} wrote nothing");
    }
    let o = airis(&["bench", "--backend", "cpu", "--envs", "1000000000000000"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("bytes"));
}

#[test]
fn bench_prints_json() {
    let o = airis(&[
        "bench",
        "--backend",
        "cpu",
        "--envs",
        "4096",
        "--steps",
        "5",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
    assert!(v["step_env_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["envs"], 4096);
    let o = airis(&[
        "bench",
        "--backend",
        "cpu",
        "--envs",
        "1024",
        "--steps",
        "2",
        "--irs-bits",
        "2",
    ]);
    assert!(o.status.success());
    assert!(text(&o.stdout).contains("irs_bits 2"));
}

/// A learner small enough for a test run to update many times in a second.
const SMALL_LEARNER: &[&str] = &[
    "--set",
    "train.hidden=64",
    "--set",
    "train.warmup=300",
    "--set",
    "train.buffer=4000",
    "--set",
    "train.batch=32",
];

/// A run killed with SIGKILL and continued with `train --resume DIR` (no --episodes) finishes
/// where it was asked to and writes the uninterrupted run's metrics.csv byte for byte (the
/// environments, recorders, every random stream and the optimisers are in the checkpoint).
#[test]
fn killed_training_resumes_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let args = |out: &Path| -> Vec<String> {
        [
            "train",
            "--algo",
            "maddpoc",
            "--envs",
            "2",
            "--episodes",
            "12",
            "--seed",
            "3",
        ]
        .iter()
        .chain(SMALL_LEARNER)
        .chain(&[
            "--set",
            "train.reward_scale=0.01",
            "--set",
            "train.n_step=3",
            "--set",
            "train.noise=\"per_env\"",
            "--set",
            "train.option_eps=0.1",
            "--set",
            "train.checkpoint_secs=0.2",
            "--out",
        ])
        .map(|s| s.to_string())
        .chain([out.to_str().unwrap().to_string()])
        .collect()
    };
    fn strs(v: &[String]) -> Vec<&str> {
        v.iter().map(|s| s.as_str()).collect()
    }
    let o = airis(&strs(&args(&a)));
    assert!(o.status.success(), "{}", text(&o.stderr));
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_airis"))
        .args(args(&b))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill it once a checkpoint past a few episodes exists.
    let state = b.join("checkpoint/state.json");
    wait_for_checkpoint(&state, 3);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let o = airis(&["train", "--resume", b.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let ma = std::fs::read_to_string(a.join("metrics.csv")).unwrap();
    let mb = std::fs::read_to_string(b.join("metrics.csv")).unwrap();
    assert!(ma.lines().count() > 12);
    assert_eq!(ma, mb, "resumed metrics differ from the uninterrupted run");
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    assert!(
        st["episodes_done"].as_u64().unwrap() < 20,
        "it stopped where asked: {st}"
    );
}

/// A small run of configs/generalist-frame.toml (4 envs, seed 3, the small learner, 0.25
/// updates per env step) with `sets`, into `out`.
fn small_frame_run(out: &Path, episodes: &str, sets: &[&str]) -> std::process::Output {
    let mut args: Vec<&str> = [
        "train",
        "--algo",
        "maddpoc",
        "--config",
        "configs/generalist-frame.toml",
        "--envs",
        "4",
        "--episodes",
        episodes,
        "--seed",
        "3",
    ]
    .iter()
    .chain(SMALL_LEARNER)
    .copied()
    .chain(["--set", "train.utd=0.25"])
    .collect();
    for set in sets {
        args.extend(["--set", set]);
    }
    args.extend(["--out", out.to_str().unwrap()]);
    airis(&args)
}

/// The validation set (`train.eval_envs`) chooses `best/` and nothing else: evaluations fly envs
/// of their own from a validation seed, so two runs that differ in it alone write the same
/// `metrics.csv` and the same final networks byte for byte (over a scenario distribution, with
/// updates running).
#[test]
fn the_validation_set_leaves_training_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let run = |eval_envs: u32| {
        let out = dir.path().join(format!("v{eval_envs}"));
        let eval_envs = format!("train.eval_envs={eval_envs}");
        let o = small_frame_run(
            &out,
            "12",
            &["train.stages=[]", "train.eval_every=3", &eval_envs],
        );
        assert!(o.status.success(), "{}", text(&o.stderr));
        out
    };
    let (a, b) = (run(2), run(6));
    let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_ne!(
        read(&a, "eval.csv"),
        read(&b, "eval.csv"),
        "two validation sets"
    );
    assert_eq!(read(&a, "metrics.csv"), read(&b, "metrics.csv"));
    let m = String::from_utf8(read(&a, "metrics.csv")).unwrap();
    let updates: u64 = m
        .lines()
        .last()
        .unwrap()
        .rsplit(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(updates > 100, "updates ran: {updates}");
    for net in ["actor_m", "actor_a", "critic", "q_omega", "beta"] {
        let f = format!("checkpoint/{net}.safetensors");
        assert_eq!(read(&a, &f), read(&b, &f), "{f}");
    }
}

/// A stage that changes the validation set (`train.eval_envs`, `train.eval_canonical`) chooses
/// `best/` anew from there on, as a fork does: scores on two validation sets do not compare.
/// (Before, the staged run kept ranking the new set's scores against the old set's best.)
#[test]
fn a_stage_that_changes_the_validation_set_chooses_best_anew() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("staged");
    let o = small_frame_run(
        &out,
        "16",
        &[
            "train.eval_every=2",
            "train.eval_envs=3",
            r#"train.stages=["8 train.eval_envs=5", "8 train.eval_canonical=1.0"]"#,
        ],
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    let best: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("best/state.json")).unwrap())
            .unwrap();
    let at = best["episodes_done"].as_u64().unwrap();
    // Entered at the first step boundary past episode 8, after that step's evaluation (on the
    // old set, as the parent's last evaluation is in a fork).
    let err = text(&o.stderr);
    let stage_at: u64 = err
        .lines()
        .find_map(|l| l.strip_prefix("train.stages: from episode "))
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no stage entered: {err}"));
    assert!(
        at > stage_at,
        "best/ from episode {at}, before the stage at {stage_at}"
    );
    // best/ is the top of the rows after the stage: fewest crashes, then the highest mean.
    let evals = std::fs::read_to_string(out.join("eval.csv")).unwrap();
    let rows: Vec<(u64, f64, u64)> = evals
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[3].parse().unwrap(),
                f[6].parse().unwrap(),
            )
        })
        .collect();
    assert!(rows.iter().any(|r| r.0 <= stage_at) && rows.iter().any(|r| r.0 > stage_at));
    let top = rows
        .iter()
        .filter(|r| r.0 > stage_at)
        .min_by(|x, y| x.2.cmp(&y.2).then(y.1.total_cmp(&x.1)))
        .unwrap();
    assert_eq!(at, top.0, "{evals}");
}
