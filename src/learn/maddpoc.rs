//! MADDPOC (MODEL.md §6): CT-MADDPG as the intra-option policy π_1 of COMM, plus the option level
//! Q_Ω(o) and β(o). Options are global; selection keeps ω^{n−1} with probability 1 − β(o, ω^{n−1})
//! and otherwise takes argmax(Q_Ω(o) − q_mask), q_mask = [0, 0, q_m] while E_M > E_th.
//! MADDPOC-NM is the same learner with the mask off. DDPOC reuses it with a joint actor.

use super::ddpg::{ActorSet, Intra, PairActors};
use super::nets::{AdamState, Dev};
use super::noise::perturb;
use super::options::{Mask, OptionLearner};
use super::replay::Replay;
use super::{Agent, Explore, Losses, Persist};
use crate::config::Config;
use crate::env::{ACT_DIM, OBS_DIM};
use crate::rng::Pcg32;

pub struct Maddpoc<const H: usize, A: ActorSet = PairActors<H>> {
    pub intra: Intra<H, A>,
    pub options: OptionLearner<H>,
}

/// The TERM mask of a config (`masked = false`: MADDPOC-NM).
pub fn mask_of(cfg: &Config, masked: bool) -> Mask {
    Mask {
        enabled: masked,
        // o[8] is E_M in these units (a fraction of E_Mmax, or joules / 10⁴ under `scenario`).
        frac: (cfg.scenario.e_th / super::features::Features::energy_units(cfg)[0]) as f32,
    }
}

impl<const H: usize, A: ActorSet> Maddpoc<H, A> {
    pub fn new(cfg: &Config, dev: &Dev, masked: bool) -> Self {
        Maddpoc {
            intra: Intra::new(dev, cfg),
            options: OptionLearner::new(dev, &cfg.train, mask_of(cfg, masked)),
        }
    }
}

impl<const H: usize, A: ActorSet> Agent for Maddpoc<H, A> {
    fn act(
        &mut self,
        obs: &[[f32; OBS_DIM]],
        prev: &[u32],
        explore: Option<&Explore>,
        rng: &mut Pcg32,
    ) -> (Vec<u32>, Vec<[f32; ACT_DIM]>) {
        // Option level: β-termination of the previous option, then masked argmax of Q_Ω.
        let opts = self.options.choose(obs, prev, explore, rng);
        // Intra-option policy of COMM (CHARGE and TERM are fixed policies in the environment).
        let mut u = self.intra.act(obs);
        if let Some(e) = explore {
            for (ui, sg) in u.iter_mut().zip(&e.sigma) {
                *ui = perturb(*ui, sg, &e.wraps, e.joint, rng);
            }
        }
        (opts, u)
    }

    fn update(&mut self, da: &Replay, dw: &Replay, batch: usize, rng: &mut Pcg32) -> Losses {
        // Both minibatches first (the same draws in the same order as one after the other), then
        // the two levels' steps side by side: they read and write disjoint networks, so each
        // gives the same bits on any thread count.
        let b = (!da.is_empty()).then(|| self.intra.sample(da, batch, rng));
        let w = (!dw.is_empty()).then(|| dw.sample(batch, rng));
        let (intra, options) = (&mut self.intra, &mut self.options);
        let (li, lo) = rayon::join(
            || b.map(|b| intra.update(&b)),
            || w.map(|w| options.update(&w)),
        );
        let mut out = Losses::default();
        if let Some(l) = li {
            out.critic = l.critic;
            out.actor = l.actor;
            out.nonfinite |= !l.finite;
        }
        if let Some(l) = lo {
            out.q_omega = l.q;
            out.beta = l.beta;
            out.nonfinite |= !l.finite;
        }
        out
    }

    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        let mut v = self.intra.persist();
        v.extend(self.options.persist());
        v
    }

    fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        let mut v = self.intra.optimizers();
        v.extend(self.options.optimizers());
        v
    }
}
