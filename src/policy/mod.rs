//! Policies without learning: `random`, the hand-written `heuristic` planner and the `teacher`
//! that learners may imitate. All are pure per-environment functions of the state (plus, for
//! `random`, the environment's own random stream). The GPU runs the very same `random` and
//! `heuristic` decisions in `shaders/policy.wgsl`; the teacher runs on the host only.

pub mod heuristic;
pub mod random;
pub mod teacher;

use crate::env::runner::{Decision, Policy};
use crate::env::{BatchSpec, BatchState, StepBackend, StepInput, ACT_DIM};
use crate::rng::Pcg32;

crate::named_enum! {
    /// The built-in policies.
    pub enum PolicyKind: "policy" {
        /// The hand-written planner.
        Heuristic = "heuristic",
        /// Uniform options and actions from each environment's own stream.
        Random = "random",
        /// The planner with the wider margins that the teacher-aided recipe imitates.
        Teacher = "teacher",
    }
}

impl PolicyKind {
    /// The policy's index in `shaders/policy.wgsl` (`None`: host only).
    pub fn device_code(self) -> Option<u32> {
        match self {
            PolicyKind::Heuristic => Some(0),
            PolicyKind::Random => Some(1),
            PolicyKind::Teacher => None,
        }
    }
}

/// Built-in policies, one per environment, each with its own random stream (by default
/// `Pcg32::for_env(seed, i)`; the GPU policy kernel seeds its streams identically).
pub struct PolicyRunner {
    kinds: Vec<PolicyKind>,
    rngs: Vec<Pcg32>,
    threads: usize,
}

impl PolicyRunner {
    /// `kind` in every environment of `spec`.
    pub fn new(kind: PolicyKind, spec: &BatchSpec) -> PolicyRunner {
        let rngs = (0..spec.num_envs())
            .map(|i| Pcg32::for_env(spec.seed, i as u64))
            .collect();
        PolicyRunner::mixed(vec![kind; spec.num_envs()], rngs)
    }

    /// Environment i runs `kinds[i]` with the stream `rngs[i]` (a sweep's jobs share a batch).
    pub fn mixed(kinds: Vec<PolicyKind>, rngs: Vec<Pcg32>) -> PolicyRunner {
        assert_eq!(kinds.len(), rngs.len(), "one stream per environment");
        PolicyRunner {
            kinds,
            rngs,
            threads: crate::env::cpu::all_cores(),
        }
    }

    /// Worker threads for `act` (1 = the caller's thread), as [`crate::env::cpu::CpuBackend`]'s.
    pub fn with_threads(mut self, threads: usize) -> PolicyRunner {
        self.threads = threads.max(1);
        self
    }

    /// Decides options and actions for every environment. Each environment's decision reads only
    /// its own state and stream, so splitting the batch over threads changes no value.
    pub fn act(&mut self, spec: &BatchSpec, state: &BatchState, input: &mut StepInput) {
        let n = state.len();
        let threads = crate::env::cpu::worker_threads(self.threads, n);
        let (kinds, rngs) = (&self.kinds[..n], &mut self.rngs[..n]);
        let (options, actions) = (&mut input.options[..n], &mut input.actions[..n]);
        let act_chunk = |lo: usize, rngs: &mut [Pcg32], o: &mut [u32], a: &mut [[f32; ACT_DIM]]| {
            let sc = &spec.scenario;
            for (j, rng) in rngs.iter_mut().enumerate() {
                let i = lo + j;
                let s = state.load(i);
                let p = &spec.params[i];
                (o[j], a[j]) = match kinds[i] {
                    PolicyKind::Heuristic => heuristic::act(sc, &spec.layouts, p, &s),
                    PolicyKind::Random => random::act(sc, p, &s, rng),
                    PolicyKind::Teacher => teacher::act(sc, &spec.layouts, p, &s),
                };
            }
        };
        if threads == 1 {
            act_chunk(0, rngs, options, actions);
            return;
        }
        let chunk = n.div_ceil(threads);
        rayon::scope(|scope| {
            let parts = rngs
                .chunks_mut(chunk)
                .zip(options.chunks_mut(chunk))
                .zip(actions.chunks_mut(chunk));
            for (c, ((r, o), a)) in parts.enumerate() {
                let act_chunk = &act_chunk;
                scope.spawn(move |_| act_chunk(c * chunk, r, o, a));
            }
        });
    }
}

/// The built-ins plan on the state (borrowed on the CPU backend, a download on the GPU).
impl Policy for PolicyRunner {
    fn act(
        &mut self,
        env: &mut dyn StepBackend,
        _next: &Decision,
        input: &mut StepInput,
    ) -> anyhow::Result<()> {
        let (spec, state) = env.state_view()?;
        PolicyRunner::act(self, spec, &state, input);
        Ok(())
    }
}
