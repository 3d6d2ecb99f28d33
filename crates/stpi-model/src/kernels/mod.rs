//! Fused CPU kernels for the ops that dominate a training step on the Flex backend: matmul,
//! GELU / GeGLU, RMS and layer normalisation, rotary embedding, the attention softmax under its
//! mask, the token-embedding lookup, and the squared norm of a gradient. Each is one pass over
//! its data on the rayon pool with a one-step backward.
//!
//! Composed from Burn ops, the same functions cost a chain of elementwise passes (six for the
//! tanh-GELU, each kept for backward), and Flex 0.22.1 runs elementwise passes on one thread;
//! its matmul zero-fills a byte vector for every output and then copies it into an aligned one.
//! Here they are a Burn backend extension (`#[backend_extension]`) implemented for `Flex` and,
//! with hand-written backward steps, for `Autodiff<Flex>`. Other backends, and non-f32 tensors,
//! take the composed Burn ops in [`reference`], which are also what the tests hold the kernels
//! to; [`set_enabled`] (`stpi-bench --composed-ops`) switches the kernels off to measure them.

mod autodiff;
mod host;
mod pool;

pub use pool::on_compute_pool;

use std::sync::atomic::{AtomicBool, Ordering};

use burn::backend::tensor::{BoolTensor, FloatTensor, IntTensor};
use burn::backend::{Backend, DispatchDevice, Flex, backend_extension};
use burn::nn::Linear;
use burn::tensor::{Bool, DType, Int, Tensor};

#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Batched matmul over equal batch dimensions, operands read at any strides.
    fn fused_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self>;
    /// GELU, erf-exact or tanh-approximate.
    fn fused_gelu(x: FloatTensor<Self>, exact: bool) -> FloatTensor<Self>;
    /// tanh-GELU(gate) · up.
    fn fused_gelu_glu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self>;
    /// x / √(mean(x²) + eps) over the last axis.
    fn fused_rms_normalize(x: FloatTensor<Self>, eps: f64) -> FloatTensor<Self>;
    /// softmax(scale · scores) over keys, hidden keys excluded (see [`masked_softmax`]).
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
    /// Split-half rotary embedding of x by the constant tables cos/sin (see [`rope`]).
    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
    /// Rows of table [vocab, width] at ids [..] → [.., width] (see [`embedding`]).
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

/// Whether the kernels are used where they apply (the default).
static ENABLED: AtomicBool = AtomicBool::new(true);

/// Turns the fused kernels off (or back on) for the whole process, so that a benchmark or a
/// test can run the composed Burn ops on the same backend.
pub fn set_enabled(enabled: bool) {
    ENABLED.store(enabled, Ordering::Relaxed);
}

/// Whether the kernels run for `tensor`: f32 on the Flex device, autodiff or not, and not
/// switched off.
pub fn apply_to<const D: usize>(tensor: &Tensor<D>) -> bool {
    ENABLED.load(Ordering::Relaxed)
        && tensor.dtype() == DType::F32
        && matches!(
            tensor.device().inner().as_dispatch(),
            DispatchDevice::Flex(_)
        )
}

fn applies<const D: usize>(tensors: &[&Tensor<D>]) -> bool {
    tensors.iter().all(|t| apply_to(t))
}

/// `lhs · rhs` for lhs [..., m, k] and rhs [..., k, n] with the same leading dimensions.
pub fn matmul<const D: usize>(lhs: Tensor<D>, rhs: Tensor<D>) -> Tensor<D> {
    if applies(&[&lhs, &rhs]) {
        let out = <burn::backend::Dispatch as FusedOps>::fused_matmul(
            lhs.into_dispatch(),
            rhs.into_dispatch(),
        );
        Tensor::from_dispatch(out)
    } else {
        reference::matmul(lhs, rhs)
    }
}

/// A `Linear` layer applied to x [..., d_in]: the leading axes fold into the rows of one matmul
/// with the (possibly LoRA-adapted) weight, then the bias is added.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let weight = layer.weight.val();
    if !applies(&[&x]) || weight.dtype() != DType::F32 {
        return layer.forward(x);
    }
    let dims = x.dims();
    let [d_in, d_out] = weight.dims();
    assert_eq!(
        dims[D - 1],
        d_in,
        "linear: input width {} for a {d_in}-wide layer",
        dims[D - 1]
    );
    let rows = dims[..D - 1].iter().product::<usize>();
    let mut y = matmul(x.reshape([rows, d_in]), weight);
    if let Some(bias) = &layer.bias {
        y = y + bias.val().unsqueeze::<2>();
    }
    let mut out_dims = dims;
    out_dims[D - 1] = d_out;
    y.reshape(out_dims)
}

/// tanh-GELU (HF `gelu_pytorch_tanh`).
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if applies(&[&x]) {
        Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::fused_gelu(
            x.into_dispatch(),
            false,
        ))
    } else {
        reference::gelu_tanh(x)
    }
}

/// Exact (erf) GELU (HF `gelu`).
pub fn gelu_erf<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if applies(&[&x]) {
        Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::fused_gelu(
            x.into_dispatch(),
            true,
        ))
    } else {
        reference::gelu_erf(x)
    }
}

/// GeGLU with tanh-GELU: `gelu_tanh(gate) · up`.
pub fn gelu_glu<const D: usize>(gate: Tensor<D>, up: Tensor<D>) -> Tensor<D> {
    if applies(&[&gate, &up]) {
        let out = <burn::backend::Dispatch as FusedOps>::fused_gelu_glu(
            gate.into_dispatch(),
            up.into_dispatch(),
        );
        Tensor::from_dispatch(out)
    } else {
        reference::gelu_glu(gate, up)
    }
}

/// Each last-axis row over its root mean square, `x / √(mean(x²) + eps)`, in the input's f32.
pub fn rms_normalize<const D: usize>(x: Tensor<D>, eps: f64) -> Tensor<D> {
    if applies(&[&x]) {
        Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::fused_rms_normalize(
            x.into_dispatch(),
            eps,
        ))
    } else {
        reference::rms_normalize(x, eps)
    }
}

/// Attention probabilities: `softmax(scale · scores)` over the last axis where `visible`, with
/// hidden scores replaced by the most negative finite f32 (so a row with nothing visible is a
/// uniform average, not NaN).
///
/// scores: [batch, heads, groups · q_len, k_len], rows ordered (head, group, query);
/// visible: [batch, q_len, k_len].
pub fn masked_softmax(scores: Tensor<4>, visible: Tensor<3, Bool>, scale: f64) -> Tensor<4> {
    if applies(&[&scores]) {
        let out = <burn::backend::Dispatch as FusedOps>::fused_masked_softmax(
            scores.into_dispatch(),
            visible.into_dispatch(),
            scale as f32,
        );
        Tensor::from_dispatch(out)
    } else {
        reference::masked_softmax(scores, visible, scale)
    }
}

/// Rows of `table` [vocab, width] at `ids` [batch, seq] → [batch, seq, width], as
/// `nn::Embedding`. Its backward builds the table's gradient over the pool, each row summing its
/// tokens' gradients in token order; Flex zero-fills the whole table (a fresh 25 MB at the mid
/// preset, faulted in page by page) and scatters into it on one thread.
pub fn embedding(table: Tensor<2>, ids: Tensor<2, Int>) -> Tensor<3> {
    if applies(&[&table]) && matches!(ids.dtype(), DType::I64 | DType::I32) {
        let out = <burn::backend::Dispatch as FusedOps>::fused_embedding(
            table.into_dispatch(),
            ids.into_dispatch(),
        );
        Tensor::from_dispatch(out)
    } else {
        reference::embedding(table, ids)
    }
}

/// Rotary embedding in the split-half (`rotate_half`) layout: x [batch, heads, seq, head_dim]
/// → `x·cos + rotate_half(x)·sin` for tables [batch, 1, seq, head_dim] whose two halves are
/// equal (each frequency appears twice, as [`crate::rope::rope_tables`] builds them). The
/// tables are constants: no gradient flows into them.
pub fn rope(x: Tensor<4>, cos: Tensor<4>, sin: Tensor<4>) -> Tensor<4> {
    if applies(&[&x, &cos, &sin]) {
        let out = <burn::backend::Dispatch as FusedOps>::fused_rope(
            x.into_dispatch(),
            cos.detach().into_dispatch(),
            sin.detach().into_dispatch(),
        );
        Tensor::from_dispatch(out)
    } else {
        reference::rope(x, cos, sin)
    }
}

/// LayerNorm over the last axis: `(x − mean) / √(var + eps) · weight + bias`, biased variance.
pub fn layer_norm<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<1>,
    bias: Tensor<1>,
    eps: f64,
) -> Tensor<D> {
    if applies(&[&x]) && applies(&[&weight, &bias]) {
        let out = <burn::backend::Dispatch as FusedOps>::fused_layer_norm(
            x.into_dispatch(),
            weight.into_dispatch(),
            bias.into_dispatch(),
            eps,
        );
        Tensor::from_dispatch(out)
    } else {
        reference::layer_norm(x, weight, bias, eps)
    }
}

/// Σ x² of a tensor outside autodiff (a gradient), as a one-element tensor.
pub fn square_sum<const D: usize>(x: Tensor<D>) -> Tensor<1> {
    if applies(&[&x]) && !x.device().is_autodiff() {
        Tensor::from_dispatch(<burn::backend::Dispatch as FusedOps>::fused_square_sum(
            x.into_dispatch(),
        ))
    } else {
        x.square().sum()
    }
}

/// The same functions composed from Burn ops: what other backends and dtypes run, and the
/// reference the kernels are tested against.
pub mod reference {
    use burn::tensor::activation::{gelu, sigmoid, softmax};
    use burn::tensor::{Bool, Int, Tensor};

    use super::host::MASKED_SCORE;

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
        let u = (x.clone().square() * (0.044_715 * TWO_SQRT_2_OVER_PI) + TWO_SQRT_2_OVER_PI)
            * x.clone();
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
}
