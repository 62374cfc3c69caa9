//! `airis._airis`: the Rust core of the Python package. One [`Batch`] owns a backend (CPU or
//! wgpu) of N environments and the step's output buffers; Python sees those buffers as numpy
//! arrays that view the Rust memory (no copy), created once and refreshed in place by every
//! `step`; `step(copy=True)` also returns new arrays of them, in memory recycled from earlier
//! steps' arrays once Python has dropped them ([`Pool`]). The Gymnasium and PettingZoo classes
//! are thin Python over this (`airis/__init__.py`).

use airis::backend::make_gpu_backend;
use airis::config::{BackendKind, Config};
use airis::env::cpu::CpuBackend;
use airis::env::dist::{Redraw, ScenarioDist};
use airis::env::episode::{max_episode_slots, max_episode_slots_at};
use airis::env::slot::observe;
use airis::env::{
    batch_bytes, BatchSpec, EnvParams, EnvState, EpisodeMetrics, LayoutTable, StepBackend,
    StepInput, StepOutput, ACT_DIM, COMM, OBS_DIM, TERM,
};
use airis::learn::action_head::ActionHead;
use airis::learn::features::{EnvInfo, Features};
use airis::scenario::{Layout, Scenario, MAX_GNS};
use numpy::ndarray::{ArrayView1, ArrayView2, ArrayViewD, ShapeBuilder};
use numpy::{
    Element, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyMemoryError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// When an env whose episode ended starts its next one (Gymnasium 1.x's `AutoresetMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Autoreset {
    /// The step that ends an episode returns the next episode's first observation (the end
    /// state's is `final_obs`): what the backends do.
    SameStep,
    /// The step that ends an episode returns the end state's observation; the next step ignores
    /// that env's action and returns the first observation of the next episode, reward 0.
    NextStep,
    /// The step that ends an episode returns the end state's observation; the env waits for a
    /// `reset` that names it.
    Disabled,
}

impl Autoreset {
    fn parse(s: &str) -> PyResult<Autoreset> {
        match s {
            "same_step" => Ok(Autoreset::SameStep),
            "next_step" => Ok(Autoreset::NextStep),
            "disabled" => Ok(Autoreset::Disabled),
            _ => Err(value_err(format!(
                "autoreset_mode = {s:?}: expected \"next_step\", \"same_step\" or \"disabled\""
            ))),
        }
    }
}

/// N environments of one config, stepped as one batch.
#[pyclass(module = "airis._airis")]
struct Batch {
    // `Send + Sync`: pyo3 shares the object between threads, and the step runs with the GIL
    // released.
    backend: Box<dyn StepBackend + Send + Sync>,
    scenario: Scenario,
    e_mmax: Vec<f32>,
    e_amax: Vec<f32>,
    n: usize,
    input: StepInput,
    // Never reallocated after construction: the numpy views point into these buffers.
    out: StepOutput,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    config_toml: String,
    backend_name: String,
    max_episode_slots: u64,
    autoreset: Autoreset,
    head: ActionHead,
    features: Features,
    /// Envs whose episode ended in the last step and that the backend has already put at the
    /// start of the next one, while `obs` still shows the end state (NEXT_STEP, DISABLED);
    /// `pending_list` holds the same envs in order, `first_obs` their next first observation.
    pending: Vec<bool>,
    pending_list: Vec<usize>,
    first_obs: Vec<[f32; OBS_DIM]>,
    /// The slot index of each env's next and terminal observation, which `scenario_clock` reads
    /// (kept here and refilled only under those features; 0 and unread otherwise).
    next_slots: Vec<u32>,
    term_slots: Vec<u32>,
    /// With `[env_dist]`: each env's next scenario, drawn when its episode ends (as `airis
    /// train` draws them, from the same streams under the same seed).
    redraw: Option<Redraw>,
    /// The envs whose episode ended in the last step (where `terminated`), in order.
    done_list: Vec<usize>,
    /// N + 1 slots for the branch-free gathering of `done_list`.
    scratch: Vec<usize>,
    /// The memory of the arrays `step(copy=True)` returned, back from Python.
    pool: Arc<Pool>,
}

/// One of the arrays that `step(copy=True)` returns (what its memory holds).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// (N, OBS_DIM) float32.
    Obs,
    /// (N,) float32.
    Reward,
    RewardOption,
    Rate,
    /// (N,) uint32.
    Valid,
    Option_,
    PrevOption,
    /// (N,) bool: `terminated` (and the masks of the infos, copies of it).
    Bools,
    Truncated,
    Returning,
    /// (N, EPISODE_WORDS) uint32, 0 outside `terminated`.
    Episode,
    /// (N, OBS_DIM) float32, 0 outside `terminated`.
    FinalObs,
}

/// 4-byte words of one [`EpisodeMetrics`] record.
const EPISODE_WORDS: usize = std::mem::size_of::<EpisodeMetrics>() / 4;

impl Kind {
    /// u32 words of the array's memory for `n` envs.
    fn words(self, n: usize) -> usize {
        use Kind::*;
        match self {
            Obs | FinalObs => n * OBS_DIM,
            Episode => n * EPISODE_WORDS,
            Reward | RewardOption | Rate | Valid | Option_ | PrevOption => n,
            Bools | Truncated | Returning => n.div_ceil(4),
        }
    }
}

/// Memory of arrays that `step(copy=True)` returned and Python has dropped (every array and
/// view of it), kept for the next steps: a fresh allocation of megabytes is paged in by the
/// kernel at every step (a page fault per 4 KiB), recycled memory is already there. At most
/// [`POOL_CAP`] buffers are kept; memory beyond that is freed.
#[derive(Default)]
struct Pool {
    free: Mutex<Vec<Vec<u32>>>,
}

/// Buffers a [`Pool`] keeps: two steps' worth, so that a loop that holds one step's arrays
/// while it takes the next step's reuses memory.
const POOL_CAP: usize = 28;

impl Pool {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Vec<u32>>> {
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A buffer of `words` words (its content arbitrary).
    fn take(&self, words: usize) -> Vec<u32> {
        let mut free = self.lock();
        match free.iter().position(|v| v.len() == words) {
            Some(i) => free.swap_remove(i),
            None => {
                drop(free);
                vec![0; words]
            }
        }
    }

    fn give(&self, v: Vec<u32>) {
        let mut free = self.lock();
        if free.len() < POOL_CAP && !v.is_empty() {
            free.push(v);
        }
    }
}

/// The owner (numpy `base`) of an array that `step(copy=True)` returned: its memory goes back
/// to the pool when Python drops the last array that views it.
#[pyclass(module = "airis._airis", frozen)]
struct PooledBuffer {
    // Written only before the arrays exist, read and written by numpy afterwards (through the
    // pointer taken from it), never touched here again but to be moved back into the pool.
    words: Vec<u32>,
    pool: Arc<Pool>,
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        self.pool.give(std::mem::take(&mut self.words));
    }
}

/// The copies of `step(copy=True)` into `bufs` (one per kind, [`Kind::words`] long): the
/// outputs copied, `Episode` and `FinalObs` zeroed but for the envs in `done`. On rayon's pool
/// where N is large (one buffer a task: they are independent).
fn fill_copies(
    kinds: &[Kind],
    bufs: &mut [Vec<u32>],
    out: &StepOutput,
    term: &[bool],
    truncated: &[bool],
    done: &[usize],
) {
    fn words<T: bytemuck::Pod>(x: &[T]) -> &[u32] {
        bytemuck::cast_slice(x)
    }
    fn bools(x: &[bool]) -> &[u8] {
        // SAFETY: a bool is one byte, 0 or 1.
        unsafe { std::slice::from_raw_parts(x.as_ptr().cast::<u8>(), x.len()) }
    }
    let fill = |k: Kind, buf: &mut Vec<u32>| {
        use Kind::*;
        let n = term.len();
        match k {
            Obs => stream_into(buf, Some(words(&out.obs))),
            Reward => buf.copy_from_slice(words(&out.reward)),
            RewardOption => buf.copy_from_slice(words(&out.reward_option)),
            Rate => buf.copy_from_slice(words(&out.rate)),
            Valid => buf.copy_from_slice(&out.valid),
            Option_ => buf.copy_from_slice(&out.option),
            PrevOption => buf.copy_from_slice(&out.prev_option),
            Bools | Truncated | Returning => {
                let src = match k {
                    Bools => term,
                    Truncated => truncated,
                    _ => &out.returning,
                };
                bytemuck::cast_slice_mut::<u32, u8>(buf)[..n].copy_from_slice(bools(src));
            }
            Episode => {
                stream_into(buf, None);
                for &i in done {
                    buf[i * EPISODE_WORDS..(i + 1) * EPISODE_WORDS]
                        .copy_from_slice(words(std::slice::from_ref(&out.episode[i])));
                }
            }
            FinalObs => {
                stream_into(buf, None);
                for &i in done {
                    buf[i * OBS_DIM..(i + 1) * OBS_DIM]
                        .copy_from_slice(words(&out.terminal_obs[i]));
                }
            }
        }
    };
    if par_chunk(term.len()) >= term.len() {
        for (&k, b) in kinds.iter().zip(bufs.iter_mut()) {
            fill(k, b);
        }
    } else {
        use rayon::prelude::*;
        kinds
            .par_iter()
            .zip(bufs.par_iter_mut())
            .for_each(|(&k, b)| fill(k, b));
    }
}

/// `src` copied into `dst` (as long), or `dst` zeroed where `src` is None, with non-temporal
/// stores on x86_64: the step's copies go to memory that was last written two steps ago (out
/// of the caches), and a streaming store skips reading each line in before writing it (a plain
/// copy moves a third more memory, a plain fill twice as much).
fn stream_into(dst: &mut [u32], src: Option<&[u32]>) {
    // The unsafe loads below rely on it.
    if let Some(s) = src {
        assert_eq!(
            s.len(),
            dst.len(),
            "stream_into: source and destination lengths"
        );
    }
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{
            __m128i, _mm_loadu_si128, _mm_setzero_si128, _mm_sfence, _mm_stream_si128,
        };
        // Plain stores up to the first 16-byte boundary and after the last one.
        let head = dst.as_ptr().align_offset(16).min(dst.len());
        let body = (dst.len() - head) / 4 * 4;
        let plain = |d: &mut [u32], at: usize| match src {
            Some(s) => d.copy_from_slice(&s[at..at + d.len()]),
            None => d.fill(0),
        };
        let (h, rest) = dst.split_at_mut(head);
        plain(h, 0);
        let (b, t) = rest.split_at_mut(body);
        plain(t, head + body);
        let d = b.as_mut_ptr().cast::<__m128i>();
        // SAFETY: `d` is 16-byte aligned and holds `body / 4` vectors, as `src` (at `head`)
        // does where it is given (the same length as `dst`); SSE2 is baseline on x86_64.
        unsafe {
            match src {
                Some(s) => {
                    let s = s.as_ptr().add(head).cast::<__m128i>();
                    for k in 0..body / 4 {
                        _mm_stream_si128(d.add(k), _mm_loadu_si128(s.add(k)));
                    }
                }
                None => {
                    let z = _mm_setzero_si128();
                    for k in 0..body / 4 {
                        _mm_stream_si128(d.add(k), z);
                    }
                }
            }
            // The streaming stores are ordered before the plain ones that follow.
            _mm_sfence();
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    match src {
        Some(s) => dst.copy_from_slice(s),
        None => dst.fill(0),
    }
}

/// `words` (filled by [`fill_copies`]) as the numpy array of kind `k`, owned by a
/// [`PooledBuffer`] that gives the memory back to `pool` when Python drops it.
fn pooled_array<'py>(
    py: Python<'py>,
    pool: &Arc<Pool>,
    k: Kind,
    mut words: Vec<u32>,
    n: usize,
) -> PyResult<Bound<'py, PyAny>> {
    use Kind::*;
    let p = words.as_mut_ptr();
    let owner = Bound::new(
        py,
        PooledBuffer {
            words,
            pool: pool.clone(),
        },
    )?
    .into_any();
    /// # Safety
    /// `p` points to `n` elements of `T` owned by `owner`.
    unsafe fn one<'py, T: Element>(
        p: *mut u32,
        n: usize,
        owner: Bound<'py, PyAny>,
    ) -> Bound<'py, PyAny> {
        let v = unsafe { ArrayView1::from_shape_ptr((n,), p.cast::<T>()) };
        unsafe { PyArray1::borrow_from_array(&v, owner) }.into_any()
    }
    /// # Safety
    /// `p` points to `n * w` elements of `T` owned by `owner`.
    unsafe fn rows<'py, T: Element>(
        p: *mut u32,
        n: usize,
        w: usize,
        owner: Bound<'py, PyAny>,
    ) -> Bound<'py, PyAny> {
        let v = unsafe { ArrayView2::from_shape_ptr((n, w), p.cast::<T>()) };
        unsafe { PyArray2::borrow_from_array(&v, owner) }.into_any()
    }
    // SAFETY: `p` points to `k.words(n)` words owned by `owner`, which the array keeps alive
    // (its base) and which nothing else reads or writes until it is dropped; every shape below
    // fits in those words (a bool is a byte, 4 to a word).
    unsafe {
        Ok(match k {
            Obs | FinalObs => rows::<f32>(p, n, OBS_DIM, owner),
            Episode => rows::<u32>(p, n, EPISODE_WORDS, owner),
            Reward | RewardOption | Rate => one::<f32>(p, n, owner),
            Valid | Option_ | PrevOption => one::<u32>(p, n, owner),
            Bools | Truncated | Returning => one::<bool>(p, n, owner),
        })
    }
}

/// Host bytes per env that this crate adds to the backend's [`batch_bytes`]: the flags, the
/// first observations of the autoreset modes and the lists of envs (pending, ended, scratch).
const PY_BYTES_PER_ENV: u128 =
    (3 * std::mem::size_of::<bool>() + 3 * std::mem::size_of::<usize>() + 4 * OBS_DIM) as u128;

/// Refuses (before anything is allocated) a batch that cannot fit in this machine's available
/// memory, with the CLI's message (`MemAvailable` of /proc/meminfo, where there is one).
fn ensure_batch_fits(n: usize) -> PyResult<()> {
    let need = batch_bytes(n, false) + n as u128 * PY_BYTES_PER_ENV;
    let avail = airis::env::available_memory();
    // Without /proc/meminfo, at least what no address space holds.
    let avail_or_max = avail.unwrap_or(isize::MAX as u128);
    if need > avail_or_max {
        let gib = |b: u128| b as f64 / (1u64 << 30) as f64;
        return Err(PyMemoryError::new_err(format!(
            "num_envs = {n}: a batch this large needs at least {need} bytes ({:.1} GiB) of host \
             memory; {avail_or_max} bytes ({:.1} GiB) are available",
            gib(need),
            gib(avail_or_max)
        )));
    }
    Ok(())
}

/// A numpy shape as Python prints it: `(8,)`, `(8, 1)`.
fn py_shape(s: &[usize]) -> String {
    match s {
        [a] => format!("({a},)"),
        _ => format!(
            "({})",
            s.iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The dtype of a numpy array as numpy names it (`float32`), or the Python type's name.
fn dtype_name(x: &Bound<'_, PyAny>) -> String {
    match x.cast::<PyUntypedArray>() {
        Ok(a) => a
            .dtype()
            .str()
            .map(|s| s.to_string())
            .unwrap_or_else(|_| "?".into()),
        Err(_) => x
            .get_type()
            .name()
            .map(|s| s.to_string())
            .unwrap_or_else(|_| "?".into()),
    }
}

/// Rows per chunk of a parallel O(N) pass over the envs: one chunk per thread of rayon's pool
/// (the one the CPU backend steps on), none under [`PAR_MIN_ROWS`].
fn par_chunk(n: usize) -> usize {
    n.div_ceil(rayon::current_num_threads()).max(PAR_MIN_ROWS)
}

/// Below this many rows a pass runs on the caller's thread: handing work to the pool costs
/// more than the pass.
const PAR_MIN_ROWS: usize = 16384;

/// `f(first_row, dst_chunk, src_chunk)` over matching chunks of `dst` (rows) and `src`
/// (`width` elements a row), on rayon's pool where N is large, else on the caller's thread.
fn par_rows<D: Send, S: Sync>(
    dst: &mut [D],
    src: &[S],
    width: usize,
    f: impl Fn(usize, &mut [D], &[S]) + Sync,
) {
    use rayon::prelude::*;
    let ch = par_chunk(dst.len());
    if ch >= dst.len() {
        return f(0, dst, src);
    }
    dst.par_chunks_mut(ch)
        .zip(src.par_chunks(ch * width))
        .enumerate()
        .for_each(|(c, (d, s))| f(c * ch, d, s));
}

/// `f(first_row, chunk)` over chunks of `dst`, as [`par_rows`].
fn par_each<D: Send>(dst: &mut [D], f: impl Fn(usize, &mut [D]) + Sync) {
    use rayon::prelude::*;
    let ch = par_chunk(dst.len());
    if ch >= dst.len() {
        return f(0, dst);
    }
    dst.par_chunks_mut(ch)
        .enumerate()
        .for_each(|(c, d)| f(c * ch, d));
}

/// An option value as an integer in {CHARGE, COMM, TERM}.
trait OptionValue: Element + Copy + Send + Sync + std::fmt::Display {
    /// The value as u32 (meaningful where [`Self::is_option`]).
    fn raw(self) -> u32;
    fn is_option(self) -> bool;
}

macro_rules! int_option {
    ($($t:ty),*) => {$(
        impl OptionValue for $t {
            #[inline(always)]
            fn raw(self) -> u32 {
                self as u32
            }
            #[inline(always)]
            fn is_option(self) -> bool {
                // Negative values wrap to huge ones.
                (self as i64 as u64) <= TERM as u64
            }
        }
    )*};
}
int_option!(u8, u16, u32, u64, i8, i16, i32, i64);

macro_rules! float_option {
    ($($t:ty),*) => {$(
        impl OptionValue for $t {
            #[inline(always)]
            fn raw(self) -> u32 {
                self as u32
            }
            #[inline(always)]
            fn is_option(self) -> bool {
                // Exact integers only: 1.0 is COMM, 0.5 and NaN are refused.
                self == 0.0 || self == 1.0 || self == 2.0
            }
        }
    )*};
}
float_option!(f32, f64);

/// Options of shape (N,) or (N, 1) into `dst`; refused (naming the first bad entry) otherwise.
fn read_options<T: OptionValue>(v: ArrayViewD<'_, T>, dst: &mut [u32]) -> PyResult<()> {
    let n = dst.len();
    if !(v.shape() == [n] || v.shape() == [n, 1]) {
        return Err(value_err(format!(
            "option: shape {}, expected ({n},) or ({n}, 1)",
            py_shape(v.shape())
        )));
    }
    let bad = |i: usize, x: T| {
        value_err(format!(
            "option[{i}] = {x}: expected 0 (CHARGE), 1 (COMM) or 2 (TERM)"
        ))
    };
    let first_bad = |i0: usize, it: &mut dyn Iterator<Item = T>| {
        it.enumerate()
            .find(|&(_, x)| !x.is_option())
            .map(|(i, x)| (i0 + i, x))
    };
    match v.as_slice() {
        Some(s) => {
            // Branch-free (it vectorises); the first bad entry is looked for only if any.
            let mut ok = true;
            for (d, &x) in dst.iter_mut().zip(s) {
                *d = x.raw();
                ok &= x.is_option();
            }
            if !ok {
                if let Some((i, x)) = first_bad(0, &mut s.iter().copied()) {
                    return Err(bad(i, x));
                }
            }
        }
        None => {
            if let Some((i, x)) = first_bad(0, &mut v.iter().copied()) {
                return Err(bad(i, x));
            }
            for (d, &x) in dst.iter_mut().zip(v.iter()) {
                *d = x.raw();
            }
        }
    }
    Ok(())
}

/// Both actors' arrays into the action rows: one pass writing whole rows where both are
/// contiguous float32 of the right shapes (what a policy gives), else [`write_actor`] for
/// each (any other dtype or layout, and the refusals).
fn write_actors(
    muav: &Bound<'_, PyAny>,
    auav: &Bound<'_, PyAny>,
    dst: &mut [[f32; ACT_DIM]],
) -> PyResult<()> {
    let n = dst.len();
    if let (Ok(m), Ok(a)) = (
        muav.extract::<PyReadonlyArrayDyn<'_, f32>>(),
        auav.extract::<PyReadonlyArrayDyn<'_, f32>>(),
    ) {
        let (m, a) = (m.as_array(), a.as_array());
        if let (Some(ms), Some(as_), true, true) = (
            m.as_slice(),
            a.as_slice(),
            m.shape() == [n, 3],
            a.shape() == [n, 2],
        ) {
            for ((d, m), a) in dst
                .iter_mut()
                .zip(ms.chunks_exact(3))
                .zip(as_.chunks_exact(2))
            {
                *d = [m[0], m[1], m[2], a[0], a[1]];
            }
            return Ok(());
        }
    }
    write_actor::<3>(muav, "muav", dst, 0)?;
    write_actor::<2>(auav, "auav", dst, 3)
}

/// An actor's (N, W) float32 or float64 array into components `at..at + W` of each env's
/// action row.
fn write_actor<const W: usize>(
    x: &Bound<'_, PyAny>,
    name: &str,
    dst: &mut [[f32; ACT_DIM]],
    at: usize,
) -> PyResult<()> {
    fn rows<T: Element + Copy + Into<f64>, const W: usize>(
        v: ArrayViewD<'_, T>,
        name: &str,
        dst: &mut [[f32; ACT_DIM]],
        at: usize,
    ) -> PyResult<()> {
        let n = dst.len();
        if v.shape() != [n, W] {
            return Err(value_err(format!(
                "{name}: shape {}, expected ({n}, {W})",
                py_shape(v.shape())
            )));
        }
        match v.as_slice() {
            Some(s) => {
                for (d, r) in dst.iter_mut().zip(s.chunks_exact(W)) {
                    for k in 0..W {
                        d[at + k] = r[k].into() as f32;
                    }
                }
            }
            None => {
                for (i, d) in dst.iter_mut().enumerate() {
                    for k in 0..W {
                        d[at + k] = v[[i, k]].into() as f32;
                    }
                }
            }
        }
        Ok(())
    }
    if let Ok(a) = x.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        return rows::<f32, W>(a.as_array(), name, dst, at);
    }
    if let Ok(a) = x.extract::<PyReadonlyArrayDyn<'_, f64>>() {
        return rows::<f64, W>(a.as_array(), name, dst, at);
    }
    Err(PyTypeError::new_err(format!(
        "{name}: dtype {}, expected float32 (or float64)",
        dtype_name(x)
    )))
}

fn value_err(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

/// A per-environment value checked by the config's own rule for `key`, so that a bad E_Mmax is
/// refused with the rule the CLI applies to `--set scenario.e_mmax=…`.
fn check_with_config(
    file: Option<&PathBuf>,
    sets: &[String],
    extra: &[String],
    what: &str,
) -> PyResult<()> {
    let mut all = sets.to_vec();
    all.extend_from_slice(extra);
    Config::load(file.map(|p| p.as_path()), &all)
        .map(|_| ())
        .map_err(|e| value_err(format!("{what}: {}", reason_with_key(&e))))
}

/// A config error without its source (the per-env argument names it instead).
fn reason_with_key(e: &airis::config::ConfigError) -> String {
    if e.key.is_empty() {
        e.reason.clone()
    } else {
        format!("{} = {}: {}", e.key, e.value, e.reason)
    }
}

fn toml_points(points: &[[f64; 2]]) -> String {
    let p: Vec<String> = points
        .iter()
        .map(|q| format!("[{}, {}]", toml_f64(q[0]), toml_f64(q[1])))
        .collect();
    format!("[{}]", p.join(", "))
}

/// A float as a TOML literal: TOML spells NaN `nan` (Rust's `NaN` is no TOML value, so a NaN
/// was refused as "wrong type" instead of "must be a finite number").
fn toml_f64(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else {
        format!("{x:?}")
    }
}

/// A numpy array of `n` elements that views `ptr` (stride in elements) and keeps `owner` alive.
///
/// # Safety
/// `ptr` must point into a buffer owned by `owner` that is never reallocated or freed while
/// `owner` lives, with `n` elements at the given stride.
unsafe fn view1<'py, T: Element>(
    owner: &Bound<'py, Batch>,
    ptr: *const T,
    n: usize,
    stride: usize,
) -> Bound<'py, PyArray1<T>> {
    let v = unsafe { ArrayView1::from_shape_ptr((n,).strides((stride,)), ptr) };
    unsafe { PyArray1::borrow_from_array(&v, owner.clone().into_any()) }
}

/// As [`view1`], for an `n × OBS_DIM` row-major block.
unsafe fn view_obs<'py>(
    owner: &Bound<'py, Batch>,
    rows: &[[f32; OBS_DIM]],
) -> Bound<'py, PyArray2<f32>> {
    let v = unsafe { ArrayView2::from_shape_ptr((rows.len(), OBS_DIM), rows.as_ptr().cast()) };
    unsafe { PyArray2::borrow_from_array(&v, owner.clone().into_any()) }
}

#[pymethods]
impl Batch {
    /// `config`: a TOML path or None (the embedded default); `sets`: "section.key=value"
    /// overrides; `e_mmax`/`e_amax`: per-env batteries [J] or None (the config's);
    /// `layouts`: GN layouts, each a (K, 2) array [m], with `layout_index` (N,) naming each env's
    /// layout, or None (the config's layout for all); `autoreset`: "next_step", "same_step" or
    /// "disabled"; `action_head`, `features`: as `train.action_head` / `train.features`.
    #[new]
    #[pyo3(signature = (num_envs, config=None, sets=Vec::new(), backend="cpu", seed=0, e_mmax=None, e_amax=None, layouts=None, layout_index=None, autoreset="next_step", action_head="polar", features="paper"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        num_envs: usize,
        config: Option<PathBuf>,
        sets: Vec<String>,
        backend: &str,
        seed: u64,
        e_mmax: Option<PyReadonlyArray1<f64>>,
        e_amax: Option<PyReadonlyArray1<f64>>,
        layouts: Option<Vec<PyReadonlyArray2<f64>>>,
        layout_index: Option<PyReadonlyArray1<i64>>,
        autoreset: &str,
        action_head: &str,
        features: &str,
    ) -> PyResult<Batch> {
        if num_envs == 0 {
            return Err(value_err("num_envs = 0: must be at least 1"));
        }
        let autoreset = Autoreset::parse(autoreset)?;
        let head: ActionHead = action_head
            .parse()
            .map_err(|e: String| value_err(format!("action_head = {action_head:?}: {e}")))?;
        let features: Features = features
            .parse()
            .map_err(|e: String| value_err(format!("features = {features:?}: {e}")))?;
        // Before any per-env buffer: a batch that cannot fit is refused, not aborted on.
        ensure_batch_fits(num_envs)?;
        let cfg = Config::load(config.as_deref(), &sets).map_err(value_err)?;
        let dist = ScenarioDist::of(&cfg);
        if dist.is_some()
            && (e_mmax.is_some() || e_amax.is_some() || layouts.is_some() || layout_index.is_some())
        {
            // Two sources of the scenarios: say so rather than fly one of them.
            return Err(value_err(
                "env_dist.enabled = true draws each env's scenario at every reset: e_mmax=, \
                 e_amax=, layouts= and layout_index= conflict with it",
            ));
        }
        let kind: BackendKind = backend
            .parse()
            .map_err(|e: String| value_err(format!("backend: {e}")))?;
        let scenario = Scenario::from_config(&cfg);
        let station = [
            cfg.scenario.station[0] as f32,
            cfg.scenario.station[1] as f32,
        ];

        let per_env = |a: &Option<PyReadonlyArray1<f64>>, name: &str, default: f64| match a {
            None => Ok(vec![default; num_envs]),
            Some(a) => {
                let v = a.as_array();
                if v.len() != num_envs {
                    return Err(value_err(format!(
                        "{name}: shape ({},), expected ({num_envs},)",
                        v.len()
                    )));
                }
                Ok(v.to_vec())
            }
        };
        let em = per_env(&e_mmax, "e_mmax", cfg.scenario.e_mmax)?;
        let ea = per_env(&e_amax, "e_amax", cfg.scenario.e_amax)?;
        // Each distinct battery pair through the config's rules (they relate the two budgets).
        let mut pairs: BTreeMap<(u64, u64), usize> = BTreeMap::new();
        for i in 0..num_envs {
            pairs.entry((em[i].to_bits(), ea[i].to_bits())).or_insert(i);
        }
        if e_mmax.is_some() || e_amax.is_some() {
            for (&(m, a), &i) in &pairs {
                let (m, a) = (f64::from_bits(m), f64::from_bits(a));
                check_with_config(
                    config.as_ref(),
                    &sets,
                    &[
                        format!("scenario.e_mmax={}", toml_f64(m)),
                        format!("scenario.e_amax={}", toml_f64(a)),
                    ],
                    &format!("env {i} (e_mmax[{i}] = {m}, e_amax[{i}] = {a})"),
                )?;
            }
        }

        let (table, index) = match (&layouts, &layout_index) {
            (None, None) => (vec![Layout::from_config(&cfg)], vec![0u32; num_envs]),
            (None, Some(_)) => return Err(value_err("layout_index given without layouts")),
            (Some(ls), idx) => {
                if ls.is_empty() {
                    return Err(value_err("layouts: empty list"));
                }
                let mut table = Vec::with_capacity(ls.len());
                for (j, l) in ls.iter().enumerate() {
                    let v = l.as_array();
                    if v.ncols() != 2 || v.nrows() == 0 || v.nrows() > MAX_GNS {
                        return Err(value_err(format!(
                            "layouts[{j}]: shape ({}, {}), expected (K, 2) with 1 <= K <= {MAX_GNS}",
                            v.nrows(),
                            v.ncols()
                        )));
                    }
                    let pts: Vec<[f64; 2]> = v.rows().into_iter().map(|r| [r[0], r[1]]).collect();
                    check_with_config(
                        config.as_ref(),
                        &sets,
                        &[
                            format!("scenario.k={}", pts.len()),
                            format!("scenario.gn_layout={}", toml_points(&pts)),
                        ],
                        &format!("layouts[{j}]"),
                    )?;
                    let pts32 = pts.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
                    table.push(Layout::new(pts32, station));
                }
                let index = match idx {
                    None if ls.len() == 1 => vec![0u32; num_envs],
                    None => {
                        return Err(value_err(format!(
                            "layouts: {} layouts given, layout_index (N,) must say which env flies which",
                            ls.len()
                        )))
                    }
                    Some(ix) => {
                        let v = ix.as_array();
                        if v.len() != num_envs {
                            return Err(value_err(format!(
                                "layout_index: shape ({},), expected ({num_envs},)",
                                v.len()
                            )));
                        }
                        let mut out = Vec::with_capacity(num_envs);
                        for (i, &x) in v.iter().enumerate() {
                            if x < 0 || x as usize >= ls.len() {
                                return Err(value_err(format!(
                                    "layout_index[{i}] = {x}: expected 0..{}",
                                    ls.len()
                                )));
                            }
                            out.push(x as u32);
                        }
                        out
                    }
                };
                (table, index)
            }
        };

        let params: Vec<EnvParams> = (0..num_envs)
            .map(|i| EnvParams {
                e_mmax: em[i] as f32,
                e_amax: ea[i] as f32,
                layout_id: index[i],
                _pad: 0,
            })
            .collect();
        let spec = BatchSpec {
            scenario,
            layouts: LayoutTable::new(&table),
            params,
            seed,
        };
        // With a distribution: env i's first draw, as `airis train` builds its batch.
        let (spec, max_slots) = match &dist {
            Some(d) => {
                let spec = d.spec(&cfg, num_envs, seed).0;
                let slots = max_episode_slots_at(&spec.scenario, d.battery_max());
                (spec, slots)
            }
            None => {
                let slots = max_episode_slots(&spec);
                (spec, slots)
            }
        };
        let e_mmax: Vec<f32> = spec.params.iter().map(|p| p.e_mmax).collect();
        let e_amax: Vec<f32> = spec.params.iter().map(|p| p.e_amax).collect();
        let backend =
            match make_gpu_backend(kind, &spec).map_err(|e| value_err(format!("{e:#}")))? {
                Some(g) => Box::new(g) as Box<dyn StepBackend + Send + Sync>,
                None => Box::new(CpuBackend::new(spec)),
            };
        let mut b = Batch {
            backend_name: String::new(),
            backend,
            scenario,
            e_mmax,
            e_amax,
            n: num_envs,
            input: StepInput::new(num_envs),
            out: StepOutput::new(num_envs, false),
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            config_toml: cfg.to_toml(),
            max_episode_slots: max_slots,
            autoreset,
            head,
            features,
            pending: vec![false; num_envs],
            pending_list: Vec::new(),
            first_obs: vec![[0.0; OBS_DIM]; num_envs],
            next_slots: vec![0; num_envs],
            term_slots: vec![0; num_envs],
            redraw: dist.map(|d| Redraw::new(d, num_envs, seed)),
            done_list: Vec::new(),
            scratch: vec![0; num_envs + 1],
            pool: Arc::new(Pool::default()),
        };
        b.backend_name = b.backend.name();
        b.reset_all()?;
        Ok(b)
    }

    /// Every env to the start of an episode; the observation buffer holds the first
    /// observations afterwards.
    fn reset(&mut self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| self.reset_all())
    }

    /// The envs where `mask` (N,) is true to the start of an episode, the others as they are
    /// (Gymnasium's `options={"reset_mask": mask}`).
    fn reset_envs(&mut self, py: Python<'_>, mask: PyReadonlyArray1<bool>) -> PyResult<()> {
        let m = mask.as_array();
        if m.len() != self.n {
            return Err(value_err(format!(
                "reset_mask: shape ({},), expected ({},)",
                m.len(),
                self.n
            )));
        }
        let mut restart = Vec::new();
        for (i, &r) in m.iter().enumerate() {
            if !r {
                continue;
            }
            if self.pending[i] {
                // Already at the start of its next episode in the backend.
                self.out.obs[i] = self.first_obs[i];
                self.pending[i] = false;
            } else {
                restart.push(i);
            }
            self.terminated[i] = false;
            self.out.prev_option[i] = COMM;
            self.out.returning[i] = false;
        }
        self.pending_list.retain(|&i| !m[i]);
        py.detach(|| self.restart(&restart))?;
        let spec = self.backend.spec();
        for &i in &restart {
            let s0 = EnvState::initial(&spec.scenario, &spec.params[i]);
            let mut o = observe(&spec.scenario, &spec.layouts, &spec.params[i], &s0);
            self.features
                .apply(&mut o, &airis::learn::features::EnvInfo::of(spec, i, 0));
            self.out.obs[i] = o;
        }
        Ok(())
    }

    /// One slot of every env. `options` (N,) or (N, 1), any integer dtype or floats with
    /// integer values, in {0 CHARGE, 1 COMM, 2 TERM}; `muav` (N, 3) and `auav` (N, 2) float32
    /// or float64, in [-1, 1] (`physical = False`: the actors' tanh outputs, mapped by the
    /// action head, MODEL.md §4.4 for the default) or in physical units (v [m/s], azimuth [rad],
    /// p_t [W]). Non-finite components become 0 and are counted in the episode's `nonfinite`;
    /// they never reach the state. Refused input changes nothing. The GIL is released while
    /// the batch steps.
    ///
    /// `copy = False` returns None (the views of `views()` hold the step's outputs); `copy =
    /// True` returns new arrays that nothing else sees or rewrites: (obs, reward, terminated,
    /// truncated, reward_option, rate, valid, option, prev_option, returning, terminated,
    /// episode_rows) and in SAME_STEP also (final_obs, terminated). The rows of
    /// `episode_rows` and `final_obs` outside `terminated` are 0. Their memory is recycled
    /// once Python has dropped every array (and view) of it, so that a loop that drops what
    /// it was given does not page in fresh memory every step.
    #[pyo3(signature = (options, muav, auav, physical=false, copy=false))]
    fn step<'py>(
        slf: &Bound<'py, Self>,
        options: &Bound<'py, PyAny>,
        muav: &Bound<'py, PyAny>,
        auav: &Bound<'py, PyAny>,
        physical: bool,
        copy: bool,
    ) -> PyResult<Option<Bound<'py, PyTuple>>> {
        let py = slf.py();
        let mut b = slf.try_borrow_mut()?;
        b.step_into(py, options, muav, auav, physical, copy)?;
        if !copy {
            return Ok(None);
        }
        let b = &mut *b;
        let kinds = b.copy_kinds();
        let mut bufs: Vec<Vec<u32>> = kinds.iter().map(|k| b.pool.take(k.words(b.n))).collect();
        let (out, term, trunc, done) = (&b.out, &b.terminated, &b.truncated, &b.done_list);
        py.detach(|| fill_copies(&kinds, &mut bufs, out, term, trunc, done));
        let n = b.n;
        let mut items: Vec<Bound<'py, PyAny>> = Vec::with_capacity(kinds.len());
        for (k, words) in kinds.iter().zip(bufs) {
            items.push(pooled_array(py, &b.pool, *k, words, n)?);
        }
        Ok(Some(PyTuple::new(py, items)?))
    }

    /// Zero-copy views of the step's buffers, keyed by name (created once; every step rewrites
    /// them in place). `episode_*` and `final_obs` are meaningful where `terminated` is true.
    fn views<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let d = pyo3::types::PyDict::new(slf.py());
        let b = slf.borrow();
        let n = b.n;
        let out = &b.out;
        // SAFETY: every buffer belongs to `out`/`b`, sized once for n envs and never
        // reallocated; each view holds a reference to `slf`, which owns them.
        unsafe {
            d.set_item("obs", view_obs(slf, &out.obs))?;
            d.set_item("final_obs", view_obs(slf, &out.terminal_obs))?;
            d.set_item("reward", view1(slf, out.reward.as_ptr(), n, 1))?;
            d.set_item(
                "reward_option",
                view1(slf, out.reward_option.as_ptr(), n, 1),
            )?;
            d.set_item("rate", view1(slf, out.rate.as_ptr(), n, 1))?;
            d.set_item("valid", view1(slf, out.valid.as_ptr(), n, 1))?;
            d.set_item("option", view1(slf, out.option.as_ptr(), n, 1))?;
            d.set_item("prev_option", view1(slf, out.prev_option.as_ptr(), n, 1))?;
            d.set_item("returning", view1(slf, out.returning.as_ptr(), n, 1))?;
            d.set_item("terminated", view1(slf, b.terminated.as_ptr(), n, 1))?;
            d.set_item("truncated", view1(slf, b.truncated.as_ptr(), n, 1))?;
            // One strided view per metric: every field of EpisodeMetrics is 4 bytes.
            let stride = std::mem::size_of::<EpisodeMetrics>() / 4;
            let base = out.episode.as_ptr() as *const u8;
            macro_rules! metric {
                ($($f:ident: $t:ty),*) => {$(
                    let p = base.add(std::mem::offset_of!(EpisodeMetrics, $f)) as *const $t;
                    d.set_item(concat!("episode_", stringify!($f)), view1(slf, p, n, stride))?;
                )*};
            }
            metric!(n_tau: u32, charges: u32, crashed: u32, cross_border: u32, invalid: u32,
                    nonfinite: u32, e_m: f32, e_a: f32, throughput: f32, e_mmax: f32, e_amax: f32,
                    guarded: u32);
            // The whole record as (N, words) u32, for one contiguous copy (`copy=True`).
            let rows = ArrayView2::from_shape_ptr((n, stride), base as *const u32);
            d.set_item(
                "episode_rows",
                PyArray2::borrow_from_array(&rows, slf.clone().into_any()),
            )?;
        }
        Ok(d)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n
    }

    /// The resolved config as TOML (what a run should record to be reproduced).
    #[getter]
    fn config_toml(&self) -> &str {
        &self.config_toml
    }

    /// `"cpu (T threads, KERNEL)"` or `"gpu: <adapter>"`.
    #[getter]
    fn backend(&self) -> &str {
        &self.backend_name
    }

    /// Slots within which every episode ends (MODEL.md §3.8); a wrapper that runs longer has a bug.
    #[getter]
    fn max_episode_slots(&self) -> u64 {
        self.max_episode_slots
    }

    /// (v_max [m/s], p_tmax [W]): the physical ranges the unit actions map onto.
    #[getter]
    fn action_scale(&self) -> (f32, f32) {
        (self.scenario.v_max, self.scenario.p_tmax)
    }

    /// Each env's (E_Mmax, E_Amax) [J], as numpy copies.
    fn batteries<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>) {
        (
            PyArray1::from_slice(py, &self.e_mmax),
            PyArray1::from_slice(py, &self.e_amax),
        )
    }

    /// E_th [J]: the learners and the random baseline offer TERM only once E_M <= E_th
    /// (the option mask of MODEL.md §6).
    #[getter]
    fn e_th(&self) -> f32 {
        self.scenario.e_th
    }

    /// 0 in P1 (no CHARGE: every option but TERM is COMM), 1 in P2.
    #[getter]
    fn charging(&self) -> u32 {
        self.scenario.charging
    }
}

impl Batch {
    /// The step of [`Batch::step`] into the output buffers (`out`, `terminated`, and
    /// `done_list` where `copy` or the autoreset mode needs it).
    fn step_into(
        &mut self,
        py: Python<'_>,
        options: &Bound<'_, PyAny>,
        muav: &Bound<'_, PyAny>,
        auav: &Bound<'_, PyAny>,
        physical: bool,
        copy: bool,
    ) -> PyResult<()> {
        if self.autoreset == Autoreset::Disabled {
            if let Some(&i) = self.pending_list.first() {
                return Err(value_err(format!(
                    "env {i} ended its episode and autoreset_mode is DISABLED: reset it first \
                     (reset(options={{\"reset_mask\": mask}}))"
                )));
            }
        }
        // The arrays are read with the GIL held (no Python thread can write them meanwhile), in
        // one serial pass each: they are too short for rayon's pool to pay (the wake-up of its
        // threads costs more, on a loaded machine much more).
        self.read_options(options)?;
        let acts = &mut self.input.actions;
        write_actors(muav, auav, acts)?;
        if !physical {
            // The head's arithmetic (polar_of's atan2 and sqrt for "xy") is worth the pool.
            let (sc, head) = (&self.scenario, self.head);
            // The head reads the observation the agents decided at (GN-frame: positions only,
            // which the features leave as they are).
            par_rows(acts, &self.out.obs, 1, |_, u, o| {
                for (u, o) in u.iter_mut().zip(o) {
                    *u = head.to_physical(sc, *u, o);
                }
            });
        }
        // NEXT_STEP: an env whose episode ended last step ignores its action. The backend has
        // it at the start of its next episode already; TERM there (both UAVs at the station)
        // lands at once and auto-resets it to that same start, where the option is honoured.
        for &i in &self.pending_list {
            self.input.options[i] = TERM;
            self.input.actions[i] = [0.0; ACT_DIM];
        }
        let (backend, input, out) = (&mut self.backend, &self.input, &mut self.out);
        py.detach(|| backend.step(input, out))
            .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
        if self.features != Features::Paper {
            // The slot index of each observation: the link clock of `scenario_clock` reads it
            // (the backend's state: a download on the GPU, so only for those features); a
            // terminal observation's is its episode's length.
            if self.features.has_clock() {
                let (_, st) = self
                    .backend
                    .state_view()
                    .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
                self.next_slots.copy_from_slice(&st.slot);
                for (t, m) in self.term_slots.iter_mut().zip(&self.out.episode) {
                    *t = m.n_tau;
                }
            }
            // `Features::apply_all` (next and terminal observations), on rayon's pool.
            let (f, spec, out) = (self.features, self.backend.spec(), &mut self.out);
            for (rows, slots) in [
                (&mut out.obs, &self.next_slots),
                (&mut out.terminal_obs, &self.term_slots),
            ] {
                par_each(rows, |i0, r| {
                    f.apply_all(spec, i0, &slots[i0..i0 + r.len()], r)
                });
            }
        }
        let out = &mut self.out;
        // The envs that did not land (P1 ignores TERM until its safety rule): back to the start.
        // Those that landed are at the start already, and the backend's observation of it is
        // the first observation that `first_obs` holds (the same state, the same function).
        let mut restart = Vec::new();
        for &i in &self.pending_list {
            if out.done[i] == 0 {
                restart.push(i);
                out.obs[i] = self.first_obs[i];
            }
            out.reward[i] = 0.0;
            out.reward_option[i] = 0.0;
            out.rate[i] = 0.0;
            out.valid[i] = 0;
            out.option[i] = COMM;
            out.prev_option[i] = COMM;
            out.returning[i] = false;
            out.done[i] = 0;
            self.pending[i] = false;
        }
        self.pending_list.clear();
        if !restart.is_empty() {
            py.detach(|| self.restart(&restart))?;
        }
        // `terminated` from `done` and the envs that ended (`done_list`, needed to hold the
        // end state, redraw a scenario or copy the records), in one branch-free pass over N
        // (the ended envs are few and scattered: a branch on each would mispredict, and the
        // loop below is a plain one over them whose memory accesses overlap).
        let hold = self.autoreset != Autoreset::SameStep;
        let need_list = hold || self.redraw.is_some() || copy;
        let out = &mut self.out;
        if need_list {
            let list = &mut self.scratch;
            let mut k = 0;
            for (i, (t, &d)) in self.terminated.iter_mut().zip(&out.done).enumerate() {
                *t = d != 0;
                list[k] = i;
                k += (d != 0) as usize;
            }
            self.done_list.clear();
            self.done_list.extend_from_slice(&list[..k]);
        } else {
            self.done_list.clear();
            for (t, &d) in self.terminated.iter_mut().zip(&out.done) {
                *t = d != 0;
            }
        }
        // Where the step holds the end state (NEXT_STEP, DISABLED): `obs` shows it while
        // `first_obs` keeps the next episode's start. With `[env_dist]` the start is the
        // redrawn scenario's, so the holding waits for the redraw.
        let hold_now = hold && self.redraw.is_none();
        if hold_now {
            for &i in &self.done_list {
                self.first_obs[i] = out.obs[i];
                out.obs[i] = out.terminal_obs[i];
                self.pending[i] = true;
            }
        }
        self.redraw_finished()?;
        if hold && !hold_now {
            let out = &mut self.out;
            for &i in &self.done_list {
                self.first_obs[i] = out.obs[i];
                out.obs[i] = out.terminal_obs[i];
                self.pending[i] = true;
            }
        }
        if hold {
            self.pending_list.extend_from_slice(&self.done_list);
        }
        Ok(())
    }

    /// The arrays `step(copy=True)` returns, in its order.
    fn copy_kinds(&self) -> Vec<Kind> {
        use Kind::*;
        let mut k = vec![
            Obs,
            Reward,
            Bools,
            Truncated,
            RewardOption,
            Rate,
            Valid,
            Option_,
            PrevOption,
            Returning,
            Bools,
            Episode,
        ];
        if self.autoreset == Autoreset::SameStep {
            k.extend([FinalObs, Bools]);
        }
        k
    }

    fn reset_all(&mut self) -> PyResult<()> {
        let b = &mut self.backend;
        b.reset();
        let mut obs = b
            .observe()
            .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
        let starts = vec![0; obs.len()];
        self.features.apply_all(b.spec(), 0, &starts, &mut obs);
        // Copied into the existing buffer: the numpy views must keep pointing at it.
        self.out.obs.copy_from_slice(&obs);
        self.out.prev_option.fill(COMM);
        self.out.returning.fill(false);
        self.terminated.fill(false);
        self.pending.fill(false);
        self.pending_list.clear();
        Ok(())
    }

    /// With `[env_dist]`: every env whose episode just ended (`done_list`; the backend has
    /// restarted it under its old scenario) draws its next scenario and starts it; `obs` shows
    /// that start. The terminal observation was viewed under the old one.
    fn redraw_finished(&mut self) -> PyResult<()> {
        let Some(redraw) = &mut self.redraw else {
            return Ok(());
        };
        let err = |e: anyhow::Error| PyRuntimeError::new_err(format!("{e:#}"));
        for &i in &self.done_list {
            let d = redraw.next(i);
            self.backend
                .set_scenario(i, d.params(i as u32), &d.layout)
                .map_err(err)?;
            let mut o = self.backend.reset_env(i).map_err(err)?;
            self.features
                .apply(&mut o, &EnvInfo::of(self.backend.spec(), i, 0));
            self.out.obs[i] = o;
            (self.e_mmax[i], self.e_amax[i]) = (d.e_mmax, d.e_amax);
        }
        Ok(())
    }

    /// Puts the envs `envs` at the start of an episode in the backend (a copy of the whole
    /// state: the backends offer no per-env reset), the others untouched.
    fn restart(&mut self, envs: &[usize]) -> PyResult<()> {
        if envs.is_empty() {
            return Ok(());
        }
        let err = |e: anyhow::Error| PyRuntimeError::new_err(format!("{e:#}"));
        let mut st = self.backend.state().map_err(err)?;
        let spec = self.backend.spec();
        for &i in envs {
            st.store(i, &EnvState::initial(&spec.scenario, &spec.params[i]));
        }
        self.backend.restore(&st).map_err(err)
    }

    /// The step's options into the input buffer, from any integer or integral-float array.
    fn read_options(&mut self, o: &Bound<'_, PyAny>) -> PyResult<()> {
        let dst = &mut self.input.options;
        macro_rules! try_dtypes {
            ($($t:ty),*) => {$(
                if let Ok(a) = o.extract::<PyReadonlyArrayDyn<'_, $t>>() {
                    return read_options(a.as_array(), dst);
                }
            )*};
        }
        try_dtypes!(u32, i64, i32, f32, f64, u8, i8, u16, i16, u64);
        Err(PyTypeError::new_err(format!(
            "option: dtype {}, expected an integer dtype (or floats with integer values)",
            dtype_name(o)
        )))
    }
}

#[pymodule]
fn _airis(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Batch>()?;
    m.add_class::<PooledBuffer>()?;
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ACT_DIM", ACT_DIM)?;
    m.add("MAX_GNS", MAX_GNS)?;
    // (name, byte offset, numpy kind) of each episode metric in one `episode_rows` row.
    macro_rules! layout {
        ($($f:ident: $k:literal),*) => {
            vec![$((stringify!($f), std::mem::offset_of!(EpisodeMetrics, $f), $k)),*]
        };
    }
    let episode_layout: Vec<(&str, usize, &str)> = layout!(n_tau: "u4", charges: "u4",
        crashed: "u4", cross_border: "u4", invalid: "u4", nonfinite: "u4", e_m: "f4", e_a: "f4",
        throughput: "f4", e_mmax: "f4", e_amax: "f4", guarded: "u4");
    m.add("EPISODE_LAYOUT", episode_layout)?;
    m.add("EPISODE_BYTES", std::mem::size_of::<EpisodeMetrics>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
