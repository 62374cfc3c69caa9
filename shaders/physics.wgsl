// Line-by-line port of src/physics.rs (MODEL.md §2).

const DEG_PER_RAD: f32 = 180.0f / F_PI;

fn propulsion_power(v: f32) -> f32 {
    let v2 = v * v;
    let induced = 1.0 / (sqrt(1.0 + sc.p_c2 * v2 * v2) + sc.p_c3 * v2);
    return sc.p_p0 + sc.p_c1 * v2 + sc.p_pi * sqrt(induced) + sc.p_c4 * v2 * v;
}

fn path_gain(d: f32, dh: f32) -> f32 {
    let theta = DEG_PER_RAD * fm_asin(dh / d);
    let gamma = 1.0 / (1.0 + fm_exp2(sc.g_a - sc.g_b * theta));
    return sc.fspl_k / (d * d) * fm_exp2(sc.ex_a + gamma * sc.ex_b);
}

// |Σ exp(j(β + φ_q))|² of the explicit b-bit IRS (MODEL.md §2.2) inside the env's own invocation,
// in the CPU's fixed order: element m1 goes to partial sum m1 mod 8 (the inner loop of 8 has a
// constant trip count, so the partial sums stay in registers), then the eight are added
// pairwise.
fn irs_array_power(kx: u32, kz: u32, bits: u32, a: f32, c: f32) -> f32 {
    if (bits == 0u) {
        let s = f32(kx * kz);
        return s * s;
    }
    let levels = f32(1u << bits);
    let delta = F_TAU / levels;
    var re = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    var im = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let blocks = (kx + 7u) / 8u;
    for (var m2 = 0u; m2 < kz; m2 = m2 + 1u) {
        let zc = -0.5 * f32(m2) * c;
        for (var blk = 0u; blk < blocks; blk = blk + 1u) {
            for (var l = 0u; l < 8u; l = l + 1u) {
                let m1 = blk * 8u + l;
                if (m1 < kx) {
                    let t = zc - 0.5 * f32(m1) * a;
                    let f = (t - floor(t)) * levels;
                    let r = delta * (floor(f + 0.5) - f);
                    let sc1 = fm_sin_cos_small(r);
                    re[l] = re[l] + sc1.y;
                    im[l] = im[l] + sc1.x;
                }
            }
        }
    }
    let sre = ((re[0] + re[1]) + (re[2] + re[3])) + ((re[4] + re[5]) + (re[6] + re[7]));
    let sim = ((im[0] + im[1]) + (im[2] + im[3])) + ((im[4] + im[5]) + (im[6] + im[7]));
    return sre * sre + sim * sim;
}

// R = log2(1 + p_t G / σ²) for MUAV m, AUAV a, GN g (horizontal positions); the hop gains are
// multiplied first, as in physics::hops.
fn rate(p_t: f32, m: vec2<f32>, au: vec2<f32>, g: vec2<f32>) -> f32 {
    let dh_ma = sc.h_m - sc.h_a;
    let mx = m.x - au.x;
    let my = m.y - au.y;
    let gx = g.x - au.x;
    let gy = g.y - au.y;
    let d_ma = sqrt(mx * mx + my * my + dh_ma * dh_ma);
    let d_ag = sqrt(gx * gx + gy * gy + sc.h_a * sc.h_a);
    let gain = path_gain(d_ma, dh_ma) * path_gain(d_ag, sc.h_a);
    if (sc.irs_explicit == 0u) {
        return fm_log2(1.0 + p_t * gain * sc.snr_closed);
    }
    let a = gx / d_ag - mx / d_ma;
    let c = -sc.h_a / d_ag - dh_ma / d_ma;
    let snr_k = sc.s_m_over_sigma2 * irs_array_power(sc.irs_kx, sc.irs_kz, sc.irs_bits, a, c);
    return fm_log2(1.0 + p_t * gain * snr_k);
}

fn return_energy(d: f32) -> f32 {
    let full = floor(d / sc.step_mee);
    let rem = d - full * sc.step_mee;
    var last = 0.0f;
    if (rem > 0.0) {
        last = sc.dt * propulsion_power(rem / sc.dt);
    }
    return full * sc.e_step_mee + last;
}

// Conditional leftover energy E_l = E − E_r(‖l − l_C‖).
fn leftover(x: f32, y: f32, e: f32) -> f32 {
    let dx = x - sc.station_x;
    let dy = y - sc.station_y;
    return e - return_energy(sqrt(dx * dx + dy * dy));
}
