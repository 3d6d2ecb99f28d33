//! The train-only regression heads (SPEC §3.6): spatial on x_k, temporal on τ_k. They feed the
//! losses and reports; the action expert reads the hidden states, not these outputs.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use stpi_kernels::{gelu_erf, linear};

use crate::layer_norm::LayerNorm;

/// PyTorch's `nn.LayerNorm` default: the heads are new and have no checkpoint to take one from.
const LAYER_NORM_EPS: f64 = 1e-5;

/// Sizes of one regression head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegressionHeadConfig {
    /// D, the VLM width.
    pub width: usize,
    /// n, the regressed values.
    pub outputs: usize,
}

impl RegressionHeadConfig {
    /// The spatial head: [cx, cy, cz, sx, sy, sz], box centre and size in metres.
    pub fn spatial(width: usize) -> Self {
        Self { width, outputs: 6 }
    }

    /// The temporal head: the sub-task's remaining duration in seconds.
    pub fn temporal(width: usize) -> Self {
        Self { width, outputs: 1 }
    }

    pub fn init(&self, device: &Device) -> RegressionHead {
        RegressionHead {
            norm: LayerNorm::new(self.width, LAYER_NORM_EPS, device),
            hidden: LinearConfig::new(self.width, self.width).init(device),
            out: LinearConfig::new(self.width, self.outputs).init(device),
        }
    }
}

/// LayerNorm → Linear(D → D) → exact GELU → Linear(D → n).
#[derive(Module, Debug)]
pub struct RegressionHead {
    pub norm: LayerNorm,
    pub hidden: Linear,
    pub out: Linear,
}

impl RegressionHead {
    /// x: [batch, K, D] (one hidden state per prompt) → [batch, K, n]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        linear(
            &self.out,
            gelu_erf(linear(&self.hidden, self.norm.forward(x))),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn heads_give_one_prediction_per_prompt() {
        let device = Device::default();
        let x = Tensor::<3>::random([2, 3, 16], Distribution::Default, &device);
        let spatial = RegressionHeadConfig::spatial(16).init(&device);
        let temporal = RegressionHeadConfig::temporal(16).init(&device);
        assert_eq!(spatial.forward(x.clone()).dims(), [2, 3, 6]);
        assert_eq!(temporal.forward(x).dims(), [2, 3, 1]);
    }

    #[test]
    fn parameter_count_matches_the_formula() {
        let device = Device::default();
        for config in [
            RegressionHeadConfig::spatial(2048),
            RegressionHeadConfig::temporal(2048),
        ] {
            let (d, n) = (config.width, config.outputs);
            assert_eq!(
                config.init(&device).num_params(),
                2 * d + (d * d + d) + (d * n + n)
            );
        }
    }

    #[test]
    fn config_round_trips_through_serde() {
        let config = RegressionHeadConfig::spatial(64);
        let text = serde_json::to_string(&config).unwrap();
        assert_eq!(
            serde_json::from_str::<RegressionHeadConfig>(&text).unwrap(),
            config
        );
    }
}
