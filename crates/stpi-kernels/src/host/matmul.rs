//! The strided batched matmul on gemm: operands read in place at any strides, the output
//! written once, split over the pool by a rule that depends on the shapes alone.

use std::mem::MaybeUninit;
use std::ops::Range;

use burn::backend::flex::{FlexTensor, Layout};
use burn::tensor::Shape;
use rayon::prelude::*;

use super::tensor;

/// Below this many multiply-adds a matrix runs on one thread (about 50 µs of gemm at the
/// step's small shapes). With the pool's threads kept awake (`on_compute_pool`) splitting pays
/// well below Flex's own threshold, 192³ (measured in docs/performance.md, "What changed").
const PARALLEL_GEMM_OPS: usize = 96 * 96 * 96;

/// Output columns per task when [`matmul`] splits a product with a transposed rhs itself: one
/// AVX-512 microkernel panel (64 rows of gemm's transposed problem), and a fixed width so that
/// the result does not depend on the thread count.
const SPLIT_COLUMNS: usize = 64;

/// Above this many output columns gemm's own threading packs the transposed rhs per thread and
/// is as fast as the split; below it the split is faster (docs/performance.md, "What changed").
const SPLIT_MAX_COLUMNS: usize = 2048;

/// The first element of an output matrix, shared by tasks that write disjoint columns of it.
#[derive(Clone, Copy)]
struct Columns(*mut f32);

// SAFETY: a `Columns` is only made in [`matmul`], which hands each pool task a disjoint block
// of the output's columns and reads the output only after every task has finished, so moving
// the pointer to another thread creates no aliased access.
unsafe impl Send for Columns {}

// SAFETY: the tasks sharing one `Columns` write disjoint elements through it and none reads
// through it, so concurrent use from several threads is never a data race.
unsafe impl Sync for Columns {}

impl Columns {
    /// Through a method, so that closures capture the whole (`Send`) wrapper.
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// Whether the last two axes of `tensor` are a transposed view of a dense matrix: its columns,
/// not its rows, are contiguous.
pub(crate) fn is_transposed(tensor: &FlexTensor) -> bool {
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
pub(crate) fn matmul(lhs: &FlexTensor, rhs: &FlexTensor) -> FlexTensor {
    let (ll, rl) = (lhs.layout(), rhs.layout());
    let (batch, m, k, n, out_shape) = product_dims(ll, rl);
    let rank = ll.num_dims();
    if k == 0 {
        return tensor(vec![0.0; batch * m * n], out_shape);
    }

    let (l_off, r_off) = (batch_offsets(ll, batch), batch_offsets(rl, batch));
    let (l_rs, l_cs) = (ll.strides()[rank - 2], ll.strides()[rank - 1]);
    let (r_rs, r_cs) = (rl.strides()[rank - 2], rl.strides()[rank - 1]);
    let (l_data, r_data) = (lhs.storage::<f32>(), rhs.storage::<f32>());
    // gemm reads through raw pointers: every element a layout reaches must lie in its storage.
    assert_within(ll, l_data.len(), "lhs");
    assert_within(rl, r_data.len(), "rhs");

    let per_matrix = m * n;
    // Columns `cols` (within 0..n) of output matrix `b` (below `batch`), whose first element is
    // at `dst`. Every call below passes a `dst` that starts matrix `b` of the output's
    // `batch · m · n` slots, and no two concurrent calls write the same matrix's same columns.
    let run = |b: usize, dst: *mut f32, cols: Range<usize>, parallelism: gemm::Parallelism| {
        debug_assert!(b < batch && cols.end <= n);
        // SAFETY: reads: `l_off[b]` and `r_off[b]` are matrix `b`'s first elements under the
        // operands' layouts, which `assert_within` has checked to stay inside their storage for
        // every index of their shapes; gemm reads rows 0..m and depth 0..k of lhs and depth 0..k
        // and columns `cols` of rhs, all such indices. Writes: `dst` starts one row-major m × n
        // matrix of the output's capacity (the calls' invariant above), of which gemm writes the
        // columns `cols` of every row without reading them (`read_dst` false), and nothing else
        // touches those elements meanwhile.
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
    // per matrix, since gemm threading one small product scales poorly.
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
            // SAFETY: `b < batch`, so `b · m · n` elements in stays within the output's
            // allocation of `batch · m · n` slots.
            let matrix = unsafe { dst.get().add(b * per_matrix) };
            run(b, matrix, cols, gemm::Parallelism::None);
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
    // SAFETY: `out` has capacity `batch · m · n`, and each branch above has written every
    // column of every row of each of the `batch` matrices (the split covers 0..n in blocks).
    unsafe { out.set_len(batch * per_matrix) };
    tensor(out, out_shape)
}

/// (batch, m, k, n, output shape) of `lhs · rhs`; panics unless the operands multiply.
fn product_dims(ll: &Layout, rl: &Layout) -> (usize, usize, usize, usize, Shape) {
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
    (batch, m, k, n, Shape::from(out_dims))
}

/// The storage offset of each of the `batch` matrices of `layout`, in row-major batch order.
fn batch_offsets(layout: &Layout, batch: usize) -> Vec<isize> {
    let rank = layout.num_dims();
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
}

/// Panics unless every element `layout` reaches (at any index of its shape) lies in a storage
/// of `len` elements: the smallest offset at least 0, the largest below `len`.
fn assert_within(layout: &Layout, len: usize, operand: &str) {
    if layout.num_elements() == 0 {
        return;
    }
    let start = layout.start_offset() as isize;
    let (mut lowest, mut highest) = (start, start);
    for (&dim, &stride) in layout.shape().iter().zip(layout.strides()) {
        let reach = (dim as isize - 1) * stride;
        if reach < 0 {
            lowest += reach;
        } else {
            highest += reach;
        }
    }
    assert!(
        lowest >= 0 && (highest as usize) < len,
        "fused matmul: the {operand}'s layout reaches elements {lowest}..={highest} of a \
         {len}-element storage"
    );
}
