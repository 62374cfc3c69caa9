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
//! Applied to every observation before it reaches an agent or a replay row, in training and in
//! evaluation alike; the environment and its observation are unchanged.

use crate::config::TrainCfg;
use crate::env::OBS_DIM;

pub use crate::config::Features;

/// Metres per unit of the `offset` entries, and their clamp.
const OFFSET_UNIT_M: f32 = 10.0;
const OFFSET_CLAMP: f32 = 4.0;

impl Features {
    /// The features a validated training config names.
    pub fn of(t: &TrainCfg) -> Features {
        Features::parse(&t.features).unwrap_or(Features::Paper)
    }

    /// The learners' view of one observation.
    #[inline]
    pub fn apply(self, o: &mut [f32; OBS_DIM]) {
        // Observation positions are in units of 100 m.
        let k = 100.0 / OFFSET_UNIT_M;
        let (dx, dy) = ((o[3] - o[0]) * k, (o[4] - o[1]) * k);
        let (a, b) = match self {
            Features::Paper => return,
            Features::Offset => (dx, dy),
            Features::GnOffset => {
                let (er, et) = crate::learn::action_head::gn_frame(o);
                (dx * er[0] + dy * er[1], dx * et[0] + dy * et[1])
            }
        };
        o[2] = a.clamp(-OFFSET_CLAMP, OFFSET_CLAMP);
        o[5] = b.clamp(-OFFSET_CLAMP, OFFSET_CLAMP);
    }

    /// The learners' view of a batch of observations, in place.
    pub fn apply_all(self, obs: &mut [[f32; OBS_DIM]]) {
        if self != Features::Paper {
            obs.iter_mut().for_each(|o| self.apply(o));
        }
    }

    /// The learners' view of a step's observations (next and terminal), in place.
    pub fn apply_step(self, out: &mut crate::env::StepOutput) {
        self.apply_all(&mut out.obs);
        self.apply_all(&mut out.terminal_obs);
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
        Features::Paper.apply(&mut o);
        assert_eq!(o, raw);
        Features::Offset.apply(&mut o);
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
        Features::Offset.apply(&mut far);
        assert_eq!(far[2], 4.0);
    }

    #[test]
    fn gn_offset_features_are_the_offset_in_the_gn_frame() {
        // MUAV 10 m north of the GN, AUAV 2 m further north and 3 m east: 2 m outward (e_r) and
        // 3 m clockwise (−e_t, since e_t = e_r turned +90° points west).
        let mut o = [0.0; OBS_DIM];
        (o[0], o[1], o[3], o[4], o[6], o[7]) = (0.3, 0.6, 0.33, 0.62, 0.3, 0.5);
        Features::GnOffset.apply(&mut o);
        assert!(
            (o[2] - 0.2).abs() < 1e-4 && (o[5] + 0.3).abs() < 1e-4,
            "{o:?}"
        );
    }
}
