//! φ(t), the temporal encoder (SPEC §3.3): learnable Fourier features of each frame's timestamp,
//! then a two-layer MLP.

use std::f64::consts::TAU;

use burn::module::{Initializer, Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use stpi_kernels::{gelu_erf, linear};

use crate::error::ModelError;

/// Sizes of φ(t). Every field may be omitted from a config file and takes the paper's value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default = "TimeEncoderConfig::paper")]
pub struct TimeEncoderConfig {
    /// F: width of `[cos 2πtB, sin 2πtB]`, so B holds F/2 frequencies.
    pub fourier_features: usize,
    /// D_t: width of φ(t).
    pub width: usize,
    /// σ of B's initialisation N(0, σ²), in cycles per second.
    pub sigma: f64,
}

impl TimeEncoderConfig {
    /// The paper's encoder: F = 256, D_t = 256, σ = 1.
    pub fn paper() -> Self {
        Self {
            fourier_features: 256,
            width: 256,
            sigma: 1.0,
        }
    }

    /// A CPU-sized encoder for tests and smoke runs.
    pub fn tiny() -> Self {
        Self {
            fourier_features: 16,
            width: 16,
            sigma: 1.0,
        }
    }

    /// Rejects sizes the encoder cannot use, naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, expected: &str| {
            Err(ModelError::Config {
                field: field.to_string(),
                message: expected.to_string(),
            })
        };
        if self.fourier_features == 0 || !self.fourier_features.is_multiple_of(2) {
            return bad(
                "fourier_features",
                "a non-zero even number (one cos and one sin per frequency)",
            );
        }
        if self.width == 0 {
            return bad("width", "non-zero");
        }
        if !(self.sigma.is_finite() && self.sigma >= 0.0) {
            return bad("sigma", "a finite, non-negative standard deviation");
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> TimeEncoder {
        let normal = Initializer::Normal {
            mean: 0.0,
            std: self.sigma,
        };
        TimeEncoder {
            frequencies: normal.init([self.fourier_features / 2], device),
            mlp_in: LinearConfig::new(self.fourier_features, self.width).init(device),
            mlp_out: LinearConfig::new(self.width, self.width).init(device),
        }
    }
}

/// φ(t) = mlp_out(GELU(mlp_in([cos 2πtB, sin 2πtB]))), with exact (erf) GELU.
#[derive(Module, Debug)]
pub struct TimeEncoder {
    /// B: [F/2], learnable.
    pub frequencies: Param<Tensor<1>>,
    pub mlp_in: Linear,
    pub mlp_out: Linear,
}

impl TimeEncoder {
    /// t: [batch, frames] seconds relative to the current frame (t ≤ 0) → [batch, frames, D_t]
    pub fn forward(&self, t: Tensor<2>) -> Tensor<3> {
        linear(
            &self.mlp_out,
            gelu_erf(linear(&self.mlp_in, self.fourier_features(t))),
        )
    }

    /// `[cos 2πtB, sin 2πtB]`, all cosines first.
    ///
    /// t: [batch, frames] → [batch, frames, F]
    pub(crate) fn fourier_features(&self, t: Tensor<2>) -> Tensor<3> {
        // In t's dtype (f32 from the batch) even when the encoder is stored in bf16: angles of
        // several radians need f32's mantissa.
        let frequencies = self.frequencies.val().cast(t.dtype()).unsqueeze::<3>(); // [1, 1, F/2]
        let angles = t.unsqueeze_dim::<3>(2).mul(frequencies).mul_scalar(TAU); // [b, f, F/2]
        Tensor::cat(vec![angles.clone().cos(), angles.sin()], 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn values<const D: usize>(x: Tensor<D>) -> Vec<f32> {
        x.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn forward_gives_one_feature_vector_per_frame() {
        let device = Device::default();
        let config = TimeEncoderConfig::tiny();
        let encoder = config.init(&device);
        let t = Tensor::<2>::from_data([[-1.5, -1.0, -0.5, 0.0], [-3.0, -2.0, -1.0, 0.0]], &device);
        assert_eq!(encoder.forward(t).dims(), [2, 4, config.width]);
    }

    #[test]
    fn the_current_frame_encodes_as_cos_one_sin_zero() {
        let device = Device::default();
        let config = TimeEncoderConfig::tiny();
        let encoder = config.init(&device);
        let half = config.fourier_features / 2;
        let features = values(encoder.fourier_features(Tensor::<2>::zeros([1, 1], &device)));
        let expected: Vec<f32> = [vec![1.0; half], vec![0.0; half]].concat();
        assert_eq!(features, expected);
    }

    #[test]
    fn different_timestamps_give_different_features() {
        let device = Device::default();
        let encoder = TimeEncoderConfig::tiny().init(&device);
        let phi = encoder.forward(Tensor::<2>::from_data([[-1.0, -0.5, 0.0]], &device));
        let frames: Vec<Vec<f32>> = (0..3)
            .map(|f| values(phi.clone().slice([0..1, f..f + 1])))
            .collect();
        for a in 0..3 {
            for b in a + 1..3 {
                let gap = frames[a]
                    .iter()
                    .zip(&frames[b])
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0f32, f32::max);
                assert!(
                    gap > 1e-4,
                    "frames {a} and {b} encode alike (max gap {gap})"
                );
            }
        }
    }

    #[test]
    fn frequencies_are_drawn_with_the_configured_sigma() {
        let device = Device::default();
        let config = TimeEncoderConfig {
            fourier_features: 4096,
            width: 4,
            sigma: 0.5,
        };
        let b: Vec<f64> = values(config.init(&device).frequencies.val())
            .into_iter()
            .map(f64::from)
            .collect();
        assert_eq!(b.len(), 2048);
        let mean = b.iter().sum::<f64>() / b.len() as f64;
        let std = (b.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / b.len() as f64).sqrt();
        // 2048 draws: the standard error is σ/45 for the mean and σ/64 for the std, so these
        // bounds sit near four standard errors.
        assert!(mean.abs() < 0.045, "mean {mean}");
        assert!((std - 0.5).abs() < 0.03, "std {std}");
    }

    #[test]
    fn fourier_features_follow_the_formula() {
        let device = Device::default();
        let mut encoder = TimeEncoderConfig {
            fourier_features: 4,
            width: 4,
            sigma: 1.0,
        }
        .init(&device);
        encoder.frequencies = Param::from_data([0.25, 1.5], &device);
        let t = -0.3f32;
        let features = values(
            encoder.fourier_features(Tensor::<2>::from_data(TensorData::from([[t]]), &device)),
        );
        let t = f64::from(t);
        let expected = [
            (TAU * t * 0.25).cos(),
            (TAU * t * 1.5).cos(),
            (TAU * t * 0.25).sin(),
            (TAU * t * 1.5).sin(),
        ];
        for (a, e) in features.iter().zip(expected) {
            assert!(
                (f64::from(*a) - e).abs() < 1e-6,
                "{features:?} vs {expected:?}"
            );
        }
    }

    #[test]
    fn parameter_count_matches_the_formula() {
        let config = TimeEncoderConfig::paper();
        let (f, d) = (config.fourier_features, config.width);
        let encoder = config.init(&Device::default());
        assert_eq!(encoder.num_params(), f / 2 + (f * d + d) + (d * d + d));
    }

    #[test]
    fn validate_rejects_an_odd_feature_count() {
        let config = TimeEncoderConfig {
            fourier_features: 7,
            ..TimeEncoderConfig::tiny()
        };
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("fourier_features"), "{err}");
        assert!(TimeEncoderConfig::paper().validate().is_ok());
    }

    #[test]
    fn omitted_fields_take_the_paper_values() {
        let config: TimeEncoderConfig = serde_json::from_str(r#"{"sigma": 2.0}"#).unwrap();
        assert_eq!(
            config,
            TimeEncoderConfig {
                sigma: 2.0,
                ..TimeEncoderConfig::paper()
            }
        );
        assert!(serde_json::from_str::<TimeEncoderConfig>(r#"{"sigmaa": 2.0}"#).is_err());
    }
}
