// airis — structs and bindings shared by every kernel. The Rust side concatenates
// common.wgsl, fastmath.wgsl, physics.wgsl, rng.wgsl, slot.wgsl, policy.wgsl and kernels.wgsl
// (WGSL has no #include); see src/gpu/mod.rs.

// Byte-for-byte the `#[repr(C)]` Rust `Scenario` (src/scenario.rs), uploaded as-is.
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
    irs_kx: u32, irs_kz: u32, _pad0: u32, _pad1: u32,
}

// `Control` in src/gpu/buffers.rs.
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
    _pad1: u32,
    _pad2: u32,
}

// Rust `EnvParams`.
struct EnvParams {
    e_mmax: f32,
    e_amax: f32,
    lay_id: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> sc: Scenario;
@group(0) @binding(1) var<uniform> ctl: Control;
// SoA state: field f of env i at word f·n + i (fields: see the F_* constants).
@group(0) @binding(2) var<storage, read_write> st: array<u32>;
@group(0) @binding(3) var<storage, read> params: array<EnvParams>;
// Layout table: row r is LAY_ROW words, K, the tour's (x, y) as f32 bits, then the heuristic's
// disc exit points (x, y) per tour position, computed on the host. Everything that is
// not a typed float is kept in u32 arrays so no driver can canonicalise a bit pattern.
@group(0) @binding(4) var<storage, read> lay: array<u32>;
// Step inputs: 6 words per env, (option, then v_M, az_M, p_t, v_A, az_A as f32 bits).
@group(0) @binding(5) var<storage, read> inp: array<u32>;
// Step outputs: OUT_WORDS per env: obs[12], reward, reward_option, rate, done, valid, option,
// then the next decision's previous option and returning flag (after any auto-reset).
@group(0) @binding(6) var<storage, read_write> outb: array<u32>;
// Terminal record: TERM_WORDS per env: terminal_obs[12], EpisodeMetrics (12 words).
@group(0) @binding(7) var<storage, read_write> term: array<u32>;
// Step kernel: SlotTrace (11 words) per env. Fused kernel: env 0's trajectory, ROW_WORDS per slot.
@group(0) @binding(8) var<storage, read_write> trc: array<u32>;
// Fused accumulators: EpisodeMetrics of the first finished episode (12 words per env, AoS),
// then n finished-episode counts, then n summed throughputs (f32 bits).
@group(0) @binding(9) var<storage, read_write> acc: array<u32>;

const MAX_GNS: u32 = 32u;
const LAY_ROW: u32 = 129u;
const OUT_WORDS: u32 = 20u;
const TERM_WORDS: u32 = 24u;
const TRACE_WORDS: u32 = 11u;
const ROW_WORDS: u32 = 20u;
const MET_WORDS: u32 = 12u;

const CHARGE: u32 = 0u;
const COMM: u32 = 1u;
const TERM: u32 = 2u;

const FL_RETURNING: u32 = 1u;
const FL_LANDED_M: u32 = 2u;
const FL_LANDED_A: u32 = 4u;

const F_XM: u32 = 0u;
const F_YM: u32 = 1u;
const F_XA: u32 = 2u;
const F_YA: u32 = 3u;
const F_EM: u32 = 4u;
const F_EA: u32 = 5u;
const F_SLOT: u32 = 6u;
const F_PREV: u32 = 7u;
const F_FLAGS: u32 = 8u;
const F_THR: u32 = 9u;
const F_CHARGES: u32 = 10u;
const F_CROSS: u32 = 11u;
const F_INVALID: u32 = 12u;
const F_NONFINITE: u32 = 13u;
const F_RNG_STATE: u32 = 14u;
const F_RNG_INC: u32 = 15u;

// One environment's state (Rust `EnvState`).
struct Env {
    xm: f32, ym: f32, xa: f32, ya: f32, em: f32, ea: f32,
    slot: u32, prev_opt: u32, flags: u32, throughput: f32,
    charges: u32, cross: u32, invalid: u32, nonfinite: u32,
}

fn ld(f: u32, i: u32) -> u32 {
    return st[f * ctl.n_envs + i];
}

fn sto(f: u32, i: u32, v: u32) {
    st[f * ctl.n_envs + i] = v;
}

fn load_env(i: u32) -> Env {
    return Env(
        bitcast<f32>(ld(F_XM, i)), bitcast<f32>(ld(F_YM, i)),
        bitcast<f32>(ld(F_XA, i)), bitcast<f32>(ld(F_YA, i)),
        bitcast<f32>(ld(F_EM, i)), bitcast<f32>(ld(F_EA, i)),
        ld(F_SLOT, i), ld(F_PREV, i), ld(F_FLAGS, i), bitcast<f32>(ld(F_THR, i)),
        ld(F_CHARGES, i), ld(F_CROSS, i), ld(F_INVALID, i), ld(F_NONFINITE, i),
    );
}

fn store_env(i: u32, s: Env) {
    sto(F_XM, i, bitcast<u32>(s.xm));
    sto(F_YM, i, bitcast<u32>(s.ym));
    sto(F_XA, i, bitcast<u32>(s.xa));
    sto(F_YA, i, bitcast<u32>(s.ya));
    sto(F_EM, i, bitcast<u32>(s.em));
    sto(F_EA, i, bitcast<u32>(s.ea));
    sto(F_SLOT, i, s.slot);
    sto(F_PREV, i, s.prev_opt);
    sto(F_FLAGS, i, s.flags);
    sto(F_THR, i, bitcast<u32>(s.throughput));
    sto(F_CHARGES, i, s.charges);
    sto(F_CROSS, i, s.cross);
    sto(F_INVALID, i, s.invalid);
    sto(F_NONFINITE, i, s.nonfinite);
}

// Start of an episode (Rust `EnvState::initial`).
fn initial_env(p: EnvParams) -> Env {
    return Env(sc.station_x, sc.station_y, sc.station_x, sc.station_y, p.e_mmax, p.e_amax,
               0u, COMM, 0u, 0.0, 0u, 0u, 0u, 0u);
}

// The GN linked at slot n: tour[(n / N_u) mod K].
fn linked(lay_id: u32, n: u32) -> vec2<f32> {
    let base = lay_id * LAY_ROW;
    let k = lay[base];
    let j = base + 1u + 2u * ((n / sc.n_u) % k);
    return vec2<f32>(bitcast<f32>(lay[j]), bitcast<f32>(lay[j + 1u]));
}

// The heuristic's exit point from the disc of the GN linked at slot n (host-computed).
fn linked_exit(lay_id: u32, n: u32) -> vec2<f32> {
    let base = lay_id * LAY_ROW;
    let k = lay[base];
    let j = base + 1u + 2u * MAX_GNS + 2u * ((n / sc.n_u) % k);
    return vec2<f32>(bitcast<f32>(lay[j]), bitcast<f32>(lay[j + 1u]));
}

// Environment index of an invocation of the 2-D grid.
fn env_index(gid: vec3<u32>) -> u32 {
    return gid.y * ctl.row + gid.x;
}
