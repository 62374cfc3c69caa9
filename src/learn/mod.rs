//! Learning (MODEL.md §6): CT-MADDPG, MADDPOC and the paper's baselines over batched rollouts.
//!
//! * building blocks: [`action_head`] (actor outputs → physical actions), [`features`] (the
//!   learners' view of the observation), [`nets`] (MLPs, critic, soft updates, Adam), [`replay`] (D_A, D_Ω),
//!   [`noise`] (Gaussian exploration schedule), [`ddpg`] (the intra-option actor-critic π_1),
//!   [`options`] (Q_Ω, β, the option target and selection with masking);
//! * the update's arithmetic: [`dense`] (the networks' forward passes, bias, sums and ReLU fused),
//!   [`linear`] (each taped layer as one op, its products from `gemm` 0.19 directly, only the
//!   gradients a loss reads), [`busy_pool`] (the pool's threads poll through a stretch of
//!   updates instead of sleeping between its parallel parts);
//! * algorithms, one file each: [`ct_maddpg`], [`maddpoc`] (also MADDPOC-NM), [`ddpoc`], [`oc`];
//! * [`acting`] (the learners as policies of the episode runner), [`transitions`] (slots →
//!   n-step replay rows), [`train`] (`airis train`) and [`eval`]
//!   (`airis eval`), [`benchmark`] (`airis eval` over many scenarios) and [`update_bench`]
//!   (`airis bench-learn`, seconds per update);
//! * [`aids`]: the teacher-aided recipe's labelled aids, which pure-RL training never uses.

pub mod acting;
pub mod action_head;
pub mod aids;
pub mod benchmark;
pub mod busy_pool;
pub mod ct_maddpg;
pub mod ddpg;
pub mod ddpoc;
pub mod dense;
pub mod eval;
pub mod features;
pub mod linear;
pub mod maddpoc;
pub mod nets;
pub mod noise;
pub mod oc;
pub mod options;
pub mod replay;
pub mod train;
pub mod transitions;
pub mod update_bench;

use crate::config::Config;
use crate::env::{ACT_DIM, OBS_DIM};
use crate::rng::Pcg32;
use anyhow::{bail, Result};
use dfdx::prelude::*;
use nets::Dev;
use replay::Replay;
use std::path::Path;

/// Keeps freed memory in the process's heap instead of giving it back to the system (glibc's
/// malloc; elsewhere a no-op). An update allocates and frees buffers of B × width floats by the
/// dozen (layer outputs, gradients, dfdx's op results: 4 MiB each at B = 4096, width 256), and by
/// default glibc maps the larger ones fresh and unmaps them on free, or trims the heap under them,
/// so every update page-faulted its working set in again on the thread that drives it: about 15 %
/// of that thread's time at B = 4096 on 2 threads (docs/PERFORMANCE.md, "Issue #30").
/// Allocations up to 32 MiB (glibc's limit for this setting) now come from the heap, which is
/// never trimmed; the resident size stays at the update's peak.
///
/// One arena for every thread: the update runs on a rayon pool thread, and glibc gives such a
/// thread an arena of its own, made of 64 MiB heaps that it unmaps whenever one empties, whatever
/// the trim threshold. At B = 8192 (8 MiB buffers, 96 MiB resident at an update's peak) a heap
/// emptied and was re-made about twice per update (about 13 000 page faults per update, against
/// a few at B = 4096; docs/PERFORMANCE.md, "Issue #30 at B = 8192"). The main arena grows by
/// `brk` and, with the trim threshold above, never shrinks. The cost is one lock for all threads'
/// allocations, which the learner's few large ones and the per-thread cache of small ones keep
/// uncontended. Called once at the start of the `airis` binary, before any thread starts; values
/// and results do not depend on it.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` only changes the allocator's tuning parameters; all three are valid values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

crate::named_enum! {
    /// The algorithms of the paper's comparison. (Serialized in state.json by variant name.)
    #[derive(serde::Serialize, serde::Deserialize)]
    pub enum Algo: "algorithm" {
        /// Flat multi-agent DDPG with a centralised critic, P1 rules.
        CtMaddpg = "ct-maddpg",
        /// The paper's option-based hierarchy.
        Maddpoc = "maddpoc",
        /// MADDPOC without the MUAV–AUAV coupling in the option critic.
        MaddpocNm = "maddpoc-nm",
        /// Single-agent deep deterministic policy over options.
        Ddpoc = "ddpoc",
        /// The option-critic baseline with Gaussian intra-option policies.
        Oc = "oc",
    }
}

impl Algo {
    /// Whether the algorithm chooses options (all but CT-MADDPG, which runs P1 rules).
    pub fn hierarchical(self) -> bool {
        self != Algo::CtMaddpg
    }
}

/// Exploration settings of one decision step, per environment (absent = greedy).
#[derive(Clone, Debug, PartialEq)]
pub struct Explore {
    /// Gaussian σ on each environment's actor outputs.
    pub sigma: Vec<[f32; ACT_DIM]>,
    /// Each environment's probability of a random allowed option at a decision.
    pub option_eps: Vec<f32>,
    /// The action components that wrap under noise (the head's headings).
    pub wraps: [bool; ACT_DIM],
    /// Correlation of the two UAVs' motion noise (`train.joint_noise`).
    pub joint: f32,
}

impl Explore {
    /// No noise and no ε, but stochastic option termination (`airis eval --stochastic-beta`).
    pub fn none(n: usize) -> Explore {
        Explore {
            sigma: vec![[0.0; ACT_DIM]; n],
            option_eps: vec![0.0; n],
            wraps: [false; ACT_DIM],
            joint: 0.0,
        }
    }
}

/// Losses of one update (NaN where an algorithm has no such network).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Losses {
    pub critic: f32,
    pub actor: f32,
    pub q_omega: f32,
    pub beta: f32,
    /// A loss was not finite; that network's step was skipped.
    pub nonfinite: bool,
}

impl Default for Losses {
    fn default() -> Self {
        Losses {
            critic: f32::NAN,
            actor: f32::NAN,
            q_omega: f32::NAN,
            beta: f32::NAN,
            nonfinite: false,
        }
    }
}

/// What `airis train` needs from an algorithm.
pub trait Agent: Send {
    /// Options and actor outputs u ∈ [−1, 1]^5 for every environment. `prev` is the option
    /// executed in each environment's previous slot.
    fn act(
        &mut self,
        obs: &[[f32; OBS_DIM]],
        prev: &[u32],
        explore: Option<&Explore>,
        rng: &mut Pcg32,
    ) -> (Vec<u32>, Vec<[f32; ACT_DIM]>);
    /// One gradient update of every network from minibatches of D_A and D_Ω.
    fn update(&mut self, da: &Replay, dw: &Replay, batch: usize, rng: &mut Pcg32) -> Losses;
    /// The networks, by file name.
    fn persist(&mut self) -> Vec<(&'static str, Persist<'_>)>;
    /// The optimisers' states, by network name (checkpointed for a bit-identical resume).
    fn optimizers(&mut self) -> Vec<(&'static str, &mut nets::AdamState)>;
}

/// Builds the agent for `algo` at the configured width.
pub fn build_agent(algo: Algo, cfg: &Config, dev: &Dev) -> Result<Box<dyn Agent>> {
    fn at<const H: usize>(algo: Algo, cfg: &Config, dev: &Dev) -> Box<dyn Agent> {
        match algo {
            Algo::CtMaddpg => Box::new(ct_maddpg::CtMaddpg::<H>::new(cfg, dev)),
            Algo::Maddpoc => Box::new(maddpoc::Maddpoc::<H>::new(cfg, dev, true)),
            Algo::MaddpocNm => Box::new(maddpoc::Maddpoc::<H>::new(cfg, dev, false)),
            Algo::Ddpoc => Box::new(ddpoc::new::<H>(cfg, dev)),
            Algo::Oc => Box::new(oc::Oc::<H>::new(cfg, dev)),
        }
    }
    Ok(match cfg.train.hidden {
        64 => at::<64>(algo, cfg, dev),
        128 => at::<128>(algo, cfg, dev),
        256 => at::<256>(algo, cfg, dev),
        h => bail!("train.hidden = {h} is not one of 64, 128, 256"),
    })
}

/// Save/load of one network as a safetensors file.
pub trait NetFile {
    fn save_file(&self, path: &Path) -> Result<()>;
    fn load_file(&mut self, path: &Path) -> Result<()>;
}

impl<M: TensorCollection<f32, Dev>> NetFile for M {
    fn save_file(&self, path: &Path) -> Result<()> {
        // Written beside the target and renamed, so a kill never leaves a torn file.
        let tmp = path.with_extension("safetensors.tmp");
        self.save_safetensors(&tmp)
            .map_err(|e| anyhow::anyhow!("saving {}: {e:?}", tmp.display()))?;
        std::fs::rename(&tmp, path)?;
        Ok(())
    }

    fn load_file(&mut self, path: &Path) -> Result<()> {
        self.load_safetensors(path)
            .map_err(|e| anyhow::anyhow!("loading {}: {e:?}", path.display()))
    }
}

/// A borrowed network for checkpointing.
pub struct Persist<'a>(&'a mut dyn NetFile);

impl<'a> Persist<'a> {
    pub fn new<M: NetFile>(m: &'a mut M) -> Persist<'a> {
        Persist(m)
    }
    pub fn save(&self, path: &Path) -> Result<()> {
        self.0.save_file(path)
    }
    pub fn load(&mut self, path: &Path) -> Result<()> {
        self.0.load_file(path)
    }
}
#[cfg(test)]
mod tests;
