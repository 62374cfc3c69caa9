//! Exploration (SPEC §6): Gaussian noise on the actor outputs u ∈ [−1, 1] with the paper's
//! per-dimension σ0 and the schedule σ = σ0 · decay^((episode − M_d)/M_f) from episode M_d on.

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

/// σ after `episodes` finished episodes (counted over all environments).
pub fn sigma(t: &TrainCfg, episodes: u64) -> [f32; ACT_DIM] {
    let s0 = sigma0(t);
    let m_d = t.m_d as f64;
    let f = if (episodes as f64) < m_d {
        1.0
    } else {
        t.decay.powf((episodes as f64 - m_d) / t.m_f)
    };
    s0.map(|s| (s as f64 * f) as f32)
}

/// Adds N(0, σ²) per dimension and clips to [−1, 1].
pub fn perturb(u: [f32; ACT_DIM], sigma: &[f32; ACT_DIM], rng: &mut Pcg32) -> [f32; ACT_DIM] {
    let mut out = u;
    for (o, s) in out.iter_mut().zip(sigma) {
        if *s > 0.0 {
            let z: f32 = StandardNormal.sample(rng);
            *o += s * z;
        }
        *o = o.clamp(-1.0, 1.0);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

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
            let u = perturb([0.0; ACT_DIM], &[0.0, 0.3, 0.0, 0.0, 0.0], &mut rng);
            assert_eq!(u[0], 0.0);
            sum += u[1] as f64;
            sq += (u[1] as f64).powi(2);
        }
        let sd = (sq / 20000.0 - (sum / 20000.0).powi(2)).sqrt();
        assert!((sd - 0.3).abs() < 0.01, "{sd}");
        assert_eq!(
            perturb([0.99; ACT_DIM], &[1.0; ACT_DIM], &mut rng)
                .iter()
                .filter(|v| **v > 1.0)
                .count(),
            0
        );
    }
}
