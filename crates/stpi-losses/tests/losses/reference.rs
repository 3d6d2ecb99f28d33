//! Every loss against PyTorch on the random case of `data.py`, values and gradients.
//!
//! Tolerances: the Rust side computes in f32, PyTorch in f64. A loss is a sum of at most 40
//! terms of size ~1, so its f32 rounding error is well below 1e-6 relative; gradient and pair
//! elements get the same 1e-6 relative plus 1e-7 absolute for elements near zero.

use burn::tensor::Device;
use stpi_losses::{
    LossTerms, LossWeights, Reduction, TokenAccuracy, caption_cross_entropy,
    caption_token_accuracy, flow_matching_loss, flow_pair, spatial_l1, temporal_l1, weighted_total,
};

use crate::data::*;
use crate::support::{
    assert_all_close, assert_rel, autodiff_device, float, grad, int, mask, values,
};

const RTOL: f64 = 1e-6;
const ATOL: f64 = 1e-7;

#[test]
fn caption_cross_entropy_matches_pytorch() {
    let device = autodiff_device();
    let [batch, len, _] = CAPTION_SHAPE;
    let logits = float(&CAPTION_LOGITS, CAPTION_SHAPE, &device).require_grad();
    let loss = caption_cross_entropy(
        logits.clone(),
        int(&CAPTION_TARGETS, [batch, len], &device),
        mask(&CAPTION_VALID, [batch, len], &device),
    )
    .unwrap();
    let grads = loss.backward();
    assert_rel("L_LM", loss.into_scalar(), CAPTION_LOSS, RTOL);
    assert_all_close(
        "dL_LM/dlogits",
        &grad(&logits, &grads),
        &CAPTION_GRAD,
        RTOL,
        ATOL,
    );
}

#[test]
fn caption_token_accuracy_matches_pytorch() {
    let device = Device::flex();
    let [batch, len, _] = CAPTION_SHAPE;
    let accuracy = caption_token_accuracy(
        float(&CAPTION_LOGITS, CAPTION_SHAPE, &device),
        int(&CAPTION_TARGETS, [batch, len], &device),
        mask(&CAPTION_VALID, [batch, len], &device),
    )
    .unwrap();
    let valid = CAPTION_VALID.iter().filter(|&&v| v).count();
    assert_eq!(
        accuracy,
        TokenAccuracy {
            correct: CAPTION_CORRECT,
            valid
        }
    );
}

#[test]
fn spatial_l1_matches_pytorch() {
    let device = autodiff_device();
    let pred = float(&SPATIAL_PRED, SPATIAL_SHAPE, &device).require_grad();
    let loss = spatial_l1(
        pred.clone(),
        float(&SPATIAL_TARGET, SPATIAL_SHAPE, &device),
        mask(&SPATIAL_VALID, SPATIAL_SHAPE, &device),
        Reduction::Mean,
    )
    .unwrap();
    let grads = loss.backward();
    assert_rel("L_s", loss.into_scalar(), SPATIAL_LOSS, RTOL);
    assert_all_close(
        "dL_s/dpred",
        &grad(&pred, &grads),
        &SPATIAL_GRAD,
        RTOL,
        ATOL,
    );
}

#[test]
fn temporal_l1_matches_pytorch() {
    let device = autodiff_device();
    let pred = float(&TEMPORAL_PRED, TEMPORAL_SHAPE, &device).require_grad();
    let loss = temporal_l1(
        pred.clone(),
        float(&TEMPORAL_TARGET, TEMPORAL_SHAPE, &device),
        mask(&TEMPORAL_VALID, TEMPORAL_SHAPE, &device),
    )
    .unwrap();
    let grads = loss.backward();
    assert_rel("L_τ", loss.into_scalar(), TEMPORAL_LOSS, RTOL);
    assert_all_close(
        "dL_τ/dpred",
        &grad(&pred, &grads),
        &TEMPORAL_GRAD,
        RTOL,
        ATOL,
    );
}

#[test]
fn flow_matching_loss_matches_pytorch() {
    let device = autodiff_device();
    let [batch, horizon, action_dim] = FLOW_SHAPE;
    let v = float(&FLOW_V, FLOW_SHAPE, &device).require_grad();
    let u = float(&FLOW_U, FLOW_SHAPE, &device);
    let steps = mask(&FLOW_STEPS, [batch, horizon], &device);

    let shared = mask(&FLOW_DIMS_SHARED, [action_dim], &device);
    let loss =
        flow_matching_loss(v.clone(), u.clone(), steps.clone(), shared, Reduction::Mean).unwrap();
    let grads = loss.backward();
    assert_rel(
        "L_AE, shared dims",
        loss.into_scalar(),
        FLOW_LOSS_SHARED,
        RTOL,
    );
    assert_all_close("dL_AE/dv", &grad(&v, &grads), &FLOW_GRAD_SHARED, RTOL, ATOL);

    let per_sample = mask(&FLOW_DIMS_PER_SAMPLE, [batch, action_dim], &device);
    let loss = flow_matching_loss(v, u, steps, per_sample, Reduction::Mean).unwrap();
    assert_rel(
        "L_AE, per-sample dims",
        loss.into_scalar(),
        FLOW_LOSS_PER_SAMPLE,
        RTOL,
    );
}

#[test]
fn flow_pair_matches_pytorch() {
    let device = Device::flex();
    let pair = flow_pair(
        float(&PAIR_ACTIONS, FLOW_SHAPE, &device),
        float(&PAIR_NOISE, FLOW_SHAPE, &device),
        float(&PAIR_TAU, [FLOW_SHAPE[0]], &device),
    )
    .unwrap();
    assert_all_close("A^τ", &values(pair.noisy_actions), &PAIR_NOISY, RTOL, ATOL);
    assert_all_close("u", &values(pair.velocity), &PAIR_VELOCITY, RTOL, ATOL);
}

#[test]
fn weighted_total_matches_pytorch() {
    let device = Device::flex();
    let [batch, len, _] = CAPTION_SHAPE;
    let [_, horizon, action_dim] = FLOW_SHAPE;
    let terms = LossTerms {
        lm: Some(
            caption_cross_entropy(
                float(&CAPTION_LOGITS, CAPTION_SHAPE, &device),
                int(&CAPTION_TARGETS, [batch, len], &device),
                mask(&CAPTION_VALID, [batch, len], &device),
            )
            .unwrap(),
        ),
        spatial: Some(
            spatial_l1(
                float(&SPATIAL_PRED, SPATIAL_SHAPE, &device),
                float(&SPATIAL_TARGET, SPATIAL_SHAPE, &device),
                mask(&SPATIAL_VALID, SPATIAL_SHAPE, &device),
                Reduction::Mean,
            )
            .unwrap(),
        ),
        temporal: Some(
            temporal_l1(
                float(&TEMPORAL_PRED, TEMPORAL_SHAPE, &device),
                float(&TEMPORAL_TARGET, TEMPORAL_SHAPE, &device),
                mask(&TEMPORAL_VALID, TEMPORAL_SHAPE, &device),
            )
            .unwrap(),
        ),
        flow: Some(
            flow_matching_loss(
                float(&FLOW_V, FLOW_SHAPE, &device),
                float(&FLOW_U, FLOW_SHAPE, &device),
                mask(&FLOW_STEPS, [FLOW_SHAPE[0], horizon], &device),
                mask(&FLOW_DIMS_SHARED, [action_dim], &device),
                Reduction::Mean,
            )
            .unwrap(),
        ),
    };
    let log = weighted_total(&LossWeights::default(), terms)
        .unwrap()
        .to_log();
    assert_rel("L_VLM", log.vlm.unwrap(), TOTAL_VLM, RTOL);
    assert_rel("L", log.total, TOTAL, RTOL);
}
