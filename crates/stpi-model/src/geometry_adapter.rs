//! The geometry-aware adapter (SPEC §3.1 `geometry.adapter`): maps DINOv2 patch tokens to the
//! VLM width, giving f_g.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use stpi_kernels::{gelu_erf, linear};

use crate::layer_norm::LayerNorm;

/// PyTorch's `nn.LayerNorm` default: the adapter has no checkpoint of its own to take one from.
const LAYER_NORM_EPS: f64 = 1e-5;

/// Sizes of the adapter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryAdapterConfig {
    /// Width of the geometry encoder's tokens.
    pub input_width: usize,
    /// D, the VLM width.
    pub width: usize,
}

impl GeometryAdapterConfig {
    /// From DINOv2 ViT-L/14 (width 1024) to a VLM of width `width` (2048 for Gemma-2B).
    pub fn dinov2_large(width: usize) -> Self {
        Self {
            input_width: 1024,
            width,
        }
    }

    pub fn init(&self, device: &Device) -> GeometryAdapter {
        GeometryAdapter {
            norm: LayerNorm::new(self.input_width, LAYER_NORM_EPS, device),
            fc1: LinearConfig::new(self.input_width, self.width).init(device),
            fc2: LinearConfig::new(self.width, self.width).init(device),
        }
    }
}

/// LayerNorm → Linear(input_width → D) → exact GELU → Linear(D → D).
#[derive(Module, Debug)]
pub struct GeometryAdapter {
    pub norm: LayerNorm,
    pub fc1: Linear,
    pub fc2: Linear,
}

impl GeometryAdapter {
    /// x: [batch, tokens, input_width] (patch tokens only) → [batch, tokens, D]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        linear(&self.fc2, gelu_erf(linear(&self.fc1, self.norm.forward(x))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn forward_maps_each_token_to_the_vlm_width() {
        let device = Device::default();
        let config = GeometryAdapterConfig {
            input_width: 24,
            width: 16,
        };
        let adapter = config.init(&device);
        let x = Tensor::<3>::random([2, 9, 24], Distribution::Default, &device);
        assert_eq!(adapter.forward(x).dims(), [2, 9, 16]);
    }

    #[test]
    fn parameter_count_matches_the_formula() {
        let config = GeometryAdapterConfig::dinov2_large(2048);
        let (i, d) = (config.input_width, config.width);
        let adapter = config.init(&Device::default());
        assert_eq!(adapter.num_params(), 2 * i + (i * d + d) + (d * d + d));
    }

    #[test]
    fn config_round_trips_through_serde() {
        let config = GeometryAdapterConfig::dinov2_large(64);
        let text = serde_json::to_string(&config).unwrap();
        assert_eq!(
            serde_json::from_str::<GeometryAdapterConfig>(&text).unwrap(),
            config
        );
    }
}
