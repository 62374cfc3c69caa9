//! The intra-option learner π_1 shared by CT-MADDPG, MADDPOC(-NM) and DDPOC: deterministic tanh
//! actors, one centralised critic Q(o, a_M, a_A), target copies, soft updates (MODEL.md §6).
//! The actor set is pluggable: one actor per UAV ([`PairActors`]) or one 12 → 5 actor ([`JointActor`]).

use super::dense::{Run, Train};
use super::nets::{
    adam, batch, host, rows, soft_update, split_matrices, step, ActorNet, Adam, AdamState, Batch,
    CriticNet, Dev,
};
use super::replay::{da, Replay};
use super::transitions::CommPrice;
use super::Persist;
use crate::config::Config;
use crate::env::{ACT_DIM, OBS_DIM};
use anyhow::Result;
use dfdx::prelude::*;
use std::path::Path;

type Taped<const W: usize> = Batch<W, OwnedTape<f32, Dev>>;

/// A taped tensor moved into or out of one of the pool's closures. dfdx's tape boxes its
/// backward closures without a `Send` bound, so a taped tensor is not `Send`.
struct Unsent<T>(T);
// SAFETY: what the learners' tapes hold is thread-agnostic (dfdx tensors and their Arc'd
// storage, the CPU device, whose state is behind Arc and locks, and `linear`'s host rows, read
// only), and each tape is used by one thread at a time: the one it is moved to.
unsafe impl<T> Send for Unsent<T> {}

impl<T> Unsent<T> {
    /// The value (a method, so that a closure captures the whole wrapper, not its field).
    fn into_inner(self) -> T {
        self.0
    }
}

/// Actors: online forward, target forward, taped forward, optimiser step, soft update.
pub trait ActorSet: Sized + Send + Sync {
    fn new(dev: &Dev, lr: f64) -> Self;
    /// Online actions u ∈ [−1, 1]^5 for each row.
    fn act(&self, o: Batch<OBS_DIM>) -> Vec<[f32; ACT_DIM]>;
    /// Target actions (a_M, a_A).
    fn act_target(&self, o: Batch<OBS_DIM>) -> (Batch<3>, Batch<2>);
    /// Online pre-tanh outputs z (u = tanh z) with a tape to the actors' parameters.
    fn logits_taped(&self, o: Batch<OBS_DIM>) -> (Taped<3>, Taped<2>);
    /// Backpropagates `loss` and steps every actor's Adam. Returns (loss, finite).
    fn step(&mut self, loss: Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>>) -> (f32, bool);
    /// The pure-RL actor step with the actors side by side on the pool, where the set has more
    /// than one network: `critic` takes the actions (a_M, a_A) and returns the loss and its
    /// gradients with respect to them (`None` for those if the loss is not finite). `None` where
    /// the set runs [`ActorSet::logits_taped`] and [`ActorSet::step`] instead.
    fn ascend_side_by_side(
        &mut self,
        _o: Batch<OBS_DIM>,
        _critic: impl FnOnce(Batch<3>, Batch<2>) -> (f32, Option<(Batch<3>, Batch<2>)>),
    ) -> Option<(f32, bool)> {
        None
    }
    fn soft_update(&mut self, tau: f64);
    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)>;
    fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)>;
}

pub struct PairActors<const H: usize> {
    pub m: ActorNet<3, H>,
    pub a: ActorNet<2, H>,
    pub m_t: ActorNet<3, H>,
    pub a_t: ActorNet<2, H>,
    opt_m: Adam<ActorNet<3, H>>,
    opt_a: Adam<ActorNet<2, H>>,
}

impl<const H: usize> ActorSet for PairActors<H> {
    fn new(dev: &Dev, lr: f64) -> Self {
        let m = dev.build_module::<(super::nets::Mlp<OBS_DIM, H, 3>, Tanh), f32>();
        let a = dev.build_module::<(super::nets::Mlp<OBS_DIM, H, 2>, Tanh), f32>();
        PairActors {
            opt_m: adam(&m, lr),
            opt_a: adam(&a, lr),
            m_t: m.clone(),
            a_t: a.clone(),
            m,
            a,
        }
    }

    fn act(&self, o: Batch<OBS_DIM>) -> Vec<[f32; ACT_DIM]> {
        let um = rows(&self.m.run(o.clone()));
        let ua = rows(&self.a.run(o));
        um.iter()
            .zip(&ua)
            .map(|(m, a)| [m[0], m[1], m[2], a[0], a[1]])
            .collect()
    }

    fn act_target(&self, o: Batch<OBS_DIM>) -> (Batch<3>, Batch<2>) {
        let (m_t, a_t) = (&self.m_t, &self.a_t);
        rayon::join(
            || m_t.run_in_update(o.clone()),
            || a_t.run_in_update(o.clone()),
        )
    }

    fn logits_taped(&self, o: Batch<OBS_DIM>) -> (Taped<3>, Taped<2>) {
        let zm = self.m.0.run(o.clone().traced(self.m.alloc_grads()));
        let za = self.a.0.run(o.traced(self.a.alloc_grads()));
        (zm, za)
    }

    fn step(&mut self, loss: Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>>) -> (f32, bool) {
        let v = loss.array();
        if !v.is_finite() {
            return (v, false);
        }
        let mut grads = loss.backward();
        self.opt_m.update(&mut self.m, &mut grads);
        self.opt_a.update(&mut self.a, &mut grads);
        (v, true)
    }

    /// Each actor's forward pass, then (after the critic's backward to the actions) each one's
    /// backward pass and Adam step, the two actors side by side: an actor's thin layers (12
    /// inputs, 2 or 3 outputs) leave the pool's other threads idle when the actors run one after
    /// the other. Every value is the merged tape's ([`ActorSet::step`] on `−Q(o, tanh z)`): the
    /// gradient reaching each actor's output is the critic's, passed on through `Σ a ⊙ ∂L/∂a`,
    /// whose backward multiplies it by 1
    /// (`learn::tests::side_by_side_actor_step_matches_the_merged_tape`).
    fn ascend_side_by_side(
        &mut self,
        o: Batch<OBS_DIM>,
        critic: impl FnOnce(Batch<3>, Batch<2>) -> (f32, Option<(Batch<3>, Batch<2>)>),
    ) -> Option<(f32, bool)> {
        let (m, a) = (&self.m, &self.a);
        let (am, aa) = rayon::join(
            || Unsent(m.0.run(o.clone().traced(m.alloc_grads())).tanh()),
            || Unsent(a.0.run(o.clone().traced(a.alloc_grads())).tanh()),
        );
        let (am, aa) = (am.into_inner(), aa.into_inner());
        let (loss, grads) = critic(am.retaped(), aa.retaped());
        let Some((gm, ga)) = grads else {
            return Some((loss, false));
        };
        let (am, aa) = (Unsent(am), Unsent(aa));
        let (m, opt_m, a, opt_a) = (&mut self.m, &mut self.opt_m, &mut self.a, &mut self.opt_a);
        rayon::join(
            move || {
                let mut g = (am.into_inner() * gm).sum::<Rank0, _>().backward();
                opt_m.update(m, &mut g);
            },
            move || {
                let mut g = (aa.into_inner() * ga).sum::<Rank0, _>().backward();
                opt_a.update(a, &mut g);
            },
        );
        Some((loss, true))
    }

    fn soft_update(&mut self, tau: f64) {
        let (m_t, m, a_t, a) = (&mut self.m_t, &self.m, &mut self.a_t, &self.a);
        rayon::join(|| soft_update(m_t, m, tau), || soft_update(a_t, a, tau));
    }

    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        vec![
            ("actor_m", Persist::new(&mut self.m)),
            ("actor_a", Persist::new(&mut self.a)),
            ("actor_m_target", Persist::new(&mut self.m_t)),
            ("actor_a_target", Persist::new(&mut self.a_t)),
        ]
    }

    fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        vec![
            ("actor_m", &mut self.opt_m.state),
            ("actor_a", &mut self.opt_a.state),
        ]
    }
}

/// DDPOC's single actor 12 → 5 for both UAVs; its output is split into (a_M, a_A) by constant
/// selection matrices so the same critic applies.
pub struct JointActor<const H: usize> {
    pub mu: ActorNet<5, H>,
    pub mu_t: ActorNet<5, H>,
    opt: Adam<ActorNet<5, H>>,
    sm: Tensor<Rank2<5, 3>, f32, Dev>,
    sa: Tensor<Rank2<5, 2>, f32, Dev>,
}

impl<const H: usize> ActorSet for JointActor<H> {
    fn new(dev: &Dev, lr: f64) -> Self {
        let mu = dev.build_module::<(super::nets::Mlp<OBS_DIM, H, 5>, Tanh), f32>();
        let (sm, sa) = split_matrices(dev);
        JointActor {
            opt: adam(&mu, lr),
            mu_t: mu.clone(),
            mu,
            sm,
            sa,
        }
    }

    fn act(&self, o: Batch<OBS_DIM>) -> Vec<[f32; ACT_DIM]> {
        rows(&self.mu.run(o))
    }

    fn act_target(&self, o: Batch<OBS_DIM>) -> (Batch<3>, Batch<2>) {
        let u = self.mu_t.run_in_update(o);
        (u.clone().matmul(self.sm.clone()), u.matmul(self.sa.clone()))
    }

    fn logits_taped(&self, o: Batch<OBS_DIM>) -> (Taped<3>, Taped<2>) {
        let u = self.mu.0.run(o.traced(self.mu.alloc_grads()));
        let (uv, tape) = u.split_tape();
        let am = uv.clone().put_tape(tape).matmul(self.sm.clone());
        let aa = uv.retaped::<OwnedTape<f32, Dev>>().matmul(self.sa.clone());
        (am, aa)
    }

    fn step(&mut self, loss: Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>>) -> (f32, bool) {
        step(&mut self.opt, &mut self.mu, loss)
    }

    fn soft_update(&mut self, tau: f64) {
        soft_update(&mut self.mu_t, &self.mu, tau);
    }

    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        vec![
            ("actor", Persist::new(&mut self.mu)),
            ("actor_target", Persist::new(&mut self.mu_t)),
        ]
    }

    fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        vec![("actor", &mut self.opt.state)]
    }
}

/// Losses of one intra-option update.
#[derive(Clone, Copy, Debug, Default)]
pub struct IntraLosses {
    pub critic: f32,
    pub actor: f32,
    pub finite: bool,
}

/// Critic + actors, trained on D_A.
pub struct Intra<const H: usize, A: ActorSet> {
    pub dev: Dev,
    pub critic: CriticNet<H>,
    pub critic_t: CriticNet<H>,
    opt_c: Adam<CriticNet<H>>,
    pub actors: A,
    pub gamma: f32,
    pub tau: f64,
    pub reward_scale: f32,
    pub bc_weight: f32,
    /// `train.comm_energy_price`, applied to every sampled D_A row.
    pub price: CommPrice,
    /// `train.twin_critic`: a second critic, and the TD target from the smaller of the two.
    pub twin: Option<TwinCritic<H>>,
    /// `train.critic_layer_norm`: LayerNorm on the critics' hidden layers.
    pub layer_norm: bool,
}

/// TD3's clipped double Q (Fujimoto et al. 2018; not in the paper): a second critic trained on
/// the same target, which takes the smaller of the two target critics' values. One deterministic
/// actor ascending one critic overestimates Q where that critic errs upwards; the minimum bounds
/// that. The actors still ascend the first critic.
pub struct TwinCritic<const H: usize> {
    pub critic: CriticNet<H>,
    pub critic_t: CriticNet<H>,
    opt: Adam<CriticNet<H>>,
}

/// TD target `y = s·r + γ^k (1 − done) q'` (host side; `q_next` from the target networks, `disc`
/// the row's γ^k: γ for one-step rows, γ^k for an n-step row over k slots).
pub fn td_target(r: &[f32], done: &[f32], q_next: &[f32], disc: &[f32], scale: f32) -> Vec<f32> {
    r.iter()
        .zip(done)
        .zip(q_next)
        .zip(disc)
        .map(|(((r, d), q), g)| scale * r + g * (1.0 - d) * q)
        .collect()
}

impl<const H: usize, A: ActorSet> Intra<H, A> {
    pub fn new(dev: &Dev, cfg: &Config) -> Self {
        let t = &cfg.train;
        let critic = CriticNet::<H>::new(dev);
        let actors = A::new(dev, t.lr_actor);
        // Built after the actors, so that without it every initial weight is as before.
        let twin = t.twin_critic.then(|| {
            let critic = CriticNet::<H>::new(dev);
            TwinCritic {
                opt: adam(&critic, t.lr_critic),
                critic_t: critic.clone(),
                critic,
            }
        });
        Intra {
            dev: dev.clone(),
            opt_c: adam(&critic, t.lr_critic),
            critic_t: critic.clone(),
            critic,
            actors,
            twin,
            layer_norm: t.critic_layer_norm,
            gamma: t.gamma as f32,
            tau: t.tau,
            reward_scale: t.reward_scale as f32,
            bc_weight: t.bc_weight as f32,
            price: CommPrice::of(cfg),
        }
    }

    /// A D_A minibatch of `n` rows, priced.
    pub fn sample(&self, da: &Replay, n: usize, rng: &mut crate::rng::Pcg32) -> DaBatch {
        let mut rows = da.sample(n, rng);
        self.price.apply(&mut rows);
        DaBatch::new(&self.dev, &rows)
    }

    pub fn act(&self, obs: &[[f32; OBS_DIM]]) -> Vec<[f32; ACT_DIM]> {
        self.actors.act(batch(&self.dev, obs.as_flattened()))
    }

    /// The bootstrap Q'(o', μ'(o')) of the target networks; with the twin on, the smaller of the
    /// two target critics' values, row by row.
    pub fn target_q(&self, o2: Batch<OBS_DIM>) -> Vec<f32> {
        let (tm, ta) = self.actors.act_target(o2.clone());
        let ln = self.layer_norm;
        let mut q = host(
            &self
                .critic_t
                .q_in_update(o2.clone(), tm.clone(), ta.clone(), ln),
        );
        if let Some(tw) = &self.twin {
            let q2 = host(&tw.critic_t.q_in_update(o2, tm, ta, ln));
            for (q, q2) in q.iter_mut().zip(q2) {
                *q = q.min(q2);
            }
        }
        q
    }

    /// Critic step on a sampled D_A batch (rows of [`da::WIDTH`]); returns (loss, finite). With
    /// the twin on, both critics step on one target and the loss is their mean.
    pub fn critic_step(&mut self, b: &DaBatch) -> (f32, bool) {
        let layer_norm = self.layer_norm;
        let q_of = |c: &CriticNet<H>| {
            Unsent(c.q(
                b.o.clone().traced(c.alloc_grads()),
                b.a_m.clone().retaped(),
                b.a_a.clone().retaped(),
                layer_norm,
                Train::Weights,
            ))
        };
        // The bootstrap (target networks) and the online critics' forward passes do not depend
        // on each other, so they run side by side on the pool.
        let this = &*self;
        let (q_next, (q1, q2)) = rayon::join(
            || this.target_q(b.o2.clone()),
            || {
                (
                    q_of(&this.critic),
                    this.twin.as_ref().map(|tw| q_of(&tw.critic)),
                )
            },
        );
        let y = td_target(&b.r, &b.done, &q_next, &b.disc, self.reward_scale);
        let y = self.dev.tensor_from_vec(y, (b.n, Const::<1>));
        let l1 = Unsent(mse_loss(q1.into_inner(), y.clone()));
        let (opt_c, critic) = (&mut self.opt_c, &mut self.critic);
        match (&mut self.twin, q2) {
            (Some(tw), Some(q2)) => {
                let l2 = Unsent(mse_loss(q2.into_inner(), y));
                let ((loss, ok), (loss2, ok2)) = rayon::join(
                    move || step(opt_c, critic, l1.into_inner()),
                    move || step(&mut tw.opt, &mut tw.critic, l2.into_inner()),
                );
                (0.5 * (loss + loss2), ok && ok2)
            }
            _ => step(opt_c, critic, l1.into_inner()),
        }
    }

    /// Actor step: minimise −Q(o, μ(o)) (with the labelled behaviour-cloning aid on, its loss
    /// instead: [`super::aids::actor_loss_with_bc`]).
    pub fn actor_step(&mut self, b: &DaBatch) -> (f32, bool) {
        let n_demo: f32 = b.demo.iter().sum();
        let aided = self.bc_weight > 0.0 && n_demo > 0.0;
        if !aided {
            let (critic, layer_norm) = (&self.critic, self.layer_norm);
            let side_by_side = self.actors.ascend_side_by_side(b.o.clone(), |am, aa| {
                // The loss through the frozen critic, from the actions as leaves: ∂L/∂a for the
                // actors' own backward passes.
                let q = critic.q(
                    b.o.clone().retaped(),
                    am.clone().leaky_traced(),
                    aa.clone().leaky_traced(),
                    layer_norm,
                    Train::Actions,
                );
                let loss = -q.mean::<Rank0, _>();
                let v: f32 = loss.array();
                if !v.is_finite() {
                    return (v, None);
                }
                let g = loss.backward();
                (v, Some((g.get(&am), g.get(&aa))))
            });
            if let Some(out) = side_by_side {
                return out;
            }
        }
        self.actor_step_merged(b, aided)
    }

    /// The actor step on one tape through the actors and the critic: the aided recipe's, and
    /// every step of an actor set of one network.
    pub(crate) fn actor_step_merged(&mut self, b: &DaBatch, aided: bool) -> (f32, bool) {
        let (zm, za) = self.actors.logits_taped(b.o.clone());
        let (zmv, tm) = zm.split_tape();
        let (zav, ta) = za.split_tape();
        let q = self.critic.q(
            b.o.clone().retaped(),
            zmv.clone().put_tape(tm).tanh(),
            zav.clone().put_tape(ta).tanh(),
            self.layer_norm,
            Train::Actions,
        );
        let loss = if aided {
            super::aids::actor_loss_with_bc(&self.dev, q, zmv, zav, b, self.bc_weight)
        } else {
            -q.mean()
        };
        self.actors.step(loss)
    }

    pub fn update(&mut self, b: &DaBatch) -> IntraLosses {
        let (critic, c_ok) = self.critic_step(b);
        let (actor, a_ok) = self.actor_step(b);
        soft_update(&mut self.critic_t, &self.critic, self.tau);
        if let Some(tw) = &mut self.twin {
            soft_update(&mut tw.critic_t, &tw.critic, self.tau);
        }
        self.actors.soft_update(self.tau);
        IntraLosses {
            critic,
            actor,
            finite: c_ok && a_ok,
        }
    }

    pub fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        let mut v = vec![
            ("critic", Persist::new(&mut self.critic)),
            ("critic_target", Persist::new(&mut self.critic_t)),
        ];
        v.extend(self.actors.persist());
        if let Some(tw) = &mut self.twin {
            v.push(("critic2", Persist::new(&mut tw.critic)));
            v.push(("critic2_target", Persist::new(&mut tw.critic_t)));
        }
        v
    }

    pub fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        let mut v = vec![("critic", &mut self.opt_c.state)];
        v.extend(self.actors.optimizers());
        if let Some(tw) = &mut self.twin {
            v.push(("critic2", &mut tw.opt.state));
        }
        v
    }
}

/// A D_A minibatch as tensors and host columns.
pub struct DaBatch {
    pub n: usize,
    pub o: Batch<OBS_DIM>,
    pub a_m: Batch<3>,
    pub a_a: Batch<2>,
    pub o2: Batch<OBS_DIM>,
    pub r: Vec<f32>,
    pub done: Vec<f32>,
    /// The bootstrap's discount γ^k.
    pub disc: Vec<f32>,
    /// 1 where the row carries the teacher's label.
    pub demo: Vec<f32>,
    /// The teacher's unit actions (behaviour-cloning targets) of the MUAV and the AUAV.
    pub label_m: Vec<f32>,
    pub label_a: Vec<f32>,
}

impl DaBatch {
    pub fn new(dev: &Dev, rows: &[f32]) -> DaBatch {
        use super::replay::column;
        let w = da::WIDTH;
        let n = rows.len() / w;
        let ud_m = column(rows, w, da::A, da::A + 3);
        let ud_a = column(rows, w, da::A + 3, da::A + 5);
        DaBatch {
            n,
            o: batch(dev, &column(rows, w, da::O, da::O + OBS_DIM)),
            a_m: batch(dev, &ud_m),
            a_a: batch(dev, &ud_a),
            label_m: column(rows, w, da::LABEL, da::LABEL + 3),
            label_a: column(rows, w, da::LABEL + 3, da::LABEL + 5),
            o2: batch(dev, &column(rows, w, da::O2, da::O2 + OBS_DIM)),
            r: column(rows, w, da::R, da::R + 1),
            done: column(rows, w, da::DONE, da::DONE + 1),
            disc: column(rows, w, da::DISC, da::DISC + 1),
            demo: column(rows, w, da::TAUGHT, da::TAUGHT + 1),
        }
    }
}

pub fn save_all(dir: &Path, nets: Vec<(&'static str, Persist<'_>)>) -> Result<()> {
    for (name, p) in nets {
        p.save(&dir.join(format!("{name}.safetensors")))?;
    }
    Ok(())
}

pub fn load_all(dir: &Path, nets: Vec<(&'static str, Persist<'_>)>) -> Result<()> {
    for (name, mut p) in nets {
        p.load(&dir.join(format!("{name}.safetensors")))?;
    }
    Ok(())
}
