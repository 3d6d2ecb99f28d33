//! Gemma's RMSNorm, plain (scale stored as `w`, applied as `1 + w`) or adaptive (π0.5's adaRMS).

use burn::module::{Initializer, Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, FloatDType, Tensor};
use stpi_kernels::{linear, rms_normalize};

/// One norm type serves both experts so that a decoder layer is the same module whether it
/// belongs to the VLM or to the action expert; only which half is present differs.
///
/// - plain: `y = x / rms(x) · (1 + weight)` (HF `GemmaRMSNorm`).
/// - adaptive (SPEC §3.7): `Dense(cond → 3·width)` gives scale, shift, gate;
///   `y = x / rms(x) · (1 + scale) + shift`, and the caller applies `x + gate · f(y)`.
///   The dense layer starts at zero, so an untrained expert norm is the identity scale.
#[derive(Module, Debug)]
pub struct RmsNorm {
    pub weight: Option<Param<Tensor<1>>>,
    pub dense: Option<Linear>,
    #[module(skip)]
    eps: f64,
}

impl RmsNorm {
    pub fn plain(width: usize, eps: f64, device: &Device) -> Self {
        Self {
            weight: Some(Initializer::Zeros.init([width], device)),
            dense: None,
            eps,
        }
    }

    pub fn adaptive(width: usize, cond_width: usize, eps: f64, device: &Device) -> Self {
        let dense = LinearConfig::new(cond_width, 3 * width)
            .with_initializer(Initializer::Zeros)
            .init(device);
        Self {
            weight: None,
            dense: Some(dense),
            eps,
        }
    }

    /// x: [batch, seq, width]; cond: [batch, cond_width], required by an adaptive norm.
    /// Returns y: [batch, seq, width] and, for an adaptive norm, the gate [batch, 1, width].
    pub fn forward(
        &self,
        x: Tensor<3>,
        cond: Option<&Tensor<2>>,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        // Normalised in f32 whatever the activation dtype, as HF Gemma does: the mean of
        // squares loses too much in bf16.
        let dtype = x.dtype();
        let x = x.cast(FloatDType::F32);
        let normed = rms_normalize(x, self.eps);
        match (&self.dense, cond) {
            (Some(dense), Some(cond)) => {
                let modulation = linear(dense, cond.clone()).unsqueeze_dim::<3>(1); // [b, 1, 3·w]
                let width = normed.dims()[2];
                let part = |i: usize| modulation.clone().narrow(2, i * width, width);
                let y =
                    normed * (part(0).cast(FloatDType::F32) + 1.0) + part(1).cast(FloatDType::F32);
                (y.cast(dtype), Some(part(2)))
            }
            (Some(_), None) => {
                panic!("adaptive RMSNorm needs a conditioning vector; the decoder checks this")
            }
            (None, _) => {
                let y = match &self.weight {
                    Some(weight) => {
                        normed * (weight.val().cast(FloatDType::F32) + 1.0).unsqueeze::<3>()
                    }
                    None => normed,
                };
                (y.cast(dtype), None)
            }
        }
    }

    /// Whether this norm needs a conditioning vector.
    pub fn is_adaptive(&self) -> bool {
        self.dense.is_some()
    }
}
