//! OC (option-critic baseline, MODEL.md §6): the option level of MADDPOC (Q_Ω, β, masking), and for
//! COMM a Gaussian intra-option policy π(a|o) = N(μ(o), diag σ²) with a learned, state-independent
//! log σ, trained by the policy gradient −A_Ω(o, a) log π(a|o). A_Ω is the one-step option
//! advantage `s·r + γ^k(1 − done) Q_Ω(o', COMM) − Q_Ω(o, COMM)` from the current Q_Ω (no
//! importance weights for replayed actions). No noise schedule: exploration is π's own σ.

use super::dense::Run;
use super::maddpoc::mask_of;
use super::nets::{adam, batch, rows, step, Adam, AdamState, Batch, Dev, Mlp};
use super::options::OptionLearner;
use super::replay::{column, da, Replay};
use super::transitions::CommPrice;
use super::{Agent, Explore, Losses, Persist};
use crate::config::Config;
use crate::env::{ACT_DIM, COMM, OBS_DIM};
use crate::rng::Pcg32;
use dfdx::prelude::*;
use rand_distr::{Distribution, StandardNormal};

/// The mean network μ(o) (tanh outputs), generic over dtype and device for dfdx's visitors.
pub type MeanNet<const H: usize, E, D> = (
    (
        (modules::Linear<OBS_DIM, H, E, D>, ReLU),
        (modules::Linear<H, H, E, D>, ReLU),
        modules::Linear<H, ACT_DIM, E, D>,
    ),
    Tanh,
);

/// Mean network and log σ.
#[derive(Clone, Debug)]
pub struct Gaussian<const H: usize, E: Dtype = f32, D: Storage<E> = Dev> {
    pub mu: MeanNet<H, E, D>,
    pub log_std: Tensor<Rank1<ACT_DIM>, E, D>,
}

impl<const H: usize, E, D> TensorCollection<E, D> for Gaussian<H, E, D>
where
    E: Dtype + num_traits::Float + rand_distr::uniform::SampleUniform,
    D: Device<E>,
{
    type To<E2: Dtype, D2: Device<E2>> = Gaussian<H, E2, D2>;

    fn iter_tensors<V: ModuleVisitor<Self, E, D>>(
        visitor: &mut V,
    ) -> Result<Option<Self::To<V::E2, V::D2>>, V::Err> {
        visitor.visit_fields(
            (
                Self::module("mu", |s| &s.mu, |s| &mut s.mu),
                Self::tensor(
                    "log_std",
                    |s| &s.log_std,
                    |s| &mut s.log_std,
                    TensorOptions::reset_with(|t| t.try_fill_with_zeros()),
                ),
            ),
            |(mu, log_std)| Gaussian { mu, log_std },
        )
    }
}

/// log σ is kept in this range when sampling and in the loss.
const LOG_STD: (f32, f32) = (-5.0, 0.5);

pub struct Oc<const H: usize> {
    pub dev: Dev,
    pub pi: Gaussian<H>,
    opt: Adam<Gaussian<H>>,
    pub options: OptionLearner<H>,
    reward_scale: f32,
    price: CommPrice,
}

impl<const H: usize> Oc<H> {
    pub fn new(cfg: &Config, dev: &Dev) -> Self {
        let mu = dev.build_module::<(Mlp<OBS_DIM, H, ACT_DIM>, Tanh), f32>();
        // σ starts at the paper's σ0 for the DDPG methods, so early exploration is comparable.
        let s0 = super::noise::sigma0(&cfg.train).map(|s| s.max(1e-3).ln());
        let pi = Gaussian {
            mu,
            log_std: dev.tensor(s0),
        };
        Oc {
            dev: dev.clone(),
            opt: adam(&pi, cfg.train.lr_actor),
            pi,
            options: OptionLearner::new(dev, &cfg.train, mask_of(cfg, true)),
            reward_scale: cfg.train.reward_scale as f32,
            price: CommPrice::of(cfg),
        }
    }

    /// −mean(A · log π(a|o)) on a D_A minibatch; returns (loss, finite).
    fn policy_step(&mut self, rows_: &[f32]) -> (f32, bool) {
        let w = da::WIDTH;
        let n = rows_.len() / w;
        let o_flat = column(rows_, w, da::O, da::O + OBS_DIM);
        let o2_flat = column(rows_, w, da::O2, da::O2 + OBS_DIM);
        let a = column(rows_, w, da::A, da::A + ACT_DIM);
        let r = column(rows_, w, da::R, da::R + 1);
        let done = column(rows_, w, da::DONE, da::DONE + 1);
        let disc = column(rows_, w, da::DISC, da::DISC + 1);
        let o: Batch<OBS_DIM> = batch(&self.dev, &o_flat);
        let o2: Batch<OBS_DIM> = batch(&self.dev, &o2_flat);
        let q = rows(&self.options.q.run_in_update(o.clone()));
        let q2 = rows(&self.options.q.run_in_update(o2));
        let c = COMM as usize;
        let adv: Vec<f32> = (0..n)
            .map(|i| self.reward_scale * r[i] + disc[i] * (1.0 - done[i]) * q2[i][c] - q[i][c])
            .collect();
        // log π(a|o) = Σ_j −(a_j − μ_j)² / (2σ_j²) − log σ_j  (+ const).
        let mu = self.pi.mu.run(o.traced(self.pi.alloc_grads()));
        let ls = self
            .pi
            .log_std
            .retaped::<OwnedTape<f32, Dev>>()
            .clamp(LOG_STD.0, LOG_STD.1)
            .broadcast_like(&(n, Const::<ACT_DIM>));
        let (lsv, lst) = ls.split_tape();
        let a_t: Batch<ACT_DIM> = batch(&self.dev, &a);
        let inv_var = (lsv.clone().put_tape(lst) * -2.0).exp();
        let logp = ((mu - a_t).square() * inv_var * -0.5 - lsv.retaped::<OwnedTape<f32, Dev>>())
            .sum::<(usize,), Axis<1>>();
        let adv_t = self.dev.tensor_from_vec(adv, (n,));
        let loss = (logp * adv_t).mean() * -1.0;
        step(&mut self.opt, &mut self.pi, loss)
    }
}

impl<const H: usize> Agent for Oc<H> {
    fn act(
        &mut self,
        obs: &[[f32; OBS_DIM]],
        prev: &[u32],
        explore: Option<&Explore>,
        rng: &mut Pcg32,
    ) -> (Vec<u32>, Vec<[f32; ACT_DIM]>) {
        let opts = self.options.choose(obs, prev, explore, rng);
        let mut u = rows(
            &self
                .pi
                .mu
                .run(batch::<OBS_DIM>(&self.dev, obs.as_flattened())),
        );
        // Sample from π while exploring (σ = 0 requests the mean, as in greedy evaluation).
        if let Some(e) = explore {
            let ls = self.pi.log_std.array();
            for (ui, sg) in u.iter_mut().zip(&e.sigma) {
                if sg.iter().all(|s| *s == 0.0) {
                    continue;
                }
                for (j, v) in ui.iter_mut().enumerate() {
                    let z: f32 = StandardNormal.sample(rng);
                    *v = (*v + ls[j].clamp(LOG_STD.0, LOG_STD.1).exp() * z).clamp(-1.0, 1.0);
                }
            }
        }
        (opts, u)
    }

    fn update(&mut self, da_: &Replay, dw: &Replay, batch: usize, rng: &mut Pcg32) -> Losses {
        let mut out = Losses::default();
        if !dw.is_empty() {
            let l = self.options.update(&dw.sample(batch, rng));
            out.q_omega = l.q;
            out.beta = l.beta;
            out.nonfinite |= !l.finite;
        }
        if !da_.is_empty() {
            let mut rows = da_.sample(batch, rng);
            self.price.apply(&mut rows);
            let (l, ok) = self.policy_step(&rows);
            out.actor = l;
            out.nonfinite |= !ok;
        }
        out
    }

    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        let mut v = vec![("policy", Persist::new(&mut self.pi))];
        v.extend(self.options.persist());
        v
    }

    fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        let mut v = vec![("policy", &mut self.opt.state)];
        v.extend(self.options.optimizers());
        v
    }
}
