//! `airis sweep`: batched grids, shards and merge, learned jobs through `train`/`eval`
//! subprocesses (a small script stands in for them), and config refusals.

mod common;
use common::cli::{airis, airis_env, s, text, wait_for_checkpoint};
use std::path::{Path, PathBuf};

fn write(path: &Path, s: &str) -> PathBuf {
    std::fs::write(path, s).unwrap();
    path.to_path_buf()
}

const SMALL: &str = r#"
[sweep]
name = "small"
scenarios = ["P1", "P2"]
algorithms = ["heuristic", "random"]
seed = 7
[grid]
energy = [[30000, 15000], [35000, 15000], [45000, 7500]]
trajectories = [[35000, 15000]]
[random]
episodes = 3
"#;

/// Stands in for `airis train` / `airis eval`: writes files of the documented formats, with
/// numbers derived from the config it was given (throughput = E_Mmax / 10).
const FAKE_LEARNER: &str = r#"#!/bin/sh
cmd=$1; shift
out=""; cfg=""; algo=""; ckpt=""; episodes=""
while [ $# -gt 0 ]; do
  case $1 in
    --out) out=$2; shift;;
    --config) cfg=$2; shift;;
    --algo) algo=$2; shift;;
    --checkpoint) ckpt=$2; shift;;
    --episodes) episodes=$2; shift;;
  esac
  shift
done
mkdir -p "$out"
[ -n "$AIRIS_FAKE_LOG" ] && echo "$cmd $out" >> "$AIRIS_FAKE_LOG"
case $cmd in
  train)
    [ "$algo" = "oc" ] && { echo "oc diverged" >&2; exit 3; }
    # [scenario]'s e_mmax, the first (env_dist has a range of its own further down)
    em=$(sed -n 's/^e_mmax = //p' "$cfg" | head -n 1)
    echo "episode,return,option_return,throughput" > "$out/metrics.csv"
    i=1
    while [ $i -le "$episodes" ]; do echo "$i,$((i * 10)),$i,$((i * 100))" >> "$out/metrics.csv"; i=$((i + 1)); done
    echo "$algo ${em%.*}" > "$out/fake.txt"
    # best/: every periodic evaluation crashed at E_Mmax 45000 J, so there is none there.
    if [ "${em%.*}" != "45000" ]; then
      mkdir -p "$out/best"; cp "$out/fake.txt" "$out/best/"; echo '{}' > "$out/best/state.json"
    fi;;
  eval)
    read algo em < "$ckpt/fake.txt"
    crashed=true; case $ckpt in */best) crashed=false;; esac
    [ "$algo" = "ct-maddpg" ] && printf '[scenario]\ncharging = false\n' > "$out/config.toml"
    printf '{"n_tau": 300, "charges": 3, "e_m_pct": 1.5, "e_a_pct": 2.5, "throughput": %s, "energy_efficiency": 0.1, "crashed": %s, "envs": 1}\n' "$((em / 10))" "$crashed" > "$out/summary.json"
    printf 'slot,option,v_m,az_m,p_t,v_a,az_a,x_m,y_m,x_a,y_a,e_m,e_a,gn_x,gn_y,rate,valid,reward,reward_option\n0,1,20,0,10,20,0,-65,0,-65,0,34900,14900,0,0,20,1,30,30\n1,0,0,0,0,0,0,-65,0,-65,0,32300,14990,0,0,0,0,0,-5\n2,2,18,3.1,0,18,3.1,-75,0,-75,0,32200,14900,0,0,0,0,0,0\n' > "$out/trajectory.csv";;
  *) exit 9;;
esac
"#;

fn fake_learner(dir: &Path) -> PathBuf {
    let p = write(&dir.join("fake-airis"), FAKE_LEARNER);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    p
}

/// `airis sweep --config CFG --out OUT` with `exe` standing in for the learner.
fn sweep_with(exe: &Path, cfg: &Path, out: &Path) -> std::process::Output {
    airis_env(
        &["sweep", "--config", s(cfg), "--out", s(out)],
        &[("AIRIS_EXE", s(exe))],
    )
}

fn rows(dir: &Path) -> Vec<serde_json::Value> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    v["rows"].as_array().unwrap().clone()
}

#[test]
fn builtin_grid_is_one_batch_and_matches_a_rollout() {
    let d = tempfile::tempdir().unwrap();
    let cfg = write(&d.path().join("small.toml"), SMALL);
    let out = d.path().join("out");
    let o = airis(&["sweep", "--config", s(&cfg), "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("6 built-in jobs of P2 in one batch"),
        "{}",
        text(&o.stderr)
    );
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "job,algorithm,scenario,e_mmax,e_amax,k,layout,episodes,n_tau,charges,e_m_pct,e_a_pct,throughput,throughput_std,energy_efficiency,crashed,episode_return,trajectory,run_dir"
    );
    assert_eq!(lines.count(), 2 * 2 * 3);
    let rs = rows(&out);
    // The heuristic at (35000, 15000) in P2 inside the batch equals a rollout of that point alone.
    let h = rs
        .iter()
        .find(|r| r["algorithm"] == "heuristic" && r["scenario"] == "P2" && r["e_mmax"] == 35000.0)
        .unwrap();
    let ro = d.path().join("ro");
    let o = airis(&["rollout", "--backend", "cpu", "--out", s(&ro)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let sum: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ro.join("summary.json")).unwrap()).unwrap();
    assert_eq!(h["n_tau"].as_f64(), sum["n_tau"].as_f64());
    assert_eq!(h["charges"].as_f64(), sum["charges"].as_f64());
    assert_eq!(h["throughput"].as_f64(), sum["throughput"].as_f64());
    assert_eq!(h["k"], 10);
    assert_eq!(h["layout"], "base");
    // Its episode return is Σ r over the rollout trajectory's slots.
    let csv = std::fs::read_to_string(ro.join("trajectory.csv")).unwrap();
    let sum: f64 = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(17).unwrap().parse::<f32>().unwrap() as f64)
        .sum();
    let ret = h["episode_return"].as_f64().unwrap();
    assert!(
        ret > 0.0 && (ret - sum).abs() < 1e-6 * sum.abs(),
        "{ret} vs {sum}"
    );
    // ... and its trajectory is the rollout's, byte for byte.
    let traj = h["trajectory"].as_str().unwrap();
    assert_eq!(
        std::fs::read(out.join(traj)).unwrap(),
        std::fs::read(ro.join("trajectory.csv")).unwrap()
    );
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join(traj.replace(".csv", ".json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["gns"].as_array().unwrap().len(), 10);
    // P1 never charges; the random rows are means over 3 episodes.
    for r in &rs {
        if r["scenario"] == "P1" {
            assert_eq!(r["charges"], 0.0);
        }
        let want = if r["algorithm"] == "random" { 3 } else { 1 };
        assert_eq!(r["episodes"], want);
        let ee = r["throughput"].as_f64().unwrap()
            / (r["e_mmax"].as_f64().unwrap() + r["e_amax"].as_f64().unwrap());
        if r["episodes"] == 1 {
            assert!((ee - r["energy_efficiency"].as_f64().unwrap()).abs() < 1e-9);
        }
    }
    // More battery never lowers the heuristic's P2 throughput here (30000 -> 35000).
    let tp = |em: f64| {
        rs.iter()
            .find(|r| r["algorithm"] == "heuristic" && r["scenario"] == "P2" && r["e_mmax"] == em)
            .unwrap()["throughput"]
            .as_f64()
            .unwrap()
    };
    assert!(tp(35000.0) > tp(30000.0));
}

#[test]
fn merged_shards_equal_the_unsharded_run_byte_for_byte() {
    let d = tempfile::tempdir().unwrap();
    let exe = fake_learner(d.path());
    let cfg = write(
        &d.path().join("mixed.toml"),
        r#"
[sweep]
name = "mixed"
scenarios = ["P2"]
algorithms = ["heuristic", "random", "maddpoc", "ddpoc"]
[grid]
energy = [[35000, 15000], [40000, 12500]]
k = [3, 6]
layout_seeds = [1, 2]
trajectories = [[35000, 15000]]
[random]
episodes = 4
[train]
episodes = 5
envs = 2
"#,
    );
    let env = [("AIRIS_EXE", s(&exe))];
    let whole = d.path().join("whole");
    let o = sweep_with(&exe, &cfg, &whole);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(rows(&whole).len(), 4 * 2 * 4);
    let mut shards = Vec::new();
    for i in 0..3 {
        let dir = d.path().join(format!("shard{i}"));
        let o = airis_env(
            &[
                "sweep",
                "--config",
                s(&cfg),
                "--shard",
                &format!("{i}/3"),
                "--out",
                s(&dir),
            ],
            &env,
        );
        assert!(o.status.success(), "{}", text(&o.stderr));
        assert!(rows(&dir)
            .iter()
            .all(|r| r["job"].as_u64().unwrap() % 3 == i));
        shards.push(dir);
    }
    // Shards given in any order.
    let merged = d.path().join("merged");
    let o = airis(&[
        "sweep",
        "merge",
        s(&shards[2]),
        s(&shards[0]),
        s(&shards[1]),
        "--out",
        s(&merged),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    for f in ["results.csv", "results.json", "sweep.toml", "base.toml"] {
        // Compared as text so that a failure shows a readable diff.
        let (a, b) = (
            std::fs::read_to_string(whole.join(f)).unwrap(),
            std::fs::read_to_string(merged.join(f)).unwrap(),
        );
        assert!(a == b, "{f} differs:\n{a}\n---\n{b}");
        assert_eq!(a.as_bytes(), b.as_bytes());
    }
    for r in rows(&whole) {
        for key in ["trajectory", "run_dir"] {
            let rel = r[key].as_str().unwrap();
            if !rel.is_empty() {
                assert!(merged.join(rel).exists(), "{rel} not merged");
            }
        }
    }
    // A missing shard, a repeated shard, a foreign sweep: refused.
    let o = airis(&[
        "sweep",
        "merge",
        s(&shards[0]),
        s(&shards[1]),
        "--out",
        s(&d.path().join("m2")),
    ]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("missing"), "{}", text(&o.stderr));
    let o = airis(&[
        "sweep",
        "merge",
        s(&shards[0]),
        s(&shards[0]),
        s(&shards[1]),
        s(&shards[2]),
        "--out",
        s(&d.path().join("m3")),
    ]);
    assert!(!o.status.success());
    assert!(text(&o.stderr).contains("in both"), "{}", text(&o.stderr));
    let other = d.path().join("other");
    let small = write(&d.path().join("small.toml"), SMALL);
    assert!(airis(&["sweep", "--config", s(&small), "--out", s(&other)])
        .status
        .success());
    let o = airis(&[
        "sweep",
        "merge",
        s(&whole),
        s(&other),
        "--out",
        s(&d.path().join("m4")),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o.stderr).contains("not shards of one sweep"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn learned_jobs_train_then_eval_the_grid_point() {
    let d = tempfile::tempdir().unwrap();
    let exe = fake_learner(d.path());
    let cfg = write(
        &d.path().join("learn.toml"),
        r#"
[sweep]
name = "learn"
scenarios = ["P2"]
algorithms = ["maddpoc", "ct-maddpg"]
[grid]
energy = [[35000, 15000], [42500, 15000]]
trajectories = [[42500, 15000]]
[train]
episodes = 4
envs = 3
seed = 11
"#,
    );
    let out = d.path().join("out");
    let o = sweep_with(&exe, &cfg, &out);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert!(
        err.contains("\"--envs\" \"3\"") && err.contains("\"--seed\" \"11\""),
        "{err}"
    );
    let rs = rows(&out);
    assert_eq!(rs.len(), 4);
    for r in &rs {
        // The fake learner derives the throughput from the config it was handed.
        assert_eq!(
            r["throughput"].as_f64().unwrap(),
            r["e_mmax"].as_f64().unwrap() / 10.0
        );
        assert_eq!(r["n_tau"], 300.0);
        let run = out.join(r["run_dir"].as_str().unwrap());
        assert_eq!(
            std::fs::read_to_string(run.join("metrics.csv"))
                .unwrap()
                .lines()
                .count(),
            5
        );
        let traj = r["trajectory"].as_str().unwrap();
        assert_eq!(traj.is_empty(), r["e_mmax"] != 42500.0);
        if !traj.is_empty() {
            // The trajectory's meta data names the rules it was flown under (eval/config.toml).
            let meta: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(out.join(traj.replace(".csv", ".json"))).unwrap(),
            )
            .unwrap();
            let want = if r["algorithm"] == "ct-maddpg" {
                "P1"
            } else {
                "P2"
            };
            assert_eq!(meta["scenario"], want, "{traj}");
        }
    }
    // Run again: finished jobs are reused, not retrained; a changed setting retrains.
    let log = d.path().join("calls.log");
    let env = [("AIRIS_EXE", s(&exe)), ("AIRIS_FAKE_LOG", s(&log))];
    let before = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let o = airis_env(&["sweep", "--config", s(&cfg), "--out", s(&out)], &env);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        !log.exists(),
        "nothing retrained: {:?}",
        std::fs::read_to_string(&log)
    );
    assert_eq!(text(&o.stderr).matches("reused").count(), 4);
    assert_eq!(
        std::fs::read_to_string(out.join("results.csv")).unwrap(),
        before
    );
    // A moved output directory is still reused (its records name paths relative to it).
    let moved = d.path().join("moved");
    std::fs::rename(&out, &moved).unwrap();
    let o = airis_env(&["sweep", "--config", s(&cfg), "--out", s(&moved)], &env);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(!log.exists(), "nothing retrained after the move");
    assert_eq!(text(&o.stderr).matches("reused").count(), 4);
    // Regression (a finished job cleared and retrained): records written before the $OUT form
    // named the paths as given or absolute, and are still recognised.
    for (i, job) in std::fs::read_dir(moved.join("train")).unwrap().enumerate() {
        let rec = job.unwrap().path().join("sweep-job.txt");
        let form = if i % 2 == 0 {
            s(&moved).to_string()
        } else {
            moved.canonicalize().unwrap().display().to_string()
        };
        let old = std::fs::read_to_string(&rec)
            .unwrap()
            .replace("$OUT", &form);
        std::fs::write(&rec, old).unwrap();
    }
    let o = airis_env(&["sweep", "--config", s(&cfg), "--out", s(&moved)], &env);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(!log.exists(), "nothing retrained with the older records");
    assert_eq!(text(&o.stderr).matches("reused").count(), 4);
    std::fs::rename(&moved, &out).unwrap();
    let changed = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("episodes = 4", "episodes = 3");
    std::fs::write(&cfg, changed).unwrap();
    let o = airis_env(&["sweep", "--config", s(&cfg), "--out", s(&out)], &env);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let calls = std::fs::read_to_string(&log).unwrap();
    assert_eq!(
        calls.lines().filter(|l| l.starts_with("train ")).count(),
        4,
        "{calls}"
    );
    // A failing training run fails the sweep, naming the job.
    let bad = write(
        &d.path().join("bad.toml"),
        "[sweep]\nname = \"bad\"\nalgorithms = [\"oc\"]\n",
    );
    let o = sweep_with(&exe, &bad, &d.path().join("bad"));
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(
        err.contains("train oc_P2_em35000_ea15000_k10_base failed"),
        "{err}"
    );
}

/// A sweep killed with SIGKILL in the middle of a learned job's training (the real learner) and
/// run again resumes that job from its checkpoint, and its row and `metrics.csv` are the
/// uninterrupted sweep's byte for byte.
#[cfg(unix)]
#[test]
fn killed_sweep_resumes_its_learned_job_bit_for_bit() {
    use std::os::unix::process::CommandExt;
    let d = tempfile::tempdir().unwrap();
    let cfg = write(
        &d.path().join("resume.toml"),
        r#"
[sweep]
name = "resume"
scenarios = ["P2"]
algorithms = ["maddpoc"]
set = ["train.hidden=64", "train.warmup=300", "train.buffer=4000", "train.batch=32",
       "train.reward_scale=0.01", "train.n_step=3", "train.eval_every=4",
       "train.checkpoint_secs=0.2", 'train.stages=["6 train.option_eps=0"]']
[grid]
energy = [[35000, 15000]]
[train]
episodes = 12
envs = 2
seed = 3
checkpoint = "final"
"#,
    );
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    let o = airis(&["sweep", "--config", s(&cfg), "--out", s(&a)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    // The sweep and its `train` child in one process group, killed together.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_airis"))
        .args(["sweep", "--config", s(&cfg), "--out", s(&b)])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stderr(std::process::Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap();
    let job = b.join("train/maddpoc_P2_em35000_ea15000_k10_base");
    wait_for_checkpoint(&job.join("checkpoint/state.json"), 3);
    let group = format!("-{}", child.id());
    let kill = std::process::Command::new("kill")
        .args(["-KILL", "--", &group])
        .status()
        .unwrap();
    assert!(kill.success());
    child.wait().unwrap();
    assert!(
        !job.join("eval/summary.json").exists(),
        "killed before its evaluation"
    );
    let o = airis(&["sweep", "--config", s(&cfg), "--out", s(&b)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("sweep: resume "),
        "{}",
        text(&o.stderr)
    );
    let read = |dir: &Path, f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    let job_a = a.join("train/maddpoc_P2_em35000_ea15000_k10_base");
    assert_eq!(read(&job, "metrics.csv"), read(&job_a, "metrics.csv"));
    assert_eq!(read(&b, "results.csv"), read(&a, "results.csv"));
}

/// Regression (the pure-RL Table 4 sweep): a run whose periodic evaluations all crashed has no
/// `best/`, and `airis eval` of it failed the whole shard after training. The sweep now scores
/// the final policy there, and its row shows the crash.
#[test]
fn best_checkpoint_falls_back_to_the_final_policy_without_a_crash_free_evaluation() {
    let d = tempfile::tempdir().unwrap();
    let exe = fake_learner(d.path());
    let cfg = write(
        &d.path().join("best.toml"),
        r#"
[sweep]
name = "best"
scenarios = ["P2"]
algorithms = ["maddpoc"]
[grid]
energy = [[35000, 15000], [45000, 15000]]
[train]
episodes = 2
checkpoint = "best"
set = ["train.eval_every=1"]
"#,
    );
    let out = d.path().join("out");
    let o = sweep_with(&exe, &cfg, &out);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let err = text(&o.stderr);
    assert_eq!(err.matches("no crash-free evaluation").count(), 1, "{err}");
    let rs = rows(&out);
    assert_eq!(rs.len(), 2);
    for r in &rs {
        let fell_back = r["e_mmax"] == 45000.0;
        assert_eq!(r["crashed"].as_f64().unwrap() != 0.0, fell_back, "{r}");
        assert_eq!(
            r["throughput"].as_f64().unwrap(),
            r["e_mmax"].as_f64().unwrap() / 10.0
        );
    }
}

#[test]
fn bad_sweep_configs_exit_2_naming_file_key_and_value() {
    let d = tempfile::tempdir().unwrap();
    for (body, key, value) in [
        ("[grid]\nenergie = [[1, 2]]\n", "grid.energie", "[[1, 2]]"),
        (
            "[grid]\nenergy = [[35000, -5]]\n",
            "grid.energy[0]",
            "[35000, -5]",
        ),
        (
            "[sweep]\nalgorithms = [\"dqn\"]\n",
            "sweep.algorithms",
            "\"dqn\"",
        ),
        ("[sweep]\nset = [\"scenario.k=0\"]\n", "scenario.k", "0"),
        ("[grid]\nk = [0]\nlayout_seeds = [1]\n", "grid.k[0]", "0"),
        (
            "[random]\nepisodes = \"many\"\n",
            "random.episodes",
            "\"many\"",
        ),
        // The sweep schema is checked by the main config's checker: types inside arrays too.
        (
            "[grid]\nenergy = [[35000, \"x\"]]\n",
            "grid.energy",
            "\"x\"",
        ),
        (
            "[train]\ncheckpoint = \"last\"\n",
            "train.checkpoint",
            "\"last\"",
        ),
        // "best" needs periodic evaluations, which the embedded default does not run.
        (
            "[train]\ncheckpoint = \"best\"\n",
            "train.checkpoint",
            "\"best\"",
        ),
        // Regression: a train.set that names eval_every but turns it off used to pass.
        (
            "[train]\ncheckpoint = \"best\"\nset = [\"train.eval_every=0\"]\n",
            "train.checkpoint",
            "\"best\"",
        ),
    ] {
        let f = write(&d.path().join("bad.toml"), body);
        let out = d.path().join("out");
        let o = airis(&["sweep", "--config", s(&f), "--out", s(&out)]);
        assert_eq!(o.status.code(), Some(2), "{body}: {}", text(&o.stderr));
        let err = text(&o.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(key) && err.contains(value), "{body}: {err}");
        if key.starts_with("scenario") {
            assert!(err.contains("--set scenario.k=0"), "{err}");
        } else {
            assert!(err.contains("bad.toml"), "{err}");
        }
        assert!(!out.exists(), "nothing is written for a refused config");
    }
    let o = airis(&[
        "sweep",
        "--config",
        "configs/sweep-energy.toml",
        "--shard",
        "2/2",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn shipped_sweep_configs_are_valid() {
    for f in [
        "sweep-energy",
        "sweep-gns",
        "sweep-train",
        "sweep-train-energy",
        "sweep-pure-energy",
        "sweep-pure-staged",
        "sweep-pure-train",
        "sweep-pure-ct",
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("configs/{f}.toml"));
        let spec = airis::sweep::spec::SweepSpec::load(&path).unwrap();
        let jobs = airis::sweep::jobs(&spec);
        for j in &jobs {
            airis::sweep::point_config(&spec, j).unwrap();
        }
        match f {
            "sweep-energy" => {
                assert_eq!(spec.energy.len(), 11);
                assert_eq!(jobs.len(), 2 * 3 * 11);
            }
            "sweep-gns" => assert_eq!(spec.k, (2..=20).collect::<Vec<u32>>()),
            "sweep-train" => {
                // MADDPOC's own default-point run is in sweep-train-energy.
                assert_eq!(jobs.len(), 4);
                assert_eq!(
                    spec.train.checkpoint,
                    airis::sweep::spec::CheckpointChoice::Best
                );
            }
            "sweep-pure-energy" | "sweep-pure-staged" => {
                assert_eq!(jobs.len(), 11);
                // Pure RL: no aid at any point; the staged sweep carries the two stages.
                for j in &jobs {
                    let c = airis::sweep::point_config(&spec, j).unwrap();
                    assert!(!c.train.aids_on() && c.train.eval_every > 0);
                    let stages = c.train.stage_list();
                    if f == "sweep-pure-staged" {
                        assert_eq!(
                            stages.iter().map(|s| s.at).collect::<Vec<_>>(),
                            [1000, 1400]
                        );
                        assert_eq!(stages[1].set, "train.option_eps=0");
                        assert_eq!(spec.train.episodes, 2600);
                    } else {
                        assert!(stages.is_empty());
                    }
                }
            }
            "sweep-pure-train" | "sweep-pure-ct" => {
                // Fig. 6's pure-RL baselines at the default point, each with its staged recipe.
                let (algos, at, episodes): (&[&str], &[u64], _) = if f == "sweep-pure-train" {
                    (&["maddpoc-nm", "ddpoc", "oc"], &[1000, 1400], 2600)
                } else {
                    (&["ct-maddpg"], &[1000, 2000, 3000, 3000], 3600)
                };
                assert_eq!(jobs.len(), algos.len());
                assert_eq!(spec.train.episodes, episodes);
                for (j, algo) in jobs.iter().zip(algos) {
                    assert_eq!(j.algorithm.to_string(), *algo);
                    let c = airis::sweep::point_config(&spec, j).unwrap();
                    assert!(!c.train.aids_on() && c.train.eval_every > 0);
                    let stages = c.train.stage_list();
                    assert_eq!(stages.iter().map(|s| s.at).collect::<Vec<_>>(), at);
                }
            }
            _ => {
                assert_eq!(
                    spec.algorithms,
                    vec![airis::sweep::SweepAlgo::Learned(
                        airis::learn::Algo::Maddpoc
                    )]
                );
                assert_eq!(jobs.len(), 11);
                // The recipe comes from the base config (configs/taught.toml).
                let c = airis::sweep::point_config(&spec, &jobs[0]).unwrap();
                assert!(c.train.dagger && c.train.eval_every > 0);
            }
        }
    }
}
