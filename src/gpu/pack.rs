//! Host ↔ device word layouts of the wgpu backend's buffers ([`super::buffers`]): the SoA state
//! (with the policy streams), step inputs and outputs, fused accumulators and trajectory rows.
//! Pure functions, so the GPU backend's transfers hold no layout arithmetic of their own.

use super::buffers::{OUT_WORDS, ROW_WORDS, STATE_FIELDS, TERM_WORDS, TRACE_WORDS};
use super::fused::EnvAccumulator;
use crate::env::episode::TrajectoryRow;
use crate::env::{BatchSpec, BatchState, EpisodeMetrics, SlotTrace, StepInput, StepOutput};
use crate::env::{ACT_DIM, OBS_DIM};
use crate::rng::Pcg32;

/// `st` as the device's SoA state words (field f of env i at f·n + i), each env's policy stream
/// from `Pcg32::for_env(spec.seed, i)` in the last two fields.
pub(super) fn state_words(spec: &BatchSpec, st: &BatchState) -> Vec<u32> {
    let n = spec.num_envs();
    let mut w = vec![0u32; STATE_FIELDS * n];
    for i in 0..n {
        let s = st.load(i);
        let rng = Pcg32::for_env(spec.seed, i as u64);
        let fields = [
            s.xm.to_bits(),
            s.ym.to_bits(),
            s.xa.to_bits(),
            s.ya.to_bits(),
            s.em.to_bits(),
            s.ea.to_bits(),
            s.slot,
            s.prev_opt,
            s.flags,
            s.throughput.to_bits(),
            s.charges,
            s.cross,
            s.invalid,
            s.nonfinite,
            rng.state,
            rng.inc,
        ];
        for (f, v) in fields.iter().enumerate() {
            w[f * n + i] = *v;
        }
    }
    w
}

/// The first 14 fields of the SoA state words of `n` envs as a [`BatchState`].
pub(super) fn state_from_words(w: &[u32], n: usize) -> BatchState {
    let f = |k: usize| -> Vec<f32> {
        w[k * n..(k + 1) * n]
            .iter()
            .map(|x| f32::from_bits(*x))
            .collect()
    };
    let u = |k: usize| -> Vec<u32> { w[k * n..(k + 1) * n].to_vec() };
    BatchState {
        xm: f(0),
        ym: f(1),
        xa: f(2),
        ya: f(3),
        em: f(4),
        ea: f(5),
        slot: u(6),
        prev_opt: u(7),
        flags: u(8),
        throughput: f(9),
        charges: u(10),
        cross: u(11),
        invalid: u(12),
        nonfinite: u(13),
    }
}

/// Step inputs of `n` envs: per env the option's bits, then the 5 actions.
pub(super) fn input_words(input: &StepInput, n: usize) -> Vec<f32> {
    let mut w = vec![0f32; n * 6];
    for i in 0..n {
        w[i * 6] = f32::from_bits(input.options[i]);
        w[i * 6 + 1..i * 6 + 1 + ACT_DIM].copy_from_slice(&input.actions[i]);
    }
    w
}

/// Fills `out` from one step's readback: n output records, n terminal records and, when `out`
/// has a trace, n trace records, in that order.
pub(super) fn unpack_step(f: &[f32], n: usize, out: &mut StepOutput) {
    let (fo, rest) = f.split_at(n * OUT_WORDS);
    let (ft, fr) = rest.split_at(n * TERM_WORDS);
    for i in 0..n {
        let o = &fo[i * OUT_WORDS..(i + 1) * OUT_WORDS];
        out.obs[i].copy_from_slice(&o[..OBS_DIM]);
        out.reward[i] = o[12];
        out.reward_option[i] = o[13];
        out.rate[i] = o[14];
        let done = o[15].to_bits();
        out.done[i] = done;
        out.valid[i] = o[16].to_bits();
        out.option[i] = o[17].to_bits();
        out.prev_option[i] = o[18].to_bits();
        out.returning[i] = o[19].to_bits() != 0;
        if done != 0 {
            let t = &ft[i * TERM_WORDS..(i + 1) * TERM_WORDS];
            out.terminal_obs[i].copy_from_slice(&t[..OBS_DIM]);
            out.episode[i] = bytemuck::pod_read_unaligned(bytemuck::cast_slice(&t[12..24]));
        }
    }
    if let Some(tr) = out.trace.as_mut() {
        for (i, t) in tr.iter_mut().enumerate() {
            let r = &fr[i * TRACE_WORDS..(i + 1) * TRACE_WORDS];
            t.applied.copy_from_slice(&r[..5]);
            t.end.copy_from_slice(&r[5..11]);
        }
    }
}

/// The fused accumulators of `n` envs: first-episode metrics (12 words each), then the finished
/// counts, then the throughput sums.
pub(super) fn accumulators(w: &[u32], n: usize) -> Vec<EnvAccumulator> {
    let met: &[EpisodeMetrics] = bytemuck::cast_slice(&w[..n * 12]);
    (0..n)
        .map(|i| EnvAccumulator {
            first: met[i],
            finished: w[n * 12 + i],
            throughput_sum: f32::from_bits(w[n * 13 + i]),
        })
        .collect()
}

/// Env 0's fused trajectory rows ([`ROW_WORDS`] words each).
pub(super) fn trajectory_rows(f: &[f32]) -> Vec<TrajectoryRow> {
    f.chunks_exact(ROW_WORDS)
        .map(|r| TrajectoryRow {
            slot: r[0].to_bits(),
            option: r[1].to_bits(),
            trace: SlotTrace {
                applied: [r[2], r[3], r[4], r[5], r[6]],
                end: [r[7], r[8], r[9], r[10], r[11], r[12]],
            },
            gn: [r[13], r[14]],
            rate: r[15],
            valid: r[16].to_bits() != 0,
            reward: r[17],
            reward_option: r[18],
        })
        .collect()
}
