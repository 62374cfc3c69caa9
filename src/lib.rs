//! airis — a batched simulator of a master-UAV-powered, aerial-IRS-assisted IoT network
//! (docs/MODEL.md), with a CPU backend and a wgpu backend behind one step contract.

pub mod backend;
pub mod bench;
pub mod bound;
pub mod config;
pub mod env;
pub mod fastmath;
pub mod gpu;
pub mod io;
pub mod learn;
pub mod named;
pub mod physics;
pub mod policy;
pub mod record;
pub mod report;
pub mod rng;
pub mod rollout;
pub mod scenario;
pub mod sweep;
