//! Host ↔ device conversions of the wgpu backend's buffers ([`super::buffers`]): the host's
//! struct-of-arrays types into and out of the device's records ([`super::records`]) and SoA
//! state words. Pure functions, so the GPU backend's transfers hold no layout of their own.

use super::buffers::STATE_FIELDS;
use super::fused::EnvAccumulator;
use super::records::{Accumulator, StepIn, StepOut, TermRecord};
use crate::env::{BatchSpec, BatchState, EnvState, SlotTrace, StepInput, StepOutput, STATE_WORDS};
use crate::rng::Pcg32;

/// `st` as the device's SoA state words (word f of env i at f·n + i): the [`EnvState`] words,
/// then each env's policy stream from `Pcg32::for_env(spec.seed, i)`.
pub(super) fn state_words(spec: &BatchSpec, st: &BatchState) -> Vec<u32> {
    let n = spec.num_envs();
    let mut w = vec![0u32; STATE_FIELDS * n];
    for i in 0..n {
        let rng = Pcg32::for_env(spec.seed, i as u64);
        let words = st.load(i).words().into_iter().chain([rng.state, rng.inc]);
        for (f, v) in words.enumerate() {
            w[f * n + i] = v;
        }
    }
    w
}

/// The [`EnvState`] words of the SoA state words of `n` envs as a [`BatchState`].
pub(super) fn state_from_words(w: &[u32], n: usize) -> BatchState {
    let mut st = BatchState::zeroed(n);
    for i in 0..n {
        st.store(
            i,
            &EnvState::from_words(std::array::from_fn(|f| w[f * n + i])),
        );
    }
    st
}

/// Bytes of the [`EnvState`] part of the state buffer for `n` envs.
pub(super) fn env_state_bytes(n: usize) -> u64 {
    (STATE_WORDS * n * 4) as u64
}

/// Step inputs of `n` envs.
pub(super) fn step_inputs(input: &StepInput, n: usize) -> Vec<StepIn> {
    (0..n)
        .map(|i| StepIn {
            option: input.options[i],
            action: input.actions[i],
        })
        .collect()
}

/// Fills `out` from one step's records: n outputs, n terminal records (read where done) and,
/// when `out` has a trace, n traces.
pub(super) fn unpack_step(
    outs: &[StepOut],
    terms: &[TermRecord],
    traces: &[SlotTrace],
    out: &mut StepOutput,
) {
    for (i, o) in outs.iter().enumerate() {
        out.obs[i] = o.obs;
        out.reward[i] = o.reward;
        out.reward_option[i] = o.reward_option;
        out.rate[i] = o.rate;
        out.done[i] = o.done;
        out.valid[i] = o.valid;
        out.option[i] = o.option;
        out.prev_option[i] = o.prev_option;
        out.returning[i] = o.returning != 0;
        if o.done != 0 {
            out.terminal_obs[i] = terms[i].obs;
            out.episode[i] = terms[i].episode;
        }
    }
    if let Some(tr) = out.trace.as_mut() {
        tr.copy_from_slice(traces);
    }
}

/// The fused accumulators of every env, with their finished-episode counts.
pub(super) fn accumulators(acc: &[Accumulator], finished: &[u32]) -> Vec<EnvAccumulator> {
    acc.iter()
        .zip(finished)
        .map(|(a, &finished)| EnvAccumulator {
            first: a.first,
            finished,
            throughput_sum: a.throughput_sum,
        })
        .collect()
}
