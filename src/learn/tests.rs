//! Unit tests of the learning building blocks on small hand-made batches.

use super::aids::unit_from_actions;
use super::ddpg::{td_target, DaBatch, Intra, PairActors};
use super::dense::Train;
use super::nets::{batch, soft_update, Dev};
use super::options::{beta_weight, option_target, select, Mask, OptionLearner};
use super::replay::{da, dw, Replay};
use super::train::{train, Start, TrainArgs};
use super::{build_agent, Algo};
use crate::backend::BackendKind;
use crate::config::Config;
use crate::env::{actions_from_unit, ACT_DIM, CHARGE, COMM, OBS_DIM, TERM};
use crate::rng::Pcg32;
use crate::scenario::Scenario;
use dfdx::prelude::*;

fn small_cfg() -> Config {
    Config::load(
        None,
        &[
            "train.hidden=64".into(),
            "train.reward_scale=0.01".into(),
            "train.warmup=300".into(),
            "train.buffer=4000".into(),
            "train.batch=32".into(),
            "train.checkpoint_secs=0".into(),
        ],
    )
    .unwrap()
}

/// A new CPU training run of `cfg` into `dir`, without a progress bar.
fn train_new(
    cfg: &Config,
    algo: Algo,
    envs: usize,
    episodes: u64,
    seed: u64,
    dir: &std::path::Path,
) -> super::train::CheckpointState {
    let args = TrainArgs {
        algo,
        envs,
        episodes,
        seed,
        backend: "cpu".into(),
    };
    train(Start::New { args, cfg }, BackendKind::Cpu, dir, false).unwrap()
}

/// A file of a run folder as text (`metrics.csv`, `eval.csv`, `config.toml`).
fn run_file(dir: &std::path::Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file)).unwrap()
}

/// `eval.csv`'s rows without their last column, the wall clock: what a repeated run must repeat.
fn without_wall(eval: &str) -> Vec<String> {
    eval.lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

/// `N` fresh temporary folders.
fn tempdirs<const N: usize>() -> [tempfile::TempDir; N] {
    std::array::from_fn(|_| tempfile::tempdir().unwrap())
}

fn obs_with_energy(e_frac: f32) -> [f32; OBS_DIM] {
    let mut o = [0.0; OBS_DIM];
    o[8] = e_frac;
    o
}

#[test]
fn td_target_matches_hand_computation() {
    let y = td_target(&[1.0, 2.0], &[0.0, 1.0], &[10.0, 10.0], &[0.9, 0.9], 0.5);
    assert_eq!(y, vec![0.5 + 9.0, 1.0]);
}

#[test]
fn option_target_is_double_q_and_respects_mask() {
    let mask = Mask {
        enabled: true,
        frac: 5000.0 / 35000.0,
    };
    let high = obs_with_energy(0.9); // TERM masked
    let low = obs_with_energy(0.1); // TERM allowed
    let q_t = [1.0, 2.0, 3.0];
    let b_t = [0.25, 0.25, 0.25];
    // The online net picks CHARGE (index 0) although the target rates COMM higher: double Q
    // evaluates the online argmax with the target.
    let q_on = [5.0, 4.0, 100.0];
    let y = option_target(1.0, 0.0, 1, &q_t, &b_t, &q_on, &high, &mask, 0.5);
    assert!((y - (1.0 + 0.5 * (0.75 * 2.0 + 0.25 * 1.0))).abs() < 1e-6);
    // With TERM allowed the online argmax is TERM.
    let y = option_target(1.0, 0.0, 1, &q_t, &b_t, &q_on, &low, &mask, 0.5);
    assert!((y - (1.0 + 0.5 * (0.75 * 2.0 + 0.25 * 3.0))).abs() < 1e-6);
    // Terminal: only the reward.
    assert_eq!(
        option_target(1.0, 1.0, 1, &q_t, &b_t, &q_on, &low, &mask, 0.5),
        1.0
    );
    // MADDPOC-NM: no mask.
    let nm = Mask {
        enabled: false,
        ..mask
    };
    assert_eq!(nm.argmax(&q_on, &high), 2);
    assert_eq!(mask.argmax(&q_on, &high), 0);
}

#[test]
fn beta_weight_sign_and_selection() {
    let mask = Mask {
        enabled: true,
        frac: 0.2,
    };
    let o = obs_with_energy(0.9);
    // COMM worse than CHARGE: negative weight (minimising β·w raises β).
    assert!(beta_weight(&[3.0, 1.0, 9.0], 1, &o, &mask, 0.0, 0.0) < 0.0);
    // COMM best among allowed (TERM masked): zero advantage; ξ makes it positive.
    assert_eq!(beta_weight(&[1.0, 3.0, 9.0], 1, &o, &mask, 0.0, 0.0), 0.0);
    assert_eq!(beta_weight(&[1.0, 3.0, 9.0], 1, &o, &mask, 0.1, 0.0), 0.1);
    assert_eq!(beta_weight(&[3.0, 1.0, 9.0], 1, &o, &mask, 0.0, 1.0), 0.0);
    let mut rng = Pcg32::for_env(0, 0);
    // Greedy: keep the previous option iff β ≤ ½; otherwise the masked argmax.
    let q = [1.0, 0.0, 50.0];
    assert_eq!(
        select(&q, &[0.0, 0.4, 0.0], COMM, &o, &mask, true, 0.0, &mut rng),
        COMM
    );
    assert_eq!(
        select(&q, &[0.0, 0.6, 0.0], COMM, &o, &mask, true, 0.0, &mut rng),
        CHARGE
    );
    let low = obs_with_energy(0.1);
    assert_eq!(
        select(&q, &[0.0, 0.6, 0.0], COMM, &low, &mask, true, 0.0, &mut rng),
        TERM
    );
    // Stochastic: β = 1 always re-selects, β = 0 always keeps.
    for _ in 0..50 {
        assert_eq!(
            select(&q, &[0.0, 1.0, 0.0], COMM, &o, &mask, false, 0.0, &mut rng),
            CHARGE
        );
        assert_eq!(
            select(
                &q,
                &[0.0, 0.0, 0.0],
                COMM,
                &low,
                &mask,
                false,
                0.0,
                &mut rng
            ),
            COMM
        );
    }
    // Random options never pick a masked TERM.
    for _ in 0..200 {
        assert_ne!(super::options::random_option(&o, &mask, &mut rng), TERM);
    }
}

#[test]
fn soft_update_moves_target_by_tau() {
    let dev = Dev::seed_from_u64(0);
    let online = dev.build_module::<Linear<3, 2>, f32>();
    let mut target = dev.build_module::<Linear<3, 2>, f32>();
    let (w0, o) = (target.weight.as_vec(), online.weight.as_vec());
    soft_update(&mut target, &online, 0.1);
    for ((t, t0), o) in target.weight.as_vec().iter().zip(&w0).zip(&o) {
        assert!((t - (0.9 * t0 + 0.1 * o)).abs() < 1e-6);
    }
}

#[test]
fn unit_actions_round_trip() {
    let cfg = Config::default_paper();
    let sc = Scenario::from_config(&cfg);
    for u in [[0.5, -0.25, 0.0, -1.0, 0.9], [-0.3, 0.99, 1.0, 0.2, -0.7]] {
        let back = unit_from_actions(&cfg, actions_from_unit(&sc, u), &[0.0; crate::env::OBS_DIM]);
        for (a, b) in u.iter().zip(&back) {
            assert!((a - b).abs() < 1e-5, "{u:?} {back:?}");
        }
    }
}

/// A fixed D_A batch of `n` random rows.
fn fixed_da(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = Pcg32::for_env(seed, 0);
    let mut rows = Vec::with_capacity(n * da::WIDTH);
    for _ in 0..n {
        let mut r = [0.0f32; da::WIDTH];
        for v in r.iter_mut() {
            *v = rng.symmetric();
        }
        r[da::R] = 50.0 * rng.uniform();
        r[da::DONE] = (rng.uniform() < 0.1) as u32 as f32;
        r[da::DISC] = 0.95;
        r[da::TAUGHT] = 0.0;
        rows.extend_from_slice(&r);
    }
    rows
}

#[test]
fn critic_loss_falls_on_a_fixed_batch() {
    let cfg = small_cfg();
    let dev = Dev::seed_from_u64(1);
    let mut intra: Intra<64, PairActors<64>> = Intra::new(&dev, &cfg);
    let b = DaBatch::new(&dev, &fixed_da(64, 2));
    let (first, ok) = intra.critic_step(&b);
    assert!(ok);
    let mut last = first;
    for _ in 0..300 {
        last = intra.critic_step(&b).0;
    }
    assert!(last < 0.2 * first, "critic loss {first} -> {last}");
}

/// The pure-RL actor step runs the two actors side by side (`PairActors::ascend_side_by_side`:
/// the critic's backward to the actions first, then each actor's backward from those gradients
/// on its own thread). Every bit must be the merged tape's: the losses, the actors' weights and
/// their Adam moments, over several steps and with LayerNorm in the critic, on a pool of two.
#[test]
fn side_by_side_actor_step_matches_the_merged_tape() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for layer_norm in [false, true] {
        let mut cfg = small_cfg();
        cfg.train.critic_layer_norm = layer_norm;
        let build = || -> Intra<64, PairActors<64>> { Intra::new(&Dev::seed_from_u64(4), &cfg) };
        let (mut side, mut merged) = (build(), build());
        let dev = Dev::seed_from_u64(4);
        let b = DaBatch::new(&dev, &fixed_da(300, 5));
        pool.install(|| {
            for _ in 0..4 {
                assert_eq!(side.critic_step(&b), merged.critic_step(&b));
                let l_side = side.actor_step(&b);
                let l_merged = merged.actor_step_merged(&b, false);
                assert!(l_side.1, "finite");
                assert_eq!(l_side.0.to_bits(), l_merged.0.to_bits(), "loss");
            }
        });
        // Every network's parameters (as saved) and every Adam state, byte for byte.
        let state = |i: &mut Intra<64, PairActors<64>>| {
            let dir = tempfile::tempdir().unwrap();
            super::ddpg::save_all(dir.path(), i.persist()).unwrap();
            let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir.path())
                .unwrap()
                .map(|e| {
                    let e = e.unwrap();
                    let name = e.file_name().to_string_lossy().into_owned();
                    (name, std::fs::read(e.path()).unwrap())
                })
                .collect();
            files.sort();
            let adam: Vec<Vec<u8>> = i.optimizers().iter().map(|(_, s)| s.to_bytes()).collect();
            (files, adam)
        };
        let (s, m) = (state(&mut side), state(&mut merged));
        assert_eq!(
            s.0.len(),
            6,
            "{:?}",
            s.0.iter().map(|f| &f.0).collect::<Vec<_>>()
        );
        assert!(s == m, "layer_norm {layer_norm}");
    }
}

/// `train.twin_critic` (clipped double Q): the bootstrap is the smaller of the two target
/// critics' values row by row, both critics learn, and the second critic and its optimiser are
/// saved and restored with the rest.
#[test]
fn twin_critic_bootstraps_from_the_smaller_target_critic() {
    let mut cfg = small_cfg();
    let dev = Dev::seed_from_u64(1);
    let single: Intra<64, PairActors<64>> = Intra::new(&dev, &cfg);
    assert!(single.twin.is_none());
    cfg.train.twin_critic = true;
    let dev = Dev::seed_from_u64(1);
    let mut intra: Intra<64, PairActors<64>> = Intra::new(&dev, &cfg);
    let b = DaBatch::new(&dev, &fixed_da(64, 2));
    let q_of = |c: &super::nets::CriticNet<64>, intra: &Intra<64, PairActors<64>>| {
        let (tm, ta) = super::ddpg::ActorSet::act_target(&intra.actors, b.o2.clone());
        super::nets::host(&c.q_in_update(b.o2.clone(), tm, ta, false))
    };
    let tw = intra.twin.as_ref().unwrap();
    let (q1, q2) = (q_of(&intra.critic_t, &intra), q_of(&tw.critic_t, &intra));
    let target = intra.target_q(b.o2.clone());
    let first = q1.iter().zip(&q2).filter(|(a, b)| a < b).count();
    // Two independently initialised critics: each is the smaller on some rows.
    assert!(first > 0 && first < q1.len(), "{first} of {}", q1.len());
    for ((t, a), b) in target.iter().zip(&q1).zip(&q2) {
        assert_eq!(*t, a.min(*b));
    }
    // The twin's weights are the one thing added: without it, every initial weight is as before.
    assert_eq!(
        single.critic.lo.weight.as_vec(),
        intra.critic.lo.weight.as_vec()
    );
    let w2 = tw.critic.lo.weight.as_vec();
    let (first_loss, ok) = intra.critic_step(&b);
    assert!(ok);
    assert_ne!(w2, intra.twin.as_ref().unwrap().critic.lo.weight.as_vec());
    let mut last = first_loss;
    for _ in 0..300 {
        last = intra.critic_step(&b).0;
    }
    assert!(
        last < 0.2 * first_loss,
        "twin critic loss {first_loss} -> {last}"
    );
    let dir = tempfile::tempdir().unwrap();
    super::ddpg::save_all(dir.path(), intra.persist()).unwrap();
    assert!(dir.path().join("critic2.safetensors").exists());
    assert!(dir.path().join("critic2_target.safetensors").exists());
    let names: Vec<_> = intra.optimizers().iter().map(|(n, _)| *n).collect();
    assert!(names.contains(&"critic2"), "{names:?}");
    let mut other: Intra<64, PairActors<64>> = Intra::new(&Dev::seed_from_u64(9), &cfg);
    super::ddpg::load_all(dir.path(), other.persist()).unwrap();
    assert_eq!(intra.target_q(b.o2.clone()), other.target_q(b.o2.clone()));
}

/// `train.critic_layer_norm`: each hidden pre-activation is normalised, so scaling the first
/// layer (weights and bias) by a positive factor leaves Q as it was; without it Q moves. The
/// normalised critic still fits a fixed target, and the option changes nothing else.
#[test]
fn critic_layer_norm_makes_q_blind_to_the_first_layers_scale() {
    let mut cfg = small_cfg();
    let dev = Dev::seed_from_u64(1);
    let plain: Intra<64, PairActors<64>> = Intra::new(&dev, &cfg);
    cfg.train.critic_layer_norm = true;
    let dev = Dev::seed_from_u64(1);
    let mut intra: Intra<64, PairActors<64>> = Intra::new(&dev, &cfg);
    assert!(intra.layer_norm && !plain.layer_norm);
    assert_eq!(
        plain.critic.lo.weight.as_vec(),
        intra.critic.lo.weight.as_vec(),
        "same initial weights"
    );
    let b = DaBatch::new(&dev, &fixed_da(64, 2));
    let q = |c: &super::nets::CriticNet<64>, ln: bool| {
        super::nets::host(&c.q(
            b.o.clone(),
            b.a_m.clone(),
            b.a_a.clone(),
            ln,
            super::dense::Train::Weights,
        ))
    };
    let mut scaled = intra.critic.clone();
    scaled.lo.weight = scaled.lo.weight.clone() * 3.0;
    scaled.lo.bias = scaled.lo.bias.clone() * 3.0;
    scaled.lm.weight = scaled.lm.weight.clone() * 3.0;
    scaled.la.weight = scaled.la.weight.clone() * 3.0;
    let (q0, q3) = (q(&intra.critic, true), q(&scaled, true));
    let worst = q0
        .iter()
        .zip(&q3)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(worst < 1e-4, "normalised Q moved by {worst}");
    let (p0, p3) = (q(&intra.critic, false), q(&scaled, false));
    let moved = p0
        .iter()
        .zip(&p3)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(
        moved > 1e-2,
        "plain Q should scale with its first layer: {moved}"
    );
    assert_ne!(q0, p0, "the option changes Q");
    let (first, ok) = intra.critic_step(&b);
    assert!(ok);
    let mut last = first;
    for _ in 0..300 {
        last = intra.critic_step(&b).0;
    }
    assert!(
        last < 0.2 * first,
        "normalised critic loss {first} -> {last}"
    );
    assert!(
        intra.actor_step(&b).1,
        "the actors' gradient through it is finite"
    );
}

#[test]
fn nonfinite_loss_skips_the_step() {
    let cfg = small_cfg();
    let dev = Dev::seed_from_u64(1);
    let mut intra: Intra<64, PairActors<64>> = Intra::new(&dev, &cfg);
    let mut rows = fixed_da(8, 3);
    rows[da::R] = f32::NAN;
    let b = DaBatch::new(&dev, &rows);
    let before = intra.critic.lo.weight.as_vec();
    let (_, ok) = intra.critic_step(&b);
    assert!(!ok);
    assert_eq!(before, intra.critic.lo.weight.as_vec());
    // The policy still produces finite actions.
    let u = intra.act(&[[0.1; OBS_DIM]]);
    assert!(u[0].iter().all(|v| v.is_finite() && v.abs() <= 1.0));
}

#[test]
fn option_and_beta_losses_fall_on_a_fixed_batch() {
    let cfg = small_cfg();
    let dev = Dev::seed_from_u64(4);
    let mask = Mask {
        enabled: true,
        frac: 0.2,
    };
    let mut ol: OptionLearner<64> = OptionLearner::new(&dev, &cfg.train, mask);
    let mut rng = Pcg32::for_env(5, 0);
    let mut rows = Vec::new();
    for _ in 0..64 {
        let mut r = [0.0f32; dw::WIDTH];
        for v in r.iter_mut() {
            *v = rng.uniform();
        }
        r[dw::OPT] = (rng.draw() % 2) as f32;
        r[dw::PREV] = COMM as f32;
        r[dw::R] = 100.0 * rng.uniform();
        r[dw::DONE] = 0.0;
        r[dw::OPT2] = r[dw::OPT];
        r[dw::DISC] = 0.95;
        r[dw::TAUGHT] = 0.0;
        rows.extend_from_slice(&r);
    }
    let first = ol.update(&rows);
    assert!(first.finite);
    let mut last = first;
    for _ in 0..200 {
        last = ol.update(&rows);
    }
    assert!(last.q < 0.5 * first.q, "Q_Ω loss {} -> {}", first.q, last.q);
    // β·w with w ≤ 0 everywhere: minimising drives β up where ω is not the best, so the loss
    // (≤ 0) does not increase.
    assert!(
        last.beta <= first.beta + 1e-6,
        "β loss {} -> {}",
        first.beta,
        last.beta
    );
    let o: Vec<[f32; OBS_DIM]> = rows
        .chunks(dw::WIDTH)
        .map(|r| r[dw::O2..dw::O2 + OBS_DIM].try_into().unwrap())
        .collect();
    let (_, b) = ol.values(&o);
    assert!(b.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn every_algorithm_acts_and_updates() {
    let cfg = small_cfg();
    let dev = Dev::seed_from_u64(0);
    let mut da_buf = Replay::new(da::WIDTH, 100);
    let mut dw_buf = Replay::new(dw::WIDTH, 100);
    for r in fixed_da(50, 9).chunks(da::WIDTH) {
        da_buf.push(r);
    }
    for _ in 0..50 {
        let mut r = [0.5f32; dw::WIDTH];
        r[dw::OPT] = 1.0;
        r[dw::TAUGHT] = 0.0;
        dw_buf.push(&r);
    }
    for algo in [
        Algo::CtMaddpg,
        Algo::Maddpoc,
        Algo::MaddpocNm,
        Algo::Ddpoc,
        Algo::Oc,
    ] {
        let mut agent = build_agent(algo, &cfg, &dev).unwrap();
        let mut rng = Pcg32::for_env(0, 1);
        let obs = vec![[0.5; OBS_DIM]; 3];
        let (opts, u) = agent.act(&obs, &[COMM; 3], None, &mut rng);
        assert_eq!(opts.len(), 3);
        assert!(u.iter().flatten().all(|v| v.abs() <= 1.0), "{algo:?}");
        if algo == Algo::CtMaddpg {
            assert!(opts.iter().all(|o| *o == COMM));
        }
        let l = agent.update(&da_buf, &dw_buf, 16, &mut rng);
        assert!(!l.nonfinite, "{algo:?}");
        assert!(l.actor.is_finite(), "{algo:?}");
        assert_eq!(l.q_omega.is_finite(), algo.hierarchical(), "{algo:?}");
        let dir = tempfile::tempdir().unwrap();
        super::ddpg::save_all(dir.path(), agent.persist()).unwrap();
        let mut other = build_agent(algo, &cfg, &Dev::seed_from_u64(7)).unwrap();
        super::ddpg::load_all(dir.path(), other.persist()).unwrap();
        let (o2, u2) = other.act(&obs, &[COMM; 3], None, &mut rng);
        let (o1, u1) = agent.act(&obs, &[COMM; 3], None, &mut rng);
        assert_eq!((o1, u1), (o2, u2), "{algo:?} reload");
    }
}

/// Regression (pure-RL issue, defect 2): with a new random option every slot, warm-up chose
/// CHARGE half the time and 70 % of its episodes ended before slot 30, so D_A never saw most of
/// the tour. Holding COMM between random option draws lets warm-up episodes run the tour.
#[test]
fn warmup_episodes_cover_the_tour() {
    use crate::env::{cpu::CpuBackend, BatchSpec, StepBackend, StepInput, StepOutput};
    let cfg = Config::default_paper();
    let mask = super::maddpoc::mask_of(&cfg, true);
    let median_len = |hold: f64| {
        let n = 64;
        let spec = BatchSpec::uniform(&cfg, n, 1);
        let mut env = CpuBackend::new(spec.clone()).with_threads(1);
        env.reset();
        let mut obs = env.observe().unwrap();
        let mut input = StepInput::new(n);
        let mut out = StepOutput::new(n, false);
        let mut rng = Pcg32::for_env(2, 0);
        let mut len = vec![None; n];
        for slot in 0..2000u32 {
            for (i, o) in obs.iter().enumerate() {
                input.options[i] =
                    super::train::warmup_option(Algo::Maddpoc, o, &mask, hold, &mut rng);
                let u: [f32; ACT_DIM] = std::array::from_fn(|_| rng.symmetric());
                input.actions[i] = actions_from_unit(&spec.scenario, u);
            }
            env.step(&input, &mut out).unwrap();
            for i in out.finished() {
                len[i].get_or_insert(slot + 1);
            }
            obs.clone_from(&out.obs);
        }
        let mut l: Vec<u32> = len.into_iter().map(|l| l.unwrap_or(2000)).collect();
        l.sort();
        l[n / 2]
    };
    let every_slot = median_len(1.0);
    let held = median_len(20.0);
    // Each GN is linked for N_u = 30 slots: the held warm-up reaches well past the first ones.
    assert!(
        every_slot < 60,
        "a random option every slot: median {every_slot} slots"
    );
    assert!(held > 150, "held random options: median {held} slots");
}

/// Regression (pure-RL issue, defect 3): updates are `train.utd` per *environment* step, so N
/// environments get N times the updates of one.
#[test]
fn updates_follow_the_update_to_data_ratio() {
    for (envs, utd) in [(1usize, 1.0f64), (4, 0.5)] {
        let mut cfg = small_cfg();
        cfg.train.utd = utd;
        cfg.train.warmup = 0;
        let dir = tempfile::tempdir().unwrap();
        let st = train_new(&cfg, Algo::CtMaddpg, envs, 2, 1, dir.path());
        // Updates start once D_A holds a minibatch (32 rows, fewer than 40 slots of N envs).
        let want = utd * st.env_steps as f64;
        assert!(
            st.updates as f64 <= want && st.updates as f64 >= want - 40.0 * envs as f64 * utd,
            "{envs} envs, utd {utd}: {} updates for {} env steps",
            st.updates,
            st.env_steps
        );
    }
}

/// Regression (pure-RL issue, defect 5): ties went to CHARGE (the lowest index) and ε was
/// only drawn where β terminated, so once Q_Ω(CHARGE) ≥ Q_Ω(COMM) COMM was never tried again.
#[test]
fn exploring_option_choice_breaks_ties_at_random_and_takes_epsilon() {
    let mask = Mask {
        enabled: true,
        frac: 0.2,
    };
    let o = obs_with_energy(0.9);
    let mut rng = Pcg32::for_env(4, 0);
    let tie = [1.0, 1.0, 5.0];
    let picks: Vec<u32> = (0..400)
        .map(|_| select(&tie, &[1.0; 3], COMM, &o, &mask, false, 0.0, &mut rng))
        .collect();
    let comm = picks.iter().filter(|p| **p == COMM).count();
    assert!((150..250).contains(&comm), "COMM {comm} of 400 ties");
    assert!(picks.iter().all(|p| *p != TERM), "TERM stays masked");
    assert_eq!(
        select(&tie, &[1.0; 3], COMM, &o, &mask, true, 0.0, &mut rng),
        CHARGE,
        "greedy evaluation stays deterministic"
    );
    // ε-greedy even where β keeps the option.
    let q = [0.0, 9.0, 0.0];
    let other = (0..1000)
        .filter(|_| select(&q, &[0.0; 3], COMM, &o, &mask, false, 0.3, &mut rng) != COMM)
        .count();
    assert!((100..200).contains(&other), "{other} of 1000 ≈ 0.3 · ½");
}

#[test]
fn training_is_deterministic_and_resumable() {
    // With the aids on (teacher demonstrations, DAgger labels, periodic evaluations), which
    // must not disturb the run's random streams.
    let mut cfg = small_cfg();
    cfg.train.demo_episodes = 2;
    cfg.train.bc_weight = 10.0;
    cfg.train.dagger = true;
    cfg.train.eval_every = 10;
    // Only the final checkpoint of each run (a checkpoint every step is slow).
    cfg.train.checkpoint_secs = 1e9;
    let run = |dir: &std::path::Path, episodes: u64, resume: bool| {
        let args = TrainArgs {
            algo: Algo::Maddpoc,
            envs: 3,
            episodes,
            seed: 11,
            backend: "cpu".into(),
        };
        let start = if resume {
            Start::Resume {
                episodes: Some(episodes),
            }
        } else {
            Start::New { args, cfg: &cfg }
        };
        train(start, BackendKind::Cpu, dir, false).unwrap()
    };
    let [a, b, c] = tempdirs();
    let sa = run(a.path(), 30, false);
    run(b.path(), 30, false);
    let ma = run_file(a.path(), "metrics.csv");
    assert_eq!(ma, run_file(b.path(), "metrics.csv"));
    // The last batched step's finished episodes all count.
    assert!((31..=33).contains(&ma.lines().count()));
    let ea = run_file(a.path(), "eval.csv");
    assert_eq!(
        without_wall(&ea),
        without_wall(&run_file(b.path(), "eval.csv"))
    );
    assert_eq!(ea.lines().count(), 1 + 3);
    assert!(sa.updates > 0, "no updates ran");
    // Resume continues from the checkpoint to a larger episode count, through exactly the
    // states of a run that went on (metrics.csv and the evaluations bit for bit).
    let sr = run(a.path(), 40, true);
    assert!(sr.episodes_done >= 40);
    assert!(sr.updates > sa.updates);
    run(c.path(), 40, false);
    let mr = run_file(a.path(), "metrics.csv");
    assert!(mr.starts_with(&ma));
    assert_eq!(
        mr,
        run_file(c.path(), "metrics.csv"),
        "resumed != uninterrupted"
    );
    assert_eq!(
        without_wall(&run_file(a.path(), "eval.csv")),
        without_wall(&run_file(c.path(), "eval.csv"))
    );
    let ev = super::eval::eval(a.path(), 2, BackendKind::Cpu, false, 0).unwrap();
    assert_eq!(ev.result.episodes.len(), 2);
    assert!(!ev.result.trajectory.is_empty());
}

/// A run with the twin critic is deterministic, differs from the single-critic run, and resumes
/// bit for bit (the second critic, its target and its Adam state are in the checkpoint).
#[test]
fn twin_critic_run_is_deterministic_and_resumable() {
    let mut cfg = small_cfg();
    cfg.train.checkpoint_secs = 1e9;
    let single = cfg.clone();
    cfg.train.twin_critic = true;
    let [a, b, s] = tempdirs();
    train_new(&cfg, Algo::CtMaddpg, 3, 24, 5, a.path());
    train_new(&single, Algo::CtMaddpg, 3, 24, 5, s.path());
    assert_ne!(
        run_file(a.path(), "metrics.csv"),
        run_file(s.path(), "metrics.csv"),
        "the twin changes the run"
    );
    train_new(&cfg, Algo::CtMaddpg, 3, 14, 5, b.path());
    assert!(b.path().join("checkpoint/critic2.safetensors").exists());
    let start = Start::Resume { episodes: Some(24) };
    train(start, BackendKind::Cpu, b.path(), false).unwrap();
    assert_eq!(
        run_file(a.path(), "metrics.csv"),
        run_file(b.path(), "metrics.csv"),
        "resumed != uninterrupted"
    );
}

/// A run with `train.critic_layer_norm` is another run than one without, and the same seed gives
/// the same run again.
#[test]
fn critic_layer_norm_run_differs_and_repeats() {
    let mut cfg = small_cfg();
    cfg.train.checkpoint_secs = 1e9;
    let plain = cfg.clone();
    cfg.train.critic_layer_norm = true;
    let [a, b, p] = tempdirs();
    train_new(&cfg, Algo::CtMaddpg, 3, 16, 5, a.path());
    train_new(&cfg, Algo::CtMaddpg, 3, 16, 5, b.path());
    train_new(&plain, Algo::CtMaddpg, 3, 16, 5, p.path());
    assert_eq!(
        run_file(a.path(), "metrics.csv"),
        run_file(b.path(), "metrics.csv"),
        "same seed, same run"
    );
    assert_ne!(
        run_file(a.path(), "metrics.csv"),
        run_file(p.path(), "metrics.csv"),
        "LayerNorm changes the run"
    );
}

/// `train --from` continues another run's checkpoint into a new folder: with no key changed it
/// is the uninterrupted run bit for bit; with a price changed it keeps the parent's rows and
/// counters and diverges after them; a key that changes a network is refused, writing nothing.
#[test]
fn fork_continues_the_parent_and_changes_only_forkable_keys() {
    let mut cfg = small_cfg();
    cfg.train.checkpoint_secs = 1e9;
    let args = |episodes| TrainArgs {
        algo: Algo::Maddpoc,
        envs: 3,
        episodes,
        seed: 5,
        backend: "cpu".into(),
    };
    let new = |dir: &std::path::Path, episodes| {
        let start = Start::New {
            args: args(episodes),
            cfg: &cfg,
        };
        train(start, BackendKind::Cpu, dir, false).unwrap()
    };
    let fork = |from: &std::path::Path, dir: &std::path::Path, sets: &[String]| {
        let start = Start::Fork {
            from,
            episodes: Some(20),
            sets,
        };
        train(start, BackendKind::Cpu, dir, false)
    };
    let [parent, whole, root] = tempdirs();
    let sp = new(parent.path(), 12);
    new(whole.path(), 20);
    let (same, priced, refused) = (
        root.path().join("same"),
        root.path().join("priced"),
        root.path().join("refused"),
    );
    let st = fork(parent.path(), &same, &["train.checkpoint_secs=1e9".into()]).unwrap();
    assert_eq!(
        run_file(&same, "metrics.csv"),
        run_file(whole.path(), "metrics.csv"),
        "an unchanged fork is the whole run"
    );
    assert_eq!(
        st.forked_from,
        Some((parent.path().display().to_string(), sp.episodes_done))
    );
    fork(
        parent.path(),
        &priced,
        &["train.comm_energy_price=[5.0, 5.0]".into()],
    )
    .unwrap();
    let (mp, mw) = (
        run_file(&priced, "metrics.csv"),
        run_file(whole.path(), "metrics.csv"),
    );
    assert!(
        mp.starts_with(&run_file(parent.path(), "metrics.csv")),
        "the parent's rows are kept"
    );
    assert_ne!(mp, mw, "the new price changes the run after the fork");
    let saved = run_file(&priced, "config.toml");
    assert!(saved.contains("comm_energy_price = [5.0, 5.0]"), "{saved}");
    let e = fork(parent.path(), &refused, &["train.hidden=128".into()]).unwrap_err();
    assert!(e.to_string().contains("train.hidden"), "{e}");
    assert!(!refused.exists(), "a refused fork writes nothing");
}

/// A run with `train.stages` is its chain of `train --from` forks bit for bit (metrics.csv, and
/// eval.csv but for the wall clock), in one folder; killed between two stages and resumed, it is
/// the same run again.
#[test]
fn staged_run_is_its_chain_of_forks() {
    let mut cfg = small_cfg();
    cfg.train.checkpoint_secs = 1e9;
    cfg.train.eval_every = 4;
    let (price, eps) = ("train.comm_energy_price=[5.0, 5.0]", "train.option_eps=0.5");
    let staged = Config::load_text(
        Some(("test", &cfg.to_toml())),
        &[format!(r#"train.stages=["8 {price}", "14 {eps}"]"#)],
    )
    .unwrap();
    let fork = |from: &std::path::Path, dir: &std::path::Path, set: &str, episodes| {
        let sets = [set.to_string()];
        let start = Start::Fork {
            from,
            episodes: Some(episodes),
            sets: &sets,
        };
        train(start, BackendKind::Cpu, dir, false).unwrap()
    };
    let root = tempfile::tempdir().unwrap();
    let dir = |name: &str| root.path().join(name);
    train_new(&cfg, Algo::Maddpoc, 3, 8, 5, &dir("c1"));
    fork(&dir("c1"), &dir("c2"), price, 14);
    fork(&dir("c2"), &dir("c3"), eps, 20);
    let st = train_new(&staged, Algo::Maddpoc, 3, 20, 5, &dir("staged"));
    train_new(&cfg, Algo::Maddpoc, 3, 20, 5, &dir("plain"));
    let read = |d: &str, f: &str| run_file(&dir(d), f);
    assert_eq!(read("staged", "metrics.csv"), read("c3", "metrics.csv"));
    assert_eq!(
        without_wall(&read("staged", "eval.csv")),
        without_wall(&read("c3", "eval.csv"))
    );
    assert_ne!(
        read("staged", "metrics.csv"),
        read("plain", "metrics.csv"),
        "the stages change the run"
    );
    assert_eq!(st.stages_done, 2);
    let saved = read("staged", "config.toml");
    assert!(saved.contains("comm_energy_price = [5.0, 5.0]"), "{saved}");
    assert!(saved.contains("option_eps = 0.5"), "{saved}");
    // Stopped at 11 episodes (inside the second stage), resumed to 20.
    train_new(&staged, Algo::Maddpoc, 3, 11, 5, &dir("resumed"));
    let start = Start::Resume { episodes: Some(20) };
    let sr = train(start, BackendKind::Cpu, &dir("resumed"), false).unwrap();
    assert_eq!(sr.stages_done, 2);
    assert_eq!(read("resumed", "metrics.csv"), read("c3", "metrics.csv"));
}

/// Regression (a killed sweep's job resumed with another `metrics.csv`, now and then): a resumed
/// run built its episode runner before restoring the envs' state, so an env checkpointed in the
/// middle of an option or of its return home went on from a fresh env's option and flag. Stages
/// that change nothing enter mid-episode through the same resume, so they must change nothing.
#[test]
fn stages_that_change_nothing_change_nothing() {
    let mut cfg = small_cfg();
    cfg.train.checkpoint_secs = 1e9;
    cfg.train.option_eps = 0.1;
    // Acting from the first episodes on, so that the envs' options and flags matter.
    cfg.train.warmup = 40;
    let noop = Config::load_text(
        Some(("test", &cfg.to_toml())),
        &[r#"train.stages=["4 train.option_eps=0.1", "6 train.option_eps=0.1", "8 train.option_eps=0.1", "10 train.option_eps=0.1", "12 train.option_eps=0.1"]"#.into()],
    )
    .unwrap();
    let [a, b] = tempdirs();
    train_new(&cfg, Algo::Maddpoc, 3, 14, 7, a.path());
    let st = train_new(&noop, Algo::Maddpoc, 3, 14, 7, b.path());
    assert_eq!(st.stages_done, 5);
    assert_eq!(
        run_file(a.path(), "metrics.csv"),
        run_file(b.path(), "metrics.csv")
    );
}

#[test]
fn demonstrations_are_protected_and_flagged() {
    let cfg = small_cfg();
    let mut a = Replay::new(da::WIDTH, 5000);
    let mut w = Replay::new(dw::WIDTH, 5000);
    let eps = super::aids::collect_demos(&cfg, 2, 0, &mut a, &mut w).unwrap();
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[0].crashed, 0);
    assert!(
        eps[0].throughput > 4263.0,
        "noise-free demo {}",
        eps[0].throughput
    );
    assert!(a.len() > 300 && w.len() > 300);
    assert!((0..a.len()).all(|i| a.row(i)[da::TAUGHT] == 1.0));
    // One TERM SMDP transition per episode, terminal, with the summed return reward.
    let terms: Vec<&[f32]> = (0..w.len())
        .map(|i| w.row(i))
        .filter(|r| r[dw::OPT] == TERM as f32)
        .collect();
    assert_eq!(terms.len(), 2);
    assert!(terms.iter().all(|r| r[dw::DONE] == 1.0));
    let _ = batch::<OBS_DIM>(&Dev::default(), &[0.0; OBS_DIM]);
}

/// With `train.dagger` every online row carries the teacher's label; without it only the
/// demonstrations do. Labels are unit actions and allowed options.
#[test]
fn dagger_labels_every_visited_state_with_the_teacher() {
    for dagger in [true, false] {
        let mut cfg = small_cfg();
        cfg.train.dagger = dagger;
        cfg.train.demo_episodes = 2;
        cfg.train.bc_weight = 10.0;
        cfg.train.demo_margin = 1.0;
        let dir = tempfile::tempdir().unwrap();
        train_new(&cfg, Algo::Maddpoc, 2, 6, 3, dir.path());
        let ck = super::train::checkpoint_dir(dir.path());
        let a = Replay::from_bytes(&std::fs::read(ck.join("replay_a.bin")).unwrap()).unwrap();
        let w = Replay::from_bytes(&std::fs::read(ck.join("replay_w.bin")).unwrap()).unwrap();
        let taught_a = (0..a.len())
            .filter(|&i| a.row(i)[da::TAUGHT] == 1.0)
            .count();
        let taught_w = (0..w.len())
            .filter(|&i| w.row(i)[dw::TAUGHT] == 1.0)
            .count();
        assert!(a.keep > 0 && w.keep > 0, "demonstrations are protected");
        if dagger {
            assert_eq!(
                (taught_a, taught_w),
                (a.len(), w.len()),
                "dagger labels all rows"
            );
        } else {
            assert_eq!(
                (taught_a, taught_w),
                (a.keep, w.keep),
                "only demonstrations"
            );
        }
        for i in 0..a.len() {
            let r = a.row(i);
            if r[da::TAUGHT] == 1.0 {
                assert!(r[da::LABEL..da::LABEL + ACT_DIM]
                    .iter()
                    .all(|u| u.abs() <= 1.0));
            }
        }
        for i in 0..w.len() {
            let r = w.row(i);
            if r[dw::TAUGHT] == 1.0 {
                assert!([0.0, 1.0, 2.0].contains(&r[dw::LABEL]));
            }
        }
    }
}

/// `train.eval_every`: one eval.csv row per evaluation (plus one after pretraining), and
/// `DIR/best` holds the best crash-free policy, which `airis eval` reproduces exactly.
#[test]
fn periodic_evaluation_keeps_the_best_policy() {
    let mut cfg = small_cfg();
    cfg.train.demo_episodes = 2;
    cfg.train.bc_weight = 10.0;
    cfg.train.pretrain_updates = 50;
    cfg.train.eval_every = 2;
    cfg.train.dagger = true;
    let dir = tempfile::tempdir().unwrap();
    let t0 = std::time::Instant::now();
    let st = train_new(&cfg, Algo::Maddpoc, 2, 6, 5, dir.path());
    // Regression: saving `best/` after the pretraining evaluation made the run count its
    // pretraining time twice.
    assert!(
        st.wall_s <= t0.elapsed().as_secs_f64(),
        "wall {} s",
        st.wall_s
    );
    let text = run_file(dir.path(), "eval.csv");
    let rows: Vec<Vec<&str>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 1 + 3, "{text}");
    assert_eq!(rows[0][0], "0");
    let walls: Vec<f64> = rows.iter().map(|r| r[9].parse().unwrap()).collect();
    assert!(walls.windows(2).all(|w| w[0] <= w[1]), "{walls:?}");
    let best = rows
        .iter()
        .filter(|r| r[6] == "0")
        .map(|r| r[3].parse::<f32>().unwrap())
        .fold(None, |b: Option<f32>, v| Some(b.map_or(v, |b| b.max(v))));
    assert_eq!(st.best_throughput, best);
    if let Some(b) = best {
        let ev =
            super::eval::eval(&dir.path().join("best"), 1, BackendKind::Cpu, false, 0).unwrap();
        assert_eq!(ev.result.episodes[0].throughput, b);
        assert_eq!(ev.result.episodes[0].crashed, 0);
    }
}

/// Regression (an actor stuck at heading ±π against the west border, where tanh had saturated
/// and a squared error on u = tanh z had no gradient left): the behaviour-cloning gradient in z
/// is tanh z − t, saturated or not, and a heading label is taken on the output's side of ±1.
#[test]
fn behaviour_cloning_gradient_survives_saturation() {
    let dev = Dev::default();
    // Row 0: saturated speed (z = 20, u = 1) with label −0.3; heading u ≈ −0.96 with label 0.96
    // (the same direction within 0.25 rad: its copy −1.04 clips to −1).
    let z0 = [20.0f32, -2.0, 0.0];
    let z: super::nets::Batch<3> = dev.tensor_from_vec(z0.to_vec(), (1, Const::<3>));
    let loss = super::aids::bc_loss::<3>(
        &dev,
        z.clone(),
        &[-0.3, 0.96, 0.0],
        &[1.0],
        [false, true, false],
    );
    let g = loss.backward().get(&z).as_vec();
    assert!(
        (g[0] - (1.0 + 0.3)).abs() < 1e-4,
        "saturated speed gradient {}",
        g[0]
    );
    let u1 = (-2.0f32).tanh();
    assert!(
        (g[1] - (u1 + 1.0)).abs() < 1e-4,
        "heading pulled toward −1, got {}",
        g[1]
    );
    assert!(
        g[2].abs() < 1e-6,
        "z = 0 at label 0 is the minimum: {}",
        g[2]
    );
    // Rows without a label contribute nothing.
    let loss = super::aids::bc_loss::<3>(
        &dev,
        z.clone(),
        &[-0.3, 0.96, 0.0],
        &[0.0],
        [false, true, false],
    );
    assert!(loss.backward().get(&z).as_vec().iter().all(|v| *v == 0.0));
}

/// The learners' views (the `xy` head with the `offset` features, and the `gn_frame` head with the
/// `gn_offset` features of configs/pure.toml) reach every replay row and the evaluation: the two
/// height entries of o and o' hold the AUAV's offset from the MUAV (in the world's or the GN's
/// frame), and `airis eval` of `best/` flies exactly what the periodic evaluation measured.
#[test]
fn learner_views_reach_replay_and_evaluation() {
    for (head, features) in [("xy", "offset"), ("gn_frame", "gn_offset")] {
        learner_view_reaches_replay_and_evaluation(head, features);
    }
}

fn learner_view_reaches_replay_and_evaluation(head: &str, features: &str) {
    let mut cfg = small_cfg();
    cfg.train.action_head = head.into();
    cfg.train.features = features.into();
    cfg.train.eval_every = 2;
    let view = super::features::Features::of(&cfg.train);
    let dir = tempfile::tempdir().unwrap();
    let st = train_new(&cfg, Algo::Maddpoc, 3, 8, 4, dir.path());
    let ck = dir.path().join("checkpoint");
    let a = Replay::from_bytes(&std::fs::read(ck.join("replay_a.bin")).unwrap()).unwrap();
    assert!(a.len() > 50, "{}", a.len());
    let mut apart = 0;
    for i in 0..a.len() {
        let r = a.row(i);
        for o in [&r[da::O..da::O + OBS_DIM], &r[da::O2..da::O2 + OBS_DIM]] {
            // The environment's observation (constant heights), seen through the features.
            let mut want: [f32; OBS_DIM] = o.try_into().unwrap();
            (want[2], want[5]) = (1.0, 0.98);
            let info = super::features::EnvInfo {
                tour: &[[0.0, 0.0]],
                e_max: [35000.0, 15000.0],
                slot: 0,
                n_u: 30,
            };
            view.apply(&mut want, &info);
            assert!(
                (o[2] - want[2]).abs() < 1e-5 && (o[5] - want[5]).abs() < 1e-5,
                "{head}/{features}: {o:?} vs {want:?}"
            );
            apart += (o[2] != 0.0 || o[5] != 0.0) as usize;
        }
    }
    assert!(apart > 0, "the UAVs never separated");
    let text = run_file(dir.path(), "eval.csv");
    let measured: Vec<(f32, bool)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (c[3].parse().unwrap(), c[6] == "1")
        })
        .collect();
    let ev = super::eval::eval(&ck, 1, BackendKind::Cpu, false, 0).unwrap();
    // The run ends on an evaluation (8 episodes, one every 2), so the final policy is the last
    // one evaluated. Several of the four environments can end their episodes in the final slot,
    // so the run may stop past 8 (at 9 on an AVX-512 machine, whose learner rounds differently);
    // the evaluation due at 8 then runs after that slot, on the final policy.
    assert!((8..12).contains(&st.episodes_done), "{}", st.episodes_done);
    let last_row = text.lines().last().unwrap();
    assert_eq!(
        last_row.split(',').next().unwrap(),
        st.episodes_done.to_string(),
        "the last evaluation is not at the run's end: {last_row}"
    );
    let (thr, crashed) = *measured.last().unwrap();
    assert_eq!(ev.result.episodes[0].throughput, thr);
    assert_eq!(ev.result.episodes[0].crashed != 0, crashed);
    if let Some(b) = st.best_throughput {
        let ev =
            super::eval::eval(&dir.path().join("best"), 1, BackendKind::Cpu, false, 0).unwrap();
        assert_eq!(ev.result.episodes[0].throughput, b);
    }
}

/// Counts the reads of a backend's state (each a full download on the GPU backend).
struct CountingBackend {
    inner: crate::env::cpu::CpuBackend,
    reads: usize,
}

impl crate::env::StepBackend for CountingBackend {
    fn spec(&self) -> &crate::env::BatchSpec {
        self.inner.spec()
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
    fn observe(&mut self) -> anyhow::Result<Vec<[f32; OBS_DIM]>> {
        self.reads += 1;
        self.inner.observe()
    }
    fn step(
        &mut self,
        input: &crate::env::StepInput,
        out: &mut crate::env::StepOutput,
    ) -> anyhow::Result<()> {
        self.inner.step(input, out)
    }
    fn state(&mut self) -> anyhow::Result<crate::env::BatchState> {
        self.reads += 1;
        self.inner.state()
    }
    fn restore(&mut self, state: &crate::env::BatchState) -> anyhow::Result<()> {
        self.inner.restore(state)
    }
    fn set_scenario(
        &mut self,
        i: usize,
        params: crate::env::EnvParams,
        layout: &crate::scenario::Layout,
    ) -> anyhow::Result<()> {
        self.inner.set_scenario(i, params, layout)
    }
    fn reset_env(&mut self, i: usize) -> anyhow::Result<[f32; OBS_DIM]> {
        self.inner.reset_env(i)
    }
    fn state_view(
        &mut self,
    ) -> anyhow::Result<(
        &crate::env::BatchSpec,
        std::borrow::Cow<'_, crate::env::BatchState>,
    )> {
        self.reads += 1;
        self.inner.state_view()
    }
    fn name(&self) -> String {
        "counting cpu".into()
    }
}

/// Regression (#10): the learners decided on `env.state()` every slot (a full download on the
/// GPU). Now they decide on the step outputs alone: a whole evaluation reads the state twice
/// (observations and flags at the start), however many slots it runs, and flies the same
/// episodes as on the plain backend.
#[test]
fn learners_read_the_state_only_at_the_start() {
    let cfg = small_cfg();
    let dev = Dev::seed_from_u64(3);
    for algo in [Algo::Maddpoc, Algo::CtMaddpg] {
        let cfg = super::train::effective_config(algo, &cfg);
        let mut agent = build_agent(algo, &cfg, &dev).unwrap();
        let spec3 = crate::env::BatchSpec::uniform(&cfg, 3, 7);
        let mut env = CountingBackend {
            inner: crate::env::cpu::CpuBackend::new(spec3.clone()),
            reads: 0,
        };
        let res = super::eval::rollout_on(agent.as_mut(), &cfg, &mut env, false, 7).unwrap();
        assert!(res.trajectory.len() > 1, "{algo:?}");
        assert_eq!(env.reads, 2, "{algo:?}");
        let (plain, _) = super::eval::rollout(
            agent.as_mut(),
            &cfg,
            spec3.clone(),
            BackendKind::Cpu,
            false,
            7,
        )
        .unwrap();
        assert_eq!(plain.episodes, res.episodes, "{algo:?}");
        assert_eq!(plain.trajectory, res.trajectory, "{algo:?}");
    }
}

/// Every output and parameter gradient of `w · net(x)` as host vectors, for comparing two forward
/// passes of the same parameters.
fn outputs_and_grads<M: TensorCollection<f32, Dev>, const O: usize>(
    m: &M,
    out: Tensor<(usize, Const<O>), f32, Dev, OwnedTape<f32, Dev>>,
    w: &Tensor<(usize, Const<O>), f32, Dev>,
) -> Vec<Vec<f32>> {
    use super::nets::host;
    struct Collect<'a>(&'a Gradients<f32, Dev>, Vec<Vec<f32>>);
    impl TensorVisitor<f32, Dev> for Collect<'_> {
        type Viewer = ViewTensorRef;
        type Err = <Dev as HasErr>::Err;
        type E2 = f32;
        type D2 = Dev;
        fn visit<S: Shape>(
            &mut self,
            _: TensorOptions<S, f32, Dev>,
            p: &Tensor<S, f32, Dev>,
        ) -> Result<Option<Tensor<S, f32, Dev>>, Self::Err> {
            self.1.push(host(&self.0.get(p)));
            Ok(None)
        }
    }
    let mut v = vec![host(&out)];
    let grads = (out * w.clone()).sum().backward();
    let mut c = Collect(&grads, Vec::new());
    let _ = M::iter_tensors(&mut RecursiveWalker { m, f: &mut c });
    v.extend(c.1);
    v
}

/// `fused` agrees with `plain` tensor by tensor to `rel` of each tensor's largest magnitude.
fn assert_close(fused: &[Vec<f32>], plain: &[Vec<f32>], rel: f32) {
    assert_eq!(fused.len(), plain.len());
    for (k, (f, p)) in fused.iter().zip(plain).enumerate() {
        assert_eq!(f.len(), p.len(), "tensor {k}: length");
        let scale = p.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        let worst = f
            .iter()
            .zip(p)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(
            worst <= rel * scale,
            "tensor {k}: off by {worst} (scale {scale})"
        );
    }
}

/// The learners' taped layers (one fused op per layer: gemm 0.19's products, bias and ReLU)
/// against dfdx's own module graph: the output and every parameter gradient agree to rounding
/// (the products' sums may round differently). Untaped, what acting and evaluation run, the
/// layers are dfdx's bit for bit, so every committed policy flies as it did. Inputs include
/// exact zeros so that ReLU's boundary is crossed.
#[test]
fn fused_dense_layers_match_dfdx() {
    use super::dense::Run;
    use super::nets::{ActorNet, CriticNet};
    let dev = Dev::seed_from_u64(11);
    let n = 37;
    let mut x: Tensor<(usize, Const<OBS_DIM>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    x.copy_from(
        &super::nets::host(&x)
            .iter()
            .enumerate()
            .map(|(i, v)| if i % 7 == 0 { 0.0 } else { *v })
            .collect::<Vec<_>>(),
    );
    // An actor (MLP + tanh) and the bare MLP under it.
    let actor = dev.build_module::<(super::nets::Mlp<OBS_DIM, 64, 3>, Tanh), f32>();
    let _: &ActorNet<3, 64> = &actor;
    let w3: Tensor<(usize, Const<3>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let fused = outputs_and_grads(
        &actor,
        actor.run(x.clone().traced(actor.alloc_grads())),
        &w3,
    );
    let plain = outputs_and_grads(
        &actor,
        actor.forward(x.clone().traced(actor.alloc_grads())),
        &w3,
    );
    assert_eq!(fused.len(), 7, "output and six parameter gradients");
    assert_close(&fused, &plain, 1e-5);
    // Untaped forward of the bare MLP: dfdx's, bit for bit.
    let a = super::nets::host(&actor.0.run(x.clone()));
    let b = super::nets::host(&actor.0.forward(x.clone()));
    assert_eq!(
        a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    // The critic with its split first layer, gradients to the parameters.
    let critic = CriticNet::<64>::new(&dev);
    let (fused, plain) = critic_fused_and_dfdx(&dev, &critic, &x, false);
    assert_eq!(fused.len(), 1 + 8, "output and eight parameter gradients");
    assert_close(&fused, &plain, 1e-5);
}

/// The fused LayerNorm + ReLU of the normalised critic against dfdx's own `normalize` and `relu`
/// in the same graph: output and every parameter gradient agree to rounding (the fused pass sums
/// in another order, so not bit for bit).
#[test]
fn fused_norm_relu_matches_dfdx_normalize() {
    use super::nets::CriticNet;
    let dev = Dev::seed_from_u64(12);
    let n = 29; // three blocks of the fused pass's eight rows and a partial one
    let x: Tensor<(usize, Const<OBS_DIM>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let critic = CriticNet::<64>::new(&dev);
    let (fused, plain) = critic_fused_and_dfdx(&dev, &critic, &x, true);
    assert_eq!(fused.len(), 1 + 8, "output and eight parameter gradients");
    assert_close(&fused, &plain, 1e-4);
}

/// The actor step's critic (`Train::Actions`: frozen weights, gradients to the actions only)
/// against dfdx's module graph: the gradients of both actions agree to rounding, plain and with
/// LayerNorm.
#[test]
fn critic_gradient_to_the_actions_matches_dfdx() {
    use super::nets::{host, CriticNet};
    let dev = Dev::seed_from_u64(13);
    let n = 41;
    let x: Tensor<(usize, Const<OBS_DIM>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let a_m: Tensor<(usize, Const<3>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let a_a: Tensor<(usize, Const<2>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let w1: Tensor<(usize, Const<1>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let critic = CriticNet::<64>::new(&dev);
    for layer_norm in [false, true] {
        let q = critic.q(
            x.clone().retaped(),
            a_m.clone().leaky_traced(),
            a_a.clone().leaky_traced(),
            layer_norm,
            Train::Actions,
        );
        let g = (q * w1.clone()).sum().backward();
        let fused = vec![host(&g.get(&a_m)), host(&g.get(&a_a))];
        let (tm, ta) = (a_m.clone().leaky_traced(), a_a.clone().leaky_traced());
        let z = critic
            .lo
            .forward(x.clone().retaped::<OwnedTape<f32, Dev>>())
            + critic.lm.forward(tm)
            + critic.la.forward(ta);
        let q = if layer_norm {
            let h = z.normalize::<Axis<1>>(1e-5).relu();
            let h = critic.tail.1.forward(h).normalize::<Axis<1>>(1e-5).relu();
            critic.tail.3.forward(h)
        } else {
            critic.tail.forward(z)
        };
        let g = (q * w1.clone()).sum().backward();
        let plain = vec![host(&g.get(&a_m)), host(&g.get(&a_a))];
        assert_close(&fused, &plain, 1e-4);
    }
}

/// The critic's output and parameter gradients on random actions, through the fused pass and
/// through dfdx's own module graph (with dfdx's `normalize` and `relu` where `layer_norm`).
/// The untaped forward must agree with the taped one's output to rounding.
fn critic_fused_and_dfdx(
    dev: &Dev,
    critic: &super::nets::CriticNet<64>,
    x: &Tensor<(usize, Const<OBS_DIM>), f32, Dev>,
    layer_norm: bool,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let n = x.shape().0;
    let a_m: Tensor<(usize, Const<3>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let a_a: Tensor<(usize, Const<2>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let w1: Tensor<(usize, Const<1>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let fused = outputs_and_grads(
        critic,
        critic.q(
            x.clone().traced(critic.alloc_grads()),
            a_m.clone().retaped(),
            a_a.clone().retaped(),
            layer_norm,
            Train::Weights,
        ),
        &w1,
    );
    let untaped = critic.q(
        x.clone(),
        a_m.clone(),
        a_a.clone(),
        layer_norm,
        Train::Weights,
    );
    assert_close(&[super::nets::host(&untaped)], &fused[..1], 1e-5);
    let dfdx_q = |o: Tensor<(usize, Const<OBS_DIM>), f32, Dev, OwnedTape<f32, Dev>>| {
        let z = critic.lo.forward(o)
            + critic
                .lm
                .forward(a_m.clone().retaped::<OwnedTape<f32, Dev>>())
            + critic
                .la
                .forward(a_a.clone().retaped::<OwnedTape<f32, Dev>>());
        if !layer_norm {
            return critic.tail.forward(z);
        }
        let h = z.normalize::<Axis<1>>(1e-5).relu();
        let h = critic.tail.1.forward(h).normalize::<Axis<1>>(1e-5).relu();
        critic.tail.3.forward(h)
    };
    let plain = outputs_and_grads(critic, dfdx_q(x.clone().traced(critic.alloc_grads())), &w1);
    (fused, plain)
}

/// The LayerNorm + ReLU pass on a batch large enough to be shared out over the pool gives, row by
/// row, the bits of the same rows in small batches (which run on the calling thread): output and
/// input gradient.
#[test]
fn threaded_norm_relu_matches_small_batches() {
    use super::dense::norm_relu;
    use super::nets::host;
    const H: usize = 64;
    let dev = Dev::seed_from_u64(5);
    let rows = 1032; // above the threading threshold at width 64, and not a multiple of 8
    let z: Tensor<(usize, Const<H>), f32, Dev> = dev.sample_normal_like(&(rows, Const));
    let w: Tensor<(usize, Const<H>), f32, Dev> = dev.sample_normal_like(&(rows, Const));
    let (zv, wv) = (host(&z), host(&w));
    let run = |zs: &[f32], ws: &[f32]| -> (Vec<f32>, Vec<f32>) {
        let z = batch::<H>(&dev, zs);
        let (y, _) = norm_relu((z.leaky_trace(), None), true);
        let out = host(&y);
        let g = (y * batch::<H>(&dev, ws)).sum().backward();
        (out, host(&g.get(&z)))
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let (big_y, big_g) = pool.install(|| run(&zv, &wv));
    let (mut y, mut g) = (Vec::new(), Vec::new());
    for lo in (0..rows).step_by(40) {
        let hi = (lo + 40).min(rows);
        let (a, b) = run(&zv[lo * H..hi * H], &wv[lo * H..hi * H]);
        y.extend(a);
        g.extend(b);
    }
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&big_y), bits(&y), "outputs");
    assert_eq!(bits(&big_g), bits(&g), "input gradients");
}

/// A critic step's forward and backward at a batch where every pass is threaded gives the same
/// bits on one thread and on two (LayerNorm on and off): a run's results do not depend on the
/// thread count.
#[test]
fn critic_pass_is_the_same_on_any_thread_count() {
    use super::nets::CriticNet;
    let dev = Dev::seed_from_u64(8);
    let n = 1024;
    let critic = CriticNet::<128>::new(&dev);
    let x: Tensor<(usize, Const<OBS_DIM>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let a_m: Tensor<(usize, Const<3>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let a_a: Tensor<(usize, Const<2>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    let w: Tensor<(usize, Const<1>), f32, Dev> = dev.sample_normal_like(&(n, Const));
    for ln in [false, true] {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let q = critic.q(
                    x.clone().traced(critic.alloc_grads()),
                    a_m.retaped(),
                    a_a.retaped(),
                    ln,
                    Train::Weights,
                );
                outputs_and_grads(&critic, q, &w)
            })
        };
        let (one, two) = (run(1), run(2));
        for (k, (a, b)) in one.iter().zip(&two).enumerate() {
            let d = a
                .iter()
                .zip(b)
                .filter(|(x, y)| x.to_bits() != y.to_bits())
                .count();
            assert_eq!(d, 0, "layer norm {ln}, tensor {k}: {d} values differ");
        }
    }
}
