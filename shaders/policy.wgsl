// Port of src/policy/heuristic.rs and src/policy/random.rs. The CPU heuristic calls atan2 and
// sin_cos from src/fastmath.rs; this uses their ports fm_atan2 and fm_sin_cos, never the
// drivers' builtins, which may be far worse (Vulkan: 2^-11 absolute for sin/cos; lavapipe's
// atan2 is ~50 ulp off, which moved the heuristic's episode by several slots).

const DISC_MARGIN: f32 = 1.0;
const P1_SIDE_OFFSET: f32 = 0.3;
const CHARGE_RESERVE_SLOTS: f32 = 4.0;
const ENERGY_MARGIN: f32 = 1.0;

struct Decision {
    option: u32,
    a: array<f32, 5>,
}

// (speed, heading) from `p0` toward `p1`, at most vmax, in one slot.
fn steer(p0: vec2<f32>, p1: vec2<f32>, vmax: f32) -> vec2<f32> {
    let dx = p1.x - p0.x;
    let dy = p1.y - p0.y;
    let d = sqrt(dx * dx + dy * dy);
    if (d == 0.0) {
        return vec2<f32>(0.0, 0.0);
    }
    return vec2<f32>(min(d / sc.dt, vmax), fm_atan2(dy, dx));
}

fn advance(p0: vec2<f32>, v: f32, az: f32) -> vec2<f32> {
    let scz = fm_sin_cos(az);
    return vec2<f32>(p0.x + v * sc.dt * scz.y, p0.y + v * sc.dt * scz.x);
}

fn muav_target(p: EnvParams, s: EnvState) -> vec2<f32> {
    let g = linked(p.layout_id, s.slot);
    // heuristic::exit_point, as the host computed it.
    let exit_pt = linked_exit(p.layout_id, s.slot);
    let r_in = max(sc.l_min - DISC_MARGIN, 0.0);
    let m = vec2<f32>(s.xm, s.ym);
    let gx = m.x - g.x;
    let gy = m.y - g.y;
    let dg = sqrt(gx * gx + gy * gy);
    let step_max = sc.v_max * sc.dt;
    if (dg > r_in + 1e-3f) {
        let go = min(dg - r_in + 1e-3f, step_max);
        return vec2<f32>(m.x - gx / dg * go, m.y - gy / dg * go);
    }
    let ex = exit_pt.x - m.x;
    let ey = exit_pt.y - m.y;
    let de = sqrt(ex * ex + ey * ey);
    let step_eco = sc.v_eco * sc.dt;
    // A target within reach is the point itself (see heuristic.rs).
    if (de > 1e-3f) {
        if (de <= step_eco) {
            return exit_pt;
        }
        return vec2<f32>(m.x + ex / de * step_eco, m.y + ey / de * step_eco);
    } else if (dg > 1e-3f) {
        if (dg <= step_eco) {
            return g;
        }
        return vec2<f32>(m.x - gx / dg * step_eco, m.y - gy / dg * step_eco);
    }
    return m;
}

fn heuristic_act(p: EnvParams, s: EnvState) -> Decision {
    if ((s.flags & FL_RETURNING) != 0u) {
        return Decision(TERM, array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0));
    }
    let m = vec2<f32>(s.xm, s.ym);
    let au = vec2<f32>(s.xa, s.ya);
    let tm = muav_target(p, s);
    let vm = steer(m, tm, sc.v_max);
    let nm = advance(m, vm.x, vm.y);
    let g = linked(p.layout_id, s.slot);
    var ta = nm;
    if (sc.charging == 0u) {
        let away = select(1.0, -1.0, g.y >= nm.y);
        ta = vec2<f32>(nm.x, nm.y + away * P1_SIDE_OFFSET);
    }
    var va = vm;
    if (!(sc.charging != 0u && s.xm == s.xa && s.ym == s.ya)) {
        va = steer(au, ta, sc.v_max);
    }
    let na = advance(au, va.x, va.y);
    let action = array<f32, 5>(vm.x, vm.y, sc.p_tmax, va.x, va.y);
    if (sc.charging == 0u) {
        return Decision(COMM, action);
    }

    let em_next = s.em - sc.dt * (propulsion_power(vm.x) + sc.p_tmax);
    let ea_next = s.ea - sc.dt * propulsion_power(va.x);
    if (leftover(nm.x, nm.y, em_next) <= ENERGY_MARGIN
        || leftover(na.x, na.y, ea_next) <= ENERGY_MARGIN) {
        return Decision(TERM, action);
    }

    let dx = s.xa - s.xm;
    let dy = s.ya - s.ym;
    let d_h = sqrt(dx * dx + dy * dy);
    if (d_h <= 2.0 * sc.step_mee) {
        let speed = d_h / (2.0 * sc.dt);
        let move_cost = sc.dt * propulsion_power(speed);
        let room = p.e_amax - s.ea >= sc.harvest - move_cost;
        let lm = leftover(s.xm, s.ym, s.em);
        let la = leftover(s.xa, s.ya, s.ea);
        let lm_after = lm - sc.charge_cost - move_cost;
        let ea_after = min(s.ea - move_cost + sc.harvest, p.e_amax);
        let la_after = la + (ea_after - s.ea);
        let cost_m = sc.dt * (propulsion_power(sc.v_eco) + sc.p_tmax);
        let cost_a = sc.dt * propulsion_power(sc.v_eco);
        let before = min(lm / cost_m, la / cost_a);
        let after = min(lm_after / cost_m, la_after / cost_a);
        let urgent = la < CHARGE_RESERVE_SLOTS * cost_a;
        if ((room || urgent) && lm_after > ENERGY_MARGIN && after > before) {
            return Decision(CHARGE, action);
        }
    }
    return Decision(COMM, action);
}

// Uniform available option and uniform u ∈ [−1, 1)⁵; always six draws.
fn random_act(s: EnvState, r: ptr<function, Pcg>) -> Decision {
    let pick = pcg_uniform(r);
    var option = COMM;
    if (sc.charging == 0u) {
        option = COMM;
    } else if (s.em <= sc.e_th) {
        option = min(u32(pick * 3.0), 2u);
    } else if (pick < 0.5) {
        option = CHARGE;
    }
    var u = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
    for (var j = 0u; j < 5u; j = j + 1u) {
        u[j] = pcg_symmetric(r);
    }
    return Decision(option, actions_from_unit(u));
}

fn actions_from_unit(u: array<f32, 5>) -> array<f32, 5> {
    return array<f32, 5>(
        (u[0] + 1.0) * 0.5 * sc.v_max,
        F_PI * u[1],
        (u[2] + 1.0) * 0.5 * sc.p_tmax,
        (u[3] + 1.0) * 0.5 * sc.v_max,
        F_PI * u[4],
    );
}
