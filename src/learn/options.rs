//! The option level shared by MADDPOC, MADDPOC-NM, DDPOC and OC (MODEL.md §6): Q_Ω(o) ∈ R³ and
//! β(o) = sigmoid(·) ∈ [0, 1]³ with target copies; the double-Q option target; the β loss with
//! the advantage held constant; option selection with the TERM mask.

use super::dense::Run;
use super::nets::{
    adam, batch, rows, soft_update, step, Adam, AdamState, Batch, Dev, Mlp, OptionNet,
};
use super::replay::{column, dw};
use super::Persist;
use crate::config::TrainCfg;
use crate::env::{OBS_DIM, TERM};
use crate::rng::Pcg32;
use dfdx::prelude::*;

/// Options allowed at an observation: TERM is masked while E_M > E_th (obs\[8\] = E_M/E_Mmax),
/// unless masking is off (MADDPOC-NM).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mask {
    pub enabled: bool,
    /// E_th / E_Mmax.
    pub frac: f32,
}

impl Mask {
    pub fn term_allowed(&self, o: &[f32; OBS_DIM]) -> bool {
        !self.enabled || o[8] <= self.frac
    }

    /// argmax over the allowed options of `q` (ties: lowest index, so evaluation is
    /// deterministic).
    pub fn argmax(&self, q: &[f32; 3], o: &[f32; OBS_DIM]) -> usize {
        let n = if self.term_allowed(o) { 3 } else { 2 };
        let mut best = 0;
        for w in 1..n {
            if q[w] > q[best] {
                best = w;
            }
        }
        best
    }

    /// argmax over the allowed options with ties broken uniformly at random (exploration: a
    /// tie must not always go to CHARGE, the lowest index).
    pub fn argmax_random_ties(&self, q: &[f32; 3], o: &[f32; OBS_DIM], rng: &mut Pcg32) -> usize {
        let n = if self.term_allowed(o) { 3 } else { 2 };
        let best = self.argmax(q, o);
        let ties: Vec<usize> = (0..n).filter(|&w| q[w] == q[best]).collect();
        if ties.len() == 1 {
            return best;
        }
        ties[((rng.draw() as u64 * ties.len() as u64) >> 32) as usize]
    }
}

/// The option target `r_ω + γ^k(1−done)[(1−β'(o',ω')) Q'(o',ω') + β'(o',ω') Q'(o', argmax Q(o'))]`
/// for one transition (`q_online_next` picks the argmax, `q_target_next` evaluates it). `opt` is
/// ω', the option in force when o' was reached (the row's own option for one-step rows), and
/// `disc` the row's γ^k.
#[allow(clippy::too_many_arguments)]
pub fn option_target(
    r: f32,
    done: f32,
    opt: usize,
    q_target_next: &[f32; 3],
    beta_target_next: &[f32; 3],
    q_online_next: &[f32; 3],
    o_next: &[f32; OBS_DIM],
    mask: &Mask,
    disc: f32,
) -> f32 {
    let best = mask.argmax(q_online_next, o_next);
    let b = beta_target_next[opt];
    r + disc * (1.0 - done) * ((1.0 - b) * q_target_next[opt] + b * q_target_next[best])
}

/// The β-loss weight `(Q_Ω(o',ω) − V_Ω(o') + ξ)(1 − done)`, V_Ω = max over allowed options.
/// Negative where ω is worse than the best option, so minimising β·weight raises β there.
pub fn beta_weight(
    q_next: &[f32; 3],
    opt: usize,
    o_next: &[f32; OBS_DIM],
    mask: &Mask,
    xi: f32,
    done: f32,
) -> f32 {
    let v = q_next[mask.argmax(q_next, o_next)];
    (q_next[opt] - v + xi) * (1.0 - done)
}

/// Selects the option for one decision: keep `prev` with probability 1 − β(o, prev) (greedy:
/// keep iff β ≤ ½), else the masked argmax of Q_Ω (ties at random unless greedy). With
/// probability `eps` (exploring only) the decision is a random allowed option instead, whether
/// or not `prev` terminated: ε-greedy over the unmasked options.
#[allow(clippy::too_many_arguments)]
pub fn select(
    q: &[f32; 3],
    beta: &[f32; 3],
    prev: u32,
    o: &[f32; OBS_DIM],
    mask: &Mask,
    greedy: bool,
    eps: f32,
    rng: &mut Pcg32,
) -> u32 {
    if !greedy && eps > 0.0 && rng.uniform() < eps {
        return random_option(o, mask, rng);
    }
    let p = prev.min(TERM) as usize;
    let keep = if greedy {
        beta[p] <= 0.5
    } else {
        rng.uniform() >= beta[p]
    };
    if keep && prev != TERM {
        return prev;
    }
    if greedy {
        mask.argmax(q, o) as u32
    } else {
        mask.argmax_random_ties(q, o, rng) as u32
    }
}

/// A uniformly random allowed option.
pub fn random_option(o: &[f32; OBS_DIM], mask: &Mask, rng: &mut Pcg32) -> u32 {
    let n = if mask.term_allowed(o) { 3 } else { 2 };
    ((rng.draw() as u64 * n) >> 32) as u32
}

#[derive(Clone, Copy, Debug, Default)]
pub struct OptionLosses {
    pub q: f32,
    pub beta: f32,
    pub finite: bool,
}

pub struct OptionLearner<const H: usize> {
    pub dev: Dev,
    pub q: OptionNet<H>,
    pub q_t: OptionNet<H>,
    pub beta: OptionNet<H>,
    pub beta_t: OptionNet<H>,
    opt_q: Adam<OptionNet<H>>,
    opt_b: Adam<OptionNet<H>>,
    pub mask: Mask,
    pub gamma: f32,
    pub tau: f64,
    pub xi: f32,
    pub reward_scale: f32,
    pub margin_weight: f32,
}

fn one_hot(idx: &[usize]) -> Vec<f32> {
    let mut v = vec![0.0; idx.len() * 3];
    for (i, w) in idx.iter().enumerate() {
        v[i * 3 + w] = 1.0;
    }
    v
}

impl<const H: usize> OptionLearner<H> {
    pub fn new(dev: &Dev, t: &TrainCfg, mask: Mask) -> Self {
        let q = dev.build_module::<Mlp<OBS_DIM, H, 3>, f32>();
        let beta = dev.build_module::<Mlp<OBS_DIM, H, 3>, f32>();
        OptionLearner {
            dev: dev.clone(),
            opt_q: adam(&q, t.lr_option),
            opt_b: adam(&beta, t.lr_option),
            q_t: q.clone(),
            beta_t: beta.clone(),
            q,
            beta,
            mask,
            gamma: t.gamma as f32,
            tau: t.tau,
            xi: t.xi_reg as f32,
            reward_scale: t.reward_scale as f32,
            margin_weight: t.demo_margin as f32,
        }
    }

    /// (Q_Ω, β) for every row (online networks).
    pub fn values(&self, o: &[[f32; OBS_DIM]]) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let o = batch::<OBS_DIM>(&self.dev, o.as_flattened());
        let q = rows(&self.q.run(o.clone()));
        let b = rows(&self.beta.run(o).sigmoid());
        (q, b)
    }

    /// The option of every row: β-termination of `prev`, then the masked argmax of Q_Ω
    /// ([`select`]); greedy (β > ½, no ε) when `explore` is `None`.
    pub fn choose(
        &self,
        obs: &[[f32; OBS_DIM]],
        prev: &[u32],
        explore: Option<&super::Explore>,
        rng: &mut Pcg32,
    ) -> Vec<u32> {
        let (q, beta) = self.values(obs);
        (0..obs.len())
            .map(|i| {
                select(
                    &q[i],
                    &beta[i],
                    prev[i],
                    &obs[i],
                    &self.mask,
                    explore.is_none(),
                    explore.map_or(0.0, |e| e.option_eps[i]),
                    rng,
                )
            })
            .collect()
    }

    /// One Q_Ω step and one β step on a D_Ω minibatch, then soft target updates.
    pub fn update(&mut self, rows_: &[f32]) -> OptionLosses {
        let w = dw::WIDTH;
        let n = rows_.len() / w;
        let o_flat = column(rows_, w, dw::O, dw::O + OBS_DIM);
        let o2_flat = column(rows_, w, dw::O2, dw::O2 + OBS_DIM);
        let opt: Vec<usize> = column(rows_, w, dw::OPT, dw::OPT + 1)
            .iter()
            .map(|v| (*v as usize).min(2))
            .collect();
        // The option in force at o' (ω' of n-step rows) is what continues there.
        let opt2: Vec<usize> = column(rows_, w, dw::OPT2, dw::OPT2 + 1)
            .iter()
            .map(|v| (*v as usize).min(2))
            .collect();
        let r = column(rows_, w, dw::R, dw::R + 1);
        let done = column(rows_, w, dw::DONE, dw::DONE + 1);
        let disc = column(rows_, w, dw::DISC, dw::DISC + 1);
        let demo = column(rows_, w, dw::TAUGHT, dw::TAUGHT + 1);
        let label = column(rows_, w, dw::LABEL, dw::LABEL + 1);
        let o: Batch<OBS_DIM> = batch(&self.dev, &o_flat);
        let o2: Batch<OBS_DIM> = batch(&self.dev, &o2_flat);
        let obs2: Vec<[f32; OBS_DIM]> = o2_flat
            .chunks_exact(OBS_DIM)
            .map(|c| c.try_into().expect("row"))
            .collect();
        let obs: Vec<[f32; OBS_DIM]> = o_flat
            .chunks_exact(OBS_DIM)
            .map(|c| c.try_into().expect("row"))
            .collect();

        let q_t2 = rows(&self.q_t.run_in_update(o2.clone()));
        let b_t2 = rows(&self.beta_t.run_in_update(o2.clone()).sigmoid());
        let q_on2 = rows(&self.q.run_in_update(o2.clone()));
        let y: Vec<f32> = (0..n)
            .map(|i| {
                option_target(
                    self.reward_scale * r[i],
                    done[i],
                    opt2[i],
                    &q_t2[i],
                    &b_t2[i],
                    &q_on2[i],
                    &obs2[i],
                    &self.mask,
                    disc[i],
                )
            })
            .collect();

        // Q_Ω: squared TD error on the taken option (+ the labelled aid's DQfD margin toward the
        // teacher's option on taught rows, `aids::margin_coefficients`).
        let q_all = self.q.run(o.traced(self.q.alloc_grads()));
        let q_host = rows(&q_all);
        let (qv, tape) = q_all.split_tape();
        let oh: Batch<3> = batch(&self.dev, &one_hot(&opt));
        let q_sel = (qv.clone().put_tape(tape) * oh).sum::<(usize,), Axis<1>>();
        let y_t = self.dev.tensor_from_vec(y, (n,));
        let mut loss = mse_loss(q_sel, y_t);
        let n_demo: f32 = demo.iter().sum();
        if self.margin_weight > 0.0 && n_demo > 0.0 {
            let coef = super::aids::margin_coefficients(&q_host, &obs, &demo, &label, &self.mask);
            let c: Batch<3> = batch(&self.dev, &coef);
            let m = (qv.retaped::<OwnedTape<f32, Dev>>() * c).sum::<Rank0, _>();
            loss = loss + m * (self.margin_weight / n_demo);
        }
        let (lq, ok_q) = step(&mut self.opt_q, &mut self.q, loss);

        // β: β(o', ω') · (Q_Ω(o', ω') − V_Ω(o') + ξ)(1 − done), advantage held constant.
        let wts: Vec<f32> = (0..n)
            .flat_map(|i| {
                let wv = beta_weight(&q_on2[i], opt2[i], &obs2[i], &self.mask, self.xi, done[i]);
                let mut row = [0.0f32; 3];
                row[opt2[i]] = wv / n as f32;
                row
            })
            .collect();
        let wt: Batch<3> = batch(&self.dev, &wts);
        let b = self.beta.run(o2.traced(self.beta.alloc_grads())).sigmoid();
        let lb_t = (b * wt).sum::<Rank0, _>();
        let (lb, ok_b) = step(&mut self.opt_b, &mut self.beta, lb_t);

        soft_update(&mut self.q_t, &self.q, self.tau);
        soft_update(&mut self.beta_t, &self.beta, self.tau);
        OptionLosses {
            q: lq,
            beta: lb,
            finite: ok_q && ok_b,
        }
    }

    pub fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)> {
        vec![
            ("q_omega", Persist::new(&mut self.q)),
            ("q_omega_target", Persist::new(&mut self.q_t)),
            ("beta", Persist::new(&mut self.beta)),
            ("beta_target", Persist::new(&mut self.beta_t)),
        ]
    }

    pub fn optimizers(&mut self) -> Vec<(&'static str, &mut AdamState)> {
        vec![
            ("q_omega", &mut self.opt_q.state),
            ("beta", &mut self.opt_b.state),
        ]
    }
}
