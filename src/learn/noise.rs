//! Exploration (MODEL.md §6): Gaussian noise on the actor outputs u ∈ [−1, 1] with the paper's
//! per-dimension σ0, in one of two modes (`train.noise`):
//! * `schedule` (the paper): one σ for every environment, σ = σ0 · decay^((e − M_d)/M_f) once
//!   e ≥ M_d, where e counts the episodes finished *since the policy started acting* (warm-up
//!   episodes are random and do not age the schedule);
//! * `per_env` (as in FastTD3): environment i explores at a fixed level s_i·σ0 with s_i drawn
//!   uniformly from `train.noise_range` at the start of each of its episodes, so some
//!   environments stay near the greedy policy while others explore widely.
//!
//! The option level's ε-greedy scales the same way (`train.option_eps` × the schedule factor, or
//! × s_i). Heading noise wraps around ±π (u = ±1 is one heading) instead of being clipped, which
//! would make it one-sided near ±π.

use crate::config::TrainCfg;
use crate::env::ACT_DIM;
use crate::rng::Pcg32;
use rand_distr::{Distribution, StandardNormal};

/// σ0 for (v_M, az_M, p_t, v_A, az_A).
pub fn sigma0(t: &TrainCfg) -> [f32; ACT_DIM] {
    [
        t.sigma0_m[0] as f32,
        t.sigma0_m[1] as f32,
        t.sigma0_m[2] as f32,
        t.sigma0_a[0] as f32,
        t.sigma0_a[1] as f32,
    ]
}

/// The paper's schedule factor after `episodes` episodes of acting (1 before M_d).
pub fn schedule_factor(t: &TrainCfg, episodes: u64) -> f64 {
    let m_d = t.m_d as f64;
    if (episodes as f64) < m_d {
        1.0
    } else {
        t.decay.powf((episodes as f64 - m_d) / t.m_f)
    }
}

/// σ after `episodes` episodes of acting (schedule mode).
pub fn sigma(t: &TrainCfg, episodes: u64) -> [f32; ACT_DIM] {
    let f = schedule_factor(t, episodes);
    sigma0(t).map(|s| (s as f64 * f) as f32)
}

/// Whether exploration levels are per environment (`train.noise = "per_env"`).
pub fn per_env(t: &TrainCfg) -> bool {
    t.noise == "per_env"
}

/// A fresh per-environment level s ∈ `train.noise_range`.
pub fn draw_level(t: &TrainCfg, rng: &mut Pcg32) -> f32 {
    let [lo, hi] = t.noise_range;
    (lo + (hi - lo) * rng.uniform() as f64) as f32
}

/// Exploration of every environment for one decision: (σ per env, ε per env).
pub fn levels(
    t: &TrainCfg,
    acting_episodes: u64,
    env_level: &[f32],
) -> (Vec<[f32; ACT_DIM]>, Vec<f32>) {
    let s0 = sigma0(t);
    let eps = t.option_eps as f32;
    if per_env(t) {
        env_level
            .iter()
            .map(|&s| (s0.map(|v| v * s), (eps * s).min(1.0)))
            .unzip()
    } else {
        let f = schedule_factor(t, acting_episodes) as f32;
        let sg = sigma(t, acting_episodes);
        (vec![sg; env_level.len()], vec![eps * f; env_level.len()])
    }
}

/// Wraps a heading output into [−1, 1) (u and u ± 2 are the same heading).
pub fn wrap_unit(u: f32) -> f32 {
    let w = u - 2.0 * ((u + 1.0) / 2.0).floor();
    if w >= 1.0 {
        w - 2.0
    } else {
        w
    }
}

/// Adds N(0, σ²) per dimension; the components marked in `wraps` (headings, see
/// [`super::action_head::ActionHead::wraps`]) wrap around, the others are clipped to [−1, 1].
/// With `joint` = ρ > 0 (`train.joint_noise`), the two motion components of the MUAV (u0, u1)
/// and of the AUAV (u3, u4) are correlated pairwise with coefficient ρ: a shared draw moves both
/// UAVs alike, so flying *together* is explored as often as flying apart (independent noise
/// almost never tries it, and co-located flight is what the rate needs).
pub fn perturb(
    u: [f32; ACT_DIM],
    sigma: &[f32; ACT_DIM],
    wraps: &[bool; ACT_DIM],
    joint: f32,
    rng: &mut Pcg32,
) -> [f32; ACT_DIM] {
    let mut z = [0.0f32; ACT_DIM];
    for (zj, s) in z.iter_mut().zip(sigma) {
        if *s > 0.0 {
            *zj = StandardNormal.sample(rng);
        }
    }
    if joint > 0.0 {
        let (a, b) = (joint.sqrt(), (1.0 - joint).max(0.0).sqrt());
        for j in 0..2 {
            let shared: f32 = StandardNormal.sample(rng);
            z[j] = a * shared + b * z[j];
            z[3 + j] = a * shared + b * z[3 + j];
        }
    }
    let mut out = u;
    for (((o, s), heading), zj) in out.iter_mut().zip(sigma).zip(wraps).zip(z) {
        if *s > 0.0 {
            *o += s * zj;
            if *heading {
                *o = wrap_unit(*o);
            }
        }
        *o = o.clamp(-1.0, 1.0);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::learn::action_head::ActionHead;
    fn polar() -> [bool; ACT_DIM] {
        ActionHead::Polar.wraps()
    }

    #[test]
    fn schedule_holds_then_decays() {
        let t = Config::default_paper().train;
        assert_eq!(sigma(&t, 0), [0.15, 0.3, 0.15, 0.15, 0.3]);
        assert_eq!(sigma(&t, 999), sigma(&t, 0));
        let s = sigma(&t, 1002);
        assert!((s[1] - 0.3 * 0.99).abs() < 1e-6, "{s:?}");
        let mut rng = Pcg32::for_env(3, 0);
        let mut sum = 0.0;
        let mut sq = 0.0;
        for _ in 0..20000 {
            let u = perturb(
                [0.0; ACT_DIM],
                &[0.0, 0.3, 0.0, 0.0, 0.0],
                &polar(),
                0.0,
                &mut rng,
            );
            assert_eq!(u[0], 0.0);
            sum += u[1] as f64;
            sq += (u[1] as f64).powi(2);
        }
        let sd = (sq / 20000.0 - (sum / 20000.0).powi(2)).sqrt();
        assert!((sd - 0.3).abs() < 0.01, "{sd}");
        assert_eq!(
            perturb([0.99; ACT_DIM], &[1.0; ACT_DIM], &polar(), 0.0, &mut rng)
                .iter()
                .filter(|v| **v > 1.0)
                .count(),
            0
        );
    }

    /// Regression (pure-RL issue, defect 7): heading noise near ±π was clipped, so every
    /// perturbation of a heading at u = 0.98 pointed back toward 0. Wrapped, it is symmetric.
    #[test]
    fn heading_noise_wraps_instead_of_clipping() {
        assert_eq!(wrap_unit(1.25), -0.75);
        assert_eq!(wrap_unit(-1.25), 0.75);
        assert_eq!(wrap_unit(0.5), 0.5);
        assert_eq!(wrap_unit(1.0), -1.0);
        let mut rng = Pcg32::for_env(5, 1);
        let (mut past, n) = (0, 20000);
        for _ in 0..n {
            let u = perturb(
                [0.98, 0.98, 0.0, 0.0, 0.0],
                &[0.0, 0.2, 0.0, 0.0, 0.0],
                &polar(),
                0.0,
                &mut rng,
            );
            assert!((-1.0..=1.0).contains(&u[1]));
            // Crossing +1 lands near −1: the same heading, turned a little further.
            if u[1] < 0.0 {
                past += 1;
            }
        }
        // P(0.98 + 0.2 z > 1) = P(z > 0.1) ≈ 0.46.
        let frac = past as f64 / n as f64;
        assert!((frac - 0.46).abs() < 0.02, "{frac}");
    }

    /// Regression (pure-RL issue, defect 1): the schedule is counted from the first episode the
    /// policy acts in, so a long warm-up no longer leaves it with σ ≈ 0.
    #[test]
    fn sigma_does_not_decay_during_warmup() {
        let t = Config::default_paper().train;
        let (s, e) = levels(&t, 0, &[1.0; 3]);
        assert_eq!(s[0], sigma0(&t));
        assert_eq!(e, vec![0.0; 3]);
        let (s, _) = levels(&t, 1100, &[1.0]);
        assert!(s[0][0] < sigma0(&t)[0]);
    }

    #[test]
    fn per_env_levels_are_fixed_and_in_range() {
        let mut t = Config::default_paper().train;
        t.noise = "per_env".into();
        t.option_eps = 0.2;
        t.noise_range = [0.1, 0.5];
        let mut rng = Pcg32::for_env(9, 0);
        let lv: Vec<f32> = (0..1000).map(|_| draw_level(&t, &mut rng)).collect();
        assert!(lv.iter().all(|s| (0.1..=0.5).contains(s)));
        let (s, e) = levels(&t, 5000, &lv[..2]);
        assert_eq!(s[0], sigma0(&t).map(|v| v * lv[0]));
        assert!((e[1] - 0.2 * lv[1]).abs() < 1e-7);
    }

    /// Joint noise correlates the UAVs' motion components pairwise with ρ and keeps each
    /// component's σ; ρ = 0 draws exactly the independent noise (old runs stay bit for bit).
    #[test]
    fn joint_noise_moves_both_uavs_alike() {
        let xy = ActionHead::Xy.wraps();
        let sg = [0.2; ACT_DIM];
        let (mut r1, mut r2) = (Pcg32::for_env(4, 0), Pcg32::for_env(4, 0));
        let mut r3 = Pcg32::for_env(4, 0);
        let n = 20000;
        let (mut sxy, mut sxx, mut syy) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..n {
            let zero = perturb([0.0; ACT_DIM], &sg, &xy, 0.0, &mut r1);
            let same = perturb([0.0; ACT_DIM], &sg, &xy, 0.0, &mut r2);
            assert_eq!(zero, same);
            let u = perturb([0.0; ACT_DIM], &sg, &xy, 0.8, &mut r3);
            let (m, a) = (u[0] as f64, u[3] as f64);
            (sxy, sxx, syy) = (sxy + m * a, sxx + m * m, syy + a * a);
        }
        let rho = sxy / (sxx * syy).sqrt();
        assert!((rho - 0.8).abs() < 0.02, "{rho}");
        assert!(((sxx / n as f64).sqrt() - 0.2).abs() < 0.005);
        // ρ = 0 is the independent draw itself.
        let (mut a, mut b) = (Pcg32::for_env(1, 0), Pcg32::for_env(1, 0));
        let old: Vec<f32> = (0..ACT_DIM)
            .map(|_| {
                let z: f32 = StandardNormal.sample(&mut a);
                0.2 * z
            })
            .collect();
        let new = perturb([0.0; ACT_DIM], &sg, &xy, 0.0, &mut b);
        assert_eq!(old, new.to_vec());
    }
}
