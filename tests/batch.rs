//! Invariants of the batched CPU environment: determinism, thread and fast-path independence,
//! energy and bounds, auto-reset with the terminal observation, NaN actions, per-env
//! parameters, and the heuristic's targets.

use airis::config::Config;
use airis::env::cpu::{CpuBackend, Kernel};
use airis::env::{
    flags, BatchSpec, EnvParams, StepBackend, StepInput, StepOutput, CHARGE, COMM, OBS_DIM, TERM,
};
use airis::policy::{PolicyKind, PolicyRunner};
use airis::rollout::run_first_episodes;

fn cfg(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(None, &sets).unwrap()
}

/// Steps `slots` slots with a policy, returning every output.
fn run(be: &mut CpuBackend, kind: PolicyKind, slots: usize, trace: bool) -> Vec<StepOutput> {
    let spec = be.spec().clone();
    let n = spec.num_envs();
    let mut pol = PolicyRunner::new(kind, &spec);
    let mut input = StepInput::new(n);
    let mut outs = vec![];
    for _ in 0..slots {
        pol.act(&spec, be.state_ref(), &mut input);
        let mut out = StepOutput::new(n, trace);
        be.step(&input, &mut out).unwrap();
        outs.push(out);
    }
    outs
}

fn strip_trace(mut o: StepOutput) -> StepOutput {
    o.trace = None;
    o
}

#[test]
fn same_seed_same_results_and_threads_do_not_matter() {
    for sets in [
        &[][..],
        &["scenario.charging=false"][..],
        &["irs.phase_bits=2"][..],
    ] {
        let c = cfg(sets);
        let spec = BatchSpec::uniform(&c, 5000, 9);
        let mut a = CpuBackend::new(spec.clone()).with_threads(1);
        let mut b = CpuBackend::new(spec.clone()).with_threads(2);
        let mut c2 = CpuBackend::new(spec).with_threads(3);
        let oa = run(&mut a, PolicyKind::Random, 300, false);
        let ob = run(&mut b, PolicyKind::Random, 300, false);
        let oc = run(&mut c2, PolicyKind::Random, 300, false);
        assert_eq!(oa, ob, "{sets:?}");
        assert_eq!(oa, oc, "{sets:?}");
        assert_eq!(a.state().unwrap(), b.state().unwrap());
    }
}

/// The vectorised fast path (taken when no trace is requested), in every compiled version this
/// CPU runs (portable, AVX2, AVX-512), and the portable scalar kernel (taken with a trace) must
/// agree exactly.
#[test]
fn every_kernel_matches_the_scalar_kernel_bit_for_bit() {
    let kernels: Vec<Kernel> = Kernel::ALL
        .into_iter()
        .filter(|k| k.is_supported())
        .collect();
    eprintln!("kernels checked: {kernels:?}");
    for sets in [
        &[][..],
        &["scenario.charging=false"][..],
        &["irs.phase_bits=1"][..],
        &["irs.phase_bits=2"][..],
        &["scenario.return_guard=true"][..],
    ] {
        for kind in [PolicyKind::Random, PolicyKind::Heuristic] {
            let c = cfg(sets);
            let spec = BatchSpec::uniform(&c, 1000, 3);
            let mut slow = CpuBackend::new(spec.clone())
                .with_threads(1)
                .with_kernel(Kernel::Portable);
            let os: Vec<_> = run(&mut slow, kind, 500, true)
                .into_iter()
                .map(strip_trace)
                .collect();
            for &k in &kernels {
                let mut fast = CpuBackend::new(spec.clone()).with_threads(1).with_kernel(k);
                let of = run(&mut fast, kind, 500, false);
                for (t, (x, y)) in of.iter().zip(os.iter()).enumerate() {
                    assert_eq!(x, y, "{sets:?} {kind:?} {k:?} slot {t}");
                }
                assert_eq!(fast.state().unwrap(), slow.state().unwrap(), "{k:?}");
            }
        }
    }
}

#[test]
fn kernel_choice_names_the_bad_value() {
    let e = "avx9".parse::<Kernel>().unwrap_err().to_string();
    assert!(e.contains("avx9") && e.contains("avx512"), "{e}");
    assert_eq!("portable".parse::<Kernel>().unwrap(), Kernel::Portable);
}

/// A step's output carries what the next decision needs besides the observation (the previous
/// option, the returning flag), equal to the state's after every step on the vectorised fast
/// path (untraced) and the scalar kernel (traced) alike, so that no policy has to read the state.
#[test]
fn step_output_carries_the_next_decisions_option_and_returning_flag() {
    let c = cfg(&[]);
    let n = 256;
    for (kind, trace) in [
        (PolicyKind::Heuristic, false),
        (PolicyKind::Random, false),
        (PolicyKind::Random, true),
    ] {
        let spec = BatchSpec::uniform(&c, n, 9);
        let mut be = CpuBackend::new(spec.clone()).with_threads(1);
        let mut pol = PolicyRunner::new(kind, &spec);
        let mut input = StepInput::new(n);
        let mut out = StepOutput::new(n, trace);
        let (mut returning, mut done) = (0, 0);
        for _ in 0..400 {
            pol.act(&spec, be.state_ref(), &mut input);
            be.step(&input, &mut out).unwrap();
            let s = be.state_ref();
            assert_eq!(out.prev_option, s.prev_opt, "{kind:?}");
            let r: Vec<bool> = s.flags.iter().map(|f| f & flags::RETURNING != 0).collect();
            assert_eq!(out.returning, r, "{kind:?}");
            returning += r.iter().filter(|x| **x).count();
            done += out.finished().count();
        }
        if kind == PolicyKind::Random {
            assert!(
                returning > 0 && done > 0,
                "{returning} returning, {done} done"
            );
        }
    }
}

#[test]
fn energy_and_bounds_invariants() {
    let c = cfg(&[]);
    let spec = BatchSpec::uniform(&c, 2000, 5);
    let sc = spec.scenario;
    let mut be = CpuBackend::new(spec.clone());
    let mut pol = PolicyRunner::new(PolicyKind::Random, &spec);
    let mut input = StepInput::new(2000);
    let mut out = StepOutput::new(2000, true);
    let mut prev = be.state().unwrap();
    for _ in 0..600 {
        pol.act(&spec, be.state_ref(), &mut input);
        be.step(&input, &mut out).unwrap();
        let t = out.trace.as_ref().unwrap();
        for (i, ti) in t.iter().enumerate() {
            let e = ti.end;
            assert!(e[0] >= sc.x_min && e[0] <= sc.x_max && e[1] >= sc.y_min && e[1] <= sc.y_max);
            assert!(e[2] >= sc.x_min && e[2] <= sc.x_max && e[3] >= sc.y_min && e[3] <= sc.y_max);
            // The MUAV never gains energy; the AUAV gains only by charging, never past E_Amax.
            assert!(
                e[4] < prev.em[i] || (e[4] == prev.em[i] && out.option[i] == TERM),
                "env {i}: E_M {} -> {} (option {}, flags {})",
                prev.em[i],
                e[4],
                out.option[i],
                prev.flags[i]
            );
            assert!(e[5] <= c.scenario.e_amax as f32);
            if out.option[i] != CHARGE {
                assert!(e[5] <= prev.ea[i]);
            }
            if out.valid[i] != 0 {
                assert_eq!(out.option[i], COMM);
                assert!(out.rate[i] > 0.0);
            }
            assert!(out.obs[i].iter().all(|x| x.is_finite()));
        }
        prev = be.state().unwrap();
    }
}

#[test]
fn auto_reset_exposes_terminal_observation_and_metrics() {
    let c = cfg(&[]);
    let spec = BatchSpec::uniform(&c, 64, 1);
    let mut be = CpuBackend::new(spec.clone());
    let first = be.observe().unwrap()[0];
    let mut input = StepInput::new(64);
    let mut out = StepOutput::new(64, false);
    input.options.fill(TERM); // immediate return from the station: done in one slot
    be.step(&input, &mut out).unwrap();
    assert!(out.done.iter().all(|&d| d == 1));
    assert_eq!(out.episode[0].n_tau, 1);
    assert_eq!(out.episode[0].crashed, 0);
    // Terminal obs: at the station, full batteries; next obs = first obs of the new episode.
    assert_eq!(out.obs[0], first);
    assert_eq!(out.terminal_obs[0][..OBS_DIM - 4], first[..OBS_DIM - 4]);
    assert_eq!(be.state().unwrap().slot[0], 0);
    // TERM right away costs the COMM→TERM switch penalty.
    assert_eq!(out.reward_option[0], c.reward.kappa_dc as f32);
}

/// `scenario.return_guard` in P2: a batch that only flies COMM away from the station, or only
/// charges, crashes without the guard; with it every episode ends landed with both batteries
/// above 0, flagged `guarded`, and the stopped slot is not executed (a stopped CHARGE is no
/// charge). Either way the learners see κ_po once: the guard stands for the crash it prevented.
#[test]
fn return_guard_turns_every_crash_into_a_return_home() {
    for opt in [COMM, CHARGE] {
        for guard in [false, true] {
            let c = cfg(&[&format!("scenario.return_guard={guard}")]);
            let spec = BatchSpec::uniform(&c, 8, 1);
            let mut be = CpuBackend::new(spec);
            let mut input = StepInput::new(8);
            let mut out = StepOutput::new(8, false);
            input.options.fill(opt);
            for (i, a) in input.actions.iter_mut().enumerate() {
                let az = 0.3 * i as f32 - 1.0; // east, a little apart
                *a = [20.0, az, 10.0, 20.0, az];
            }
            let mut ended = vec![None; 8];
            let mut po = [0; 8];
            let kappa_po = c.reward.kappa_po as f32;
            for _ in 0..5000 {
                be.step(&input, &mut out).unwrap();
                for i in 0..8 {
                    if ended[i].is_none() && out.reward_option[i] <= 0.5 * kappa_po {
                        po[i] += 1;
                    }
                    if out.done[i] == 1 && ended[i].is_none() {
                        ended[i] = Some(out.episode[i]);
                    }
                }
                if ended.iter().all(Option::is_some) {
                    break;
                }
            }
            for (i, e) in ended.iter().enumerate() {
                let e = e.unwrap_or_else(|| panic!("{opt} {guard}: env {i} never ended"));
                let what = format!("option {opt}, guard {guard}, env {i}: {e:?}");
                assert_eq!(po[i], 1, "{what}");
                if guard {
                    assert_eq!((e.crashed, e.guarded), (0, 1), "{what}");
                    assert!(e.e_m > 0.0 && e.e_a > 0.0, "{what}");
                } else {
                    assert_eq!((e.crashed, e.guarded), (1, 0), "{what}");
                }
                if opt == CHARGE {
                    assert_eq!(e.charges, 1, "{what}");
                }
            }
        }
    }
}

#[test]
fn non_finite_actions_never_reach_the_state() {
    let c = cfg(&[]);
    let spec = BatchSpec::uniform(&c, 16, 1);
    let mut be = CpuBackend::new(spec.clone());
    let mut input = StepInput::new(16);
    let mut out = StepOutput::new(16, false);
    for t in 0..50 {
        for i in 0..16 {
            input.options[i] = COMM;
            let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][(i + t) % 3];
            input.actions[i] = [bad, bad, 5.0, 10.0, bad];
        }
        be.step(&input, &mut out).unwrap();
        let s = be.state().unwrap();
        for i in 0..16 {
            assert!(s.xm[i].is_finite() && s.xa[i].is_finite() && s.em[i].is_finite());
            assert!(out.obs[i].iter().all(|x| x.is_finite()) && out.reward[i].is_finite());
        }
    }
    assert_eq!(be.state().unwrap().nonfinite[0], 50);
    // NaN speed → 0 (hover); the AUAV flew at 10 m/s along az = 0 (the NaN heading).
    let s = be.state().unwrap();
    assert_eq!(s.xm[0], c.scenario.station[0] as f32);
    assert!((s.xa[0] - (c.scenario.station[0] as f32 + 250.0)).abs() < 1e-3 || s.xa[0] == 100.0);
}

#[test]
fn per_env_parameters_match_single_env_runs() {
    // One batch sweeping E_Mmax/E_Amax equals separate runs of each config.
    let grid = [
        (30000.0, 15000.0),
        (35000.0, 15000.0),
        (45000.0, 7500.0),
        (45000.0, 5000.0),
    ];
    let base = cfg(&[]);
    let mut spec = BatchSpec::uniform(&base, grid.len(), 0);
    for (p, (m, a)) in spec.params.iter_mut().zip(grid) {
        *p = EnvParams {
            e_mmax: m,
            e_amax: a,
            layout_id: 0,
            _pad: 0,
        };
    }
    let mut be = CpuBackend::new(spec);
    let batch = run_first_episodes(&mut be, PolicyKind::Heuristic, false).unwrap();
    for (i, (m, a)) in grid.iter().enumerate() {
        let c = cfg(&[
            &format!("scenario.e_mmax={m}"),
            &format!("scenario.e_amax={a}"),
        ]);
        let mut one = CpuBackend::new(BatchSpec::uniform(&c, 1, 0));
        let single = run_first_episodes(&mut one, PolicyKind::Heuristic, false).unwrap();
        assert_eq!(batch.episodes[i], single.episodes[0], "{m}/{a}");
    }
}

#[test]
fn heuristic_meets_its_targets() {
    let m = meets_targets(PolicyKind::Heuristic, 4400.0);
    assert!(m.e_m >= 0.0 && m.e_a >= 0.0);
}

/// The teacher (what the learners' aids imitate) gives up some throughput for margins: it still
/// clears the paper's 4263 bit/Hz, never crashes on the Table 4 grid, and terminates with its
/// TERM margin of energy in hand, so an imitation that terminates a slot late survives.
#[test]
fn teacher_meets_its_targets_with_an_energy_margin() {
    let m = meets_targets(PolicyKind::Teacher, 4700.0);
    let margin = airis::policy::teacher::TERM_MARGIN;
    assert!(
        m.e_m.min(m.e_a) >= 0.5 * margin,
        "teacher ends with E_M {} J, E_A {} J",
        m.e_m,
        m.e_a
    );
}

/// `policy` on paper.toml reaches `min_throughput` without a crash, and crashes at none of the
/// paper's Table 4 grid points, in P1 and in P2. Returns the paper.toml episode.
fn meets_targets(policy: PolicyKind, min_throughput: f32) -> airis::env::EpisodeMetrics {
    let mut be = CpuBackend::new(BatchSpec::uniform(&cfg(&[]), 1, 0));
    let m = run_first_episodes(&mut be, policy, false).unwrap().episodes[0];
    assert_eq!(m.crashed, 0);
    assert!(
        m.throughput >= min_throughput,
        "{policy:?} throughput {}",
        m.throughput
    );
    // No crash anywhere on the paper's Table 4 grid, in both scenarios.
    let mut grid: Vec<(f32, f32)> = (0..7)
        .map(|i| (30000.0 + 2500.0 * i as f32, 15000.0))
        .collect();
    grid.extend([12500.0, 10000.0, 7500.0, 5000.0].map(|a| (45000.0, a)));
    for charging in [true, false] {
        let c = cfg(&[&format!("scenario.charging={charging}")]);
        let mut spec = BatchSpec::uniform(&c, grid.len(), 0);
        for (p, &(m, a)) in spec.params.iter_mut().zip(&grid) {
            (p.e_mmax, p.e_amax) = (m, a);
        }
        let mut be = CpuBackend::new(spec);
        let r = run_first_episodes(&mut be, policy, false).unwrap();
        for (e, g) in r.episodes.iter().zip(&grid) {
            assert_eq!(e.crashed, 0, "{policy:?} charging={charging} {g:?}");
            assert!(
                e.throughput > 500.0,
                "{policy:?} charging={charging} {g:?}: {}",
                e.throughput
            );
        }
    }
    m
}

/// `PolicyRunner::act` splits the batch over threads; every environment's option and actions
/// must be the ones the single-threaded loop draws (each reads only its own state and stream).
#[test]
fn policy_decisions_do_not_depend_on_the_runner_threads() {
    let c = cfg(&[]);
    let n = 5000;
    let spec = BatchSpec::uniform(&c, n, 4);
    let kinds: Vec<PolicyKind> = (0..n)
        .map(|i| {
            [
                PolicyKind::Heuristic,
                PolicyKind::Random,
                PolicyKind::Teacher,
            ][i % 3]
        })
        .collect();
    let rngs: Vec<_> = (0..n)
        .map(|i| airis::rng::Pcg32::for_env(4, i as u64))
        .collect();
    let mut one = PolicyRunner::mixed(kinds.clone(), rngs.clone()).with_threads(1);
    let mut three = PolicyRunner::mixed(kinds, rngs).with_threads(3);
    let mut be = CpuBackend::new(spec.clone());
    let (mut ia, mut ib) = (StepInput::new(n), StepInput::new(n));
    let mut out = StepOutput::new(n, false);
    let bits =
        |v: &StepInput| -> Vec<u32> { v.actions.iter().flatten().map(|x| x.to_bits()).collect() };
    for slot in 0..300 {
        one.act(&spec, be.state_ref(), &mut ia);
        three.act(&spec, be.state_ref(), &mut ib);
        assert_eq!(ia.options, ib.options, "slot {slot}");
        assert_eq!(bits(&ia), bits(&ib), "slot {slot}");
        be.step(&ia, &mut out).unwrap();
    }
}
