//! The teacher (`airis rollout --policy teacher`): the policy that the learners' aids —
//! demonstrations, behaviour cloning and DAgger-style relabelling, none of them in the paper and
//! all off by default — imitate.
//!
//! The teacher is built to be *imitable* by the paper's networks, which see only the 12-dim
//! observation, rather than to be the best planner (that is `policy::heuristic`):
//! * Its COMM action is a function of the UAVs' positions, the linked GN and the next GN of the
//!   tour. On one layout the next GN is a function of the linked one, which the observation
//!   holds, so a network trained on that layout can learn it.
//! * Every operating point keeps a margin from the rule's discontinuities, so a network's small
//!   errors do not flip a decision. The MUAV dithers (at v_eco, cheaper than hovering) in y
//!   between two points v_eco·δ apart around a *work point* `REACH` metres from the linked GN
//!   toward the next one (short transits, like the heuristic's exit point) and at least
//!   `STANDOFF` metres off the GN's y, so it never crosses the GN's y. The AUAV tracks the MUAV's
//!   next position `SIDE_OFFSET` further out.
//!   The P2 same-side rule then holds with a margin of `SIDE_OFFSET` instead of with equality, as
//!   it does for the heuristic's exactly co-located UAVs, where any error makes half the slots
//!   invalid.
//! * Options follow the heuristic's rule (`heuristic::plan_option`), but TERM is chosen
//!   `TERM_MARGIN` joules early, because a learned option policy that terminates one slot late
//!   crashes.

use crate::env::{EnvParams, EnvState, LayoutTable, ACT_DIM, COMM};
use crate::fastmath;
use crate::policy::heuristic::{plan_option, steer};
use crate::scenario::Scenario;

/// The MUAV's mean distance from the linked GN \[m\] (l_min = 25 m; the dither adds v_eco·δ/2).
pub const REACH: f32 = 19.0;
/// ... of which at least this much in y \[m\], so the MUAV never crosses the GN's y.
pub const STANDOFF: f32 = 8.0;
/// The AUAV sits this far beyond the MUAV, away from the GN, in y \[m\].
pub const SIDE_OFFSET: f32 = 1.0;
/// TERM is chosen while both UAVs still have this much conditional leftover energy \[J\]
/// (about five slots of flight).
pub const TERM_MARGIN: f32 = 400.0;

/// Where a UAV flying at `v`, heading `az`, is after one slot (with the shaders' sin_cos).
fn advance(sc: &Scenario, from: [f32; 2], v: f32, az: f32) -> [f32; 2] {
    let (s, c) = fastmath::sin_cos(az);
    [from[0] + v * sc.dt * c, from[1] + v * sc.dt * s]
}

/// The teacher's COMM action (physical units) and the UAVs' planned end-of-slot positions, from
/// both positions, the linked GN `gn` and the next GN of the tour `next`.
pub fn comm_action(
    sc: &Scenario,
    gn: [f32; 2],
    next: [f32; 2],
    m: [f32; 2],
    a: [f32; 2],
) -> ([f32; ACT_DIM], [f32; 2], [f32; 2]) {
    let w = work_point(gn, next);
    // The side of the GN (in y) the UAVs work on; the AUAV stays beyond the MUAV on it.
    let side = if w[1] >= gn[1] { 1.0 } else { -1.0 };
    let half = 0.5 * sc.v_eco * sc.dt;
    // Toggle between the dither points on either side of the line y = w_y: from the GN side
    // to the outer point, from the outer side (or the line) to the inner one.
    let inner = (m[1] - w[1]) * side < 0.0;
    let target = [w[0], w[1] + if inner { side * half } else { -side * half }];
    let (v_m, az_m) = steer(sc, m, target, sc.v_max);
    let nm = advance(sc, m, v_m, az_m);
    // Beyond the MUAV away from the GN: on the work side, or (arriving from the other side of the
    // GN's y) on that side until the MUAV crosses it.
    let a_side = if (nm[1] - gn[1]) * side < 0.0 {
        -side
    } else {
        side
    };
    let (v_a, az_a) = steer(sc, a, [nm[0], nm[1] + a_side * SIDE_OFFSET], sc.v_max);
    let na = advance(sc, a, v_a, az_a);
    ([v_m, az_m, sc.p_tmax, v_a, az_a], nm, na)
}

/// Where the MUAV dithers while linked to `gn`: `REACH` metres from it toward the next GN (so the
/// next transit is short), but at least `STANDOFF` metres off the GN's y (the same-side margin).
pub fn work_point(gn: [f32; 2], next: [f32; 2]) -> [f32; 2] {
    let (ux, uy) = (next[0] - gn[0], next[1] - gn[1]);
    let un = (ux * ux + uy * uy).sqrt();
    let (ux, uy) = if un > 0.0 {
        (ux / un, uy / un)
    } else {
        (0.0, -gn[1].signum())
    };
    let (mut dx, mut dy) = (REACH * ux, REACH * uy);
    if dy.abs() < STANDOFF {
        // Toward y = 0 when the next GN gives no preference; x keeps the distance REACH.
        let sy = if uy != 0.0 {
            uy.signum()
        } else if gn[1] >= 0.0 {
            -1.0
        } else {
            1.0
        };
        dy = sy * STANDOFF;
        dx = ux.signum() * (REACH * REACH - STANDOFF * STANDOFF).sqrt();
    }
    [gn[0] + dx, gn[1] + dy]
}

/// The teacher's decision for one environment: (option, physical COMM actions).
pub fn act(
    sc: &Scenario,
    layouts: &LayoutTable,
    p: &EnvParams,
    s: &EnvState,
) -> (u32, [f32; ACT_DIM]) {
    let gn = layouts.linked(sc, p.layout_id, s.slot);
    let next = layouts.linked(sc, p.layout_id, s.slot + sc.n_u - s.slot % sc.n_u);
    let (action, nm, na) = comm_action(sc, gn, next, [s.xm, s.ym], [s.xa, s.ya]);
    if sc.charging == 0 {
        return (COMM, action);
    }
    (plan_option(sc, p, s, &action, nm, na, TERM_MARGIN), action)
}
