//! ST-π: the spatiotemporal VLM (4D observation tokens, instruction, K action prompts and their
//! captions through Gemma) and the spatiotemporal action expert (SPEC §3). Field names are the
//! parameter groups of SPEC §3.1, so freezing, LoRA and learning rates address them by path.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, FloatDType, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use stpi_config::{Preset, Shape};
use stpi_kernels::linear;

use crate::dinov2::{Dinov2, Dinov2Config};
use crate::dual_generator::{Generators, fuse};
use crate::error::ModelError;
use crate::fusion::{Fusion, FusionConfig, Observation, history_pool};
use crate::gemma::{Gemma, GemmaConfig};
use crate::geometry_adapter::{GeometryAdapter, GeometryAdapterConfig};
use crate::heads::{RegressionHead, RegressionHeadConfig};
use crate::init::{INITIALIZER_RANGE, normal_linear};
use crate::mixture::{ExpertTokens, KvCache, check_compatible, joint_forward};
use crate::pi05::ActionIo;
use crate::prompts::{Attention, PromptMask, Prompts, SequenceLayout, Validity};
use crate::recompute::{self, Value};
use crate::siglip::{Siglip, SiglipConfig};
use crate::time_encoder::{TimeEncoder, TimeEncoderConfig};

/// The sizes of one training/inference sample (SPEC §1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleShape {
    /// W: frames in the observation window.
    pub frames: usize,
    /// V: camera views per frame.
    pub views: usize,
    /// K: prompts planned at once.
    pub prompts: usize,
    /// M: semantic queries per prompt.
    pub semantic: usize,
    /// H: action steps per chunk.
    pub horizon: usize,
    /// Instruction token slots (`max_text_tokens`).
    pub instruction_tokens: usize,
    /// Caption token slots per prompt, EOS included.
    pub caption_tokens: usize,
    /// History frames are average-pooled this much per side (SPEC §3.2).
    pub history_pool: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StPiConfig {
    pub vision: SiglipConfig,
    pub geometry: Dinov2Config,
    pub time_encoder: TimeEncoderConfig,
    pub llm: GemmaConfig,
    pub expert: GemmaConfig,
    /// Padded action width (32 for π0.5 compatibility).
    pub action_dim: usize,
    pub shape: SampleShape,
    #[serde(default)]
    pub prompt_mask: PromptMask,
    #[serde(default)]
    pub observation: Observation,
    #[serde(default)]
    pub generators: Generators,
    /// The framework ablation's "no decomposition" when false: no action prompts, no captions,
    /// no heads; the expert reads f_4D and the instruction directly, as π0.5's does.
    #[serde(default = "decomposed", skip_serializing_if = "is_decomposed")]
    pub decomposition: bool,
}

fn decomposed() -> bool {
    true
}

fn is_decomposed(decomposition: &bool) -> bool {
    *decomposition
}

impl StPiConfig {
    /// The paper-scale model: SigLIP So400m/14, DINOv2-L/14 + 4 registers, Gemma-2B, Gemma-300M.
    pub fn paper() -> Self {
        let s = Preset::Paper.shape();
        Self {
            vision: SiglipConfig {
                image_size: s.image_size,
                ..SiglipConfig::so400m_14_224()
            },
            // Its position table is for 518 pixels and is resampled to the input size.
            geometry: Dinov2Config::vitl14_reg4_224(),
            time_encoder: TimeEncoderConfig::paper(),
            llm: GemmaConfig::gemma_2b(),
            expert: GemmaConfig::gemma_300m_expert(),
            action_dim: s.action_dim,
            shape: SampleShape {
                frames: s.frames,
                views: s.views,
                prompts: s.prompts,
                semantic: 4,
                horizon: s.horizon,
                instruction_tokens: 48,
                caption_tokens: 16,
                history_pool: 2,
            },
            prompt_mask: PromptMask::Causal,
            observation: Observation::FourD,
            generators: Generators::Both,
            decomposition: true,
        }
    }

    /// A CPU-sized model with every part present, for tests and smoke runs.
    pub fn tiny() -> Self {
        let llm = GemmaConfig::tiny();
        let s = Preset::Tiny.shape();
        Self {
            vision: SiglipConfig {
                image_size: s.image_size,
                ..SiglipConfig::tiny()
            },
            geometry: Dinov2Config {
                image_size: s.image_size,
                ..Dinov2Config::tiny()
            },
            time_encoder: TimeEncoderConfig::tiny(),
            expert: GemmaConfig::tiny_expert(),
            action_dim: s.action_dim,
            shape: SampleShape {
                frames: s.frames,
                views: s.views,
                prompts: s.prompts,
                semantic: 2,
                horizon: s.horizon,
                instruction_tokens: 6,
                caption_tokens: 4,
                history_pool: 2,
            },
            llm,
            prompt_mask: PromptMask::Causal,
            observation: Observation::FourD,
            generators: Generators::Both,
            decomposition: true,
        }
    }

    /// What one sample holds for this model, as the data side builds it (`stpi_config`).
    pub fn sample_shape(&self) -> Shape {
        Shape {
            frames: self.shape.frames,
            views: self.shape.views,
            prompts: self.shape.prompts,
            horizon: self.shape.horizon,
            action_dim: self.action_dim,
            image_size: self.vision.image_size,
        }
    }

    /// Token grid side shared by the vision and geometry encoders at the input size.
    pub fn grid(&self) -> usize {
        self.vision.grid()
    }

    /// f_4D tokens per sample: the current frame keeps its grid, history frames are pooled.
    pub fn observation_tokens(&self) -> usize {
        let tokens = self.grid().pow(2);
        let pooled = (self.grid() / self.shape.history_pool).pow(2);
        let history = self.observation.frames(self.shape.frames) - 1;
        self.shape.views * (tokens + history * pooled)
    }

    /// The VLM sequence; without decomposition it is the prefix alone (K prompt targets may
    /// still come with the data, but no block plans them).
    pub fn layout(&self) -> SequenceLayout {
        SequenceLayout {
            observation: self.observation_tokens(),
            instruction: self.shape.instruction_tokens,
            prompts: if self.decomposition {
                self.shape.prompts
            } else {
                0
            },
            semantic: self.shape.semantic,
            caption: self.shape.caption_tokens,
        }
    }

    /// Rejects inconsistent sizes, naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, message: String| {
            Err(ModelError::Config {
                field: field.into(),
                message,
            })
        };
        self.llm.validate()?;
        self.expert.validate()?;
        check_compatible(&self.llm, &self.expert)?;
        if self.llm.vocab_size.is_none() {
            return bad(
                "llm.vocab_size",
                "the VLM needs a vocabulary for instructions and captions".into(),
            );
        }
        if self.expert.adarms_cond_width != Some(self.expert.width) {
            return bad(
                "expert.adarms_cond_width",
                format!("must equal expert.width ({})", self.expert.width),
            );
        }
        if self.geometry.patch_size != self.vision.patch_size {
            return bad(
                "geometry.patch_size",
                format!(
                    "must equal vision.patch_size ({}) so both encoders give the same token grid",
                    self.vision.patch_size
                ),
            );
        }
        let pool = self.shape.history_pool;
        if pool == 0 || !self.grid().is_multiple_of(pool) {
            return bad(
                "shape.history_pool",
                format!("must divide the {}-token grid side", self.grid()),
            );
        }
        for (field, value) in [
            ("shape.frames", self.shape.frames),
            ("shape.views", self.shape.views),
            ("shape.prompts", self.shape.prompts),
            ("shape.semantic", self.shape.semantic),
            ("shape.horizon", self.shape.horizon),
            ("shape.caption_tokens", self.shape.caption_tokens),
        ] {
            if value == 0 {
                return bad(field, "must be at least 1".into());
            }
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> StPi {
        let width = self.llm.width;
        let expert = self.expert.width;
        StPi {
            vision: self.vision.init(device),
            // PaliGemma's projector, initialised as HF does.
            vision_proj: normal_linear(self.vision.width, width, INITIALIZER_RANGE, true, device),
            geometry: Geometry {
                encoder: self.geometry.init(device),
                adapter: GeometryAdapterConfig {
                    input_width: self.geometry.width,
                    width,
                }
                .init(device),
            },
            time_encoder: self.time_encoder.init(device),
            fusion: FusionConfig {
                width,
                time_width: self.time_encoder.width,
            }
            .init(device),
            llm: self.llm.init(device),
            prompts: self
                .decomposition
                .then(|| Prompts::new(self.shape.prompts, self.shape.semantic, width, device)),
            heads: self.decomposition.then(|| Heads {
                spatial: RegressionHeadConfig::spatial(width).init(device),
                temporal: RegressionHeadConfig::temporal(width).init(device),
            }),
            expert: self.expert.init(device),
            action_io: ActionIo {
                action_in_proj: LinearConfig::new(self.action_dim, expert).init(device),
                action_out_proj: LinearConfig::new(expert, self.action_dim).init(device),
                time_mlp_in: LinearConfig::new(expert, expert).init(device),
                time_mlp_out: LinearConfig::new(expert, expert).init(device),
            },
            config: self.clone(),
            compute: FloatDType::F32,
        }
    }
}

#[derive(Module, Debug)]
pub struct Geometry {
    pub encoder: Dinov2,
    pub adapter: GeometryAdapter,
}

/// The train-only regression heads (SPEC §3.6).
#[derive(Module, Debug)]
pub struct Heads {
    pub spatial: RegressionHead,
    pub temporal: RegressionHead,
}

#[derive(Module, Debug)]
pub struct StPi {
    pub vision: Siglip,
    pub vision_proj: Linear,
    pub geometry: Geometry,
    pub time_encoder: TimeEncoder,
    pub fusion: Fusion,
    pub llm: Gemma,
    /// Absent without decomposition (`decomposition = false`), and so are the heads.
    pub prompts: Option<Prompts>,
    pub heads: Option<Heads>,
    pub expert: Gemma,
    pub action_io: ActionIo,
    #[module(skip)]
    pub config: StPiConfig,
    /// The dtype of activations and matmul inputs: the model's inputs (pixels, embeddings,
    /// prompt blocks, time conditioning, noisy actions) are cast to it where they enter, and its
    /// outputs (logits, head values, velocities) back to f32 before any loss or sampler reads
    /// them. Weights stay in whatever dtype they are stored in; each op casts them to this one.
    #[module(skip)]
    pub compute: FloatDType,
}

/// One batch of observations, already preprocessed (SPEC §3.2).
#[derive(Clone)]
pub struct Observations {
    /// SigLIP input in [−1, 1]: [batch, frames · views, 3, S, S], frames oldest → current,
    /// views in config order within a frame.
    pub siglip_pixels: Tensor<5>,
    /// ImageNet-normalised DINOv2 input, same layout; unused under `observation = "2d"`.
    pub dino_pixels: Tensor<5>,
    /// Seconds relative to the current frame (≤ 0): [batch, frames].
    pub timestamps: Tensor<2>,
}

/// The VLM's text inputs and every slot's validity (host values, row-major).
#[derive(Clone, Debug)]
pub struct TextInputs {
    /// [batch, instruction_tokens]
    pub instruction_ids: Tensor<2, Int>,
    /// Teacher-forced caption tokens, [batch, K, caption_tokens].
    pub caption_ids: Tensor<3, Int>,
    /// [batch · prefix_len]: observation tokens (a missing view is padding) then instruction.
    pub prefix_valid: Vec<bool>,
    /// [batch · K · caption_tokens]
    pub caption_valid: Vec<bool>,
}

/// What one VLM forward produces.
pub struct Plan {
    /// Final-normed hidden states of the whole sequence, [batch, len, D].
    pub hidden: Tensor<3>,
    /// Keys/values of every layer, reused by both generators and every denoising step.
    pub cache: KvCache,
    pub attention: Attention,
    pub prefix_valid: Vec<bool>,
}

/// The train-only readouts of a plan.
pub struct PlanReadout {
    /// Next-token logits for caption k token i, [batch, K, caption_tokens, vocab].
    pub caption_logits: Tensor<4>,
    /// [batch, K, 6]: box centre and size in metres.
    pub spatial: Tensor<3>,
    /// [batch, K]: remaining duration in seconds.
    pub temporal: Tensor<2>,
}

impl PlanReadout {
    /// The boxes as reported (inference, evaluation): sizes below 0 m become 0, a degenerate box
    /// at the predicted centre. The head regresses sizes unconstrained, as the paper's L1 on
    /// x_k does, so the losses read [`Self::spatial`] and a negative size still gets the
    /// gradient that makes it positive; a trained head predicts positive sizes anyway.
    ///
    /// Returns [batch, K, 6] like `spatial`.
    pub fn reported_boxes(&self) -> Tensor<3> {
        let centre = self.spatial.clone().narrow(2, 0, 3);
        let size = self.spatial.clone().narrow(2, 3, 3).clamp_min(0.0);
        Tensor::cat(vec![centre, size], 2)
    }
}

impl StPi {
    /// f_4D for a batch (SPEC §3.2–3.4). Returns [batch, observation_tokens, D].
    pub fn encode_observation(&self, obs: &Observations) -> Tensor<3> {
        let config = &self.config;
        let [batch, images, channels, height, width] = obs.siglip_pixels.dims();
        let views = config.shape.views;
        let frames = images / views;
        let tokens = config.grid().pow(2);
        let d = config.llm.width;
        let flat = |t: Tensor<5>| {
            t.reshape([batch * images, channels, height, width])
                .cast(self.compute)
        };

        let f_v = linear(
            &self.vision_proj,
            self.vision.forward(flat(obs.siglip_pixels.clone())),
        );
        let f_g = if config.observation.uses_geometry() {
            let patches = self
                .geometry
                .encoder
                .patch_tokens(flat(obs.dino_pixels.clone()));
            self.geometry.adapter.forward(patches)
        } else {
            f_v.zeros_like()
        };
        let time_width = config.time_encoder.width;
        let phi = self
            .time_encoder
            .forward(obs.timestamps.clone()) // [b, frames, D_t]
            .cast(self.compute)
            .unsqueeze_dim::<4>(2)
            .expand([batch, frames, views, time_width])
            .reshape([batch * images, 1, time_width]);
        let f_4d = self.fusion.forward(f_v, f_g, phi); // [b·frames·views, tokens, D]

        let f_4d = f_4d.reshape([batch, frames, views * tokens, d]);
        let current = f_4d
            .clone()
            .narrow(1, frames - 1, 1)
            .reshape([batch, views * tokens, d]);
        if frames == 1 {
            return current;
        }
        let pool = config.shape.history_pool;
        let history = history_pool(
            f_4d.narrow(1, 0, frames - 1)
                .reshape([batch * (frames - 1) * views, tokens, d]),
            config.grid(),
            pool,
        )
        .reshape([batch, (frames - 1) * views * tokens / (pool * pool), d]);
        Tensor::cat(vec![history, current], 1)
    }

    /// One VLM forward over `[f_4D][instruction][prompts][captions]` under SPEC §3.5's mask.
    pub fn plan(&self, obs: &Observations, text: TextInputs) -> Plan {
        let layout = self.config.layout();
        let device = text.instruction_ids.device();
        let [batch, prompts, caption] = text.caption_ids.dims();
        let mut parts = vec![
            self.encode_observation(obs),
            self.llm.embed(text.instruction_ids).cast(self.compute),
        ];
        if let Some(blocks) = &self.prompts {
            parts.push(blocks.blocks(batch).cast(self.compute));
            parts.push(
                self.llm
                    .embed(text.caption_ids.reshape([batch, prompts * caption]))
                    .cast(self.compute),
            );
        }
        let x = Tensor::cat(parts, 1);
        let validity = Validity {
            prefix_valid: &text.prefix_valid,
            caption_valid: &text.caption_valid,
        };
        let attention = layout.attention(self.config.prompt_mask, &validity, batch, &device);
        let mut out = joint_forward(
            vec![ExpertTokens {
                decoder: &self.llm,
                x,
                positions: attention.positions.clone(),
                cond: None,
            }],
            attention.visible.clone(),
            None,
        );
        Plan {
            hidden: out.hidden.remove(0),
            cache: out.cache,
            attention,
            prefix_valid: text.prefix_valid,
        }
    }

    /// Caption logits and head outputs read off a plan (SPEC §3.6): caption k token 1 is
    /// predicted from s_k,M, token i + 1 from caption token i. Without decomposition there is
    /// nothing to read: every readout has zero prompts.
    pub fn readout(&self, plan: &Plan) -> PlanReadout {
        let layout = self.config.layout();
        let device = plan.hidden.device();
        let batch = plan.hidden.dims()[0];
        let (k, c) = (layout.prompts, layout.caption);
        let vocab = self.llm.config.vocab_size.unwrap_or(0);
        let Some(heads) = &self.heads else {
            return PlanReadout {
                caption_logits: Tensor::zeros([batch, 0, c, vocab], &device),
                spatial: Tensor::zeros([batch, 0, 6], &device),
                temporal: Tensor::zeros([batch, 0], &device),
            };
        };
        let predictors: Vec<i64> = (0..k)
            .flat_map(|p| {
                let first = layout.semantic_index(p, layout.semantic - 1);
                std::iter::once(first).chain((0..c - 1).map(move |i| layout.caption_index(p, i)))
            })
            .map(|i| i as i64)
            .collect();
        let pick = |indices: Vec<i64>| {
            let n = indices.len();
            let indices = Tensor::<1, Int>::from_data(TensorData::new(indices, [n]), &device);
            plan.hidden.clone().select(1, indices)
        };
        let caption_hidden = pick(predictors);
        let caption_logits = self
            .llm
            .logits(caption_hidden)
            .cast(FloatDType::F32)
            .reshape([batch, k, c, vocab]);
        let spatial = heads
            .spatial
            .forward(pick(
                (0..k).map(|p| layout.spatial_index(p) as i64).collect(),
            ))
            .cast(FloatDType::F32);
        let temporal = heads
            .temporal
            .forward(pick(
                (0..k).map(|p| layout.temporal_index(p) as i64).collect(),
            ))
            .cast(FloatDType::F32)
            .reshape([batch, k]);
        PlanReadout {
            caption_logits,
            spatial,
            temporal,
        }
    }

    /// The expert's velocity for noisy actions at flow times τ (SPEC §3.7–3.8), fused over the
    /// configured generators; the plan's keys/values are reused, never recomputed.
    ///
    /// The expert was trained (π0.5) in openpi's convention, so it receives t = 1 − τ and its
    /// output is −u; negating it gives the paper's velocity u = A* − ω.
    ///
    /// noisy: [batch, horizon, action_dim]; tau: one flow time per sample → [batch, horizon, action_dim]
    pub fn velocity(&self, plan: &Plan, noisy: Tensor<3>, tau: &[f32]) -> Tensor<3> {
        let [batch, horizon, _] = noisy.dims();
        self.padded_velocity(plan, noisy, tau, &vec![true; batch * horizon])
    }

    /// [`Self::velocity`] for a training chunk whose steps past the sub-task end are padding:
    /// no pass attends them, so the valid steps' velocities do not depend on their content.
    ///
    /// step_valid: [batch · horizon], row-major, as the flow loss masks the steps.
    pub fn padded_velocity(
        &self,
        plan: &Plan,
        noisy: Tensor<3>,
        tau: &[f32],
        step_valid: &[bool],
    ) -> Tensor<3> {
        let layout = self.config.layout();
        let device = noisy.device();
        let [batch, horizon, _] = noisy.dims();
        assert_eq!(
            step_valid.len(),
            batch * horizon,
            "one flag per action step"
        );
        let len = layout.len();
        // Actions sit right after x_1/τ_1, the prompt they execute, or after the last valid
        // prefix token without prompts (padding holds its predecessor's position).
        let last = if layout.prompts == 0 {
            layout.prefix_len() - 1
        } else {
            layout.spatial_index(0)
        };
        let start: Vec<i64> = (0..batch)
            .flat_map(|b| {
                let after = plan.attention.host_positions[b * len + last] + 1;
                (0..horizon as i64).map(move |h| after + h)
            })
            .collect();
        let positions =
            Tensor::<2, Int>::from_data(TensorData::new(start, [batch, horizon]), &device);
        let openpi_time: Vec<f32> = tau.iter().map(|t| 1.0 - t).collect();
        // Both passes read them: cut once for layer checkpointing.
        let cond = self
            .action_io
            .time_conditioning(&openpi_time, &device)
            .cast(self.compute);
        let cond = recompute::cut(Value::Rank2(cond)).rank2();
        let suffix = linear(&self.action_io.action_in_proj, noisy.cast(self.compute));
        let suffix = recompute::cut(Value::Rank3(suffix)).rank3();

        let velocities: Vec<Tensor<3>> = self
            .config
            .generators
            .passes()
            .iter()
            .map(|generator| {
                let visible =
                    generator.visibility(&layout, &plan.prefix_valid, step_valid, batch, &device);
                let mut out = joint_forward(
                    vec![ExpertTokens {
                        decoder: &self.expert,
                        x: suffix.clone(),
                        positions: positions.clone(),
                        cond: Some(cond.clone()),
                    }],
                    visible,
                    Some(&plan.cache),
                );
                linear(&self.action_io.action_out_proj, out.hidden.remove(0))
                    .cast(FloatDType::F32)
                    .neg()
            })
            .collect();
        match <[Tensor<3>; 2]>::try_from(velocities) {
            Ok([v_s, v_t]) => fuse(v_s, v_t, Tensor::from_floats(tau, &device)),
            Err(mut single) => single.remove(0),
        }
    }
}
