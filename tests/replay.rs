//! Replays rollouts of the CPU backend through the independent f64 implementation of docs/MODEL.md
//! (`tests/common/reference.rs`), slot by slot: each slot starts from the kernel's previous
//! end-of-slot state (so f32 rounding cannot accumulate) and must reproduce the kernel's option,
//! positions, energies, rate, validity and rewards.

mod common;

use airis::config::Config;
use airis::env::cpu::CpuBackend;
use airis::env::BatchSpec;
use airis::policy::PolicyKind;
use airis::rollout::run_first_episodes;
use common::reference::{RState, Ref, COMM, TERM};

#[derive(Default, Debug)]
struct MaxErr {
    pos: f64,
    energy: f64,
    rate: f64,
    reward: f64,
    slots: usize,
}

fn replay(cfg: &Config, policy: PolicyKind, seed: u64) -> MaxErr {
    let r = Ref::new(cfg);
    let tour = r.tour();
    let spec = BatchSpec::uniform(cfg, 1, seed);
    let mut be = CpuBackend::new(spec);
    let res = run_first_episodes(&mut be, policy, true).unwrap();
    let s = &cfg.scenario;
    let mut st = RState {
        m: s.station,
        a: s.station,
        em: s.e_mmax,
        ea: s.e_amax,
        prev: COMM,
        returning: false,
        landed_m: false,
        landed_a: false,
    };
    let mut err = MaxErr::default();
    let mut throughput = 0.0;
    let rows = &res.trajectory;
    assert_eq!(rows.len() as u32, res.episodes[0].n_tau, "one row per slot");
    for (idx, row) in rows.iter().enumerate() {
        assert_eq!(row.slot as usize, idx);
        let g = tour[(row.slot / s.n_u) as usize % tour.len()];
        assert!((g[0] - row.gn[0] as f64).abs() < 1e-4 && (g[1] - row.gn[1] as f64).abs() < 1e-4);
        let a = row.trace.applied.map(|x| x as f64);
        let requested = if s.charging || row.option == TERM {
            row.option
        } else {
            COMM
        };
        if !s.charging && row.option == TERM && !st.returning {
            // P1's safety rule fired: the UAVs could still return from where they were.
            let lc = s.station;
            let lm = st.em - r.return_energy((st.m[0] - lc[0]).hypot(st.m[1] - lc[1]));
            let la = st.ea - r.return_energy((st.a[0] - lc[0]).hypot(st.a[1] - lc[1]));
            assert!(lm > 0.0 && la > 0.0, "safety fired too late: {lm} {la}");
        }
        let out = r.slot(st, g, requested, a);
        let ctx = format!("{policy:?} seed {seed} slot {} ({:?})", row.slot, row.trace);
        assert_eq!(out.option, row.option, "option, {ctx}");
        let e = row.trace.end.map(|x| x as f64);
        for (want, got) in [
            (out.state.m[0], e[0]),
            (out.state.m[1], e[1]),
            (out.state.a[0], e[2]),
            (out.state.a[1], e[3]),
        ] {
            err.pos = err.pos.max((want - got).abs());
        }
        err.energy = err
            .energy
            .max((out.state.em - e[4]).abs())
            .max((out.state.ea - e[5]).abs());
        err.rate = err.rate.max((out.rate - row.rate as f64).abs());
        assert_eq!(out.valid, row.valid != 0, "valid, {ctx}");
        err.reward = err
            .reward
            .max((out.reward - row.reward as f64).abs())
            .max((out.reward_option - row.reward_option as f64).abs());
        if out.valid {
            throughput += s.slot * out.rate;
        }
        let last = idx + 1 == rows.len();
        assert_eq!(out.done, last, "done only on the last slot, {ctx}");
        // Carry the kernel's own state forward (re-anchoring), with the reference's flags.
        st = out.state;
        st.m = [e[0], e[1]];
        st.a = [e[2], e[3]];
        st.em = e[4];
        st.ea = e[5];
        err.slots += 1;
    }
    let m = res.episodes[0];
    assert!(
        (throughput - m.throughput as f64).abs() < 1e-3 * throughput.max(1.0),
        "throughput {throughput} vs {}",
        m.throughput
    );
    err
}

fn check(cfg_name: &str, sets: &[&str], policy: PolicyKind, seeds: &[u64], rate_tol: f64) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(cfg_name);
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let cfg = Config::load(Some(&path), &sets).unwrap();
    for &seed in seeds {
        let e = replay(&cfg, policy, seed);
        eprintln!("{cfg_name} {sets:?} {policy:?} seed {seed}: {e:?}");
        assert!(e.slots > 10);
        assert!(
            e.pos < 1e-3,
            "{cfg_name} {sets:?} {policy:?}: position error {e:?}"
        );
        assert!(
            e.energy < 0.05,
            "{cfg_name} {sets:?} {policy:?}: energy error {e:?}"
        );
        assert!(
            e.rate < rate_tol,
            "{cfg_name} {sets:?} {policy:?}: rate error {e:?}"
        );
        assert!(
            e.reward < 50.0 * rate_tol,
            "{cfg_name} {sets:?} {policy:?}: reward error {e:?}"
        );
    }
}

#[test]
fn heuristic_p2_closed_form_replays() {
    check("paper.toml", &[], PolicyKind::Heuristic, &[0], 1e-3);
}

#[test]
fn heuristic_p1_closed_form_replays() {
    check("p1.toml", &[], PolicyKind::Heuristic, &[0], 1e-3);
}

#[test]
fn random_p2_closed_form_replays() {
    check("paper.toml", &[], PolicyKind::Random, &[1, 2, 3], 1e-3);
}

#[test]
fn random_p1_closed_form_replays() {
    check("p1.toml", &[], PolicyKind::Random, &[4, 5], 1e-3);
}

#[test]
fn explicit_irs_bits_replay() {
    // An element phase within f32 rounding of a quantisation boundary could round the other
    // way than in f64; it does not happen on these trajectories (measured max error ~1e-5).
    for bits in ["irs.phase_bits=1", "irs.phase_bits=2", "irs.phase_bits=3"] {
        check("paper.toml", &[bits], PolicyKind::Heuristic, &[0], 1e-3);
        check("p1.toml", &[bits], PolicyKind::Random, &[6], 1e-3);
    }
    check(
        "paper.toml",
        &["irs.explicit=true"],
        PolicyKind::Random,
        &[7],
        1e-3,
    );
}
