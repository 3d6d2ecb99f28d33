//! Sums and maxima over sixteen f32 lanes in a fixed order, so that they vectorise and their
//! result never depends on where a caller splits its work; and Σx² of a whole tensor.

use burn::backend::flex::FlexTensor;
use burn::tensor::Shape;
use rayon::prelude::*;

use super::{CHUNK, dense, tensor, values};

/// Σ aᵢ·bᵢ: sixteen f32 lanes per block of 1024 values (independent adds vectorise; one
/// running sum is a dependency chain at one add per four cycles), the blocks summed in f64.
/// The order is fixed, so the result does not depend on where the caller splits work.
#[inline]
pub(super) fn dot(a: &[f32], b: &[f32]) -> f64 {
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

/// Σ f(xᵢ) over sixteen f32 lanes, in a fixed order (see [`dot`]).
#[inline]
pub(super) fn lane_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f64 {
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
pub(super) fn lane_max(row: &[f32]) -> f32 {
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

/// Σ x², summed per fixed chunk and then over the chunks in order, so the result is the same
/// on any number of threads.
pub(crate) fn square_sum(x: &FlexTensor) -> FlexTensor {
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
