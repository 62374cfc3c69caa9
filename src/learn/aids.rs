//! The teacher-aided recipe's learning aids (`configs/taught.toml`; none of it is in the paper,
//! all of it off by default). Pure-RL training never calls into this module.
//!
//! * demonstrations: teacher episodes pre-loaded into D_A / D_Ω and protected (DDPGfD), labelled
//!   with the teacher's noise-free choice at every visited state (DART);
//! * DAgger-style labels: the teacher's choice at the states the agent visits;
//! * behaviour cloning of the actors toward the labels next to a TD3+BC-normalised −Q;
//! * the DQfD large-margin loss of Q_Ω toward the teacher's option.

use super::action_head::ActionHead;
use super::ddpg::DaBatch;
use super::nets::{Batch, Dev};
use super::options::Mask;
use super::replay::Replay;
use super::transitions::{Label, NStep, Recorder, Transition};
use crate::config::Config;
use crate::env::runner::{Decision, FirstEpisodes, Policy};
use crate::env::{BatchSpec, BatchState, EpisodeMetrics, StepBackend, StepInput, ACT_DIM, OBS_DIM};
use crate::policy::teacher;
use crate::rng::Pcg32;
use anyhow::{Context, Result};
use dfdx::prelude::*;

/// Unit actor outputs that reproduce physical actions under the config's action head.
pub fn unit_from_actions(cfg: &Config, a: [f32; ACT_DIM], o: &[f32; OBS_DIM]) -> [f32; ACT_DIM] {
    ActionHead::of(&cfg.train).to_unit(cfg, a, o)
}

/// The teacher's labels for every environment of a batch (DAgger).
/// `obs` is the learners' view of each env's observation.
pub fn teacher_labels(
    cfg: &Config,
    spec: &BatchSpec,
    state: &BatchState,
    obs: &[[f32; OBS_DIM]],
) -> Vec<Label> {
    (0..state.len())
        .map(|i| {
            let (o, a) = teacher::act(
                &spec.scenario,
                &spec.layouts,
                &spec.params[i],
                &state.load(i),
            );
            (o, unit_from_actions(cfg, a, &obs[i]))
        })
        .collect()
}

/// Largest demonstration noise, as a fraction of σ0.
pub const DEMO_NOISE: f32 = 0.5;

/// `n` teacher episodes, run on `n` environments with Gaussian noise of σ0 · DEMO_NOISE · i/n on
/// env i's actions (env 0 noise-free), stored as demonstrations labelled with the teacher's
/// *noise-free* choice at every visited state (as in DART), so that imitation also learns how to
/// recover from a perturbation.
pub fn collect_demos(
    cfg: &Config,
    n: usize,
    seed: u64,
    buf_a: &mut Replay,
    buf_w: &mut Replay,
) -> Result<Vec<EpisodeMetrics>> {
    let spec = BatchSpec::uniform(cfg, n, seed ^ 0xdead_beef);
    let mut env = crate::env::cpu::CpuBackend::new(spec).with_threads(1);
    let mut demo = Demonstrator {
        cfg,
        head: ActionHead::of(&cfg.train),
        sigma0: super::noise::sigma0(&cfg.train),
        rng: Pcg32::for_env(seed, 0xd3e0),
        units: vec![[0.0; ACT_DIM]; n],
        labels: Vec::with_capacity(n),
    };
    let mut rec = vec![Recorder::default(); n];
    let ns = NStep::of(cfg);
    let view = super::acting::view(super::features::Features::of(&cfg.train));
    let mut episodes = FirstEpisodes::start(&mut env, &[], Some(view))?;
    while let Some(s) = episodes
        .next_slot(&mut env, &mut demo)
        .context("collecting teacher demonstrations")?
    {
        for i in (0..n).filter(|&i| s.in_first[i]) {
            let t = Transition::of_slot(&s.slot, i, demo.units[i], Some(demo.labels[i]));
            rec[i].record(&t, ns, buf_a, buf_w);
        }
    }
    Ok(episodes.finish()?.episodes)
}

/// The teacher with demonstration noise (see [`collect_demos`]); keeps each slot's actor
/// outputs and labels for the replay rows.
struct Demonstrator<'a> {
    cfg: &'a Config,
    head: ActionHead,
    sigma0: [f32; ACT_DIM],
    rng: Pcg32,
    units: Vec<[f32; ACT_DIM]>,
    labels: Vec<Label>,
}

impl Policy for Demonstrator<'_> {
    fn act(
        &mut self,
        env: &mut dyn StepBackend,
        next: &Decision,
        input: &mut StepInput,
    ) -> Result<()> {
        let (spec, st) = env.state_view()?;
        let (sc, n) = (&spec.scenario, st.len());
        self.labels.clear();
        for (i, unit) in self.units.iter_mut().enumerate() {
            let (opt, physical) = teacher::act(sc, &spec.layouts, &spec.params[i], &st.load(i));
            let clean = unit_from_actions(self.cfg, physical, &next.obs[i]);
            self.labels.push((opt, clean));
            input.options[i] = opt;
            input.actions[i] = physical;
            if i > 0 {
                let sig = self.sigma0.map(|s| s * DEMO_NOISE * i as f32 / n as f32);
                *unit = super::noise::perturb(clean, &sig, &self.head.wraps(), 0.0, &mut self.rng);
                input.actions[i] = self.head.to_physical(sc, *unit, &next.obs[i]);
            } else {
                *unit = clean;
            }
        }
        Ok(())
    }
}

/// The actor loss with behaviour cloning: −Q/mean|Q| (as in TD3+BC) plus `weight` × the mean
/// behaviour-cloning loss of both actors over the taught rows. `q` is Q(o, tanh z_M, tanh z_A)
/// with the actors' tape; `zm`, `za` their pre-tanh outputs.
pub fn actor_loss_with_bc(
    dev: &Dev,
    q: Batch<1, OwnedTape<f32, Dev>>,
    zm: Batch<3>,
    za: Batch<2>,
    b: &DaBatch,
    weight: f32,
) -> Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>> {
    let n_demo: f32 = b.demo.iter().sum();
    let qn = q.as_vec().iter().map(|v| v.abs()).sum::<f32>() / b.n as f32;
    let pg = q.mean() * (-1.0 / qn.max(1e-3));
    let bc_m = bc_loss::<3>(dev, zm, &b.label_m, &b.demo, [false, true, false]);
    let bc_a = bc_loss::<2>(dev, za, &b.label_a, &b.demo, [false, true, false]);
    pg + (bc_m + bc_a) * (weight / n_demo)
}

/// Behaviour cloning toward the teacher's labels t on the rows that carry one, as a logistic
/// loss on the pre-tanh outputs z: with q = (1 + tanh z)/2 = sigmoid(2z) and p = (1 + t)/2,
/// `softplus(2z) − 2pz`, whose gradient in z is tanh z − t. Unlike a squared error on u = tanh z
/// it does not vanish when the actor saturates, so a saturated actor (e.g. stuck flying into
/// the border at heading ±π) is pulled back. Heading labels are first moved by ±2 to the copy
/// nearest the current output (u = ±1 are the same heading), so a heading never unwinds through
/// the opposite direction. Returns the sum over taught rows (the caller divides by their count).
pub(crate) fn bc_loss<const W: usize>(
    dev: &Dev,
    z: Batch<W>,
    target: &[f32],
    demo: &[f32],
    angle: [bool; 3],
) -> Tensor<Rank0, f32, Dev, OwnedTape<f32, Dev>> {
    let n = demo.len();
    let zh = z.as_vec();
    // The loss is applied as Σ c·z with c = w (tanh z − t) held constant, which has exactly the
    // logistic loss's gradient everywhere (a softplus built from relu and |x| has a wrong
    // subgradient at 0), plus a constant that makes its value the logistic loss.
    let softplus = |x: f32| {
        if x > 0.0 {
            x + (-x).exp().ln_1p()
        } else {
            x.exp().ln_1p()
        }
    };
    let mut c = Vec::with_capacity(n * W);
    let mut value = 0.0f32;
    for (i, d) in demo.iter().enumerate() {
        for (j, is_angle) in angle.iter().take(W).enumerate() {
            let zi = zh[i * W + j];
            let u = zi.tanh();
            let mut t = target[i * W + j];
            if *is_angle {
                t += 2.0 * ((u - t) / 2.0).round();
            }
            let t = t.clamp(-1.0, 1.0);
            c.push(d * (u - t));
            value += d * (softplus(2.0 * zi) - (1.0 + t) * zi);
        }
    }
    let c: Batch<W> = dev.tensor_from_vec(c, (n, Const::<W>));
    let lin = (z.retaped::<OwnedTape<f32, Dev>>() * c).sum::<Rank0, _>();
    let offset = value - lin.array();
    lin + offset
}

/// Large-margin gap of DQfD on a taught row (ω_E = the teacher's option): `max_ω [Q(ω) + l·[ω ≠ ω_E]] − Q(ω_E)`.
const MARGIN: f32 = 0.8;

/// Coefficients c (rows × 3) whose Σ c·Q_Ω is the DQfD large-margin loss on the taught rows,
/// toward the teacher's option among the allowed ones.
pub fn margin_coefficients(
    q: &[[f32; 3]],
    obs: &[[f32; OBS_DIM]],
    demo: &[f32],
    label: &[f32],
    mask: &Mask,
) -> Vec<f32> {
    let n = q.len();
    let mut coef = vec![0.0f32; n * 3];
    for i in 0..n {
        if demo[i] == 0.0 {
            continue;
        }
        let allowed = if mask.term_allowed(&obs[i]) { 3 } else { 2 };
        let e = label[i] as usize;
        if e >= allowed {
            continue; // the teacher chose a masked TERM: nothing to imitate
        }
        let best = (0..allowed)
            .max_by(|&a, &b| {
                let va = q[i][a] + if a == e { 0.0 } else { MARGIN };
                let vb = q[i][b] + if b == e { 0.0 } else { MARGIN };
                va.total_cmp(&vb)
            })
            .unwrap_or(e);
        coef[i * 3 + best] += 1.0;
        coef[i * 3 + e] -= 1.0;
    }
    coef
}
