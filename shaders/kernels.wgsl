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
    let step_in = inp[i];
    let r = step_env(p, &s, step_in.option, step_in.action, ctl.trace != 0u);
    if (ctl.trace != 0u) {
        traces[i] = SlotTrace(r.applied, array<f32, 6>(s.xm, s.ym, s.xa, s.ya, s.em, s.ea));
    }
    if (r.done) {
        var t: TermRecord;
        t.obs = observe(p, s);
        t.episode = metrics(p, s, r.crashed);
        term[i] = t;
        s = initial_env(p);
    }
    var o: StepOut;
    o.obs = observe(p, s);
    o.reward = r.reward;
    o.reward_option = r.reward_option;
    o.rate = r.rate;
    o.done = u32(r.done);
    o.valid = u32(r.valid);
    o.option = r.option;
    o.prev_option = s.prev_opt;
    o.returning = u32((s.flags & FL_RETURNING) != 0u);
    outb[i] = o;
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
    return FusedAcc(finished[i], acc[i].throughput_sum);
}

fn fused_acc_store(i: u32, a: FusedAcc) {
    finished[i] = a.n_fin;
    acc[i].throughput_sum = a.thr_sum;
}

// One fused slot of env i with decision d: the step, env 0's trajectory row, the first-episode
// metrics and the auto-reset. Shared by `fused_kernel` and the learned policy's kernel
// (shaders/learned_policy.wgsl).
fn fused_slot(i: u32, p: EnvParams, s: ptr<function, EnvState>, d: Decision, a: ptr<function, FusedAcc>) {
    let slot0 = (*s).slot;
    // Env 0's first-episode trajectory (the rollout's trajectory.csv), one row per slot.
    let row = i == 0u && ctl.trace != 0u && (*a).n_fin == 0u && slot0 < ctl.trace_cap;
    let r = step_env(p, s, d.option, d.a, row);
    if (row) {
        let g = linked(p.layout_id, slot0);
        var w: TrajectoryRow;
        w.slot = slot0;
        w.option = r.option;
        w.trace = SlotTrace(r.applied, array<f32, 6>((*s).xm, (*s).ym, (*s).xa, (*s).ya, (*s).em, (*s).ea));
        w.gn = array<f32, 2>(g.x, g.y);
        w.rate = r.rate;
        w.valid = u32(r.valid);
        w.reward = r.reward;
        w.reward_option = r.reward_option;
        rows[slot0] = w;
    }
    if (r.done) {
        if ((*a).n_fin == 0u) {
            acc[i].first = metrics(p, *s, r.crashed);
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
