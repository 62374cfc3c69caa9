//! Shared test helpers: an independent f64 implementation of docs/MODEL.md written from the text (it
//! shares no code with the crate), used to replay trajectories slot by slot; running the
//! `airis` binary; the GPU tests' adapter rule.
#![allow(dead_code)]

pub mod cli;
pub mod gpu;
pub mod reference;
