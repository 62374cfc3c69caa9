//! CPU/GPU parity of the slot kernel, determinism of the GPU backend, and the fused GPU rollout
//! against the CPU rollout.
//!
//! Run on lavapipe (no GPU needed):
//! `WGPU_BACKEND=vulkan VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json cargo test --test gpu_parity`
//!
//! Without any wgpu adapter these tests print a loud SKIPPED line and pass, except under CI
//! (`CI` set to anything but "false"/"0"), where a missing adapter fails them.
//!
//! **Tolerance.** The WGSL kernel is a line-by-line port doing the same f32 operations in the
//! same order, with the same branch-free fastmath, so on an IEEE-conforming f32 device the state
//! agrees to the last bit or two. Measured on lavapipe: continuous outputs within 1.8e-6
//! relative, every discrete output identical (the test prints the worst case it saw). WGSL lets
//! a driver contract a·b + c into an FMA and gives `/` 2.5 ulp, so on a real GPU each slot may
//! add a few ulp of drift; 400 slots of that stay far below the bound used here,
//! |Δ| ≤ TOL · (1 + |x|) with TOL = 1e-4 on positions [m], energies [J], rates, rewards,
//! observations and episode metrics. Discrete outputs (option, done, valid, counts) must be
//! identical: they are what a drift would flip at a threshold, and on these seeds none flips.
//! Headings of the fixed CHARGE/TERM policies (trace only) come from the same cephes-style
//! `atan2` (`fastmath::atan2` / `fm_atan2`) on both, checked with the same bound.

use airis::config::Config;
use airis::env::cpu::CpuBackend;
use airis::env::{
    BatchSpec, EpisodeMetrics, LayoutTable, StepBackend, StepInput, StepOutput, ACT_DIM, OBS_DIM,
};
use airis::gpu::{AdapterChoice, GpuBackend};
use airis::policy::{PolicyKind, PolicyRunner};
use airis::rollout::{max_episode_slots, run_first_episodes, RolloutResult};
use airis::scenario::Layout;

const TOL: f32 = 1e-4;

fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

/// The GPU backend on any adapter; `None` (test skipped) only outside CI.
fn gpu(spec: &BatchSpec) -> Option<GpuBackend> {
    match GpuBackend::new(spec.clone(), AdapterChoice::Any) {
        Ok(g) => Some(g),
        Err(e) => {
            if ci() {
                panic!("CI: no wgpu adapter for the GPU tests: {e:#}");
            }
            eprintln!(
                "\n*** SKIPPED: no wgpu adapter ({e:#}); install mesa-vulkan-drivers for lavapipe ***\n"
            );
            None
        }
    }
}

fn cfg(base: &str, sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(base);
    Config::load(Some(&path), &sets).expect("config")
}

/// N environments with per-env parameters: four battery pairs (the paper's Table 4 rows) and
/// four GN layouts (the canonical one and random ones with K = 10, 7 and 32).
fn varied_spec(cfg: &Config, n: usize, seed: u64) -> BatchSpec {
    let mut spec = BatchSpec::uniform(cfg, n, seed);
    let st = [
        cfg.scenario.station[0] as f32,
        cfg.scenario.station[1] as f32,
    ];
    spec.layouts = LayoutTable::new(&[
        Layout::from_config(cfg),
        Layout::random(10, 1, st),
        Layout::random(7, 2, st),
        Layout::random(32, 3, st),
    ]);
    let batteries = [
        (35000.0, 15000.0),
        (45000.0, 15000.0),
        (45000.0, 7500.0),
        (30000.0, 15000.0),
    ];
    for (i, p) in spec.params.iter_mut().enumerate() {
        (p.e_mmax, p.e_amax) = batteries[i % 4];
        p.layout_id = ((i / 4) % 4) as u32;
    }
    spec
}

#[derive(Default, Debug)]
struct Diff {
    max_rel: f32,
    worst: String,
    discrete: usize,
    first_discrete: String,
}

impl Diff {
    fn f(&mut self, what: &str, slot: usize, env: usize, c: f32, g: f32) {
        self.f_at(what, slot, env, c, g, c.abs());
    }

    /// `f` relative to a given scale: a battery's energy at the end of an episode is compared
    /// relative to the battery, since one ulp of a full one (1e-3 J at 15000 J) is far more than
    /// TOL of what is left near empty.
    fn f_at(&mut self, what: &str, slot: usize, env: usize, c: f32, g: f32, scale: f32) {
        let d = if c == g {
            0.0
        } else {
            // NaN anywhere counts as an infinite difference.
            let d = (c - g).abs() / (1.0 + scale);
            if d.is_nan() {
                f32::INFINITY
            } else {
                d
            }
        };
        if d > self.max_rel {
            self.max_rel = d;
            self.worst = format!("{what} slot {slot} env {env}: cpu {c} gpu {g}");
        }
    }
    fn u(&mut self, what: &str, slot: usize, env: usize, c: u32, g: u32) {
        if c != g {
            if self.discrete == 0 {
                self.first_discrete = format!("{what} slot {slot} env {env}: cpu {c} gpu {g}");
            }
            self.discrete += 1;
        }
    }
    fn metrics(&mut self, slot: usize, env: usize, c: &EpisodeMetrics, g: &EpisodeMetrics) {
        for (w, a, b) in [
            ("n_tau", c.n_tau, g.n_tau),
            ("charges", c.charges, g.charges),
            ("crashed", c.crashed, g.crashed),
            ("cross", c.cross_border, g.cross_border),
            ("invalid", c.invalid, g.invalid),
            ("nonfinite", c.nonfinite, g.nonfinite),
            ("guarded", c.guarded, g.guarded),
        ] {
            self.u(w, slot, env, a, b);
        }
        self.f_at("ep.e_m", slot, env, c.e_m, g.e_m, c.e_mmax);
        self.f_at("ep.e_a", slot, env, c.e_a, g.e_a, c.e_amax);
        self.f("ep.throughput", slot, env, c.throughput, g.throughput);
    }
}

/// Steps both backends with identical inputs (chosen by `policy` from the CPU state, with some
/// non-finite and out-of-range actions mixed in) until every env finished its first episode,
/// comparing every output of every slot. Returns the number of finished episodes seen.
fn parity(cfg: &Config, n: usize, policy: PolicyKind, seed: u64) -> Option<usize> {
    let spec = varied_spec(cfg, n, seed);
    let mut g = gpu(&spec)?;
    let mut c = CpuBackend::new(spec.clone());
    let mut runner = PolicyRunner::new(policy, &spec);
    let mut input = StepInput::new(n);
    let mut oc = StepOutput::new(n, true);
    let mut og = StepOutput::new(n, true);
    let mut diff = Diff::default();
    let mut first_done = vec![false; n];
    let mut left = n;
    let mut episodes = 0;
    let limit = max_episode_slots(&spec) as usize;
    let obs_c = c.observe().unwrap();
    let obs_g = g.observe().unwrap();
    assert_eq!(obs_c, obs_g, "initial observations");
    let mut slot = 0;
    while left > 0 {
        assert!(slot <= limit, "{left} envs unfinished after {limit} slots");
        runner.act(&spec, c.state_ref(), &mut input);
        // Exercise sanitising and clipping: NaN/inf components, options out of range,
        // speeds above v_max, angles far outside [−π, π].
        for i in (slot % 13..n).step_by(13) {
            let a = &mut input.actions[i];
            match (slot + i) % 5 {
                0 => a[(i + slot) % ACT_DIM] = f32::NAN,
                1 => a[(i + slot) % ACT_DIM] = f32::INFINITY,
                2 => input.options[i] = 7,
                3 => a[0] *= 3.0,
                _ => a[1] += 40.0,
            }
        }
        c.step(&input, &mut oc).unwrap();
        g.step(&input, &mut og).unwrap();
        for (i, fd) in first_done.iter_mut().enumerate() {
            for k in 0..OBS_DIM {
                diff.f("obs", slot, i, oc.obs[i][k], og.obs[i][k]);
            }
            diff.f("reward", slot, i, oc.reward[i], og.reward[i]);
            diff.f(
                "reward_option",
                slot,
                i,
                oc.reward_option[i],
                og.reward_option[i],
            );
            diff.f("rate", slot, i, oc.rate[i], og.rate[i]);
            diff.u("done", slot, i, oc.done[i], og.done[i]);
            diff.u("valid", slot, i, oc.valid[i], og.valid[i]);
            diff.u("option", slot, i, oc.option[i], og.option[i]);
            diff.u("prev_option", slot, i, oc.prev_option[i], og.prev_option[i]);
            diff.u(
                "returning",
                slot,
                i,
                oc.returning[i] as u32,
                og.returning[i] as u32,
            );
            let (tc, tg) = (oc.trace.as_ref().unwrap()[i], og.trace.as_ref().unwrap()[i]);
            for k in 0..6 {
                diff.f(
                    "end (x_M, y_M, x_A, y_A, E_M, E_A)",
                    slot,
                    i,
                    tc.end[k],
                    tg.end[k],
                );
            }
            for k in 0..ACT_DIM {
                // Headings of the fixed CHARGE/TERM policies: fastmath atan2 on both sides.
                diff.f("applied", slot, i, tc.applied[k], tg.applied[k]);
            }
            if oc.done[i] != 0 && og.done[i] != 0 {
                episodes += 1;
                for k in 0..OBS_DIM {
                    diff.f(
                        "terminal_obs",
                        slot,
                        i,
                        oc.terminal_obs[i][k],
                        og.terminal_obs[i][k],
                    );
                }
                diff.metrics(slot, i, &oc.episode[i], &og.episode[i]);
                if !*fd {
                    *fd = true;
                    left -= 1;
                }
            }
        }
        if slot % 97 == 0 {
            let (sc, sg) = (c.state().unwrap(), g.state().unwrap());
            for i in 0..n {
                diff.u("state.slot", slot, i, sc.slot[i], sg.slot[i]);
                diff.u("state.flags", slot, i, sc.flags[i], sg.flags[i]);
                diff.f(
                    "state.throughput",
                    slot,
                    i,
                    sc.throughput[i],
                    sg.throughput[i],
                );
            }
        }
        slot += 1;
    }
    eprintln!(
        "parity {} ({policy:?}, {n} envs, {slot} slots, {episodes} episodes): max rel diff {:e} ({}), discrete mismatches {}",
        g.name(),
        diff.max_rel,
        diff.worst,
        diff.discrete
    );
    assert_eq!(diff.discrete, 0, "first: {}", diff.first_discrete);
    assert!(diff.max_rel <= TOL, "worst: {}", diff.worst);
    Some(episodes)
}

const N: usize = 1024;

#[test]
fn parity_p2_closed_form_heuristic() {
    parity(&cfg("configs/paper.toml", &[]), N, PolicyKind::Heuristic, 1);
}

#[test]
fn parity_p2_closed_form_random() {
    parity(&cfg("configs/paper.toml", &[]), N, PolicyKind::Random, 2);
}

/// The return guard in P2 (`scenario.return_guard`): the random policy's COMM and CHARGE slots
/// that it stops, on both backends alike.
#[test]
fn parity_p2_return_guard_random_and_heuristic() {
    let c = cfg("configs/paper.toml", &["scenario.return_guard=true"]);
    parity(&c, N, PolicyKind::Random, 5);
    parity(&c, N, PolicyKind::Heuristic, 6);
}

#[test]
fn parity_p1_closed_form_heuristic_and_random() {
    let c = cfg("configs/p1.toml", &[]);
    parity(&c, N, PolicyKind::Heuristic, 3);
    parity(&c, N, PolicyKind::Random, 4);
}

#[test]
fn parity_explicit_irs_bits() {
    for b in 1..=3 {
        let set = format!("irs.phase_bits={b}");
        parity(
            &cfg("configs/paper.toml", &[&set]),
            N,
            PolicyKind::Heuristic,
            10 + b,
        );
        parity(
            &cfg("configs/p1.toml", &[&set]),
            N,
            PolicyKind::Random,
            20 + b,
        );
    }
    // Continuous phases through the explicit element sum.
    parity(
        &cfg("configs/paper.toml", &["irs.explicit=true"]),
        N,
        PolicyKind::Heuristic,
        30,
    );
}

/// Edge inputs of the COMM clipping: headings at odd multiples of π, where `az / 2π + ½` is an
/// integer (the CPU wraps with `floor(x + ½)`; WGSL's `round` would go half to even and turn π
/// into +π instead of −π), speeds and powers outside their ranges, zero speed.
#[test]
fn wrap_angle_at_odd_multiples_of_pi_matches_the_cpu() {
    let cfg = cfg("configs/paper.toml", &[]);
    let pi = std::f32::consts::PI;
    let cases: Vec<[f32; ACT_DIM]> = vec![
        [10.0, pi, 5.0, 10.0, -pi],
        [10.0, 3.0 * pi, 5.0, 10.0, -3.0 * pi],
        [10.0, 5.0 * pi, 5.0, 10.0, -5.0 * pi],
        [10.0, 7.0 * pi, 20.0, 10.0, 9.0 * pi],
        [25.0, -pi, -1.0, -3.0, pi],
        [0.0, 0.5 * pi, 0.0, 0.0, -0.5 * pi],
        [20.0, 1e4, 10.0, 20.0, -1e4],
    ];
    let n = cases.len();
    let spec = BatchSpec::uniform(&cfg, n, 0);
    let Some(mut g) = gpu(&spec) else { return };
    let mut c = CpuBackend::new(spec);
    let mut input = StepInput::new(n);
    input.actions = cases.clone();
    let (mut oc, mut og) = (StepOutput::new(n, true), StepOutput::new(n, true));
    for _ in 0..3 {
        c.step(&input, &mut oc).unwrap();
        g.step(&input, &mut og).unwrap();
        let (tc, tg) = (oc.trace.as_ref().unwrap(), og.trace.as_ref().unwrap());
        for i in 0..n {
            assert_eq!(tc[i].applied, tg[i].applied, "case {i}: {:?}", cases[i]);
            for k in 0..6 {
                let (a, b) = (tc[i].end[k], tg[i].end[k]);
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + a.abs()),
                    "case {i} end[{k}]: {a} vs {b}"
                );
            }
        }
    }
}

/// Two GPU runs of the same batch give identical bytes: the fused random rollout (state, random
/// streams, accumulators, env 0's trajectory; with 16 and with 1 slot per invocation) and the
/// step path's outputs.
#[test]
fn gpu_runs_are_deterministic() {
    let cfg = cfg("configs/paper.toml", &["irs.phase_bits=2"]);
    let spec = varied_spec(&cfg, 3000, 9);
    let Some(mut a) = gpu(&spec) else { return };
    let mut b = gpu(&spec).unwrap();
    // b runs one slot per dispatch, a 16 per invocation (150 = 9·16 + 6: the tail dispatch too);
    // the results must not depend on it.
    b.set_fused_inner(1);
    for be in [&mut a, &mut b] {
        be.step_many(150, PolicyKind::Random, true).unwrap();
    }
    assert_eq!(a.state_bytes().unwrap(), b.state_bytes().unwrap());
    assert_eq!(
        a.read_accumulators().unwrap(),
        b.read_accumulators().unwrap()
    );
    assert_eq!(a.read_trajectory().unwrap(), b.read_trajectory().unwrap());
    let mut runner = PolicyRunner::new(PolicyKind::Random, &spec);
    let mut input = StepInput::new(spec.num_envs());
    let (mut oa, mut ob) = (
        StepOutput::new(spec.num_envs(), true),
        StepOutput::new(spec.num_envs(), true),
    );
    a.reset();
    b.reset();
    for _ in 0..60 {
        runner.act(&spec, &a.state().unwrap(), &mut input);
        a.step(&input, &mut oa).unwrap();
        b.step(&input, &mut ob).unwrap();
        assert_eq!(oa, ob);
    }
    assert_eq!(a.state_bytes().unwrap(), b.state_bytes().unwrap());
}

/// Compares two rollouts. `min_identical`: the fraction of envs whose first-episode metrics must
/// agree exactly in every discrete field and within TOL in every continuous one (1.0 = all).
/// Env 0's trajectory must always agree.
fn compare_rollouts(what: &str, c: &RolloutResult, g: &RolloutResult, min_identical: f64) {
    assert_eq!(c.episodes.len(), g.episodes.len());
    let n = c.episodes.len();
    let mut identical = 0;
    let mut first_bad = String::new();
    for (i, (ec, eg)) in c.episodes.iter().zip(&g.episodes).enumerate() {
        let mut d = Diff::default();
        d.metrics(0, i, ec, eg);
        if d.discrete == 0 && d.max_rel <= TOL {
            identical += 1;
        } else if first_bad.is_empty() {
            first_bad = format!("env {i}: cpu {ec:?} gpu {eg:?}");
        }
    }
    let mean =
        |r: &RolloutResult| r.episodes.iter().map(|e| e.throughput as f64).sum::<f64>() / n as f64;
    let (mc, mg) = (mean(c), mean(g));
    let mut diff = Diff::default();
    assert_eq!(
        c.trajectory.len(),
        g.trajectory.len(),
        "{what}: env 0 trajectory length"
    );
    for (k, (rc, rg)) in c.trajectory.iter().zip(&g.trajectory).enumerate() {
        diff.u("traj.slot", k, 0, rc.slot, rg.slot);
        diff.u("traj.option", k, 0, rc.option, rg.option);
        diff.u("traj.valid", k, 0, rc.valid, rg.valid);
        for j in 0..6 {
            diff.f("traj.end", k, 0, rc.trace.end[j], rg.trace.end[j]);
        }
        diff.f("traj.rate", k, 0, rc.rate, rg.rate);
        diff.f(
            "traj.reward_option",
            k,
            0,
            rc.reward_option,
            rg.reward_option,
        );
        diff.f("traj.gn", k, 0, rc.gn[0], rg.gn[0]);
        diff.f("traj.gn", k, 0, rc.gn[1], rg.gn[1]);
    }
    let frac = identical as f64 / n as f64;
    eprintln!(
        "fused {what}: {identical}/{n} envs identical first episodes; mean throughput cpu {mc:.3} gpu {mg:.3}; env 0 trajectory ({} slots) max rel diff {:e}, discrete mismatches {}{}",
        c.trajectory.len(),
        diff.max_rel,
        diff.discrete,
        if first_bad.is_empty() { String::new() } else { format!("; first differing {first_bad}") }
    );
    assert_eq!(diff.discrete, 0, "{what}: first: {}", diff.first_discrete);
    assert!(diff.max_rel <= TOL, "{what}: worst: {}", diff.worst);
    assert!(
        frac >= min_identical,
        "{what}: only {identical}/{n} identical; {first_bad}"
    );
    assert!(
        (mc - mg).abs() <= 0.02 * mc.abs().max(1.0),
        "{what}: mean throughput"
    );
}

/// The fused GPU rollout (policy on the device, 64 slots per submission) against the CPU
/// backend's host-loop rollout with the same policy: every env's first-episode metrics and env
/// 0's trajectory.
///
/// The random policy uses only integer PCG32 draws and exact f32 arithmetic, and the heuristic
/// the same fastmath atan2/sin/cos on both sides, so every env must agree for both policies.
///
/// Regression (`heuristic_std_sin_cos_split_the_cpu_and_gpu_episodes`): the CPU heuristic's
/// `advance` used std `cos`/`sin` where the shader uses `fm_sin_cos`, ~1 ulp apart. The
/// heuristic's millimetre thresholds (`de > 1e-3` at a disc's exit point) turned that into a
/// different move: the K = 32 layout's envs diverged after slot ~306 (1.6 % more throughput in
/// P2), and only 75 % / 81 % of envs were identical. With fastmath on both sides, 100 %.
///
/// Regression: with the driver's `atan2`/`cos`/`sin` builtins in the GPU heuristic (lavapipe's
/// atan2 is ~50 ulp off) env 0 — canonical layout — ran 389 slots instead of 384 with 1.4 % more
/// throughput; its trajectory must now match the CPU's.
#[test]
fn fused_rollout_matches_cpu_rollout() {
    for (base, sets, n) in [
        ("configs/paper.toml", vec![], 2048),
        ("configs/p1.toml", vec![], 1024),
        ("configs/paper.toml", vec!["irs.phase_bits=1"], 1024),
    ] {
        let cfg = cfg(base, &sets);
        for policy in [PolicyKind::Heuristic, PolicyKind::Random] {
            let spec = varied_spec(&cfg, n, 42);
            let Some(mut g) = gpu(&spec) else { return };
            let rg = g.run_first_episodes(policy, true).unwrap();
            let mut c = CpuBackend::new(spec);
            let rc = run_first_episodes(&mut c, policy, true).unwrap();
            let what = format!("{base} {sets:?} {policy:?} {n} envs");
            compare_rollouts(&what, &rc, &rg, 1.0);
        }
    }
}

/// `step_many`'s accumulators: finished counts and summed throughput over several episodes agree
/// with the same policy driven through the CPU backend for the same number of slots.
#[test]
fn fused_accumulators_match_cpu_over_many_episodes() {
    let cfg = cfg("configs/paper.toml", &[]);
    let spec = varied_spec(&cfg, 1024, 5);
    let Some(mut g) = gpu(&spec) else { return };
    let slots = 300;
    g.step_many(slots, PolicyKind::Random, false).unwrap();
    let acc = g.read_accumulators().unwrap();
    let mut c = CpuBackend::new(spec.clone());
    let mut runner = PolicyRunner::new(PolicyKind::Random, &spec);
    let mut input = StepInput::new(1024);
    let mut out = StepOutput::new(1024, false);
    let mut count = vec![0u32; 1024];
    let mut thr = vec![0f32; 1024];
    let mut first = vec![EpisodeMetrics::default(); 1024];
    for _ in 0..slots {
        runner.act(&spec, c.state_ref(), &mut input);
        c.step(&input, &mut out).unwrap();
        for i in out.finished().collect::<Vec<_>>() {
            if count[i] == 0 {
                first[i] = out.episode[i];
            }
            count[i] += 1;
            thr[i] += out.episode[i].throughput;
        }
    }
    let mut diff = Diff::default();
    for i in 0..1024 {
        diff.u("finished", 0, i, count[i], acc[i].finished);
        diff.f("throughput_sum", 0, i, thr[i], acc[i].throughput_sum);
        if count[i] > 0 {
            diff.metrics(0, i, &first[i], &acc[i].first);
        }
    }
    assert!(
        count.iter().sum::<u32>() > 2048,
        "expected several episodes per env"
    );
    assert_eq!(diff.discrete, 0, "first: {}", diff.first_discrete);
    assert!(diff.max_rel <= TOL, "worst: {}", diff.worst);
}

/// The 2-D dispatch grid (used past 65535 workgroups) covers every environment exactly once:
/// with the grid capped at 7 workgroups per row, 1000 envs need 16 groups on 3 rows, the last
/// one partial, and every env must match the CPU after 40 random slots.
#[test]
fn two_d_grid_covers_every_env() {
    let cfg = cfg("configs/paper.toml", &[]);
    let n = 1000;
    let spec = varied_spec(&cfg, n, 3);
    if gpu(&spec).is_none() {
        return;
    }
    let mut g = GpuBackend::with_grid_limit(spec.clone(), AdapterChoice::Any, 7).unwrap();
    g.step_many(40, PolicyKind::Random, false).unwrap();
    let st = g.state().unwrap();
    let mut c = CpuBackend::new(spec.clone());
    let mut runner = PolicyRunner::new(PolicyKind::Random, &spec);
    let mut input = StepInput::new(n);
    let mut out = StepOutput::new(n, false);
    for _ in 0..40 {
        runner.act(&spec, c.state_ref(), &mut input);
        c.step(&input, &mut out).unwrap();
    }
    let cs = c.state_ref();
    let mut diff = Diff::default();
    for i in 0..n {
        let (a, b) = (cs.load(i), st.load(i));
        diff.u("slot", 0, i, a.slot, b.slot);
        diff.u("flags", 0, i, a.flags, b.flags);
        diff.u("charges", 0, i, a.charges, b.charges);
        for (x, y) in [
            (a.xm, b.xm),
            (a.ym, b.ym),
            (a.xa, b.xa),
            (a.ya, b.ya),
            (a.em, b.em),
            (a.ea, b.ea),
        ] {
            diff.f("pos/energy", 0, i, x, y);
        }
    }
    assert_eq!(diff.discrete, 0, "first: {}", diff.first_discrete);
    assert!(diff.max_rel <= TOL, "worst: {}", diff.worst);
}

/// Both measured layouts of the explicit IRS sum (`src/gpu/irs_layouts.rs`) compute the CPU's
/// `physics::irs_array_power`: the per-env loop and the per-column layout in the CPU's order
/// (eight partial sums added pairwise; bound 2e-6 relative for the few-ulp differences of the
/// phasors), the per-element
/// tree reduction in a different order (each of the 128 terms has |·| ≤ 1, so the sums differ by
/// at most ~128 ulp(128) ≈ 1e-3 in amplitude, 0.3 in |Σ|² ≤ 16384: bound 1, absolute).
#[test]
fn irs_layouts_match_the_cpu_sum() {
    use airis::physics::irs_array_power;
    let mut r = airis::rng::Pcg32::for_env(11, 0);
    let geo: Vec<[f32; 2]> = (0..256)
        .map(|_| [r.symmetric(), -1.0 - r.uniform()])
        .collect();
    for bits in 1..=3 {
        let runs = match airis::gpu::irs_layouts::run(AdapterChoice::Any, &geo, bits, 1) {
            Ok(r) => r,
            Err(e) => {
                assert!(!ci(), "CI: no wgpu adapter: {e:#}");
                eprintln!("\n*** SKIPPED: no wgpu adapter ({e:#}) ***\n");
                return;
            }
        };
        assert_eq!(runs.len(), 3);
        // Same order of additions: per_column is bit-for-bit per_env.
        assert_eq!(
            runs[0].gain, runs[1].gain,
            "bits {bits}: per_column vs per_env"
        );
        for run in &runs {
            for (i, g) in geo.iter().enumerate() {
                let want = irs_array_power(8, 16, bits, g[0], g[1]);
                let got = run.gain[i];
                let tol = if run.name == "per_element" {
                    1.0
                } else {
                    2e-6 * want.max(1.0)
                };
                assert!(
                    (got - want).abs() <= tol,
                    "{} bits {bits} env {i}: gpu {got} cpu {want}",
                    run.name
                );
            }
        }
    }
}

/// Regression: the GPU heuristic first used the driver's `atan2`/`cos`/`sin` builtins. Lavapipe's
/// atan2 is ~50 ulp off std's, which moved env 0 of the paper scenario from 384 to 389 slots and
/// 1.4 % more throughput. With `fm_atan2`/`fm_sin_cos` the fused heuristic episode is the CPU's.
#[test]
fn regression_driver_atan2_moved_the_heuristic_episode() {
    let cfg = cfg("configs/paper.toml", &[]);
    let spec = BatchSpec::uniform(&cfg, 1, 0);
    let Some(mut g) = gpu(&spec) else { return };
    let rg = g.run_first_episodes(PolicyKind::Heuristic, true).unwrap();
    let rc = run_first_episodes(&mut CpuBackend::new(spec), PolicyKind::Heuristic, true).unwrap();
    assert_eq!(rc.episodes[0].n_tau, rg.episodes[0].n_tau);
    compare_rollouts("paper heuristic env 0", &rc, &rg, 1.0);
}

/// Regression: the CPU heuristic's `advance` used std `cos`/`sin`, the shader `fm_sin_cos`. On
/// the K = 32 layout that 1-ulp difference flipped a millimetre threshold and the episodes split
/// after slot ~306 (1.6 % more throughput on the GPU); now every env of that layout is identical.
#[test]
fn regression_heuristic_std_sin_cos_split_the_cpu_and_gpu_episodes() {
    let cfg = cfg("configs/paper.toml", &[]);
    let mut spec = varied_spec(&cfg, 64, 42);
    for p in spec.params.iter_mut() {
        p.layout_id = 3; // Layout::random(32, 3, …)
    }
    let Some(mut g) = gpu(&spec) else { return };
    let rg = g.run_first_episodes(PolicyKind::Heuristic, true).unwrap();
    let rc = run_first_episodes(&mut CpuBackend::new(spec), PolicyKind::Heuristic, true).unwrap();
    compare_rollouts("K = 32 heuristic", &rc, &rg, 1.0);
}
