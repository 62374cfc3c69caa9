//! The one episode runner. Rollouts, evaluations, sweeps, demonstration collection and the
//! training loop all step their environments through it, so the episode rules live here once
//! (as Brax's training wrappers do auto-reset and episode bookkeeping for every policy):
//!
//! * [`Runner`]: a [`Policy`] decides on each environment's observation, previous option and
//!   returning flag, all read off the last step's output (no state download); an environment
//!   that is returning executes TERM whatever its policy asks; the policies' view of the
//!   observations (the learners' `train.features`) is applied to every observation once; with a
//!   scenario distribution ([`super::dist::Redraw`]) an environment that finishes an episode
//!   draws its next scenario here, after its terminal observation was seen under the old one,
//!   so the step contract holds: terminal observation and metrics describe the old scenario,
//!   the next observation the new one.
//! * [`FirstEpisodes`]: every environment runs to the end of its first episode, which is kept
//!   (metrics, Σ r, the trajectory rows of traced environments); a batch whose episodes outlast
//!   [`max_episode_slots`] is refused.

use super::dist::Redraw;
use super::episode::{ensure_finished_within, max_episode_slots, RolloutResult, TrajectoryRow};
use super::{flags, BatchSpec, EpisodeMetrics, StepBackend, StepInput, StepOutput, OBS_DIM, TERM};
use anyhow::{ensure, Result};

/// What the policies decide on, per environment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Decision {
    /// The observation, as the runner's view shows it.
    pub obs: Vec<[f32; OBS_DIM]>,
    /// The option executed in the previous slot.
    pub prev_option: Vec<u32>,
    /// Returning to the station: the slot executes TERM whatever is decided.
    pub returning: Vec<bool>,
}

/// A batch policy: an option and physical actions for every environment of one slot.
pub trait Policy {
    /// Fills `input` for the decision `next`. `env` is there for the policies that plan on the
    /// full state (the built-in planners, the teacher; a download on the GPU backend).
    fn act(
        &mut self,
        env: &mut dyn StepBackend,
        next: &Decision,
        input: &mut StepInput,
    ) -> Result<()>;
}

/// How the policies of a run see observations, applied in place: `view(spec, first, slots, obs)`
/// with `obs[j]` the observation of environment `first + j` of the batch `spec` before its slot
/// `slots[j]` (the learners' `scenario` features read that environment's layout and batteries,
/// `scenario_clock` also the slot).
pub type ObsView = Box<dyn Fn(&BatchSpec, usize, &[u32], &mut [[f32; OBS_DIM]])>;

/// One executed slot: what was decided on, the step's input (as executed: TERM where
/// returning) and its output.
pub struct Slot<'a> {
    pub decided: &'a Decision,
    pub input: &'a StepInput,
    pub out: &'a StepOutput,
}

/// Steps a backend slot by slot for a policy (see the module docs).
pub struct Runner {
    view: Option<ObsView>,
    redraw: Option<Redraw>,
    /// Each environment's next slot index n, kept here (every step executes one slot of every
    /// environment, and a finished one restarts at 0), so the view needs no state download.
    slots: Vec<u32>,
    /// The terminal observations' slot indices of the last step.
    term_slots: Vec<u32>,
    input: StepInput,
    out: StepOutput,
    decided: Decision,
    next: Decision,
}

impl Runner {
    /// A runner for `env` as it is now (after `reset` or `restore`): reads its observations and
    /// state once. `trace`: steps fill [`StepOutput::trace`].
    pub fn new(env: &mut dyn StepBackend, trace: bool) -> Result<Runner> {
        let n = env.num_envs();
        let obs = env.observe()?;
        let (_, state) = env.state_view()?;
        let next = Decision {
            obs,
            prev_option: state.prev_opt.clone(),
            returning: state
                .flags
                .iter()
                .map(|f| f & flags::RETURNING != 0)
                .collect(),
        };
        Ok(Runner {
            view: None,
            redraw: None,
            slots: state.slot.clone(),
            term_slots: vec![0; n],
            input: StepInput::new(n),
            out: StepOutput::new(n, trace),
            decided: next.clone(),
            next,
        })
    }

    /// Shows the policies every observation of `env` through `view` from now on.
    pub fn with_view(mut self, env: &dyn StepBackend, view: ObsView) -> Runner {
        view(env.spec(), 0, &self.slots, &mut self.next.obs);
        self.view = Some(view);
        self
    }

    /// Draws each environment's next scenario from `redraw` whenever it finishes an episode.
    pub fn with_redraw(mut self, redraw: Redraw) -> Runner {
        self.redraw = Some(redraw);
        self
    }

    /// The scenario redraw, if any (its streams go into checkpoints).
    pub fn redraw_mut(&mut self) -> Option<&mut Redraw> {
        self.redraw.as_mut()
    }

    /// Replaces the next decision's observations (already viewed): a resumed training run
    /// continues from the ones it saved.
    pub fn with_obs(mut self, obs: Vec<[f32; OBS_DIM]>) -> Result<Runner> {
        ensure!(
            obs.len() == self.next.obs.len(),
            "{} saved observations for {} environments",
            obs.len(),
            self.next.obs.len()
        );
        self.next.obs = obs;
        Ok(self)
    }

    /// The next decision's inputs.
    pub fn next(&self) -> &Decision {
        &self.next
    }

    /// Each environment's next slot index n, as the runner counts it.
    pub fn slots(&self) -> &[u32] {
        &self.slots
    }

    /// Lets `policy` decide and steps every environment once.
    pub fn step(&mut self, env: &mut dyn StepBackend, policy: &mut dyn Policy) -> Result<Slot<'_>> {
        policy.act(env, &self.next, &mut self.input)?;
        for (o, &returning) in self.input.options.iter_mut().zip(&self.next.returning) {
            if returning {
                *o = TERM;
            }
        }
        env.step(&self.input, &mut self.out)?;
        for ((n, t), &done) in self
            .slots
            .iter_mut()
            .zip(&mut self.term_slots)
            .zip(&self.out.done)
        {
            *t = *n + 1;
            *n = if done != 0 { 0 } else { *n + 1 };
        }
        if let Some(view) = &self.view {
            view(env.spec(), 0, &self.slots, &mut self.out.obs);
            view(env.spec(), 0, &self.term_slots, &mut self.out.terminal_obs);
        }
        if let Some(redraw) = &mut self.redraw {
            for i in 0..self.out.done.len() {
                if self.out.done[i] == 0 {
                    continue;
                }
                let d = redraw.next(i);
                env.set_scenario(i, d.params(i as u32), &d.layout)?;
                let mut o = [env.reset_env(i)?];
                if let Some(view) = &self.view {
                    view(env.spec(), i, &[0], &mut o);
                }
                self.out.obs[i] = o[0];
            }
        }
        std::mem::swap(&mut self.decided, &mut self.next);
        self.next.obs.clone_from(&self.out.obs);
        self.next.prev_option.clone_from(&self.out.prev_option);
        self.next.returning.clone_from(&self.out.returning);
        Ok(Slot {
            decided: &self.decided,
            input: &self.input,
            out: &self.out,
        })
    }
}

/// Each environment's first episode.
pub struct Finished {
    pub episodes: Vec<EpisodeMetrics>,
    /// Σ r over the episode (f64, in slot order).
    pub returns: Vec<f64>,
    /// The traced environments and their slots, in order.
    pub trajectories: Vec<(usize, Vec<TrajectoryRow>)>,
}

impl Finished {
    /// The traced environment `i`'s slots.
    pub fn trajectory(&self, i: usize) -> Option<&[TrajectoryRow]> {
        self.trajectories
            .iter()
            .find(|(e, _)| *e == i)
            .map(|(_, rows)| rows.as_slice())
    }

    /// The rollout's result: the episodes and env 0's slots (empty unless env 0 was traced).
    pub fn into_rollout(self) -> RolloutResult {
        let trajectory = self
            .trajectories
            .into_iter()
            .find(|(e, _)| *e == 0)
            .map(|(_, rows)| rows)
            .unwrap_or_default();
        RolloutResult {
            trajectory,
            episodes: self.episodes,
        }
    }
}

/// A [`Slot`] of a first-episode rollout.
pub struct FirstSlot<'a> {
    pub slot: Slot<'a>,
    /// The environments whose first episode this slot belongs to.
    pub in_first: &'a [bool],
}

/// Runs every environment of a batch to the end of its first episode (see the module docs).
pub struct FirstEpisodes {
    runner: Runner,
    first: Vec<Option<EpisodeMetrics>>,
    in_first: Vec<bool>,
    returns: Vec<f64>,
    trajectories: Vec<(usize, Vec<TrajectoryRow>)>,
    left: usize,
    /// Slots run; during an environment's first episode also its slot index.
    slots: u64,
    limit: u64,
}

impl FirstEpisodes {
    /// Resets `env`. `traced`: the environments whose slots become trajectory rows; `view`: the
    /// policies' view of the observations.
    pub fn start(
        env: &mut dyn StepBackend,
        traced: &[usize],
        view: Option<ObsView>,
    ) -> Result<FirstEpisodes> {
        let n = env.num_envs();
        env.reset();
        let mut runner = Runner::new(env, !traced.is_empty())?;
        if let Some(view) = view {
            runner = runner.with_view(env, view);
        }
        Ok(FirstEpisodes {
            runner,
            first: vec![None; n],
            in_first: vec![true; n],
            returns: vec![0.0; n],
            trajectories: traced.iter().map(|&i| (i, Vec::new())).collect(),
            left: n,
            slots: 0,
            limit: max_episode_slots(env.spec()),
        })
    }

    /// One slot, or `None` once every environment finished its first episode.
    pub fn next_slot(
        &mut self,
        env: &mut dyn StepBackend,
        policy: &mut dyn Policy,
    ) -> Result<Option<FirstSlot<'_>>> {
        if self.left == 0 {
            return Ok(None);
        }
        ensure_finished_within(self.slots, self.left, self.limit)?;
        let slot = self.runner.step(env, policy)?;
        let out = slot.out;
        let spec = env.spec();
        for (i, rows) in self.trajectories.iter_mut() {
            if self.first[*i].is_none() {
                rows.push(TrajectoryRow::of(spec, *i, self.slots as u32, out));
            }
        }
        for (i, first) in self.first.iter().enumerate() {
            self.in_first[i] = first.is_none();
            if first.is_none() {
                self.returns[i] += out.reward[i] as f64;
            }
        }
        for i in out.finished() {
            if self.first[i].is_none() {
                self.first[i] = Some(out.episode[i]);
                self.left -= 1;
            }
        }
        self.slots += 1;
        Ok(Some(FirstSlot {
            slot,
            in_first: &self.in_first,
        }))
    }

    /// Runs to the end and returns the episodes.
    pub fn run(mut self, env: &mut dyn StepBackend, policy: &mut dyn Policy) -> Result<Finished> {
        while self.next_slot(env, policy)?.is_some() {}
        self.finish()
    }

    /// The episodes, once [`FirstEpisodes::next_slot`] returned `None`.
    pub fn finish(self) -> Result<Finished> {
        ensure!(
            self.left == 0,
            "{} environments are still in their first episode",
            self.left
        );
        Ok(Finished {
            episodes: self.first.into_iter().flatten().collect(),
            returns: self.returns,
            trajectories: self.trajectories,
        })
    }
}
