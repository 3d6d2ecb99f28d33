//! The crate's op functions. Each takes and returns plain tensors and routes them to
//! the fused kernel where it applies (f32 on the Flex device, autodiff or not, kernels not
//! switched off) and to the composed Burn op in [`crate::reference`] everywhere else.

use std::sync::atomic::{AtomicBool, Ordering};

use burn::backend::{Dispatch, DispatchDevice};
use burn::nn::Linear;
use burn::nn::conv::Conv2d;
use burn::tensor::{Bool, DType, Device, FloatDType, Int, Tensor, TensorData};

use crate::extension::FusedOps;
use crate::reference;

/// Whether the kernels are used where they apply (the default).
static ENABLED: AtomicBool = AtomicBool::new(true);

/// Turns the fused kernels off (or back on) for the whole process, so that a benchmark or a
/// test can run the composed Burn ops on the same backend.
pub fn set_enabled(enabled: bool) {
    ENABLED.store(enabled, Ordering::Relaxed);
}

/// Whether the kernels run for `tensor`: where they apply, and not switched off.
fn apply_to<const D: usize>(tensor: &Tensor<D>) -> bool {
    ENABLED.load(Ordering::Relaxed) && kernels_apply(tensor.device(), tensor.dtype())
}

/// Whether the kernels apply to a tensor of `dtype` on `device`: f32 on the Flex device,
/// autodiff or not. Any other backend reaching the backend extension would panic there.
fn kernels_apply(device: Device, dtype: DType) -> bool {
    dtype == DType::F32 && matches!(device.inner().as_dispatch(), DispatchDevice::Flex(_))
}

fn applies<const D: usize>(tensors: &[&Tensor<D>]) -> bool {
    tensors.iter().all(|t| apply_to(t))
}

/// `lhs · rhs` for lhs [..., m, k] and rhs [..., k, n] with the same leading dimensions.
pub fn matmul<const D: usize>(lhs: Tensor<D>, rhs: Tensor<D>) -> Tensor<D> {
    if applies(&[&lhs, &rhs]) {
        let out = <Dispatch as FusedOps>::fused_matmul(lhs.into_dispatch(), rhs.into_dispatch());
        Tensor::from_dispatch(out)
    } else {
        reference::matmul(lhs, rhs)
    }
}

/// A `Linear` layer applied to x [..., d_in]: the leading axes fold into the rows of one matmul
/// with the (possibly LoRA-adapted) weight, then the bias is added. The weight and bias are cast
/// to x's dtype first, so that bf16 activations meet an f32 master weight (whose gradient the
/// cast carries back in f32) or an f32 activation a bf16-stored frozen one.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let dtype = x.dtype();
    let weight = layer.weight.val().cast(dtype);
    let bias = layer.bias.as_ref().map(|b| b.val().cast(dtype));
    if !applies(&[&x]) {
        return burn::tensor::module::linear(x, weight, bias);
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
    if let Some(bias) = bias {
        y = y + bias.unsqueeze::<2>();
    }
    let mut out_dims = dims;
    out_dims[D - 1] = d_out;
    y.reshape(out_dims)
}

/// A `Conv2d` layer (the encoders' patch embeddings) applied to x [batch, channels, h, w], run
/// in the weight's dtype and returned in x's: Burn's convolution takes no dtype apart from its
/// weight's, and a patch projection has only its pixels to round.
pub fn conv2d(layer: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let dtype = x.dtype();
    layer
        .forward(x.cast(layer.weight.val().dtype()))
        .cast(dtype)
}

/// tanh-GELU (HF `gelu_pytorch_tanh`).
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if applies(&[&x]) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_gelu(x.into_dispatch(), false))
    } else {
        reference::gelu_tanh(x)
    }
}

/// Exact (erf) GELU (HF `gelu`).
pub fn gelu_erf<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if applies(&[&x]) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_gelu(x.into_dispatch(), true))
    } else {
        reference::gelu_erf(x)
    }
}

/// GeGLU with tanh-GELU: `gelu_tanh(gate) · up`.
pub fn gelu_glu<const D: usize>(gate: Tensor<D>, up: Tensor<D>) -> Tensor<D> {
    if applies(&[&gate, &up]) {
        let out = <Dispatch as FusedOps>::fused_gelu_glu(gate.into_dispatch(), up.into_dispatch());
        Tensor::from_dispatch(out)
    } else {
        reference::gelu_glu(gate, up)
    }
}

/// Each last-axis row over its root mean square, `x / √(mean(x²) + eps)`, in the input's f32.
pub fn rms_normalize<const D: usize>(x: Tensor<D>, eps: f64) -> Tensor<D> {
    if applies(&[&x]) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_rms_normalize(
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
///
/// Computed in f32 whatever the scores' dtype (and cast back): exponentials and their sum over
/// hundreds of keys lose too much in bf16.
pub fn masked_softmax(scores: Tensor<4>, visible: Tensor<3, Bool>, scale: f64) -> Tensor<4> {
    let dtype = scores.dtype();
    if dtype != DType::F32 {
        return masked_softmax(scores.cast(FloatDType::F32), visible, scale).cast(dtype);
    }
    if applies(&[&scores]) {
        let out = <Dispatch as FusedOps>::fused_masked_softmax(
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
        let out =
            <Dispatch as FusedOps>::fused_embedding(table.into_dispatch(), ids.into_dispatch());
        Tensor::from_dispatch(out)
    } else {
        reference::embedding(table, ids)
    }
}

/// Rotary embedding in the split-half (`rotate_half`) layout: x [batch, heads, seq, head_dim]
/// → `x·cos + rotate_half(x)·sin` for tables [batch, 1, seq, head_dim] whose two halves are
/// equal (each frequency appears twice, as HF Gemma builds them). The tables are constants: no
/// gradient flows into them. Rotated in f32 whatever x's dtype (and cast back), as openpi does:
/// the tables' high frequencies need f32's mantissa.
pub fn rope(x: Tensor<4>, cos: Tensor<4>, sin: Tensor<4>) -> Tensor<4> {
    let dtype = x.dtype();
    if dtype != DType::F32 {
        return rope(x.cast(FloatDType::F32), cos, sin).cast(dtype);
    }
    if applies(&[&x, &cos, &sin]) {
        let out = <Dispatch as FusedOps>::fused_rope(
            x.into_dispatch(),
            cos.detach().into_dispatch(),
            sin.detach().into_dispatch(),
        );
        Tensor::from_dispatch(out)
    } else {
        reference::rope(x, cos, sin)
    }
}

/// Multi-head softmax attention with no mask: q, k, v [batch, heads, seq, head_dim] →
/// `softmax(scale · q·kᵀ) · v`, [batch, heads, seq, head_dim]. Where the kernels apply it is
/// their two products around their softmax under an all-visible mask, since Burn's attention
/// op runs composed under autodiff; elsewhere it is Burn's attention op, except in a dtype below
/// f32, where the products run in that dtype around [`masked_softmax`]'s f32 softmax.
pub fn attention(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, scale: f64) -> Tensor<4> {
    if !applies(&[&q]) && q.dtype() == DType::F32 {
        return reference::attention(q, k, v, scale);
    }
    let [batch, _, q_len, _] = q.dims();
    let k_len = k.dims()[2];
    let everything = Tensor::<3, Bool>::from_data(
        TensorData::new(vec![true; batch * q_len * k_len], [batch, q_len, k_len]),
        &q.device(),
    );
    let probs = masked_softmax(matmul(q, k.swap_dims(2, 3)), everything, scale);
    matmul(probs, v)
}

/// LayerNorm over the last axis: `(x − mean) / √(var + eps) · weight + bias`, biased variance.
pub fn layer_norm<const D: usize>(
    x: Tensor<D>,
    weight: Tensor<1>,
    bias: Tensor<1>,
    eps: f64,
) -> Tensor<D> {
    if applies(&[&x]) && applies(&[&weight, &bias]) {
        let out = <Dispatch as FusedOps>::fused_layer_norm(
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
        Tensor::from_dispatch(<Dispatch as FusedOps>::fused_square_sum(x.into_dispatch()))
    } else {
        x.square().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernels_apply_to_f32_on_flex_only() {
        for device in [Device::flex(), Device::flex().autodiff()] {
            assert!(kernels_apply(device.clone(), DType::F32));
            assert!(!kernels_apply(device.clone(), DType::BF16));
            assert!(!kernels_apply(device, DType::F64));
        }
    }

    /// The model on a GPU runs Burn's own ops (the devices are lazy: nothing is opened).
    #[cfg(any(feature = "wgpu", feature = "cuda", feature = "tch"))]
    #[cfg_attr(
        feature = "tch",
        expect(deprecated, reason = "burn-tch is deprecated upstream")
    )]
    #[test]
    fn no_other_backend_reaches_the_kernels() {
        let devices = [
            #[cfg(feature = "wgpu")]
            Device::wgpu(burn::tensor::DeviceKind::DefaultDevice),
            #[cfg(feature = "cuda")]
            Device::cuda(0),
            // LibTorch's CPU is a CPU too, but not Flex's: its tensors cannot reach the kernels.
            #[cfg(feature = "tch")]
            Device::libtorch(),
            #[cfg(feature = "tch")]
            Device::libtorch_cuda(0),
        ];
        for device in devices {
            assert!(!kernels_apply(device.clone(), DType::F32), "{device:?}");
            assert!(
                !kernels_apply(device.clone().autodiff(), DType::F32),
                "{device:?}"
            );
        }
    }
}
