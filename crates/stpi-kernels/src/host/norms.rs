//! RMS and layer normalisation over the last axis, with their derivatives.

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;
use burn::tensor::Shape;
use rayon::prelude::*;

use super::reduce::{dot, lane_sum};
use super::{CHUNK, dense, par_fill, tensor, values};

/// `1 / √(mean(x²) + eps)` of one row.
#[inline]
fn inverse_rms(row: &[f32], eps: f64) -> f32 {
    (1.0 / (dot(row, row) / row.len() as f64 + eps).sqrt()) as f32
}

/// Each last-axis row divided by its root mean square: `x / √(mean(x²) + eps)`.
pub(crate) fn rms_normalize(x: &FlexTensor, eps: f64) -> FlexTensor {
    let x = dense(x);
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let xs = values(&x);
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        for (row_out, row) in slots.chunks_mut(width).zip(xs[start..].chunks(width)) {
            let r = inverse_rms(row, eps);
            for (slot, &v) in row_out.iter_mut().zip(row) {
                slot.write(v * r);
            }
        }
    };
    // SAFETY: chunks hold whole rows of the output, and each output row zips with the input
    // row of the same index and length, so every slot is written.
    let out = unsafe { par_fill(xs.len(), width, fill) };
    tensor(out, shape)
}

/// ∂L/∂x of [`rms_normalize`] given ∂L/∂y: with n = x·r, `r · (g − n · mean(g · n))` per row.
pub(crate) fn rms_normalize_backward(x: &FlexTensor, grad: &FlexTensor, eps: f64) -> FlexTensor {
    let (x, grad) = (dense(x), dense(grad));
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let (xs, gs) = (values(&x), values(&grad));
    assert_eq!(
        xs.len(),
        gs.len(),
        "RMS backward: gradient and input differ in size"
    );
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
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
    };
    // SAFETY: chunks hold whole rows, and x and the gradient have the output's length
    // (asserted), so each output row zips with an input and a gradient row of its own length
    // and every slot is written.
    let out = unsafe { par_fill(xs.len(), width, fill) };
    tensor(out, shape)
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
pub(crate) fn layer_norm(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    eps: f64,
) -> FlexTensor {
    let (x, weight, bias) = (dense(x), dense(weight), dense(bias));
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let (xs, w, b) = (values(&x), values(&weight), values(&bias));
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        for (row_out, row) in slots.chunks_mut(width).zip(xs[start..].chunks(width)) {
            let (mean, r) = moments(row, eps);
            for (j, slot) in row_out.iter_mut().enumerate() {
                slot.write((row[j] - mean) * r * w[j] + b[j]);
            }
        }
    };
    // SAFETY: chunks hold whole rows, each output row meets the input row of the same index
    // and length, and the inner loop writes each of its slots (or panics on a short weight or
    // bias first).
    let out = unsafe { par_fill(xs.len(), width, fill) };
    tensor(out, shape)
}

/// (∂L/∂x, ∂L/∂weight, ∂L/∂bias) of [`layer_norm`] given ∂L/∂y. With x̂ the normalised row and
/// ĝ = g·weight: `∂x = r · (ĝ − mean(ĝ) − x̂ · mean(ĝ·x̂))`; the parameter gradients sum g·x̂
/// and g over rows, per fixed block of rows and then over the blocks in order.
pub(crate) fn layer_norm_backward(
    x: &FlexTensor,
    weight: &FlexTensor,
    grad: &FlexTensor,
    eps: f64,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let (x, weight, grad) = (dense(x), dense(weight), dense(grad));
    let shape = x.layout().shape().clone();
    let width = shape[shape.num_dims() - 1];
    let (xs, w, gs) = (values(&x), values(&weight), values(&grad));
    assert_eq!(
        xs.len(),
        gs.len(),
        "LayerNorm backward: gradient and input differ in size"
    );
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
    // SAFETY: `dx` has capacity `xs.len()`; the blocks cover all of it in whole rows, and as x
    // and the gradient have that length (asserted), every output row met an input and a
    // gradient row and had each of its slots written above.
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
