//! The random baseline: a uniformly random available option (TERM only once E_M ≤ E_th, the
//! masking rule of MODEL.md §6) and uniformly random actions u ∈ [−1, 1]⁵. Always draws exactly six
//! numbers per decision, so CPU and GPU streams stay in lockstep.

use crate::env::{actions_from_unit, EnvParams, EnvState, ACT_DIM, CHARGE, COMM, TERM};
use crate::rng::Pcg32;
use crate::scenario::Scenario;

#[inline(always)]
pub fn act(sc: &Scenario, _p: &EnvParams, s: &EnvState, rng: &mut Pcg32) -> (u32, [f32; ACT_DIM]) {
    let pick = rng.uniform();
    let option = if sc.charging == 0 {
        COMM
    } else if s.em <= sc.e_th {
        [CHARGE, COMM, TERM][((pick * 3.0) as usize).min(2)]
    } else if pick < 0.5 {
        CHARGE
    } else {
        COMM
    };
    let mut u = [0.0f32; ACT_DIM];
    for x in u.iter_mut() {
        *x = rng.symmetric();
    }
    (option, actions_from_unit(sc, u))
}
