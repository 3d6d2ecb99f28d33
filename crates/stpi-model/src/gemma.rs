//! The Gemma decoder (HF `GemmaModel` / `GemmaForCausalLM` semantics): PaliGemma's Gemma-2B and,
//! with adaptive norms and no embedding, π0.5's Gemma-300M action expert.
//!
//! Field names mirror the HF checkpoint keys (`layers.N.self_attn.q_proj`, …) so that weight
//! import is a prefix table, not string surgery.

use burn::module::Module;
use burn::nn::{Embedding, Linear};
use burn::tensor::{Bool, Device, Int, Tensor};
use serde::{Deserialize, Serialize};
use stpi_kernels::{embedding, gelu_glu, linear, matmul};

use crate::error::ModelError;
use crate::init::{INITIALIZER_RANGE, normal_embedding, normal_linear};
use crate::mixture::{ExpertTokens, joint_forward};
use crate::rms_norm::RmsNorm;
use crate::rope::RopeTables;

/// Sizes of one Gemma decoder. `head_dim` is free: Gemma-2B has 8 heads of 256 on a 2048 width,
/// and nothing requires `heads · head_dim = width`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GemmaConfig {
    pub width: usize,
    pub depth: usize,
    pub mlp_width: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
    /// Token vocabulary; `None` for a decoder fed embeddings only (the action expert).
    pub vocab_size: Option<usize>,
    /// Width of the adaRMS conditioning vector; `Some` makes every norm adaptive (π0.5 expert).
    pub adarms_cond_width: Option<usize>,
    #[serde(default = "default_rms_eps")]
    pub rms_eps: f64,
    #[serde(default = "default_rope_theta")]
    pub rope_theta: f64,
}

fn default_rms_eps() -> f64 {
    1e-6
}

fn default_rope_theta() -> f64 {
    10_000.0
}

/// PaliGemma's tokenizer vocabulary (openpi `PALIGEMMA_VOCAB_SIZE`).
pub const PALIGEMMA_VOCAB: usize = 257_152;

/// Gemma's `<pad>` id (`pad_token_id` in every Gemma and PaliGemma config): its embedding row
/// starts at zero, as HF's `padding_idx` makes it.
const PAD: usize = 0;

impl GemmaConfig {
    /// PaliGemma's language model (openpi `gemma_2b`).
    pub fn gemma_2b() -> Self {
        Self {
            width: 2048,
            depth: 18,
            mlp_width: 16_384,
            heads: 8,
            kv_heads: 1,
            head_dim: 256,
            vocab_size: Some(PALIGEMMA_VOCAB),
            adarms_cond_width: None,
            rms_eps: default_rms_eps(),
            rope_theta: default_rope_theta(),
        }
    }

    /// π0.5's action expert (openpi `gemma_300m`), adaRMS-conditioned on the flow time.
    pub fn gemma_300m_expert() -> Self {
        Self {
            width: 1024,
            depth: 18,
            mlp_width: 4096,
            heads: 8,
            kv_heads: 1,
            head_dim: 256,
            vocab_size: None,
            adarms_cond_width: Some(1024),
            rms_eps: default_rms_eps(),
            rope_theta: default_rope_theta(),
        }
    }

    /// A CPU-sized VLM decoder for tests and smoke runs.
    pub fn tiny() -> Self {
        Self {
            width: 64,
            depth: 2,
            mlp_width: 128,
            heads: 4,
            kv_heads: 1,
            head_dim: 16,
            vocab_size: Some(512),
            adarms_cond_width: None,
            rms_eps: default_rms_eps(),
            rope_theta: default_rope_theta(),
        }
    }

    /// A CPU-sized action expert matching [`GemmaConfig::tiny`]'s depth and heads.
    pub fn tiny_expert() -> Self {
        Self {
            width: 32,
            mlp_width: 64,
            vocab_size: None,
            adarms_cond_width: Some(32),
            ..Self::tiny()
        }
    }

    /// Reads the sizes from an HF `GemmaConfig` JSON object (`config.json` or `text_config`).
    pub fn from_hf(json: &serde_json::Value, source: &str) -> Result<Self, ModelError> {
        let field = |name: &str| crate::hf_config::usize_field(json, name, source);
        let heads = field("num_attention_heads")?;
        let width = field("hidden_size")?;
        if heads == 0 {
            return Err(ModelError::HfConfig {
                source_name: source.to_string(),
                field: "num_attention_heads".into(),
                message: "must be at least 1".into(),
            });
        }
        let config = Self {
            width,
            depth: field("num_hidden_layers")?,
            mlp_width: field("intermediate_size")?,
            heads,
            kv_heads: crate::hf_config::optional_usize(json, "num_key_value_heads", source)?
                .unwrap_or(heads),
            head_dim: crate::hf_config::optional_usize(json, "head_dim", source)?
                .unwrap_or(width / heads),
            vocab_size: Some(field("vocab_size")?),
            adarms_cond_width: None,
            rms_eps: crate::hf_config::optional_f64(json, "rms_norm_eps", source)?
                .unwrap_or_else(default_rms_eps),
            rope_theta: crate::hf_config::optional_f64(json, "rope_theta", source)?
                .unwrap_or_else(default_rope_theta),
        };
        config.validate()?;
        Ok(config)
    }

    /// Rejects sizes the attention cannot use, naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, expected: &str| {
            Err(ModelError::Config {
                field: field.to_string(),
                message: expected.to_string(),
            })
        };
        if self.kv_heads == 0 || !self.heads.is_multiple_of(self.kv_heads) {
            return bad("kv_heads", "a non-zero divisor of heads");
        }
        if !self.head_dim.is_multiple_of(2) {
            return bad(
                "head_dim",
                "an even number (rotary embeddings rotate pairs)",
            );
        }
        if self.width == 0 || self.depth == 0 || self.mlp_width == 0 {
            return bad("width/depth/mlp_width", "non-zero");
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> Gemma {
        Gemma {
            embed_tokens: self.vocab_size.map(|vocab| {
                normal_embedding(vocab, self.width, INITIALIZER_RANGE, Some(PAD), device)
            }),
            layers: (0..self.depth).map(|_| self.init_layer(device)).collect(),
            norm: self.init_norm(device),
            config: self.clone(),
        }
    }

    fn init_norm(&self, device: &Device) -> RmsNorm {
        match self.adarms_cond_width {
            Some(cond) => RmsNorm::adaptive(self.width, cond, self.rms_eps, device),
            None => RmsNorm::plain(self.width, self.rms_eps, device),
        }
    }

    fn init_layer(&self, device: &Device) -> GemmaLayer {
        let linear = |d_in, d_out| normal_linear(d_in, d_out, INITIALIZER_RANGE, false, device);
        GemmaLayer {
            input_layernorm: self.init_norm(device),
            self_attn: GemmaAttention {
                q_proj: linear(self.width, self.heads * self.head_dim),
                k_proj: linear(self.width, self.kv_heads * self.head_dim),
                v_proj: linear(self.width, self.kv_heads * self.head_dim),
                o_proj: linear(self.heads * self.head_dim, self.width),
            },
            post_attention_layernorm: self.init_norm(device),
            mlp: GemmaMlp {
                gate_proj: linear(self.width, self.mlp_width),
                up_proj: linear(self.width, self.mlp_width),
                down_proj: linear(self.mlp_width, self.width),
            },
        }
    }
}

#[derive(Module, Debug)]
pub struct GemmaAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub o_proj: Linear,
}

/// GeGLU with tanh-GELU (`gelu_pytorch_tanh`).
#[derive(Module, Debug)]
pub struct GemmaMlp {
    pub gate_proj: Linear,
    pub up_proj: Linear,
    pub down_proj: Linear,
}

impl GemmaMlp {
    /// x: [batch, seq, width] → [batch, seq, width]
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let hidden = gelu_glu(linear(&self.gate_proj, x.clone()), linear(&self.up_proj, x));
        linear(&self.down_proj, hidden)
    }
}

/// One pre-norm decoder layer. It is split into the half before attention and the half after,
/// because the joint two-expert stack (`mixture.rs`) runs attention over both experts' tokens
/// at once between those halves.
#[derive(Module, Debug)]
pub struct GemmaLayer {
    pub input_layernorm: RmsNorm,
    pub self_attn: GemmaAttention,
    pub post_attention_layernorm: RmsNorm,
    pub mlp: GemmaMlp,
}

/// Queries, keys and values of one expert's tokens, rotated, plus the residual gate.
pub struct Projected {
    /// [batch, heads, seq, head_dim]
    pub q: Tensor<4>,
    /// [batch, kv_heads, seq, head_dim]
    pub k: Tensor<4>,
    /// [batch, kv_heads, seq, head_dim]
    pub v: Tensor<4>,
    /// adaRMS gate of the attention residual, [batch, 1, width]
    pub gate: Option<Tensor<3>>,
}

impl GemmaLayer {
    /// x: [batch, seq, width]
    pub fn project(
        &self,
        x: Tensor<3>,
        cond: Option<&Tensor<2>>,
        rope: &RopeTables,
        config: &GemmaConfig,
    ) -> Projected {
        let [batch, seq, _] = x.dims();
        let (y, gate) = self.input_layernorm.forward(x, cond);
        let heads = |t: Tensor<3>, n: usize| {
            t.reshape([batch, seq, n, config.head_dim]).swap_dims(1, 2) // [b, n, s, d]
        };
        let attn = &self.self_attn;
        Projected {
            q: rope.apply(heads(linear(&attn.q_proj, y.clone()), config.heads)),
            k: rope.apply(heads(linear(&attn.k_proj, y.clone()), config.kv_heads)),
            v: heads(linear(&attn.v_proj, y), config.kv_heads),
            gate,
        }
    }

    /// Residual + output projection, then the MLP block.
    ///
    /// x: [batch, seq, width] (the layer input); attended: [batch, heads, seq, head_dim].
    pub fn finish(
        &self,
        x: Tensor<3>,
        attended: Tensor<4>,
        gate: Option<Tensor<3>>,
        cond: Option<&Tensor<2>>,
    ) -> Tensor<3> {
        let [batch, heads, seq, head_dim] = attended.dims();
        let attended = attended
            .swap_dims(1, 2)
            .reshape([batch, seq, heads * head_dim]);
        let x = gated_residual(x, linear(&self.self_attn.o_proj, attended), gate);
        let (y, gate) = self.post_attention_layernorm.forward(x.clone(), cond);
        gated_residual(x, self.mlp.forward(y), gate)
    }
}

fn gated_residual(x: Tensor<3>, update: Tensor<3>, gate: Option<Tensor<3>>) -> Tensor<3> {
    match gate {
        Some(gate) => x + update * gate,
        None => x + update,
    }
}

/// A Gemma decoder: optional token embedding, layers, final norm.
#[derive(Module, Debug)]
pub struct Gemma {
    pub embed_tokens: Option<Embedding>,
    pub layers: Vec<GemmaLayer>,
    pub norm: RmsNorm,
    #[module(skip)]
    pub config: GemmaConfig,
}

impl Gemma {
    /// Token embeddings scaled by √width, as `GemmaModel` does before the first layer.
    ///
    /// ids: [batch, seq] → [batch, seq, width]
    pub fn embed(&self, ids: Tensor<2, Int>) -> Tensor<3> {
        let table = self
            .embed_tokens
            .as_ref()
            .expect("embed() on a decoder built without a vocabulary");
        embedding(table.weight.val(), ids) * (self.config.width as f64).sqrt()
    }

    /// LM logits with the output head tied to the embedding table.
    ///
    /// hidden: [batch, seq, width] (after the final norm) → [batch, seq, vocab]
    pub fn logits(&self, hidden: Tensor<3>) -> Tensor<3> {
        let embedding = self
            .embed_tokens
            .as_ref()
            .expect("logits() on a decoder built without a vocabulary");
        let table = embedding.weight.val().cast(hidden.dtype()); // [vocab, width]
        let [batch, seq, width] = hidden.dims();
        let vocab = table.dims()[0];
        matmul(hidden.reshape([batch * seq, width]), table.transpose()).reshape([batch, seq, vocab])
    }

    /// Full forward of already-embedded tokens through every layer and the final norm: the
    /// joint stack with this decoder as its only expert.
    ///
    /// x: [batch, seq, width]; visible: [batch, seq, seq]; positions: [batch, seq]
    pub fn forward_embeddings(
        &self,
        x: Tensor<3>,
        visible: Tensor<3, Bool>,
        positions: Tensor<2, Int>,
        cond: Option<Tensor<2>>,
    ) -> Tensor<3> {
        let tokens = ExpertTokens {
            decoder: self,
            x,
            positions,
            cond,
        };
        let mut out = joint_forward(vec![tokens], visible, None);
        out.hidden.remove(0)
    }

    /// `GemmaForCausalLM`: ids → logits under the given mask and positions.
    ///
    /// ids: [batch, seq]; visible: [batch, seq, seq]; positions: [batch, seq] → [batch, seq, vocab]
    pub fn forward_lm(
        &self,
        ids: Tensor<2, Int>,
        visible: Tensor<3, Bool>,
        positions: Tensor<2, Int>,
    ) -> Tensor<3> {
        let hidden = self.forward_embeddings(self.embed(ids), visible, positions, None);
        self.logits(hidden)
    }
}
