//! An upper bound on one episode's throughput (bit/Hz) for a scenario: what no policy — learned,
//! hand-written or clairvoyant — can exceed. It relaxes the episode to three budgets:
//!
//! * **rate**: no slot's rate exceeds R*(p_t), the best rate over MUAV/AUAV positions around the
//!   linked GN (both directly above it for the closed form; a grid search of offsets for explicit
//!   IRS phases, where quantisation makes the gain direction-dependent);
//! * **time**: a slot is valid only within l_min of the linked GN, and the link moves along the
//!   tour every N_u slots at most v_max·δ per slot, so each hand-over forces
//!   ⌈(d − 2 l_min)/(v_max δ)⌉ − 1 invalid slots (the first: ⌈(d_C − l_min)/(v_max δ)⌉ − 1 from the
//!   station); a CHARGE slot is never valid;
//! * **energy**: every slot costs each UAV at least δ·P_min (P_min = P(v_eco)), a valid slot the
//!   MUAV another δ·p_t, a CHARGE slot the MUAV p_c·δ, and a CHARGE adds at most
//!   min(E_Amax, α_c p_r δ) to the AUAV.
//!
//! The bound is the largest δ·R*(p_t)·V over the number of slots N, of charges C and a constant
//! transmit power p_t (R is concave in p_t, so a constant p_t is best for a given energy, by
//! Jensen). Return flights, the mask, rewards and the other UAV's geometry only lower what a
//! policy gets, so it is loose by their cost.

use crate::config::Config;
use crate::physics::{propulsion_power, rate, LinkGeometry};
use crate::scenario::{Layout, Scenario};

/// The bound and the relaxed schedule that attains it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Bound {
    /// Throughput bound [bit/Hz].
    pub throughput: f64,
    /// Valid slots, slots and charges of the maximising relaxed schedule.
    pub valid_slots: u32,
    pub slots: u32,
    pub charges: u32,
    /// Its constant transmit power in W (the lower end of the grid interval whose energy it
    /// pays) and rate bound R* [bit/s/Hz] (at the interval's upper end).
    pub p_t: f64,
    pub rate: f64,
}

/// The best rate at transmit power `p_t` around the GN at `g` (see the module doc).
pub fn best_rate(sc: &Scenario, p_t: f32, g: [f32; 2]) -> f32 {
    let at = |dm: [f32; 2], da: [f32; 2]| {
        rate(
            sc,
            p_t,
            LinkGeometry {
                m: [g[0] + dm[0], g[1] + dm[1]],
                a: [g[0] + da[0], g[1] + da[1]],
                g,
            },
        )
    };
    let mut best = at([0.0; 2], [0.0; 2]);
    if sc.irs_explicit != 0 {
        let steps: Vec<f32> = (-8..=8).map(|k| k as f32 * 1.5).collect();
        for &ax in &steps {
            for &ay in &steps {
                for &mx in &[-4.0f32, 0.0, 4.0] {
                    for &my in &[-4.0f32, 0.0, 4.0] {
                        best = best.max(at([ax + mx, ay + my], [ax, ay]));
                    }
                }
            }
        }
    }
    best
}

/// Invalid slots forced by the hand-overs within the first `n` slots.
fn forced_invalid(sc: &Scenario, tour: &[[f32; 2]], n: u32) -> u32 {
    let step = sc.v_max * sc.dt;
    let dist = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let mut invalid = 0;
    let mut start = 0u32;
    let mut k = 0usize;
    let mut prev: Option<[f32; 2]> = None;
    while start < n {
        let g = tour[k % tour.len()];
        let gap = match prev {
            None => dist([sc.station_x, sc.station_y], g) - sc.l_min,
            Some(p) => dist(p, g) - 2.0 * sc.l_min,
        };
        let forced = if gap > 0.0 {
            ((gap / step).ceil() as u32).saturating_sub(1)
        } else {
            0
        };
        invalid += forced.min(sc.n_u).min(n - start);
        prev = Some(g);
        start += sc.n_u;
        k += 1;
    }
    invalid
}

/// The throughput bound of `cfg` (its scenario, GN layout and batteries).
pub fn throughput_bound(cfg: &Config) -> Bound {
    let sc = Scenario::from_config(cfg);
    let layout = Layout::from_config(cfg);
    let (e_m, e_a) = (cfg.scenario.e_mmax, cfg.scenario.e_amax);
    let dt = sc.dt as f64;
    let p_min = propulsion_power(&sc, sc.v_eco) as f64;
    let charging = cfg.scenario.charging;
    let charge_cost = cfg.power.p_c * dt;
    let refill = (sc.harvest as f64).min(e_a);
    let mut best = Bound {
        throughput: 0.0,
        valid_slots: 0,
        slots: 0,
        charges: 0,
        p_t: 0.0,
        rate: 0.0,
    };
    // R* is the same for every GN in the closed form; with explicit phases take the best GN.
    // p_t ∈ [p_lo, p_hi] on a grid of intervals: the rate at p_hi with the energy of p_lo bounds
    // every p_t of the interval (R grows with p_t), so the grid loses nothing.
    const STEPS: u32 = 80;
    for pi in 0..STEPS {
        let p_t = cfg.power.p_tmax * pi as f64 / STEPS as f64;
        let p_hi = cfg.power.p_tmax * (pi + 1) as f64 / STEPS as f64;
        let r = layout
            .tour
            .iter()
            .map(|g| best_rate(&sc, p_hi as f32, *g))
            .fold(0.0f32, f32::max) as f64;
        let max_charges = if charging { 64 } else { 0 };
        for c in 0..=max_charges {
            let budget_m = e_m - c as f64 * charge_cost;
            if budget_m <= 0.0 {
                break;
            }
            // Slots the AUAV can fly with c refills, and the MUAV without transmitting.
            let n_a = ((e_a + c as f64 * refill) / (dt * p_min)).floor();
            let n_max = (budget_m / (dt * p_min)).floor().min(n_a) as u32;
            for n in (1..=n_max).rev() {
                let blocked = forced_invalid(&sc, &layout.tour, n).max(c);
                let by_time = n.saturating_sub(blocked) as f64;
                let left = budget_m - n as f64 * dt * p_min;
                let by_energy = if p_t > 0.0 {
                    left / (dt * p_t)
                } else {
                    f64::INFINITY
                };
                let v = by_time.min(by_energy).max(0.0).floor();
                let thr = dt * r * v;
                if thr > best.throughput {
                    best = Bound {
                        throughput: thr,
                        valid_slots: v as u32,
                        slots: n,
                        charges: c,
                        p_t,
                        rate: r,
                    };
                }
                // Fewer slots only lower the time budget once energy no longer binds.
                if by_time <= by_energy {
                    break;
                }
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bound_exceeds_every_built_in_policy_and_grows_with_the_battery() {
        let cfg = Config::default_paper();
        let b = throughput_bound(&cfg);
        // The heuristic flies 5388 bit/Hz here (README, results/sweep-energy); the bound must not be
        // below it.
        assert!(b.throughput > 5388.0, "{b:?}");
        assert!(
            b.throughput < 2.0 * 5388.0,
            "a bound this loose says little: {b:?}"
        );
        let mut big = cfg.clone();
        big.scenario.e_mmax = 45000.0;
        assert!(throughput_bound(&big).throughput > b.throughput);
        let mut p1 = cfg;
        p1.scenario.charging = false;
        let b1 = throughput_bound(&p1);
        assert_eq!(b1.charges, 0);
        // The heuristic flies 3064 bit/Hz on P1.
        assert!(
            b1.throughput > 3064.0 && b1.throughput < b.throughput,
            "{b1:?}"
        );
    }
}
