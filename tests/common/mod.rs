//! Shared test helpers: an independent f64 implementation of docs/MODEL.md written from the text (it
//! shares no code with the crate), used to replay trajectories slot by slot; and running the
//! `airis` binary.
#![allow(dead_code)]

pub mod cli;
pub mod reference;
