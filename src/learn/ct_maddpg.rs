//! CT-MADDPG (MODEL.md §6): one actor per UAV, one centralised critic, the whole episode one COMM
//! option. Used for P1 (the environment forces COMM and terminates by its safety rule); "CT-MADDPG
//! in P2" is the same learner on the P2 scenario with charging switched off (P1 rules).

use super::ddpg::{Intra, PairActors};
use super::nets::{AdamState, Dev};
use super::noise::perturb;
use super::replay::Replay;
use super::{Agent, Explore, Losses, Persist};
use crate::config::Config;
use crate::env::{ACT_DIM, COMM, OBS_DIM};
use crate::rng::Pcg32;

pub struct CtMaddpg<const H: usize> {
    pub intra: Intra<H, PairActors<H>>,
}

impl<const H: usize> CtMaddpg<H> {
    pub fn new(cfg: &Config, dev: &Dev) -> Self {
        CtMaddpg {
            intra: Intra::new(dev, cfg),
        }
    }
}

impl<const H: usize> Agent for CtMaddpg<H> {
    fn act(
        &mut self,
        obs: &[[f32; OBS_DIM]],
        _prev: &[u32],
        explore: Option<&Explore>,
        rng: &mut Pcg32,
    ) -> (Vec<u32>, Vec<[f32; ACT_DIM]>) {
        // Deterministic actors; Gaussian noise on u while exploring.
        let mut u = self.intra.act(obs);
        if let Some(e) = explore {
            for (ui, sg) in u.iter_mut().zip(&e.sigma) {
                *ui = perturb(*ui, sg, &e.wraps, e.joint, rng);
            }
        }
        (vec![COMM; obs.len()], u)
    }

    fn update(&mut self, da: &Replay, _dw: &Replay, batch: usize, rng: &mut Pcg32) -> Losses {
        if da.is_empty() {
            return Losses::default();
        }
        // Critic: TD target y = r + γ(1 − done) Q'(o', μ'(o')); actors: minimise −Q(o, μ(o)).
        let b = self.intra.sample(da, batch, rng);
        let l = self.intra.update(&b);
        Losses {
            critic: l.critic,
            actor: l.actor,
            nonfinite: !l.finite,
            ..Losses::default()
        }
    }

    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        self.intra.persist()
    }

    fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        self.intra.optimizers()
    }
}
