//! airis — a batched simulator of a master-UAV-powered, aerial-IRS-assisted IoT network
//! (SPEC.md), with a CPU backend and a wgpu backend behind one step contract.

pub mod config;
pub mod fastmath;
pub mod physics;
pub mod scenario;
