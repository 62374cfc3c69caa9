//! Learner throughput: seconds per full update (critic, actors, option heads, soft updates) of
//! any algorithm at a given batch and width, on replays of random rows, in a thread pool of a
//! given size (dfdx's matmuls run on rayon). `airis bench-learn` prints it; the PyTorch peer in
//! bench/peers/learn_torch.py times the same CT-MADDPG update for `bench/peers/learn_side_by_side.py`.

use super::busy_pool::with_busy_pool;
use super::nets::Dev;
use super::replay::{da, dw, Replay};
use super::{build_agent, Algo};
use crate::config::Config;
use crate::rng::Pcg32;
use anyhow::{Context, Result};
use std::time::Instant;

#[derive(Clone, Debug, serde::Serialize)]
pub struct UpdateBench {
    pub algo: String,
    pub hidden: usize,
    /// `train.twin_critic`: a second critic (clipped double Q).
    pub twin: bool,
    /// `train.critic_layer_norm`: LayerNorm in the critics.
    pub layer_norm: bool,
    /// The `--set KEY=VALUE` overrides the learner was built with, besides the width.
    pub sets: Vec<String>,
    pub batch: usize,
    pub threads: usize,
    pub updates: usize,
    /// Median over `repeats` timed blocks of `updates` updates.
    pub ms_per_update: f64,
    pub repeats: usize,
    /// Matmul FLOPs of one update ([`ct_maddpg_flops`]); CT-MADDPG with one critic only.
    pub matmul_flops: Option<f64>,
    pub gflops: Option<f64>,
    /// gemm 0.19's kernels for the products ([`super::linear::product_kernels`]).
    pub kernels: &'static str,
}

/// Matmul FLOPs (2 per multiply-add) of one CT-MADDPG update at batch `b`, width `h`, as dfdx
/// runs it. Critic step: target actors and target critic forward, critic forward, critic
/// backward (weight gradients everywhere, input gradients below the first layer). Actor step:
/// both actors and the critic forward, the critic backward to the actions only (its weights
/// are not on the actors' tape), both actors backward. Bias adds, activations and Adam are not
/// counted. The PyTorch peer runs the same products (critic weights frozen in the actor step).
pub fn ct_maddpg_flops(b: usize, h: usize) -> f64 {
    let (o, m, a) = (crate::env::OBS_DIM, 3, 2);
    let actor = |out: usize| (o * h + h * h + h * out) as f64;
    let critic = ((o + m + a) * h + h * h + h) as f64;
    // Weight gradients of every layer plus input gradients of every layer but the first.
    let backward = |macs: f64, first_layer: f64| 2.0 * macs - first_layer;
    let first_actor = (o * h) as f64;
    let critic_step =
        actor(m) + actor(a) + 2.0 * critic + backward(critic, ((o + m + a) * h) as f64);
    let critic_to_actions = critic - (o * h) as f64;
    let actor_step = actor(m)
        + actor(a)
        + critic
        + critic_to_actions
        + backward(actor(m), first_actor)
        + backward(actor(a), first_actor);
    2.0 * b as f64 * (critic_step + actor_step)
}

/// A replay of `rows` random rows of `width` (column `opt_col`, if any, an option in 0..3);
/// shared with the criterion bench (benches/learn.rs).
pub fn filled(width: usize, rows: usize, opt_col: Option<usize>, seed: u64) -> Replay {
    let mut r = Replay::new(width, rows);
    let mut rng = Pcg32::for_env(seed, 0);
    for _ in 0..rows {
        let mut row: Vec<f32> = (0..width).map(|_| rng.symmetric()).collect();
        if let Some(c) = opt_col {
            row[c] = (rng.draw() % 3) as f32;
        }
        r.push(&row);
    }
    r
}

/// The learner to time: an algorithm at a width, with config overrides (`KEY=VALUE`, as
/// `--set` takes them: `train.twin_critic=true`, `train.critic_layer_norm=true`, …).
#[derive(Clone, Debug)]
pub struct Learner {
    pub algo: Algo,
    pub hidden: usize,
    pub sets: Vec<String>,
}

/// Times `updates` updates `repeats` times (after 3 warm-up updates) with `threads` rayon threads.
pub fn run(
    l: &Learner,
    batch: usize,
    updates: usize,
    repeats: usize,
    threads: usize,
) -> Result<UpdateBench> {
    let algo = l.algo;
    let mut sets = vec![format!("train.hidden={}", l.hidden)];
    sets.extend(l.sets.iter().cloned());
    let cfg = Config::load(None, &sets)?;
    let (hidden, twin) = (l.hidden, cfg.train.twin_critic);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    pool.install(|| {
        let rows = (4 * batch).max(4096);
        let da_buf = filled(da::WIDTH, rows, None, 0);
        let dw_buf = filled(dw::WIDTH, rows, Some(dw::OPT), 1);
        let dev = Dev::seed_from_u64(0);
        let mut agent = build_agent(algo, &cfg, &dev)?;
        let mut rng = Pcg32::for_env(2, 0);
        for _ in 0..3 {
            agent.update(&da_buf, &dw_buf, batch, &mut rng);
        }
        let mut times = Vec::with_capacity(repeats);
        for _ in 0..repeats.max(1) {
            // As training runs its updates: the pool's other threads polling (learn::busy_pool).
            let ms = with_busy_pool(|| {
                let t = Instant::now();
                for _ in 0..updates.max(1) {
                    agent.update(&da_buf, &dw_buf, batch, &mut rng);
                }
                t.elapsed().as_secs_f64() * 1e3 / updates.max(1) as f64
            });
            times.push(ms);
        }
        times.sort_by(f64::total_cmp);
        let ms = times[times.len() / 2];
        let flops = (algo == Algo::CtMaddpg && !twin).then(|| ct_maddpg_flops(batch, hidden));
        Ok(UpdateBench {
            algo: algo.name().to_string(),
            hidden,
            twin,
            layer_norm: cfg.train.critic_layer_norm,
            sets: l.sets.clone(),
            batch,
            threads,
            updates: updates.max(1),
            ms_per_update: ms,
            repeats: times.len(),
            matmul_flops: flops,
            gflops: flops.map(|f| f / (ms * 1e-3) / 1e9),
            kernels: super::linear::product_kernels(),
        })
    })
}

/// The learner's library on a large square product: the best of `reps` timed `n³` products
/// (after two warm-ups) on a pool of `threads`, in GFLOP/s. PyTorch's own 2048³ rate
/// (bench/peers/learn_side_by_side.py) is a library's peak, not the machine's: on some CPUs one
/// library reaches far more than the other, so the side-by-side reports both.
pub fn gemm_peak(n: usize, reps: usize, threads: usize) -> Result<f64> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    let (a, b) = super::linear::square_operands(n);
    Ok(pool.install(|| {
        for _ in 0..2 {
            super::linear::time_square_product(&a, &b, n);
        }
        let best = (0..reps.max(1))
            .map(|_| super::linear::time_square_product(&a, &b, n).1)
            .fold(f64::INFINITY, f64::min);
        2.0 * (n as f64).powi(3) / best / 1e9
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flops_scale_with_batch_and_width() {
        let f = ct_maddpg_flops(128, 256);
        assert_eq!(ct_maddpg_flops(256, 256), 2.0 * f);
        // Dominated by the H×H layers: 14 of them per row (6 in the critic step, 8 in the
        // actor step), plus the thin input and output layers.
        let hh = 2.0 * 128.0 * (256.0 * 256.0);
        assert!(f > 14.0 * hh && f < 15.5 * hh, "{}", f / hh);
    }

    #[test]
    fn times_a_small_update() {
        let l = |algo, sets: &[&str]| Learner {
            algo,
            hidden: 64,
            sets: sets.iter().map(|s| s.to_string()).collect(),
        };
        let r = run(&l(Algo::CtMaddpg, &[]), 32, 2, 1, 1).unwrap();
        assert!(r.ms_per_update > 0.0 && r.gflops.unwrap() > 0.0);
        let r = run(&l(Algo::Maddpoc, &[]), 32, 1, 1, 1).unwrap();
        assert!(r.matmul_flops.is_none());
        let r = run(&l(Algo::CtMaddpg, &["train.twin_critic=true"]), 32, 1, 1, 1).unwrap();
        assert!(r.twin && r.ms_per_update > 0.0 && r.matmul_flops.is_none());
        let r = run(
            &l(Algo::CtMaddpg, &["train.critic_layer_norm=true"]),
            32,
            1,
            1,
            1,
        )
        .unwrap();
        assert!(r.layer_norm && !r.twin && r.gflops.unwrap() > 0.0);
        let bad = run(
            &l(Algo::CtMaddpg, &["train.critic_layer_norm=2"]),
            32,
            1,
            1,
            1,
        );
        let msg = format!("{:#}", bad.unwrap_err());
        assert!(msg.contains("train.critic_layer_norm"), "{msg}");
    }

    #[test]
    fn the_peak_probe_multiplies_correctly() {
        use crate::learn::linear::{square_operands, time_square_product};
        let n = 96;
        let (a, b) = square_operands(n);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (c, secs) = pool.install(|| time_square_product(&a, &b, n));
        assert!(secs > 0.0);
        for (i, j) in [(0, 0), (5, 17), (95, 94), (40, 3)] {
            let want: f32 = (0..n).map(|k| a[i * n + k] * b[k * n + j]).sum();
            assert_eq!(c[i * n + j], want, "c[{i}][{j}]");
        }
        assert!(gemm_peak(64, 2, 1).unwrap() > 0.0);
    }
}
