//! Networks shared by every algorithm (dfdx 0.13, CPU): tanh actors, the centralised critic with a
//! split first layer (`W_o·o + W_M·a_M + W_A·a_A`, so no concatenation is needed), the option-value
//! head Q_Ω(o) ∈ R³ and the termination head β(o) ∈ [0, 1]³ (sigmoid applied by the caller).
//! Every network has two hidden ReLU layers of width `H` (MODEL.md §6 decision; `train.hidden`).

use crate::env::OBS_DIM;
use anyhow::{ensure, Result};
use dfdx::prelude::*;
use rayon::prelude::*;
use std::marker::PhantomData;

pub type Dev = Cpu;
/// A batch of rows of width `W`.
pub type Batch<const W: usize, T = NoneTape> = Tensor<(usize, Const<W>), f32, Dev, T>;
pub type Built<M> = <M as BuildOnDevice<Dev, f32>>::Built;

/// I → H → H → O, ReLU between layers, linear output.
pub type Mlp<const I: usize, const H: usize, const O: usize> =
    ((Linear<I, H>, ReLU), (Linear<H, H>, ReLU), Linear<H, O>);

/// An actor 12 → O with tanh outputs in [−1, 1].
pub type ActorNet<const O: usize, const H: usize> = Built<(Mlp<OBS_DIM, H, O>, Tanh)>;
/// A head 12 → 3 (Q_Ω, or β logits).
pub type OptionNet<const H: usize> = Built<Mlp<OBS_DIM, H, 3>>;

/// Q(o, a_M, a_A) with a split first layer.
#[derive(Clone, Debug)]
pub struct CriticNet<const H: usize, E: Dtype = f32, D: Storage<E> = Dev> {
    pub lo: modules::Linear<OBS_DIM, H, E, D>,
    pub lm: modules::UnbiasedLinear<3, H, E, D>,
    pub la: modules::UnbiasedLinear<2, H, E, D>,
    pub tail: (
        ReLU,
        modules::Linear<H, H, E, D>,
        ReLU,
        modules::Linear<H, 1, E, D>,
    ),
}

impl<const H: usize, E, D> TensorCollection<E, D> for CriticNet<H, E, D>
where
    E: Dtype + num_traits::Float + rand_distr::uniform::SampleUniform,
    D: Device<E>,
{
    type To<E2: Dtype, D2: Device<E2>> = CriticNet<H, E2, D2>;

    fn iter_tensors<V: ModuleVisitor<Self, E, D>>(
        visitor: &mut V,
    ) -> Result<Option<Self::To<V::E2, V::D2>>, V::Err> {
        visitor.visit_fields(
            (
                Self::module("lo", |s| &s.lo, |s| &mut s.lo),
                Self::module("lm", |s| &s.lm, |s| &mut s.lm),
                Self::module("la", |s| &s.la, |s| &mut s.la),
                Self::module("tail", |s| &s.tail, |s| &mut s.tail),
            ),
            |(lo, lm, la, tail)| CriticNet { lo, lm, la, tail },
        )
    }
}

impl<const H: usize> CriticNet<H, f32, Dev> {
    pub fn new(dev: &Dev) -> Self {
        CriticNet {
            lo: dev.build_module::<Linear<OBS_DIM, H>, f32>(),
            lm: dev.build_module::<UnbiasedLinear<3, H>, f32>(),
            la: dev.build_module::<UnbiasedLinear<2, H>, f32>(),
            tail: dev.build_module::<(ReLU, Linear<H, H>, ReLU, Linear<H, 1>), f32>(),
        }
    }
}

/// A contiguous tensor's values on the host, copied as one block. dfdx's `as_vec` walks a
/// strided index per element, which `perf` put at a fifth of an update. Every tensor the learners
/// read is contiguous (parameters, gradients and op outputs); a broadcast view would panic on the
/// length instead of being misread.
pub fn host<S: Shape, T>(t: &Tensor<S, f32, Dev, T>) -> Vec<f32> {
    let mut v = vec![0.0; t.shape().num_elements()];
    t.copy_into(&mut v);
    v
}

/// A tensor of `rows` rows of width W from a flat row-major slice.
pub fn batch<const W: usize>(dev: &Dev, flat: &[f32]) -> Batch<W> {
    debug_assert_eq!(flat.len() % W, 0);
    dev.tensor_from_vec(flat.to_vec(), (flat.len() / W, Const::<W>))
}

/// The 5 → 3 and 5 → 2 selection matrices that split a joint action (DDPOC) into (a_M, a_A) with
/// a differentiable matmul.
pub fn split_matrices(dev: &Dev) -> (Tensor<Rank2<5, 3>, f32, Dev>, Tensor<Rank2<5, 2>, f32, Dev>) {
    let mut sm = [[0.0f32; 3]; 5];
    let mut sa = [[0.0f32; 2]; 5];
    for (j, row) in sm.iter_mut().enumerate().take(3) {
        row[j] = 1.0;
    }
    sa[3][0] = 1.0;
    sa[4][1] = 1.0;
    (dev.tensor(sm), dev.tensor(sa))
}

/// Soft target update `target ← (1 − τ)·target + τ·online` (dfdx's `ema` takes the decay 1 − τ).
pub fn soft_update<M: TensorCollection<f32, Dev>>(target: &mut M, online: &M, tau: f64) {
    target.ema(online, 1.0 - tau);
}

/// Adam (β = 0.9, 0.999, ε = 1e-8: dfdx's defaults, and the same arithmetic as dfdx's CPU kernel)
/// with its step count and moments in host memory, so that a checkpoint holds them and a resumed
/// run continues bit for bit (dfdx's own `Adam` keeps them private).
pub struct Adam<M> {
    pub lr: f32,
    pub state: AdamState,
    model: PhantomData<fn(&M)>,
}

/// Adam's state: the step count and both moments of every trained tensor, in visiting order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AdamState {
    pub t: i32,
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

impl AdamState {
    /// Raw little-endian bytes: t, tensor count, then per tensor its length, m and v.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&(self.t as i64).to_le_bytes());
        b.extend_from_slice(&(self.m.len() as u64).to_le_bytes());
        for (m, v) in self.m.iter().zip(&self.v) {
            b.extend_from_slice(&(m.len() as u64).to_le_bytes());
            b.extend_from_slice(bytemuck::cast_slice(m));
            b.extend_from_slice(bytemuck::cast_slice(v));
        }
        b
    }

    pub fn from_bytes(b: &[u8]) -> Result<AdamState> {
        let mut at = 0usize;
        let word = |at: &mut usize| -> Result<u64> {
            ensure!(b.len() >= *at + 8, "optimiser state file is truncated");
            let w = u64::from_le_bytes(b[*at..*at + 8].try_into().expect("8 bytes"));
            *at += 8;
            Ok(w)
        };
        let t = word(&mut at)? as i64 as i32;
        let n = word(&mut at)? as usize;
        let mut s = AdamState {
            t,
            ..Default::default()
        };
        for _ in 0..n {
            let len = word(&mut at)? as usize;
            ensure!(b.len() >= at + 8 * len, "optimiser state file is truncated");
            let read = |lo: usize| -> Vec<f32> {
                b[lo..lo + 4 * len]
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect()
            };
            s.m.push(read(at));
            s.v.push(read(at + 4 * len));
            at += 8 * len;
        }
        ensure!(at == b.len(), "optimiser state file has trailing bytes");
        Ok(s)
    }
}

struct AdamVisit<'a> {
    lr: f32,
    state: &'a mut AdamState,
    grads: &'a mut Gradients<f32, Dev>,
    k: usize,
}

impl TensorVisitor<f32, Dev> for AdamVisit<'_> {
    type Viewer = ViewTensorMut;
    type Err = <Dev as HasErr>::Err;
    type E2 = f32;
    type D2 = Dev;

    fn visit<S: Shape>(
        &mut self,
        opts: TensorOptions<S, f32, Dev>,
        p: &mut Tensor<S, f32, Dev>,
    ) -> Result<Option<Tensor<S, f32, Dev>>, Self::Err> {
        if !opts.do_gradient_update {
            return Ok(None);
        }
        let k = self.k;
        self.k += 1;
        // Read in place (a mutable borrow is the only copy-free access dfdx offers).
        let g: &[f32] = self.grads.get_or_alloc_mut(p)?;
        let s = &mut *self.state;
        if s.m.len() <= k {
            s.m.resize(k + 1, Vec::new());
            s.v.resize(k + 1, Vec::new());
        }
        if s.m[k].len() != g.len() {
            s.m[k] = vec![0.0; g.len()];
            s.v[k] = vec![0.0; g.len()];
        }
        let step = adam_steps(self.lr, s.t, g, &mut s.m[k], &mut s.v[k]);
        // p − step as dfdx's axpy computes it, `p·1 + step·(−1)`: the bits of `p -= step`, with
        // no copy of p to the host and back.
        let step = p.device().tensor_from_vec(step, *p.shape());
        p.try_axpy(1.0, &step, -1.0)?;
        Ok(None)
    }
}

/// Adam's moments updated in place from the gradient `g`, and each parameter's step
/// `lr·m̂/(√v̂ + ε)` (to subtract), at step count `t`; on the pool in blocks for a large tensor
/// (every value is computed alone, so the bits do not depend on the blocks).
fn adam_steps(lr: f32, t: i32, g: &[f32], m: &mut [f32], v: &mut [f32]) -> Vec<f32> {
    let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
    let c1 = (1.0 - b1.powi(t)).recip();
    let c2 = (1.0 - b2.powi(t)).recip();
    let block = |g: &[f32], m: &mut [f32], v: &mut [f32], d: &mut [f32]| {
        for (((g, m), v), d) in g.iter().zip(m).zip(v).zip(d) {
            *m = *m * b1 + g * (1.0 - b1);
            *v = *v * b2 + g.powi(2) * (1.0 - b2);
            let m_hat = *m * c1;
            let v_hat = *v * c2;
            *d = lr * m_hat / (v_hat.sqrt() + eps);
        }
    };
    let mut d = vec![0.0f32; g.len()];
    match super::linear::pass_rows(g.len(), 1, 1) {
        None => block(g, m, v, &mut d),
        Some(r) => g
            .par_chunks(r)
            .zip(m.par_chunks_mut(r))
            .zip(v.par_chunks_mut(r))
            .zip(d.par_chunks_mut(r))
            .for_each(|(((g, m), v), d)| block(g, m, v, d)),
    }
    d
}

impl<M: TensorCollection<f32, Dev>> Adam<M> {
    /// One Adam step of every trained tensor of `m` from `grads`.
    pub fn update(&mut self, m: &mut M, grads: &mut Gradients<f32, Dev>) {
        self.state.t = self.state.t.checked_add(1).expect("Adam step count");
        let mut visit = AdamVisit {
            lr: self.lr,
            state: &mut self.state,
            grads,
            k: 0,
        };
        // The CPU device cannot fail here; every trained tensor of our graphs has a gradient.
        let _ = M::iter_tensors(&mut RecursiveWalker { m, f: &mut visit });
    }
}

/// Adam with the given learning rate.
pub fn adam<M: TensorCollection<f32, Dev>>(_m: &M, lr: f64) -> Adam<M> {
    Adam {
        lr: lr as f32,
        state: AdamState::default(),
        model: PhantomData,
    }
}

/// Applies an optimiser step. Returns false (and changes nothing) when the loss is not finite, so
/// a diverging run is reported instead of poisoning the weights.
pub fn step<M: TensorCollection<f32, Dev>>(
    opt: &mut Adam<M>,
    m: &mut M,
    loss: Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>>,
) -> (f32, bool) {
    let v = loss.array();
    if !v.is_finite() {
        return (v, false);
    }
    let mut grads = loss.backward();
    opt.update(m, &mut grads);
    (v, true)
}

/// Rows of a [`Batch`] back on the host.
pub fn rows<const W: usize, T: Tape<f32, Dev>>(t: &Batch<W, T>) -> Vec<[f32; W]> {
    let v = host(t);
    v.chunks_exact(W)
        .map(|c| {
            let mut r = [0.0; W];
            r.copy_from_slice(c);
            r
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Adam's step (moments on the pool in blocks, the parameters stepped by dfdx's axpy) gives
    /// the bits of the serial loop that copied each parameter to the host, subtracted its step
    /// and copied it back, for a weight above the blocks' threshold and a bias below it, over a
    /// few steps.
    #[test]
    fn adam_matches_the_host_loop() {
        let dev = Dev::seed_from_u64(7);
        let mut net = dev.build_module::<Linear<300, 256>, f32>();
        let mut opt = adam(&net, 1e-3);
        let mut reference = [(host(&net.weight), 0), (host(&net.bias), 1)];
        let mut state: Vec<(Vec<f32>, Vec<f32>)> = reference
            .iter()
            .map(|(w, _)| (vec![0.0; w.len()], vec![0.0; w.len()]))
            .collect();
        let mut rng = crate::rng::Pcg32::for_env(7, 0);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for t in 1..=3 {
            let x: Vec<f32> = (0..8 * 300).map(|_| rng.symmetric()).collect();
            let x: Batch<300> = dev.tensor_from_vec(x, (8, Const::<300>));
            let loss = net.forward(x.traced(net.alloc_grads())).square().mean();
            let mut grads = loss.backward();
            let gs = [host(&grads.get(&net.weight)), host(&grads.get(&net.bias))];
            pool.install(|| opt.update(&mut net, &mut grads));
            let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
            let c1 = (1.0 - b1.powi(t)).recip();
            let c2 = (1.0 - b2.powi(t)).recip();
            for ((w, k), g) in reference.iter_mut().zip(&gs) {
                let (m, v) = &mut state[*k];
                for (((p, g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                    *m = *m * b1 + g * (1.0 - b1);
                    *v = *v * b2 + g.powi(2) * (1.0 - b2);
                    let m_hat = *m * c1;
                    let v_hat = *v * c2;
                    *p -= 1e-3f32 * m_hat / (v_hat.sqrt() + eps);
                }
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&host(&net.weight)),
                bits(&reference[0].0),
                "step {t} weight"
            );
            assert_eq!(
                bits(&host(&net.bias)),
                bits(&reference[1].0),
                "step {t} bias"
            );
            for (k, (m, v)) in state.iter().enumerate() {
                assert_eq!(bits(&opt.state.m[k]), bits(m), "step {t} m {k}");
                assert_eq!(bits(&opt.state.v[k]), bits(v), "step {t} v {k}");
            }
        }
        assert_eq!(opt.state.t, 3);
    }
}
