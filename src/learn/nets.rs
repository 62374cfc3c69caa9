//! Networks shared by every algorithm (dfdx 0.13, CPU): tanh actors, the centralised critic with a
//! split first layer (`W_o·o + W_M·a_M + W_A·a_A`, so no concatenation is needed), the option-value
//! head Q_Ω(o) ∈ R³ and the termination head β(o) ∈ [0, 1]³ (sigmoid applied by the caller).
//! Every network has two hidden ReLU layers of width `H` (SPEC §6 decision; `train.hidden`).

use crate::env::OBS_DIM;
use dfdx::optim::{Adam, AdamConfig};
use dfdx::prelude::*;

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

    /// Q-values, one per row. The tape (if any) of `o` is merged with those of the actions.
    pub fn q<T: Tape<f32, Dev> + Merge<T>>(
        &self,
        o: Batch<OBS_DIM, T>,
        a_m: Batch<3, T>,
        a_a: Batch<2, T>,
    ) -> Batch<1, T> {
        let h = self.lo.forward(o) + self.lm.forward(a_m) + self.la.forward(a_a);
        self.tail.forward(h)
    }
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

/// Adam with the given learning rate and dfdx's defaults otherwise.
pub fn adam<M: TensorCollection<f32, Dev>>(m: &M, lr: f64) -> Adam<M, f32, Dev> {
    Adam::new(
        m,
        AdamConfig {
            lr,
            ..Default::default()
        },
    )
}

/// Applies an optimiser step. Returns false (and changes nothing) when the loss is not finite, so
/// a diverging run is reported instead of poisoning the weights.
pub fn step<M: TensorCollection<f32, Dev>>(
    opt: &mut Adam<M, f32, Dev>,
    m: &mut M,
    loss: Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>>,
) -> (f32, bool) {
    let v = loss.array();
    if !v.is_finite() {
        return (v, false);
    }
    let grads = loss.backward();
    // Parameters without a gradient (none in our graphs) are not an error worth stopping for.
    let _ = opt.update(m, &grads);
    (v, true)
}

/// Rows of a [`Batch`] back on the host.
pub fn rows<const W: usize, T: Tape<f32, Dev>>(t: &Batch<W, T>) -> Vec<[f32; W]> {
    let v = t.as_vec();
    v.chunks_exact(W)
        .map(|c| {
            let mut r = [0.0; W];
            r.copy_from_slice(c);
            r
        })
        .collect()
}
