//! How actor outputs u ∈ [−1, 1]^5 become the environment's physical actions
//! (`train.action_head`).
//!
//! * `polar` (MODEL.md §4, the paper): u = (v, az, p_t, v_A, az_A) with `v = (u+1)/2 · v_max` and
//!   `az = π u`. Heading noise wraps around ±π.
//! * `xy` (not in the paper): each UAV's velocity as a Cartesian vector,
//!   u = (vx_M, vy_M, p_t, vx_A, vy_A), `v = v_max · min(1, ‖(vx, vy)‖)`, `az = atan2(vy, vx)`.
//!   Flying to a point one slot away is then linear in the observation (`u = Δl / (v_max δ)`),
//!   where the polar head needs a norm, an `atan2` and a cut at ±π (due west, the station's side
//!   of the area). Hover is u = (0, 0) in the middle of tanh's range instead of u_v = −1 at its
//!   saturated end. The environment, its observation and rewards are unchanged.

use crate::config::{Config, TrainCfg};
use crate::env::ACT_DIM;
use crate::scenario::Scenario;
use std::f32::consts::PI;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionHead {
    Polar,
    Xy,
}

impl ActionHead {
    /// The names `train.action_head` accepts.
    pub const NAMES: [&'static str; 2] = ["polar", "xy"];

    /// The head a validated training config names.
    pub fn of(t: &TrainCfg) -> ActionHead {
        match t.action_head.as_str() {
            "xy" => ActionHead::Xy,
            _ => ActionHead::Polar,
        }
    }

    /// Components that are headings and wrap around under noise (u and u ± 2 are one heading).
    pub fn wraps(self) -> [bool; ACT_DIM] {
        match self {
            ActionHead::Polar => [false, true, false, false, true],
            ActionHead::Xy => [false; ACT_DIM],
        }
    }

    /// Physical actions (v_M, az_M, p_t, v_A, az_A) of unit outputs u.
    #[inline]
    pub fn to_physical(self, sc: &Scenario, u: [f32; ACT_DIM]) -> [f32; ACT_DIM] {
        match self {
            ActionHead::Polar => crate::env::actions_from_unit(sc, u),
            ActionHead::Xy => {
                let (v_m, az_m) = polar_of(u[0], u[1], sc.v_max);
                let (v_a, az_a) = polar_of(u[3], u[4], sc.v_max);
                [v_m, az_m, (u[2] + 1.0) * 0.5 * sc.p_tmax, v_a, az_a]
            }
        }
    }

    /// Unit outputs that reproduce physical actions (the inverse of [`Self::to_physical`] on its
    /// range; used by the teacher-aided recipe's demonstrations).
    pub fn to_unit(self, cfg: &Config, a: [f32; ACT_DIM]) -> [f32; ACT_DIM] {
        let vm = cfg.power.v_max as f32;
        let pm = cfg.power.p_tmax as f32;
        let p = (2.0 * a[2] / pm - 1.0).clamp(-1.0, 1.0);
        match self {
            ActionHead::Polar => {
                let wrap =
                    |az: f32| az - std::f32::consts::TAU * (az / std::f32::consts::TAU).round();
                [
                    (2.0 * a[0] / vm - 1.0).clamp(-1.0, 1.0),
                    (wrap(a[1]) / PI).clamp(-1.0, 1.0),
                    p,
                    (2.0 * a[3] / vm - 1.0).clamp(-1.0, 1.0),
                    (wrap(a[4]) / PI).clamp(-1.0, 1.0),
                ]
            }
            ActionHead::Xy => {
                let s_m = (a[0] / vm).clamp(0.0, 1.0);
                let s_a = (a[3] / vm).clamp(0.0, 1.0);
                [
                    s_m * a[1].cos(),
                    s_m * a[1].sin(),
                    p,
                    s_a * a[4].cos(),
                    s_a * a[4].sin(),
                ]
            }
        }
    }
}

/// Speed and heading of a Cartesian unit velocity, its norm clipped to 1.
#[inline]
fn polar_of(x: f32, y: f32, v_max: f32) -> (f32, f32) {
    let r = (x * x + y * y).sqrt().min(1.0);
    let az = if r > 0.0 { y.atan2(x) } else { 0.0 };
    (r * v_max, az)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xy_head_flies_the_vector_it_names() {
        let cfg = Config::default_paper();
        let sc = Scenario::from_config(&cfg);
        let a = ActionHead::Xy.to_physical(&sc, [0.5, 0.0, 1.0, 0.0, -0.25]);
        assert!(
            (a[0] - 0.5 * sc.v_max).abs() < 1e-5 && a[1].abs() < 1e-6,
            "{a:?}"
        );
        assert!((a[2] - sc.p_tmax).abs() < 1e-5);
        assert!((a[3] - 0.25 * sc.v_max).abs() < 1e-5, "{a:?}");
        assert!((a[4] + PI / 2.0).abs() < 1e-6, "{a:?}");
        // A corner of the square is clipped to v_max, not √2 · v_max.
        let c = ActionHead::Xy.to_physical(&sc, [1.0, 1.0, 0.0, 0.0, 0.0]);
        assert!((c[0] - sc.v_max).abs() < 1e-5 && (c[1] - PI / 4.0).abs() < 1e-6);
        // Hover is the middle of tanh's range.
        assert_eq!(ActionHead::Xy.to_physical(&sc, [0.0; ACT_DIM])[0], 0.0);
    }

    #[test]
    fn both_heads_round_trip_through_units() {
        let cfg = Config::default_paper();
        let sc = Scenario::from_config(&cfg);
        for head in [ActionHead::Polar, ActionHead::Xy] {
            for u in [[0.3, -0.7, 0.1, -0.2, 0.9], [-0.5, 0.5, -1.0, 0.6, -0.1]] {
                let a = head.to_physical(&sc, u);
                let back = head.to_physical(&sc, head.to_unit(&cfg, a));
                for k in 0..ACT_DIM {
                    assert!(
                        (a[k] - back[k]).abs() < 1e-3,
                        "{head:?} {u:?}: {a:?} vs {back:?}"
                    );
                }
            }
        }
    }
}
