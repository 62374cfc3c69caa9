// A trained policy (src/learn/) evaluated on the device: the learners' view of the observation
// (train.features, src/learn/features.rs), the MLP forwards of src/learn/nets.rs (12 → H → H → O,
// ReLU, linear output), greedy option selection (src/learn/options.rs `select` with β > ½ and
// the masked arg-max, ties to the lowest index), the runner's TERM while returning
// (src/env/runner.rs) and the action head (src/learn/action_head.rs). Appended to the simulator's
// shaders by src/gpu/learned.rs, which replaces LP_H's value with the checkpoint's width.

const LP_H: u32 = 128u;
const LP_H4: u32 = LP_H / 4u;

// `LearnedCfg` in src/gpu/learned.rs.
struct LearnedCfg {
    // 1: Q_Ω and β choose the option; 0 (CT-MADDPG): always COMM.
    options: u32,
    // 1: one actor 12 → 5 (DDPOC, OC's mean); 0: actor_m 12 → 3 and actor_a 12 → 2.
    joint: u32,
    // TERM is masked while E_M/E_Mmax > mask_frac (off for MADDPOC-NM).
    mask_on: u32,
    mask_frac: f32,
    // 0 paper, 1 offset, 2 gn_offset, 3 scenario, 4 scenario_clock, 5 scenario_frame.
    features: u32,
    // 0 polar, 1 xy, 2 gn_frame.
    head: u32,
    // Start of each network in `wts` (vec4 units): Q_Ω, β, the first actor, actor_a.
    off_q: u32,
    off_beta: u32,
    off_m: u32,
    off_a: u32,
    // 1 / joules per unit of the `scenario` features' energies.
    energy_unit_inv: f32,
    _pad1: u32,
}

@group(1) @binding(0) var<uniform> lcfg: LearnedCfg;
// Every network as [W1 (H rows of 3 vec4), b1, W2ᵀ (H rows of H/4 vec4: row k holds W2[·][k]),
// b2, W3 (O rows of H/4 vec4), b3 (zero-padded to whole vec4s)]; W1 and W3 are as dfdx stores
// them (out × in).
@group(1) @binding(1) var<storage, read> wts: array<vec4<f32>>;
// `learned_probe_kernel` only: one row per observation, the decision written into the same row.
struct Probe {
    obs: array<f32, 12>,
    env: array<f32, 5>,
    prev_option: u32,
    returning: u32,
    option: u32,
    units: array<f32, 5>,
    actions: array<f32, 5>,
    q: array<f32, 3>,
    beta: array<f32, 3>,
}
@group(1) @binding(2) var<storage, read_write> probe: array<Probe>;

// Outputs (pre-activation) of the network at `off` with `n_out` outputs for input x, written
// to y[at..]. Layer 1 is computed one unit k at a time and added into layer 2's sums through
// row k of W2ᵀ: the H sums are the only array, indexed by loops of constant trip count that a
// compiler unrolls into registers (on lavapipe a dynamically indexed private array costs a
// gather per access, ~20× slower).
fn lp_net(off: u32, n_out: u32, x: array<vec4<f32>, 3>, y: ptr<function, array<f32, 11>>,
          at: u32) {
    let b1 = off + 3u * LP_H;
    let w2 = b1 + LP_H4;
    let b2 = w2 + LP_H * LP_H4;
    let w3 = b2 + LP_H4;
    let b3 = w3 + n_out * LP_H4;
    var acc: array<vec4<f32>, LP_H4>;
    for (var o = 0u; o < LP_H4; o = o + 1u) {
        acc[o] = wts[b2 + o];
    }
    for (var k = 0u; k < LP_H; k = k + 1u) {
        let r = off + 3u * k;
        let z = dot(wts[r], x[0]) + dot(wts[r + 1u], x[1]) + dot(wts[r + 2u], x[2]);
        let hk = max(wts[b1 + k / 4u][k % 4u] + z, 0.0);
        let wr = w2 + k * LP_H4;
        for (var o = 0u; o < LP_H4; o = o + 1u) {
            acc[o] = acc[o] + wts[wr + o] * hk;
        }
    }
    for (var o = 0u; o < LP_H4; o = o + 1u) {
        acc[o] = max(acc[o], vec4<f32>(0.0));
    }
    for (var j = 0u; j < n_out; j = j + 1u) {
        var sum = 0.0f;
        for (var o = 0u; o < LP_H4; o = o + 1u) {
            sum = sum + dot(wts[w3 + j * LP_H4 + o], acc[o]);
        }
        (*y)[at + j] = wts[b3 + j / 4u][j % 4u] + sum;
    }
}

// f32::tanh to ~1e-6 relative: an odd polynomial near 0 (where 1 − 2/(e^2x + 1) would cancel), the
// exp form elsewhere with fastmath's exp2 (the drivers' `tanh` and `exp` have loose bounds).
fn lp_tanh(z: f32) -> f32 {
    let a = abs(z);
    if (a < 0.0625) {
        let z2 = z * z;
        return z + z * z2 * (-0.33333333 + z2 * (0.13333333 - z2 * 0.053968254));
    }
    if (a > 10.0) {
        return copysign_f(1.0, z);
    }
    let e = fm_exp2(2.8853901 * a);
    return copysign_f(1.0 - 2.0 / (e + 1.0), z);
}

// β = sigmoid(logits), with fastmath's exp2 as tanh.
fn lp_sigmoid(z: vec3<f32>) -> vec3<f32> {
    let e = vec3<f32>(fm_exp2(-1.442695 * z.x), fm_exp2(-1.442695 * z.y),
                      fm_exp2(-1.442695 * z.z));
    return 1.0 / (1.0 + e);
}

// learn::action_head::gn_frame: (e_r, e_t) of the linked GN's frame at the MUAV.
fn lp_gn_frame(o: array<f32, 12>) -> vec4<f32> {
    let dx = o[0] - o[6];
    let dy = o[1] - o[7];
    let r = sqrt(dx * dx + dy * dy);
    var er = vec2<f32>(1.0, 0.0);
    if (r > 1e-5f) {
        er = vec2<f32>(dx / r, dy / r);
    }
    return vec4<f32>(er.x, er.y, -er.y, er.x);
}

// Features::apply: the learners' view of a raw observation. `env` is what the scenario features
// read of the env: the next GN of the tour (observation units), E_Mmax, E_Amax (J) and the link
// clock (EnvInfo::link_clock).
fn lp_view(raw: array<f32, 12>, env: array<f32, 5>) -> array<f32, 12> {
    var o = raw;
    if (lcfg.features == 0u) {
        return o;
    }
    // Positions are in units of 100 m, the offset in units of 10 m, clamped at ±4.
    let dx = (o[3] - o[0]) * 10.0;
    let dy = (o[4] - o[1]) * 10.0;
    var a = dx;
    var b = dy;
    // The linked GN's frame at the MUAV (gn_offset and after), read once.
    let f = lp_gn_frame(raw);
    if (lcfg.features >= 2u) {
        a = dx * f.x + dy * f.y;
        b = dx * f.z + dy * f.w;
    }
    o[2] = clampf(a, -4.0, 4.0);
    o[5] = clampf(b, -4.0, 4.0);
    if (lcfg.features >= 3u) {
        o[3] = env[0];
        o[4] = env[1];
        let um = env[2] * lcfg.energy_unit_inv;
        let ua = env[3] * lcfg.energy_unit_inv;
        o[8] = o[8] * um;
        o[9] = o[9] * ua;
        o[10] = o[10] * um;
        o[11] = o[11] * ua;
    }
    if (lcfg.features >= 4u) {
        o[11] = env[4];
    }
    if (lcfg.features == 5u) {
        // The next GN relative to the MUAV in the linked GN's frame (units of 100 m).
        let gx = env[0] - raw[0];
        let gy = env[1] - raw[1];
        o[3] = gx * f.x + gy * f.y;
        o[4] = gx * f.z + gy * f.w;
    }
    return o;
}

// What lp_view reads of env (p, s): the GN linked N_u slots after the observation's (the next of
// the tour), the batteries and the link clock.
fn lp_env(p: EnvParams, s: EnvState) -> array<f32, 5> {
    let g = linked(p.layout_id, s.slot + sc.n_u) * 0.01;
    let n_u = max(sc.n_u, 1u);
    let clock = f32(n_u - s.slot % n_u) / f32(n_u);
    return array<f32, 5>(g.x, g.y, p.e_mmax, p.e_amax, clock);
}

// action_head::polar_of: speed and heading of a Cartesian unit velocity, its norm clipped to 1.
fn lp_polar(x: f32, y: f32) -> vec2<f32> {
    let r = min(sqrt(x * x + y * y), 1.0);
    var az = 0.0f;
    if (r > 0.0) {
        az = fm_atan2(y, x);
    }
    return vec2<f32>(r * sc.v_max, az);
}

// ActionHead::to_physical at the (viewed) observation o.
fn lp_physical(u: array<f32, 5>, o: array<f32, 12>) -> array<f32, 5> {
    if (lcfg.head == 0u) {
        return actions_from_unit(u);
    }
    var f = vec4<f32>(1.0, 0.0, 0.0, 1.0);
    if (lcfg.head == 2u) {
        f = lp_gn_frame(o);
    }
    let m = lp_polar(u[0] * f.x + u[1] * f.z, u[0] * f.y + u[1] * f.w);
    let a = lp_polar(u[3] * f.x + u[4] * f.z, u[3] * f.y + u[4] * f.w);
    return array<f32, 5>(m.x, m.y, (u[2] + 1.0) * 0.5 * sc.p_tmax, a.x, a.y);
}

// Mask::argmax: the best allowed option, ties to the lowest index.
fn lp_argmax(q: vec3<f32>, o: array<f32, 12>) -> u32 {
    var n = 2u;
    if (lcfg.mask_on == 0u || o[8] <= lcfg.mask_frac) {
        n = 3u;
    }
    var best = 0u;
    for (var w = 1u; w < n; w = w + 1u) {
        if (q[w] > q[best]) {
            best = w;
        }
    }
    return best;
}

// One greedy decision, with everything the probe reports.
struct LearnedOut {
    option: u32,
    u: array<f32, 5>,
    a: array<f32, 5>,
    q: vec3<f32>,
    beta: vec3<f32>,
}

// The networks run in one loop, β, Q_Ω, the first actor, actor_a, so that the shader holds one
// copy of the MLP code (a driver inlines every call; four copies took lavapipe ~4× as long to
// compile). With `all`, every network runs; without it only those the decision needs: β unless
// returning, Q_Ω only when the option ends, the actors only for COMM, whose actions alone the
// slot executes.
fn lp_decide(raw: array<f32, 12>, env: array<f32, 5>, prev: u32, returning: bool, all: bool)
    -> LearnedOut {
    var out: LearnedOut;
    let o = lp_view(raw, env);
    let x = array<vec4<f32>, 3>(vec4<f32>(o[0], o[1], o[2], o[3]),
                                vec4<f32>(o[4], o[5], o[6], o[7]),
                                vec4<f32>(o[8], o[9], o[10], o[11]));
    let hier = lcfg.options != 0u;
    var option = COMM;
    var keep = false;
    // Outputs: β's logits, Q_Ω, then u (the first actor's 3 or 5, actor_a's 2).
    var y: array<f32, 11>;
    for (var j = 0u; j < 4u; j = j + 1u) {
        if (j == 2u) {
            if (hier && !keep) {
                option = lp_argmax(vec3<f32>(y[3], y[4], y[5]), o);
            }
            // The runner executes TERM while returning, whatever the policy chose.
            if (returning) {
                option = TERM;
            }
        }
        var need = all || option == COMM;
        var off = lcfg.off_m;
        var n_out = select(3u, 5u, lcfg.joint != 0u);
        var at = 6u;
        if (j == 0u) {
            need = hier && (all || !returning);
            off = lcfg.off_beta;
            n_out = 3u;
            at = 0u;
        } else if (j == 1u) {
            need = hier && (all || (!returning && !keep));
            off = lcfg.off_q;
            n_out = 3u;
            at = 3u;
        } else if (j == 3u) {
            need = need && lcfg.joint == 0u;
            off = lcfg.off_a;
            n_out = 2u;
            at = 9u;
        }
        if (need) {
            lp_net(off, n_out, x, &y, at);
        }
        if (j == 0u && hier) {
            out.beta = lp_sigmoid(vec3<f32>(y[0], y[1], y[2]));
            keep = prev != TERM && out.beta[min(prev, TERM)] <= 0.5;
            option = select(COMM, prev, keep);
        }
    }
    out.option = option;
    out.q = vec3<f32>(y[3], y[4], y[5]);
    if (all || option == COMM) {
        for (var k = 0u; k < 5u; k = k + 1u) {
            out.u[k] = lp_tanh(y[6u + k]);
        }
        out.a = lp_physical(out.u, o);
    }
    return out;
}

fn learned_act(p: EnvParams, s: EnvState) -> Decision {
    let d = lp_decide(observe(p, s), lp_env(p, s), s.prev_opt, (s.flags & FL_RETURNING) != 0u,
                      false);
    return Decision(d.option, d.a);
}

// The fused rollout with the learned policy (`fused_kernel` with `learned_act` as its policy).
@compute @workgroup_size(64)
fn learned_kernel(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if (i >= ctl.n_envs) {
        return;
    }
    let env_p = params[i];
    var s = load_env(i);
    var a = fused_acc_load(i);
    for (var t = 0u; t < ctl.inner; t = t + 1u) {
        fused_slot(i, env_p, &s, learned_act(env_p, s), &a);
    }
    fused_acc_store(i, a);
    store_env(i, s);
}

// Decisions on given observations (the parity test): option, u[5], physical a[5], Q_Ω[3], β[3].
@compute @workgroup_size(64)
fn learned_probe_kernel(@builtin(global_invocation_id) gid: vec3<u32>) {
    let r = gid.x;
    if (r >= arrayLength(&probe)) {
        return;
    }
    var p = probe[r];
    let d = lp_decide(p.obs, p.env, p.prev_option, p.returning != 0u, true);
    p.option = d.option;
    p.units = d.u;
    p.actions = d.a;
    p.q = array<f32, 3>(d.q.x, d.q.y, d.q.z);
    p.beta = array<f32, 3>(d.beta.x, d.beta.y, d.beta.z);
    probe[r] = p;
}
