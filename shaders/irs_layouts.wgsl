// Two layouts of the explicit b-bit IRS sum |Σ exp(j(β + φ_q))|² (MODEL.md §2.2), for measuring
// which one to use inside the slot kernel (src/gpu/irs_layouts.rs, benches/gpu.rs). Needs
// fastmath.wgsl prepended. Input: per env the direction differences (a, c); output: the power.

struct IrsCtl {
    n_envs: u32,
    // Invocations (per_env) or workgroups (per_element) per grid row.
    row: u32,
    bits: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> ictl: IrsCtl;
@group(0) @binding(1) var<storage, read> geo: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read_write> gain: array<f32>;

const KX: u32 = 8u;
const KZ: u32 = 16u;

fn element_phasor(m1: u32, m2: u32, a: f32, c: f32, levels: f32, delta: f32) -> vec2<f32> {
    let zc = -0.5 * f32(m2) * c;
    let t = zc - 0.5 * f32(m1) * a;
    let f = (t - floor(t)) * levels;
    let r = delta * (floor(f + 0.5) - f);
    return fm_sin_cos_small(r);
}

// Layout A (the one the slot kernel uses): one invocation per env sums its 128 elements, in
// eight partial sums (element m1 into m1 mod 8) added pairwise, the CPU's order.
@compute @workgroup_size(64)
fn per_env(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * ictl.row + gid.x;
    if (i >= ictl.n_envs) {
        return;
    }
    let g = geo[i];
    let levels = f32(1u << ictl.bits);
    let delta = F_TAU / levels;
    var re = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    var im = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (var m2 = 0u; m2 < KZ; m2 = m2 + 1u) {
        for (var m1 = 0u; m1 < KX; m1 = m1 + 1u) {
            let p = element_phasor(m1, m2, g.x, g.y, levels, delta);
            re[m1] = re[m1] + p.y;
            im[m1] = im[m1] + p.x;
        }
    }
    let sre = ((re[0] + re[1]) + (re[2] + re[3])) + ((re[4] + re[5]) + (re[6] + re[7]));
    let sim = ((im[0] + im[1]) + (im[2] + im[3])) + ((im[4] + im[5]) + (im[6] + im[7]));
    gain[i] = sre * sre + sim * sim;
}

var<workgroup> red_re: array<f32, 128>;
var<workgroup> red_im: array<f32, 128>;

// Layout B: one workgroup of 128 invocations per env, one element each, then a fixed-order
// tree reduction in workgroup memory (deterministic, no atomics).
@compute @workgroup_size(128)
fn per_element(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let i = wid.y * ictl.row + wid.x;
    let live = i < ictl.n_envs;
    var p = vec2<f32>(0.0, 0.0);
    if (live) {
        let g = geo[i];
        let levels = f32(1u << ictl.bits);
        p = element_phasor(lane % KX, lane / KX, g.x, g.y, levels, F_TAU / levels);
    }
    red_re[lane] = p.y;
    red_im[lane] = p.x;
    workgroupBarrier();
    for (var s = 64u; s > 0u; s = s >> 1u) {
        if (lane < s) {
            red_re[lane] = red_re[lane] + red_re[lane + s];
            red_im[lane] = red_im[lane] + red_im[lane + s];
        }
        workgroupBarrier();
    }
    if (live && lane == 0u) {
        gain[i] = red_re[0] * red_re[0] + red_im[0] * red_im[0];
    }
}

var<workgroup> col_re: array<f32, 64>;
var<workgroup> col_im: array<f32, 64>;

// Layout C: 8 invocations per env (8 envs per workgroup of 64); lane l sums column m1 = l over
// the 16 rows — exactly the CPU's partial sum l — then, after one barrier, the env's first lane
// adds the eight pairwise as the CPU does: bit-for-bit the per-env result, 8× the parallelism.
@compute @workgroup_size(64)
fn per_column(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let i = (wid.y * ictl.row + wid.x) * 8u + lane / 8u;
    let l = lane % 8u;
    let live = i < ictl.n_envs;
    var re = 0.0f;
    var im = 0.0f;
    if (live) {
        let g = geo[i];
        let levels = f32(1u << ictl.bits);
        let delta = F_TAU / levels;
        for (var m2 = 0u; m2 < KZ; m2 = m2 + 1u) {
            let p = element_phasor(l, m2, g.x, g.y, levels, delta);
            re = re + p.y;
            im = im + p.x;
        }
    }
    col_re[lane] = re;
    col_im[lane] = im;
    workgroupBarrier();
    if (live && l == 0u) {
        let b = lane;
        let sre = ((col_re[b] + col_re[b + 1u]) + (col_re[b + 2u] + col_re[b + 3u]))
            + ((col_re[b + 4u] + col_re[b + 5u]) + (col_re[b + 6u] + col_re[b + 7u]));
        let sim = ((col_im[b] + col_im[b + 1u]) + (col_im[b + 2u] + col_im[b + 3u]))
            + ((col_im[b + 4u] + col_im[b + 5u]) + (col_im[b + 6u] + col_im[b + 7u]));
        gain[i] = sre * sre + sim * sim;
    }
}
