//! Branch-free f32 elementary functions.
//!
//! The hot loop of the CPU backend calls these instead of libm so that LLVM can vectorise it:
//! every function is straight-line arithmetic plus selects. `shaders/fastmath.wgsl` is a line by
//! line port, which keeps CPU and GPU results within a few ulp of each other. Accuracy against
//! f64 is checked in the tests below (relative error ≲ 3e-7 on the ranges the simulator uses).

#![allow(clippy::excessive_precision)] // coefficients are kept as fitted

use std::f32::consts::{FRAC_PI_2, LN_2, LOG2_E};

/// x limited to [lo, hi] for finite x (`f32::clamp` asserts lo ≤ hi, a branch that blocks
/// vectorisation).
#[inline(always)]
pub fn clip(x: f32, lo: f32, hi: f32) -> f32 {
    x.max(lo).min(hi)
}

/// An integer-valued v in [0, 2^23) as u32, read from the bits of v + 2^23 (which holds v in its
/// low mantissa bits): the value `v as u32` gives, without Rust's saturating float → int
/// conversion, which costs ~10 vector instructions under AVX2.
#[inline(always)]
pub fn small_uint(v: f32) -> u32 {
    (v + 8_388_608.0).to_bits().wrapping_sub(0x4B00_0000)
}

/// 2^x for x in [-126, 127] (clamped), relative error < 2e-7.
#[inline(always)]
pub fn exp2(x: f32) -> f32 {
    let x = x.clamp(-126.0, 127.0);
    let n = (x + 0.5).floor();
    let f = x - n; // [-0.5, 0.5)
                   // Near-minimax polynomial for 2^f on [-0.5, 0.5] (degree 6, relative error ~2e-9).
    let p = 1.535_086_5e-4_f32;
    let p = p * f + 1.339_997_4e-3;
    let p = p * f + 9.618_470_2e-3;
    let p = p * f + 5.550_328_6e-2;
    let p = p * f + 2.402_264_7e-1;
    let p = p * f + 6.931_472e-1;
    let p = p * f + 1.0;
    // The same value as the shader's `((n as i32 + 127) as u32) << 23` for every n the clamp
    // allows (n + 127 ∈ [1, 254]).
    let scale = f32::from_bits(small_uint(n + 127.0) << 23);
    p * scale
}

/// e^x.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    exp2(x * LOG2_E)
}

/// log2(x) for positive normal x (0 and subnormals give a large negative number, never NaN).
#[inline(always)]
pub fn log2(x: f32) -> f32 {
    let x = x.max(f32::MIN_POSITIVE);
    let bits = x.to_bits();
    // Split x = 2^e · m with m in [sqrt(1/2), sqrt(2)) so the series below converges fast.
    let e0 = ((bits >> 23) & 0xff) as i32 - 127;
    let m0 = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    let big = m0 > std::f32::consts::SQRT_2;
    let m = if big { m0 * 0.5 } else { m0 };
    let e = if big { e0 + 1 } else { e0 } as f32;
    // ln(m) = 2 atanh(s), s = (m-1)/(m+1), |s| < 0.172.
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let p = 2.0 / 9.0_f32;
    let p = p * z + 2.0 / 7.0;
    let p = p * z + 2.0 / 5.0;
    let p = p * z + 2.0 / 3.0;
    let p = p * z + 2.0;
    let ln_m = s * p;
    e + ln_m * LOG2_E
}

/// Natural logarithm.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    log2(x) * LN_2
}

/// asin(x) for x in [-1, 1] (cephes asinf; absolute error < 2e-7 rad).
#[inline(always)]
pub fn asin(x: f32) -> f32 {
    let a = x.abs().min(1.0);
    let big = a > 0.5;
    let z = if big { 0.5 * (1.0 - a) } else { a * a };
    let s = if big { z.sqrt() } else { a };
    let p = 4.216_32e-2_f32;
    let p = p * z + 2.418_131_1e-2;
    let p = p * z + 4.547_002_6e-2;
    let p = p * z + 7.495_300_3e-2;
    let p = p * z + 1.666_675_2e-1;
    let r = p * z * s + s;
    let r = if big { FRAC_PI_2 - 2.0 * r } else { r };
    r.copysign(x)
}

/// (sin x, cos x) for |x| ≲ 1e4 (cephes sinf/cosf with Cody–Waite reduction by π/2).
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let q = (x * std::f32::consts::FRAC_2_PI + 0.5).floor();
    // π/2 split in three parts so that x - q·π/2 is exact for the |q| we see.
    let r = x - q * 1.570_312_5;
    let r = r - q * 4.837_513e-4;
    let r = r - q * 7.549_79e-8;
    let (s, c) = sin_cos_small(r);
    // Quadrant fix-up with selects (no match) so the loop stays vectorisable.
    let qi = q as i32;
    let odd = (qi & 1) != 0;
    let (s1, c1) = if odd { (c, s) } else { (s, c) };
    let s1 = if (qi & 2) != 0 { -s1 } else { s1 };
    let c1 = if ((qi + 1) & 2) != 0 { -c1 } else { c1 };
    (s1, c1)
}

/// (sin r, cos r) for |r| ≤ π/2 (near-minimax polynomials in r², fitted on [0, (π/2)²]);
/// `sin_cos` only needs |r| ≤ π/4, the b-bit IRS sum needs up to π/2 (b = 1).
#[inline(always)]
pub fn sin_cos_small(r: f32) -> (f32, f32) {
    let z = r * r;
    let s = 2.601_939e-6_f32;
    let s = s * z - 1.980_743_7e-4;
    let s = s * z + 8.333_025_4e-3;
    let s = s * z - 1.666_665_7e-1;
    let s = (s * z) * r + r;
    let c = -2.605_175_2e-7_f32;
    let c = c * z + 2.476_017_7e-5;
    let c = c * z - 1.388_836_2e-3;
    let c = c * z + 4.166_663_6e-2;
    let c = c * z - 0.5;
    let c = c * z + 1.0;
    (s, c)
}

/// atan(x) for x ≥ 0 (cephes atanf: reduction by tan(3π/8) and tan(π/8), degree-4 polynomial
/// in x²; ~1 ulp).
#[inline(always)]
fn atan_pos(x: f32) -> f32 {
    let (y0, t) = if x > 2.414_213_7 {
        (FRAC_PI_2, -1.0 / x)
    } else if x > 0.414_213_57 {
        (std::f32::consts::FRAC_PI_4, (x - 1.0) / (x + 1.0))
    } else {
        (0.0, x)
    };
    let z = t * t;
    let p =
        (((8.053_744_5e-2 * z - 1.387_768_6e-1) * z + 1.997_771_1e-1) * z - 3.333_295e-1) * z * t
            + t;
    y0 + p
}

/// atan2(y, x) with std's quadrant conventions for finite input, not both zero. The heuristic
/// policy uses it (and [`sin_cos`]) instead of std so that the GPU port (`fm_atan2`) makes the
/// same decisions: drivers' `atan2` builtins may be far less accurate (lavapipe's: ~50 ulp).
#[inline(always)]
pub fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let r = if ay <= ax {
        atan_pos(ay / ax)
    } else {
        FRAC_PI_2 - atan_pos(ax / ay)
    };
    let r = if x < 0.0 { std::f32::consts::PI - r } else { r };
    r.copysign(y)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f32, b: f64) -> f64 {
        ((a as f64 - b) / b.abs().max(1e-30)).abs()
    }

    /// The scale 2^n is built from n's bits; it must equal the shader's integer conversion,
    /// `((n as i32 + 127) as u32) << 23`, for every x (every f32 in [-130, 130] and beyond).
    #[test]
    fn exp2_scale_from_bits_equals_the_integer_conversion() {
        let old = |x: f32| {
            let x = x.clamp(-126.0, 127.0);
            let n = (x + 0.5).floor();
            f32::from_bits(((n as i32 + 127) as u32) << 23)
        };
        let new = |x: f32| {
            let n = (x.clamp(-126.0, 127.0) + 0.5).floor();
            f32::from_bits(small_uint(n + 127.0) << 23)
        };
        // Every 16th f32 in [-130, 130], and every f32 within 4096 ulps of each rounding
        // boundary k + 0.5 (where n changes).
        let grid = (0..=u32::MAX / 16)
            .map(|i| f32::from_bits(i * 16))
            .filter(|x| x.abs() <= 130.0)
            .flat_map(|x| [x, -x]);
        let boundaries = (-131..=131).flat_map(|k| {
            let b = (k as f32 + 0.5).to_bits();
            (b - 4096..b + 4096).map(f32::from_bits)
        });
        let mut count = 0u64;
        for x in grid.chain(boundaries) {
            assert_eq!(old(x).to_bits(), new(x).to_bits(), "x = {x}");
            count += 1;
        }
        assert!(count > 100_000_000, "{count}");
        for x in [
            f32::MAX,
            f32::MIN,
            1e30,
            -1e30,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ] {
            assert_eq!(old(x).to_bits(), new(x).to_bits(), "x = {x}");
        }
        assert!(exp2(f32::NAN).is_nan());
    }

    #[test]
    fn exp2_matches_f64() {
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            let x = -60.0 + 120.0 * i as f32 / 20_000.0;
            worst = worst.max(rel(exp2(x), (x as f64).exp2()));
        }
        assert!(worst < 3e-7, "exp2 worst relative error {worst}");
    }

    #[test]
    fn log2_matches_f64() {
        let mut worst = 0.0f64;
        for i in 1..20_000 {
            let x = 1e-6_f32 * (1.0017_f32).powi(i);
            let err = (log2(x) as f64 - (x as f64).log2()).abs();
            worst = worst.max(err);
        }
        assert!(worst < 5e-6, "log2 worst absolute error {worst}");
        assert_eq!(log2(1.0), 0.0);
        assert!(log2(0.0).is_finite());
    }

    #[test]
    fn asin_matches_f64() {
        let mut worst = 0.0f64;
        for i in 0..=20_000 {
            let x = -1.0 + 2.0 * i as f32 / 20_000.0;
            worst = worst.max((asin(x) as f64 - (x as f64).asin()).abs());
        }
        assert!(worst < 5e-7, "asin worst absolute error {worst}");
    }

    #[test]
    fn atan2_matches_f64() {
        let mut worst = 0.0f64;
        for i in 0..400 {
            for j in 0..400 {
                let (y, x) = (-50.0 + i as f32 * 0.25, -50.0 + j as f32 * 0.2501);
                if x == 0.0 && y == 0.0 {
                    continue;
                }
                worst = worst.max((atan2(y, x) as f64 - (y as f64).atan2(x as f64)).abs());
            }
        }
        assert!(worst < 5e-7, "atan2 worst absolute error {worst}");
        assert_eq!(atan2(0.0, 1.0), 0.0);
        assert!((atan2(0.0, -1.0) - std::f32::consts::PI).abs() < 1e-7);
    }

    #[test]
    fn sin_cos_match_f64() {
        let mut worst = 0.0f64;
        for i in 0..=40_000 {
            let x = -50.0 + 100.0 * i as f32 / 40_000.0;
            let (s, c) = sin_cos(x);
            let xd = x as f64;
            worst = worst.max((s as f64 - xd.sin()).abs());
            worst = worst.max((c as f64 - xd.cos()).abs());
        }
        assert!(worst < 5e-7, "sin_cos worst absolute error {worst}");
        for i in 0..=1000 {
            let r = -FRAC_PI_2 + std::f32::consts::PI * i as f32 / 1000.0;
            let (s, c) = sin_cos_small(r);
            assert!((s as f64 - (r as f64).sin()).abs() < 2e-6);
            assert!((c as f64 - (r as f64).cos()).abs() < 2e-6);
        }
    }
}
