//! DINOv2 with registers (HF `Dinov2WithRegistersModel` semantics): ST-π's geometry encoder
//! (SPEC §3.2), loaded from `facebook/dinov2-with-registers-large` or VGGT's `patch_embed`.
//!
//! Field names mirror the HF keys (`embeddings.cls_token`, `encoder.layer.N.attention.attention.
//! query`, `layernorm`, …). HF's `embeddings.mask_token` only serves masked-image pre-training and
//! is not a parameter here; the importer lists it as ignored.

use burn::module::{Initializer, Module, Param};
use burn::nn::Linear;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use stpi_kernels::{conv2d, gelu_erf, linear};

use crate::attention::self_attention;
use crate::error::ModelError;
use crate::hf_config::{optional_f64, optional_usize, require_value, usize_field};
use crate::init::{INITIALIZER_RANGE, normal_conv, normal_linear};
use crate::interpolate::bicubic_antialiased;
use crate::layer_norm::LayerNorm;
use crate::recompute;
use crate::siglip::check_vit_sizes;

/// Sizes of a DINOv2-with-registers ViT.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dinov2Config {
    pub width: usize,
    pub depth: usize,
    /// HF `int(hidden_size · mlp_ratio)`.
    pub mlp_width: usize,
    pub heads: usize,
    pub patch_size: usize,
    /// The resolution the position table was trained at: `(image_size / patch_size)²` patch
    /// positions. Inputs of another size get the table resampled (see `interpolate.rs`).
    pub image_size: usize,
    pub num_register_tokens: usize,
    #[serde(default = "default_layer_norm_eps")]
    pub layer_norm_eps: f64,
    /// Initial value of every LayerScale vector (imported weights replace it).
    #[serde(default = "default_layerscale_value")]
    pub layerscale_value: f64,
    #[serde(default = "default_channels")]
    pub channels: usize,
}

fn default_layer_norm_eps() -> f64 {
    1e-6
}

fn default_layerscale_value() -> f64 {
    1.0
}

fn default_channels() -> usize {
    3
}

impl Dinov2Config {
    /// DINOv2-L/14 with 4 registers as published (`facebook/dinov2-with-registers-large`, and
    /// VGGT's `aggregator.patch_embed`): the position table is for 518 pixels (37×37 patches), so
    /// ST-π's 224-pixel inputs (16×16 patches) run on a resampled table.
    pub fn vitl14_reg4_224() -> Self {
        Self {
            width: 1024,
            depth: 24,
            mlp_width: 4096,
            heads: 16,
            patch_size: 14,
            image_size: 518,
            num_register_tokens: 4,
            layer_norm_eps: default_layer_norm_eps(),
            layerscale_value: default_layerscale_value(),
            channels: default_channels(),
        }
    }

    /// A CPU-sized encoder for tests and smoke runs: 4×4 patches of 14 at 56 pixels.
    pub fn tiny() -> Self {
        Self {
            width: 32,
            depth: 2,
            mlp_width: 64,
            heads: 4,
            patch_size: 14,
            image_size: 56,
            num_register_tokens: 4,
            layer_norm_eps: default_layer_norm_eps(),
            layerscale_value: default_layerscale_value(),
            channels: default_channels(),
        }
    }

    /// Reads an HF `Dinov2WithRegistersConfig` JSON object. The sizes that define the network
    /// are required; `mlp_ratio`, `num_register_tokens`, `layer_norm_eps`, `layerscale_value`
    /// and `num_channels` take HF's defaults. Variants this crate does not implement (SwiGLU MLP
    /// of ViT-g, no qkv bias, another activation) are errors.
    pub fn from_hf(json: &Value, source: &str) -> Result<Self, ModelError> {
        require_value(json, "hidden_act", "gelu", source)?;
        require_value(json, "use_swiglu_ffn", false, source)?;
        require_value(json, "qkv_bias", true, source)?;
        let width = usize_field(json, "hidden_size", source)?;
        let mlp_ratio = optional_f64(json, "mlp_ratio", source)?.unwrap_or(4.0);
        let config = Self {
            width,
            depth: usize_field(json, "num_hidden_layers", source)?,
            mlp_width: (width as f64 * mlp_ratio) as usize,
            heads: usize_field(json, "num_attention_heads", source)?,
            patch_size: usize_field(json, "patch_size", source)?,
            image_size: usize_field(json, "image_size", source)?,
            num_register_tokens: optional_usize(json, "num_register_tokens", source)?.unwrap_or(4),
            layer_norm_eps: optional_f64(json, "layer_norm_eps", source)?
                .unwrap_or_else(default_layer_norm_eps),
            layerscale_value: optional_f64(json, "layerscale_value", source)?
                .unwrap_or_else(default_layerscale_value),
            channels: optional_usize(json, "num_channels", source)?
                .unwrap_or_else(default_channels),
        };
        config.validate()?;
        Ok(config)
    }

    /// Rejects sizes the encoder cannot use, naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        check_vit_sizes(self.width, self.heads, self.patch_size, self.image_size)
    }

    /// Patches along each side of the position table.
    pub fn grid(&self) -> usize {
        self.image_size / self.patch_size
    }

    pub fn init(&self, device: &Device) -> Dinov2 {
        let linear = |d_in, d_out| normal_linear(d_in, d_out, INITIALIZER_RANGE, true, device);
        let norm = || LayerNorm::new(self.width, self.layer_norm_eps, device);
        let scale = || LayerScale {
            lambda1: Initializer::Constant {
                value: self.layerscale_value,
            }
            .init([self.width], device),
        };
        let layer = || Dinov2Layer {
            norm1: norm(),
            attention: Dinov2Attention {
                attention: Dinov2SelfAttention {
                    query: linear(self.width, self.width),
                    key: linear(self.width, self.width),
                    value: linear(self.width, self.width),
                    heads: self.heads,
                },
                output: Dinov2SelfOutput {
                    dense: linear(self.width, self.width),
                },
            },
            layer_scale1: scale(),
            norm2: norm(),
            mlp: Dinov2Mlp {
                fc1: linear(self.width, self.mlp_width),
                fc2: linear(self.mlp_width, self.width),
            },
            layer_scale2: scale(),
        };
        // HF's initialisation (see `crate::init`): N(0, 0.02²) for CLS and positions, zero
        // registers.
        let normal = Initializer::Normal {
            mean: 0.0,
            std: INITIALIZER_RANGE,
        };
        let patch = [self.patch_size, self.patch_size];
        Dinov2 {
            embeddings: Dinov2Embeddings {
                cls_token: normal.init([1, 1, self.width], device),
                register_tokens: Initializer::Zeros
                    .init([1, self.num_register_tokens, self.width], device),
                position_embeddings: normal.init([1, 1 + self.grid().pow(2), self.width], device),
                patch_embeddings: Dinov2PatchEmbeddings {
                    projection: normal_conv(
                        &Conv2dConfig::new([self.channels, self.width], patch).with_stride(patch),
                        INITIALIZER_RANGE,
                        device,
                    ),
                },
                grid: self.grid(),
            },
            encoder: Dinov2Encoder {
                layer: (0..self.depth).map(|_| layer()).collect(),
            },
            layernorm: norm(),
            config: self.clone(),
        }
    }
}

#[derive(Module, Debug)]
pub struct Dinov2PatchEmbeddings {
    /// Kernel = stride = patch size, with bias; weight [width, channels, patch, patch].
    pub projection: Conv2d,
}

#[derive(Module, Debug)]
pub struct Dinov2Embeddings {
    /// [1, 1, width]
    pub cls_token: Param<Tensor<3>>,
    /// [1, registers, width]
    pub register_tokens: Param<Tensor<3>>,
    /// [1, 1 + grid², width]: CLS first, then the patch grid row-major.
    pub position_embeddings: Param<Tensor<3>>,
    pub patch_embeddings: Dinov2PatchEmbeddings,
    #[module(skip)]
    grid: usize,
}

impl Dinov2Embeddings {
    /// Tokens in HF's order `[CLS, registers…, patches…]`. Position embeddings go on CLS and the
    /// patches only: HF adds them before it inserts the registers.
    ///
    /// pixel_values: [batch, channels, height, width] → [batch, 1 + registers + patches, width]
    pub fn forward(&self, pixel_values: Tensor<4>) -> Tensor<3> {
        let patches = conv2d(&self.patch_embeddings.projection, pixel_values); // [b, w, gh, gw]
        let [batch, width, grid_h, grid_w] = patches.dims();
        let patches = patches.flatten::<3>(2, 3).swap_dims(1, 2); // [b, gh·gw, w]
        let dtype = patches.dtype();
        let positions = self.position_embeddings.val().cast(dtype);
        let cls_position = positions.clone().narrow(1, 0, 1);
        let table = positions.narrow(1, 1, self.grid * self.grid); // [1, grid², w]
        // At the native grid HF uses the table as stored (its resampling would be the identity
        // there anyway); anywhere else it is resampled, non-square grids included.
        let patch_positions = if [grid_h, grid_w] == [self.grid, self.grid] {
            table
        } else {
            let table = table.reshape([1, self.grid, self.grid, width]);
            bicubic_antialiased(table, [grid_h, grid_w]).reshape([1, grid_h * grid_w, width])
        };
        let cls = (self.cls_token.val().cast(dtype) + cls_position).expand([batch, 1, width]);
        let registers = self.register_tokens.val().cast(dtype);
        let [_, count, _] = registers.dims();
        let registers = registers.expand([batch, count, width]);
        Tensor::cat(vec![cls, registers, patches + patch_positions], 1)
    }
}

#[derive(Module, Debug)]
pub struct Dinov2SelfAttention {
    pub query: Linear,
    pub key: Linear,
    pub value: Linear,
    #[module(skip)]
    heads: usize,
}

#[derive(Module, Debug)]
pub struct Dinov2SelfOutput {
    pub dense: Linear,
}

/// HF splits the block's attention into the q/k/v part and the output projection.
#[derive(Module, Debug)]
pub struct Dinov2Attention {
    pub attention: Dinov2SelfAttention,
    pub output: Dinov2SelfOutput,
}

impl Dinov2Attention {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let qkv = &self.attention;
        let attended = self_attention(
            linear(&qkv.query, x.clone()),
            linear(&qkv.key, x.clone()),
            linear(&qkv.value, x),
            qkv.heads,
        );
        linear(&self.output.dense, attended)
    }
}

/// Per-channel scale of a residual branch.
#[derive(Module, Debug)]
pub struct LayerScale {
    /// [width]
    pub lambda1: Param<Tensor<1>>,
}

impl LayerScale {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let scale = self.lambda1.val().cast(x.dtype());
        x * scale.unsqueeze::<3>()
    }
}

/// fc1 → exact (erf) GELU, HF's `hidden_act="gelu"` → fc2.
#[derive(Module, Debug)]
pub struct Dinov2Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl Dinov2Mlp {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        linear(&self.fc2, gelu_erf(linear(&self.fc1, x)))
    }
}

/// One pre-LN block with LayerScale on both residual branches.
#[derive(Module, Debug)]
pub struct Dinov2Layer {
    pub norm1: LayerNorm,
    pub attention: Dinov2Attention,
    pub layer_scale1: LayerScale,
    pub norm2: LayerNorm,
    pub mlp: Dinov2Mlp,
    pub layer_scale2: LayerScale,
}

impl Dinov2Layer {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let attended = self.attention.forward(self.norm1.forward(x.clone()));
        let x = x + self.layer_scale1.forward(attended);
        let mlp = self.mlp.forward(self.norm2.forward(x.clone()));
        x + self.layer_scale2.forward(mlp)
    }
}

#[derive(Module, Debug)]
pub struct Dinov2Encoder {
    pub layer: Vec<Dinov2Layer>,
}

#[derive(Module, Debug)]
pub struct Dinov2 {
    pub embeddings: Dinov2Embeddings,
    pub encoder: Dinov2Encoder,
    pub layernorm: LayerNorm,
    #[module(skip)]
    pub config: Dinov2Config,
}

impl Dinov2 {
    /// HF `last_hidden_state`: every token after the final LayerNorm.
    ///
    /// pixel_values: [batch, channels, height, width] (ImageNet-normalised)
    /// → [batch, 1 + registers + patches, width]
    pub fn forward(&self, pixel_values: Tensor<4>) -> Tensor<3> {
        let x = self.embeddings.forward(pixel_values);
        let x = self.encoder.layer.iter().fold(x, |x, layer| {
            recompute::layer(layer, x, Dinov2Layer::forward)
        });
        self.layernorm.forward(x)
    }

    /// The patch tokens alone, row-major over the grid (CLS and registers dropped): what ST-π's
    /// geometry adapter consumes.
    ///
    /// pixel_values: [batch, channels, height, width] → [batch, patches, width]
    pub fn patch_tokens(&self, pixel_values: Tensor<4>) -> Tensor<3> {
        let hidden = self.forward(pixel_values);
        let skip = 1 + self.config.num_register_tokens;
        let tokens = hidden.dims()[1];
        hidden.narrow(1, skip, tokens - skip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;
    use serde_json::json;

    fn pixels(height: usize, width: usize, device: &Device) -> Tensor<4> {
        Tensor::random(
            [2, 3, height, width],
            Distribution::Normal(0.0, 1.0),
            device,
        )
    }

    /// A tiny model whose patch projection is zero, so that the embeddings' patch tokens are
    /// exactly the position embeddings they received.
    fn blind_tiny(device: &Device) -> Dinov2 {
        let mut model = Dinov2Config::tiny().init(device);
        let projection = &mut model.embeddings.patch_embeddings.projection;
        projection.weight = Param::from_tensor(Tensor::zeros(projection.weight.dims(), device));
        projection.bias = Some(Param::from_tensor(Tensor::zeros([32], device)));
        model
    }

    fn max_abs_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b).abs().max().into_scalar()
    }

    #[test]
    fn forward_keeps_cls_and_registers_and_patch_tokens_drops_them() {
        let device = Device::default();
        let config = Dinov2Config::tiny();
        let model = config.init(&device);
        let x = pixels(56, 56, &device);
        assert_eq!(model.forward(x.clone()).dims(), [2, 1 + 4 + 16, 32]);
        assert_eq!(model.patch_tokens(x).dims(), [2, 16, 32]);
        assert_eq!(
            model.patch_tokens(pixels(42, 70, &device)).dims(),
            [2, 15, 32]
        );
    }

    #[test]
    fn native_grid_uses_the_stored_embeddings_unchanged() {
        let device = Device::default();
        let model = blind_tiny(&device);
        let tokens = model.embeddings.forward(pixels(56, 56, &device));
        let stored = model.embeddings.position_embeddings.val();
        let patch_positions = tokens.clone().narrow(1, 5, 16).narrow(0, 1, 1);
        assert_eq!(
            max_abs_diff(patch_positions, stored.clone().narrow(1, 1, 16)),
            0.0
        );
        let cls = model.embeddings.cls_token.val() + stored.narrow(1, 0, 1);
        assert_eq!(
            max_abs_diff(tokens.clone().narrow(1, 0, 1).narrow(0, 0, 1), cls),
            0.0
        );
        let registers = model.embeddings.register_tokens.val();
        assert_eq!(
            max_abs_diff(tokens.narrow(1, 1, 4).narrow(0, 1, 1), registers),
            0.0
        );
    }

    #[test]
    fn another_grid_gets_the_resampled_table() {
        let device = Device::default();
        let model = blind_tiny(&device);
        let tokens = model.embeddings.forward(pixels(28, 42, &device));
        let table = model.embeddings.position_embeddings.val().narrow(1, 1, 16);
        let expected =
            bicubic_antialiased(table.reshape([1, 4, 4, 32]), [2, 3]).reshape([1, 6, 32]);
        assert_eq!(
            max_abs_diff(tokens.narrow(1, 5, 6).narrow(0, 0, 1), expected),
            0.0
        );
    }

    #[test]
    fn vitl14_reg4_has_the_reference_parameter_count() {
        // SPEC §8 counts DINOv2-L/14 + 4 registers "at 224" as HF builds it: a 16×16 position
        // table and the 1024-wide mask token, which this module leaves out.
        let at_224 = Dinov2Config {
            image_size: 224,
            ..Dinov2Config::vitl14_reg4_224()
        };
        let model = at_224.init(&Device::default());
        assert_eq!(model.num_params() + 1024, 303_233_024);
    }

    fn published_large_config() -> Value {
        // `facebook/dinov2-with-registers-large` config.json, architecture fields.
        json!({
            "hidden_act": "gelu", "hidden_size": 1024, "image_size": 518,
            "layer_norm_eps": 1e-06, "layerscale_value": 1.0, "mlp_ratio": 4,
            "model_type": "dinov2_with_registers", "num_attention_heads": 16, "num_channels": 3,
            "num_hidden_layers": 24, "num_register_tokens": 4, "patch_size": 14,
            "qkv_bias": true, "use_swiglu_ffn": false
        })
    }

    #[test]
    fn from_hf_reads_the_published_large_config() {
        let config = Dinov2Config::from_hf(&published_large_config(), "config.json").unwrap();
        assert_eq!(config, Dinov2Config::vitl14_reg4_224());
    }

    #[test]
    fn from_hf_rejects_the_swiglu_variant() {
        let mut json = published_large_config();
        json["use_swiglu_ffn"] = json!(true);
        let err = Dinov2Config::from_hf(&json, "config.json")
            .unwrap_err()
            .to_string();
        assert!(err.contains("use_swiglu_ffn"), "{err}");
    }
}
