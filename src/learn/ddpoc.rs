//! DDPOC (paper baseline, MODEL.md §6): MADDPOC with a single actor 12 → 5 that controls both UAVs
//! (no per-agent decomposition); the option level, critic, buffers and masking are MADDPOC's.

use super::ddpg::JointActor;
use super::maddpoc::Maddpoc;
use super::nets::Dev;
use crate::config::Config;

pub type Ddpoc<const H: usize> = Maddpoc<H, JointActor<H>>;

pub fn new<const H: usize>(cfg: &Config, dev: &Dev) -> Ddpoc<H> {
    Maddpoc::new(cfg, dev, true)
}
