//! Backend selection (`--backend cpu|gpu|auto`, config key `run.backend`).

use crate::env::cpu::CpuBackend;
use crate::env::{BatchSpec, StepBackend};
use crate::gpu::{AdapterChoice, GpuBackend};
use anyhow::Result;

pub use crate::config::BackendKind;

/// The GPU backend `kind` asks for, if any: `gpu` takes any adapter (lavapipe included) and
/// fails without one; `auto` takes a real (non-CPU) GPU when one exists and works (e.g. the
/// batch fits its limits), else `None` (the CPU backend); `cpu` is always `None`.
pub fn make_gpu_backend(kind: BackendKind, spec: &BatchSpec) -> Result<Option<GpuBackend>> {
    match kind {
        BackendKind::Cpu => Ok(None),
        BackendKind::Gpu => Ok(Some(GpuBackend::new(spec.clone(), AdapterChoice::Any)?)),
        BackendKind::Auto => match crate::gpu::pick_adapter(AdapterChoice::RealGpu) {
            Some(a) => match GpuBackend::with_adapter(spec.clone(), &a) {
                Ok(g) => Ok(Some(g)),
                Err(e) => {
                    eprintln!("warning: backend auto: GPU unusable ({e:#}); using the CPU");
                    Ok(None)
                }
            },
            None => Ok(None),
        },
    }
}

/// Builds the backend. `auto` takes a real (non-CPU) GPU adapter when one exists, else the CPU.
pub fn make_backend(kind: BackendKind, spec: BatchSpec) -> Result<Box<dyn StepBackend>> {
    Ok(match make_gpu_backend(kind, &spec)? {
        Some(g) => Box::new(g),
        None => Box::new(CpuBackend::new(spec)),
    })
}
