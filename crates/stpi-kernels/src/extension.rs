//! The kernels as a Burn backend extension: one trait whose methods the op functions call
//! through `Dispatch`, implemented here for `Flex` and, with hand-written backward steps, in
//! [`crate::autodiff`] for `Autodiff<Flex>`. Any other backend never reaches it: the op
//! functions route its tensors to [`crate::reference`] before dispatch.

use burn::backend::tensor::{BoolTensor, FloatTensor, IntTensor};
use burn::backend::{Backend, Flex, backend_extension};

use crate::host;

#[backend_extension(Flex, Autodiff)]
pub(crate) trait FusedOps: Backend {
    /// Batched matmul over equal batch dimensions, operands read at any strides.
    fn fused_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self>;
    /// GELU, erf-exact or tanh-approximate.
    fn fused_gelu(x: FloatTensor<Self>, exact: bool) -> FloatTensor<Self>;
    /// tanh-GELU(gate) · up.
    fn fused_gelu_glu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self>;
    /// x / √(mean(x²) + eps) over the last axis.
    fn fused_rms_normalize(x: FloatTensor<Self>, eps: f64) -> FloatTensor<Self>;
    /// softmax(scale · scores) over keys, hidden keys excluded (see [`crate::masked_softmax`]).
    fn fused_masked_softmax(
        scores: FloatTensor<Self>,
        visible: BoolTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self>;
    /// Σ x² as a one-element tensor.
    fn fused_square_sum(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// LayerNorm over the last axis with weight and bias.
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self>;
    /// Split-half rotary embedding of x by the constant tables cos/sin (see [`crate::rope`]).
    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
    /// Rows of table [vocab, width] at ids [..] → [.., width] (see [`crate::embedding`]).
    fn fused_embedding(table: FloatTensor<Self>, ids: IntTensor<Self>) -> FloatTensor<Self>;
}

impl FusedOps for Flex {
    fn fused_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        host::matmul(&lhs, &rhs)
    }

    fn fused_gelu(x: FloatTensor<Self>, exact: bool) -> FloatTensor<Self> {
        host::gelu(&x, exact)
    }

    fn fused_gelu_glu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self> {
        host::gelu_glu(&gate, &up)
    }

    fn fused_rms_normalize(x: FloatTensor<Self>, eps: f64) -> FloatTensor<Self> {
        host::rms_normalize(&x, eps)
    }

    fn fused_masked_softmax(
        scores: FloatTensor<Self>,
        visible: BoolTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self> {
        host::masked_softmax(&scores, &visible, scale)
    }

    fn fused_square_sum(x: FloatTensor<Self>) -> FloatTensor<Self> {
        host::square_sum(&x)
    }

    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        host::rope(&x, &cos, &sin, 1.0)
    }

    fn fused_embedding(table: FloatTensor<Self>, ids: IntTensor<Self>) -> FloatTensor<Self> {
        host::embedding(&table, &ids)
    }

    fn fused_layer_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self> {
        host::layer_norm(&x, &weight, &bias, eps)
    }
}
