//! LayerNorm with HF's parameter names.
//!
//! Burn's `nn::LayerNorm` calls its parameters `gamma` / `beta`; PyTorch's `nn.LayerNorm` (and so
//! every SigLIP and DINOv2 checkpoint) calls them `weight` / `bias`. Keeping HF's names keeps the
//! module path equal to the checkpoint key, so import needs no per-type renaming.

use burn::module::{Initializer, Module, Param};
use burn::tensor::{Device, FloatDType, Tensor};

/// `y = (x − mean) / √(var + eps) · weight + bias` over the last axis (biased variance).
#[derive(Module, Debug)]
pub struct LayerNorm {
    pub weight: Param<Tensor<1>>,
    pub bias: Param<Tensor<1>>,
    #[module(skip)]
    eps: f64,
}

impl LayerNorm {
    pub fn new(width: usize, eps: f64, device: &Device) -> Self {
        Self {
            weight: Initializer::Ones.init([width], device),
            bias: Initializer::Zeros.init([width], device),
            eps,
        }
    }

    /// x: [..., width] → [..., width]
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        // Statistics in f32 whatever the activation dtype, as PyTorch's kernels accumulate:
        // the variance over 1024+ channels is too coarse in bf16.
        let dtype = x.dtype();
        let y = stpi_kernels::layer_norm(
            x.cast(FloatDType::F32),
            self.weight.val().cast(FloatDType::F32),
            self.bias.val().cast(FloatDType::F32),
            self.eps,
        );
        y.cast(dtype)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn normalises_the_last_axis_then_scales_and_shifts() {
        let device = Device::default();
        let mut norm = LayerNorm::new(4, 1e-6, &device);
        norm.weight = Param::from_data([1.0, 2.0, 1.0, 1.0], &device);
        norm.bias = Param::from_data([0.0, 0.0, 0.0, 1.0], &device);
        let x = Tensor::<2>::from_data(TensorData::from([[1.0f32, 2.0, 3.0, 4.0]]), &device);
        // mean 2.5, biased variance 1.25
        let s = 1.25f32.sqrt();
        let expected = [-1.5 / s, 2.0 * -0.5 / s, 0.5 / s, 1.5 / s + 1.0];
        let y = norm.forward(x).into_data().try_to_vec::<f32>().unwrap();
        for (a, e) in y.iter().zip(expected) {
            assert!((a - e).abs() < 1e-5, "{y:?} vs {expected:?}");
        }
    }
}
