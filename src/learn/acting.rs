//! How the learners act through the episode runner ([`crate::env::runner`]): they decide on the
//! runner's observations (seen through `train.features`), previous options and returning flags,
//! never on the state, and their actor outputs become physical actions through the action head.

use super::action_head::ActionHead;
use super::features::Features;
use super::{Agent, Explore};
use crate::env::runner::{Decision, ObsView, Policy};
use crate::env::{StepBackend, StepInput, ACT_DIM};
use crate::rng::Pcg32;
use crate::scenario::Scenario;
use anyhow::Result;

/// The learners' view of the observations, for [`crate::env::runner::Runner::with_view`].
pub fn view(features: Features) -> ObsView {
    Box::new(move |spec, first, slots, obs| features.apply_all(spec, first, slots, obs))
}

/// Options and actor outputs u ∈ [−1, 1]^5 already chosen for `next`.
pub struct Chosen<'a> {
    pub options: &'a [u32],
    pub units: &'a [[f32; ACT_DIM]],
    pub head: ActionHead,
    pub scenario: &'a Scenario,
}

impl Policy for Chosen<'_> {
    fn act(
        &mut self,
        _: &mut dyn StepBackend,
        next: &Decision,
        input: &mut StepInput,
    ) -> Result<()> {
        input.options.copy_from_slice(self.options);
        for (i, a) in input.actions.iter_mut().enumerate() {
            *a = self
                .head
                .to_physical(self.scenario, self.units[i], &next.obs[i]);
        }
        Ok(())
    }
}

/// An agent's policies with the exploration `explore` (none: greedy).
pub struct AgentPolicy<'a> {
    pub agent: &'a mut dyn Agent,
    pub explore: Option<&'a Explore>,
    pub rng: &'a mut Pcg32,
    pub head: ActionHead,
    pub scenario: &'a Scenario,
}

impl<'a> AgentPolicy<'a> {
    /// The greedy policy (σ = 0, β > ½ ends an option) of `agent` trained with `t`, as
    /// `airis eval` runs it.
    pub fn greedy(
        agent: &'a mut dyn Agent,
        rng: &'a mut Pcg32,
        t: &crate::config::TrainCfg,
        scenario: &'a Scenario,
    ) -> AgentPolicy<'a> {
        AgentPolicy {
            agent,
            explore: None,
            rng,
            head: ActionHead::of(t),
            scenario,
        }
    }
}

impl Policy for AgentPolicy<'_> {
    fn act(
        &mut self,
        env: &mut dyn StepBackend,
        next: &Decision,
        input: &mut StepInput,
    ) -> Result<()> {
        let (options, units) = self
            .agent
            .act(&next.obs, &next.prev_option, self.explore, self.rng);
        Chosen {
            options: &options,
            units: &units,
            head: self.head,
            scenario: self.scenario,
        }
        .act(env, next, input)
    }
}
