//! The `[data]` section of a config, which `stpi-train` and `stpi-data` read alike: the token
//! slots' tokenizer, the loader's settings, action normalisation and the sources mixed by
//! weight. A sample's shape (W, V, K, H, action width, image side) is not here: it is the
//! model's (`[model]`, read through [`stpi_config::ModelShape`]), so data and model cannot
//! disagree. A plain data config is a training config cut down to `seed`, `[model]` and
//! `[data]` ([`DataFile`]); paths are relative to the file that sets them, and files layer with
//! `include` as in any config ([`stpi_config::Layers`]).
//!
//! ```toml
//! [model]
//! preset = "paper"               # the sample shape; `frames`, `views`, `prompts`, `horizon` override it
//!
//! [data]
//! tokenizer = "../weights/paligemma-3b-pt-224/tokenizer.json"
//! batch_size = 32
//!
//! [[data.sources]]
//! kind = "lerobot"               # or "rlds", "scannet"
//! path = "../datasets/lerobot_v30_star"
//! weight = 1.0
//! subtasks = "sidecar"           # or "episode": see `subtasks` for the rule
//! [data.sources.features]        # lerobot: which features are pose, gripper, views
//! ee_pose = "observation.ee_pose"
//! gripper = "observation.state[gripper]"   # an element of a vector feature, by name or index
//! views = ["observation.images.exterior", "observation.images.wrist"]
//! ```

mod file;
mod source;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
pub use stpi_config::StateInput;
use stpi_config::{Invalid, Shape};

use crate::state::StateKind;

pub use file::DataFile;
pub use source::SourceConfig;
pub(crate) use source::lerobot_with_state;

use crate::loader::{LoaderConfig, Mixture};
use crate::sample::SampleConfig;

/// Where samples come from and how they are loaded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// PaliGemma's `tokenizer.json` (or one with the same special tokens); training needs it,
    /// looking at data does not.
    #[serde(default)]
    pub tokenizer: Option<PathBuf>,
    /// Samples per micro-batch; the optimizer sees `batch_size × optim.accumulation`.
    pub batch_size: usize,
    /// Frames between consecutive window frames.
    #[serde(default = "one")]
    pub stride: usize,
    /// Worker threads decoding batches.
    #[serde(default = "two")]
    pub workers: usize,
    /// Batches built ahead of the one being consumed.
    #[serde(default = "four")]
    pub prefetch: usize,
    #[serde(default)]
    pub normalization: Normalization,
    /// `norm_stats.json` from `stpi-data stats`; computed from the episode sources at start
    /// when absent.
    #[serde(default)]
    pub norm_stats: Option<PathBuf>,
    /// Required to sample; a file that others include may leave them to those files.
    #[serde(default)]
    pub sources: Vec<SourceConfig>,
}

fn one() -> usize {
    1
}
fn two() -> usize {
    2
}
fn four() -> usize {
    4
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Normalization {
    /// π0.5: q01/q99 → [−1, 1].
    #[default]
    Quantile,
    Zscore,
}

/// The path-valued fields of `[data]`, for [`stpi_config::Layers::load`].
pub const PATH_FIELDS: [&[&str]; 4] = [
    &["data", "tokenizer"],
    &["data", "norm_stats"],
    &["data", "sources", "*", "path"],
    &["data", "sources", "*", "sidecar"],
];

impl DataConfig {
    /// Range checks that serde cannot express, and at least one source; fields are named from
    /// the config's root.
    pub fn validate(&self) -> Result<(), Invalid> {
        self.validate_settings()?;
        if self.sources.is_empty() {
            return Err(Invalid::new(
                "data.sources",
                "at least one [[data.sources]] table",
            ));
        }
        self.validate_weights()
    }

    /// The loader's counts are at least 1.
    pub fn validate_settings(&self) -> Result<(), Invalid> {
        for (field, value) in [
            ("data.batch_size", self.batch_size),
            ("data.stride", self.stride),
            ("data.workers", self.workers),
            ("data.prefetch", self.prefetch),
        ] {
            if value == 0 {
                return Err(Invalid::new(field, "at least 1"));
            }
        }
        Ok(())
    }

    /// Every weight is finite and at least 0, and one is above 0.
    pub fn validate_weights(&self) -> Result<(), Invalid> {
        for (i, source) in self.sources.iter().enumerate() {
            if !(source.weight().is_finite() && source.weight() >= 0.0) {
                return Err(Invalid::new(
                    format!("data.sources[{i}].weight"),
                    format!("a finite weight >= 0, found {}", source.weight()),
                ));
            }
        }
        if self.sources.iter().all(|s| s.weight() == 0.0) {
            return Err(Invalid::new(
                "data.sources[0].weight",
                "at least one source weighted above 0 (every weight is 0, so nothing would be \
                 sampled)",
            ));
        }
        Ok(())
    }

    /// Under `state = "tokens"` every robot source names its state (ScanNet has none and its
    /// samples keep the plain instruction); whatever the model reads, the sources that name one
    /// agree on its kind, since `norm_stats.json` holds a single `state` entry.
    pub fn validate_state(&self, input: StateInput) -> Result<(), Invalid> {
        let mut first: Option<(usize, StateKind)> = None;
        for (i, source) in self.sources.iter().enumerate() {
            match (source.state(), source.subtasks()) {
                (Some(state), _) => match first {
                    Some((j, kind)) if kind != state.kind => {
                        return Err(Invalid::new(
                            format!("data.sources[{i}].state.kind"),
                            format!(
                                "\"{}\" as data.sources[{j}].state.kind (one state layout \
                                 per run), found \"{}\"",
                                kind.name(),
                                state.kind.name()
                            ),
                        ));
                    }
                    Some(_) => {}
                    None => first = Some((i, state.kind)),
                },
                (None, Some(_)) if input == StateInput::Tokens => {
                    return Err(Invalid::new(
                        format!("data.sources[{i}].state"),
                        "a state table, e.g. `state = { kind = \"joints\" }`, since \
                         [model] state = \"tokens\"",
                    ));
                }
                (None, _) => {}
            }
        }
        Ok(())
    }

    /// Every input path the section names (tokenizer, statistics, datasets), with its field.
    pub fn inputs(&self) -> Vec<(String, PathBuf)> {
        let mut inputs: Vec<(String, PathBuf)> = self
            .tokenizer
            .iter()
            .map(|p| ("data.tokenizer".into(), p.clone()))
            .collect();
        inputs.extend(
            self.norm_stats
                .iter()
                .map(|p| ("data.norm_stats".into(), p.clone())),
        );
        for (i, source) in self.sources.iter().enumerate() {
            inputs.push((
                format!("data.sources[{i}].path"),
                source.path().to_path_buf(),
            ));
        }
        inputs
    }

    /// How samples are cut for a model of `shape`.
    pub fn sample_config(&self, shape: &Shape) -> SampleConfig {
        SampleConfig {
            window: shape.frames,
            stride: self.stride,
            prompts: shape.prompts,
            horizon: shape.horizon,
            action_dim: shape.action_dim,
        }
    }

    /// How the loader batches and preprocesses samples for a model of `shape`.
    pub fn loader_config(&self, seed: u64, shape: &Shape) -> LoaderConfig {
        LoaderConfig {
            seed,
            batch_size: self.batch_size,
            workers: self.workers,
            prefetch: self.prefetch,
            views: shape.views,
            image_size: shape.image_size as u32,
        }
    }

    /// Opens every source.
    pub fn open_sources(&self) -> crate::Result<Mixture> {
        let sources = self
            .sources
            .iter()
            .map(|s| Ok((s.open()?, s.weight())))
            .collect::<crate::Result<_>>()?;
        Ok(Mixture { sources })
    }
}
