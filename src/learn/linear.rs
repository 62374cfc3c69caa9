//! `x·Wᵀ` on a tape, with `gemm` 0.19 called directly: the learners' taped matrix products
//! (every product of an update's forward and backward passes).
//!
//! Why not dfdx's `matmul`: dfdx 0.13 calls `gemm` 0.15 with every rayon thread for every
//! product, so a thin product (batch × 12 × 128, or any product at batch 128) pays the pool's
//! hand-off for less work than one thread does alone; its n = 1 path (every critic's last layer)
//! runs at a fifth of the rate of 0.19's; it cannot use AVX-512 on stable Rust (0.19 picks it at
//! run time); and its backward computes every gradient, also those nobody reads (the critic's
//! weights in the actor step, the observation's). This op runs the same product with the
//! operands laid out as dfdx lays them, threads only where a product is large enough to pay for
//! them, and computes only the gradients asked for ([`Grads`]).
//!
//! The op also fuses the bias add and the ReLU, so a layer is one op on the tape (no separate
//! product output, its copy and its gradient buffer). Inside an update the untaped passes (target
//! networks, bootstraps) use it too; acting and evaluation keep dfdx's product and
//! [`super::dense::sum_bias_act`], so that a committed policy flies exactly as it did when it
//! was trained (`tests/results.rs`).
//!
//! What an op reads and writes besides the products: a layer's input is read in place where it
//! is the previous layer's output ([`Rows`]; the weights are still copied, dfdx lending no
//! storage), and the element-wise passes (bias broadcast, bias and ReLU, the ReLU's mask) run on
//! the pool for a large batch ([`pass_rows`]), each value computed as one serial pass computes
//! it, so the bits do not depend on the thread count; the bias gradient's column sums run on one
//! thread, fused with the mask where a layer has both (`mask_column_sums`).

use super::nets::{host, Batch, Dev};
use dfdx::prelude::*;
use dfdx::tensor::CpuError;
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Which gradients a taped product computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grads {
    /// d/dx: false where x is data (an observation, a stored action).
    pub input: bool,
    /// d/dW: false where W is not being trained by this loss (the critic in the actor step).
    pub weight: bool,
}

impl Grads {
    pub const ALL: Grads = Grads {
        input: true,
        weight: true,
    };
    /// The first layer of a network fed with data.
    pub const WEIGHT: Grads = Grads {
        input: false,
        weight: true,
    };
    /// A frozen layer fed with data: nothing to compute.
    pub const NONE: Grads = Grads {
        input: false,
        weight: false,
    };
    /// A frozen layer that passes gradients on to its input.
    pub const INPUT: Grads = Grads {
        input: true,
        weight: false,
    };
}

/// Multiply-adds below which a product runs on the calling thread, where waking the pool would
/// cost more than the other thread saves (a batch-128 first layer runs alone; the value was
/// chosen, not tuned: docs/PERFORMANCE.md, "Issue #30").
const PARALLEL_MACS: usize = 1 << 19;

/// Values per task of a threaded element-wise pass (64 KiB of f32).
const PASS_CHUNK: usize = 1 << 14;

/// Rows per task of a threaded pass over `rows` rows of `width` values, a multiple of `align`;
/// `None` where the pass is under four tasks' worth (256 KiB: every layer at batch 128, the thin
/// output layers), which then runs on the calling thread. A function of the shape only, never of
/// the thread count, though the passes' values do not depend on it anyway: every value is
/// computed as in one pass, the tasks only share out the rows.
pub fn pass_rows(rows: usize, width: usize, align: usize) -> Option<usize> {
    (rows * width >= 4 * PASS_CHUNK).then(|| (PASS_CHUNK / width).max(1).div_ceil(align) * align)
}

/// Runs `f(start, chunk)` on `v` in chunks of whole rows of `width` (`start`: the chunk's first
/// index in `v`), on the pool where [`pass_rows`] says so.
fn rows_pass<T: Send>(v: &mut [T], width: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    match pass_rows(v.len() / width, width, 1) {
        None => f(0, v),
        Some(r) => v
            .par_chunks_mut(r * width)
            .enumerate()
            .for_each(|(k, c)| f(k * r * width, c)),
    }
}

/// A new vector of `n` values, `f(start, chunk)` writing each chunk of whole rows of `width`; the
/// chunks on the pool as in [`rows_pass`].
///
/// # Safety
/// `f` must write every value of the chunk it is given.
unsafe fn new_rows(
    n: usize,
    width: usize,
    f: impl Fn(usize, &mut [std::mem::MaybeUninit<f32>]) + Sync,
) -> Vec<f32> {
    let mut out: Vec<f32> = Vec::with_capacity(n);
    rows_pass(&mut out.spare_capacity_mut()[..n], width, f);
    // SAFETY: `f` wrote every value of every chunk (the caller's promise), and the chunks cover
    // all n.
    unsafe { out.set_len(n) };
    out
}

/// `f(a_k)` for every k, rows of `width` shared out over the pool as [`pass_rows`] says.
pub fn map_rows(a: &[f32], width: usize, f: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    // SAFETY: a chunk at i is no longer than a[i..], so the zip writes all of it.
    unsafe {
        new_rows(a.len(), width, |i, c| {
            for (y, a) in c.iter_mut().zip(&a[i..]) {
                y.write(f(*a));
            }
        })
    }
}

/// `f(a_k, b_k)` for every k, rows of `width` shared out over the pool as [`pass_rows`] says.
pub fn zip_map_rows(
    a: &[f32],
    b: &[f32],
    width: usize,
    f: impl Fn(f32, f32) -> f32 + Sync,
) -> Vec<f32> {
    assert_eq!(a.len(), b.len());
    // SAFETY: a chunk at i is no longer than a[i..] and b[i..], so the zip writes all of it.
    unsafe {
        new_rows(a.len(), width, |i, c| {
            for ((y, a), b) in c.iter_mut().zip(&a[i..]).zip(&b[i..]) {
                y.write(f(*a, *b));
            }
        })
    }
}

/// `gb += Σ_rows g` (g row-major, rows of gb.len()), each column summed over the rows in row
/// order. One thread, whole rows in turn: this pass is bound by memory, and one thread streaming
/// whole rows reads B × width faster than the pool's threads each reading their own columns of
/// every row (at B = 8192, width 256: 0.6 ms against 1.2 for blocks of 64 columns on two threads;
/// docs/PERFORMANCE.md, "Issue #30 at B = 8192").
fn add_column_sums(gb: &mut [f32], g: &[f32]) {
    for row in g.chunks_exact(gb.len()) {
        for (gb, g) in gb.iter_mut().zip(row) {
            *gb += g;
        }
    }
}

/// ReLU's derivative as a 0/1 factor of the gradient: its output > 0. As dfdx does, the backward
/// multiplies (so a NaN gradient stays NaN where the unit is off), and a multiply vectorises where
/// a conditional store does not.
#[inline(always)]
fn relu_factor(y: f32) -> f32 {
    if y > 0.0 {
        1.0
    } else {
        0.0
    }
}

/// `g *= relu_factor(y)` element-wise, then `gb += Σ_rows g` as [`add_column_sums`] sums it (g and
/// y row-major, rows of gb.len()), in one pass over whole rows on one thread: the bits of the
/// threaded mask pass followed by the column sums, in less time than either pass alone took on
/// the pool (the column sums' reading pattern, see [`add_column_sums`]; the mask's second read
/// of `g`).
fn mask_column_sums(g: &mut [f32], y: &[f32], gb: &mut [f32]) {
    let width = gb.len();
    assert_eq!(g.len(), y.len());
    for (row, y) in g.chunks_exact_mut(width).zip(y.chunks_exact(width)) {
        for ((g, y), gb) in row.iter_mut().zip(y).zip(gb.iter_mut()) {
            *g *= relu_factor(*y);
            *gb += *g;
        }
    }
}

/// `dst (m×n) = [dst +] lhs (m×k) · rhs (k×n)`, each operand given by its pointer and its
/// (row, column) strides in elements; on the pool where `threaded` and the product is large
/// enough ([`PARALLEL_MACS`]).
///
/// # Safety
/// Every operand must cover the strided extent its shape implies, and `dst` must not alias the
/// inputs.
#[allow(clippy::too_many_arguments)]
unsafe fn product(
    (m, n, k): (usize, usize, usize),
    dst: (*mut f32, isize, isize),
    accumulate: bool,
    lhs: (*const f32, isize, isize),
    rhs: (*const f32, isize, isize),
    threaded: bool,
) {
    // (gemm runs an output of at most 16 × 16 through another kernel.)
    if (1..=2).contains(&k) && m * n > 256 && dst.2 == 1 {
        // SAFETY: the caller's promise.
        unsafe { small_k_rows((m, n, k), (dst.0, dst.1), accumulate, lhs, rhs, threaded) };
        return;
    }
    let par = if threaded && m * n * k >= PARALLEL_MACS {
        gemm19::Parallelism::Rayon(rayon::current_num_threads())
    } else {
        gemm19::Parallelism::None
    };
    // gemm's convention: dst = alpha·dst + beta·lhs·rhs, dst read only when `read_dst`.
    gemm19::gemm(
        m, n, k, dst.0, dst.2, dst.1, accumulate, lhs.0, lhs.2, lhs.1, rhs.0, rhs.2, rhs.1, 1.0,
        1.0, false, false, false, par,
    );
}

/// The kernels gemm 0.19 runs the learners' products with in this build on this CPU, decided as
/// gemm decides them (`gemm_common::gemm`'s `init_gemm_fn`): "avx512f" where the build has the
/// `learner-avx512` feature (the default) and the CPU AVX-512F, "fma" (AVX2 + FMA) where the CPU
/// has FMA, else "scalar". The learner's bits depend on it (docs/PERFORMANCE.md).
pub fn product_kernels() -> &'static str {
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    {
        if cfg!(feature = "learner-avx512") && std::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::is_x86_feature_detected!("fma") {
            return "fma";
        }
        "scalar"
    }
    #[cfg(not(any(target_arch = "x86", target_arch = "x86_64")))]
    {
        "gemm's default for this architecture"
    }
}

/// The inputs of [`time_square_product`], row-major `n×n`: small multiples of 1/4, so that
/// every product and sum is exact and a test can check the result.
pub fn square_operands(n: usize) -> (Vec<f32>, Vec<f32>) {
    let a = (0..n * n).map(|i| (i % 7) as f32 * 0.25 - 0.75).collect();
    let b = (0..n * n).map(|i| (i % 5) as f32 * 0.5 - 1.0).collect();
    (a, b)
}

/// One `n×n · n×n` product `a·b` (row-major, as [`square_operands`] makes them) through the
/// learners' own path (`product`, threaded over the current pool) and its seconds: the machine's
/// practical matmul peak as the learner's library reaches it, for `airis bench-learn --gemm-peak`.
pub fn time_square_product(a: &[f32], b: &[f32], n: usize) -> (Vec<f32>, f64) {
    assert!(a.len() == n * n && b.len() == n * n, "two {n}×{n} operands");
    let mut c = vec![0.0f32; n * n];
    let s = n as isize;
    let t = std::time::Instant::now();
    // SAFETY: three row-major n×n buffers, `c` apart from the inputs.
    unsafe {
        product(
            (n, n, n),
            (c.as_mut_ptr(), s, 1),
            false,
            (a.as_ptr(), s, 1),
            (b.as_ptr(), s, 1),
            true,
        )
    };
    (c, t.elapsed().as_secs_f64())
}

/// [`product`] for an inner dimension k ≤ 2 and rows of `dst` contiguous, with gemm's bits.
///
/// Why: gemm 0.19 runs k ≤ 2 as a scalar loop down each column of `dst` (`gevv`), one strided
/// element at a time, at about 1.5 GMAC/s on this project's Zen 3 (the critic's 2-wide action
/// input, the last layers' input gradients). This computes the same products and sums in the
/// same order for every element (gemm's `a·b + c`, unfused: `x1·w1 + (x0·w0 + d)` accumulating,
/// `x1·w1 + x0·w0` or `x0·w0` writing), along contiguous rows so that they vectorise, and shares
/// the rows out over the pool where `threaded` and the output is large ([`pass_rows`]).
///
/// # Safety
/// As [`product`], with `k ≤ 2`, `m·n > 256` and `dst`'s column stride 1.
unsafe fn small_k_rows(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rs): (*mut f32, isize),
    accumulate: bool,
    lhs: (*const f32, isize, isize),
    rhs: (*const f32, isize, isize),
    threaded: bool,
) {
    // The (at most two) rows of rhs, contiguous.
    let w: Vec<f32> = (0..k * n)
        .map(|i| unsafe {
            *rhs.0
                .offset((i / n) as isize * rhs.1 + (i % n) as isize * rhs.2)
        })
        .collect();
    let (d, l) = (dst as usize, lhs.0 as usize);
    let run = |r0: usize, r1: usize| {
        for r in r0..r1 {
            let row = unsafe {
                std::slice::from_raw_parts_mut((d as *mut f32).offset(r as isize * dst_rs), n)
            };
            let x = |c: usize| unsafe {
                *(l as *const f32).offset(r as isize * lhs.1 + c as isize * lhs.2)
            };
            small_k_row(row, x(0), (k == 2).then(|| x(1)), &w, accumulate);
        }
    };
    match pass_rows(m, n, 1).filter(|_| threaded) {
        None => run(0, m),
        Some(r) => (0..m.div_ceil(r))
            .into_par_iter()
            .for_each(|i| run(i * r, ((i + 1) * r).min(m))),
    }
}

/// One row of [`small_k_rows`]; `w` is rhs's k rows of `row.len()` values.
fn small_k_row(row: &mut [f32], x0: f32, x1: Option<f32>, w: &[f32], accumulate: bool) {
    let n = row.len();
    let (w0, w1) = w.split_at(n);
    match (x1, accumulate) {
        (None, true) => row.iter_mut().zip(w0).for_each(|(d, &a)| *d += x0 * a),
        (None, false) => row.iter_mut().zip(w0).for_each(|(d, &a)| *d = x0 * a),
        (Some(x1), true) => {
            for ((d, &a), &b) in row.iter_mut().zip(w0).zip(w1) {
                *d = x1 * b + (x0 * a + *d);
            }
        }
        (Some(x1), false) => {
            for ((d, &a), &b) in row.iter_mut().zip(w0).zip(w1) {
                *d = x1 * b + x0 * a;
            }
        }
    }
}

/// A part's backward pass: (gradients, the layer's output gradient, x, W) → its gradients.
type PartBackward =
    Box<dyn FnOnce(&mut Gradients<f32, Dev>, &[f32], &[f32], &[f32]) -> Result<(), CpuError>>;

/// A batch's values on the host, read in place: the buffer that an op of the learners (a fused
/// layer, [`super::dense::norm_relu`]) wrote and handed to dfdx as its output tensor's storage.
///
/// dfdx 0.13 reads a tensor's storage only by copying it (the field and the trait that would
/// lend it are crate-private), and a layer's input is the previous layer's output, so every
/// taped layer used to copy its B × I input to the host (a zero-fill and a copy, single-threaded,
/// 4 MiB per layer at B = 4096, width 256). Instead the op that writes a buffer keeps its address:
/// `tensor_from_vec` moves the `Vec` into the tensor's storage without copying it (dfdx pinned
/// at =0.13.0, Cargo.toml), and the clone of the tensor held here keeps that storage alive and,
/// because it is shared, unwritten: dfdx writes a tensor's storage only through
/// `Arc::make_mut`/`Arc::get_mut`, which copy (or fail) while another clone exists.
#[derive(Clone, Debug)]
pub struct Rows<const W: usize> {
    keep: Batch<W>,
    ptr: *const f32,
    len: usize,
}

impl<const W: usize> Rows<W> {
    /// The tensor of `data.len() / W` rows that owns `data`, and its values read in place.
    pub fn tensor(dev: &Dev, data: Vec<f32>) -> (Batch<W>, Rows<W>) {
        debug_assert_eq!(data.len() % W, 0);
        let (ptr, len) = (data.as_ptr(), data.len());
        let keep = dev.tensor_from_vec(data, (len / W, Const::<W>));
        (keep.clone(), Rows { keep, ptr, len })
    }

    pub fn as_slice(&self) -> &[f32] {
        // SAFETY: `ptr` is the start of `len` initialised f32s in `keep`'s storage (moved there,
        // not copied, by `tensor_from_vec`), which `keep` keeps alive and which dfdx does not
        // write while `keep` shares it (see the type's documentation).
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }

    pub fn rows(&self) -> usize {
        self.len / W
    }
}

/// A [`Part`]'s input on the host: a copy, or a layer's output read in place.
enum Input {
    Copied(Vec<f32>),
    Shared(Box<dyn HostRows>),
}

/// [`Rows`] of any width.
trait HostRows {
    fn values(&self) -> &[f32];
}

impl<const W: usize> HostRows for Rows<W> {
    fn values(&self) -> &[f32] {
        self.as_slice()
    }
}

impl Input {
    fn as_slice(&self) -> &[f32] {
        match self {
            Input::Copied(v) => v,
            Input::Shared(r) => r.values(),
        }
    }
}

/// One product `x·Wᵀ` of a fused layer (W copied to the host; x copied, or read in place where it
/// is a layer's output), and the backward pass that gives it the gradients `grads` asks for.
pub struct Part {
    rows: usize,
    /// Input width (I) and output width (O).
    dims: (usize, usize),
    xs: Input,
    ws: Vec<f32>,
    backward: PartBackward,
}

impl Part {
    /// `x·Wᵀ` for `x` (m×I) and `W` (O×I, as dfdx stores a `Linear`'s weight), `x` copied to the
    /// host; `x`'s tape (if any) is returned for the caller to merge.
    pub fn new<const I: usize, const O: usize, T: Tape<f32, Dev>>(
        x: Batch<I, T>,
        w: &Tensor<Rank2<O, I>, f32, Dev>,
        grads: Grads,
    ) -> (Part, T) {
        let (x, tape) = x.split_tape();
        let xs = Input::Copied(host(&x));
        (Part::build(x, xs, w, grads), tape)
    }

    /// [`Part::new`] with `x`'s values read in place from `rows`, which must be `x`'s own (the
    /// [`Rows`] its op returned with it).
    pub fn read<const I: usize, const O: usize, T: Tape<f32, Dev>>(
        x: Batch<I, T>,
        rows: Rows<I>,
        w: &Tensor<Rank2<O, I>, f32, Dev>,
        grads: Grads,
    ) -> (Part, T) {
        let (x, tape) = x.split_tape();
        debug_assert_eq!(rows.rows(), x.shape().0);
        let xs = Input::Shared(Box::new(rows));
        (Part::build(x, xs, w, grads), tape)
    }

    fn build<const I: usize, const O: usize>(
        x: Batch<I>,
        xs: Input,
        w: &Tensor<Rank2<O, I>, f32, Dev>,
        grads: Grads,
    ) -> Part {
        let rows = x.shape().0;
        let ws = host(w);
        let w = w.clone();
        let backward = Box::new(
            move |g: &mut Gradients<f32, Dev>, go: &[f32], xs: &[f32], ws: &[f32]| {
                if grads.input {
                    let gx = g.get_or_alloc_mut(&x)?;
                    // dx (m×I) += g (m×O) · W (O×I). SAFETY: each operand is the contiguous
                    // row-major extent its shape says; gx is its own buffer.
                    unsafe {
                        product(
                            (rows, I, O),
                            (gx.as_mut_ptr(), I as isize, 1),
                            true,
                            (go.as_ptr(), O as isize, 1),
                            (ws.as_ptr(), I as isize, 1),
                            true,
                        );
                    }
                }
                if grads.weight {
                    let gw = g.get_or_alloc_mut(&w)?;
                    // dW (O×I) += gᵀ (O×m) · x (m×I); gᵀ read through g with its strides swapped.
                    unsafe {
                        product(
                            (O, I, rows),
                            (gw.as_mut_ptr(), I as isize, 1),
                            true,
                            (go.as_ptr(), 1, O as isize),
                            (xs.as_ptr(), I as isize, 1),
                            true,
                        );
                    }
                }
                Ok(())
            },
        );
        Part {
            rows,
            dims: (I, O),
            xs,
            ws,
            backward,
        }
    }
}

/// Whether gemm 0.19 computes an `m×n` product with inner dimension `k` as one sum per value
/// written to the destination once: `dst = acc`, or `dst = dst + acc` when it reads `dst` (its
/// microkernels' `beta·acc` and `fma(beta, acc, dst)` with beta = 1). It does on its blocked and
/// its horizontal paths where the inner dimension fits one block (`kernel_params` takes blocks of
/// at least min(k, 512); the horizontal path, 1024); not on its matrix × vector (m or n = 1) and
/// k ≤ 2 paths, which start from a scaled destination. Every hidden layer of the learners
/// (k = 12 or the width, at most 256) qualifies at two rows or more.
fn writes_one_sum(m: usize, n: usize, k: usize) -> bool {
    m >= 2 && n >= 2 && (3..=512).contains(&k)
}

/// A part's operands as the forward pass reads them: x (rows × I), W (O × I) and I.
type Operands<'a> = (&'a [f32], &'a [f32], usize);

/// Widest input of a thin product ([`thin_block_rows`]).
const THIN_INPUT: usize = 32;

/// Values per block of a layer computed in row blocks (256 KiB of f32: with the inputs, well
/// inside a core's L2).
const BLOCK_VALUES: usize = 1 << 16;

/// Rows per block where a layer of `rows` rows and `o` outputs is computed in row blocks on the
/// pool, each block on one thread from its products to its ReLU: where every product is thin
/// (inputs of at most [`THIN_INPUT`]: the first layers, fed with the 12 observations and the
/// 3 and 2 actions) and there are at least two blocks. A thin product does little arithmetic per
/// output value, so such a layer is bound by its passes over the output: at B = 8192 the
/// critic's first layer made five (the bias broadcast, three products accumulated onto it, the
/// ReLU) over 8 MiB, and gemm's k = 2 path (the AUAV's action) runs on one thread. In blocks the
/// output is written once and the other passes find it in the cache. Every value is computed as
/// the whole-batch path computes it (`writes_one_sum` decides alike, a block having at least two
/// rows, and gemm's arithmetic for a value does not depend on the rows around it;
/// `tests::thin_layers_in_blocks_match_the_whole_batch`).
fn thin_block_rows(rows: usize, o: usize, inputs: &[usize]) -> Option<usize> {
    let r = (BLOCK_VALUES / o).max(2);
    (inputs.iter().all(|&i| i <= THIN_INPUT) && rows >= 2 * r).then_some(r)
}

/// Rows `r0..r0 + m` of a fused layer's output `act(b + Σ x_i·W_iᵀ)` into `out` (m × O, O =
/// b.len()), with its products and passes on the pool (`threaded`) or on the calling thread.
/// A hidden layer of one product writes the product without reading its destination, then adds
/// the bias in the ReLU's pass, instead of a pass broadcasting the bias that the product then
/// reads back (two passes over the output fewer); `acc + b` is `b + acc`, so the bits are those
/// of the broadcast path (`tests::hidden_layer_matches_the_bias_broadcast_path`).
fn layer_rows(
    ops: &[Operands<'_>],
    b: &[f32],
    relu: bool,
    r0: usize,
    out: &mut [MaybeUninit<f32>],
    threaded: bool,
) {
    let o = b.len();
    let m = out.len() / o;
    let one = relu && ops.len() == 1 && writes_one_sum(m, o, ops[0].2);
    if !one {
        pass_rows_or_here(out, o, threaded, |c| {
            for row in c.chunks_exact_mut(o) {
                for (y, b) in row.iter_mut().zip(b) {
                    y.write(*b);
                }
            }
        });
    }
    let dst = out.as_mut_ptr().cast::<f32>();
    for &(xs, ws, i) in ops {
        debug_assert_eq!(ws.len(), o * i);
        let xs = &xs[r0 * i..(r0 + m) * i];
        // SAFETY: dst is m×O (all of it written above where the product accumulates; with
        // `accumulate` false gemm writes every value, see `writes_one_sum`), xs m×I, ws O×I,
        // contiguous row-major, Wᵀ read with swapped strides; dst is the output's own buffer.
        unsafe {
            product(
                (m, o, i),
                (dst, o as isize, 1),
                !one,
                (xs.as_ptr(), i as isize, 1),
                (ws.as_ptr(), 1, i as isize),
                threaded,
            );
        }
    }
    // SAFETY: every value of `out` is written: by the bias pass and the products above.
    let out = unsafe { &mut *(out as *mut [MaybeUninit<f32>] as *mut [f32]) };
    if one {
        pass_rows_or_here(out, o, threaded, |c| {
            for row in c.chunks_exact_mut(o) {
                for (y, b) in row.iter_mut().zip(b) {
                    *y = (*y + b).max(0.0);
                }
            }
        });
    } else if relu {
        pass_rows_or_here(out, o, threaded, |c| {
            c.iter_mut().for_each(|y| *y = y.max(0.0))
        });
    }
}

/// `f` over rows of `width`: on the pool as [`rows_pass`] shares them out where `threaded`, else
/// over the whole slice on the calling thread (a row block already on its own thread).
fn pass_rows_or_here<T: Send>(
    v: &mut [T],
    width: usize,
    threaded: bool,
    f: impl Fn(&mut [T]) + Sync,
) {
    if threaded {
        rows_pass(v, width, |_, c| f(c));
    } else {
        f(v);
    }
}

/// `act(b + Σ x_i·W_iᵀ)` on a tape, as one op: the bias is written into every row, each product
/// accumulated onto it, then the ReLU (if `relu`) in place; a hidden layer of one product writes
/// the product first and adds the bias in the ReLU's pass, and a layer of thin products runs in
/// row blocks (`thin_block_rows`), to the same bits. Backward: the ReLU's mask (read from the
/// output in place), then each part's gradients and the bias's (summed over rows in row order)
/// when `bias_grad`. Returns the output with its values on the host ([`Rows`]), for the next
/// layer to read without a copy.
pub fn fused<const O: usize, T: Tape<f32, Dev>>(
    parts: Vec<Part>,
    bias: &Tensor<Rank1<O>, f32, Dev>,
    relu: bool,
    bias_grad: bool,
    mut tape: T,
) -> (Batch<O, T>, Rows<O>) {
    let rows = parts[0].rows;
    let b = host(bias);
    let ops: Vec<Operands<'_>> = parts
        .iter()
        .map(|p| {
            debug_assert_eq!((p.rows, p.dims.1), (rows, O));
            (p.xs.as_slice(), &p.ws[..], p.dims.0)
        })
        .collect();
    let inputs: Vec<usize> = ops.iter().map(|op| op.2).collect();
    let n = rows * O;
    let mut out: Vec<f32> = Vec::with_capacity(n);
    let spare = &mut out.spare_capacity_mut()[..n];
    match thin_block_rows(rows, O, &inputs) {
        None => layer_rows(&ops, &b, relu, 0, spare, true),
        Some(r) => {
            // Blocks of r rows, the last one taking the remainder (so that every block has at
            // least r ≥ 2 rows, as `layer_rows` needs to decide as the whole batch would).
            let last = (rows / r - 1) * r;
            let (head, tail) = spare.split_at_mut(last * O);
            rayon::join(
                || {
                    head.par_chunks_mut(r * O)
                        .enumerate()
                        .for_each(|(k, c)| layer_rows(&ops, &b, relu, k * r, c, false))
                },
                || layer_rows(&ops, &b, relu, last, tail, false),
            );
        }
    }
    drop(ops);
    // SAFETY: `layer_rows` wrote every value of the n it was given.
    unsafe { out.set_len(n) };
    let (y, y_rows) = Rows::tensor(bias.device(), out);
    if !T::OWNS_TAPE {
        return (y.put_tape(tape), y_rows);
    }
    let (mask_rows, bias) = (y_rows.clone(), bias.clone());
    tape.add_backward_op(move |g| {
        let y_id = &mask_rows.keep;
        let mut go = std::mem::take(&mut **g.get_or_alloc_mut(y_id)?);
        let y = mask_rows.as_slice();
        match (relu, bias_grad) {
            (true, true) => mask_column_sums(&mut go, y, g.get_or_alloc_mut(&bias)?),
            (true, false) => rows_pass(&mut go, O, |i, c| {
                for (g, y) in c.iter_mut().zip(&y[i..]) {
                    *g *= relu_factor(*y);
                }
            }),
            (false, true) => add_column_sums(g.get_or_alloc_mut(&bias)?, &go),
            (false, false) => {}
        }
        for p in parts {
            (p.backward)(g, &go, p.xs.as_slice(), &p.ws)?;
        }
        **g.get_or_alloc_mut(y_id)? = go;
        Ok(())
    });
    (y.put_tape(tape), y_rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_threads() -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// A layer's output read in place holds the tensor's values, and keeps them when the tensor
    /// is written (dfdx copies it first, the storage being shared) or dropped.
    #[test]
    fn rows_read_the_tensor_in_place_and_outlive_writes() {
        let dev = Dev::seed_from_u64(0);
        let v: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        let (t, rows) = Rows::<4>::tensor(&dev, v.clone());
        assert_eq!(rows.rows(), 6);
        assert_eq!(rows.as_slice(), &v[..]);
        assert_eq!(host(&t), v);
        let mut written = t.clone();
        written.copy_from(&[1.0; 24]);
        assert_eq!(host(&written), vec![1.0; 24]);
        assert_eq!(
            rows.as_slice(),
            &v[..],
            "a write to a clone leaves the rows"
        );
        assert_eq!(host(&t), v);
        drop((t, written));
        assert_eq!(rows.as_slice(), &v[..], "the rows keep their storage alive");
    }

    /// The small-k rows (k ≤ 2) give gemm's own bits for every layout the ops use, writing or
    /// accumulating, on one thread and on the pool. Regression: gemm 0.19's scalar loop for
    /// k ≤ 2 ran the critic's 2-wide action input at ~1.5 GMAC/s.
    #[test]
    fn small_k_products_have_gemms_bits() {
        let pool = two_threads();
        let mut rng = crate::rng::Pcg32::for_env(9, 9);
        let mut val = || rng.symmetric();
        for (m, n) in [
            (1, 1),
            (5, 3),
            (16, 17),
            (256, 256),
            (1000, 257),
            (4096, 12),
        ] {
            for k in 1..=2usize {
                let lhs: Vec<f32> = (0..m * k).map(|_| val()).collect();
                let rhs: Vec<f32> = (0..k * n).map(|_| val()).collect();
                let start: Vec<f32> = (0..m * n).map(|_| val()).collect();
                // (row, column) strides: lhs m×k and rhs k×n, each stored both ways.
                for (ls, rs) in [
                    ((k as isize, 1), (n as isize, 1)),
                    ((1, m as isize), (1, k as isize)),
                ] {
                    for accumulate in [false, true] {
                        let mut want = start.clone();
                        unsafe {
                            gemm19::gemm(
                                m,
                                n,
                                k,
                                want.as_mut_ptr(),
                                1,
                                n as isize,
                                accumulate,
                                lhs.as_ptr(),
                                ls.1,
                                ls.0,
                                rhs.as_ptr(),
                                rs.1,
                                rs.0,
                                1.0,
                                1.0,
                                false,
                                false,
                                false,
                                gemm19::Parallelism::None,
                            )
                        };
                        for threaded in [false, true] {
                            let mut got = start.clone();
                            let run = || unsafe {
                                product(
                                    (m, n, k),
                                    (got.as_mut_ptr(), n as isize, 1),
                                    accumulate,
                                    (lhs.as_ptr(), ls.0, ls.1),
                                    (rhs.as_ptr(), rs.0, rs.1),
                                    threaded,
                                )
                            };
                            pool.install(run);
                            assert_eq!(
                                bits(&got),
                                bits(&want),
                                "m {m} n {n} k {k} lhs {ls:?} rhs {rs:?} accumulate {accumulate}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// The threaded element-wise passes (ReLU, masks) and the column sums give the bits of one
    /// serial pass, on shapes above and below the threshold.
    #[test]
    fn threaded_passes_match_one_pass() {
        let mut rng = crate::rng::Pcg32::for_env(3, 0);
        let pool = two_threads();
        for (rows, width) in [(4096, 256), (1000, 130), (128, 256), (4096, 1), (300, 3)] {
            let n = rows * width;
            let a: Vec<f32> = (0..n).map(|_| rng.symmetric()).collect();
            let b: Vec<f32> = (0..n).map(|_| rng.symmetric()).collect();
            let gb0: Vec<f32> = (0..width).map(|_| rng.symmetric()).collect();
            let (m, zm, rp, gb) = pool.install(|| {
                let mut rp = a.clone();
                rows_pass(&mut rp, width, |i, c| {
                    for (k, y) in c.iter_mut().enumerate() {
                        *y = y.max(0.0) * b[i + k];
                    }
                });
                let mut gb = gb0.clone();
                add_column_sums(&mut gb, &a);
                (
                    map_rows(&a, width, |x| x.max(0.0)),
                    zip_map_rows(&a, &b, width, |x, y| if y > 0.0 { x } else { 0.0 }),
                    rp,
                    gb,
                )
            });
            let serial_m: Vec<f32> = a.iter().map(|x| x.max(0.0)).collect();
            assert_eq!(bits(&m), bits(&serial_m), "{rows}x{width} map");
            let serial_zm: Vec<f32> = a
                .iter()
                .zip(&b)
                .map(|(x, y)| if *y > 0.0 { *x } else { 0.0 })
                .collect();
            assert_eq!(bits(&zm), bits(&serial_zm), "{rows}x{width} zip map");
            let serial_rp: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x.max(0.0) * y).collect();
            assert_eq!(bits(&rp), bits(&serial_rp), "{rows}x{width} rows pass");
            let mut serial_gb = gb0.clone();
            for row in a.chunks_exact(width) {
                for (gb, g) in serial_gb.iter_mut().zip(row) {
                    *gb += g;
                }
            }
            assert_eq!(bits(&gb), bits(&serial_gb), "{rows}x{width} column sums");
        }
    }

    /// A layer's output as the learner computed it before its forward pass took shortcuts: the
    /// bias broadcast into every row, each product accumulated onto it over the whole batch,
    /// then the ReLU.
    fn broadcast_path(ops: &[(Vec<f32>, Vec<f32>, usize)], b: &[f32], relu: bool) -> Vec<f32> {
        let o = b.len();
        let rows = ops[0].0.len() / ops[0].2;
        let mut out: Vec<f32> = (0..rows).flat_map(|_| b.iter().copied()).collect();
        for (xs, ws, i) in ops {
            // SAFETY: out rows×O, xs rows×I, ws O×I.
            unsafe {
                product(
                    (rows, o, *i),
                    (out.as_mut_ptr(), o as isize, 1),
                    true,
                    (xs.as_ptr(), *i as isize, 1),
                    (ws.as_ptr(), 1, *i as isize),
                    true,
                );
            }
        }
        if relu {
            out.iter_mut().for_each(|y| *y = y.max(0.0));
        }
        out
    }

    /// A part of `rows` random inputs of width I into O outputs, and its operands.
    fn random_part<const I: usize, const O: usize>(
        dev: &Dev,
        rng: &mut crate::rng::Pcg32,
        rows: usize,
    ) -> (Part, (Vec<f32>, Vec<f32>, usize)) {
        let mut draw = |n: usize| (0..n).map(|_| rng.symmetric()).collect::<Vec<f32>>();
        let (xs, ws) = (draw(rows * I), draw(O * I));
        let x: Batch<I> = dev.tensor_from_vec(xs.clone(), (rows, Const::<I>));
        let w: Tensor<Rank2<O, I>, f32, Dev> = dev.tensor_from_vec(ws.clone(), (Const, Const));
        (Part::new(x, &w, Grads::NONE).0, (xs, ws, I))
    }

    /// The fused layers' outputs (a hidden layer's product written unread with the bias in the
    /// ReLU's pass; thin layers in row blocks, the critic's first layer of three products
    /// among them) give the bits of the broadcast path, on one thread and on the pool, at the
    /// widths and batches of an update and at the edges: 2 rows, few enough values for gemm's
    /// horizontal kernels, batches just under, at and over two blocks, a last block longer
    /// than the others.
    #[test]
    fn fused_layers_match_the_broadcast_path() {
        type Make =
            dyn Fn(&Dev, &mut crate::rng::Pcg32) -> Vec<(Part, (Vec<f32>, Vec<f32>, usize))> + Sync;
        fn check<const O: usize>(rows: usize, relu: bool, make: &Make, pool: &rayon::ThreadPool) {
            for on_pool in [false, true] {
                let run = || {
                    let dev = Dev::seed_from_u64(rows as u64);
                    let mut rng = crate::rng::Pcg32::for_env(rows as u64, O as u64);
                    let (parts, ops): (Vec<Part>, Vec<_>) =
                        make(&dev, &mut rng).into_iter().unzip();
                    let b: Vec<f32> = (0..O).map(|_| rng.symmetric()).collect();
                    let bias: Tensor<Rank1<O>, f32, Dev> = dev.tensor_from_vec(b.clone(), (Const,));
                    let old = broadcast_path(&ops, &b, relu);
                    let (y, y_rows) = fused(parts, &bias, relu, false, NoneTape);
                    assert_eq!(host(&y), y_rows.as_slice());
                    (old, host(&y), ops.iter().map(|op| op.2).collect::<Vec<_>>())
                };
                let (old, new, inputs) = if on_pool { pool.install(run) } else { run() };
                assert_eq!(
                    bits(&new),
                    bits(&old),
                    "{rows} rows, inputs {inputs:?} -> {O}, relu {relu}, pool {on_pool}"
                );
            }
        }
        let pool = two_threads();
        let one = |rows: usize| {
            move |dev: &Dev, rng: &mut crate::rng::Pcg32| {
                vec![random_part::<256, 256>(dev, rng, rows)]
            }
        };
        let first = |rows: usize| {
            move |dev: &Dev, rng: &mut crate::rng::Pcg32| {
                vec![random_part::<12, 256>(dev, rng, rows)]
            }
        };
        let critic = |rows: usize| {
            move |dev: &Dev, rng: &mut crate::rng::Pcg32| {
                vec![
                    random_part::<12, 256>(dev, rng, rows),
                    random_part::<3, 256>(dev, rng, rows),
                    random_part::<2, 256>(dev, rng, rows),
                ]
            }
        };
        for rows in [2, 3, 128, 511, 512, 513, 767, 1000, 4096, 8192] {
            check::<256>(rows, true, &one(rows), &pool);
            check::<256>(rows, true, &first(rows), &pool);
            for relu in [true, false] {
                check::<256>(rows, relu, &critic(rows), &pool);
            }
        }
        let narrow = |rows: usize| {
            move |dev: &Dev, rng: &mut crate::rng::Pcg32| {
                vec![
                    random_part::<12, 64>(dev, rng, rows),
                    random_part::<2, 64>(dev, rng, rows),
                ]
            }
        };
        let out3 = |rows: usize| {
            move |dev: &Dev, rng: &mut crate::rng::Pcg32| {
                vec![random_part::<256, 3>(dev, rng, rows)]
            }
        };
        for rows in [2, 5, 85, 86, 1024, 2047, 2048, 5000] {
            check::<64>(rows, true, &narrow(rows), &pool);
            check::<64>(
                rows,
                true,
                &move |d: &Dev, r: &mut crate::rng::Pcg32| vec![random_part::<12, 64>(d, r, rows)],
                &pool,
            );
            check::<3>(rows, false, &out3(rows), &pool);
        }
    }

    /// The backward's fused pass (ReLU mask, then the bias gradient's column sums) gives the bits
    /// of the threaded mask pass followed by the column sums, also where the mask meets NaN and
    /// infinite gradients.
    #[test]
    fn mask_column_sums_match_the_two_passes() {
        let mut rng = crate::rng::Pcg32::for_env(5, 0);
        let pool = two_threads();
        for (rows, width) in [(8192, 256), (1000, 130), (128, 256), (300, 3), (7, 1)] {
            let n = rows * width;
            let mut g: Vec<f32> = (0..n).map(|_| rng.symmetric()).collect();
            let y: Vec<f32> = (0..n).map(|_| rng.symmetric().max(0.0)).collect();
            g[n / 2] = f32::NAN;
            g[n - 1] = f32::INFINITY;
            let gb0: Vec<f32> = (0..width).map(|_| rng.symmetric()).collect();
            let (mut two_g, mut two_gb) = (g.clone(), gb0.clone());
            pool.install(|| {
                rows_pass(&mut two_g, width, |i, c| {
                    for (g, y) in c.iter_mut().zip(&y[i..]) {
                        *g *= if *y > 0.0 { 1.0 } else { 0.0 };
                    }
                })
            });
            for row in two_g.chunks_exact(width) {
                for (gb, g) in two_gb.iter_mut().zip(row) {
                    *gb += g;
                }
            }
            let mut gb = gb0.clone();
            mask_column_sums(&mut g, &y, &mut gb);
            assert_eq!(bits(&g), bits(&two_g), "{rows}x{width} mask");
            assert_eq!(bits(&gb), bits(&two_gb), "{rows}x{width} sums");
        }
    }

    /// The products give the same bits on one thread and on the pool, for the shapes of an
    /// update (forward x·Wᵀ, dW = gᵀ·x whose inner dimension is the batch, the n = 1 and m = 1
    /// paths): a run's results do not depend on the thread count.
    #[test]
    fn products_are_the_same_on_any_thread_count() {
        let mut rng = crate::rng::Pcg32::for_env(1, 0);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for (m, n, k, lhs_t) in [
            (1024, 256, 256, false),
            (256, 256, 1024, true),
            (4096, 1, 256, false),
            (1, 256, 4096, true),
        ] {
            let lhs: Vec<f32> = (0..m * k).map(|_| rng.symmetric()).collect();
            let rhs: Vec<f32> = (0..k * n).map(|_| rng.symmetric()).collect();
            let run = |par: bool| {
                let (lhs, rhs) = (&lhs, &rhs);
                pool.install(move || {
                    let mut out = vec![0.25f32; m * n];
                    let l = if lhs_t {
                        (lhs.as_ptr(), 1, m as isize)
                    } else {
                        (lhs.as_ptr(), k as isize, 1)
                    };
                    let par = if par {
                        gemm19::Parallelism::Rayon(2)
                    } else {
                        gemm19::Parallelism::None
                    };
                    // SAFETY: out m×n, lhs m×k (or its transpose's storage), rhs k×n.
                    unsafe {
                        gemm19::gemm(
                            m,
                            n,
                            k,
                            out.as_mut_ptr(),
                            1,
                            n as isize,
                            true,
                            l.0,
                            l.2,
                            l.1,
                            rhs.as_ptr(),
                            1,
                            n as isize,
                            1.0,
                            1.0,
                            false,
                            false,
                            false,
                            par,
                        );
                    }
                    out
                })
            };
            let (a, b) = (run(false), run(true));
            let d = a
                .iter()
                .zip(&b)
                .filter(|(x, y)| x.to_bits() != y.to_bits())
                .count();
            assert_eq!(d, 0, "{m}x{n}x{k}: {d} of {} differ", m * n);
        }
    }
}
