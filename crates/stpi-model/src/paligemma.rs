//! PaliGemma (HF `PaliGemmaForConditionalGeneration`): SigLIP patch tokens, projected to the
//! LM width, placed before the text tokens of a Gemma decoder. ST-π's prefix is built the same
//! way, so the fields carry ST-π's group names (`vision`, `vision_proj`, `llm`; SPEC §3.1).

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::attention::prefix_lm_visibility;
use crate::error::ModelError;
use crate::gemma::{Gemma, GemmaConfig};
use crate::hf_config;
use crate::init::{INITIALIZER_RANGE, normal_linear};
use crate::siglip::{Siglip, SiglipConfig};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaliGemmaConfig {
    pub vision: SiglipConfig,
    pub llm: GemmaConfig,
    /// Token id that marks an image slot in PaliGemma prompts.
    pub image_token_id: usize,
}

impl PaliGemmaConfig {
    /// `google/paligemma-3b-pt-224`.
    pub fn paligemma_3b_224() -> Self {
        Self {
            vision: SiglipConfig::so400m_14_224(),
            llm: GemmaConfig::gemma_2b(),
            image_token_id: 257_152,
        }
    }

    /// Reads an HF PaliGemma `config.json` (`vision_config`, `text_config`, `image_token_index`).
    pub fn from_hf(json: &serde_json::Value, source: &str) -> Result<Self, ModelError> {
        let vision =
            SiglipConfig::from_hf(hf_config::object(json, "vision_config", source)?, source)?;
        let llm = GemmaConfig::from_hf(hf_config::object(json, "text_config", source)?, source)?;
        let image_token_id = match hf_config::optional_usize(json, "image_token_id", source)? {
            Some(id) => id,
            None => hf_config::usize_field(json, "image_token_index", source)?,
        };
        let config = Self {
            vision,
            llm,
            image_token_id,
        };
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        self.vision.validate()?;
        self.llm.validate()
    }

    pub fn init(&self, device: &Device) -> PaliGemma {
        PaliGemma {
            vision: self.vision.init(device),
            vision_proj: normal_linear(
                self.vision.width,
                self.llm.width,
                INITIALIZER_RANGE,
                true,
                device,
            ),
            llm: self.llm.init(device),
        }
    }
}

#[derive(Module, Debug)]
pub struct PaliGemma {
    pub vision: Siglip,
    /// The multimodal projector (HF `multi_modal_projector.linear`).
    pub vision_proj: Linear,
    pub llm: Gemma,
}

impl PaliGemma {
    /// Image tokens in the LM's embedding space.
    ///
    /// HF divides the projector output by √width and the decoder multiplies every input
    /// embedding by √width, so the net image embedding is the projector output itself.
    ///
    /// pixel_values: [batch, 3, height, width] → [batch, patches, llm width]
    pub fn embed_images(&self, pixel_values: Tensor<4>) -> Tensor<3> {
        self.vision_proj.forward(self.vision.forward(pixel_values))
    }

    /// Logits for `[image tokens][text tokens]` under an explicit mask and positions.
    ///
    /// pixel_values: [batch, 3, h, w]; text_ids: [batch, text_len];
    /// visible, positions: over the joint sequence of patches + text_len tokens.
    /// Returns [batch, patches + text_len, vocab].
    pub fn forward(
        &self,
        pixel_values: Tensor<4>,
        text_ids: Tensor<2, Int>,
        visible: Tensor<3, Bool>,
        positions: Tensor<2, Int>,
    ) -> Tensor<3> {
        let x = Tensor::cat(
            vec![self.embed_images(pixel_values), self.llm.embed(text_ids)],
            1,
        );
        let hidden = self.llm.forward_embeddings(x, visible, positions, None);
        self.llm.logits(hidden)
    }

    /// HF's calling convention: `input_ids` start with one `image_token_id` per patch, and
    /// `token_type_ids` mark the bidirectional prefix (0: image + prompt) and the causal suffix
    /// (1). Ids and types are host values, [batch · seq] row-major; positions: [batch, seq].
    pub fn forward_hf(
        &self,
        config: &PaliGemmaConfig,
        pixel_values: Tensor<4>,
        input_ids: &[i64],
        token_type_ids: &[i64],
        positions: Tensor<2, Int>,
    ) -> Result<Tensor<3>, ModelError> {
        let [batch, seq] = positions.dims();
        let device = positions.device();
        let patches = config.vision.grid().pow(2);
        if input_ids.len() != batch * seq || token_type_ids.len() != batch * seq || seq < patches {
            return Err(ModelError::Config {
                field: "input_ids".into(),
                message: format!(
                    "expected {batch}×{seq} ids and token types with ≥ {patches} image slots"
                ),
            });
        }
        let mut text = Vec::with_capacity(batch * (seq - patches));
        for row in input_ids.chunks(seq) {
            if row[..patches]
                .iter()
                .any(|&t| t != config.image_token_id as i64)
            {
                return Err(ModelError::Config {
                    field: "input_ids".into(),
                    message: format!(
                        "PaliGemma prompts start with {patches} image tokens (id {})",
                        config.image_token_id
                    ),
                });
            }
            text.extend_from_slice(&row[patches..]);
        }
        let text =
            Tensor::<2, Int>::from_data(TensorData::new(text, [batch, seq - patches]), &device);
        let is_prefix: Vec<bool> = token_type_ids.iter().map(|&t| t == 0).collect();
        let visible = prefix_lm_visibility(&is_prefix, batch, seq, &device);
        Ok(self.forward(pixel_values, text, visible, positions))
    }
}
