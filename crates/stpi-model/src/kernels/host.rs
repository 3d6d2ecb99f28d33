//! The kernels themselves, on Flex tensors: a strided batched matmul that writes its output
//! once, and row- or element-parallel passes, with their derivatives, for GELU, GeGLU, RMS and
//! layer normalisation, RoPE, the masked softmax and the embedding lookup, plus Σx²; `exp` and
//! `erf` are branch-free polynomials so that those passes vectorise.
//!
//! Every pass splits its output into fixed chunks over the rayon pool, so a result never
//! depends on the thread count or on scheduling (bit-exact resume and data-parallel runs rely
//! on that). Outputs are written into uninitialised capacity: Flex's own `empty` zero-fills a
//! byte vector and then copies it into an aligned one, which cost a fifth of a CPU training
//! step's single-threaded time.

use std::mem::MaybeUninit;
use std::ops::Range;

use burn::backend::flex::{FlexTensor, Layout};
use burn::tensor::{Bytes, DType, Shape};
use rayon::prelude::*;

/// Elements per parallel chunk of an elementwise pass: large enough that the split costs
/// nothing next to the work, small enough to spread a [676, 3072] activation over the pool.
const CHUNK: usize = 1 << 14;

/// Below this many multiply-adds a matrix runs on one thread (about 50 µs of gemm at the
/// step's small shapes). With the pool's threads kept awake (`on_compute_pool`) splitting pays
/// well below Flex's own threshold, 192³, which left the adaRMS conditioning's 2 × 1152 · Wᵀ and
/// the expert's 32-row products on one thread: 55–57 ms per mid step, against 32 ms split.
const PARALLEL_GEMM_OPS: usize = 96 * 96 * 96;

/// Output columns per task when [`matmul`] splits a product with a transposed rhs itself: one
/// AVX-512 microkernel panel (64 rows of gemm's transposed problem), and a fixed width so that
/// the result does not depend on the thread count.
const SPLIT_COLUMNS: usize = 64;

/// Above this many output columns gemm's own threading packs the transposed rhs per thread and
/// is as fast as the split (measured at 676 × 768 → 3072: 5 % faster; at ≤ 768 columns the split
/// is 15–100 % faster).
const SPLIT_MAX_COLUMNS: usize = 2048;

/// The first element of an output matrix, shared by tasks that write disjoint columns of it.
#[derive(Clone, Copy)]
struct Columns(*mut f32);

// SAFETY: every task holding the pointer writes its own columns only.
unsafe impl Send for Columns {}
unsafe impl Sync for Columns {}

impl Columns {
    /// Through a method, so that closures capture the whole (`Send`) wrapper.
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// `tensor` laid out densely, copied only when its layout is not already.
fn contiguous(tensor: &FlexTensor) -> FlexTensor {
    if tensor.is_contiguous() {
        tensor.clone()
    } else {
        tensor.to_contiguous()
    }
}

/// A contiguous f32 view of `tensor`.
fn dense(tensor: &FlexTensor) -> FlexTensor {
    assert_eq!(tensor.dtype(), DType::F32, "fused kernels take f32 tensors");
    contiguous(tensor)
}

/// `slots` as the values written into them.
///
/// # Safety
/// Every slot must have been written.
unsafe fn written(slots: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    // SAFETY: `MaybeUninit<f32>` has the layout of `f32`, and the caller guarantees that every
    // slot is initialised.
    unsafe { &mut *(slots as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

fn values(tensor: &FlexTensor) -> &[f32] {
    let start = tensor.layout().start_offset();
    &tensor.storage::<f32>()[start..start + tensor.layout().num_elements()]
}

fn tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    debug_assert_eq!(values.len(), shape.num_elements());
    FlexTensor::new(
        Bytes::from_elems(values),
        Layout::contiguous(shape),
        DType::F32,
    )
}

/// A vector of `len` values, each chunk of `CHUNK` (a multiple of `row` when rows must stay
/// whole) written once by `fill(first_index, chunk)` on the pool.
fn par_fill(
    len: usize,
    row: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync,
) -> Vec<f32> {
    let chunk = (CHUNK / row.max(1)).max(1) * row.max(1);
    let mut out = Vec::with_capacity(len);
    let slots = &mut out.spare_capacity_mut()[..len];
    if len <= chunk {
        // One chunk: handing it to the pool would only add a thread hop.
        fill(0, slots);
    } else {
        slots
            .par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, slots)| fill(i * chunk, slots));
    }
    // SAFETY: the chunks cover 0..len and `fill` writes every slot of its chunk.
    unsafe { out.set_len(len) };
    out
}

/// Two outputs of `len` values written chunk by chunk in one pass, as [`par_fill`].
fn par_fill2(
    len: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>], &mut [MaybeUninit<f32>]) + Sync,
) -> (Vec<f32>, Vec<f32>) {
    let mut a = Vec::with_capacity(len);
    let mut b = Vec::with_capacity(len);
    a.spare_capacity_mut()[..len]
        .par_chunks_mut(CHUNK)
        .zip(b.spare_capacity_mut()[..len].par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(i, (sa, sb))| fill(i * CHUNK, sa, sb));
    // SAFETY: the chunks cover 0..len in both vectors and `fill` writes every slot.
    unsafe {
        a.set_len(len);
        b.set_len(len);
    }
    (a, b)
}

/// Whether the last two axes of `tensor` are a transposed view of a dense matrix: its columns,
/// not its rows, are contiguous.
pub(super) fn is_transposed(tensor: &FlexTensor) -> bool {
    let layout = tensor.layout();
    let rank = layout.num_dims();
    let (shape, strides) = (layout.shape(), layout.strides());
    rank >= 2
        && shape[rank - 2] > 1
        && shape[rank - 1] > 1
        && strides[rank - 2] == 1
        && strides[rank - 1] != 1
}

/// `lhs · rhs` over matching batch dimensions: lhs [..., m, k], rhs [..., k, n] → [..., m, n].
/// Any strides are read in place, so a transposed operand (`swap_dims` of the last two axes,
/// as every backward product takes) costs no copy.
pub(super) fn matmul(lhs: &FlexTensor, rhs: &FlexTensor) -> FlexTensor {
    let (ll, rl) = (lhs.layout(), rhs.layout());
    let rank = ll.num_dims();
    assert!(
        rank >= 2 && rl.num_dims() == rank,
        "fused matmul: operands of equal rank ≥ 2"
    );
    let (ls, rs) = (ll.shape(), rl.shape());
    assert_eq!(
        ls[..rank - 2],
        rs[..rank - 2],
        "fused matmul: batch dimensions must match"
    );
    let (m, k, n) = (ls[rank - 2], ls[rank - 1], rs[rank - 1]);
    assert_eq!(rs[rank - 2], k, "fused matmul: inner dimensions must match");
    let batch: usize = ls[..rank - 2].iter().product();
    let mut out_dims = ls.to_vec();
    out_dims[rank - 1] = n;
    let out_shape = Shape::from(out_dims);
    if k == 0 {
        return tensor(vec![0.0; batch * m * n], out_shape);
    }

    let batch_offsets = |layout: &Layout| -> Vec<isize> {
        let dims = &layout.shape()[..rank - 2];
        let strides = &layout.strides()[..rank - 2];
        (0..batch)
            .map(|mut b| {
                let mut offset = layout.start_offset() as isize;
                for (&dim, &stride) in dims.iter().zip(strides).rev() {
                    offset += (b % dim) as isize * stride;
                    b /= dim;
                }
                offset
            })
            .collect()
    };
    let (l_off, r_off) = (batch_offsets(ll), batch_offsets(rl));
    let (l_rs, l_cs) = (ll.strides()[rank - 2], ll.strides()[rank - 1]);
    let (r_rs, r_cs) = (rl.strides()[rank - 2], rl.strides()[rank - 1]);
    let (l_data, r_data) = (lhs.storage::<f32>(), rhs.storage::<f32>());

    let per_matrix = m * n;
    // Columns `cols` of output matrix `b`, whose first element is at `dst`.
    let run = |b: usize, dst: *mut f32, cols: Range<usize>, parallelism: gemm::Parallelism| {
        // SAFETY: the offsets and strides come from the operands' own layouts, so every element
        // gemm reads lies in their storage; `dst` starts one m × n row-major matrix, of which
        // gemm writes the columns `cols` in full without reading them (`read_dst` false).
        unsafe {
            gemm::gemm(
                m,
                cols.len(),
                k,
                dst.add(cols.start),
                1,
                n as isize,
                false,
                l_data.as_ptr().offset(l_off[b]),
                l_cs,
                l_rs,
                r_data
                    .as_ptr()
                    .offset(r_off[b] + cols.start as isize * r_cs),
                r_cs,
                r_rs,
                0.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
    };
    let whole = |b: usize, dst: &mut [MaybeUninit<f32>], parallelism| {
        run(b, dst.as_mut_ptr().cast(), 0..n, parallelism);
    };

    let mut out = Vec::with_capacity(batch * per_matrix);
    let slots = &mut out.spare_capacity_mut()[..batch * per_matrix];
    let large = m * n * k >= PARALLEL_GEMM_OPS;
    // An rhs with strided rows (a weight's transpose, in every input gradient): gemm's own
    // threading first repacks all of it on the calling thread while the pool waits, so the
    // columns are split here instead, each block repacked by the thread that multiplies it.
    // Decided by the shape alone, never the thread count: on at most 64 rows gemm sums a
    // block's products in other depth blocks than a whole matrix's, so a product split on some
    // thread counts and not on others would differ in its last bits.
    let split = large && r_cs != 1 && n <= SPLIT_MAX_COLUMNS;
    // As many matrices as threads, or a multiple (attention's per-sample products): one thread
    // per matrix, since gemm's two threads on one of the mid-size step's 338 × 2704 × 64
    // attention products ran at only 1.4× one thread's rate.
    let threads = rayon::current_num_threads();
    let one_per_thread = batch >= 2 * threads || batch.is_multiple_of(threads);
    if batch * m * n * k < PARALLEL_GEMM_OPS {
        for (b, dst) in slots.chunks_mut(per_matrix.max(1)).enumerate() {
            whole(b, dst, gemm::Parallelism::None);
        }
    } else if split {
        let blocks = n.div_ceil(SPLIT_COLUMNS);
        let dst = Columns(slots.as_mut_ptr().cast());
        (0..batch * blocks).into_par_iter().for_each(|task| {
            let (b, block) = (task / blocks, task % blocks);
            let cols = block * SPLIT_COLUMNS..n.min((block + 1) * SPLIT_COLUMNS);
            // SAFETY: matrix `b` of the output starts `b` matrices into it.
            run(
                b,
                unsafe { dst.get().add(b * per_matrix) },
                cols,
                gemm::Parallelism::None,
            );
        });
    } else if !large || one_per_thread {
        slots
            .par_chunks_mut(per_matrix.max(1))
            .enumerate()
            .for_each(|(b, dst)| whole(b, dst, gemm::Parallelism::None));
    } else {
        // Fewer large matrices than threads: gemm threads each one.
        for (b, dst) in slots.chunks_mut(per_matrix).enumerate() {
            whole(b, dst, gemm::Parallelism::Rayon(0));
        }
    }
    // SAFETY: every matrix of the output was written above.
    unsafe { out.set_len(batch * per_matrix) };
    tensor(out, out_shape)
}

/// eˣ without a libm call, so the loops that use it vectorise: x = n·ln 2 + r with |r| ≤ ln 2 / 2
/// (Cody–Waite, ln 2 split in two so n·ln 2 is exact), eʳ by its degree-7 Taylor polynomial
/// (relative error below 2⁻²³ there), 2ⁿ built in the exponent bits. Below ln(2⁻¹²⁶) the result is
/// 0 (as f32 `exp` underflows there, bar subnormals) and above ln(f32::MAX) it is +∞.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const LOWEST: f32 = -87.336_54; // ln(2⁻¹²⁶)
    const HIGHEST: f32 = 88.722_84; // ln(f32::MAX)
    // Adding and removing 1.5·2²³ rounds to the nearest integer without a `roundf` call.
    const ROUND: f32 = 12_582_912.0;
    let clamped = x.clamp(LOWEST, HIGHEST);
    let n = (clamped * LOG2_E + ROUND) - ROUND;
    let r = (clamped - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // n ∈ [−126, 128]: 2ⁿ is normal up to 127; n = 128 only where x is at HIGHEST, split in two.
    let half = f32::from_bits((((n as i32) / 2 + 127) as u32) << 23);
    let rest = f32::from_bits((((n as i32) - (n as i32) / 2 + 127) as u32) << 23);
    let y = p * half * rest;
    if x < LOWEST {
        0.0
    } else if x > HIGHEST {
        f32::INFINITY
    } else {
        y
    }
}

/// erf(x) without libm's branching `erff`, so that it vectorises: below |x| = ½ its Taylor series
/// to x¹³ (relative error below 10⁻⁷), above it Abramowitz & Stegun 7.1.26 on [`exp`] (absolute
/// error 1.5·10⁻⁷, about 3·10⁻⁷ in f32, where the series would need too many terms). Both are
/// computed and one selected, which keeps the loop branch-free.
#[inline(always)]
fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t
        * (0.254_829_6
            + t * (-0.284_496_74 + t * (1.421_413_8 + t * (-1.453_152_1 + t * 1.061_405_4))));
    let tail = (1.0 - poly * exp(-a * a)).copysign(x);
    // 2/√π · Σ (−1)ⁿ x²ⁿ⁺¹ / (n! (2n + 1)), n ≤ 6.
    let x2 = x * x;
    let series = core::f32::consts::FRAC_2_SQRT_PI
        * x
        * (1.0
            + x2 * (-1.0 / 3.0
                + x2 * (1.0 / 10.0
                    + x2 * (-1.0 / 42.0
                        + x2 * (1.0 / 216.0 + x2 * (-1.0 / 1320.0 + x2 * (1.0 / 9360.0)))))));
    if a < 0.5 { series } else { tail }
}

/// √(2/π), the tanh-GELU's inner scale.
const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const GELU_CUBIC: f32 = 0.044_715;

/// tanh-GELU and its derivative at `x`, through `0.5·(1 + tanh(u)) = σ(2u)`.
#[inline(always)]
fn gelu_tanh(x: f32) -> (f32, f32) {
    let x2 = x * x;
    let two_u = 2.0 * SQRT_2_OVER_PI * x * (1.0 + GELU_CUBIC * x2);
    let s = 1.0 / (1.0 + exp(-two_u));
    let d_two_u = 2.0 * SQRT_2_OVER_PI * (1.0 + 3.0 * GELU_CUBIC * x2);
    (x * s, s + x * s * (1.0 - s) * d_two_u)
}

/// Exact (erf) GELU and its derivative at `x`.
#[inline(always)]
fn gelu_erf(x: f32) -> (f32, f32) {
    let cdf = 0.5 * (1.0 + erf(x * core::f32::consts::FRAC_1_SQRT_2));
    let pdf = exp(-0.5 * x * x)
        * (0.5 * core::f32::consts::FRAC_2_SQRT_PI * core::f32::consts::FRAC_1_SQRT_2);
    (x * cdf, cdf + x * pdf)
}

/// GELU of every element: tanh approximation or, if `exact`, erf.
#[expect(
    clippy::redundant_closure,
    reason = "a function item's `Fn::call` shim stays out of line and the loop stays scalar"
)]
pub(super) fn gelu(x: &FlexTensor, exact: bool) -> FlexTensor {
    // Each branch instantiates the pass with a closure, which (unlike a function item's
    // `Fn::call` shim) inlines into the loop, so the loop vectorises.
    if exact {
        map_gelu(x, |v| gelu_erf(v))
    } else {
        map_gelu(x, |v| gelu_tanh(v))
    }
}

fn map_gelu(x: &FlexTensor, f: impl Fn(f32) -> (f32, f32) + Sync) -> FlexTensor {
    let x = dense(x);
    let xs = values(&x);
    let out = par_fill(xs.len(), 1, |start, slots| {
        for (slot, &v) in slots.iter_mut().zip(&xs[start..]) {
            slot.write(f(v).0);
        }
    });
    tensor(out, x.layout().shape().clone())
}

/// ∂L/∂x of [`gelu`] given ∂L/∂y.
#[expect(
    clippy::redundant_closure,
    reason = "a function item's `Fn::call` shim stays out of line and the loop stays scalar"
)]
pub(super) fn gelu_backward(x: &FlexTensor, grad: &FlexTensor, exact: bool) -> FlexTensor {
    if exact {
        map_gelu_slope(x, grad, |v| gelu_erf(v))
    } else {
        map_gelu_slope(x, grad, |v| gelu_tanh(v))
    }
}

fn map_gelu_slope(
    x: &FlexTensor,
    grad: &FlexTensor,
    f: impl Fn(f32) -> (f32, f32) + Sync,
) -> FlexTensor {
    let (x, grad) = (dense(x), dense(grad));
    let (xs, gs) = (values(&x), values(&grad));
    let out = par_fill(xs.len(), 1, |start, slots| {
        for ((slot, &v), &g) in slots.iter_mut().zip(&xs[start..]).zip(&gs[start..]) {
            slot.write(g * f(v).1);
        }
    });
    tensor(out, x.layout().shape().clone())
}

/// GeGLU: tanh-GELU(gate) · up, elementwise over equal shapes.
pub(super) fn gelu_glu(gate: &FlexTensor, up: &FlexTensor) -> FlexTensor {
    let (gate, up) = (dense(gate), dense(up));
    assert_eq!(
        gate.layout().shape(),
        up.layout().shape(),
        "GeGLU: gate and up differ in shape"
    );
    let (gs, us) = (values(&gate), values(&up));
    let out = par_fill(gs.len(), 1, |start, slots| {
        for ((slot, &g), &u) in slots.iter_mut().zip(&gs[start..]).zip(&us[start..]) {
            slot.write(gelu_tanh(g).0 * u);
        }
    });
    tensor(out, gate.layout().shape().clone())
}

/// (∂L/∂gate, ∂L/∂up) of [`gelu_glu`] given ∂L/∂y, in one pass.
pub(super) fn gelu_glu_backward(
    gate: &FlexTensor,
    up: &FlexTensor,
    grad: &FlexTensor,
) -> (FlexTensor, FlexTensor) {
    let (gate, up, grad) = (dense(gate), dense(up), dense(grad));
    let (gs, us, ds) = (values(&gate), values(&up), values(&grad));
    let (d_gate, d_up) = par_fill2(gs.len(), |start, sg, su| {
        let end = start + sg.len();
        for (i, (slot_g, slot_u)) in (start..end).zip(sg.iter_mut().zip(su.iter_mut())) {
            let (value, slope) = gelu_tanh(gs[i]);
            slot_g.write(ds[i] * us[i] * slope);
            slot_u.write(ds[i] * value);
        }
    });
    let shape = gate.layout().shape().clone();
    (tensor(d_gate, shape.clone()), tensor(d_up, shape))
}

/// Σ aᵢ·bᵢ: sixteen f32 lanes per block of 1024 values (independent adds vectorise; one
/// running sum is a dependency chain at one add per four cycles), the blocks summed in f64.
/// The order is fixed, so the result does not depend on where the caller splits work.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f64 {
    const LANES: usize = 16;
    const BLOCK: usize = 1024;
    let mut total = 0.0f64;
    for (a, b) in a.chunks(BLOCK).zip(b.chunks(BLOCK)) {
        let (a_lanes, b_lanes) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
        let tail: f32 = a_lanes
            .remainder()
            .iter()
            .zip(b_lanes.remainder())
            .map(|(&x, &y)| x * y)
            .sum();
        let mut acc = [0.0f32; LANES];
        for (x, y) in a_lanes.zip(b_lanes) {
            for lane in 0..LANES {
                acc[lane] += x[lane] * y[lane];
            }
        }
        total += acc.iter().map(|&v| f64::from(v)).sum::<f64>() + f64::from(tail);
    }
    total
}

/// `1 / √(mean(x²) + eps)` of one row.
#[inline]
fn inverse_rms(row: &[f32], eps: f64) -> f32 {
    (1.0 / (dot(row, row) / row.len() as f64 + eps).sqrt()) as f32
}

/// Each last-axis row divided by its root mean square: `x / √(mean(x²) + eps)`.
pub(super) fn rms_normalize(x: &FlexTensor, eps: f64) -> FlexTensor {
    let x = dense(x);
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let xs = values(&x);
    let out = par_fill(xs.len(), width, |start, slots| {
        for (row_out, row) in slots.chunks_mut(width).zip(xs[start..].chunks(width)) {
            let r = inverse_rms(row, eps);
            for (slot, &v) in row_out.iter_mut().zip(row) {
                slot.write(v * r);
            }
        }
    });
    tensor(out, shape)
}

/// ∂L/∂x of [`rms_normalize`] given ∂L/∂y: with n = x·r, `r · (g − n · mean(g · n))` per row.
pub(super) fn rms_normalize_backward(x: &FlexTensor, grad: &FlexTensor, eps: f64) -> FlexTensor {
    let (x, grad) = (dense(x), dense(grad));
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let (xs, gs) = (values(&x), values(&grad));
    let out = par_fill(xs.len(), width, |start, slots| {
        let rows = slots
            .chunks_mut(width)
            .zip(xs[start..].chunks(width))
            .zip(gs[start..].chunks(width));
        for ((row_out, row), g) in rows {
            let r = inverse_rms(row, eps);
            let mean = (dot(row, g) * f64::from(r) / width as f64) as f32;
            for ((slot, &v), &d) in row_out.iter_mut().zip(row).zip(g) {
                slot.write(r * (d - v * r * mean));
            }
        }
    });
    tensor(out, shape)
}

/// Fill value for hidden scores: finite, so a row with no visible key becomes a uniform average
/// instead of NaN (as openpi and HF do; see `attention.rs`).
pub(super) const MASKED_SCORE: f32 = -2.381_976_3e38;

/// `mask` ([batch, q_len, k_len] booleans) laid out densely; Flex stores a byte per flag.
fn flags(mask: &FlexTensor) -> FlexTensor {
    assert!(
        matches!(mask.dtype(), DType::Bool(_)),
        "attention mask must be boolean"
    );
    contiguous(mask)
}

/// Row `row` of scores [batch, heads, groups·q_len, k_len] reads mask row (batch, query).
fn mask_row(row: usize, rows_per_batch: usize, q_len: usize) -> usize {
    (row / rows_per_batch) * q_len + row % q_len
}

/// `softmax(scale · scores)` over the last axis with hidden scores set to [`MASKED_SCORE`].
/// scores: [batch, heads, groups·q_len, k_len]; visible: [batch, q_len, k_len].
pub(super) fn masked_softmax(scores: &FlexTensor, visible: &FlexTensor, scale: f32) -> FlexTensor {
    let scores = dense(scores);
    let visible = flags(visible);
    let shape = scores.layout().shape().clone();
    let (rows_per_batch, k_len) = (shape[1] * shape[2], shape[3]);
    let q_len = visible.layout().shape()[1];
    assert_eq!(
        visible.layout().shape()[2],
        k_len,
        "mask and scores differ in key length"
    );
    let (xs, seen) = (
        values(&scores),
        &visible.storage::<u8>()[visible.layout().start_offset()..],
    );
    let out = par_fill(xs.len(), k_len, |start, slots| {
        let rows = slots.chunks_mut(k_len).zip(xs[start..].chunks(k_len));
        for (i, (row_out, row)) in rows.enumerate() {
            let m = mask_row(start / k_len + i, rows_per_batch, q_len) * k_len;
            let seen = &seen[m..m + k_len];
            // The scaled scores go to the output first, so that the max, the exponentials and
            // their sum below are separate passes the compiler vectorises.
            for ((slot, &x), &seen) in row_out.iter_mut().zip(row).zip(seen) {
                slot.write(if seen != 0 { scale * x } else { MASKED_SCORE });
            }
            // SAFETY: every slot of the row was written just above.
            let row_out = unsafe { written(row_out) };
            let max = lane_max(row_out);
            for v in row_out.iter_mut() {
                *v = exp(*v - max);
            }
            let inverse = (1.0 / lane_sum(row_out, |v| v)) as f32;
            for v in row_out.iter_mut() {
                *v *= inverse;
            }
        }
    });
    tensor(out, shape)
}

/// ∂L/∂scores of [`masked_softmax`] from its output `probs` and ∂L/∂probs:
/// `scale · p ⊙ (g − Σ g ⊙ p)` at visible keys, 0 at hidden ones (their scores were replaced).
pub(super) fn masked_softmax_backward(
    probs: &FlexTensor,
    visible: &FlexTensor,
    grad: &FlexTensor,
    scale: f32,
) -> FlexTensor {
    let (probs, grad, visible) = (dense(probs), dense(grad), flags(visible));
    let shape = probs.layout().shape().clone();
    let (rows_per_batch, k_len) = (shape[1] * shape[2], shape[3]);
    let q_len = visible.layout().shape()[1];
    let (ps, gs) = (values(&probs), values(&grad));
    let seen = &visible.storage::<u8>()[visible.layout().start_offset()..];
    let out = par_fill(ps.len(), k_len, |start, slots| {
        let rows = slots
            .chunks_mut(k_len)
            .zip(ps[start..].chunks(k_len))
            .zip(gs[start..].chunks(k_len));
        for (i, ((row_out, p), g)) in rows.enumerate() {
            let m = mask_row(start / k_len + i, rows_per_batch, q_len) * k_len;
            let seen = &seen[m..m + k_len];
            let dot = dot(p, g) as f32;
            for (j, slot) in row_out.iter_mut().enumerate() {
                slot.write(if seen[j] != 0 {
                    scale * p[j] * (g[j] - dot)
                } else {
                    0.0
                });
            }
        }
    });
    tensor(out, shape)
}

/// Σ x², summed per fixed chunk and then over the chunks in order, so the result is the same
/// on any number of threads.
pub(super) fn square_sum(x: &FlexTensor) -> FlexTensor {
    let x = dense(x);
    let xs = values(&x);
    let partial: Vec<f64> = xs
        .par_chunks(CHUNK)
        .map(|chunk| dot(chunk, chunk))
        .collect();
    tensor(
        vec![partial.iter().sum::<f64>() as f32],
        Shape::from(vec![1]),
    )
}

/// Token ids as rows of a table of `rows` rows.
fn row_indices(ids: &FlexTensor, rows: usize) -> Vec<usize> {
    let ids = contiguous(ids);
    let (start, len) = (ids.layout().start_offset(), ids.layout().num_elements());
    let row = |id: i64| {
        assert!(
            (0..rows as i64).contains(&id),
            "embedding: token id {id} outside the table's {rows} rows"
        );
        id as usize
    };
    match ids.dtype() {
        DType::I64 => ids.storage::<i64>()[start..start + len]
            .iter()
            .map(|&id| row(id))
            .collect(),
        DType::I32 => ids.storage::<i32>()[start..start + len]
            .iter()
            .map(|&id| row(id.into()))
            .collect(),
        other => panic!("embedding: token ids must be i64 or i32, not {other:?}"),
    }
}

/// Rows of `table` [rows, width] at `ids` [..] → [.., width].
pub(super) fn embedding(table: &FlexTensor, ids: &FlexTensor) -> FlexTensor {
    let table = dense(table);
    let (rows, width) = (table.layout().shape()[0], table.layout().shape()[1]);
    let (values, index) = (values(&table), row_indices(ids, rows));
    let out = par_fill(index.len() * width, width, |start, slots| {
        for (row_out, &id) in slots.chunks_mut(width).zip(&index[start / width.max(1)..]) {
            for (slot, &v) in row_out
                .iter_mut()
                .zip(&values[id * width..(id + 1) * width])
            {
                slot.write(v);
            }
        }
    });
    let mut dims = ids.layout().shape().to_vec();
    dims.push(width);
    tensor(out, Shape::from(dims))
}

/// ∂L/∂table of [`embedding`] from ∂L/∂out [.., width]: row r sums the gradients of the tokens
/// with id r, in token order. Each chunk of rows zeroes and fills itself, so the table's
/// gradient is built over the pool in one pass.
pub(super) fn embedding_backward(grad: &FlexTensor, ids: &FlexTensor, rows: usize) -> FlexTensor {
    let grad = dense(grad);
    let width = grad.layout().shape()[grad.layout().num_dims() - 1];
    let (grads, index) = (values(&grad), row_indices(ids, rows));
    // Tokens by row; the sort is stable, so within a row they stay in token order.
    let mut by_row: Vec<usize> = (0..index.len()).collect();
    by_row.sort_by_key(|&t| index[t]);
    let out = par_fill(rows * width, width, |start, slots| {
        slots.fill(MaybeUninit::new(0.0));
        // SAFETY: every slot of the chunk was written just above.
        let slots = unsafe { written(slots) };
        let first = start / width.max(1);
        let end = first + slots.len() / width.max(1);
        let from = by_row.partition_point(|&t| index[t] < first);
        for &t in by_row[from..].iter().take_while(|&&t| index[t] < end) {
            let row = &mut slots[(index[t] - first) * width..][..width];
            for (acc, &g) in row.iter_mut().zip(&grads[t * width..(t + 1) * width]) {
                *acc += g;
            }
        }
    });
    tensor(out, Shape::from(vec![rows, width]))
}

/// Rotary embedding in the split-half layout: with x = [x₁, x₂] along the last axis,
/// `[x₁·cos − x₂·sin, x₂·cos + x₁·sin]`, reading x [batch, heads, seq, head_dim] at its strides
/// (the heads come out of a projection as a transposed view) and cos/sin [batch, 1, seq,
/// head_dim] with equal halves. `sign = −1` rotates the other way, which is the backward pass:
/// the gradient of a rotation is the inverse rotation.
pub(super) fn rope(x: &FlexTensor, cos: &FlexTensor, sin: &FlexTensor, sign: f32) -> FlexTensor {
    let x = if x.layout().strides()[3] == 1 {
        x.clone()
    } else {
        dense(x)
    };
    let (cos, sin) = (dense(cos), dense(sin));
    let shape = x.layout().shape().clone();
    let (heads, seq, width) = (shape[1], shape[2], shape[3]);
    let half = width / 2;
    assert_eq!(
        cos.layout().shape()[2],
        seq,
        "rope tables cover another sequence length"
    );
    assert_eq!(
        cos.layout().shape()[3],
        width,
        "rope tables have another head width"
    );
    let strides = x.layout().strides().to_vec();
    let (data, start) = (x.storage::<f32>(), x.layout().start_offset() as isize);
    let (cs, ss) = (values(&cos), values(&sin));
    let out = par_fill(shape.num_elements(), width, |first, slots| {
        for (i, row_out) in slots.chunks_mut(width).enumerate() {
            let row = first / width + i;
            let (b, h, s) = (row / (heads * seq), (row / seq) % heads, row % seq);
            let offset =
                start + b as isize * strides[0] + h as isize * strides[1] + s as isize * strides[2];
            let xr = &data[offset as usize..offset as usize + width];
            let table = (b * seq + s) * width;
            let (c, sn) = (&cs[table..table + width], &ss[table..table + width]);
            let (out1, out2) = row_out.split_at_mut(half);
            for j in 0..half {
                out1[j].write(xr[j] * c[j] - sign * xr[half + j] * sn[j]);
                out2[j].write(xr[half + j] * c[half + j] + sign * xr[j] * sn[half + j]);
            }
        }
    });
    tensor(out, shape)
}

/// Σ f(xᵢ) over sixteen f32 lanes, in a fixed order (see [`dot`]).
#[inline]
fn lane_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    const LANES: usize = 16;
    let blocks = row.chunks_exact(LANES);
    let tail: f32 = blocks.remainder().iter().map(|&v| f(v)).sum();
    let mut acc = [0.0f32; LANES];
    for block in blocks {
        for lane in 0..LANES {
            acc[lane] += f(block[lane]);
        }
    }
    acc.iter().map(|&v| f64::from(v)).sum::<f64>() + f64::from(tail)
}

/// The largest value of `row` (−∞ when empty), over sixteen lanes so that the loop vectorises.
fn lane_max(row: &[f32]) -> f32 {
    const LANES: usize = 16;
    let blocks = row.chunks_exact(LANES);
    let tail = blocks
        .remainder()
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    let mut acc = [f32::NEG_INFINITY; LANES];
    for block in blocks {
        for lane in 0..LANES {
            acc[lane] = acc[lane].max(block[lane]);
        }
    }
    acc.into_iter().fold(tail, f32::max)
}

/// Mean and `1 / √(var + eps)` (biased variance, two-pass) of one row.
#[inline]
fn moments(row: &[f32], eps: f64) -> (f32, f32) {
    let n = row.len() as f64;
    let mean = (lane_sum(row, |v| v) / n) as f32;
    let var = lane_sum(row, |v| (v - mean) * (v - mean)) / n;
    (mean, (1.0 / (var + eps).sqrt()) as f32)
}

/// LayerNorm over the last axis: `(x − mean) / √(var + eps) · weight + bias`.
pub(super) fn layer_norm(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    eps: f64,
) -> FlexTensor {
    let (x, weight, bias) = (dense(x), dense(weight), dense(bias));
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let (xs, w, b) = (values(&x), values(&weight), values(&bias));
    let out = par_fill(xs.len(), width, |start, slots| {
        for (row_out, row) in slots.chunks_mut(width).zip(xs[start..].chunks(width)) {
            let (mean, r) = moments(row, eps);
            for (j, slot) in row_out.iter_mut().enumerate() {
                slot.write((row[j] - mean) * r * w[j] + b[j]);
            }
        }
    });
    tensor(out, shape)
}

/// (∂L/∂x, ∂L/∂weight, ∂L/∂bias) of [`layer_norm`] given ∂L/∂y. With x̂ the normalised row and
/// ĝ = g·weight: `∂x = r · (ĝ − mean(ĝ) − x̂ · mean(ĝ·x̂))`; the parameter gradients sum g·x̂
/// and g over rows, per fixed block of rows and then over the blocks in order.
pub(super) fn layer_norm_backward(
    x: &FlexTensor,
    weight: &FlexTensor,
    grad: &FlexTensor,
    eps: f64,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let (x, weight, grad) = (dense(x), dense(weight), dense(grad));
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let (xs, w, gs) = (values(&x), values(&weight), values(&grad));
    let rows_per_block = (CHUNK / width.max(1)).max(1);
    let block = rows_per_block * width;
    let mut dx = Vec::with_capacity(xs.len());
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx.spare_capacity_mut()[..xs.len()]
        .par_chunks_mut(block.max(1))
        .enumerate()
        .map(|(i, slots)| {
            let (mut dw, mut db) = (vec![0.0f32; width], vec![0.0f32; width]);
            let start = i * block;
            let rows = slots
                .chunks_mut(width)
                .zip(xs[start..].chunks(width))
                .zip(gs[start..].chunks(width));
            for ((row_out, row), g) in rows {
                let (mean, r) = moments(row, eps);
                let (mut sum_g, mut sum_gx) = (0.0f32, 0.0f32);
                for j in 0..width {
                    let normed = (row[j] - mean) * r;
                    let scaled = g[j] * w[j];
                    sum_g += scaled;
                    sum_gx += scaled * normed;
                    dw[j] += g[j] * normed;
                    db[j] += g[j];
                }
                let (mean_g, mean_gx) = (sum_g / width as f32, sum_gx / width as f32);
                for (j, slot) in row_out.iter_mut().enumerate() {
                    let normed = (row[j] - mean) * r;
                    slot.write(r * (g[j] * w[j] - mean_g - normed * mean_gx));
                }
            }
            (dw, db)
        })
        .collect();
    // SAFETY: the blocks cover every element and each row of a block is written above.
    unsafe { dx.set_len(xs.len()) };
    let (mut dw, mut db) = (vec![0.0f32; width], vec![0.0f32; width]);
    for (pw, pb) in &partials {
        for j in 0..width {
            dw[j] += pw[j];
            db[j] += pb[j];
        }
    }
    let param = Shape::from(vec![width]);
    (
        tensor(dx, shape),
        tensor(dw, param.clone()),
        tensor(db, param),
    )
}

#[cfg(test)]
mod tests {
    use super::{erf, exp};

    #[test]
    fn exp_is_within_two_ulp_of_the_exact_value_over_the_f32_range() {
        let mut x = -87.3f32;
        while x < 88.7 {
            let exact = f64::from(x).exp();
            let relative = ((f64::from(exp(x)) - exact) / exact).abs();
            assert!(
                relative < 2.4e-7,
                "exp({x}) = {} vs {exact}: {relative:e}",
                exp(x)
            );
            x += 0.0137;
        }
        assert_eq!(exp(-88.0), 0.0);
        assert_eq!(exp(-3.0e38), 0.0);
        assert_eq!(exp(89.0), f32::INFINITY);
        assert!(exp(f32::NAN).is_nan());
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn erf_is_within_four_tenths_of_a_millionth_of_libm_and_relatively_exact_near_zero() {
        let mut x = -6.0f32;
        while x < 6.0 {
            let (ours, exact) = (f64::from(erf(x)), libm::erf(f64::from(x)));
            assert!((ours - exact).abs() < 4e-7, "erf({x}) = {ours} vs {exact}");
            if x.abs() < 0.5 && x != 0.0 {
                let relative = ((ours - exact) / exact).abs();
                assert!(
                    relative < 3e-7,
                    "erf({x}) = {ours} vs {exact}: {relative:e}"
                );
            }
            x += 0.000_7;
        }
        assert_eq!(erf(0.0), 0.0);
    }
}
