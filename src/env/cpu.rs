//! The CPU backend: the slot kernel over all environments, split across threads in contiguous
//! chunks. Each environment's result depends only on its own state and inputs, so the split never
//! changes results (a test checks 1 thread against 2).

use super::lanes::{step_lanes, LANES};
use super::slot::{observe, step};
use super::{
    flags, BatchSpec, BatchState, BatchView, EnvParams, EnvState, OutputView, StepBackend,
    StepInput, StepOutput, OBS_DIM,
};
use crate::scenario::Layout;
use std::borrow::Cow;

pub struct CpuBackend {
    spec: BatchSpec,
    state: BatchState,
    threads: usize,
    kernel: Kernel,
}

/// Which compiled version of the one slot kernel runs: the same Rust source compiled for an
/// instruction set. Rust never contracts `a * b + c` into an FMA and every operation the kernel
/// uses (add, mul, div, sqrt, floor, min/max, conversions) is exactly rounded in each set, so all
/// versions give the same bits (`every_kernel_matches_the_scalar_kernel_bit_for_bit`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Baseline x86-64 (SSE2) or the target's default: runs anywhere.
    Portable,
    /// AVX2: 8-lane vectors, `vroundps` for floor, gathers.
    Avx2,
    /// AVX-512 (F, BW, DQ, VL; x86-64-v4): 16-lane vectors and mask registers.
    Avx512,
}

impl Kernel {
    pub const ALL: [Kernel; 3] = [Kernel::Portable, Kernel::Avx2, Kernel::Avx512];

    /// Whether this CPU can run the version.
    pub fn is_supported(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => std::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                std::is_x86_feature_detected!("avx512f")
                    && std::is_x86_feature_detected!("avx512bw")
                    && std::is_x86_feature_detected!("avx512dq")
                    && std::is_x86_feature_detected!("avx512vl")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The default for a scenario, by measurement (docs/PERFORMANCE.md, an Intel Xeon with
    /// AVX-512, median of interleaved runs): in closed form AVX-512 where the CPU has it (1.27×
    /// AVX2 on one thread, level on two); with the explicit IRS sum AVX2 (AVX-512 ran at 0.78×
    /// there); portable where neither exists.
    pub fn best_for(sc: &crate::scenario::Scenario) -> Kernel {
        if sc.irs_explicit == 0 && Kernel::Avx512.is_supported() {
            Kernel::Avx512
        } else if Kernel::Avx2.is_supported() {
            Kernel::Avx2
        } else {
            Kernel::Portable
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
        }
    }
}

impl std::str::FromStr for Kernel {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Kernel> {
        let k = Kernel::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| anyhow::anyhow!("kernel = {s:?}: expected portable, avx2 or avx512"))?;
        if !k.is_supported() {
            anyhow::bail!("kernel = {s:?}: this CPU does not support it");
        }
        Ok(k)
    }
}

/// Below this many environments per thread, threading costs more than it saves.
const MIN_ENVS_PER_THREAD: usize = 1024;

/// The default worker count: every core.
pub fn all_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Threads worth using for `n` environments with at most `threads` workers (at least 1).
pub fn worker_threads(threads: usize, n: usize) -> usize {
    threads.min(n / MIN_ENVS_PER_THREAD).max(1)
}

impl CpuBackend {
    pub fn new(spec: BatchSpec) -> CpuBackend {
        let state = BatchState::new(&spec);
        let threads = all_cores();
        let kernel = Kernel::best_for(&spec.scenario);
        CpuBackend {
            spec,
            state,
            threads,
            kernel,
        }
    }

    /// Runs this version of the kernel (default: [`Kernel::best_for`] the scenario). Panics if
    /// the CPU lacks it (parse a user's choice with `str::parse`, which checks).
    pub fn with_kernel(mut self, kernel: Kernel) -> CpuBackend {
        assert!(kernel.is_supported(), "{kernel:?} not supported here");
        self.kernel = kernel;
        self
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

/// Runs the chunk with the chosen version of the kernel.
fn step_chunk(
    kernel: Kernel,
    spec: &BatchSpec,
    st: &mut BatchView<'_>,
    input: &StepInput,
    out: &mut OutputView<'_>,
    lo: usize,
) {
    match kernel {
        // SAFETY: `Kernel`s are only built for CPUs that support them (`with_kernel` asserts).
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => unsafe { step_chunk_avx512(spec, st, input, out, lo) },
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe { step_chunk_avx2(spec, st, input, out, lo) },
        _ => step_chunk_generic(spec, st, input, out, lo),
    }
}

/// One entry point per instruction set: the same generic kernel, compiled with its features.
macro_rules! kernel_for_features {
    ($name:ident, $features:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        fn $name(
            spec: &BatchSpec,
            st: &mut BatchView<'_>,
            input: &StepInput,
            out: &mut OutputView<'_>,
            lo: usize,
        ) {
            step_chunk_generic(spec, st, input, out, lo)
        }
    };
}
kernel_for_features!(step_chunk_avx2, "avx2");
kernel_for_features!(step_chunk_avx512, "avx512f,avx512bw,avx512dq,avx512vl");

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

    fn set_scenario(&mut self, i: usize, params: EnvParams, layout: &Layout) -> anyhow::Result<()> {
        self.spec.check_own_row(i, &params)?;
        self.spec.layouts.set_row(params.layout_id, layout);
        self.spec.params[i] = params;
        Ok(())
    }

    fn reset_env(&mut self, i: usize) -> anyhow::Result<[f32; OBS_DIM]> {
        let sp = &self.spec;
        let s = EnvState::initial(&sp.scenario, &sp.params[i]);
        self.state.store(i, &s);
        Ok(observe(&sp.scenario, &sp.layouts, &sp.params[i], &s))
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
        let threads = worker_threads(self.threads, n);
        let spec = &self.spec;
        let mut st = self.state.view();
        let mut ov = out.view();
        let kernel = self.kernel;
        if threads == 1 {
            step_chunk(kernel, spec, &mut st, input, &mut ov, 0);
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
                scope.spawn(move |_| {
                    step_chunk(kernel, spec, &mut s_head, input, &mut o_head, start)
                });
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
        format!("cpu ({} threads, {})", self.threads, self.kernel.name())
    }
}
