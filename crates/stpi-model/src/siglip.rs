//! The SigLIP vision tower (HF `SiglipVisionModel` semantics) without the attention-pooling
//! head: PaliGemma (`vision_use_head=False`) and ST-π consume the patch tokens.
//!
//! Field names mirror the HF keys below `vision_model.` (`embeddings.patch_embedding`,
//! `encoder.layers.N.self_attn.q_proj`, `post_layernorm`, …).

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Embedding, Linear};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use stpi_kernels::{conv2d, gelu_tanh, linear};

use crate::attention::self_attention;
use crate::error::ModelError;
use crate::hf_config::{optional_f64, optional_usize, require_value, usize_field};
use crate::init::{lecun_normal_conv, normal_embedding, xavier_linear};
use crate::layer_norm::LayerNorm;
use crate::recompute;

/// Sizes of a SigLIP vision tower.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiglipConfig {
    pub width: usize,
    pub depth: usize,
    pub mlp_width: usize,
    pub heads: usize,
    pub patch_size: usize,
    /// Input side in pixels; the position table holds `(image_size / patch_size)²` entries.
    pub image_size: usize,
    #[serde(default = "default_layer_norm_eps")]
    pub layer_norm_eps: f64,
    #[serde(default = "default_channels")]
    pub channels: usize,
}

fn default_layer_norm_eps() -> f64 {
    1e-6
}

fn default_channels() -> usize {
    3
}

impl SiglipConfig {
    /// So400m/14 at 224 (`google/paligemma-3b-pt-224`'s vision tower): 256 patch tokens.
    pub fn so400m_14_224() -> Self {
        Self {
            width: 1152,
            depth: 27,
            mlp_width: 4304,
            heads: 16,
            patch_size: 14,
            image_size: 224,
            layer_norm_eps: default_layer_norm_eps(),
            channels: default_channels(),
        }
    }

    /// A CPU-sized tower for tests and smoke runs: 4×4 patches of 14 at 56 pixels.
    pub fn tiny() -> Self {
        Self {
            width: 32,
            depth: 2,
            mlp_width: 64,
            heads: 4,
            patch_size: 14,
            image_size: 56,
            layer_norm_eps: default_layer_norm_eps(),
            channels: default_channels(),
        }
    }

    /// Reads an HF `SiglipVisionConfig` JSON object (`config.json`, or PaliGemma's
    /// `vision_config`).
    ///
    /// The sizes that define the network are required, so that a wrong object fails instead of
    /// silently becoming HF's default ViT-B/16. The rest take HF's defaults: PaliGemma's
    /// `vision_config` is written as a diff against them and omits `image_size` (224).
    pub fn from_hf(json: &Value, source: &str) -> Result<Self, ModelError> {
        require_value(json, "hidden_act", "gelu_pytorch_tanh", source)?;
        let config = Self {
            width: usize_field(json, "hidden_size", source)?,
            depth: usize_field(json, "num_hidden_layers", source)?,
            mlp_width: usize_field(json, "intermediate_size", source)?,
            heads: usize_field(json, "num_attention_heads", source)?,
            patch_size: usize_field(json, "patch_size", source)?,
            image_size: optional_usize(json, "image_size", source)?.unwrap_or(224),
            layer_norm_eps: optional_f64(json, "layer_norm_eps", source)?
                .unwrap_or_else(default_layer_norm_eps),
            channels: optional_usize(json, "num_channels", source)?
                .unwrap_or_else(default_channels),
        };
        config.validate()?;
        Ok(config)
    }

    /// Rejects sizes the tower cannot use, naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        check_vit_sizes(self.width, self.heads, self.patch_size, self.image_size)
    }

    /// Patches along each side of a native-size input.
    pub fn grid(&self) -> usize {
        self.image_size / self.patch_size
    }

    pub fn init(&self, device: &Device) -> Siglip {
        let attention = |d_in, d_out| xavier_linear(d_in, d_out, 0.0, device);
        let mlp = |d_in, d_out| xavier_linear(d_in, d_out, 1e-6, device);
        let norm = || LayerNorm::new(self.width, self.layer_norm_eps, device);
        let layer = || SiglipLayer {
            layer_norm1: norm(),
            self_attn: SiglipAttention {
                q_proj: attention(self.width, self.width),
                k_proj: attention(self.width, self.width),
                v_proj: attention(self.width, self.width),
                out_proj: attention(self.width, self.width),
                heads: self.heads,
            },
            layer_norm2: norm(),
            mlp: SiglipMlp {
                fc1: mlp(self.width, self.mlp_width),
                fc2: mlp(self.mlp_width, self.width),
            },
        };
        let patch = [self.patch_size, self.patch_size];
        Siglip {
            embeddings: SiglipEmbeddings {
                patch_embedding: lecun_normal_conv(
                    &Conv2dConfig::new([self.channels, self.width], patch).with_stride(patch),
                    device,
                ),
                position_embedding: normal_embedding(
                    self.grid().pow(2),
                    self.width,
                    (self.width as f64).sqrt().recip(),
                    None,
                    device,
                ),
            },
            encoder: SiglipEncoder {
                layers: (0..self.depth).map(|_| layer()).collect(),
            },
            post_layernorm: norm(),
            config: self.clone(),
        }
    }
}

/// The size checks SigLIP and DINOv2 share.
pub(crate) fn check_vit_sizes(
    width: usize,
    heads: usize,
    patch_size: usize,
    image_size: usize,
) -> Result<(), ModelError> {
    let bad = |field: &str, expected: &str| {
        Err(ModelError::Config {
            field: field.to_string(),
            message: expected.to_string(),
        })
    };
    if heads == 0 || !width.is_multiple_of(heads) {
        return bad("heads", "a non-zero divisor of width");
    }
    if patch_size == 0 || image_size < patch_size {
        return bad("patch_size", "non-zero and at most image_size");
    }
    Ok(())
}

#[derive(Module, Debug)]
pub struct SiglipEmbeddings {
    /// Kernel = stride = patch size, with bias; weight [width, channels, patch, patch].
    pub patch_embedding: Conv2d,
    /// One learned row per patch position, row-major over the grid (HF `nn.Embedding`).
    pub position_embedding: Embedding,
}

impl SiglipEmbeddings {
    /// pixel_values: [batch, channels, height, width] → [batch, patches, width]
    pub fn forward(&self, pixel_values: Tensor<4>) -> Tensor<3> {
        let patches = conv2d(&self.patch_embedding, pixel_values); // [b, w, gh, gw]
        let patches = patches.flatten::<3>(2, 3).swap_dims(1, 2); // [b, gh·gw, w]
        let [_, tokens, _] = patches.dims();
        let positions = self.position_embedding.weight.dims()[0];
        // PaliGemma never interpolates SigLIP's positions (HF `interpolate_pos_encoding=False`),
        // so only the native grid is accepted.
        assert_eq!(
            tokens, positions,
            "SigLIP input gives {tokens} patches; the position table has {positions}"
        );
        let table = self.position_embedding.weight.val().cast(patches.dtype());
        patches + table.unsqueeze::<3>()
    }
}

#[derive(Module, Debug)]
pub struct SiglipAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub out_proj: Linear,
    #[module(skip)]
    heads: usize,
}

impl SiglipAttention {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let attended = self_attention(
            linear(&self.q_proj, x.clone()),
            linear(&self.k_proj, x.clone()),
            linear(&self.v_proj, x),
            self.heads,
        );
        linear(&self.out_proj, attended)
    }
}

/// fc1 → tanh-GELU (HF `gelu_pytorch_tanh`) → fc2.
#[derive(Module, Debug)]
pub struct SiglipMlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl SiglipMlp {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        linear(&self.fc2, gelu_tanh(linear(&self.fc1, x)))
    }
}

/// One pre-LN encoder layer.
#[derive(Module, Debug)]
pub struct SiglipLayer {
    pub layer_norm1: LayerNorm,
    pub self_attn: SiglipAttention,
    pub layer_norm2: LayerNorm,
    pub mlp: SiglipMlp,
}

impl SiglipLayer {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.self_attn.forward(self.layer_norm1.forward(x));
        x.clone() + self.mlp.forward(self.layer_norm2.forward(x))
    }
}

#[derive(Module, Debug)]
pub struct SiglipEncoder {
    pub layers: Vec<SiglipLayer>,
}

#[derive(Module, Debug)]
pub struct Siglip {
    pub embeddings: SiglipEmbeddings,
    pub encoder: SiglipEncoder,
    pub post_layernorm: LayerNorm,
    #[module(skip)]
    pub config: SiglipConfig,
}

impl Siglip {
    /// HF `last_hidden_state`: patch tokens after the final LayerNorm, row-major over the grid.
    ///
    /// pixel_values: [batch, channels, image_size, image_size] (in [−1, 1] for PaliGemma)
    /// → [batch, patches, width]
    pub fn forward(&self, pixel_values: Tensor<4>) -> Tensor<3> {
        let x = self.embeddings.forward(pixel_values);
        let x = self.encoder.layers.iter().fold(x, |x, layer| {
            recompute::layer(layer, x, SiglipLayer::forward)
        });
        self.post_layernorm.forward(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;
    use serde_json::json;

    #[test]
    fn forward_gives_one_token_per_patch() {
        let device = Device::default();
        let config = SiglipConfig::tiny();
        let model = config.init(&device);
        let side = config.image_size;
        let pixels = Tensor::<4>::random(
            [2, 3, side, side],
            Distribution::Uniform(-1.0, 1.0),
            &device,
        );
        assert_eq!(
            model.forward(pixels).dims(),
            [2, config.grid().pow(2), config.width]
        );
    }

    #[test]
    fn so400m_has_the_reference_parameter_count() {
        // SPEC §8: SigLIP So400m/14 at 224 without head.
        let model = SiglipConfig::so400m_14_224().init(&Device::default());
        assert_eq!(model.num_params(), 412_442_352);
    }

    #[test]
    fn from_hf_reads_paligemma_vision_config() {
        // `google/paligemma-3b-pt-224`'s vision_config: HF defaults (image_size 224, eps, act)
        // are omitted.
        let json = json!({
            "hidden_size": 1152, "intermediate_size": 4304, "model_type": "siglip_vision_model",
            "num_attention_heads": 16, "num_hidden_layers": 27, "num_image_tokens": 256,
            "patch_size": 14, "projection_dim": 2048, "projector_hidden_act": "gelu_fast",
            "vision_use_head": false
        });
        let config = SiglipConfig::from_hf(&json, "config.json").unwrap();
        assert_eq!(config, SiglipConfig::so400m_14_224());
    }

    #[test]
    fn from_hf_rejects_another_activation() {
        let json = json!({
            "hidden_size": 32, "intermediate_size": 64, "num_attention_heads": 4,
            "num_hidden_layers": 2, "patch_size": 14, "hidden_act": "gelu"
        });
        let err = SiglipConfig::from_hf(&json, "cfg").unwrap_err().to_string();
        assert!(err.contains("hidden_act"), "{err}");
    }

    #[test]
    fn config_round_trips_through_serde() {
        let config = SiglipConfig::tiny();
        let text = serde_json::to_string(&config).unwrap();
        assert_eq!(serde_json::from_str::<SiglipConfig>(&text).unwrap(), config);
    }
}
