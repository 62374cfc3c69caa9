//! The vectorisable fast path of the CPU backend: blocks of 64 environments through the
//! common slots (COMM, and CHARGE that does not end the episode), as branch-free loops over
//! lanes in local struct-of-arrays so LLVM turns them into AVX2 or AVX-512 code (blocks of 64,
//! not 8: a loop of 8 is unrolled before the loop vectoriser sees it).
//!
//! It is not a second model: each lane evaluates the very same expressions as
//! [`super::slot::step_env`], in the same order, with branches turned into selects; every lane
//! that leaves the fast path (TERM, returning, a crash, the return guard, non-finite actions, an
//! out-of-range option) is redone by the scalar kernel from its untouched state. A test checks
//! that both paths agree bit for bit.

use super::slot::{leftover, wrap_angle};
use super::{flags, BatchSpec, BatchView, OutputView, StepInput, CHARGE, COMM};
use crate::fastmath;
use crate::physics::{self, LinkGeometry};

pub const LANES: usize = 64;
type F = [f32; LANES];
type U = [u32; LANES];

/// Linked-GN index `(n / N_u) mod K` without integer division (which does not vectorise);
/// exact for n < [`FAST_SLOT_LIMIT`]: the float quotient stays ≥ 0.5/N_u from an integer.
#[inline(always)]
fn linked_index(n: u32, inv_nu: f32, k: u32) -> u32 {
    let q = ((n as f32 + 0.5) * inv_nu).floor();
    let kf = k as f32;
    fastmath::small_uint(q - kf * ((q + 0.5) / kf).floor())
}

/// `mask ? a : b` for a word mask of all ones or all zeros, as bit operations (exactly one of
/// the two values, bit for bit).
trait Bits: Copy {
    fn select(mask: u32, a: Self, b: Self) -> Self;
}
impl Bits for f32 {
    #[inline(always)]
    fn select(mask: u32, a: f32, b: f32) -> f32 {
        f32::from_bits((a.to_bits() & mask) | (b.to_bits() & !mask))
    }
}
impl Bits for u32 {
    #[inline(always)]
    fn select(mask: u32, a: u32, b: u32) -> u32 {
        (a & mask) | (b & !mask)
    }
}

/// Largest slot index the fast path accepts (see `linked_index`).
pub const FAST_SLOT_LIMIT: u32 = 1 << 20;

/// Processes envs [j0, j0 + LANES) of the chunk (global index `lo + j0`). Returns a bit mask of
/// the lanes the caller must redo with the scalar kernel (their state and outputs untouched).
#[inline(always)]
pub fn step_lanes(
    spec: &BatchSpec,
    st: &mut BatchView<'_>,
    input: &StepInput,
    out: &mut OutputView<'_>,
    lo: usize,
    j0: usize,
) -> u64 {
    let sc = &spec.scenario;
    let inv_nu = 1.0 / sc.n_u as f32;
    let charging = sc.charging != 0;
    let guard = !charging | (sc.return_guard != 0);

    // ---- gather ----
    let r = j0..j0 + LANES;
    let ri = lo + j0..lo + j0 + LANES;
    let mut xm: F = [0.0; LANES];
    let mut ym: F = [0.0; LANES];
    let mut xa: F = [0.0; LANES];
    let mut ya: F = [0.0; LANES];
    let mut em: F = [0.0; LANES];
    let mut ea: F = [0.0; LANES];
    let mut prev: U = [0; LANES];
    xm.copy_from_slice(&st.xm[r.clone()]);
    ym.copy_from_slice(&st.ym[r.clone()]);
    xa.copy_from_slice(&st.xa[r.clone()]);
    ya.copy_from_slice(&st.ya[r.clone()]);
    em.copy_from_slice(&st.em[r.clone()]);
    ea.copy_from_slice(&st.ea[r.clone()]);
    prev.copy_from_slice(&st.prev_opt[r.clone()]);
    let slots = &st.slot[r.clone()];
    let fl = &st.flags[r.clone()];
    let actions = &input.actions[ri.clone()];
    let options = &input.options[ri.clone()];
    let params = &spec.params[ri.clone()];
    let (mut a0, mut a1, mut a2, mut a3, mut a4): (F, F, F, F, F) = (
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
    );
    let (mut gx, mut gy, mut nx, mut ny, mut mmax, mut amax): (F, F, F, F, F, F) = (
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
    );
    let mut is_charge: U = [0; LANES];
    let mut slow = 0u64;
    // Fixed-size tour rows, and ids clamped to the table: indices the compiler can prove in
    // bounds, so the lanes' loop has no panic branch. Neither changes a value: every builder of
    // a `BatchSpec` gives ids into its table (the scalar kernel's indexing would panic on one
    // that is not), and `linked_index` < K ≤ MAX_GNS.
    let last_layout = spec.layouts.len().saturating_sub(1);
    let ks = &spec.layouts.k[..=last_layout];
    let tours = &spec.layouts.tours[..=last_layout];
    for l in 0..LANES {
        let a = actions[l];
        [a0[l], a1[l], a2[l], a3[l], a4[l]] = a;
        let opt = options[l];
        is_charge[l] = (charging && opt == CHARGE) as u32;
        let p = &params[l];
        mmax[l] = p.e_mmax;
        amax[l] = p.e_amax;
        let id = (p.layout_id as usize).min(last_layout);
        let (k, tour) = (ks[id], &tours[id]);
        let n = slots[l];
        let at = |n: u32| linked_index(n.min(FAST_SLOT_LIMIT), inv_nu, k) as usize % tour.len();
        let (g, gn) = (tour[at(n)], tour[at(n + 1)]);
        (gx[l], gy[l], nx[l], ny[l]) = (g[0], g[1], gn[0], gn[1]);
        // P1 executes COMM whatever the option; P2's fast path takes COMM and CHARGE.
        let fast_option = !charging || opt == COMM || opt == CHARGE;
        let finite = a.iter().all(|v| v.is_finite());
        let returning = fl[l] & flags::RETURNING != 0;
        slow |= ((returning || !fast_option || !finite || n >= FAST_SLOT_LIMIT) as u64) << l;
    }
    if slow == u64::MAX {
        return slow;
    }

    // ---- COMM motion and energy (as in step_env) ----
    let (mut cxm, mut cym, mut cxa, mut cya, mut cem, mut cea, mut p_t): (F, F, F, F, F, F, F) = (
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
    );
    let mut crossings: U = [0; LANES];
    for l in 0..LANES {
        let v_m = fastmath::clip(a0[l], 0.0, sc.v_max);
        let az_m = wrap_angle(a1[l]);
        p_t[l] = fastmath::clip(a2[l], 0.0, sc.p_tmax);
        let v_a = fastmath::clip(a3[l], 0.0, sc.v_max);
        let az_a = wrap_angle(a4[l]);
        let (sm, cm) = fastmath::sin_cos(az_m);
        let (sa, ca) = fastmath::sin_cos(az_a);
        let x1 = xm[l] + v_m * sc.dt * cm;
        let y1 = ym[l] + v_m * sc.dt * sm;
        let x2 = xa[l] + v_a * sc.dt * ca;
        let y2 = ya[l] + v_a * sc.dt * sa;
        let out_m = (x1 < sc.x_min) | (x1 > sc.x_max) | (y1 < sc.y_min) | (y1 > sc.y_max);
        let out_a = (x2 < sc.x_min) | (x2 > sc.x_max) | (y2 < sc.y_min) | (y2 > sc.y_max);
        crossings[l] = out_m as u32 + out_a as u32;
        cxm[l] = fastmath::clip(x1, sc.x_min, sc.x_max);
        cym[l] = fastmath::clip(y1, sc.y_min, sc.y_max);
        cxa[l] = fastmath::clip(x2, sc.x_min, sc.x_max);
        cya[l] = fastmath::clip(y2, sc.y_min, sc.y_max);
        cem[l] = em[l] - sc.dt * (physics::propulsion_power(sc, v_m) + p_t[l]);
        cea[l] = ea[l] - sc.dt * physics::propulsion_power(sc, v_a);
    }

    // ---- rate (closed form vectorises; the explicit sum vectorises over elements) ----
    let mut rate: F = [0.0; LANES];
    if sc.irs_explicit == 0 {
        for l in 0..LANES {
            let geo = LinkGeometry {
                m: [cxm[l], cym[l]],
                a: [cxa[l], cya[l]],
                g: [gx[l], gy[l]],
            };
            rate[l] = physics::rate_closed_form(sc, p_t[l], geo);
        }
    } else {
        // The element sum dominates: skip it where the rate is not used.
        for l in 0..LANES {
            if is_charge[l] == 0 && slow & (1u64 << l) == 0 {
                let geo = LinkGeometry {
                    m: [cxm[l], cym[l]],
                    a: [cxa[l], cya[l]],
                    g: [gx[l], gy[l]],
                };
                rate[l] = physics::rate_explicit(sc, p_t[l], geo);
            }
        }
    }

    // ---- rewards, CHARGE, selection, observation terms ----
    let (mut rew, mut rew_o, mut lm, mut la, mut thr_add): (F, F, F, F, F) = (
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
        [0.0; LANES],
    );
    let (mut valid_u, mut leave, mut cross_add, mut invalid_add, mut charge_add): (U, U, U, U, U) =
        ([0; LANES], [0; LANES], [0; LANES], [0; LANES], [0; LANES]);
    for l in 0..LANES {
        let charge = is_charge[l] != 0;
        let comm = !charge;
        let side = (cym[l] - cya[l]) * (gy[l] - cya[l]);
        let side_ok = if charging { side >= 0.0 } else { side > 0.0 };
        let (dgx, dgy) = (cxm[l] - gx[l], cym[l] - gy[l]);
        let valid = side_ok & (dgx * dgx + dgy * dgy <= sc.l_min * sc.l_min);
        let r = rate[l];
        let r_th = if valid & (r > 0.0) {
            fastmath::exp2(sc.kappa_th * fastmath::log2(r))
        } else {
            0.0
        };
        let c_reward = r_th + sc.kappa_cb * crossings[l] as f32;

        let (dx, dy) = (xa[l] - xm[l], ya[l] - ym[l]);
        let d_h = (dx * dx + dy * dy).sqrt();
        let meet = d_h <= 2.0 * sc.step_mee;
        let speed = d_h / (2.0 * sc.dt);
        let move_cost = sc.dt * physics::propulsion_power(sc, speed);
        let (mx, my) = (0.5 * (xm[l] + xa[l]), 0.5 * (ym[l] + ya[l]));
        let f = sc.step_mee / d_h;
        let h_xm = if meet { mx } else { xm[l] + dx * f };
        let h_ym = if meet { my } else { ym[l] + dy * f };
        let h_xa = if meet { mx } else { xa[l] - dx * f };
        let h_ya = if meet { my } else { ya[l] - dy * f };
        let h_em = if meet {
            em[l] - move_cost - sc.charge_cost
        } else {
            em[l] - sc.e_step_mee
        };
        let h_ea = if meet {
            (ea[l] - move_cost + sc.harvest).min(amax[l])
        } else {
            ea[l] - sc.e_step_mee
        };

        // The selected end-of-slot state is written back into the COMM arrays.
        cxm[l] = if charge { h_xm } else { cxm[l] };
        cym[l] = if charge { h_ym } else { cym[l] };
        cxa[l] = if charge { h_xa } else { cxa[l] };
        cya[l] = if charge { h_ya } else { cya[l] };
        cem[l] = if charge { h_em } else { cem[l] };
        cea[l] = if charge { h_ea } else { cea[l] };
        lm[l] = leftover(sc, cxm[l], cym[l], cem[l]);
        la[l] = leftover(sc, cxa[l], cya[l], cea[l]);
        // A crash (done, reset) or the return guard (a TERM instead) leaves the fast path.
        let guarded = guard & ((lm[l] <= 0.0) | (la[l] <= 0.0));
        leave[l] = ((cem[l] <= 0.0) | (cea[l] <= 0.0) | guarded) as u32;

        charge_add[l] = (charge & (prev[l] != CHARGE)) as u32;
        cross_add[l] = if comm { crossings[l] } else { 0 };
        invalid_add[l] = (comm & !valid) as u32;
        thr_add[l] = if comm & valid { sc.dt * r } else { 0.0 };
        valid_u[l] = (comm & valid) as u32;
        rew[l] = if comm { c_reward } else { 0.0 };
        let dc = if charge & (prev[l] == COMM) {
            sc.kappa_dc
        } else {
            0.0
        };
        rew_o[l] = rew[l] + dc;
        rate[l] = if comm { r } else { 0.0 };
    }

    // ---- scatter ----
    // State is written only for lanes that stay on the fast path (the scalar kernel re-reads
    // the others); outputs are written for all lanes and overwritten by the scalar kernel.
    let mut keep = [false; LANES];
    for l in 0..LANES {
        keep[l] = slow & (1u64 << l) == 0 && leave[l] == 0;
        slow |= (!keep[l] as u64) << l;
    }
    // Fixed-size rows and a word mask: one bounds check per field, and selects LLVM vectorises.
    let keep_m: U = keep.map(|k| if k { u32::MAX } else { 0 });
    macro_rules! put {
        ($field:ident, $val:expr) => {{
            let dst: &mut [_; LANES] = (&mut st.$field[r.clone()]).try_into().unwrap();
            let val = $val;
            for l in 0..LANES {
                dst[l] = Bits::select(keep_m[l], val[l], dst[l]);
            }
        }};
    }
    let add_u = |dst: &mut [u32], add: &U| {
        let dst: &mut [u32; LANES] = dst.try_into().unwrap();
        for l in 0..LANES {
            dst[l] += add[l] & keep_m[l];
        }
    };
    add_u(&mut st.charges[r.clone()], &charge_add);
    add_u(&mut st.cross[r.clone()], &cross_add);
    add_u(&mut st.invalid[r.clone()], &invalid_add);
    add_u(&mut st.slot[r.clone()], &[1; LANES]);
    put!(xm, cxm);
    put!(ym, cym);
    put!(xa, cxa);
    put!(ya, cya);
    put!(em, cem);
    put!(ea, cea);
    let new_prev: U = is_charge.map(|c| if c != 0 { CHARGE } else { COMM });
    put!(prev_opt, new_prev);
    {
        // Same rounding as the scalar kernel: added only on valid slots.
        let dst = &mut st.throughput[r.clone()];
        for l in 0..LANES {
            let add = keep[l] & (valid_u[l] != 0);
            dst[l] = if add { dst[l] + thr_add[l] } else { dst[l] };
        }
    }
    let obs = &mut out.obs[r.clone()];
    for l in 0..LANES {
        obs[l] = [
            cxm[l] * 0.01,
            cym[l] * 0.01,
            sc.h_m * 0.01,
            cxa[l] * 0.01,
            cya[l] * 0.01,
            sc.h_a * 0.01,
            nx[l] * 0.01,
            ny[l] * 0.01,
            cem[l] / mmax[l],
            cea[l] / amax[l],
            lm[l] / mmax[l],
            la[l] / amax[l],
        ];
    }
    out.reward[r.clone()].copy_from_slice(&rew);
    out.reward_option[r.clone()].copy_from_slice(&rew_o);
    out.rate[r.clone()].copy_from_slice(&rate);
    out.done[r.clone()].fill(0);
    out.valid[r.clone()].copy_from_slice(&valid_u);
    out.option[r.clone()].copy_from_slice(&new_prev);
    // The fast path never executes TERM, so no lane it keeps starts returning.
    out.prev_option[r.clone()].copy_from_slice(&new_prev);
    out.returning[r.clone()].fill(false);
    slow
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The index is read from the float's bits; it must equal `as u32` of the same value (the
    /// shader's form) for every slot the fast path accepts.
    #[test]
    fn linked_index_from_bits_equals_the_integer_conversion() {
        for n_u in [1u32, 3, 7, 10, 64] {
            let inv_nu = 1.0 / n_u as f32;
            for k in [1u32, 2, 5, 12, 31, 32] {
                for n in 0..=FAST_SLOT_LIMIT {
                    let q = ((n as f32 + 0.5) * inv_nu).floor();
                    let kf = k as f32;
                    let old = (q - kf * ((q + 0.5) / kf).floor()) as u32;
                    assert_eq!(linked_index(n, inv_nu, k), old, "n {n} n_u {n_u} k {k}");
                    assert_eq!(old, (n / n_u) % k, "n {n} n_u {n_u} k {k}");
                }
            }
        }
    }
}
