//! The CPU backend: the slot kernel over all environments, split across threads in contiguous
//! chunks. Each environment's result depends only on its own state and inputs, so the split never
//! changes results (a test checks 1 thread against 2).

use super::lanes::{step_lanes, LANES};
use super::slot::{observe, step};
use super::{
    flags, BatchSpec, BatchState, BatchView, OutputView, StepBackend, StepInput, StepOutput,
    OBS_DIM,
};
use std::borrow::Cow;

pub struct CpuBackend {
    spec: BatchSpec,
    state: BatchState,
    threads: usize,
}

/// Below this many environments per thread, threading costs more than it saves.
const MIN_ENVS_PER_THREAD: usize = 1024;

impl CpuBackend {
    pub fn new(spec: BatchSpec) -> CpuBackend {
        let state = BatchState::new(&spec);
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        CpuBackend {
            spec,
            state,
            threads,
        }
    }

    /// Worker threads for `step` (1 = run on the caller's thread).
    pub fn with_threads(mut self, threads: usize) -> CpuBackend {
        self.threads = threads.max(1);
        self
    }

    /// The state, without a copy (the CPU backend's state is host memory).
    pub fn state_ref(&self) -> &BatchState {
        &self.state
    }
}

/// Runs the kernel on a chunk, with AVX2 (floor, vector sqrt/div) where the CPU has it. FP
/// contraction is never enabled in Rust, so both versions give bit-identical results.
fn step_chunk(
    spec: &BatchSpec,
    st: &mut BatchView<'_>,
    input: &StepInput,
    out: &mut OutputView<'_>,
    lo: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { step_chunk_avx2(spec, st, input, out, lo) };
        return;
    }
    step_chunk_generic(spec, st, input, out, lo)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn step_chunk_avx2(
    spec: &BatchSpec,
    st: &mut BatchView<'_>,
    input: &StepInput,
    out: &mut OutputView<'_>,
    lo: usize,
) {
    step_chunk_generic(spec, st, input, out, lo)
}

/// The kernel over a chunk; `lo` is the chunk's first global env index. Blocks of
/// [`LANES`] go through the vectorised fast path; the lanes it hands back, the remainder, and
/// traced steps run the scalar kernel.
#[inline(always)]
fn step_chunk_generic(
    spec: &BatchSpec,
    st: &mut BatchView<'_>,
    input: &StepInput,
    out: &mut OutputView<'_>,
    lo: usize,
) {
    let n = st.len();
    if out.trace.is_some() {
        for j in 0..n {
            step_one(spec, st, input, out, lo, j);
        }
        return;
    }
    let blocks = n / LANES;
    for b in 0..blocks {
        let j0 = b * LANES;
        let slow = step_lanes(spec, st, input, out, lo, j0);
        if slow != 0 {
            for l in 0..LANES {
                if slow & (1u64 << l) != 0 {
                    step_one(spec, st, input, out, lo, j0 + l);
                }
            }
        }
    }
    for j in blocks * LANES..n {
        step_one(spec, st, input, out, lo, j);
    }
}

/// The scalar kernel for env j of the chunk.
#[inline(always)]
fn step_one(
    spec: &BatchSpec,
    st: &mut BatchView<'_>,
    input: &StepInput,
    out: &mut OutputView<'_>,
    lo: usize,
    j: usize,
) {
    let sc = &spec.scenario;
    let i = lo + j;
    let p = &spec.params[i];
    let mut s = st.load(j);
    let (opt, act) = (input.options[i], input.actions[i]);
    let o = if out.trace.is_some() {
        step::<true>(sc, &spec.layouts, p, &mut s, opt, act)
    } else {
        step::<false>(sc, &spec.layouts, p, &mut s, opt, act)
    };
    st.store(j, &s);
    let r = &o.result;
    out.obs[j] = o.obs;
    out.prev_option[j] = s.prev_opt;
    out.returning[j] = s.flags & flags::RETURNING != 0;
    out.reward[j] = r.reward;
    out.reward_option[j] = r.reward_option;
    out.rate[j] = r.rate;
    out.done[j] = r.done as u32;
    out.valid[j] = r.valid as u32;
    out.option[j] = r.option;
    if r.done {
        out.terminal_obs[j] = o.terminal_obs;
        out.episode[j] = o.episode;
    }
    if let Some(t) = out.trace.as_deref_mut() {
        t[j] = r.trace;
    }
}

impl StepBackend for CpuBackend {
    fn spec(&self) -> &BatchSpec {
        &self.spec
    }

    fn reset(&mut self) {
        self.state = BatchState::new(&self.spec);
    }

    fn restore(&mut self, state: &BatchState) -> anyhow::Result<()> {
        super::check_state_size(self.num_envs(), state)?;
        self.state = state.clone();
        Ok(())
    }

    fn observe(&mut self) -> anyhow::Result<Vec<[f32; OBS_DIM]>> {
        let sp = &self.spec;
        Ok((0..self.num_envs())
            .map(|i| {
                observe(
                    &sp.scenario,
                    &sp.layouts,
                    &sp.params[i],
                    &self.state.load(i),
                )
            })
            .collect())
    }

    fn step(&mut self, input: &StepInput, out: &mut StepOutput) -> anyhow::Result<()> {
        let n = self.num_envs();
        super::check_step_sizes(n, input, out)?;
        let threads = self.threads.min(n / MIN_ENVS_PER_THREAD).max(1);
        let spec = &self.spec;
        let mut st = self.state.view();
        let mut ov = out.view();
        if threads == 1 {
            step_chunk(spec, &mut st, input, &mut ov, 0);
            return Ok(());
        }
        let chunk = n.div_ceil(threads);
        // rayon's pool threads persist across steps (spawning OS threads every step costs more
        // than a small batch's whole step).
        rayon::scope(|scope| {
            let mut lo = 0;
            while lo < n {
                let take = chunk.min(n - lo);
                let (mut s_head, s_tail) = st.split_at(take);
                let (mut o_head, o_tail) = ov.split_at(take);
                (st, ov) = (s_tail, o_tail);
                let start = lo;
                scope.spawn(move |_| step_chunk(spec, &mut s_head, input, &mut o_head, start));
                lo += take;
            }
        });
        Ok(())
    }

    fn state(&mut self) -> anyhow::Result<BatchState> {
        Ok(self.state.clone())
    }

    fn state_view(&mut self) -> anyhow::Result<(&BatchSpec, Cow<'_, BatchState>)> {
        Ok((&self.spec, Cow::Borrowed(&self.state)))
    }

    fn name(&self) -> String {
        format!("cpu ({} threads)", self.threads)
    }
}
