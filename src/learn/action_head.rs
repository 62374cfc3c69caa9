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
//! * `gn_frame` (not in the paper): the `xy` head's vectors in the linked GN's frame at the MUAV,
//!   u = (ur_M, ut_M, p_t, ur_A, ut_A) along e_r = unit(l_M − l_Gk) (away from the GN) and
//!   e_t = e_r turned +90°; both UAVs use the MUAV's frame, so equal outputs keep their offset.
//!   Flying to the GN is the constant u_r = −1, and circling it (at v_eco ≈ 10.2 m/s, which costs
//!   P(v_eco) = 126 W against a hover's 168.5 W) is a constant u_t. The `xy` head must rotate its
//!   output with the position to circle, so its policies learned to hover (RESULTS.md). The frame
//!   is read from the observation the agents see; directly above the GN it is the world frame.

use crate::config::{Config, TrainCfg};
use crate::env::{ACT_DIM, OBS_DIM};
use crate::scenario::Scenario;
use std::f32::consts::PI;

pub use crate::config::ActionHead;

impl ActionHead {
    /// The head a validated training config names.
    pub fn of(t: &TrainCfg) -> ActionHead {
        ActionHead::parse(&t.action_head).unwrap_or(ActionHead::Polar)
    }

    /// Components that are headings and wrap around under noise (u and u ± 2 are one heading).
    pub fn wraps(self) -> [bool; ACT_DIM] {
        match self {
            ActionHead::Polar => [false, true, false, false, true],
            ActionHead::Xy | ActionHead::GnFrame => [false; ACT_DIM],
        }
    }

    /// Physical actions (v_M, az_M, p_t, v_A, az_A) of unit outputs u, decided at the
    /// (learners' view of the) observation `o`.
    #[inline]
    pub fn to_physical(
        self,
        sc: &Scenario,
        u: [f32; ACT_DIM],
        o: &[f32; OBS_DIM],
    ) -> [f32; ACT_DIM] {
        let world = |x: f32, y: f32| match self {
            ActionHead::GnFrame => {
                let (er, et) = gn_frame(o);
                (x * er[0] + y * et[0], x * er[1] + y * et[1])
            }
            _ => (x, y),
        };
        match self {
            ActionHead::Polar => crate::env::actions_from_unit(sc, u),
            ActionHead::Xy | ActionHead::GnFrame => {
                let (xm, ym) = world(u[0], u[1]);
                let (xa, ya) = world(u[3], u[4]);
                let (v_m, az_m) = polar_of(xm, ym, sc.v_max);
                let (v_a, az_a) = polar_of(xa, ya, sc.v_max);
                [v_m, az_m, (u[2] + 1.0) * 0.5 * sc.p_tmax, v_a, az_a]
            }
        }
    }

    /// Unit outputs that reproduce physical actions at observation `o` (the inverse of
    /// [`Self::to_physical`] on its range; used by the teacher-aided recipe's demonstrations).
    pub fn to_unit(self, cfg: &Config, a: [f32; ACT_DIM], o: &[f32; OBS_DIM]) -> [f32; ACT_DIM] {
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
            ActionHead::Xy | ActionHead::GnFrame => {
                let (er, et) = match self {
                    ActionHead::GnFrame => gn_frame(o),
                    _ => ([1.0, 0.0], [0.0, 1.0]),
                };
                // World vector → components along the frame's axes.
                let local = |s: f32, az: f32| {
                    let (x, y) = (s * az.cos(), s * az.sin());
                    (x * er[0] + y * er[1], x * et[0] + y * et[1])
                };
                let (m0, m1) = local((a[0] / vm).clamp(0.0, 1.0), a[1]);
                let (a0, a1) = local((a[3] / vm).clamp(0.0, 1.0), a[4]);
                [m0, m1, p, a0, a1]
            }
        }
    }
}

/// The linked GN's frame at the MUAV, read from an observation (positions in units of 100 m):
/// e_r = unit(l_M − l_Gk), pointing away from the GN, and e_t = e_r turned +90°. Directly above
/// the GN (closer than 1 mm) it is the world frame.
#[inline]
pub fn gn_frame(o: &[f32; OBS_DIM]) -> ([f32; 2], [f32; 2]) {
    let (dx, dy) = (o[0] - o[6], o[1] - o[7]);
    let r = (dx * dx + dy * dy).sqrt();
    let er = if r > 1e-5 {
        [dx / r, dy / r]
    } else {
        [1.0, 0.0]
    };
    (er, [-er[1], er[0]])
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
        let o = [0.0; OBS_DIM];
        let a = ActionHead::Xy.to_physical(&sc, [0.5, 0.0, 1.0, 0.0, -0.25], &o);
        assert!(
            (a[0] - 0.5 * sc.v_max).abs() < 1e-5 && a[1].abs() < 1e-6,
            "{a:?}"
        );
        assert!((a[2] - sc.p_tmax).abs() < 1e-5);
        assert!((a[3] - 0.25 * sc.v_max).abs() < 1e-5, "{a:?}");
        assert!((a[4] + PI / 2.0).abs() < 1e-6, "{a:?}");
        // A corner of the square is clipped to v_max, not √2 · v_max.
        let c = ActionHead::Xy.to_physical(&sc, [1.0, 1.0, 0.0, 0.0, 0.0], &o);
        assert!((c[0] - sc.v_max).abs() < 1e-5 && (c[1] - PI / 4.0).abs() < 1e-6);
        // Hover is the middle of tanh's range.
        assert_eq!(ActionHead::Xy.to_physical(&sc, [0.0; ACT_DIM], &o)[0], 0.0);
    }

    #[test]
    fn both_heads_round_trip_through_units() {
        let cfg = Config::default_paper();
        let sc = Scenario::from_config(&cfg);
        let mut o = [0.0; OBS_DIM];
        (o[0], o[1], o[6], o[7]) = (0.1, -0.3, 0.4, 0.2);
        for head in [ActionHead::Polar, ActionHead::Xy, ActionHead::GnFrame] {
            for u in [[0.3, -0.7, 0.1, -0.2, 0.9], [-0.5, 0.5, -1.0, 0.6, -0.1]] {
                let a = head.to_physical(&sc, u, &o);
                let back = head.to_physical(&sc, head.to_unit(&cfg, a, &o), &o);
                for k in 0..ACT_DIM {
                    assert!(
                        (a[k] - back[k]).abs() < 1e-3,
                        "{head:?} {u:?}: {a:?} vs {back:?}"
                    );
                }
            }
        }
    }

    /// Rotates a point about the origin (used to place the MUAV around a GN).
    fn at_angle(r: f32, th: f32) -> [f32; OBS_DIM] {
        let mut o = [0.0; OBS_DIM];
        (o[0], o[1], o[6], o[7]) = (0.2 + r * th.cos(), -0.1 + r * th.sin(), 0.2, -0.1);
        o
    }

    #[test]
    fn gn_frame_head_flies_toward_the_gn_and_around_it() {
        let cfg = Config::default_paper();
        let sc = Scenario::from_config(&cfg);
        for th in [0.0f32, 1.0, 2.5, -2.0] {
            let o = at_angle(0.3, th);
            // u_r = −1: straight at the GN at v_max, for both UAVs.
            let a = ActionHead::GnFrame.to_physical(&sc, [-1.0, 0.0, 0.0, -1.0, 0.0], &o);
            let to_gn = (o[7] - o[1]).atan2(o[6] - o[0]);
            let d = |x: f32| (x - to_gn + PI).rem_euclid(2.0 * PI) - PI;
            assert!(
                (a[0] - sc.v_max).abs() < 1e-4 && d(a[1]).abs() < 1e-5,
                "{th}: {a:?}"
            );
            assert!(
                (a[3] - sc.v_max).abs() < 1e-4 && d(a[4]).abs() < 1e-5,
                "{th}: {a:?}"
            );
            // u_t > 0: perpendicular to the GN's direction, counter-clockwise about it.
            let c = ActionHead::GnFrame.to_physical(&sc, [0.0, 0.5, 0.0, 0.0, 0.5], &o);
            assert!((c[0] - 0.5 * sc.v_max).abs() < 1e-4, "{c:?}");
            assert!(d(c[1] - PI / 2.0 - PI).abs() < 1e-5, "{th}: {c:?}");
            assert_eq!(c[1], c[4], "both UAVs fly the MUAV's frame");
        }
        // Directly above the GN the frame is the world's.
        let mut top = [0.0; OBS_DIM];
        (top[0], top[1], top[6], top[7]) = (0.2, -0.1, 0.2, -0.1);
        let x = ActionHead::GnFrame.to_physical(&sc, [0.5, 0.0, 0.0, 0.0, 0.5], &top);
        let y = ActionHead::Xy.to_physical(&sc, [0.5, 0.0, 0.0, 0.0, 0.5], &top);
        assert_eq!(x, y);
    }

    #[test]
    fn a_constant_tangential_gn_frame_action_circles_the_gn() {
        // The slot's kinematics (MODEL.md §3) under a constant output u_t = 0.51 (≈ v_eco) and a
        // small inward u_r: the MUAV stays 5–15 m from the GN for a whole link period.
        let cfg = Config::default_paper();
        let sc = Scenario::from_config(&cfg);
        let mut o = at_angle(0.1, 0.3);
        let dist =
            |o: &[f32; OBS_DIM]| 100.0 * ((o[0] - o[6]).powi(2) + (o[1] - o[7]).powi(2)).sqrt();
        let mut turned = 0.0f32;
        let mut prev = (o[1] - o[7]).atan2(o[0] - o[6]);
        for _ in 0..30 {
            let a = ActionHead::GnFrame.to_physical(&sc, [-0.13, 0.51, 0.0, -0.13, 0.51], &o);
            o[0] += a[0] * sc.dt * a[1].cos() / 100.0;
            o[1] += a[0] * sc.dt * a[1].sin() / 100.0;
            let r = dist(&o);
            assert!((5.0..15.0).contains(&r), "{r} m from the GN");
            let th = (o[1] - o[7]).atan2(o[0] - o[6]);
            turned += (th - prev + PI).rem_euclid(2.0 * PI) - PI;
            prev = th;
        }
        assert!(turned > 2.0 * PI, "turned {turned} rad in 30 slots");
    }
}
