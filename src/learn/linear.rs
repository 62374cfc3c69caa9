//! `x·Wᵀ` on a tape, with `gemm` 0.19 called directly: the learners' taped matrix products
//! (every product of an update's forward and backward passes).
//!
//! Why not dfdx's `matmul`: dfdx 0.13 calls `gemm` 0.15 with every rayon thread for every
//! product, so a thin product (batch × 12 × 128, or any product at batch 128) pays the pool's
//! hand-off for less work than one thread does alone; its n = 1 path (every critic's last layer)
//! runs at a fifth of the rate of 0.19's; it cannot use AVX-512 on stable Rust (0.19 picks it at
//! run time); and its backward computes every gradient, also those nobody reads (the critic's
//! weights in the actor step, the observation's). This op runs the same product with the
//! operands laid out as dfdx lays them, threads only where a product is large enough to pay for
//! them, and computes only the gradients asked for ([`Grads`]).
//!
//! The op also fuses the bias add and the ReLU, so a layer is one op on the tape (no separate
//! product output, its copy and its gradient buffer). Inside an update the untaped passes (target
//! networks, bootstraps) use it too; acting and evaluation keep dfdx's product and
//! [`super::dense::sum_bias_act`], so that a committed policy flies exactly as it did when it
//! was trained (`tests/results.rs`).

use super::nets::{host, Batch, Dev};
use dfdx::prelude::*;
use dfdx::tensor::CpuError;

/// Which gradients a taped product computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grads {
    /// d/dx: false where x is data (an observation, a stored action).
    pub input: bool,
    /// d/dW: false where W is not being trained by this loss (the critic in the actor step).
    pub weight: bool,
}

impl Grads {
    pub const ALL: Grads = Grads {
        input: true,
        weight: true,
    };
    /// The first layer of a network fed with data.
    pub const WEIGHT: Grads = Grads {
        input: false,
        weight: true,
    };
    /// A frozen layer fed with data: nothing to compute.
    pub const NONE: Grads = Grads {
        input: false,
        weight: false,
    };
    /// A frozen layer that passes gradients on to its input.
    pub const INPUT: Grads = Grads {
        input: true,
        weight: false,
    };
}

/// Multiply-adds below which a product runs on the calling thread, where waking the pool would
/// cost more than the other thread saves (a batch-128 first layer runs alone; the value was
/// chosen, not tuned: docs/PERFORMANCE.md, "Issue #30").
const PARALLEL_MACS: usize = 1 << 19;

/// `dst (m×n) = [dst +] lhs (m×k) · rhs (k×n)`, each operand given by its pointer and its
/// (row, column) strides in elements.
///
/// # Safety
/// Every operand must cover the strided extent its shape implies, and `dst` must not alias the
/// inputs.
#[allow(clippy::too_many_arguments)]
unsafe fn product(
    (m, n, k): (usize, usize, usize),
    dst: (*mut f32, isize, isize),
    accumulate: bool,
    lhs: (*const f32, isize, isize),
    rhs: (*const f32, isize, isize),
) {
    let par = if m * n * k >= PARALLEL_MACS {
        gemm19::Parallelism::Rayon(rayon::current_num_threads())
    } else {
        gemm19::Parallelism::None
    };
    // gemm's convention: dst = alpha·dst + beta·lhs·rhs, dst read only when `read_dst`.
    gemm19::gemm(
        m, n, k, dst.0, dst.2, dst.1, accumulate, lhs.0, lhs.2, lhs.1, rhs.0, rhs.2, rhs.1, 1.0,
        1.0, false, false, false, par,
    );
}

/// A part's backward pass: (gradients, the layer's output gradient, x, W) → its gradients.
type PartBackward =
    Box<dyn FnOnce(&mut Gradients<f32, Dev>, &[f32], Vec<f32>, Vec<f32>) -> Result<(), CpuError>>;

/// One product `x·Wᵀ` of a fused layer, its operands copied to the host, and the backward pass
/// that gives it the gradients `grads` asks for.
pub struct Part {
    rows: usize,
    /// Input width (I) and output width (O).
    dims: (usize, usize),
    xs: Vec<f32>,
    ws: Vec<f32>,
    backward: PartBackward,
}

impl Part {
    /// `x·Wᵀ` for `x` (m×I) and `W` (O×I, as dfdx stores a `Linear`'s weight); `x`'s tape (if
    /// any) is returned for the caller to merge.
    pub fn new<const I: usize, const O: usize, T: Tape<f32, Dev>>(
        x: Batch<I, T>,
        w: &Tensor<Rank2<O, I>, f32, Dev>,
        grads: Grads,
    ) -> (Part, T) {
        let (x, tape) = x.split_tape();
        let rows = x.shape().0;
        let (xs, ws) = (host(&x), host(w));
        let w = w.clone();
        let backward = Box::new(
            move |g: &mut Gradients<f32, Dev>, go: &[f32], xs: Vec<f32>, ws: Vec<f32>| {
                if grads.input {
                    let gx = g.get_or_alloc_mut(&x)?;
                    // dx (m×I) += g (m×O) · W (O×I). SAFETY: each operand is the contiguous
                    // row-major extent its shape says; gx is its own buffer.
                    unsafe {
                        product(
                            (rows, I, O),
                            (gx.as_mut_ptr(), I as isize, 1),
                            true,
                            (go.as_ptr(), O as isize, 1),
                            (ws.as_ptr(), I as isize, 1),
                        );
                    }
                }
                if grads.weight {
                    let gw = g.get_or_alloc_mut(&w)?;
                    // dW (O×I) += gᵀ (O×m) · x (m×I); gᵀ read through g with its strides swapped.
                    unsafe {
                        product(
                            (O, I, rows),
                            (gw.as_mut_ptr(), I as isize, 1),
                            true,
                            (go.as_ptr(), 1, O as isize),
                            (xs.as_ptr(), I as isize, 1),
                        );
                    }
                }
                Ok(())
            },
        );
        let part = Part {
            rows,
            dims: (I, O),
            xs,
            ws,
            backward,
        };
        (part, tape)
    }
}

/// `act(b + Σ x_i·W_iᵀ)` on a tape, as one op: the bias is written into every row, each product
/// accumulated onto it, then the ReLU (if `relu`) in place. Backward: the ReLU's mask, then each
/// part's gradients and the bias's (summed over rows in row order) when `bias_grad`.
pub fn fused<const O: usize, T: Tape<f32, Dev>>(
    parts: Vec<Part>,
    bias: &Tensor<Rank1<O>, f32, Dev>,
    relu: bool,
    bias_grad: bool,
    mut tape: T,
) -> Batch<O, T> {
    let rows = parts[0].rows;
    let b = host(bias);
    let mut out: Vec<f32> = Vec::with_capacity(rows * O);
    for _ in 0..rows {
        out.extend_from_slice(&b);
    }
    for p in &parts {
        debug_assert_eq!((p.rows, p.dims.1), (rows, O));
        let i = p.dims.0;
        // SAFETY: out m×O, xs m×I, ws O×I, contiguous row-major; Wᵀ read with swapped strides.
        unsafe {
            product(
                (rows, O, i),
                (out.as_mut_ptr(), O as isize, 1),
                true,
                (p.xs.as_ptr(), i as isize, 1),
                (p.ws.as_ptr(), 1, i as isize),
            );
        }
    }
    // ReLU's derivative as 0/1 factors: its input > 0, which is its output > 0. As dfdx does,
    // the backward multiplies (so a NaN gradient stays NaN where the unit is off), and a
    // multiply vectorises where a conditional store does not.
    let mask: Vec<f32> = if relu {
        out.iter_mut()
            .map(|y| {
                *y = y.max(0.0);
                if *y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    let y = bias.device().tensor_from_vec(out, (rows, Const::<O>));
    let (y_id, bias) = (y.clone(), bias.clone());
    tape.add_backward_op(move |g| {
        let mut go = std::mem::take(&mut **g.get_or_alloc_mut(&y_id)?);
        for (g, m) in go.iter_mut().zip(&mask) {
            *g *= m;
        }
        for p in parts {
            (p.backward)(g, &go, p.xs, p.ws)?;
        }
        if bias_grad {
            let gb = g.get_or_alloc_mut(&bias)?;
            for row in go.chunks_exact(O) {
                for (gb, g) in gb.iter_mut().zip(row) {
                    *gb += g;
                }
            }
        }
        **g.get_or_alloc_mut(&y_id)? = go;
        Ok(())
    });
    y.put_tape(tape)
}

#[cfg(test)]
mod tests {

    /// The products give the same bits on one thread and on the pool, for the shapes of an
    /// update (forward x·Wᵀ, dW = gᵀ·x whose inner dimension is the batch, the n = 1 and m = 1
    /// paths): a run's results do not depend on the thread count.
    #[test]
    fn products_are_the_same_on_any_thread_count() {
        let mut rng = crate::rng::Pcg32::for_env(1, 0);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for (m, n, k, lhs_t) in [
            (1024, 256, 256, false),
            (256, 256, 1024, true),
            (4096, 1, 256, false),
            (1, 256, 4096, true),
        ] {
            let lhs: Vec<f32> = (0..m * k).map(|_| rng.symmetric()).collect();
            let rhs: Vec<f32> = (0..k * n).map(|_| rng.symmetric()).collect();
            let run = |par: bool| {
                let (lhs, rhs) = (&lhs, &rhs);
                pool.install(move || {
                    let mut out = vec![0.25f32; m * n];
                    let l = if lhs_t {
                        (lhs.as_ptr(), 1, m as isize)
                    } else {
                        (lhs.as_ptr(), k as isize, 1)
                    };
                    let par = if par {
                        gemm19::Parallelism::Rayon(2)
                    } else {
                        gemm19::Parallelism::None
                    };
                    // SAFETY: out m×n, lhs m×k (or its transpose's storage), rhs k×n.
                    unsafe {
                        gemm19::gemm(
                            m,
                            n,
                            k,
                            out.as_mut_ptr(),
                            1,
                            n as isize,
                            true,
                            l.0,
                            l.2,
                            l.1,
                            rhs.as_ptr(),
                            1,
                            n as isize,
                            1.0,
                            1.0,
                            false,
                            false,
                            false,
                            par,
                        );
                    }
                    out
                })
            };
            let (a, b) = (run(false), run(true));
            let d = a
                .iter()
                .zip(&b)
                .filter(|(x, y)| x.to_bits() != y.to_bits())
                .count();
            assert_eq!(d, 0, "{m}x{n}x{k}: {d} of {} differ", m * n);
        }
    }
}
