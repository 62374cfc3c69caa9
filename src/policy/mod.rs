//! Policies without learning: `random` and the hand-written `heuristic` planner. Both are pure
//! per-environment functions of the state (plus, for `random`, the environment's own random
//! stream), so the GPU runs the very same decisions in `shaders/policy.wgsl`.

pub mod heuristic;
pub mod random;

use crate::env::{BatchSpec, BatchState, StepInput};
use crate::rng::Pcg32;
use std::str::FromStr;

/// The built-in policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyKind {
    Random,
    Heuristic,
}

impl FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(PolicyKind::Random),
            "heuristic" => Ok(PolicyKind::Heuristic),
            other => Err(format!(
                "unknown policy {other:?} (expected heuristic or random)"
            )),
        }
    }
}

impl PolicyKind {
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Random => "random",
            PolicyKind::Heuristic => "heuristic",
        }
    }
}

/// A built-in policy with one random stream per environment (`Pcg32::for_env(seed, i)`; the GPU
/// policy kernel seeds its streams identically).
pub struct PolicyRunner {
    pub kind: PolicyKind,
    pub rngs: Vec<Pcg32>,
}

impl PolicyRunner {
    pub fn new(kind: PolicyKind, spec: &BatchSpec) -> PolicyRunner {
        let rngs = (0..spec.num_envs())
            .map(|i| Pcg32::for_env(spec.seed, i as u64))
            .collect();
        PolicyRunner { kind, rngs }
    }

    /// Decides options and actions for every environment.
    pub fn act(&mut self, spec: &BatchSpec, state: &BatchState, input: &mut StepInput) {
        let sc = &spec.scenario;
        for i in 0..state.len() {
            let s = state.load(i);
            let p = &spec.params[i];
            let (o, a) = match self.kind {
                PolicyKind::Heuristic => heuristic::act(sc, &spec.layouts, p, &s),
                PolicyKind::Random => random::act(sc, p, &s, &mut self.rngs[i]),
            };
            input.options[i] = o;
            input.actions[i] = a;
        }
    }
}
