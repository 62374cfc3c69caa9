//! Timing slots of a host-side policy and `step` on any backend (the CPU bench and the GPU
//! bench's contract path).

use crate::env::{BatchSpec, StepBackend, StepInput, StepOutput};
use crate::policy::PolicyRunner;
use anyhow::Result;
use std::time::Instant;

/// Timings of [`time_host_steps`].
pub(crate) struct HostTiming {
    /// Seconds inside `step`.
    pub step_s: f64,
    /// Seconds for policy + `step` (state read, actions drawn, step).
    pub full_s: f64,
    /// Share of executed CHARGE / COMM / TERM slots.
    pub option_mix: [f64; 3],
}

/// `steps` slots of the host-side random policy on any backend: the state is read
/// (`state_view`: borrowed on the CPU, downloaded on the GPU), actions drawn, `step` timed.
pub(crate) fn time_host_steps(
    be: &mut dyn StepBackend,
    spec: &BatchSpec,
    runner: &mut PolicyRunner,
    input: &mut StepInput,
    out: &mut StepOutput,
    steps: usize,
) -> Result<HostTiming> {
    let (mut step_s, mut count_s) = (0.0, 0.0);
    let mut mix = [0u64; 3];
    let t0 = Instant::now();
    for _ in 0..steps {
        runner.act(spec, &be.state_view()?.1, input);
        let t1 = Instant::now();
        be.step(input, out)?;
        step_s += t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        for &o in &out.option {
            mix[o.min(2) as usize] += 1;
        }
        count_s += t2.elapsed().as_secs_f64();
    }
    let total = mix.iter().sum::<u64>().max(1) as f64;
    Ok(HostTiming {
        step_s,
        full_s: t0.elapsed().as_secs_f64() - count_s,
        option_mix: mix.map(|m| m as f64 / total),
    })
}
