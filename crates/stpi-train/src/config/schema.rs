//! The config's sections as serde types. Serialising a [`TrainConfig`] gives the resolved
//! config saved in every checkpoint, so field order here is part of the checkpoint's bytes.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use stpi_config::{Preset, StateInput};
use stpi_data::config::DataConfig;
use stpi_losses::Reduction;
use stpi_model::dual_generator::Generators;
use stpi_model::fusion::Observation;
use stpi_model::lora::LoraConfig;
use stpi_model::prompts::PromptMask;
use stpi_model::recompute::Checkpointing;
use stpi_model::stpi::StPiConfig;

use crate::precision::PrecisionConfig;
use crate::stage::StageNumber;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// `1`, `2` or `3` (SPEC §6); stage 2 runs its phases 2a and 2b in order.
    pub stage: StageNumber,
    /// Seeds the model initialisation, the data order, the flow times and the noise.
    #[serde(default)]
    pub seed: u64,
    /// Where checkpoints and metrics go (relative to the working directory); `--run-dir`
    /// overrides it. Default: `runs/<config file stem>`.
    #[serde(default)]
    pub run_dir: Option<PathBuf>,
    pub model: ModelConfig,
    /// LoRA on the VLM's projections; required when a phase trains `llm_lora`.
    #[serde(default)]
    pub lora: Option<LoraConfig>,
    /// The data crate's section, as `stpi-data` reads it too.
    pub data: DataConfig,
    /// The stage's phases, run in order: one for stages 1 and 3, 2a then 2b for stage 2.
    pub phases: Vec<PhaseConfig>,
    pub optim: OptimConfig,
    #[serde(default)]
    pub schedule: ScheduleConfig,
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    #[serde(default)]
    pub init: InitConfig,
    #[serde(default)]
    pub skip_nonfinite: SkipConfig,
    /// `[precision]`: bf16 storage of frozen groups and bf16 compute; unset fields take the
    /// backend's default. Written into the resolved config only when set.
    #[serde(default, skip_serializing_if = "PrecisionConfig::is_unset")]
    pub precision: PrecisionConfig,
    /// Left out of the resolved config while it is the default, so that a run without a
    /// `[memory]` table saves the checkpoint bytes it saved before the table existed.
    #[serde(default, skip_serializing_if = "MemoryConfig::is_default")]
    pub memory: MemoryConfig,
    /// `[ema]`: a moving average of the trained weights, saved as `ema.safetensors` and used
    /// at inference. Absent: none, and the checkpoint bytes of a run without the table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<EmaConfig>,
}

/// The exponential moving average of the weights (openpi's `ema_decay`): after every applied
/// optimizer step, `ema ← decay · ema + (1 − decay) · weights`. One decay for the whole stage,
/// so that 2a and 2b average into one copy (README "Config reference").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmaConfig {
    /// In (0, 1): the weight of the average so far; openpi's π0.5 uses 0.99 (0.999 on LIBERO).
    pub decay: f64,
}

/// What a step keeps for backward (docs/performance.md has each mode's memory and time).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MemoryConfig {
    /// `none`, `ops` (Burn's own gradient checkpointing) or `layers` (every transformer layer
    /// recomputed in backward from its input). Gradients are the same in every mode.
    pub checkpointing: Checkpointing,
}

impl MemoryConfig {
    fn is_default(&self) -> bool {
        *self == MemoryConfig::default()
    }
}

/// The model: a named preset, with the paper's ablation switches on top.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// `paper` (SigLIP So400m, DINOv2-L, Gemma-2B, Gemma-300M) or `tiny` (CPU smoke runs).
    pub preset: Preset,
    pub prompt_mask: Option<PromptMask>,
    pub observation: Option<Observation>,
    pub generators: Option<Generators>,
    /// `false`: the framework ablation's "no decomposition" (no action prompts; stage 3 only).
    pub decomposition: Option<bool>,
    /// K, prompts planned at once.
    pub prompts: Option<usize>,
    /// W, frames in the observation window.
    pub frames: Option<usize>,
    /// V, camera views per frame.
    pub views: Option<usize>,
    /// M, semantic queries per prompt.
    pub semantic: Option<usize>,
    /// H, action steps per chunk.
    pub horizon: Option<usize>,
    /// `none` (default) or `tokens`: π0.5's discrete state input in the instruction text.
    pub state: Option<StateInput>,
    /// Instruction token slots, BOS and state included. Default: the preset's (paper 48, tiny
    /// 6), or with `state = "tokens"` π0.5's 200 (tiny 64).
    pub max_text_tokens: Option<usize>,
}

impl ModelConfig {
    pub fn state(&self) -> StateInput {
        self.state.unwrap_or_default()
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseConfig {
    /// The recipe row of SPEC §6 this phase follows: `1`, `2a`, `2b` or `3`.
    pub recipe: String,
    /// Optimizer steps in this phase.
    pub steps: u64,
    /// Parameter groups to train instead of the recipe's (names as in `--dry-run`).
    #[serde(default)]
    pub trainable: Option<Vec<String>>,
    /// Loss weights over the recipe's (SPEC §6 λ).
    #[serde(default)]
    pub loss: LossOverride,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossOverride {
    pub lm: Option<f32>,
    pub spatial: Option<f32>,
    pub temporal: Option<f32>,
    pub vlm: Option<f32>,
    pub flow: Option<f32>,
    /// `"mean"` (the default: per-element means, as openpi) or `"sum"` (the paper's L1 and
    /// squared-L2 norms) for L_s and L_AE.
    pub reduction: Option<Reduction>,
}

/// AdamW with decoupled weight decay (PyTorch's `torch.optim.AdamW`), global-norm clipping.
///
/// Bounds ([`super::LoadedConfig::validate`]): `0 < lr ≤` [`super::MAX_LR`] (also per group),
/// betas in [0, 1), `eps > 0`, `0 ≤ weight_decay ≤` [`super::MAX_WEIGHT_DECAY`],
/// `clip_norm > 0`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Peak learning rate.
    pub lr: f64,
    #[serde(default = "beta1")]
    pub beta1: f64,
    #[serde(default = "beta2")]
    pub beta2: f64,
    #[serde(default = "eps")]
    pub eps: f64,
    #[serde(default = "weight_decay")]
    pub weight_decay: f64,
    /// Global gradient-norm bound over every trainable parameter; none turns clipping off.
    #[serde(default = "clip_norm")]
    pub clip_norm: Option<f64>,
    /// Micro-batches per optimizer step.
    #[serde(default = "accumulation")]
    pub accumulation: usize,
    /// Peak learning rate per parameter group, where it differs from `lr`.
    #[serde(default)]
    pub group_lr: BTreeMap<String, f64>,
}

fn beta1() -> f64 {
    0.9
}
fn beta2() -> f64 {
    0.95
}
fn eps() -> f64 {
    1e-8
}
fn weight_decay() -> f64 {
    1e-10
}
fn clip_norm() -> Option<f64> {
    Some(1.0)
}
fn accumulation() -> usize {
    1
}

/// Linear warmup, then cosine decay to `final_lr_ratio × lr` over the stage's steps.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    pub warmup_steps: u64,
    pub final_lr_ratio: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            warmup_steps: 0,
            final_lr_ratio: 0.1,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Save every this many steps (0: only at the end and on Ctrl-C).
    pub every: u64,
    /// Checkpoints kept, newest first…
    pub keep_last: usize,
    /// …plus every one whose step is a multiple of this (0: none).
    pub keep_every: u64,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig {
            every: 0,
            keep_last: 3,
            keep_every: 0,
        }
    }
}

/// How far `--skip-nonfinite` goes. One batch with a non-finite loss or gradient is a data
/// problem worth skipping; steps that keep failing mean the run has diverged, and skipping them
/// all would end a "successful" run that learned nothing. Past either limit the run stops
/// without saving.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SkipConfig {
    /// Non-finite steps in a row that may be skipped.
    pub max_consecutive: u64,
    /// Non-finite steps of the stage that may be skipped, counting those before a resume.
    /// Default: 1% of the stage's steps, at least 1.
    pub max_total: Option<u64>,
}

impl Default for SkipConfig {
    fn default() -> Self {
        SkipConfig {
            max_consecutive: 3,
            max_total: None,
        }
    }
}

impl SkipConfig {
    pub fn max_total_for(&self, stage_steps: u64) -> u64 {
        self.max_total.unwrap_or((stage_steps / 100).max(1))
    }
}

/// Weights the stage starts from, before `--init-from`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitConfig {
    /// Published checkpoints imported into the model (stage 1), in order.
    pub pretrained: Vec<Pretrained>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pretrained {
    /// `paligemma`, `pi05`, `dinov2` or `vggt` (see `stpi-convert --help`).
    pub layout: String,
    /// A `.safetensors` file, a sharded index or a folder holding one.
    pub path: PathBuf,
}

/// The model a `[model]` table describes: the preset with the ablation switches applied.
pub fn model_config(m: &ModelConfig) -> StPiConfig {
    let mut config = preset_config(m.preset);
    if let Some(mode) = m.prompt_mask {
        config.prompt_mask = mode;
    }
    if let Some(observation) = m.observation {
        config.observation = observation;
    }
    if let Some(generators) = m.generators {
        config.generators = generators;
    }
    if let Some(decomposition) = m.decomposition {
        config.decomposition = decomposition;
    }
    let shape = &mut config.shape;
    for (slot, value) in [
        (&mut shape.prompts, m.prompts),
        (&mut shape.frames, m.frames),
        (&mut shape.views, m.views),
        (&mut shape.semantic, m.semantic),
        (&mut shape.horizon, m.horizon),
    ] {
        if let Some(value) = value {
            *slot = value;
        }
    }
    shape.instruction_tokens = match (m.max_text_tokens, m.state(), m.preset) {
        (Some(tokens), _, _) => tokens,
        (None, StateInput::None, _) => shape.instruction_tokens,
        (None, StateInput::Tokens, Preset::Paper) => 200,
        (None, StateInput::Tokens, Preset::Tiny) => 64,
    };
    config
}

pub(super) fn preset_config(preset: Preset) -> StPiConfig {
    match preset {
        Preset::Paper => StPiConfig::paper(),
        Preset::Tiny => StPiConfig::tiny(),
    }
}
