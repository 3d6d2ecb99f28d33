//! The sample shape: the SPEC §1 symbols that fix what one training sample holds, which the
//! data (window, prompts, action chunk, images) and the model (its token layout) must agree on.
//! A training config sets them once, in `[model]`: a named preset, with W, V, K and H
//! overridable. The model's presets (`StPiConfig::paper`, `StPiConfig::tiny`) are built from
//! [`Preset::shape`], and `stpi-data` reads `[model]` through [`ModelShape`], so neither side
//! keeps its own copy.

use serde::{Deserialize, Serialize};

/// A model size by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// SigLIP So400m, DINOv2-L, Gemma-2B, Gemma-300M.
    Paper,
    /// Every part present at CPU size, for tests and smoke runs.
    Tiny,
}

/// What one sample holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// W: frames in the observation window.
    pub frames: usize,
    /// V: camera views per frame.
    pub views: usize,
    /// K: sub-task prompts planned at once.
    pub prompts: usize,
    /// H: action steps per chunk.
    pub horizon: usize,
    /// Padded action width (π0.5: 32).
    pub action_dim: usize,
    /// Side of the square images the encoders read, in pixels.
    pub image_size: usize,
}

impl Preset {
    pub fn shape(self) -> Shape {
        match self {
            Preset::Paper => Shape {
                frames: 4,
                views: 2,
                prompts: 3,
                horizon: 16,
                action_dim: 32,
                image_size: 224,
            },
            Preset::Tiny => Shape {
                frames: 2,
                views: 1,
                prompts: 2,
                horizon: 4,
                action_dim: 8,
                image_size: 56,
            },
        }
    }
}

/// The `[model]` keys that do not change a sample's shape: the paper's ablation switches, M,
/// the semantic queries per prompt, and the instruction's token budget. The trainer reads and
/// checks them; [`ModelShape`] is read with them taken out, so that any other key is still an
/// error.
pub const MODEL_SWITCHES: [&str; 6] = [
    "prompt_mask",
    "observation",
    "generators",
    "semantic",
    "max_text_tokens",
    "decomposition",
];

/// Whether the robot's proprioceptive state enters the model, and how (SPEC §3.5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StateInput {
    /// The state is not read by the model.
    #[default]
    None,
    /// π0.5's discrete state input: the normalised state, 256 bins per dimension, written as
    /// text after the instruction (`"Task: …, State: 128 97 …;\nAction: "`).
    Tokens,
}

/// A training config's `[model]` table, as far as the sample shape goes.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelShape {
    pub preset: Preset,
    pub frames: Option<usize>,
    pub views: Option<usize>,
    pub prompts: Option<usize>,
    pub horizon: Option<usize>,
    /// Read here rather than by the trainer alone because it decides what a sample's text is,
    /// which `stpi-data sample` shows.
    #[serde(default)]
    pub state: StateInput,
}

impl ModelShape {
    /// The preset's shape with the table's overrides applied.
    pub fn shape(&self) -> Shape {
        let mut shape = self.preset.shape();
        for (slot, value) in [
            (&mut shape.frames, self.frames),
            (&mut shape.views, self.views),
            (&mut shape.prompts, self.prompts),
            (&mut shape.horizon, self.horizon),
        ] {
            if let Some(value) = value {
                *slot = value;
            }
        }
        shape
    }
}
