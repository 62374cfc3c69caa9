// Line-by-line port of src/fastmath.rs. Constants that Rust takes from `std::f32::consts` are
// written as the shortest decimals that round to the very same f32 (bitcast is not a WGSL
// constant expression in naga); the GPU fastmath test checks the results bit for bit.

const F_FRAC_PI_2: f32 = 1.5707964f;
const F_FRAC_2_PI: f32 = 0.63661975f;
const F_PI: f32 = 3.1415927f;
const F_TAU: f32 = 6.2831855f;
const F_SQRT_2: f32 = 1.4142135f;
const F_LOG2_E: f32 = 1.442695f;
const F_LN_2: f32 = 0.6931472f;
const F_MIN_POSITIVE: f32 = 1.1754944e-38f;

// f32::is_finite without relying on float comparisons (a shader compiler may assume no NaN/Inf).
fn is_finite_f(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// |x| with the sign of y (f32::copysign).
fn copysign_f(x: f32, y: f32) -> f32 {
    return bitcast<f32>((bitcast<u32>(x) & 0x7fffffffu) | (bitcast<u32>(y) & 0x80000000u));
}

// fastmath::clip: x limited to [lo, hi] (finite x), max then min as on the CPU.
fn clip(x: f32, lo: f32, hi: f32) -> f32 {
    return min(max(x, lo), hi);
}

// f32::clamp for non-NaN x (used where the CPU calls `clamp`).
fn clampf(x: f32, lo: f32, hi: f32) -> f32 {
    return select(select(x, hi, x > hi), lo, x < lo);
}

fn fm_exp2(x0: f32) -> f32 {
    let x = clampf(x0, -126.0, 127.0);
    let n = floor(x + 0.5);
    let f = x - n;
    var p = 1.5350865e-4f;
    p = p * f + 1.3399974e-3f;
    p = p * f + 9.6184702e-3f;
    p = p * f + 5.5503286e-2f;
    p = p * f + 2.4022647e-1f;
    p = p * f + 6.931472e-1f;
    p = p * f + 1.0f;
    let scale = bitcast<f32>(u32(i32(n) + 127) << 23u);
    return p * scale;
}

fn fm_log2(x0: f32) -> f32 {
    let x = max(x0, F_MIN_POSITIVE);
    let bits = bitcast<u32>(x);
    let e0 = i32((bits >> 23u) & 0xffu) - 127;
    let m0 = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    let big = m0 > F_SQRT_2;
    let m = select(m0, m0 * 0.5, big);
    let e = f32(select(e0, e0 + 1, big));
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    var p = 2.0f / 9.0f;
    p = p * z + 2.0f / 7.0f;
    p = p * z + 2.0f / 5.0f;
    p = p * z + 2.0f / 3.0f;
    p = p * z + 2.0f;
    let ln_m = s * p;
    return e + ln_m * F_LOG2_E;
}

fn fm_asin(x: f32) -> f32 {
    let a = min(abs(x), 1.0);
    let big = a > 0.5;
    let z = select(a * a, 0.5 * (1.0 - a), big);
    let s = select(a, sqrt(z), big);
    var p = 4.21632e-2f;
    p = p * z + 2.4181311e-2f;
    p = p * z + 4.5470026e-2f;
    p = p * z + 7.4953003e-2f;
    p = p * z + 1.6666752e-1f;
    var r = p * z * s + s;
    r = select(r, F_FRAC_PI_2 - 2.0 * r, big);
    return copysign_f(r, x);
}

// (sin r, cos r) for |r| ≤ π/2.
fn fm_sin_cos_small(r: f32) -> vec2<f32> {
    let z = r * r;
    var s = 2.601939e-6f;
    s = s * z - 1.9807437e-4f;
    s = s * z + 8.3330254e-3f;
    s = s * z - 1.6666657e-1f;
    s = (s * z) * r + r;
    var c = -2.6051752e-7f;
    c = c * z + 2.4760177e-5f;
    c = c * z - 1.3888362e-3f;
    c = c * z + 4.1666636e-2f;
    c = c * z - 0.5f;
    c = c * z + 1.0f;
    return vec2<f32>(s, c);
}

// (sin x, cos x) with Cody–Waite reduction by π/2.
fn fm_sin_cos(x: f32) -> vec2<f32> {
    let q = floor(x * F_FRAC_2_PI + 0.5);
    var r = x - q * 1.5703125f;
    r = r - q * 4.837513e-4f;
    r = r - q * 7.54979e-8f;
    let sc0 = fm_sin_cos_small(r);
    let qi = i32(q);
    let odd = (qi & 1) != 0;
    var s1 = select(sc0.x, sc0.y, odd);
    var c1 = select(sc0.y, sc0.x, odd);
    s1 = select(s1, -s1, (qi & 2) != 0);
    c1 = select(c1, -c1, ((qi + 1) & 2) != 0);
    return vec2<f32>(s1, c1);
}

// atan(x) for x ≥ 0 (cephes atanf: reduction by tan(3π/8) and tan(π/8), degree-4 polynomial in
// x²; error ~1 ulp). Port of `atan_pos` in src/fastmath.rs; the heuristic policy and the
// trace headings use it instead of the driver's `atan2` builtin.
fn fm_atan_pos(x: f32) -> f32 {
    var y0 = 0.0f;
    var t = x;
    if (x > 2.4142137f) {
        y0 = F_FRAC_PI_2;
        t = -1.0 / x;
    } else if (x > 0.41421357f) {
        y0 = 0.7853982f;
        t = (x - 1.0) / (x + 1.0);
    }
    let z = t * t;
    let p = (((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z
        - 3.33329491539e-1f) * z * t + t;
    return y0 + p;
}

// atan2(y, x) with the quadrant conventions of std's f32::atan2 for finite, not both zero, input.
fn fm_atan2(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    var r: f32;
    if (ay <= ax) {
        r = fm_atan_pos(ay / ax);
    } else {
        r = F_FRAC_PI_2 - fm_atan_pos(ax / ay);
    }
    if (x < 0.0) {
        r = F_PI - r;
    }
    return copysign_f(r, y);
}
