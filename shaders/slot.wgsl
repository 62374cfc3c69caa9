// Port of src/env/slot.rs: one slot of one environment (MODEL.md §3–5). The state update is written
// in the same order with the same f32 operations as the CPU kernel.

// What one slot did (Rust `SlotResult`).
struct SlotResult {
    reward: f32,
    reward_option: f32,
    rate: f32,
    done: bool,
    valid: bool,
    crashed: bool,
    option: u32,
    // Actions as applied (SlotTrace.applied).
    applied: array<f32, 5>,
}

// A UAV's TERM move toward the station.
struct RetMove {
    x: f32,
    y: f32,
    e: f32,
    landed: bool,
    speed: f32,
}

fn return_move(x: f32, y: f32, e: f32, landed: bool) -> RetMove {
    if (landed) {
        return RetMove(x, y, e, true, 0.0);
    }
    let dx = sc.station_x - x;
    let dy = sc.station_y - y;
    let d = sqrt(dx * dx + dy * dy);
    if (d <= sc.step_mee) {
        let speed = d / sc.dt;
        var cost = 0.0f;
        if (d > 0.0) {
            cost = sc.dt * propulsion_power(speed);
        }
        return RetMove(sc.station_x, sc.station_y, e - cost, true, speed);
    }
    let f = sc.step_mee / d;
    return RetMove(x + dx * f, y + dy * f, e - sc.e_step_mee, false, sc.v_mee);
}

fn heading(dx: f32, dy: f32) -> f32 {
    if (dx == 0.0 && dy == 0.0) {
        return 0.0;
    }
    return fm_atan2(dy, dx);
}

// [−π, π) as the CPU's `wrap_angle`: floor(x + ½), never WGSL's half-to-even `round`.
fn wrap_angle(az: f32) -> f32 {
    return az - F_TAU * floor(az / F_TAU + 0.5);
}

fn out_of_area(x: f32, y: f32) -> bool {
    return x < sc.x_min || x > sc.x_max || y < sc.y_min || y > sc.y_max;
}

// Whether the return guard stops a slot that would leave the UAVs at m and a ([x, y, E]): either
// could no longer fly home (P1 always, P2 with return_guard).
fn guarded_move(m: vec3<f32>, a: vec3<f32>) -> bool {
    return (sc.charging == 0u || sc.return_guard != 0u)
        && (leftover(m.x, m.y, m.z) <= 0.0 || leftover(a.x, a.y, a.z) <= 0.0);
}

// One slot; `s` is updated in place (not reset: the caller resets on `done`).
fn step_env(p: EnvParams, s: ptr<function, EnvState>, option_in: u32, action: array<f32, 5>,
            want_trace: bool) -> SlotResult {
    let returning = ((*s).flags & FL_RETURNING) != 0u;
    var a = action;
    var bad = false;
    for (var j = 0u; j < 5u; j = j + 1u) {
        if (!is_finite_f(a[j])) {
            a[j] = 0.0;
            bad = true;
        }
    }
    if (bad && !returning) {
        (*s).nonfinite = (*s).nonfinite + 1u;
    }
    var option = COMM;
    if (returning) {
        option = TERM;
    } else if (sc.charging == 0u) {
        option = COMM;
    } else if (option_in <= TERM) {
        option = option_in;
    }

    let gn = linked(p.layout_id, (*s).slot);
    let s0 = *s;
    var xm = s0.xm;
    var ym = s0.ym;
    var xa = s0.xa;
    var ya = s0.ya;
    var em = s0.em;
    var ea = s0.ea;
    var res = SlotResult(0.0, 0.0, 0.0, false, false, false, option, array<f32, 5>());
    var guard_fired = false;

    if (option == COMM) {
        let v_m = clip(a[0], 0.0, sc.v_max);
        let az_m = wrap_angle(a[1]);
        let p_t = clip(a[2], 0.0, sc.p_tmax);
        let v_a = clip(a[3], 0.0, sc.v_max);
        let az_a = wrap_angle(a[4]);
        let scm = fm_sin_cos(az_m);
        let sca = fm_sin_cos(az_a);
        let cxm = s0.xm + v_m * sc.dt * scm.y;
        let cym = s0.ym + v_m * sc.dt * scm.x;
        let cxa = s0.xa + v_a * sc.dt * sca.y;
        let cya = s0.ya + v_a * sc.dt * sca.x;
        let out_m = out_of_area(cxm, cym);
        let out_a = out_of_area(cxa, cya);
        let nxm = clip(cxm, sc.x_min, sc.x_max);
        let nym = clip(cym, sc.y_min, sc.y_max);
        let nxa = clip(cxa, sc.x_min, sc.x_max);
        let nya = clip(cya, sc.y_min, sc.y_max);
        let nem = s0.em - sc.dt * (propulsion_power(v_m) + p_t);
        let nea = s0.ea - sc.dt * propulsion_power(v_a);
        if (guarded_move(vec3<f32>(nxm, nym, nem), vec3<f32>(nxa, nya, nea))) {
            option = TERM;
            (*s).flags = (*s).flags | FL_GUARDED;
            guard_fired = true;
        } else {
            xm = nxm;
            ym = nym;
            xa = nxa;
            ya = nya;
            em = nem;
            ea = nea;
            res.applied = array<f32, 5>(v_m, az_m, p_t, v_a, az_a);
            let r = rate(p_t, vec2<f32>(xm, ym), vec2<f32>(xa, ya), gn);
            let side = (ym - ya) * (gn.y - ya);
            var side_ok = side >= 0.0;
            if (sc.charging == 0u) {
                side_ok = side > 0.0;
            }
            let gx = xm - gn.x;
            let gy = ym - gn.y;
            let valid = side_ok && gx * gx + gy * gy <= sc.l_min * sc.l_min;
            res.valid = valid;
            res.rate = r;
            var r_th = 0.0f;
            if (valid && r > 0.0) {
                r_th = fm_exp2(sc.kappa_th * fm_log2(r));
            }
            let crossings = u32(out_m) + u32(out_a);
            res.reward = r_th + sc.kappa_cb * f32(crossings);
            (*s).cross = (*s).cross + crossings;
            (*s).invalid = (*s).invalid + u32(!valid);
            if (valid) {
                (*s).throughput = (*s).throughput + sc.dt * r;
            }
        }
    }

    if (option == CHARGE) {
        let dx = s0.xa - s0.xm;
        let dy = s0.ya - s0.ym;
        let d_h = sqrt(dx * dx + dy * dy);
        var speed = sc.v_mee;
        var m: vec3<f32>;
        var a: vec3<f32>;
        if (d_h <= 2.0 * sc.step_mee) {
            let mx = 0.5 * (s0.xm + s0.xa);
            let my = 0.5 * (s0.ym + s0.ya);
            speed = d_h / (2.0 * sc.dt);
            let move_cost = sc.dt * propulsion_power(speed);
            m = vec3<f32>(mx, my, s0.em - move_cost - sc.charge_cost);
            a = vec3<f32>(mx, my, min(s0.ea - move_cost + sc.harvest, p.e_amax));
        } else {
            let f = sc.step_mee / d_h;
            m = vec3<f32>(s0.xm + dx * f, s0.ym + dy * f, s0.em - sc.e_step_mee);
            a = vec3<f32>(s0.xa - dx * f, s0.ya - dy * f, s0.ea - sc.e_step_mee);
        }
        if (guarded_move(m, a)) {
            option = TERM;
            (*s).flags = (*s).flags | FL_GUARDED;
            guard_fired = true;
        } else {
            if (s0.prev_opt != CHARGE) {
                (*s).charges = (*s).charges + 1u;
            }
            xm = m.x;
            ym = m.y;
            em = m.z;
            xa = a.x;
            ya = a.y;
            ea = a.z;
            if (want_trace) {
                res.applied = array<f32, 5>(speed, heading(dx, dy), 0.0, speed, heading(-dx, -dy));
            }
        }
    }

    if (option == TERM) {
        (*s).flags = (*s).flags | FL_RETURNING;
        let lm = ((*s).flags & FL_LANDED_M) != 0u;
        let la = ((*s).flags & FL_LANDED_A) != 0u;
        let rm = return_move(s0.xm, s0.ym, s0.em, lm);
        let ra = return_move(s0.xa, s0.ya, s0.ea, la);
        xm = rm.x;
        ym = rm.y;
        em = rm.e;
        xa = ra.x;
        ya = ra.y;
        ea = ra.e;
        if (rm.landed) {
            (*s).flags = (*s).flags | FL_LANDED_M;
        }
        if (ra.landed) {
            (*s).flags = (*s).flags | FL_LANDED_A;
        }
        if (want_trace) {
            let hm = heading(sc.station_x - s0.xm, sc.station_y - s0.ym);
            let ha = heading(sc.station_x - s0.xa, sc.station_y - s0.ya);
            res.applied = array<f32, 5>(rm.speed, select(0.0, hm, rm.speed > 0.0), 0.0, ra.speed,
                                        select(0.0, ha, ra.speed > 0.0));
        }
    }

    var reward_option = res.reward;
    if (s0.prev_opt == COMM && option != COMM) {
        reward_option = reward_option + sc.kappa_dc;
    }
    let crashed = em <= 0.0 || ea <= 0.0;
    // In P2 a guarded slot is the crash it prevented, for the learner (P1 ends this way).
    if (crashed || (guard_fired && sc.charging != 0u)) {
        reward_option = reward_option + sc.kappa_po;
    }
    let both = FL_LANDED_M | FL_LANDED_A;
    let landed = ((*s).flags & both) == both;
    res.reward_option = reward_option;
    res.crashed = crashed;
    res.done = crashed || landed;
    res.option = option;

    (*s).xm = xm;
    (*s).ym = ym;
    (*s).xa = xa;
    (*s).ya = ya;
    (*s).em = em;
    (*s).ea = ea;
    (*s).slot = (*s).slot + 1u;
    (*s).prev_opt = option;
    return res;
}

// The 12-dimensional observation (MODEL.md §4) of state s, written to `o`.
fn observe(p: EnvParams, s: EnvState) -> array<f32, 12> {
    let g = linked(p.layout_id, s.slot);
    return array<f32, 12>(
        s.xm * 0.01, s.ym * 0.01, sc.h_m * 0.01, s.xa * 0.01, s.ya * 0.01, sc.h_a * 0.01,
        g.x * 0.01, g.y * 0.01, s.em / p.e_mmax, s.ea / p.e_amax,
        leftover(s.xm, s.ym, s.em) / p.e_mmax, leftover(s.xa, s.ya, s.ea) / p.e_amax,
    );
}

// The metrics of the episode that ended in state s (Rust `slot::metrics`).
fn metrics(p: EnvParams, s: EnvState, crashed: bool) -> EpisodeMetrics {
    var m: EpisodeMetrics;
    m.n_tau = s.slot;
    m.charges = s.charges;
    m.crashed = u32(crashed);
    m.cross_border = s.cross;
    m.invalid = s.invalid;
    m.nonfinite = s.nonfinite;
    m.e_m = s.em;
    m.e_a = s.ea;
    m.throughput = s.throughput;
    m.e_mmax = p.e_mmax;
    m.e_amax = p.e_amax;
    m.guarded = u32((s.flags & FL_GUARDED) != 0u);
    return m;
}
