//! What the learners see of the observation (`train.features`).
//!
//! * `paper` (MODEL.md §4): the 12 entries as the environment gives them.
//! * `offset` (not in the paper): the two height entries, constant in every scenario (H_M/100 and
//!   H_A/100), are replaced by the AUAV's horizontal offset from the MUAV in units of 10 m,
//!   `clamp((x_A − x_M)/10 m, ±4)` and the same for y. Nothing new is revealed (both positions are
//!   in the observation), but the rate falls by ~12 bit/s/Hz between 0 and 12 m of offset
//!   (line of sight to the IRS is lost), which at the paper's /100 m scale is a difference of 0.12
//!   in two inputs that a ReLU critic resolves slowly. At 10 m per unit, and with the `xy` action
//!   head, the offset after a slot is `offset + (u_A − u_M)`: linear in the inputs.
//!
//! * `gn_offset` (not in the paper): the same offset in the linked GN's frame at the MUAV
//!   (`learn::action_head::gn_frame`): its components along e_r (away from the GN) and e_t. With
//!   the `gn_frame` head the offset after a slot is again `offset + (u_A − u_M)`, and the
//!   same-side rule holds all around the GN for a constant offset with a positive e_r component.
//!
//! * `scenario` (not in the paper; for one policy over many scenarios, `[env_dist]`): the
//!   `gn_offset` entries, and what a scenario distribution changes made visible: the x_A, y_A
//!   entries (the AUAV's position is the MUAV's plus the offset) carry the *next* linked GN of
//!   the tour (a fixed layout's next GN is implied by the current one; a random layout's is not),
//!   and the four energy entries are in units of 10 kJ instead of fractions of the battery
//!   (E_M, E_A, E_Ml, E_Al), so a policy sees the joules it has and what the return home costs
//!   from here, whatever the capacity. The TERM mask and the energy prices read those units
//!   ([`Features::energy_units`]), so mixed batteries in one buffer price and mask each row by
//!   its own joules.
//!
//! * `scenario_clock` (not in the paper): `scenario`, and the link clock in the last entry (E_Al's
//!   place): `(N_u − n mod N_u) / N_u`, the share of the linked GN's N_u slots still to come,
//!   counting the next one (1 right after a switch, 1/N_u in its last slot). A layout's GN
//!   changes every N_u slots (MODEL.md §3.2), but nothing in the observation says when: a
//!   specialist reads it off its energies (a fixed battery spends about the same joules per
//!   slot), a policy over many batteries cannot, so it cannot move toward the next GN before
//!   the switch, and loses the slots after it (the return-guard generalists: 48 invalid slots
//!   within 10 slots of a switch at the canonical point, the specialist 31, the heuristic 14).
//!   E_Al gives way because it is nearly redundant there: both UAVs share P(v) and E_r depends on
//!   the distance home alone, so with the AUAV within 40 m of the MUAV (the offset's clamp),
//!   `E_Al ≈ E_A − (E_M − E_Ml)` is a linear combination of three other entries (off by
//!   E_r's change over the offset, ≤ 40 m · P(v_mee)/v_mee ≈ 350 J). E_A and E_M stay: the
//!   energy prices and the TERM mask read them.
//!
//! * `scenario_frame` (not in the paper): `scenario_clock` with the next GN as its offset from
//!   the MUAV in the linked GN's frame at the MUAV (the `gn_frame` head's), in units of 100 m:
//!   `((l_next − l_M)·e_r, (l_next − l_M)·e_t)/100 m`, where `scenario` gives its position. The
//!   head's outputs are velocities in that frame, so "toward the next GN" is then the direction
//!   of two inputs instead of a rotation by the MUAV's bearing from the GN, which a ReLU network
//!   learns slowly. Moving toward it before the switch is what the clock was for, and the
//!   clock policies still fly 46–53 invalid COMM slots at the canonical point (the heuristic
//!   14), most in the slots right after a switch, 37–100 m from the new GN (37 of 48 for one).
//!
//! Applied to every observation before it reaches an agent or a replay row, in training and in
//! evaluation alike; the environment and its observation are unchanged.

use crate::config::{Config, TrainCfg};
use crate::env::{BatchSpec, OBS_DIM};

/// Joules per unit of the `scenario` features' energy entries.
pub const ENERGY_UNIT_J: f32 = 1.0e4;

/// What the `scenario` features read of an environment besides its observation.
#[derive(Clone, Copy, Debug)]
pub struct EnvInfo<'a> {
    /// The GN tour of its layout.
    pub tour: &'a [[f32; 2]],
    /// Its E_Mmax and E_Amax (J).
    pub e_max: [f32; 2],
    /// The slot index n of the observation (the next slot to be executed; 0 at an episode's
    /// start) and the link switch period N_u (`scenario.n_u`): the link clock.
    pub slot: u32,
    pub n_u: u32,
}

impl<'a> EnvInfo<'a> {
    /// Environment `i` of `spec`, observed before its slot `slot`.
    pub fn of(spec: &'a BatchSpec, i: usize, slot: u32) -> EnvInfo<'a> {
        let p = &spec.params[i];
        EnvInfo {
            tour: spec.layouts.tour(p.layout_id),
            e_max: [p.e_mmax, p.e_amax],
            slot,
            n_u: spec.scenario.n_u,
        }
    }

    /// `scenario_clock`'s last entry: the share of the linked GN's N_u slots still to come.
    pub fn link_clock(&self) -> f32 {
        let n_u = self.n_u.max(1);
        (n_u - self.slot % n_u) as f32 / n_u as f32
    }
}

/// The GN after `g` (observation units, 1/100 m) in `tour`: the tour entry after the one
/// nearest to `g` (the first of equals), cyclically. The GPU computes the same from the slot.
pub fn next_gn(tour: &[[f32; 2]], g: [f32; 2]) -> [f32; 2] {
    let mut best = (0, f32::INFINITY);
    for (j, t) in tour.iter().enumerate() {
        let d = (t[0] * 0.01 - g[0]).abs() + (t[1] * 0.01 - g[1]).abs();
        if d < best.1 {
            best = (j, d);
        }
    }
    let n = tour[(best.0 + 1) % tour.len()];
    [n[0] * 0.01, n[1] * 0.01]
}

pub use crate::config::Features;

/// Metres per unit of the `offset` entries, and their clamp.
const OFFSET_UNIT_M: f32 = 10.0;
const OFFSET_CLAMP: f32 = 4.0;

impl Features {
    /// The features a validated training config names.
    pub fn of(t: &TrainCfg) -> Features {
        Features::parse(&t.features).unwrap_or(Features::Paper)
    }

    /// The learners' view of one observation of the environment `env`.
    #[inline]
    pub fn apply(self, o: &mut [f32; OBS_DIM], env: &EnvInfo<'_>) {
        // Observation positions are in units of 100 m.
        let k = 100.0 / OFFSET_UNIT_M;
        let (dx, dy) = ((o[3] - o[0]) * k, (o[4] - o[1]) * k);
        if self == Features::Paper {
            return;
        }
        // The linked GN's frame at the MUAV, read before any entry moves.
        let (er, et) = crate::learn::action_head::gn_frame(o);
        let (a, b) = match self {
            Features::Paper | Features::Offset => (dx, dy),
            Features::GnOffset
            | Features::Scenario
            | Features::ScenarioClock
            | Features::ScenarioFrame => (dx * er[0] + dy * er[1], dx * et[0] + dy * et[1]),
        };
        o[2] = a.clamp(-OFFSET_CLAMP, OFFSET_CLAMP);
        o[5] = b.clamp(-OFFSET_CLAMP, OFFSET_CLAMP);
        if self.in_joules() {
            [o[3], o[4]] = next_gn(env.tour, [o[6], o[7]]);
            let u = 1.0 / ENERGY_UNIT_J;
            let [em, ea] = env.e_max;
            o[8] *= em * u;
            o[9] *= ea * u;
            o[10] *= em * u;
            o[11] *= ea * u;
        }
        if self.has_clock() {
            o[11] = env.link_clock();
        }
        if self == Features::ScenarioFrame {
            // The next GN relative to the MUAV, along e_r and e_t (units of 100 m, unclamped).
            let (gx, gy) = (o[3] - o[0], o[4] - o[1]);
            o[3] = gx * er[0] + gy * er[1];
            o[4] = gx * et[0] + gy * et[1];
        }
    }

    /// The features with the link clock in o\[11\] (they read each observation's slot index).
    pub fn has_clock(self) -> bool {
        matches!(self, Features::ScenarioClock | Features::ScenarioFrame)
    }

    /// The learners' view of `obs[j]`, the observation of env `first + j` of `spec` before its
    /// slot `slots[j]`, in place.
    pub fn apply_all(
        self,
        spec: &BatchSpec,
        first: usize,
        slots: &[u32],
        obs: &mut [[f32; OBS_DIM]],
    ) {
        if self != Features::Paper {
            debug_assert_eq!(slots.len(), obs.len());
            for (j, (o, &n)) in obs.iter_mut().zip(slots).enumerate() {
                self.apply(o, &EnvInfo::of(spec, first + j, n));
            }
        }
    }

    /// The scenario features (`scenario`, `scenario_clock`, `scenario_frame`): energies in
    /// joules, the next GN;
    /// what a scenario distribution needs.
    pub fn in_joules(self) -> bool {
        matches!(
            self,
            Features::Scenario | Features::ScenarioClock | Features::ScenarioFrame
        )
    }

    /// Joules per unit of the learners' o\[8\] (E_M) and o\[9\] (E_A) entries, which the TERM mask
    /// and the energy prices read: the config's E_Mmax and E_Amax where they are fractions of
    /// the battery, [`ENERGY_UNIT_J`] under `scenario`.
    pub fn energy_units(cfg: &Config) -> [f64; 2] {
        if Features::of(&cfg.train).in_joules() {
            [ENERGY_UNIT_J as f64; 2]
        } else {
            [cfg.scenario.e_mmax, cfg.scenario.e_amax]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_features_replace_the_constant_heights_with_the_auav_offset() {
        let raw = [
            0.1, -0.2, 1.0, 0.13, -0.25, 0.98, 0.5, 0.5, 0.9, 0.8, 0.7, 0.6,
        ];
        let mut o = raw;
        let tour = [[50.0, 50.0]];
        let env = EnvInfo {
            tour: &tour,
            e_max: [35000.0, 15000.0],
            slot: 0,
            n_u: 30,
        };
        Features::Paper.apply(&mut o, &env);
        assert_eq!(o, raw);
        Features::Offset.apply(&mut o, &env);
        // AUAV 3 m east and 5 m south of the MUAV.
        assert!(
            (o[2] - 0.3).abs() < 1e-5 && (o[5] + 0.5).abs() < 1e-5,
            "{o:?}"
        );
        for k in [0, 1, 3, 4, 6, 7, 8, 9, 10, 11] {
            assert_eq!(o[k], raw[k]);
        }
        // 100 m apart: clamped at 40 m.
        let mut far = raw;
        far[3] = 1.1;
        Features::Offset.apply(&mut far, &env);
        assert_eq!(far[2], 4.0);
    }

    #[test]
    fn gn_offset_features_are_the_offset_in_the_gn_frame() {
        // MUAV 10 m north of the GN, AUAV 2 m further north and 3 m east: 2 m outward (e_r) and
        // 3 m clockwise (−e_t, since e_t = e_r turned +90° points west).
        let mut o = [0.0; OBS_DIM];
        (o[0], o[1], o[3], o[4], o[6], o[7]) = (0.3, 0.6, 0.33, 0.62, 0.3, 0.5);
        let tour = [[30.0, 50.0]];
        let env = EnvInfo {
            tour: &tour,
            e_max: [35000.0, 15000.0],
            slot: 0,
            n_u: 30,
        };
        Features::GnOffset.apply(&mut o, &env);
        assert!(
            (o[2] - 0.2).abs() < 1e-4 && (o[5] + 0.3).abs() < 1e-4,
            "{o:?}"
        );
    }

    /// `scenario`: the gn_offset entries, the tour's next GN in place of the AUAV's position
    /// (cyclically after the last), and energies in 10 kJ whatever the capacity.
    #[test]
    fn scenario_features_show_the_next_gn_and_energies_in_joules() {
        let tour = [[30.0, 50.0], [-20.0, 10.0], [80.0, -40.0]];
        let mut o = [0.0; OBS_DIM];
        (o[0], o[1], o[3], o[4], o[6], o[7]) = (0.3, 0.6, 0.33, 0.62, 0.3, 0.5);
        (o[8], o[9], o[10], o[11]) = (0.5, 0.25, 0.4, -0.1);
        let mut gn = o;
        let env = EnvInfo {
            tour: &tour,
            e_max: [40000.0, 8000.0],
            slot: 0,
            n_u: 30,
        };
        Features::GnOffset.apply(&mut gn, &env);
        Features::Scenario.apply(&mut o, &env);
        assert_eq!((o[2], o[5]), (gn[2], gn[5]));
        assert_eq!([o[3], o[4]], [-20.0 * 0.01, 10.0 * 0.01]);
        for (k, want) in [(8, 2.0), (9, 0.2), (10, 1.6), (11, -0.08)] {
            assert!((o[k] - want).abs() < 1e-6, "o[{k}] = {} ≠ {want}", o[k]);
        }
        // The last GN's next is the first.
        (o[6], o[7]) = (0.8, -0.4);
        Features::Scenario.apply(&mut o, &env);
        assert_eq!([o[3], o[4]], [30.0 * 0.01, 50.0 * 0.01]);
    }

    /// `scenario_frame`: `scenario_clock` with the next GN as its offset from the MUAV along the
    /// linked GN's e_r and e_t (units of 100 m); every other entry is `scenario_clock`'s.
    #[test]
    fn scenario_frame_features_give_the_next_gn_in_the_linked_gns_frame() {
        let tour = [[30.0, 50.0], [-20.0, 10.0], [80.0, -40.0]];
        let mut raw = [0.0; OBS_DIM];
        // The MUAV 10 m east of the linked GN (30, 50): e_r = +x, e_t = +y.
        (raw[0], raw[1], raw[3], raw[4], raw[6], raw[7]) = (0.4, 0.5, 0.43, 0.52, 0.3, 0.5);
        (raw[8], raw[9], raw[10], raw[11]) = (0.5, 0.25, 0.4, -0.1);
        let env = EnvInfo {
            tour: &tour,
            e_max: [40000.0, 8000.0],
            slot: 7,
            n_u: 30,
        };
        let (mut f, mut c) = (raw, raw);
        Features::ScenarioFrame.apply(&mut f, &env);
        Features::ScenarioClock.apply(&mut c, &env);
        // The next GN (-20, 10) is 60 m west and 40 m south of the MUAV (40, 50).
        assert!(
            (f[3] + 0.6).abs() < 1e-6 && (f[4] + 0.4).abs() < 1e-6,
            "{f:?}"
        );
        for k in (0..OBS_DIM).filter(|k| ![3, 4].contains(k)) {
            assert_eq!(f[k], c[k], "o[{k}]");
        }
        // The MUAV 10 m north of the GN: e_r = +y, e_t = −x; the same GN, turned.
        (raw[0], raw[1]) = (0.3, 0.6);
        let mut f = raw;
        Features::ScenarioFrame.apply(&mut f, &env);
        // Offset (−50 m, −50 m): along e_r −0.5, along e_t +0.5.
        assert!(
            (f[3] + 0.5).abs() < 1e-6 && (f[4] - 0.5).abs() < 1e-6,
            "{f:?}"
        );
        assert!(Features::ScenarioFrame.has_clock() && Features::ScenarioFrame.in_joules());
    }

    /// `scenario_clock`: `scenario` with the link clock in o[11], counting down from 1 right
    /// after each switch to 1/N_u in the linked GN's last slot.
    #[test]
    fn scenario_clock_features_count_down_the_linked_gns_slots() {
        let tour = [[30.0, 50.0], [-20.0, 10.0], [80.0, -40.0]];
        let mut raw = [0.0; OBS_DIM];
        (raw[0], raw[1], raw[3], raw[4], raw[6], raw[7]) = (0.3, 0.6, 0.33, 0.62, 0.3, 0.5);
        (raw[8], raw[9], raw[10], raw[11]) = (0.5, 0.25, 0.4, -0.1);
        for (slot, want) in [
            (0, 1.0),
            (1, 29.0 / 30.0),
            (29, 1.0 / 30.0),
            (30, 1.0),
            (95, 25.0 / 30.0),
        ] {
            let env = EnvInfo {
                tour: &tour,
                e_max: [40000.0, 8000.0],
                slot,
                n_u: 30,
            };
            let (mut o, mut s) = (raw, raw);
            Features::ScenarioClock.apply(&mut o, &env);
            Features::Scenario.apply(&mut s, &env);
            assert!(
                (o[11] - want).abs() < 1e-6,
                "slot {slot}: {} ≠ {want}",
                o[11]
            );
            assert_eq!(
                o[..11],
                s[..11],
                "slot {slot}: the other entries are scenario's"
            );
        }
    }
}
