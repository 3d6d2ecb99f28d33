//! The op functions composed from Burn ops: what every backend other than Flex, and every
//! dtype other than f32, runs; what [`set_enabled(false)`](crate::set_enabled) switches the
//! Flex device to; and the reference the tests hold the kernels to.

use burn::tensor::activation::{gelu, sigmoid, softmax};
use burn::tensor::module::attention as burn_attention;
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Bool, Int, Tensor};

use crate::host::MASKED_SCORE;

pub fn embedding(table: Tensor<2>, ids: Tensor<2, Int>) -> Tensor<3> {
    burn::tensor::module::embedding(table, ids)
}

pub fn matmul<const D: usize>(lhs: Tensor<D>, rhs: Tensor<D>) -> Tensor<D> {
    lhs.matmul(rhs)
}

/// `x·σ(2√(2/π)·x·(1 + 0.044715·x²))`, which equals HF's `0.5·x·(1 + tanh(√(2/π)·(x +
/// 0.044715·x³)))` (`1 + tanh(u) = 2σ(2u)`) without `powf` or libm's scalar `tanhf`.
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    const TWO_SQRT_2_OVER_PI: f64 =
        2.0 * core::f64::consts::FRAC_2_SQRT_PI * core::f64::consts::FRAC_1_SQRT_2;
    let u =
        (x.clone().square() * (0.044_715 * TWO_SQRT_2_OVER_PI) + TWO_SQRT_2_OVER_PI) * x.clone();
    sigmoid(u) * x
}

pub fn gelu_erf<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    gelu(x)
}

pub fn gelu_glu<const D: usize>(gate: Tensor<D>, up: Tensor<D>) -> Tensor<D> {
    gelu_tanh(gate) * up
}

pub fn rms_normalize<const D: usize>(x: Tensor<D>, eps: f64) -> Tensor<D> {
    let rms = (x.clone().square().mean_dim(D - 1) + eps).sqrt();
    x / rms
}

pub fn masked_softmax(scores: Tensor<4>, visible: Tensor<3, Bool>, scale: f64) -> Tensor<4> {
    let [batch, heads, rows, k_len] = scores.dims();
    let q_len = visible.dims()[1];
    let groups = heads * rows / q_len;
    let hidden = visible
        .bool_not()
        .reshape([batch, 1, q_len, k_len])
        .expand([batch, groups, q_len, k_len])
        .reshape([batch, heads, rows, k_len]);
    softmax((scores * scale).mask_fill(hidden, MASKED_SCORE), 3)
}

pub fn rope(x: Tensor<4>, cos: Tensor<4>, sin: Tensor<4>) -> Tensor<4> {
    let half = x.dims()[3] / 2;
    let first = x.clone().narrow(3, 0, half);
    let second = x.clone().narrow(3, half, half);
    let rotated = Tensor::cat(vec![second.neg(), first], 3);
    x * cos + rotated * sin
}

pub fn layer_norm<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<1>,
    bias: Tensor<1>,
    eps: f64,
) -> Tensor<D> {
    burn::tensor::module::layer_norm(x, weight, Some(bias), eps)
}

pub fn attention(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, scale: f64) -> Tensor<4> {
    let options = AttentionModuleOptions {
        scale: Some(scale),
        ..Default::default()
    };
    burn_attention(q, k, v, None, None, options)
}
