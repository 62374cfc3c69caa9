//! From slots to replay rows: a [`Transition`] per environment and slot, and a per-environment
//! [`Recorder`] that writes D_A and D_Ω rows with n-step returns (`train.n_step`; n = 1 is the
//! paper's one-step rows).
//!
//! * D_A takes COMM slots. A row is written only once the slot *after* its bootstrap point is
//!   known: a COMM row followed by TERM (the agent's, or P1's safety TERM) or by a crash is
//!   terminal, since no throughput reward follows; one followed by CHARGE bootstraps at the last
//!   COMM observation. (Writing rows at once marked the last COMM slot before P1's safety TERM as
//!   non-terminal, so the critic bootstrapped a future that does not exist.)
//! * D_Ω takes every decision. A TERM decision is one SMDP step whose r_ω sums the return slots
//!   and which ends the episode; the n-step window ends there.
//!
//! A row's return is `Σ_{j<k} γ^j r_j` over its k ≤ n steps, its bootstrap discount γ^k, and in
//! D_Ω also the option in force at the bootstrap observation. With `train.energy_price` λ, each
//! slot's r and r_ω are stored less λ × the MUAV energy it spent (read off the observations).
//! `train.comm_energy_price` [λ_M, λ_A] further prices each UAV's energy in r alone; it is
//! applied when D_A rows are sampled ([`CommPrice`]), so that changing it (a fork) reprices the
//! whole buffer at once.

use super::replay::{da, dw, Replay};
use crate::env::runner::Slot;
use crate::env::{ACT_DIM, CHARGE, COMM, OBS_DIM, TERM};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The teacher's choice for one decision: (option, unit action) — only with the labelled aids.
pub type Label = (u32, [f32; ACT_DIM]);

/// One slot of one environment, as the learner sees it.
#[derive(Clone, Copy, Debug)]
pub struct Transition {
    /// Observation at the decision.
    pub o: [f32; OBS_DIM],
    /// Actor outputs u ∈ [−1, 1]^5 as executed (with exploration noise).
    pub u: [f32; ACT_DIM],
    /// Option executed in the previous slot.
    pub prev: u32,
    /// The environment was already returning (no decision was taken).
    pub returning: bool,
    /// Option the environment executed (P1's safety rule may turn COMM into TERM).
    pub executed: u32,
    pub reward: f32,
    pub reward_option: f32,
    /// Next observation: the terminal one when `done`.
    pub o2: [f32; OBS_DIM],
    pub done: bool,
    /// The teacher's choice at `o` (labelled aids only).
    pub label: Option<Label>,
}

impl Transition {
    /// Env `i`'s part of an executed slot, whose actor outputs were `u`.
    pub fn of_slot(
        slot: &Slot<'_>,
        i: usize,
        u: [f32; ACT_DIM],
        label: Option<Label>,
    ) -> Transition {
        let (d, out) = (slot.decided, slot.out);
        let done = out.done[i] != 0;
        Transition {
            o: d.obs[i],
            u,
            prev: d.prev_option[i],
            returning: d.returning[i],
            executed: out.option[i],
            reward: out.reward[i],
            reward_option: out.reward_option[i],
            o2: if done {
                out.terminal_obs[i]
            } else {
                out.obs[i]
            },
            done,
            label,
        }
    }
}

/// `Σ_j γ^j r_j` over `rewards` and the bootstrap discount γ^k after them.
fn discounted(rewards: impl Iterator<Item = f32>, gamma: f32) -> (f32, f32) {
    rewards.fold((0.0, 1.0), |(r, g), x| (r + g * x, g * gamma))
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
struct CommStep {
    o: [f32; OBS_DIM],
    u: [f32; ACT_DIM],
    r: f32,
    label: Option<Label>,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
struct Decision {
    o: [f32; OBS_DIM],
    opt: u32,
    prev: u32,
    r: f32,
    label: Option<Label>,
}

/// Per-environment bookkeeping between slots (saved in checkpoints, so a resumed run writes
/// exactly the rows the uninterrupted run would have).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Recorder {
    /// COMM slots whose D_A rows are not written yet (at most n).
    comm: VecDeque<CommStep>,
    /// Observation after the newest COMM slot in `comm`.
    comm_o2: [f32; OBS_DIM],
    /// Decisions whose D_Ω rows are not written yet (at most n).
    decisions: VecDeque<Decision>,
    /// An open TERM decision: its r_ω sums the return slots until the episode ends.
    term: Option<Decision>,
    /// Episode return Σ r and option return Σ r_ω so far.
    pub ret: f32,
    pub ret_opt: f32,
}

/// How rows are formed: window length and discount of the n-step returns, and the energy price.
#[derive(Clone, Copy, Debug, Default)]
pub struct NStep {
    pub n: usize,
    pub gamma: f32,
    /// λ × joules per unit of the learners' o\[8\] (E_M/E_Mmax, or E_M/10⁴ J under the
    /// `scenario` features): the reward deducted per unit of it spent.
    pub price: f32,
}

impl NStep {
    pub fn of(cfg: &crate::config::Config) -> NStep {
        let t = &cfg.train;
        NStep {
            n: t.n_step as usize,
            gamma: t.gamma as f32,
            price: (t.energy_price * super::features::Features::energy_units(cfg)[0]) as f32,
        }
    }
}

/// `train.comm_energy_price` [λ_M, λ_A] as reward per unit of the learners' o\[8\] (E_M) and
/// o\[9\] (E_A): λ_M E_Mmax and λ_A E_Amax for fractions of the battery, λ × 10⁴ J under the
/// `scenario` features (so rows of mixed batteries are each priced by their own joules).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CommPrice(pub [f32; 2]);

impl CommPrice {
    pub fn of(cfg: &crate::config::Config) -> CommPrice {
        let [lm, la] = cfg.train.comm_energy_price;
        let [um, ua] = super::features::Features::energy_units(cfg);
        CommPrice([(lm * um) as f32, (la * ua) as f32])
    }

    /// Sampled D_A rows: each r less the price of the energy spent from o to o' (the row's
    /// whole window, undiscounted).
    pub fn apply(&self, rows: &mut [f32]) {
        if self.0 == [0.0; 2] {
            return; // the paper's rewards exactly
        }
        for row in rows.chunks_exact_mut(da::WIDTH) {
            for (k, p) in [(8, self.0[0]), (9, self.0[1])] {
                row[da::R] -= p * (row[da::O + k] - row[da::O2 + k]);
            }
        }
    }
}

impl Recorder {
    /// Takes one slot of this environment and writes the rows it completes.
    pub fn record(&mut self, t: &Transition, ns: NStep, buf_a: &mut Replay, buf_w: &mut Replay) {
        self.ret += t.reward;
        self.ret_opt += t.reward_option;
        let cost = if ns.price > 0.0 {
            ns.price * (t.o[8] - t.o2[8])
        } else {
            0.0
        };
        let (reward, reward_option) = (t.reward - cost, t.reward_option - cost);
        if t.returning {
            if let Some(term) = self.term.as_mut() {
                term.r += reward_option;
                if t.done {
                    let term = *term;
                    self.term = None;
                    self.decisions.push_back(term);
                    self.flush_w(&t.o2, TERM, true, ns, buf_w);
                }
            }
            return;
        }
        // D_A: the slot after the newest stored COMM slot decides how that one ends.
        match t.executed {
            COMM => {
                if self.comm.len() == ns.n {
                    self.emit_front_a(&t.o, false, ns, buf_a);
                }
                self.comm.push_back(CommStep {
                    o: t.o,
                    u: t.u,
                    r: reward,
                    label: t.label,
                });
                self.comm_o2 = t.o2;
                if t.done {
                    self.flush_a(true, ns, buf_a);
                }
            }
            CHARGE => self.flush_a(false, ns, buf_a),
            _ => self.flush_a(true, ns, buf_a),
        }
        // D_Ω: every decision; a TERM decision stays open over the return.
        let d = Decision {
            o: t.o,
            opt: t.executed,
            prev: t.prev,
            r: reward_option,
            label: t.label,
        };
        if self.decisions.len() == ns.n {
            let bootstrap_opt = self.decisions.back().map_or(COMM, |b| b.opt);
            self.emit_front_w(&t.o, bootstrap_opt, false, ns, buf_w);
        }
        if t.executed == TERM && !t.done {
            self.term = Some(d);
            return;
        }
        self.decisions.push_back(d);
        if t.done {
            self.flush_w(&t.o2, t.executed, true, ns, buf_w);
        }
    }

    /// Starts the bookkeeping of a new episode (the rows of the old one are all written).
    pub fn end_episode(&mut self) {
        debug_assert!(self.comm.is_empty() && self.decisions.is_empty() && self.term.is_none());
        self.ret = 0.0;
        self.ret_opt = 0.0;
    }

    fn emit_front_a(&mut self, o2: &[f32; OBS_DIM], done: bool, ns: NStep, buf: &mut Replay) {
        let (r, g) = discounted(self.comm.iter().map(|s| s.r), ns.gamma);
        let s = self.comm.pop_front().expect("a pending COMM slot");
        let mut row = [0.0f32; da::WIDTH];
        row[da::O..da::O + OBS_DIM].copy_from_slice(&s.o);
        row[da::A..da::A + ACT_DIM].copy_from_slice(&s.u);
        row[da::R] = r;
        row[da::O2..da::O2 + OBS_DIM].copy_from_slice(o2);
        row[da::DONE] = done as u32 as f32;
        row[da::DISC] = g;
        if let Some((_, lu)) = s.label {
            row[da::TAUGHT] = 1.0;
            row[da::LABEL..da::LABEL + ACT_DIM].copy_from_slice(&lu);
        }
        buf.push(&row);
    }

    fn flush_a(&mut self, done: bool, ns: NStep, buf: &mut Replay) {
        let o2 = self.comm_o2;
        while !self.comm.is_empty() {
            self.emit_front_a(&o2, done, ns, buf);
        }
    }

    fn emit_front_w(
        &mut self,
        o2: &[f32; OBS_DIM],
        bootstrap_opt: u32,
        done: bool,
        ns: NStep,
        buf: &mut Replay,
    ) {
        let (r, g) = discounted(self.decisions.iter().map(|d| d.r), ns.gamma);
        let d = self.decisions.pop_front().expect("a pending decision");
        let mut row = [0.0f32; dw::WIDTH];
        row[dw::O..dw::O + OBS_DIM].copy_from_slice(&d.o);
        row[dw::OPT] = d.opt as f32;
        row[dw::PREV] = d.prev as f32;
        row[dw::R] = r;
        row[dw::O2..dw::O2 + OBS_DIM].copy_from_slice(o2);
        row[dw::DONE] = done as u32 as f32;
        row[dw::OPT2] = bootstrap_opt as f32;
        row[dw::DISC] = g;
        if let Some((lo, _)) = d.label {
            row[dw::TAUGHT] = 1.0;
            row[dw::LABEL] = lo as f32;
        }
        buf.push(&row);
    }

    fn flush_w(
        &mut self,
        o2: &[f32; OBS_DIM],
        last_opt: u32,
        done: bool,
        ns: NStep,
        buf: &mut Replay,
    ) {
        while !self.decisions.is_empty() {
            self.emit_front_w(o2, last_opt, done, ns, buf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(executed: u32, r: f32, done: bool, returning: bool, x: f32) -> Transition {
        let mut o = [0.0; OBS_DIM];
        o[0] = x;
        let mut o2 = o;
        o2[0] = x + 1.0;
        Transition {
            o,
            u: [0.0; ACT_DIM],
            prev: COMM,
            returning,
            executed,
            reward: r,
            reward_option: r,
            o2,
            done,
            label: None,
        }
    }

    fn rows(b: &Replay) -> Vec<&[f32]> {
        (0..b.len()).map(|i| b.row(i)).collect()
    }

    /// Regression (pure-RL issue, defect 4): in P1 the last COMM slot before the safety TERM was
    /// stored with done = 0, so the critic bootstrapped a future without any reward.
    #[test]
    fn last_comm_slot_before_term_is_terminal() {
        let ns = NStep {
            n: 1,
            gamma: 0.9,
            ..NStep::default()
        };
        let mut a = Replay::new(da::WIDTH, 100);
        let mut w = Replay::new(dw::WIDTH, 100);
        let mut rec = Recorder::default();
        for (k, t) in [
            tr(COMM, 1.0, false, false, 0.0),
            tr(COMM, 2.0, false, false, 1.0),
            // The env's safety rule executes TERM instead of the asked-for COMM.
            tr(TERM, 0.0, false, false, 2.0),
            tr(TERM, 0.0, false, true, 3.0),
            tr(TERM, 0.0, true, true, 4.0),
        ]
        .iter()
        .enumerate()
        {
            rec.record(t, ns, &mut a, &mut w);
            if k == 1 {
                assert_eq!(a.len(), 1, "a row waits until the next slot is known");
            }
        }
        let ra = rows(&a);
        assert_eq!(ra.len(), 2);
        assert_eq!(
            (ra[0][da::R], ra[0][da::DONE], ra[0][da::DISC]),
            (1.0, 0.0, 0.9)
        );
        assert_eq!(
            (ra[1][da::R], ra[1][da::DONE]),
            (2.0, 1.0),
            "terminal before TERM"
        );
        assert_eq!(ra[1][da::O2], 2.0);
        let rw = rows(&w);
        assert_eq!(rw.len(), 3);
        assert_eq!(rw[2][dw::OPT], TERM as f32);
        assert_eq!(rw[2][dw::DONE], 1.0);
        assert_eq!(
            rw[2][dw::O2],
            5.0,
            "the SMDP TERM step ends at the terminal observation"
        );
        rec.end_episode();
    }

    #[test]
    fn n_step_rows_sum_discounted_rewards_and_stop_at_charge() {
        let ns = NStep {
            n: 3,
            gamma: 0.5,
            ..NStep::default()
        };
        let mut a = Replay::new(da::WIDTH, 100);
        let mut w = Replay::new(dw::WIDTH, 100);
        let mut rec = Recorder::default();
        let seq = [
            tr(COMM, 1.0, false, false, 0.0),
            tr(COMM, 2.0, false, false, 1.0),
            tr(COMM, 4.0, false, false, 2.0),
            tr(COMM, 8.0, false, false, 3.0),
            tr(CHARGE, 0.0, false, false, 4.0),
            tr(COMM, 16.0, true, false, 5.0), // a crash
        ];
        for t in &seq {
            rec.record(t, ns, &mut a, &mut w);
        }
        let ra = rows(&a);
        let got: Vec<(f32, f32, f32, f32)> = ra
            .iter()
            .map(|r| (r[da::R], r[da::O2], r[da::DONE], r[da::DISC]))
            .collect();
        assert_eq!(
            got,
            vec![
                (1.0 + 1.0 + 1.0, 3.0, 0.0, 0.125), // 1 + 0.5·2 + 0.25·4, bootstraps at o_3
                (2.0 + 2.0 + 2.0, 4.0, 0.0, 0.125), // up to the last COMM slot before CHARGE
                (4.0 + 4.0, 4.0, 0.0, 0.25),
                (8.0, 4.0, 0.0, 0.5),
                (16.0, 6.0, 1.0, 0.5),
            ]
        );
        let rw = rows(&w);
        assert_eq!(rw.len(), seq.len());
        // The first D_Ω row's window ends at o_3 with COMM in force; the CHARGE row bootstraps
        // with the crash slot's option at its terminal observation.
        assert_eq!(
            (rw[0][dw::R], rw[0][dw::O2], rw[0][dw::OPT2]),
            (3.0, 3.0, 1.0)
        );
        assert_eq!(rw[4][dw::OPT], CHARGE as f32);
        assert_eq!((rw[4][dw::O2], rw[4][dw::DONE]), (6.0, 1.0));
        assert!(rw[1..]
            .iter()
            .all(|r| r[dw::DISC] <= 0.125 || r[dw::DONE] == 1.0));
        rec.end_episode();
    }

    #[test]
    fn energy_price_is_deducted_from_both_rewards() {
        let ns = NStep {
            n: 1,
            gamma: 0.9,
            price: 1000.0,
        };
        let mut a = Replay::new(da::WIDTH, 10);
        let mut w = Replay::new(dw::WIDTH, 10);
        let mut rec = Recorder::default();
        let mut t = tr(COMM, 5.0, true, false, 0.0);
        t.o[8] = 0.5;
        t.o2[8] = 0.499; // 0.1 % of E_Mmax spent
        rec.record(&t, ns, &mut a, &mut w);
        assert!((a.row(0)[da::R] - 4.0).abs() < 1e-3);
        assert!((w.row(0)[dw::R] - 4.0).abs() < 1e-3);
        assert_eq!(rec.ret, 5.0, "episode returns stay the paper's");
        rec.end_episode();
    }

    #[test]
    fn comm_energy_price_charges_both_uavs_when_rows_are_sampled() {
        let mut cfg = crate::config::Config::default_paper();
        cfg.train.comm_energy_price = [0.5, 0.25];
        (cfg.scenario.e_mmax, cfg.scenario.e_amax) = (1000.0, 2000.0);
        let price = CommPrice::of(&cfg);
        let mut row = vec![0.0; 2 * da::WIDTH];
        row[da::R] = 5.0;
        (row[da::O + 8], row[da::O2 + 8]) = (0.5, 0.498); // 2 J of the MUAV: 1.0
        (row[da::O + 9], row[da::O2 + 9]) = (0.5, 0.499); // 2 J of the AUAV: 0.5
        row[da::WIDTH + da::R] = 7.0; // nothing spent: unchanged
        price.apply(&mut row);
        assert!((row[da::R] - 3.5).abs() < 1e-3, "{}", row[da::R]);
        assert_eq!(row[da::WIDTH + da::R], 7.0);
        let mut paper = row.clone();
        CommPrice::default().apply(&mut paper);
        assert_eq!(paper, row, "price 0 leaves the rows as stored");
    }
}
