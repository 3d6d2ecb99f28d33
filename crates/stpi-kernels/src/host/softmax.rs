//! The attention softmax under a boolean mask of visible keys, and its derivative.

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;
use burn::tensor::DType;

use super::exp_erf::exp;
use super::reduce::{dot, lane_max, lane_sum};
use super::{contiguous, dense, par_fill, tensor, values, written};

/// Fill value for hidden scores: finite, so a row with no visible key becomes a uniform average
/// instead of NaN (as openpi and HF do).
pub(crate) const MASKED_SCORE: f32 = -2.381_976_3e38;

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
pub(crate) fn masked_softmax(scores: &FlexTensor, visible: &FlexTensor, scale: f32) -> FlexTensor {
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
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        let rows = slots.chunks_mut(k_len).zip(xs[start..].chunks(k_len));
        for (i, (row_out, row)) in rows.enumerate() {
            let m = mask_row(start / k_len + i, rows_per_batch, q_len) * k_len;
            let seen = &seen[m..m + k_len];
            // The scaled scores go to the output first, so that the max, the exponentials and
            // their sum below are separate passes the compiler vectorises.
            for ((slot, &x), &seen) in row_out.iter_mut().zip(row).zip(seen) {
                slot.write(if seen != 0 { scale * x } else { MASKED_SCORE });
            }
            // SAFETY: the loop just above wrote every slot of `row_out`: it zips the row's
            // `k_len` slots with a score row and a flag slice of `k_len` each.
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
    };
    // SAFETY: chunks hold whole rows, and each output row zips with the score row of the same
    // index and length and with a `k_len`-long slice of mask flags, so every slot is written.
    let out = unsafe { par_fill(xs.len(), k_len, fill) };
    tensor(out, shape)
}

/// ∂L/∂scores of [`masked_softmax`] from its output `probs` and ∂L/∂probs:
/// `scale · p ⊙ (g − Σ g ⊙ p)` at visible keys, 0 at hidden ones (their scores were replaced).
pub(crate) fn masked_softmax_backward(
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
    assert_eq!(
        ps.len(),
        gs.len(),
        "softmax backward: gradient and output differ in size"
    );
    let seen = &visible.storage::<u8>()[visible.layout().start_offset()..];
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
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
    };
    // SAFETY: chunks hold whole rows, the probabilities and the gradient have the output's
    // length (asserted), so every output row meets a row of each and its loop writes each of
    // its slots.
    let out = unsafe { par_fill(ps.len(), k_len, fill) };
    tensor(out, shape)
}
