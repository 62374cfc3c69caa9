//! The derived, device-ready form of a [`Config`]: every constant the slot step needs, in f32,
//! laid out `#[repr(C)]` so the same bytes are the WGSL uniform (`shaders/common.wgsl`).
//! Derived quantities (v_mee, the charging harvest, PLoS fit constants) are computed here once in
//! f64, never hard-coded.

use crate::config::Config;
use bytemuck::{Pod, Zeroable};

/// Upper bound on K per layout; defined with the config that checks it.
pub use crate::config::MAX_GNS;

crate::wgsl_record! {
    /// The derived constants, uploaded as the WGSL uniform `Scenario` (`shaders/common.wgsl`).
    #[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
    pub struct Scenario {
        // Area and geometry.
        pub x_min: f32,
        pub x_max: f32,
        pub y_min: f32,
        pub y_max: f32,
        pub station_x: f32,
        pub station_y: f32,
        pub h_m: f32,
        pub h_a: f32,
        pub dt: f32,
        pub n_u: u32,
        /// 1: P2 (charging scenario), 0: P1.
        pub charging: u32,
        pub v_max: f32,
        pub p_tmax: f32,
        pub l_min: f32,
        pub e_th: f32,
        // PLoS path loss in linear form: α(d, ΔH) = fspl_k / d² · 2^(ex_a + Γ ex_b),
        // Γ = 1 / (1 + 2^(g_a − g_b θ°)), θ° = deg · asin(ΔH / d).
        pub fspl_k: f32,
        pub ex_a: f32,
        pub ex_b: f32,
        pub g_a: f32,
        pub g_b: f32,
        /// S_R² S_M / σ² (closed form); the explicit mode uses s_m_over_sigma2 · |Σ|².
        pub snr_closed: f32,
        pub s_m_over_sigma2: f32,
        /// Energy the AUAV harvests in one transfer slot, α_c p_r δ, p_r at d_MA = H_M − H_A.
        pub harvest: f32,
        /// Energy the MUAV spends on one transfer slot, p_c δ.
        pub charge_cost: f32,
        // Propulsion P(v) = p0 + c1 v² + pi / sqrt(sqrt(1 + c2 v⁴) + c3 v²) + c4 v³.
        pub p_p0: f32,
        pub p_pi: f32,
        pub p_c1: f32,
        pub p_c2: f32,
        pub p_c3: f32,
        pub p_c4: f32,
        /// Maximum-endurance speed v_mee = argmax v / P(v), the return step v_mee δ and δ P(v_mee).
        pub v_mee: f32,
        pub step_mee: f32,
        /// Minimum-power speed v_eco = argmin P(v) (≈ 10.21 m/s; the cheapest way to stay aloft).
        pub v_eco: f32,
        pub e_step_mee: f32,
        pub kappa_th: f32,
        pub kappa_cb: f32,
        pub kappa_dc: f32,
        pub kappa_po: f32,
        /// 0: closed-form gain; 1: explicit element sum.
        pub irs_explicit: u32,
        /// Phase-shifter bits b (0 = continuous).
        pub irs_bits: u32,
        pub irs_kx: u32,
        pub irs_kz: u32,
        /// 1: the return guard of MODEL.md §3.5 also in P2 (P1 always has it).
        pub return_guard: u32,
        pub _pad1: u32,
    }
}

/// f64 propulsion power P(v) of MODEL.md §2.4 (the literal formula), used for derived constants.
pub fn propulsion_f64(cfg: &Config, v: f64) -> f64 {
    let p = &cfg.propulsion;
    let u_tip2 = (p.omega * p.r).powi(2);
    let v02 = p.v0 * p.v0;
    p.p0 * (1.0 + 3.0 * v * v / u_tip2)
        + p.pi * ((1.0 + v.powi(4) / (4.0 * v02 * v02)).sqrt() - v * v / (2.0 * v02)).sqrt()
        + 0.5 * p.d0 * p.rho * p.s * p.a * v.powi(3)
}

/// v_mee = argmax_v v / P(v) on [0, v_max] (grid then golden-section refinement, f64).
pub fn max_endurance_speed(cfg: &Config) -> f64 {
    let vmax = cfg.power.v_max;
    let f = |v: f64| v / propulsion_f64(cfg, v);
    let n = 2000;
    let mut best = 0usize;
    for i in 0..=n {
        if f(vmax * i as f64 / n as f64) > f(vmax * best as f64 / n as f64) {
            best = i;
        }
    }
    let h = vmax / n as f64;
    let (mut lo, mut hi) = (
        (best as f64 - 1.0).max(0.0) * h,
        ((best + 1) as f64 * h).min(vmax),
    );
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..100 {
        let a = hi - g * (hi - lo);
        let b = lo + g * (hi - lo);
        if f(a) < f(b) {
            lo = a;
        } else {
            hi = b;
        }
    }
    0.5 * (lo + hi)
}

/// v_eco = argmin_v P(v) on [0, v_max] (golden section on a unimodal P, f64).
pub fn min_power_speed(cfg: &Config) -> f64 {
    let (mut lo, mut hi) = (0.0, cfg.power.v_max);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let a = hi - g * (hi - lo);
        let b = lo + g * (hi - lo);
        if propulsion_f64(cfg, a) > propulsion_f64(cfg, b) {
            lo = a;
        } else {
            hi = b;
        }
    }
    0.5 * (lo + hi)
}

/// The largest battery (J, E_Mmax or E_Amax) the model takes: the f32 charge rounds a value E to
/// within E·2⁻²⁴, and must resolve the cheapest slot's drain, δ·P(v_eco), to 1 %
/// (0.01·δ·P(v_eco)·2²⁴ ≈ 1.06e7 J at the defaults, 302× the default E_Mmax). Far above it a
/// flying slot rounds back to the same charge, so an episode never ends (1e12 J ran on for
/// good), and the slot counter could wrap; refused instead (MODEL.md §1.5).
pub fn max_battery(cfg: &Config) -> f64 {
    0.01 * cfg.scenario.slot * propulsion_f64(cfg, min_power_speed(cfg)) * 2f64.powi(24)
}

/// f64 path loss in dB, MODEL.md §2.1 (used for derived constants and reporting).
pub fn path_loss_db_f64(cfg: &Config, d: f64, dh: f64) -> f64 {
    let ch = &cfg.channel;
    let theta = (dh / d).clamp(-1.0, 1.0).asin().to_degrees();
    let gamma = 1.0 / (1.0 + ch.eta_a * (-ch.eta_b * (theta - ch.eta_a)).exp());
    20.0 * (4.0 * std::f64::consts::PI * ch.f_c * d / ch.c).log10()
        + gamma * ch.eta_los
        + (1.0 - gamma) * ch.eta_nlos
}

impl Scenario {
    pub fn from_config(cfg: &Config) -> Scenario {
        let s = &cfg.scenario;
        let ch = &cfg.channel;
        let pw = &cfg.power;
        let pr = &cfg.propulsion;
        let lambda = ch.c / ch.f_c;
        let l10 = 10f64.log2() / 10.0;
        let s_r = (cfg.irs.kx * cfg.irs.kz) as f64;
        let d_ma = s.h_m - s.h_a;
        let p_r = pw.p_c
            * ch.s_m as f64
            * ch.s_a as f64
            * 10f64.powf(-path_loss_db_f64(cfg, d_ma, d_ma) / 10.0);
        let v_mee = max_endurance_speed(cfg);
        let v02 = pr.v0 * pr.v0;
        let explicit = cfg.irs.explicit || cfg.irs.phase_bits > 0;
        Scenario {
            x_min: s.x_range[0] as f32,
            x_max: s.x_range[1] as f32,
            y_min: s.y_range[0] as f32,
            y_max: s.y_range[1] as f32,
            station_x: s.station[0] as f32,
            station_y: s.station[1] as f32,
            h_m: s.h_m as f32,
            h_a: s.h_a as f32,
            dt: s.slot as f32,
            n_u: s.n_u,
            charging: s.charging as u32,
            v_max: pw.v_max as f32,
            p_tmax: pw.p_tmax as f32,
            l_min: pw.l_min as f32,
            e_th: s.e_th as f32,
            fspl_k: (lambda / (4.0 * std::f64::consts::PI)).powi(2) as f32,
            ex_a: (-ch.eta_nlos * l10) as f32,
            ex_b: (-(ch.eta_los - ch.eta_nlos) * l10) as f32,
            g_a: (ch.eta_a.log2() + ch.eta_b * ch.eta_a * std::f64::consts::LOG2_E) as f32,
            g_b: (ch.eta_b * std::f64::consts::LOG2_E) as f32,
            snr_closed: (s_r * s_r * ch.s_m as f64 / ch.sigma2) as f32,
            s_m_over_sigma2: (ch.s_m as f64 / ch.sigma2) as f32,
            harvest: (pw.alpha_c * p_r * s.slot) as f32,
            charge_cost: (pw.p_c * s.slot) as f32,
            p_p0: pr.p0 as f32,
            p_pi: pr.pi as f32,
            p_c1: (3.0 * pr.p0 / (pr.omega * pr.r).powi(2)) as f32,
            p_c2: (1.0 / (4.0 * v02 * v02)) as f32,
            p_c3: (1.0 / (2.0 * v02)) as f32,
            p_c4: (0.5 * pr.d0 * pr.rho * pr.s * pr.a) as f32,
            v_mee: v_mee as f32,
            step_mee: (v_mee * s.slot) as f32,
            v_eco: min_power_speed(cfg) as f32,
            e_step_mee: (s.slot * propulsion_f64(cfg, v_mee)) as f32,
            kappa_th: cfg.reward.kappa_th as f32,
            kappa_cb: cfg.reward.kappa_cb as f32,
            kappa_dc: cfg.reward.kappa_dc as f32,
            kappa_po: cfg.reward.kappa_po as f32,
            irs_explicit: explicit as u32,
            irs_bits: cfg.irs.phase_bits,
            irs_kx: cfg.irs.kx,
            irs_kz: cfg.irs.kz,
            return_guard: s.return_guard as u32,
            _pad1: 0,
        }
    }
}

/// A ground-node layout: the points in tour order (nearest neighbour from the station).
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// Points as given (config order).
    pub points: Vec<[f32; 2]>,
    /// Points in link order: `tour[(n / N_u) mod K]` is the GN linked at slot n.
    pub tour: Vec<[f32; 2]>,
}

impl Layout {
    pub fn new(points: Vec<[f32; 2]>, station: [f32; 2]) -> Layout {
        let mut left: Vec<[f32; 2]> = points.clone();
        let mut tour = Vec::with_capacity(points.len());
        let mut cur = [station[0] as f64, station[1] as f64];
        while !left.is_empty() {
            // Nearest unvisited; ties go to the earlier point in config order (deterministic).
            let mut best = 0;
            let mut best_d = f64::INFINITY;
            for (i, p) in left.iter().enumerate() {
                let d = (p[0] as f64 - cur[0]).hypot(p[1] as f64 - cur[1]);
                if d < best_d {
                    best_d = d;
                    best = i;
                }
            }
            let p = left.remove(best);
            cur = [p[0] as f64, p[1] as f64];
            tour.push(p);
        }
        Layout { points, tour }
    }

    /// The layout a config describes: its explicit points, or K seeded uniform points in
    /// [-90, 90]².
    pub fn from_config(cfg: &Config) -> Layout {
        let s = &cfg.scenario;
        let station = [s.station[0] as f32, s.station[1] as f32];
        if !s.gn_layout.is_empty() {
            let pts = s
                .gn_layout
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32])
                .collect();
            return Layout::new(pts, station);
        }
        Layout::random(s.k as usize, s.gn_seed, station)
    }

    pub fn random(k: usize, seed: u64, station: [f32; 2]) -> Layout {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x6a09_e667_f3bc_c908);
        let pts = (0..k)
            .map(|_| {
                [
                    rng.gen_range(-90.0f32..=90.0),
                    rng.gen_range(-90.0f32..=90.0),
                ]
            })
            .collect();
        Layout::new(pts, station)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn propulsion_reference_values() {
        let cfg = Config::default_paper();
        assert!((propulsion_f64(&cfg, 0.0) - 168.49).abs() < 0.01);
        let v_mee = max_endurance_speed(&cfg);
        assert!((v_mee - 18.30).abs() < 0.01, "v_mee = {v_mee}");
        assert!((propulsion_f64(&cfg, v_mee) - 161.53).abs() < 0.01);
        // Minimum power near 10.21 m/s, 126.0 W.
        let (mut vmin, mut pmin) = (0.0, f64::INFINITY);
        for i in 0..20_000 {
            let v = i as f64 * 0.001;
            let p = propulsion_f64(&cfg, v);
            if p < pmin {
                pmin = p;
                vmin = v;
            }
        }
        assert!((vmin - 10.21).abs() < 0.01, "{vmin}");
        assert!((min_power_speed(&cfg) - vmin).abs() < 0.002);
        assert!((pmin - 126.0).abs() < 0.05, "{pmin}");
    }

    #[test]
    fn charging_harvest_reference() {
        let cfg = Config::default_paper();
        let sc = Scenario::from_config(&cfg);
        assert!((path_loss_db_f64(&cfg, 2.0, 2.0) - 40.111).abs() < 5e-4);
        assert!((sc.harvest - 3593.2).abs() < 0.1, "{}", sc.harvest);
        assert_eq!(sc.charge_cost, 2500.0);
    }

    #[test]
    fn tour_starts_nearest_the_station() {
        let cfg = Config::default_paper();
        let l = Layout::from_config(&cfg);
        assert_eq!(l.tour.len(), 10);
        // (-89.1, 57.8) is 59 m from (-75, 0); (-44.1, -9.9) is 32 m: the nearest.
        assert_eq!(l.tour[0], [-44.1, -9.9]);
        let mut sorted = l.tour.clone();
        sorted.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let mut pts = l.points.clone();
        pts.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(sorted, pts);
    }

    #[test]
    fn scenario_is_uniform_sized() {
        assert_eq!(std::mem::size_of::<Scenario>() % 16, 0);
    }
}
