//! The physics of MODEL.md §2 as pure f32 functions of a [`Scenario`] — the single source of truth
//! for the CPU backend (and, line by line, for `shaders/physics.wgsl`).
//!
//! Everything stays in linear units: path loss is never converted through dB in the hot loop
//! (`α = fspl_k / d² · 2^(ex_a + Γ ex_b)`), and P(v)'s induced-power term uses the cancellation-free
//! form `sqrt(1 + x²) − x = 1 / (sqrt(1 + x²) + x)`.

use crate::fastmath;
use crate::scenario::Scenario;

const DEG_PER_RAD: f32 = 180.0 / std::f32::consts::PI;

/// Rotary-wing propulsion power P(v) in W (MODEL.md §2.4).
#[inline(always)]
pub fn propulsion_power(sc: &Scenario, v: f32) -> f32 {
    let v2 = v * v;
    let induced = 1.0 / ((1.0 + sc.p_c2 * v2 * v2).sqrt() + sc.p_c3 * v2);
    sc.p_p0 + sc.p_c1 * v2 + sc.p_pi * induced.sqrt() + sc.p_c4 * v2 * v
}

/// Linear PLoS channel gain α(d, ΔH) = 10^(−PL/10) (MODEL.md §2.1); d is the 3-D distance.
#[inline(always)]
pub fn path_gain(sc: &Scenario, d: f32, dh: f32) -> f32 {
    let theta = DEG_PER_RAD * fastmath::asin(dh / d);
    let gamma = 1.0 / (1.0 + fastmath::exp2(sc.g_a - sc.g_b * theta));
    sc.fspl_k / (d * d) * fastmath::exp2(sc.ex_a + gamma * sc.ex_b)
}

/// Path loss in dB (for tests and reports only; the simulator uses [`path_gain`]).
pub fn path_loss_db(sc: &Scenario, d: f32, dh: f32) -> f32 {
    -10.0 * fastmath::log2(path_gain(sc, d, dh)) / std::f32::consts::LOG2_10
}

/// Squared magnitude |Σ exp(j(β + φ_q))|² of the explicit IRS sum (MODEL.md §2.2) for the direction
/// differences `a = u_RG,x − u_RM,x`, `c = u_RG,z − u_RM,z`.
///
/// With φ = (−β) mod 2π the term phase is β + φ_q ≡ φ_q − φ (mod 2π), and with
/// f = frac(−β / 2π) · 2^b that is Δ (⌊f + ½⌋ − f) ∈ [−Δ/2, Δ/2]: no large-argument sin/cos.
/// `bits = 0` means continuous phases (every term is exactly 1).
#[inline(always)]
pub fn irs_array_power(kx: u32, kz: u32, bits: u32, a: f32, c: f32) -> f32 {
    if bits == 0 {
        let s = (kx * kz) as f32;
        return s * s;
    }
    let levels = (1u32 << bits) as f32;
    let delta = std::f32::consts::TAU / levels;
    // Eight independent partial sums (element m1 goes to accumulator m1 mod 8): the order of
    // summation is fixed (the GPU sums the same way) and the inner loop is SIMD-shaped.
    let mut re = [0.0f32; 8];
    let mut im = [0.0f32; 8];
    for m2 in 0..kz {
        // −β / 2π = −(m1 a + m2 c) / 2.
        let zc = -0.5 * m2 as f32 * c;
        for m1 in 0..kx {
            let t = zc - 0.5 * m1 as f32 * a;
            let f = (t - t.floor()) * levels;
            let r = delta * ((f + 0.5).floor() - f);
            let (s, co) = fastmath::sin_cos_small(r);
            re[(m1 % 8) as usize] += co;
            im[(m1 % 8) as usize] += s;
        }
    }
    let sum = |v: [f32; 8]| ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]));
    let (re, im) = (sum(re), sum(im));
    re * re + im * im
}

/// Horizontal positions of the MUAV, the AUAV and the linked GN for one rate evaluation.
#[derive(Clone, Copy, Debug)]
pub struct LinkGeometry {
    pub m: [f32; 2],
    pub a: [f32; 2],
    pub g: [f32; 2],
}

/// Achievable rate R = log2(1 + p_t G / σ²) [bit/s/Hz] of MODEL.md §2.2 (closed form or explicit
/// element sum, by the scenario's IRS mode).
#[inline(always)]
pub fn rate(sc: &Scenario, p_t: f32, geo: LinkGeometry) -> f32 {
    if sc.irs_explicit == 0 {
        rate_closed_form(sc, p_t, geo)
    } else {
        rate_explicit(sc, p_t, geo)
    }
}

/// Distances and path gains of the two hops (MUAV→IRS, IRS→GN).
struct Hops {
    /// p_M − p_A (horizontal part) and p_G − p_A (horizontal part).
    m: [f32; 2],
    g: [f32; 2],
    d_ma: f32,
    d_ag: f32,
    gain: f32,
}

#[inline(always)]
fn hops(sc: &Scenario, geo: LinkGeometry) -> Hops {
    let dh_ma = sc.h_m - sc.h_a;
    let (mx, my) = (geo.m[0] - geo.a[0], geo.m[1] - geo.a[1]);
    let (gx, gy) = (geo.g[0] - geo.a[0], geo.g[1] - geo.a[1]);
    let d_ma = (mx * mx + my * my + dh_ma * dh_ma).sqrt();
    let d_ag = (gx * gx + gy * gy + sc.h_a * sc.h_a).sqrt();
    let gain = path_gain(sc, d_ma, dh_ma) * path_gain(sc, d_ag, sc.h_a);
    Hops {
        m: [mx, my],
        g: [gx, gy],
        d_ma,
        d_ag,
        gain,
    }
}

/// Closed form with ideal IRS phases: G = α_MR α_RG S_R² S_M.
#[inline(always)]
pub fn rate_closed_form(sc: &Scenario, p_t: f32, geo: LinkGeometry) -> f32 {
    let h = hops(sc, geo);
    fastmath::log2(1.0 + p_t * h.gain * sc.snr_closed)
}

/// Explicit 8×16 element sum: G = α_MR α_RG S_M |Σ exp(j(β + φ_q))|².
#[inline(always)]
pub fn rate_explicit(sc: &Scenario, p_t: f32, geo: LinkGeometry) -> f32 {
    let h = hops(sc, geo);
    let dh_ma = sc.h_m - sc.h_a;
    // u_RM = (p_M − p_A)/d_MA, u_RG = (p_G − p_A)/d_AG with the GN at height 0.
    let a = h.g[0] / h.d_ag - h.m[0] / h.d_ma;
    let c = -sc.h_a / h.d_ag - dh_ma / h.d_ma;
    let snr_k = sc.s_m_over_sigma2 * irs_array_power(sc.irs_kx, sc.irs_kz, sc.irs_bits, a, c);
    fastmath::log2(1.0 + p_t * h.gain * snr_k)
}

/// Energy of the slotted straight return over horizontal distance d (MODEL.md §3, E_r):
/// ⌊d / (v_mee δ)⌋ δ P(v_mee) + \[rem > 0\] δ P(rem / δ).
#[inline(always)]
pub fn return_energy(sc: &Scenario, d: f32) -> f32 {
    let full = (d / sc.step_mee).floor();
    let rem = d - full * sc.step_mee;
    let last = if rem > 0.0 {
        sc.dt * propulsion_power(sc, rem / sc.dt)
    } else {
        0.0
    };
    full * sc.e_step_mee + last
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn sc() -> Scenario {
        Scenario::from_config(&Config::default_paper())
    }

    #[test]
    fn spec_path_loss_reference_values() {
        let sc = sc();
        for (d, dh, want) in [
            (2.0, 2.0, 40.111),
            (98.0, 98.0, 73.915),
            (50.0, 30.0, 77.468),
        ] {
            let got = path_loss_db(&sc, d, dh);
            assert!(
                (got - want).abs() < 2e-3,
                "PL({d}, {dh}) = {got}, MODEL.md {want}"
            );
        }
    }

    #[test]
    fn spec_rate_reference_values() {
        let sc = sc();
        let r1 = rate(
            &sc,
            10.0,
            LinkGeometry {
                m: [0.0, -0.5],
                a: [0.0, 0.0],
                g: [0.0, -1.0],
            },
        );
        assert!((r1 - 29.480).abs() < 2e-3, "{r1}");
        let r2 = rate(
            &sc,
            7.0,
            LinkGeometry {
                m: [10.0, 20.0],
                a: [12.0, 25.0],
                g: [0.0, 0.0],
            },
        );
        assert!((r2 - 20.005).abs() < 2e-3, "{r2}");
    }

    #[test]
    fn propulsion_matches_literal_formula() {
        let cfg = Config::default_paper();
        let sc = sc();
        for i in 0..=200 {
            let v = i as f64 * 0.1;
            let want = crate::scenario::propulsion_f64(&cfg, v);
            let got = propulsion_power(&sc, v as f32) as f64;
            assert!((got - want).abs() / want < 2e-6, "P({v}) = {got} vs {want}");
        }
        assert!((propulsion_power(&sc, 0.0) - 168.49).abs() < 0.01);
        assert!((sc.v_mee - 18.30).abs() < 0.01);
    }

    #[test]
    fn return_energy_is_the_slotted_return() {
        let sc = sc();
        assert_eq!(return_energy(&sc, 0.0), 0.0);
        // Exactly two full steps.
        let d = 2.0 * sc.step_mee;
        assert!((return_energy(&sc, d) - 2.0 * sc.e_step_mee).abs() < 1e-2);
        // A partial last step pays δ P(rem/δ).
        let d = sc.step_mee + 1.0;
        let want = sc.e_step_mee + sc.dt * propulsion_power(&sc, 1.0 / sc.dt);
        assert!((return_energy(&sc, d) - want).abs() < 1e-2);
    }

    #[test]
    fn continuous_explicit_sum_is_the_closed_form() {
        assert_eq!(irs_array_power(8, 16, 0, 0.3, -0.7), 128.0 * 128.0);
    }
}
