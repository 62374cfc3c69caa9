// airis — structs and bindings shared by every kernel. The Rust side concatenates
// common.wgsl, fastmath.wgsl, physics.wgsl, rng.wgsl, slot.wgsl, policy.wgsl and kernels.wgsl
// (WGSL has no #include) and appends the part generated from the state's field list; see
// src/gpu/shader.rs.

// The Rust `Scenario` (src/scenario.rs), uploaded as-is.
struct Scenario {
    x_min: f32, x_max: f32, y_min: f32, y_max: f32,
    station_x: f32, station_y: f32, h_m: f32, h_a: f32,
    dt: f32, n_u: u32, charging: u32, v_max: f32,
    p_tmax: f32, l_min: f32, e_th: f32, fspl_k: f32,
    ex_a: f32, ex_b: f32, g_a: f32, g_b: f32,
    snr_closed: f32, s_m_over_sigma2: f32, harvest: f32, charge_cost: f32,
    p_p0: f32, p_pi: f32, p_c1: f32, p_c2: f32,
    p_c3: f32, p_c4: f32, v_mee: f32, step_mee: f32,
    v_eco: f32, e_step_mee: f32, kappa_th: f32, kappa_cb: f32,
    kappa_dc: f32, kappa_po: f32, irs_explicit: u32, irs_bits: u32,
    irs_kx: u32, irs_kz: u32, return_guard: u32, _pad1: u32,
}

// Records, each the twin of the Rust struct of the same name (src/gpu/records.rs, src/env/mod.rs,
// src/env/episode.rs), read and written whole; tests/wgsl_records.rs compares their members and
// offsets. The state struct `EnvState` and its load/store are generated from the Rust field list
// (src/gpu/shader.rs).

struct Control {
    n_envs: u32,
    // Invocations per row of the 2-D dispatch grid (groups_x · WG_SIZE).
    row: u32,
    // Step kernel: write the per-env SlotTrace. Fused kernel: write env 0's trajectory rows.
    trace: u32,
    // Fused kernel: 0 = heuristic, 1 = random (informational: each fused pipeline fixes its
    // policy with the POLICY override constant).
    policy: u32,
    // Capacity (rows) of the fused trajectory buffer.
    trace_cap: u32,
    // Fused kernel: slots each invocation runs, state held in registers in between.
    inner: u32,
    _pad0: u32,
    _pad1: u32,
}

struct EnvParams {
    e_mmax: f32,
    e_amax: f32,
    layout_id: u32,
    _pad: u32,
}

// K, the tour, then the heuristic's disc exit point per tour position (host-computed).
struct LayoutRow {
    k: u32,
    tour: array<array<f32, 2>, 32>,
    exit: array<array<f32, 2>, 32>,
}

struct StepIn {
    option: u32,
    // (v_M, az_M, p_t, v_A, az_A).
    action: array<f32, 5>,
}

// After any auto-reset: obs, prev_option and returning describe the next decision.
struct StepOut {
    obs: array<f32, 12>,
    reward: f32,
    reward_option: f32,
    rate: f32,
    done: u32,
    valid: u32,
    option: u32,
    prev_option: u32,
    returning: u32,
}

struct EpisodeMetrics {
    n_tau: u32,
    charges: u32,
    crashed: u32,
    cross_border: u32,
    invalid: u32,
    nonfinite: u32,
    e_m: f32,
    e_a: f32,
    throughput: f32,
    e_mmax: f32,
    e_amax: f32,
    guarded: u32,
}

struct TermRecord {
    obs: array<f32, 12>,
    episode: EpisodeMetrics,
}

struct SlotTrace {
    applied: array<f32, 5>,
    // x_M, y_M, x_A, y_A, E_M, E_A at the end of the slot (before any auto-reset).
    end: array<f32, 6>,
}

struct TrajectoryRow {
    slot: u32,
    option: u32,
    trace: SlotTrace,
    gn: array<f32, 2>,
    rate: f32,
    valid: u32,
    reward: f32,
    reward_option: f32,
}

struct Accumulator {
    first: EpisodeMetrics,
    throughput_sum: f32,
}

// Bindings of every kernel.
@group(0) @binding(0) var<uniform> sc: Scenario;
@group(0) @binding(1) var<uniform> ctl: Control;
// SoA state: word f of env i at f·n + i: the STATE_WORDS fields of EnvState, then the policy's
// PCG32 state and increment. Kept as u32 words so no driver can canonicalise a bit pattern.
@group(0) @binding(2) var<storage, read_write> st: array<u32>;
@group(0) @binding(3) var<storage, read> params: array<EnvParams>;
@group(0) @binding(4) var<storage, read> lay: array<LayoutRow>;
// Bindings of the step kernel only.
@group(0) @binding(5) var<storage, read> inp: array<StepIn>;
@group(0) @binding(6) var<storage, read_write> outb: array<StepOut>;
// Written where the episode ended.
@group(0) @binding(7) var<storage, read_write> term: array<TermRecord>;
// Written when ctl.trace != 0.
@group(0) @binding(8) var<storage, read_write> traces: array<SlotTrace>;
// Bindings of the fused kernel only (`rows` is the buffer `traces` is in the step kernel).
@group(0) @binding(9) var<storage, read_write> rows: array<TrajectoryRow>;
@group(0) @binding(10) var<storage, read_write> acc: array<Accumulator>;
@group(0) @binding(11) var<storage, read_write> finished: array<u32>;

const MAX_GNS: u32 = 32u;

const CHARGE: u32 = 0u;
const COMM: u32 = 1u;
const TERM: u32 = 2u;

const FL_RETURNING: u32 = 1u;
const FL_LANDED_M: u32 = 2u;
const FL_LANDED_A: u32 = 4u;
const FL_GUARDED: u32 = 8u;

const F_RNG_STATE: u32 = STATE_WORDS;
const F_RNG_INC: u32 = STATE_WORDS + 1u;

fn ld(f: u32, i: u32) -> u32 {
    return st[f * ctl.n_envs + i];
}

fn sto(f: u32, i: u32, v: u32) {
    st[f * ctl.n_envs + i] = v;
}

// Start of an episode (Rust `EnvState::initial`); the other fields start at 0.
fn initial_env(p: EnvParams) -> EnvState {
    var s: EnvState;
    s.xm = sc.station_x;
    s.ym = sc.station_y;
    s.xa = sc.station_x;
    s.ya = sc.station_y;
    s.em = p.e_mmax;
    s.ea = p.e_amax;
    s.prev_opt = COMM;
    return s;
}

// The GN linked at slot n: tour[(n / N_u) mod K].
fn linked(layout_id: u32, n: u32) -> vec2<f32> {
    let t = lay[layout_id].tour[(n / sc.n_u) % lay[layout_id].k];
    return vec2<f32>(t[0], t[1]);
}

// The heuristic's exit point from the disc of the GN linked at slot n (host-computed).
fn linked_exit(layout_id: u32, n: u32) -> vec2<f32> {
    let e = lay[layout_id].exit[(n / sc.n_u) % lay[layout_id].k];
    return vec2<f32>(e[0], e[1]);
}

// Environment index of an invocation of the 2-D grid.
fn env_index(gid: vec3<u32>) -> u32 {
    return gid.y * ctl.row + gid.x;
}
