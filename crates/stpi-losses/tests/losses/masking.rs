//! Masks hide what they mask: rewriting masked-out predictions (to huge values) and targets (to
//! NaN or out-of-range ids) leaves every loss bit-identical, their gradient exactly 0 and the
//! gradient of the valid elements bit-identical. With nothing valid a loss is exactly 0.

use burn::tensor::{Device, Tensor};
use stpi_losses::{Reduction, caption_cross_entropy, flow_matching_loss, spatial_l1, temporal_l1};

use crate::data::*;
use crate::support::{autodiff_device, float, grad, int, mask, replace_masked};

/// The loss and dloss/dpred for the prediction `pred`; `loss` supplies the other inputs.
fn evaluate<const D: usize>(
    pred: &[f32],
    shape: [usize; D],
    loss: impl FnOnce(Tensor<D>, &Device) -> Tensor<1>,
) -> (f32, Vec<f32>) {
    let device = autodiff_device();
    let pred = float(pred, shape, &device).require_grad();
    let loss = loss(pred.clone(), &device);
    let grads = loss.backward();
    (loss.into_scalar(), grad(&pred, &grads))
}

/// `keep` per element of the prediction.
fn assert_hidden(keep: &[bool], base: (f32, Vec<f32>), rewritten: (f32, Vec<f32>)) {
    assert_eq!(base.0.to_bits(), rewritten.0.to_bits(), "loss changed");
    for (i, &k) in keep.iter().enumerate() {
        if k {
            assert_eq!(
                base.1[i].to_bits(),
                rewritten.1[i].to_bits(),
                "gradient of valid element {i} changed"
            );
        } else {
            assert_eq!(base.1[i], 0.0, "gradient of masked element {i}");
            assert_eq!(
                rewritten.1[i], 0.0,
                "gradient of rewritten masked element {i}"
            );
        }
    }
}

fn assert_zero(what: &str, (loss, grad): (f32, Vec<f32>)) {
    assert_eq!(loss, 0.0, "{what}: loss");
    assert!(grad.iter().all(|&g| g == 0.0), "{what}: gradient {grad:?}");
}

#[test]
fn caption_mask_hides_tokens() {
    let [batch, len, vocab] = CAPTION_SHAPE;
    let keep: Vec<bool> = CAPTION_VALID
        .iter()
        .flat_map(|&valid| std::iter::repeat_n(valid, vocab))
        .collect();
    // Finite: masked logits are hidden only while finite (see caption_cross_entropy).
    let logits: Vec<f32> = CAPTION_LOGITS
        .iter()
        .zip(&keep)
        .map(|(&l, &k)| if k { l } else { 1e3 - 50.0 * l })
        .collect();
    let targets: Vec<i64> = CAPTION_TARGETS
        .iter()
        .zip(&CAPTION_VALID)
        .enumerate()
        .map(|(i, (&t, &v))| if v { t } else { [3, 1_000_000][i % 2] })
        .collect();
    let ce = |targets: Vec<i64>| {
        move |logits, device: &Device| {
            let valid = mask(&CAPTION_VALID, [batch, len], device);
            caption_cross_entropy(logits, int(&targets, [batch, len], device), valid).unwrap()
        }
    };
    assert_hidden(
        &keep,
        evaluate(&CAPTION_LOGITS, CAPTION_SHAPE, ce(CAPTION_TARGETS.to_vec())),
        evaluate(&logits, CAPTION_SHAPE, ce(targets)),
    );
    let none = [false; 10];
    assert_zero(
        "no valid token",
        evaluate(&CAPTION_LOGITS, CAPTION_SHAPE, |logits, device| {
            let valid = mask(&none, [batch, len], device);
            caption_cross_entropy(logits, int(&CAPTION_TARGETS, [batch, len], device), valid)
                .unwrap()
        }),
    );
}

#[test]
fn spatial_mask_hides_elements() {
    let l1 = |target: Vec<f32>, valid: Vec<bool>| {
        move |pred, device: &Device| {
            let target = float(&target, SPATIAL_SHAPE, device);
            spatial_l1(
                pred,
                target,
                mask(&valid, SPATIAL_SHAPE, device),
                Reduction::Mean,
            )
            .unwrap()
        }
    };
    let nan_target = replace_masked(&SPATIAL_TARGET, &SPATIAL_VALID, f32::NAN);
    assert_hidden(
        &SPATIAL_VALID,
        evaluate(
            &SPATIAL_PRED,
            SPATIAL_SHAPE,
            l1(SPATIAL_TARGET.to_vec(), SPATIAL_VALID.to_vec()),
        ),
        evaluate(
            &replace_masked(&SPATIAL_PRED, &SPATIAL_VALID, 1e6),
            SPATIAL_SHAPE,
            l1(nan_target, SPATIAL_VALID.to_vec()),
        ),
    );
    assert_zero(
        "no valid element",
        evaluate(
            &SPATIAL_PRED,
            SPATIAL_SHAPE,
            l1(SPATIAL_TARGET.to_vec(), vec![false; 36]),
        ),
    );
}

#[test]
fn temporal_mask_hides_prompts() {
    let l1 = |target: Vec<f32>, valid: Vec<bool>| {
        move |pred, device: &Device| {
            let target = float(&target, TEMPORAL_SHAPE, device);
            temporal_l1(pred, target, mask(&valid, TEMPORAL_SHAPE, device)).unwrap()
        }
    };
    let nan_target = replace_masked(&TEMPORAL_TARGET, &TEMPORAL_VALID, f32::NAN);
    assert_hidden(
        &TEMPORAL_VALID,
        evaluate(
            &TEMPORAL_PRED,
            TEMPORAL_SHAPE,
            l1(TEMPORAL_TARGET.to_vec(), TEMPORAL_VALID.to_vec()),
        ),
        evaluate(
            &replace_masked(&TEMPORAL_PRED, &TEMPORAL_VALID, 1e6),
            TEMPORAL_SHAPE,
            l1(nan_target, TEMPORAL_VALID.to_vec()),
        ),
    );
    assert_zero(
        "no valid prompt",
        evaluate(
            &TEMPORAL_PRED,
            TEMPORAL_SHAPE,
            l1(TEMPORAL_TARGET.to_vec(), vec![false; 6]),
        ),
    );
}

#[test]
fn flow_masks_hide_padded_steps_and_dims() {
    let [batch, horizon, action_dim] = FLOW_SHAPE;
    // (step, dim) pairs, [batch, horizon, action_dim] flattened.
    let keep: Vec<bool> = FLOW_STEPS
        .iter()
        .flat_map(|&step| FLOW_DIMS_SHARED.iter().map(move |&dim| step && dim))
        .collect();
    let mse = |u: Vec<f32>, steps: Vec<bool>| {
        move |v, device: &Device| {
            let u = float(&u, FLOW_SHAPE, device);
            let steps = mask(&steps, [batch, horizon], device);
            let dims = mask(&FLOW_DIMS_SHARED, [action_dim], device);
            flow_matching_loss(v, u, steps, dims, Reduction::Mean).unwrap()
        }
    };
    assert_hidden(
        &keep,
        evaluate(
            &FLOW_V,
            FLOW_SHAPE,
            mse(FLOW_U.to_vec(), FLOW_STEPS.to_vec()),
        ),
        evaluate(
            &replace_masked(&FLOW_V, &keep, 1e6),
            FLOW_SHAPE,
            mse(
                replace_masked(&FLOW_U, &keep, f32::NAN),
                FLOW_STEPS.to_vec(),
            ),
        ),
    );
    assert_zero(
        "no valid step",
        evaluate(
            &FLOW_V,
            FLOW_SHAPE,
            mse(FLOW_U.to_vec(), vec![false; batch * horizon]),
        ),
    );
}
