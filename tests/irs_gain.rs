//! The explicit IRS array gain (MODEL.md §2.2): continuous phases reproduce the closed form, the
//! kernel's b-bit sum matches the literal f64 formula, and its mean over random geometry follows
//! the b-bit law S_R² sinc²(1/2^b) (+ the S_R(1 − sinc²) incoherent floor).

mod common;

use airis::config::Config;
use airis::physics::irs_array_power;
use common::reference::Ref;
use rand::{Rng, SeedableRng};

/// Random AUAV/MUAV/GN geometry inside the area at the scenario heights.
fn geometry(rng: &mut impl Rng) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let a = [
        rng.gen_range(-100.0..100.0),
        rng.gen_range(-100.0..100.0),
        98.0,
    ];
    let m = [
        a[0] + rng.gen_range(-20.0..20.0),
        a[1] + rng.gen_range(-20.0..20.0),
        100.0,
    ];
    let g = [
        rng.gen_range(-100.0..100.0),
        rng.gen_range(-100.0..100.0),
        0.0,
    ];
    (m, a, g)
}

fn direction_terms(m: [f64; 3], a: [f64; 3], g: [f64; 3]) -> (f32, f32) {
    let unit = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let u_rm = unit([m[0] - a[0], m[1] - a[1], m[2] - a[2]]);
    let u_rg = unit([g[0] - a[0], g[1] - a[1], g[2] - a[2]]);
    ((u_rg[0] - u_rm[0]) as f32, (u_rg[2] - u_rm[2]) as f32)
}

#[test]
fn continuous_phases_equal_the_closed_form() {
    let r = Ref::new(&Config::default_paper());
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for _ in 0..200 {
        let (m, a, g) = geometry(&mut rng);
        let lit = r.irs_sum(m, a, g, 0);
        assert!((lit / (128.0 * 128.0) - 1.0).abs() < 1e-9, "{lit}");
        let (da, dc) = direction_terms(m, a, g);
        assert_eq!(irs_array_power(8, 16, 0, da, dc), 128.0 * 128.0);
    }
}

#[test]
fn kernel_b_bit_sum_matches_the_literal_formula() {
    let r = Ref::new(&Config::default_paper());
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    for bits in 1..=3 {
        let mut worst = 0.0f64;
        for _ in 0..500 {
            let (m, a, g) = geometry(&mut rng);
            let lit = r.irs_sum(m, a, g, bits);
            let (da, dc) = direction_terms(m, a, g);
            let k = irs_array_power(8, 16, bits, da, dc) as f64;
            worst = worst.max((k - lit).abs() / (128.0 * 128.0));
        }
        assert!(worst < 1e-3, "{bits} bits: worst relative error {worst}");
    }
}

#[test]
fn mean_b_bit_gain_follows_the_sinc_law() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let s = 128.0f64;
    for (bits, spec_ratio) in [(1u32, 0.405), (2, 0.811), (3, 0.950)] {
        let n = 4000;
        let mut sum = 0.0;
        for _ in 0..n {
            let (m, a, g) = geometry(&mut rng);
            let (da, dc) = direction_terms(m, a, g);
            sum += irs_array_power(8, 16, bits, da, dc) as f64;
        }
        let mean = sum / n as f64 / (s * s);
        let x = 1.0 / (1u32 << bits) as f64;
        let sinc2 = ((std::f64::consts::PI * x).sin() / (std::f64::consts::PI * x)).powi(2);
        assert!((sinc2 - spec_ratio).abs() < 1e-3, "MODEL.md's quoted value");
        // E|Σ|² = S² sinc² + S (1 − sinc²) for independent uniform quantisation errors.
        let law = sinc2 + (1.0 - sinc2) / s;
        assert!(
            (mean - law).abs() < 0.02,
            "{bits} bits: mean {mean}, law {law}"
        );
    }
}
