//! Backend selection (`--backend cpu|gpu|auto`, config key `run.backend`).

use crate::env::cpu::CpuBackend;
use crate::env::{BatchSpec, StepBackend};
use anyhow::{bail, Result};
use std::str::FromStr;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendKind {
    Cpu,
    Gpu,
    Auto,
}

impl FromStr for BackendKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(BackendKind::Cpu),
            "gpu" => Ok(BackendKind::Gpu),
            "auto" => Ok(BackendKind::Auto),
            other => Err(format!(
                "unknown backend {other:?} (expected cpu, gpu or auto)"
            )),
        }
    }
}

/// Builds the backend. `auto` takes a real (non-CPU) GPU adapter when one exists, else the CPU.
pub fn make_backend(kind: BackendKind, spec: BatchSpec) -> Result<Box<dyn StepBackend>> {
    match kind {
        BackendKind::Cpu | BackendKind::Auto => Ok(Box::new(CpuBackend::new(spec))),
        BackendKind::Gpu => bail!("the wgpu backend is not part of this build yet"),
    }
}
