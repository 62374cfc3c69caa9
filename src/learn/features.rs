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
}

impl<'a> EnvInfo<'a> {
    /// Environment `i` of `spec`.
    pub fn of(spec: &'a BatchSpec, i: usize) -> EnvInfo<'a> {
        let p = &spec.params[i];
        EnvInfo {
            tour: spec.layouts.tour(p.layout_id),
            e_max: [p.e_mmax, p.e_amax],
        }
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
        let (a, b) = match self {
            Features::Paper => return,
            Features::Offset => (dx, dy),
            Features::GnOffset | Features::Scenario => {
                let (er, et) = crate::learn::action_head::gn_frame(o);
                (dx * er[0] + dy * er[1], dx * et[0] + dy * et[1])
            }
        };
        o[2] = a.clamp(-OFFSET_CLAMP, OFFSET_CLAMP);
        o[5] = b.clamp(-OFFSET_CLAMP, OFFSET_CLAMP);
        if self == Features::Scenario {
            [o[3], o[4]] = next_gn(env.tour, [o[6], o[7]]);
            let u = 1.0 / ENERGY_UNIT_J;
            let [em, ea] = env.e_max;
            o[8] *= em * u;
            o[9] *= ea * u;
            o[10] *= em * u;
            o[11] *= ea * u;
        }
    }

    /// The learners' view of `obs[j]`, the observation of env `first + j` of `spec`, in place.
    pub fn apply_all(self, spec: &BatchSpec, first: usize, obs: &mut [[f32; OBS_DIM]]) {
        if self != Features::Paper {
            for (j, o) in obs.iter_mut().enumerate() {
                self.apply(o, &EnvInfo::of(spec, first + j));
            }
        }
    }

    /// The learners' view of a step's observations (next and terminal) of the batch `spec`.
    pub fn apply_step(self, spec: &BatchSpec, out: &mut crate::env::StepOutput) {
        self.apply_all(spec, 0, &mut out.obs);
        self.apply_all(spec, 0, &mut out.terminal_obs);
    }

    /// Joules per unit of the learners' o\[8\] (E_M) and o\[9\] (E_A) entries, which the TERM mask
    /// and the energy prices read: the config's E_Mmax and E_Amax where they are fractions of
    /// the battery, [`ENERGY_UNIT_J`] under `scenario`.
    pub fn energy_units(cfg: &Config) -> [f64; 2] {
        match Features::of(&cfg.train) {
            Features::Scenario => [ENERGY_UNIT_J as f64; 2],
            _ => [cfg.scenario.e_mmax, cfg.scenario.e_amax],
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
}
