//! One slot of one environment (MODEL.md §3–5): the CPU backend's kernel and the reference that
//! `shaders/slot.wgsl` mirrors. [`step_env`] is the pure transition (state and inputs in, the next
//! state and what happened out; an episode that ends stays in its terminal state); [`step`] wraps
//! it with the auto-reset of the step contract, as gymnax's `step` wraps `step_env`, and as the
//! WGSL kernels (`shaders/kernels.wgsl`) wrap theirs.

use super::{
    flags, EnvParams, EnvState, EpisodeMetrics, LayoutTable, SlotTrace, ACT_DIM, CHARGE, COMM,
    OBS_DIM, TERM,
};
use crate::fastmath;
use crate::physics::{self, LinkGeometry};
use crate::scenario::Scenario;

/// What one slot did (the transition's output besides the next state).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlotResult {
    pub reward: f32,
    pub reward_option: f32,
    pub rate: f32,
    pub done: bool,
    /// The episode ended with a battery at or below 0 (else both UAVs landed).
    pub crashed: bool,
    pub valid: bool,
    /// The option executed.
    pub option: u32,
    pub trace: SlotTrace,
}

/// One slot of the step contract (after any auto-reset).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlotOut {
    pub result: SlotResult,
    /// The next decision's observation (the next episode's first where `result.done`).
    pub obs: [f32; OBS_DIM],
    /// Meaningful where `result.done`.
    pub terminal_obs: [f32; OBS_DIM],
    /// Meaningful where `result.done`.
    pub episode: EpisodeMetrics,
}

/// Conditional leftover energy E_l = E − E_r(‖l − l_C‖).
#[inline(always)]
pub fn leftover(sc: &Scenario, x: f32, y: f32, e: f32) -> f32 {
    let (dx, dy) = (x - sc.station_x, y - sc.station_y);
    e - physics::return_energy(sc, (dx * dx + dy * dy).sqrt())
}

/// The 12-dimensional observation of MODEL.md §4 (shared by both agents and the critic).
#[inline(always)]
pub fn observe(
    sc: &Scenario,
    layouts: &LayoutTable,
    p: &EnvParams,
    s: &EnvState,
) -> [f32; OBS_DIM] {
    let g = layouts.linked(sc, p.layout_id, s.slot);
    [
        s.xm * 0.01,
        s.ym * 0.01,
        sc.h_m * 0.01,
        s.xa * 0.01,
        s.ya * 0.01,
        sc.h_a * 0.01,
        g[0] * 0.01,
        g[1] * 0.01,
        s.em / p.e_mmax,
        s.ea / p.e_amax,
        leftover(sc, s.xm, s.ym, s.em) / p.e_mmax,
        leftover(sc, s.xa, s.ya, s.ea) / p.e_amax,
    ]
}

/// A UAV's move toward the station under TERM: `min(v_mee δ, remaining)` metres.
/// Returns (x, y, energy, landed, speed).
#[inline(always)]
fn return_move(sc: &Scenario, x: f32, y: f32, e: f32, landed: bool) -> (f32, f32, f32, bool, f32) {
    if landed {
        return (x, y, e, true, 0.0);
    }
    let (dx, dy) = (sc.station_x - x, sc.station_y - y);
    let d = (dx * dx + dy * dy).sqrt();
    if d <= sc.step_mee {
        // Arrives this slot; a UAV already at the station has landed and pays nothing.
        let speed = d / sc.dt;
        let cost = if d > 0.0 {
            sc.dt * physics::propulsion_power(sc, speed)
        } else {
            0.0
        };
        (sc.station_x, sc.station_y, e - cost, true, speed)
    } else {
        let f = sc.step_mee / d;
        (x + dx * f, y + dy * f, e - sc.e_step_mee, false, sc.v_mee)
    }
}

fn heading(dx: f32, dy: f32) -> f32 {
    if dx == 0.0 && dy == 0.0 {
        0.0
    } else {
        fastmath::atan2(dy, dx)
    }
}

/// Wraps an angle into [−π, π) (exact for |az| < π) so sin/cos stay accurate. `floor`, not
/// `round`: it vectorises, and WGSL's `round` differs (half to even).
#[inline(always)]
pub fn wrap_angle(az: f32) -> f32 {
    let tau = std::f32::consts::TAU;
    az - tau * (az / tau + 0.5).floor()
}

/// One slot with auto-reset: [`step_env`], then, where the episode ended, its terminal observation
/// and metrics, and `s` reset to the start of the next one.
#[inline(always)]
pub fn step<const TRACE: bool>(
    sc: &Scenario,
    layouts: &LayoutTable,
    p: &EnvParams,
    s: &mut EnvState,
    option: u32,
    action: [f32; ACT_DIM],
) -> SlotOut {
    let (next, result) = step_env::<TRACE>(sc, layouts, p, s, option, action);
    *s = next;
    let (mut terminal_obs, mut episode) = ([0.0; OBS_DIM], EpisodeMetrics::default());
    if result.done {
        terminal_obs = observe(sc, layouts, p, s);
        episode = metrics(p, s, result.crashed);
        *s = EnvState::initial(sc, p);
    }
    SlotOut {
        result,
        obs: observe(sc, layouts, p, s),
        terminal_obs,
        episode,
    }
}

/// The metrics of the episode that ended in state `s`.
pub fn metrics(p: &EnvParams, s: &EnvState, crashed: bool) -> EpisodeMetrics {
    EpisodeMetrics {
        n_tau: s.slot,
        charges: s.charges,
        crashed: crashed as u32,
        cross_border: s.cross,
        invalid: s.invalid,
        nonfinite: s.nonfinite,
        e_m: s.em,
        e_a: s.ea,
        throughput: s.throughput,
        e_mmax: p.e_mmax,
        e_amax: p.e_amax,
        guarded: (s.flags & flags::GUARDED != 0) as u32,
    }
}

/// Whether the return guard stops a slot that would leave the UAVs at `m` and `a` ([x, y, E]):
/// either could no longer fly home (P1 always, P2 with `return_guard`; MODEL.md §3.5).
#[inline(always)]
fn guarded_move(sc: &Scenario, m: [f32; 3], a: [f32; 3]) -> bool {
    (sc.charging == 0 || sc.return_guard != 0)
        && (leftover(sc, m[0], m[1], m[2]) <= 0.0 || leftover(sc, a[0], a[1], a[2]) <= 0.0)
}

/// One slot, a pure transition: the state after it and what happened. `TRACE` additionally fills
/// the headings of the fixed policies in `trace.applied`.
#[inline(always)]
pub fn step_env<const TRACE: bool>(
    sc: &Scenario,
    layouts: &LayoutTable,
    p: &EnvParams,
    state: &EnvState,
    option_in: u32,
    action: [f32; ACT_DIM],
) -> (EnvState, SlotResult) {
    let mut s = *state;
    let returning = s.flags & flags::RETURNING != 0;
    // Sanitise: a non-finite component becomes 0 and is counted; it never reaches the state.
    let mut a = action;
    let mut bad = false;
    for v in a.iter_mut() {
        if !v.is_finite() {
            *v = 0.0;
            bad = true;
        }
    }
    if bad && !returning {
        s.nonfinite += 1;
    }
    let mut option = if returning {
        TERM
    } else if sc.charging == 0 {
        COMM // P1: no CHARGE, and termination only by the safety rule.
    } else if option_in <= TERM {
        option_in
    } else {
        COMM
    };

    let gn = layouts.linked(sc, p.layout_id, s.slot);
    let (mut xm, mut ym, mut xa, mut ya, mut em, mut ea) = (s.xm, s.ym, s.xa, s.ya, s.em, s.ea);
    let mut applied = [0.0f32; ACT_DIM];
    let (mut reward, mut rate, mut valid) = (0.0f32, 0.0f32, false);
    let mut guard_fired = false;

    if option == COMM {
        let v_m = fastmath::clip(a[0], 0.0, sc.v_max);
        let az_m = wrap_angle(a[1]);
        let p_t = fastmath::clip(a[2], 0.0, sc.p_tmax);
        let v_a = fastmath::clip(a[3], 0.0, sc.v_max);
        let az_a = wrap_angle(a[4]);
        let (sm, cm) = fastmath::sin_cos(az_m);
        let (sa, ca) = fastmath::sin_cos(az_a);
        let cxm = s.xm + v_m * sc.dt * cm;
        let cym = s.ym + v_m * sc.dt * sm;
        let cxa = s.xa + v_a * sc.dt * ca;
        let cya = s.ya + v_a * sc.dt * sa;
        let out_m = cxm < sc.x_min || cxm > sc.x_max || cym < sc.y_min || cym > sc.y_max;
        let out_a = cxa < sc.x_min || cxa > sc.x_max || cya < sc.y_min || cya > sc.y_max;
        let nxm = fastmath::clip(cxm, sc.x_min, sc.x_max);
        let nym = fastmath::clip(cym, sc.y_min, sc.y_max);
        let nxa = fastmath::clip(cxa, sc.x_min, sc.x_max);
        let nya = fastmath::clip(cya, sc.y_min, sc.y_max);
        let nem = s.em - sc.dt * (physics::propulsion_power(sc, v_m) + p_t);
        let nea = s.ea - sc.dt * physics::propulsion_power(sc, v_a);
        // The return guard (P1's safety rule; P2's with `return_guard`): a COMM slot after which
        // a UAV could no longer return is not executed.
        if guarded_move(sc, [nxm, nym, nem], [nxa, nya, nea]) {
            option = TERM;
            s.flags |= flags::GUARDED;
            guard_fired = true;
        } else {
            (xm, ym, xa, ya, em, ea) = (nxm, nym, nxa, nya, nem, nea);
            applied = [v_m, az_m, p_t, v_a, az_a];
            let r = physics::rate(
                sc,
                p_t,
                LinkGeometry {
                    m: [xm, ym],
                    a: [xa, ya],
                    g: gn,
                },
            );
            let side = (ym - ya) * (gn[1] - ya);
            let side_ok = if sc.charging == 0 {
                side > 0.0
            } else {
                side >= 0.0
            };
            let (gx, gy) = (xm - gn[0], ym - gn[1]);
            valid = side_ok && gx * gx + gy * gy <= sc.l_min * sc.l_min;
            rate = r;
            let r_th = if valid && r > 0.0 {
                fastmath::exp2(sc.kappa_th * fastmath::log2(r))
            } else {
                0.0
            };
            let crossings = out_m as u32 + out_a as u32;
            reward = r_th + sc.kappa_cb * crossings as f32;
            s.cross += crossings;
            s.invalid += (!valid) as u32;
            if valid {
                s.throughput += sc.dt * r;
            }
        }
    }

    if option == CHARGE {
        let (dx, dy) = (s.xa - s.xm, s.ya - s.ym);
        let d_h = (dx * dx + dy * dy).sqrt();
        let (speed, m, a);
        if d_h <= 2.0 * sc.step_mee {
            // They meet at the midpoint and the MUAV powers the AUAV for the slot.
            let (mx, my) = (0.5 * (s.xm + s.xa), 0.5 * (s.ym + s.ya));
            speed = d_h / (2.0 * sc.dt);
            let move_cost = sc.dt * physics::propulsion_power(sc, speed);
            m = [mx, my, s.em - move_cost - sc.charge_cost];
            // Decision: the battery cap applies to the slot's net change.
            a = [mx, my, (s.ea - move_cost + sc.harvest).min(p.e_amax)];
        } else {
            let f = sc.step_mee / d_h;
            speed = sc.v_mee;
            m = [s.xm + dx * f, s.ym + dy * f, s.em - sc.e_step_mee];
            a = [s.xa - dx * f, s.ya - dy * f, s.ea - sc.e_step_mee];
        }
        if guarded_move(sc, m, a) {
            option = TERM;
            s.flags |= flags::GUARDED;
            guard_fired = true;
        } else {
            if s.prev_opt != CHARGE {
                s.charges += 1;
            }
            [xm, ym, em] = m;
            [xa, ya, ea] = a;
            if TRACE {
                applied = [speed, heading(dx, dy), 0.0, speed, heading(-dx, -dy)];
            }
        }
    }

    if option == TERM {
        s.flags |= flags::RETURNING;
        let lm = s.flags & flags::LANDED_M != 0;
        let la = s.flags & flags::LANDED_A != 0;
        let (nxm, nym, nem, landed_m, sp_m) = return_move(sc, s.xm, s.ym, s.em, lm);
        let (nxa, nya, nea, landed_a, sp_a) = return_move(sc, s.xa, s.ya, s.ea, la);
        (xm, ym, xa, ya, em, ea) = (nxm, nym, nxa, nya, nem, nea);
        if landed_m {
            s.flags |= flags::LANDED_M;
        }
        if landed_a {
            s.flags |= flags::LANDED_A;
        }
        if TRACE {
            let hm = heading(sc.station_x - s.xm, sc.station_y - s.ym);
            let ha = heading(sc.station_x - s.xa, sc.station_y - s.ya);
            applied = [
                sp_m,
                if sp_m > 0.0 { hm } else { 0.0 },
                0.0,
                sp_a,
                if sp_a > 0.0 { ha } else { 0.0 },
            ];
        }
    }

    let mut reward_option = reward;
    if s.prev_opt == COMM && option != COMM {
        reward_option += sc.kappa_dc;
    }
    let crashed = em <= 0.0 || ea <= 0.0;
    // In P2 a guarded slot is the crash it prevented, for the learner (P1 ends this way).
    if crashed || (guard_fired && sc.charging != 0) {
        reward_option += sc.kappa_po;
    }
    let landed =
        s.flags & (flags::LANDED_M | flags::LANDED_A) == (flags::LANDED_M | flags::LANDED_A);
    let done = crashed || landed;

    (s.xm, s.ym, s.xa, s.ya, s.em, s.ea) = (xm, ym, xa, ya, em, ea);
    s.slot += 1;
    s.prev_opt = option;

    let trace = SlotTrace {
        applied,
        end: [xm, ym, xa, ya, em, ea],
    };
    let result = SlotResult {
        reward,
        reward_option,
        rate,
        done,
        crashed,
        valid,
        option,
        trace,
    };
    (s, result)
}
