// Entry points: `step_kernel` (host-provided options/actions, the StepBackend contract; one slot)
// and `fused_kernel` (the built-in policy evaluated on the GPU, `ctl.inner` slots per invocation;
// a step_many is several of these dispatched in one compute pass). Workgroups of 64 invocations
// (WG_SIZE in src/gpu/mod.rs), one env each.

@compute @workgroup_size(64)
fn step_kernel(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if (i >= ctl.n_envs) {
        return;
    }
    let p = params[i];
    var s = load_env(i);
    let b = i * 6u;
    let act = array<f32, 5>(
        bitcast<f32>(inp[b + 1u]), bitcast<f32>(inp[b + 2u]), bitcast<f32>(inp[b + 3u]),
        bitcast<f32>(inp[b + 4u]), bitcast<f32>(inp[b + 5u]),
    );
    let r = step_env(p, &s, inp[b], act, ctl.trace != 0u);
    if (ctl.trace != 0u) {
        let t = i * TRACE_WORDS;
        trc[t] = bitcast<u32>(r.ap0);
        trc[t + 1u] = bitcast<u32>(r.ap1);
        trc[t + 2u] = bitcast<u32>(r.ap2);
        trc[t + 3u] = bitcast<u32>(r.ap3);
        trc[t + 4u] = bitcast<u32>(r.ap4);
        trc[t + 5u] = bitcast<u32>(s.xm);
        trc[t + 6u] = bitcast<u32>(s.ym);
        trc[t + 7u] = bitcast<u32>(s.xa);
        trc[t + 8u] = bitcast<u32>(s.ya);
        trc[t + 9u] = bitcast<u32>(s.em);
        trc[t + 10u] = bitcast<u32>(s.ea);
    }
    if (r.done) {
        let tobs = observe(p, s);
        let met = metrics(p, s, r.crashed);
        let tb = i * TERM_WORDS;
        for (var j = 0u; j < 12u; j = j + 1u) {
            term[tb + j] = bitcast<u32>(tobs[j]);
            term[tb + 12u + j] = met[j];
        }
        s = initial_env(p);
    }
    let obs = observe(p, s);
    let o = i * OUT_WORDS;
    for (var j = 0u; j < 12u; j = j + 1u) {
        outb[o + j] = bitcast<u32>(obs[j]);
    }
    outb[o + 12u] = bitcast<u32>(r.reward);
    outb[o + 13u] = bitcast<u32>(r.reward_option);
    outb[o + 14u] = bitcast<u32>(r.rate);
    outb[o + 15u] = u32(r.done);
    outb[o + 16u] = u32(r.valid);
    outb[o + 17u] = r.option;
    outb[o + 18u] = s.prev_opt;
    outb[o + 19u] = u32((s.flags & FL_RETURNING) != 0u);
    store_env(i, s);
}

// The fused kernel's policy, fixed per pipeline (0 = heuristic, 1 = random): each pipeline
// contains only its own policy's code.
override POLICY: u32 = 0u;

// What a fused invocation accumulates for its env across its slots.
struct FusedAcc {
    n_fin: u32,
    thr_sum: f32,
}

fn fused_acc_load(i: u32) -> FusedAcc {
    return FusedAcc(acc[ctl.n_envs * MET_WORDS + i],
                    bitcast<f32>(acc[ctl.n_envs * (MET_WORDS + 1u) + i]));
}

fn fused_acc_store(i: u32, a: FusedAcc) {
    acc[ctl.n_envs * MET_WORDS + i] = a.n_fin;
    acc[ctl.n_envs * (MET_WORDS + 1u) + i] = bitcast<u32>(a.thr_sum);
}

// One fused slot of env i with decision d: the step, env 0's trajectory row, the first-episode
// metrics and the auto-reset. Shared by `fused_kernel` and the learned policy's kernel
// (shaders/learned_policy.wgsl).
fn fused_slot(i: u32, p: EnvParams, s: ptr<function, Env>, d: Decision, a: ptr<function, FusedAcc>) {
    let slot0 = (*s).slot;
    // Env 0's first-episode trajectory (the rollout's trajectory.csv), one row per slot.
    let row = i == 0u && ctl.trace != 0u && (*a).n_fin == 0u && slot0 < ctl.trace_cap;
    let r = step_env(p, s, d.option, d.a, row);
    if (row) {
        let b = slot0 * ROW_WORDS;
        let g = linked(p.lay_id, slot0);
        trc[b] = slot0;
        trc[b + 1u] = r.option;
        trc[b + 2u] = bitcast<u32>(r.ap0);
        trc[b + 3u] = bitcast<u32>(r.ap1);
        trc[b + 4u] = bitcast<u32>(r.ap2);
        trc[b + 5u] = bitcast<u32>(r.ap3);
        trc[b + 6u] = bitcast<u32>(r.ap4);
        trc[b + 7u] = bitcast<u32>((*s).xm);
        trc[b + 8u] = bitcast<u32>((*s).ym);
        trc[b + 9u] = bitcast<u32>((*s).xa);
        trc[b + 10u] = bitcast<u32>((*s).ya);
        trc[b + 11u] = bitcast<u32>((*s).em);
        trc[b + 12u] = bitcast<u32>((*s).ea);
        trc[b + 13u] = bitcast<u32>(g.x);
        trc[b + 14u] = bitcast<u32>(g.y);
        trc[b + 15u] = bitcast<u32>(r.rate);
        trc[b + 16u] = u32(r.valid);
        trc[b + 17u] = bitcast<u32>(r.reward);
        trc[b + 18u] = bitcast<u32>(r.reward_option);
        trc[b + 19u] = 0u;
    }
    if (r.done) {
        if ((*a).n_fin == 0u) {
            let met = metrics(p, *s, r.crashed);
            for (var j = 0u; j < 12u; j = j + 1u) {
                acc[i * MET_WORDS + j] = met[j];
            }
        }
        (*a).n_fin = (*a).n_fin + 1u;
        (*a).thr_sum = (*a).thr_sum + (*s).throughput;
        *s = initial_env(p);
    }
}

// `ctl.inner` slots of one env per invocation: the state is loaded once, kept in registers
// across the slots and stored once (the envs are independent, so this is the same sequence as
// `inner` single-slot dispatches).
@compute @workgroup_size(64)
fn fused_kernel(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if (i >= ctl.n_envs) {
        return;
    }
    let p = params[i];
    var s = load_env(i);
    var rng = Pcg(ld(F_RNG_STATE, i), ld(F_RNG_INC, i));
    var a = fused_acc_load(i);
    for (var t = 0u; t < ctl.inner; t = t + 1u) {
        var d: Decision;
        if (POLICY == 0u) {
            d = heuristic_act(p, s);
        } else {
            d = random_act(s, &rng);
        }
        fused_slot(i, p, &s, d, &a);
    }
    fused_acc_store(i, a);
    if (POLICY != 0u) {
        sto(F_RNG_STATE, i, rng.state);
    }
    store_env(i, s);
}
