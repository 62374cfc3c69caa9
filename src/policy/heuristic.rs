//! The hand-written planner — the baseline every learned policy must beat.
//!
//! * **Where to fly.** The link schedule is known: GN `tour[(n / N_u) mod K]` for slot n. During a
//!   window the MUAV flies into the linked GN's coverage disc (radius l_min, less a margin) by the
//!   shortest way, then crosses it toward the *exit point*: the disc point nearest to the next
//!   GN, so the next transit is as short as it can be. Path loss to the GN barely changes across
//!   the disc (≈ 0.4 dB at 24 m off-centre), so nothing is lost by waiting at the exit.
//! * **Energy.** P(v) is lowest near v_eco ≈ 10.2 m/s, not at hover: inside the disc the UAVs
//!   move at v_eco and, once at the exit point, dither between it and a point v_eco·δ further in
//!   (126 W instead of 168.5 W for hovering). Transit runs at v_max.
//! * **The AUAV** rides with the MUAV: co-located in P2 (d_MA = H_M − H_A, the best α_MR, and
//!   y_M = y_A satisfies the P2 same-side rule), 0.3 m toward the far side of the GN in P1, where
//!   the rule is strict.
//! * **Transmit power**: always p_tmax (the rate gain outweighs the 5 J/slot it costs).
//! * **Charging** (P2) in bursts: charge when the AUAV can take a full transfer without hitting
//!   E_Amax and the transfer raises min(slots the MUAV can afford, slots the AUAV can afford) —
//!   the smaller of the two ends the episode, so charging pays exactly when it lifts it. When the
//!   battery is small (E_Amax close to one transfer) it charges what fits, just before the AUAV
//!   would have to turn home.
//! * **Termination** just in time: TERM when the planned COMM slot would leave either UAV with
//!   conditional leftover energy E_l ≤ 0 (in P1 the environment's safety rule does it).

use crate::env::slot::leftover;
use crate::env::{flags, EnvParams, EnvState, LayoutTable, ACT_DIM, CHARGE, COMM, TERM};
use crate::fastmath;
use crate::physics::propulsion_power;
use crate::scenario::Scenario;

/// Stay this far inside the coverage disc [m].
const DISC_MARGIN: f32 = 1.0;
/// P1: the AUAV sits this far beyond the MUAV, away from the GN, so the same-side rule holds.
const P1_SIDE_OFFSET: f32 = 0.3;
/// Charge before a full transfer fits once the AUAV can afford fewer than this many more slots.
const CHARGE_RESERVE_SLOTS: f32 = 4.0;
/// Energy kept in hand when deciding to terminate or charge [J] (covers f32 rounding).
const ENERGY_MARGIN: f32 = 1.0;

/// Velocity (speed, heading) that moves from `from` toward `to`, at most `vmax`, in one slot.
#[inline(always)]
pub(crate) fn steer(sc: &Scenario, from: [f32; 2], to: [f32; 2], vmax: f32) -> (f32, f32) {
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let d = (dx * dx + dy * dy).sqrt();
    if d == 0.0 {
        return (0.0, 0.0);
    }
    ((d / sc.dt).min(vmax), fastmath::atan2(dy, dx))
}

#[inline(always)]
fn advance(sc: &Scenario, from: [f32; 2], v: f32, az: f32) -> [f32; 2] {
    // fastmath, as the shader's `advance`: std's sin/cos are ~1 ulp away, enough to flip the
    // heuristic's millimetre thresholds and split the CPU and GPU episodes.
    let (s, c) = fastmath::sin_cos(az);
    [from[0] + v * sc.dt * c, from[1] + v * sc.dt * s]
}

/// Where the MUAV leaves GN `g`'s disc for `g_next`: `DISC_MARGIN` inside the coverage radius,
/// on the line to the next GN. A function of the layout alone, so the GPU reads it from the
/// layout table as computed here (its division and square root may differ in the last bit).
#[inline(always)]
pub fn exit_point(sc: &Scenario, g: [f32; 2], g_next: [f32; 2]) -> [f32; 2] {
    let r_in = (sc.l_min - DISC_MARGIN).max(0.0);
    let (ux, uy) = (g_next[0] - g[0], g_next[1] - g[1]);
    let un = (ux * ux + uy * uy).sqrt();
    if un > 0.0 {
        [g[0] + r_in * ux / un, g[1] + r_in * uy / un]
    } else {
        g
    }
}

/// Where the MUAV wants to be at the end of this slot.
#[inline(always)]
fn muav_target(sc: &Scenario, layouts: &LayoutTable, p: &EnvParams, s: &EnvState) -> [f32; 2] {
    let g = layouts.linked(sc, p.layout_id, s.slot);
    let g_next = layouts.linked(sc, p.layout_id, s.slot + sc.n_u - s.slot % sc.n_u);
    let exit = exit_point(sc, g, g_next);
    let r_in = (sc.l_min - DISC_MARGIN).max(0.0);
    let m = [s.xm, s.ym];
    let (gx, gy) = (m[0] - g[0], m[1] - g[1]);
    let dg = (gx * gx + gy * gy).sqrt();
    let step_max = sc.v_max * sc.dt;
    // The exit point lies on the circle of radius r_in, so a MUAV parked there has dg = r_in to
    // the last bit, and `dg > r_in` alone would be decided by rounding (1 ulp apart on CPU and
    // GPU). The millimetre of hysteresis makes "at the exit" count as inside.
    if dg > r_in + 1e-3 {
        // Outside the disc: shortest way in (toward the GN), at most v_max.
        let go = (dg - r_in + 1e-3).min(step_max);
        return [m[0] - gx / dg * go, m[1] - gy / dg * go];
    }
    let (ex, ey) = (exit[0] - m[0], exit[1] - m[1]);
    let de = (ex * ex + ey * ey).sqrt();
    let step_eco = sc.v_eco * sc.dt;
    // A target within reach is the point itself, not `m + e/|e|·|e|`: that round trip cancels to
    // a few ulp of a millimetre step, enough for the GPU's last-bit division to turn the heading.
    if de > 1e-3 {
        // Toward the exit at (at most) the minimum-power speed.
        if de <= step_eco {
            exit
        } else {
            [m[0] + ex / de * step_eco, m[1] + ey / de * step_eco]
        }
    } else if dg > 1e-3 {
        // At the exit: step inward, to come back next slot (cheaper than hovering).
        if dg <= step_eco {
            g
        } else {
            [m[0] - gx / dg * step_eco, m[1] - gy / dg * step_eco]
        }
    } else {
        m
    }
}

/// The heuristic decision for one environment: (option, physical actions).
#[inline(always)]
pub fn act(
    sc: &Scenario,
    layouts: &LayoutTable,
    p: &EnvParams,
    s: &EnvState,
) -> (u32, [f32; ACT_DIM]) {
    if s.flags & flags::RETURNING != 0 {
        return (TERM, [0.0; ACT_DIM]);
    }
    let m = [s.xm, s.ym];
    let a = [s.xa, s.ya];
    let tm = muav_target(sc, layouts, p, s);
    let (v_m, az_m) = steer(sc, m, tm, sc.v_max);
    let nm = advance(sc, m, v_m, az_m);
    let g = layouts.linked(sc, p.layout_id, s.slot);
    let ta = if sc.charging == 0 {
        let away = if g[1] >= nm[1] { -1.0 } else { 1.0 };
        [nm[0], nm[1] + away * P1_SIDE_OFFSET]
    } else {
        nm
    };
    let (v_a, az_a) = if sc.charging != 0 && m == a {
        (v_m, az_m) // identical motion keeps them bit-for-bit co-located
    } else {
        steer(sc, a, ta, sc.v_max)
    };
    let na = advance(sc, a, v_a, az_a);
    let action = [v_m, az_m, sc.p_tmax, v_a, az_a];
    if sc.charging == 0 {
        return (COMM, action);
    }

    (
        plan_option(sc, p, s, &action, nm, na, ENERGY_MARGIN),
        action,
    )
}

/// The heuristic's option rule (P2) for a planned COMM action whose slot would end at `nm`, `na`:
/// TERM just in time (keeping `term_margin` joules of leftover energy in hand), CHARGE in bursts
/// when that lifts the bottleneck UAV, else COMM. Also the teacher's option rule
/// (`policy::teacher`), with a wider margin.
#[inline(always)]
pub fn plan_option(
    sc: &Scenario,
    p: &EnvParams,
    s: &EnvState,
    action: &[f32; ACT_DIM],
    nm: [f32; 2],
    na: [f32; 2],
    term_margin: f32,
) -> u32 {
    let (v_m, v_a) = (action[0], action[3]);
    // Terminate just in time: would the planned COMM slot leave a UAV unable to return?
    let em_next = s.em - sc.dt * (propulsion_power(sc, v_m) + action[2]);
    let ea_next = s.ea - sc.dt * propulsion_power(sc, v_a);
    if leftover(sc, nm[0], nm[1], em_next) <= term_margin
        || leftover(sc, na[0], na[1], ea_next) <= term_margin
    {
        return TERM;
    }

    // Charge in bursts when it moves energy to the bottleneck UAV.
    let (dx, dy) = (s.xa - s.xm, s.ya - s.ym);
    let d_h = (dx * dx + dy * dy).sqrt();
    if d_h <= 2.0 * sc.step_mee {
        let speed = d_h / (2.0 * sc.dt);
        let move_cost = sc.dt * propulsion_power(sc, speed);
        let room = p.e_amax - s.ea >= sc.harvest - move_cost;
        let lm = leftover(sc, s.xm, s.ym, s.em);
        let la = leftover(sc, s.xa, s.ya, s.ea);
        let lm_after = lm - sc.charge_cost - move_cost;
        let ea_after = (s.ea - move_cost + sc.harvest).min(p.e_amax);
        let la_after = la + (ea_after - s.ea);
        // Slots each UAV could still fly at cruise cost; the smaller one ends the episode.
        let cost_m = sc.dt * (propulsion_power(sc, sc.v_eco) + sc.p_tmax);
        let cost_a = sc.dt * propulsion_power(sc, sc.v_eco);
        let before = (lm / cost_m).min(la / cost_a);
        let after = (lm_after / cost_m).min(la_after / cost_a);
        // Wait for room for a full transfer unless the AUAV is about to be forced home.
        // (A wider TERM margin moves the urgency threshold up with it; the heuristic adds 0.)
        let urgent = la < CHARGE_RESERVE_SLOTS * cost_a + (term_margin - ENERGY_MARGIN);
        if (room || urgent) && lm_after > term_margin.max(ENERGY_MARGIN) && after > before {
            return CHARGE;
        }
    }
    COMM
}
