//! Scenario distributions (`[env_dist]`, MODEL.md §1.7): the draw at every reset on both
//! backends, determinism and resume, disjoint training and held-out seeds, bad input, and
//! `airis eval` over many scenarios.

mod common;
use airis::config::Config;
use airis::env::cpu::CpuBackend;
use airis::env::dist::{Redraw, ScenarioDist};
use airis::env::runner::Runner;
use airis::env::{BatchSpec, StepBackend};
use airis::policy::{PolicyKind, PolicyRunner};
use common::cli::{airis, s, text};
use common::gpu::have_adapter;

fn dist_cfg(sets: &[&str]) -> Config {
    let mut all = vec![
        "env_dist.enabled=true".to_string(),
        "env_dist.k=[3,8]".to_string(),
        "env_dist.e_mmax=[6000,9000]".to_string(),
        "env_dist.e_amax=[2000,5000]".to_string(),
        "env_dist.canonical=0.2".to_string(),
    ];
    all.extend(sets.iter().map(|s| s.to_string()));
    Config::load(None, &all).unwrap()
}

/// The random policy's episodes over `slots` slots of a redrawn batch: (env, scenario params,
/// metrics) per finished episode, and the params every env flies at the end.
fn redrawn_episodes(
    env: &mut dyn StepBackend,
    cfg: &Config,
    n: usize,
    slots: usize,
) -> Vec<(usize, [f32; 2], airis::env::EpisodeMetrics)> {
    env.reset();
    let d = ScenarioDist::of(cfg).unwrap();
    let mut runner = Runner::new(env, false)
        .unwrap()
        .with_redraw(Redraw::new(d, n, 11));
    let mut policy = PolicyRunner::new(PolicyKind::Random, env.spec());
    let mut flown: Vec<[f32; 2]> = env
        .spec()
        .params
        .iter()
        .map(|p| [p.e_mmax, p.e_amax])
        .collect();
    let mut out = Vec::new();
    for _ in 0..slots {
        let slot = runner.step(env, &mut policy).unwrap();
        for i in slot.out.finished() {
            let m = slot.out.episode[i];
            // The metrics describe the scenario the episode flew, not the next one.
            assert_eq!([m.e_mmax, m.e_amax], flown[i], "env {i}");
            out.push((i, flown[i], m));
            // The next observation is the new scenario's start: full batteries.
            assert_eq!((slot.out.obs[i][8], slot.out.obs[i][9]), (1.0, 1.0));
        }
        for (i, f) in flown.iter_mut().enumerate() {
            let p = env.spec().params[i];
            *f = [p.e_mmax, p.e_amax];
        }
    }
    out
}

/// Each env finishing an episode flies a new draw from its own stream: new batteries and
/// layouts within the support, the old scenario's metrics, and the same draws on a rerun.
#[test]
fn a_distribution_redraws_each_env_at_every_reset() {
    let cfg = dist_cfg(&[]);
    let n = 16;
    let (spec, _) = ScenarioDist::of(&cfg).unwrap().spec(&cfg, n, 11);
    let mut cpu = CpuBackend::new(spec.clone()).with_threads(1);
    let a = redrawn_episodes(&mut cpu, &cfg, n, 1500);
    assert!(a.len() > 2 * n, "{} episodes", a.len());
    let mut distinct: Vec<[u32; 2]> = a.iter().map(|e| e.1.map(f32::to_bits)).collect();
    distinct.sort();
    distinct.dedup();
    assert!(
        distinct.len() > n,
        "only {} scenarios flown",
        distinct.len()
    );
    for (_, [em, ea], _) in &a {
        assert!((6000.0..=9000.0).contains(em) && (2000.0..=5000.0).contains(ea));
    }
    let ks: Vec<u32> = (0..n)
        .map(|i| cpu.spec().layouts.k[cpu.spec().params[i].layout_id as usize])
        .collect();
    assert!(ks.iter().all(|k| (3..=10).contains(k)), "{ks:?}");
    let mut again = CpuBackend::new(spec).with_threads(2);
    assert_eq!(redrawn_episodes(&mut again, &cfg, n, 1500), a);
}

/// The runner counts each env's slot index itself (the `scenario_clock` view reads it with no
/// state download): after every step it is the state's, 0 after a redraw, and a terminal
/// observation's is its episode's length. Seen through a view that writes the slot it is
/// given into the observation, and through the clock of `scenario_clock` itself.
#[test]
fn the_runner_counts_every_envs_slot_as_the_state_does() {
    use airis::learn::features::{EnvInfo, Features};
    let cfg = dist_cfg(&[]);
    let n = 16;
    let (spec, _) = ScenarioDist::of(&cfg).unwrap().spec(&cfg, n, 11);
    let mut cpu = CpuBackend::new(spec).with_threads(1);
    cpu.reset();
    let d = ScenarioDist::of(&cfg).unwrap();
    let mut runner = Runner::new(&mut cpu, false)
        .unwrap()
        .with_view(
            &cpu,
            Box::new(|_, _, slots: &[u32], obs: &mut [[f32; 12]]| {
                for (o, &n) in obs.iter_mut().zip(slots) {
                    o[11] = n as f32;
                }
            }),
        )
        .with_redraw(Redraw::new(d, n, 11));
    let mut policy = PolicyRunner::new(PolicyKind::Random, cpu.spec());
    let mut ended = 0;
    for step in 0..1500 {
        let slot = runner.step(&mut cpu, &mut policy).unwrap();
        let (obs, terminal, done, episode) = (
            slot.out.obs.clone(),
            slot.out.terminal_obs.clone(),
            slot.out.done.clone(),
            slot.out.episode.clone(),
        );
        let state = cpu.state().unwrap();
        assert_eq!(runner.slots(), &state.slot[..], "step {step}");
        for i in 0..n {
            assert_eq!(obs[i][11], state.slot[i] as f32, "step {step} env {i}");
            if done[i] != 0 {
                ended += 1;
                assert_eq!(
                    terminal[i][11], episode[i].n_tau as f32,
                    "step {step} env {i}"
                );
            }
        }
    }
    assert!(ended > 2 * n, "{ended} episodes");
    // The clock: 1 at a slot index that is a multiple of N_u, 1/N_u in the last slot before.
    let mut o = cpu.observe().unwrap()[0];
    let spec = cpu.spec();
    let n_u = spec.scenario.n_u;
    Features::ScenarioClock.apply(&mut o, &EnvInfo::of(spec, 0, 2 * n_u - 1));
    assert_eq!(o[11], 1.0 / n_u as f32);
    Features::ScenarioClock.apply(&mut o, &EnvInfo::of(spec, 0, 2 * n_u));
    assert_eq!(o[11], 1.0);
}

/// The GPU backend's `set_scenario` / `reset_env` fly the same redrawn episodes as the CPU's
/// (lavapipe): the params and layout rows and the reset state are written on the device.
#[test]
fn redraws_on_the_gpu_match_the_cpu() {
    if !have_adapter() {
        return;
    }
    let cfg = dist_cfg(&[]);
    let n = 12;
    let (spec, _) = ScenarioDist::of(&cfg).unwrap().spec(&cfg, n, 11);
    let mut cpu = CpuBackend::new(spec.clone());
    let mut gpu =
        airis::gpu::GpuBackend::new(spec, airis::gpu::AdapterChoice::Any).expect("a wgpu adapter");
    let (c, g) = (
        redrawn_episodes(&mut cpu, &cfg, n, 900),
        redrawn_episodes(&mut gpu, &cfg, n, 900),
    );
    assert_eq!(c.len(), g.len());
    assert!(c.len() > n, "{}", c.len());
    for (a, b) in c.iter().zip(&g) {
        assert_eq!((a.0, a.1), (b.0, b.1));
        assert_eq!(
            (a.2.n_tau, a.2.charges, a.2.crashed),
            (b.2.n_tau, b.2.charges, b.2.crashed),
            "env {}",
            a.0
        );
        let r = (a.2.throughput - b.2.throughput).abs() / a.2.throughput.abs().max(1.0);
        assert!(
            r < 1e-3,
            "env {}: {} vs {}",
            a.0,
            a.2.throughput,
            b.2.throughput
        );
    }
}

/// A short training run under a distribution, stopped and resumed, writes the uninterrupted
/// run's metrics.csv byte for byte (the streams and the scenarios flown are in the checkpoint).
#[test]
fn training_under_a_distribution_resumes_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "--set",
        "env_dist.enabled=true",
        "--set",
        "env_dist.k=[4,9]",
        "--set",
        "train.features=\"scenario\"",
        "--set",
        "train.warmup=600",
        "--set",
        "train.buffer=4000",
        "--set",
        "train.hidden=64",
        "--set",
        "train.eval_every=4",
        "--set",
        "train.eval_envs=3",
    ];
    let run = |out: &str, episodes: &str| {
        let mut args = vec![
            "train",
            "--algo",
            "maddpoc",
            "--backend",
            "cpu",
            "--envs",
            "3",
            "--episodes",
            episodes,
            "--out",
            out,
        ];
        args.extend(sets);
        let o = airis(&args);
        assert!(o.status.success(), "{}", text(&o.stderr));
    };
    let (full, part) = (dir.path().join("full"), dir.path().join("part"));
    run(s(&full), "10");
    run(s(&part), "5");
    let o = airis(&["train", "--resume", s(&part), "--episodes", "10"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let read = |d: &std::path::Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap();
    assert_eq!(read(&full, "metrics.csv"), read(&part, "metrics.csv"));
    // Episodes flew different batteries (the metrics rows of one env differ in E_Mmax only
    // through the draws; here: the eval set has three scenarios).
    let eval = read(&full, "eval.csv");
    assert!(eval.lines().count() >= 3, "{eval}");
    let saved: serde_json::Value =
        serde_json::from_str(&read(&full.join("checkpoint"), "loop.json")).unwrap();
    let params = saved["scenarios"]["params"].as_array().unwrap();
    assert_eq!(params.len(), 3);
}

/// Bad `[env_dist]` input: exit 2, a message naming the key and the value, nothing written.
#[test]
fn bad_distributions_are_refused_with_the_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    for (set, key, value) in [
        (
            "env_dist.layout_seeds=[5,5]",
            "env_dist.layout_seeds",
            "[5, 5]",
        ),
        ("env_dist.k=[0,4]", "env_dist.k", "[0, 4]"),
        ("env_dist.k=[6,40]", "env_dist.k", "[6, 40]"),
        ("env_dist.e_mmax=[0,30000]", "env_dist.e_mmax", "[0, 30000]"),
        ("env_dist.e_amax=[-5,10]", "env_dist.e_amax", "[-5, 10]"),
        (
            "env_dist.batteries=[[30000,0]]",
            "env_dist.batteries[0]",
            "[30000, 0]",
        ),
        (
            "env_dist.layout_seeds=[999000,1000001]",
            "env_dist.layout_seeds",
            "[999000, 1000001]",
        ),
        ("train.eval_canonical=1.5", "train.eval_canonical", "1.5"),
        ("train.eval_canonical=nan", "train.eval_canonical", "nan"),
    ] {
        let o = airis(&[
            "train",
            "--envs",
            "2",
            "--episodes",
            "2",
            "--set",
            "env_dist.enabled=true",
            "--set",
            "train.features=\"scenario\"",
            "--set",
            set,
            "--out",
            s(&out),
        ]);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{set}: {err}");
        assert!(err.contains(&format!("{key} = {value}")), "{set}: {err}");
        assert!(!out.exists(), "{set}: wrote {}", out.display());
    }
    // A share of the validation set on the canonical layout needs a validation set of draws:
    // without env_dist, with one validation scenario, or from a stage on, it is refused, not
    // ignored.
    for sets in [
        &["train.eval_canonical=0.5"][..],
        &[
            "env_dist.enabled=true",
            "train.features=\"scenario\"",
            "train.eval_envs=1",
            "train.eval_canonical=0.5",
        ],
        &[r#"train.stages=["4 train.eval_canonical=0.25"]"#],
    ] {
        let mut args = vec!["train", "--envs", "2", "--episodes", "2", "--out", s(&out)];
        for kv in sets {
            args.extend(["--set", kv]);
        }
        let o = airis(&args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{sets:?}: {err}");
        assert!(err.contains("train.eval_canonical = 0."), "{sets:?}: {err}");
        assert!(err.contains("train.eval_envs"), "{sets:?}: {err}");
        assert!(!out.exists(), "{sets:?}: wrote {}", out.display());
    }
    // A training distribution's layouts never overlap the held-out benchmark's, and training
    // refuses the benchmark itself and a distribution under fractions-of-the-battery features.
    let o = airis(&[
        "train",
        "--config",
        "configs/heldout.toml",
        "--set",
        "train.features=\"scenario\"",
        "--envs",
        "2",
        "--episodes",
        "2",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("env_dist.heldout = true"));
    let o = airis(&[
        "train",
        "--set",
        "env_dist.enabled=true",
        "--envs",
        "2",
        "--episodes",
        "2",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("train.features = \"paper\""),
        "{}",
        text(&o.stderr)
    );
    assert!(!out.exists());
    let train = Config::load(Some(std::path::Path::new("configs/generalist.toml")), &[]).unwrap();
    let held = Config::load(Some(std::path::Path::new("configs/heldout.toml")), &[]).unwrap();
    let (t, h) = (train.env_dist.layout_seeds, held.env_dist.layout_seeds);
    assert!(t[1] <= h[0] || h[1] <= t[0], "{t:?} overlaps {h:?}");
}

/// `airis eval --config --envs`: one greedy episode per scenario, the heuristic on the same
/// scenarios, a row each and a summary whose numbers follow from the rows; without `--config`
/// the checkpoint's own scenario, and `--set` flies exactly what it says.
#[test]
fn eval_over_scenarios_writes_rows_and_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ev");
    let ck = "results/pure/maddpoc-gn-ln-s0/best";
    let o = airis(&[
        "eval",
        "--checkpoint",
        ck,
        "--config",
        "configs/heldout.toml",
        "--envs",
        "6",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let csv = std::fs::read_to_string(out.join("scenarios.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 6);
    let sum: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scenarios.json")).unwrap())
            .unwrap();
    let f = |r: &Vec<&str>, k: usize| r[k].parse::<f64>().unwrap();
    let scored: Vec<f64> = rows
        .iter()
        .map(|r| if r[6] == "1" { 0.0 } else { f(r, 5) })
        .collect();
    let crashes = rows.iter().filter(|r| r[6] == "1").count();
    assert_eq!(sum["crashes"].as_u64().unwrap() as usize, crashes);
    let mean = scored.iter().sum::<f64>() / 6.0;
    assert!((sum["throughput_mean"].as_f64().unwrap() - mean).abs() < 1e-3);
    let ratio: f64 = rows
        .iter()
        .zip(&scored)
        .map(|(r, t)| t / f(r, 11))
        .sum::<f64>()
        / 6.0;
    assert!((sum["ratio_heuristic_mean"].as_f64().unwrap() - ratio).abs() < 1e-6);
    for (i, r) in rows.iter().enumerate() {
        // Env i flies held-out layout seed 1000000 + i, K in 6..=14, Table 4's batteries.
        assert_eq!(r[1], (1_000_000 + i).to_string());
        let k: u32 = r[2].parse().unwrap();
        assert!((6..=14).contains(&k));
        assert!((30000.0..=45000.0).contains(&f(r, 3)) && (5000.0..=15000.0).contains(&f(r, 4)));
        assert!(
            f(r, 11) > 0.0 && f(r, 13) >= f(r, 11),
            "the heuristic within the bound: {r:?}"
        );
    }
    // The checkpoint's own scenario, and exactly what --set says.
    let own = dir.path().join("own");
    let o = airis(&[
        "eval",
        "--checkpoint",
        ck,
        "--set",
        "scenario.e_amax=7500",
        "--out",
        s(&own),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let row = text(&o.stdout);
    assert!(row.starts_with("| 35000 | 7500 |"), "{row}");
    let o = airis(&["eval", "--checkpoint", ck, "--set", "train.hidden=64"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
}

/// `BatchSpec::of_config` without a distribution is the uniform batch, and a distribution's
/// batch gives each env its own layout row.
#[test]
fn of_config_is_uniform_without_a_distribution() {
    let plain = Config::default_paper();
    let a = BatchSpec::of_config(&plain, 4, 0);
    let b = BatchSpec::uniform(&plain, 4, 0);
    assert_eq!((a.params, a.layouts), (b.params, b.layouts));
    let d = BatchSpec::of_config(&dist_cfg(&[]), 4, 0);
    assert_eq!(d.layouts.len(), 4);
    assert!(d
        .params
        .iter()
        .enumerate()
        .all(|(i, p)| p.layout_id == i as u32));
}
