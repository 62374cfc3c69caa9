//! The learners' forward pass: dense layers `act(x·Wᵀ + b)` whose bias add, sums and ReLU run as
//! one pass over the batch, forward and backward, around the matrix products of [`super::linear`]
//! (dfdx's own untaped, gemm 0.19 on a tape).
//!
//! Why: dfdx 0.13 runs a broadcast bias add, each `+` of two layers and a ReLU as separate
//! element-wise kernels that compute a strided index per element and allocate zeroed buffers;
//! `perf` put about a quarter of a MADDPOC update (width 128, batch 256) there. Untaped (acting,
//! evaluation, the target networks), the pass does dfdx's additions in dfdx's order
//! (`((x·W_oᵀ + b) + x_1·W_1ᵀ) + …`, then `max(·, 0)`), so its output is bit-identical to the dfdx
//! module graph and every committed policy flies as it did. Taped (the losses), each layer is one
//! op of [`super::linear`]; outputs and gradients agree with dfdx's graph to rounding
//! (`tests::fused_dense_*`). The modules, their parameters and checkpoints stay dfdx's; only
//! `forward` is replaced by [`Run`].

use super::linear::{fused, map_rows, pass_rows, zip_map_rows, Grads, Part, Rows};
use super::nets::{host, Batch, CriticNet, Dev};
use crate::env::OBS_DIM;
use dfdx::prelude::*;
use rayon::prelude::*;

type Lin<const I: usize, const O: usize> = modules::Linear<I, O, f32, Dev>;

/// A built `Mlp<I, H, O>` (two ReLU hidden layers, linear output).
pub type MlpNet<const I: usize, const H: usize, const O: usize> =
    ((Lin<I, H>, ReLU), (Lin<H, H>, ReLU), Lin<H, O>);

/// The forward pass of a learner's network, taped or not. Its input is data (observations): no
/// gradient flows back to it, only to the network's parameters.
pub trait Run<const I: usize, const O: usize> {
    /// Taped: the fused ops of [`super::linear`]. Untaped (acting, evaluation): dfdx's products,
    /// bit for bit as every committed policy was flown.
    fn run<T: Tape<f32, Dev> + Merge<T>>(&self, x: Batch<I, T>) -> Batch<O, T>;
    /// Untaped, inside an update (targets, bootstraps): the taped passes' products, which are
    /// faster; these values only feed the losses.
    fn run_in_update(&self, x: Batch<I>) -> Batch<O>;
}

impl<const I: usize, const H: usize, const O: usize> Run<I, O> for MlpNet<I, H, O> {
    fn run<T: Tape<f32, Dev> + Merge<T>>(&self, x: Batch<I, T>) -> Batch<O, T> {
        mlp(self, x, T::OWNS_TAPE)
    }

    fn run_in_update(&self, x: Batch<I>) -> Batch<O> {
        mlp(self, x, true)
    }
}

fn mlp<const I: usize, const H: usize, const O: usize, T: Tape<f32, Dev> + Merge<T>>(
    net: &MlpNet<I, H, O>,
    x: Batch<I, T>,
    fast: bool,
) -> Batch<O, T> {
    let h = dense(&net.0 .0, (x, None), true, Grads::WEIGHT, fast);
    let h = dense(&net.1 .0, h, true, Grads::ALL, fast);
    dense(&net.2, h, false, Grads::ALL, fast).0
}

/// An actor: the MLP, then tanh (dfdx's, already a single contiguous pass).
impl<const I: usize, const H: usize, const O: usize> Run<I, O> for (MlpNet<I, H, O>, Tanh) {
    fn run<T: Tape<f32, Dev> + Merge<T>>(&self, x: Batch<I, T>) -> Batch<O, T> {
        self.0.run(x).tanh()
    }

    fn run_in_update(&self, x: Batch<I>) -> Batch<O> {
        self.0.run_in_update(x).tanh()
    }
}

impl<const H: usize> CriticNet<H> {
    /// Q-values, one per row: `ReLU(W_o·o + b + W_M·a_M + W_A·a_A)`, then the tail. The tape (if
    /// any) of `o` is merged with those of the actions. With `layer_norm` (`train.critic_layer_norm`)
    /// each hidden pre-activation is normalised over its H units before the ReLU. On a tape,
    /// `train` says what the loss trains: the critic's weights (the critic step; the inputs
    /// are data), or the actions through a frozen critic (the actor step).
    pub fn q<T: Tape<f32, Dev> + Merge<T>>(
        &self,
        o: Batch<OBS_DIM, T>,
        a_m: Batch<3, T>,
        a_a: Batch<2, T>,
        layer_norm: bool,
        train: Train,
    ) -> Batch<1, T> {
        self.q_with(o, a_m, a_a, layer_norm, train, T::OWNS_TAPE)
    }

    /// [`CriticNet::q`] untaped inside an update (the TD target), with the taped passes'
    /// products (see [`Run::run_in_update`]).
    pub fn q_in_update(
        &self,
        o: Batch<OBS_DIM>,
        a_m: Batch<3>,
        a_a: Batch<2>,
        layer_norm: bool,
    ) -> Batch<1> {
        self.q_with(o, a_m, a_a, layer_norm, Train::Weights, true)
    }

    fn q_with<T: Tape<f32, Dev> + Merge<T>>(
        &self,
        o: Batch<OBS_DIM, T>,
        a_m: Batch<3, T>,
        a_a: Batch<2, T>,
        layer_norm: bool,
        train: Train,
        fast: bool,
    ) -> Batch<1, T> {
        let (first, rest, action) = match train {
            Train::Weights => (Grads::WEIGHT, Grads::ALL, Grads::WEIGHT),
            Train::Actions => (Grads::NONE, Grads::INPUT, Grads::INPUT),
        };
        let h = if fast {
            let (po, to) = Part::new(o, &self.lo.weight, first);
            let (pm, tm) = Part::new(a_m, &self.lm.weight, action);
            let (pa, ta) = Part::new(a_a, &self.la.weight, action);
            let tape = to.merge(tm).merge(ta);
            let (h, rows) = fused(
                vec![po, pm, pa],
                &self.lo.bias,
                !layer_norm,
                first.weight,
                tape,
            );
            (h, Some(rows))
        } else {
            let zo = o.matmul(self.lo.weight.retaped::<T>().permute());
            let zm = a_m.matmul(self.lm.weight.retaped::<T>().permute());
            let za = a_a.matmul(self.la.weight.retaped::<T>().permute());
            (sum_bias_act([zo, zm, za], &self.lo.bias, !layer_norm), None)
        };
        let h = norm_relu(h, layer_norm);
        let h = dense(&self.tail.1, h, !layer_norm, rest, fast);
        let h = norm_relu(h, layer_norm);
        dense(&self.tail.3, h, false, rest, fast).0
    }
}

/// What a critic's loss trains (see [`CriticNet::q`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Train {
    Weights,
    Actions,
}

/// LayerNorm without the elementwise affine (its scale and shift would be parameters the
/// checkpoints do not have; the next layer's weights absorb them), then ReLU, as one fused pass
/// forward and one backward: `max((z − μ)/√(σ² + ε), 0)` with μ, σ² the row's mean and (biased)
/// variance over its H units. `on` false passes `z` through (its ReLU, if any, was already fused
/// into the layer). dfdx's `normalize` runs this as about ten strided kernels each way, which
/// doubled a CT-MADDPG run's wall time; the fused pass agrees with it to rounding
/// (`tests::fused_norm_*`). `z` comes with its values on the host where its op gave them
/// ([`Rows`]), and so does the output.
pub fn norm_relu<const H: usize, T: Tape<f32, Dev> + Merge<T>>(
    (z, z_rows): (Batch<H, T>, Option<Rows<H>>),
    on: bool,
) -> (Batch<H, T>, Option<Rows<H>>) {
    if !on {
        return (z, z_rows);
    }
    const EPS: f32 = 1e-5;
    // Each row's sums run in column order, as a plain per-row loop would; LANES rows advance
    // side by side so that their dependency chains overlap (one row's chain alone is
    // latency-bound, H additions long). The arithmetic, and so every bit, is that of the
    // per-row loop.
    const LANES: usize = 8;
    let (z, tape) = z.split_tape();
    let rows = z.shape().0;
    let mut xhat = match &z_rows {
        Some(r) => r.as_slice().to_vec(),
        None => host(&z),
    };
    let mut inv = vec![0.0f32; rows];
    // Blocks of LANES rows, shared out over the pool for a large batch (every row's arithmetic
    // is the same whichever task runs it).
    let normalise = |xhat: &mut [f32], inv: &mut [f32]| {
        for (block, inv) in xhat.chunks_mut(LANES * H).zip(inv.chunks_mut(LANES)) {
            let n = inv.len();
            let (mut mean, mut var) = ([-0.0f32; LANES], [-0.0f32; LANES]); // `Sum`'s start
            for j in 0..H {
                for r in 0..n {
                    mean[r] += block[r * H + j];
                }
            }
            mean.iter_mut().for_each(|m| *m /= H as f32);
            for j in 0..H {
                for r in 0..n {
                    let d = block[r * H + j] - mean[r];
                    var[r] += d * d;
                }
            }
            for r in 0..n {
                inv[r] = (var[r] / H as f32 + EPS).sqrt().recip();
                for x in &mut block[r * H..(r + 1) * H] {
                    *x = (*x - mean[r]) * inv[r];
                }
            }
        }
    };
    let task = pass_rows(rows, H, LANES);
    match task {
        None => normalise(&mut xhat, &mut inv),
        Some(r) => xhat
            .par_chunks_mut(r * H)
            .zip(inv.par_chunks_mut(r))
            .for_each(|(x, i)| normalise(x, i)),
    }
    let out = map_rows(&xhat, H, |x| x.max(0.0));
    let (y, y_rows) = Rows::tensor(z.device(), out);
    if !T::OWNS_TAPE {
        return (y.put_tape(tape), Some(y_rows));
    }
    let y_id = y.clone();
    let mut tape = tape;
    tape.add_backward_op(move |grads| {
        let go = std::mem::take(&mut **grads.get_or_alloc_mut(&y_id)?);
        // g: the gradient through the ReLU (its output > 0 where x̂ > 0).
        let g = zip_map_rows(&go, &xhat, H, |g, xh| if xh > 0.0 { g } else { 0.0 });
        // dz = (g − mean(g) − x̂·mean(g·x̂)) / √(σ² + ε), rows in blocks as above.
        let backward = |gz: &mut [f32], g: &[f32], xh: &[f32], inv: &[f32]| {
            for (((gz, g), xh), inv) in gz
                .chunks_mut(LANES * H)
                .zip(g.chunks(LANES * H))
                .zip(xh.chunks(LANES * H))
                .zip(inv.chunks(LANES))
            {
                let n = inv.len();
                let (mut mg, mut mgx) = ([0.0f32; LANES], [0.0f32; LANES]);
                for j in 0..H {
                    for r in 0..n {
                        let k = r * H + j;
                        mg[r] += g[k];
                        mgx[r] += g[k] * xh[k];
                    }
                }
                for r in 0..n {
                    let (mg, mgx) = (mg[r] / H as f32, mgx[r] / H as f32);
                    for k in r * H..(r + 1) * H {
                        gz[k] += inv[r] * (g[k] - mg - xh[k] * mgx);
                    }
                }
            }
        };
        let gz = grads.get_or_alloc_mut(&z)?;
        match task {
            None => backward(gz, &g, &xhat, &inv),
            Some(r) => gz
                .par_chunks_mut(r * H)
                .zip(g.par_chunks(r * H))
                .zip(xhat.par_chunks(r * H))
                .zip(inv.par_chunks(r))
                .for_each(|(((gz, g), xh), inv)| backward(gz, g, xh, inv)),
        }
        **grads.get_or_alloc_mut(&y_id)? = go;
        Ok(())
    });
    (y.put_tape(tape), Some(y_rows))
}

/// `act(x·Wᵀ + b)` for a dfdx `Linear`: `fast` (always on a tape) one fused op ([`fused`],
/// computing the gradients `grads` asks for, the bias's with the weight's), reading `x` in place
/// where its [`Rows`] come with it and returning the output's; else dfdx's matmul and then
/// [`sum_bias_act`].
pub fn dense<const I: usize, const O: usize, T: Tape<f32, Dev> + Merge<T>>(
    l: &Lin<I, O>,
    (x, x_rows): (Batch<I, T>, Option<Rows<I>>),
    relu: bool,
    grads: Grads,
    fast: bool,
) -> (Batch<O, T>, Option<Rows<O>>) {
    if fast || T::OWNS_TAPE {
        let (p, tape) = match x_rows {
            Some(r) => Part::read(x, r, &l.weight, grads),
            None => Part::new(x, &l.weight, grads),
        };
        let (y, rows) = fused(vec![p], &l.bias, relu, grads.weight, tape);
        return (y, Some(rows));
    }
    let z = x.matmul(l.weight.retaped::<T>().permute());
    (sum_bias_act([z], &l.bias, relu), None)
}

/// `act(((p_0 + b) + p_1) + …)` row by row; `relu` false is the identity. The untaped passes'
/// layer (acting and evaluation), in dfdx's order of additions.
pub fn sum_bias_act<const O: usize, const N: usize, T: Tape<f32, Dev> + Merge<T>>(
    parts: [Batch<O, T>; N],
    bias: &Tensor<Rank1<O>, f32, Dev>,
    relu: bool,
) -> Batch<O, T> {
    let mut tape = T::default();
    let parts = parts.map(|p| {
        let (p, t) = p.split_tape();
        tape = std::mem::take(&mut tape).merge(t);
        p
    });
    let rows = parts[0].shape().0;
    let b = host(bias);
    // dfdx's public API reads a tensor only by copying it; the first copy becomes the output.
    let mut out = host(&parts[0]);
    let rest: Vec<Vec<f32>> = parts[1..].iter().map(host).collect();
    for (i, row) in out.chunks_exact_mut(O).enumerate() {
        for (j, (y, b)) in row.iter_mut().zip(&b).enumerate() {
            let mut s = *y + b;
            for p in &rest {
                s += p[i * O + j];
            }
            *y = if relu { s.max(0.0) } else { s };
        }
    }
    // Only untaped passes come here (a taped layer is one op of `super::linear`), so there is
    // no backward pass to register.
    debug_assert!(!T::OWNS_TAPE, "sum_bias_act on a tape");
    let dev = parts[0].device().clone();
    dev.tensor_from_vec(out, (rows, Const::<O>)).put_tape(tape)
}
