//! The crate's one error type. Each variant carries what a reader needs to act: the file, the
//! field or option, the value found and what was expected. None names a command-line flag: the
//! library is called with options, and only a binary knows which of its flags set them, so the
//! binary adds that hint when it prints the error (stpi-cli's `exit`).

use std::fmt;
use std::path::PathBuf;

use stpi_losses::LossError;

use crate::checkpoint::CheckpointError;
use crate::config::ConfigError;
use crate::optimizer::OptimizerStateError;
use crate::stage::StageNumber;
use crate::step::StepError;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Data(#[from] stpi_data::DataError),
    #[error(transparent)]
    Model(#[from] stpi_model::ModelError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    OptimizerState(#[from] OptimizerStateError),
    #[error(transparent)]
    Loss(#[from] LossError),
    #[error(transparent)]
    LossPlot(#[from] crate::loss_plot::LossPlotError),
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },

    // A run's start.
    /// `resume` and `init_from` both given: continuing a run and starting it from another.
    #[error("a resumed run continues from its own checkpoint and cannot also start from another")]
    ResumeAndInitFrom,
    /// `restart` and `resume` both given.
    #[error("a run cannot both start over and continue")]
    RestartAndResume,
    /// A new run was pointed at a folder holding one; `held` says what shows it.
    #[error("{} already holds a run ({held})", run_dir.display())]
    RunFolderTaken { run_dir: PathBuf, held: String },
    /// A resume from a checkpoint of another stage.
    #[error(
        "{} is a stage {saved} checkpoint and this config is for stage {config}",
        checkpoint.display()
    )]
    ResumeStage {
        checkpoint: PathBuf,
        saved: StageNumber,
        config: StageNumber,
    },
    /// A resume whose config changes the model's shapes (`path: old → new` each).
    #[error(
        "refusing to resume {}: the config changes the model's shape ({})",
        checkpoint.display(),
        differences.join(", ")
    )]
    ResumeShape {
        checkpoint: PathBuf,
        differences: Vec<String>,
    },
    /// Initial weights from a checkpoint of a differently shaped model.
    #[error(
        "{}: its model differs from this config's ({})",
        checkpoint.display(),
        differences.join(", ")
    )]
    InitShape {
        checkpoint: PathBuf,
        differences: Vec<String>,
    },

    // A run's steps.
    /// A step could not run: a batch the loader or the losses refuse.
    #[error(transparent)]
    Step(#[from] StepError),
    /// The update made a parameter non-finite; nothing after it is saved.
    #[error(
        "step {step}: the update left `{parameter}` non-finite; stopping without saving it \
         ({last_good}). Lower the learning rate (optim.lr, optim.group_lr) or the loss weights"
    )]
    Diverged {
        step: u64,
        parameter: String,
        last_good: LastGood,
    },
    /// A non-finite loss or gradient, with skipping off.
    #[error(
        "step {step}: non-finite {what}; stopping ({last_good}). Lower the learning rate or \
         check the data with `stpi-data check`"
    )]
    NonFinite {
        step: u64,
        what: String,
        last_good: LastGood,
    },
    /// A non-finite loss or gradient past the skip limits (`limit` names the one reached).
    #[error(
        "step {step}: non-finite {what}; {limit}, so the run has diverged rather than met a bad \
         batch; stopping ({last_good}). Lower the learning rate or check the data with \
         `stpi-data check`"
    )]
    SkipLimit {
        step: u64,
        what: String,
        limit: String,
        last_good: LastGood,
    },

    // A trained checkpoint put to use (`policy`).
    /// The run or checkpoint folder to open does not exist.
    #[error(
        "{}: no such folder (give a run folder or one of its checkpoints/step-NNNNNNNN folders)",
        path.display()
    )]
    NoCheckpoint { path: PathBuf },
    /// A file the checkpoint's config names (`field` in `config`) failed to open. Relative paths
    /// in that config are relative to the folder training ran in.
    #[error(
        "{source} ({field} in {}; relative paths in a checkpoint's config are relative to the \
         folder training ran in)",
        config.display()
    )]
    CheckpointInput {
        config: PathBuf,
        field: String,
        /// Boxed: a data error is large, and every `Result` of the trainer would carry its size.
        source: Box<stpi_data::DataError>,
    },
    /// The precision asks for a dtype the device cannot run ([`crate::precision::runs`]):
    /// `fields` of `config`'s `[precision]`, or without a config the dtype an option asked for.
    #[error(
        "{}{fields}: this device cannot store and compute in bf16 (Burn reports no bf16 support \
         on it; wgpu's WGSL shaders have no bf16 type)",
        config.as_ref().map(|c| format!("{}: [precision] ", c.display())).unwrap_or_default()
    )]
    UnsupportedPrecision {
        config: Option<PathBuf>,
        fields: String,
    },
    /// The checkpoint's config names no tokenizer, so captions cannot be decoded.
    #[error("{}: no data.tokenizer", config.display())]
    NoTokenizer { config: PathBuf },
    /// The tokenizer has ids the model has no embedding rows for.
    #[error(
        "{}: {} has {tokens} tokens but the checkpoint's model has a vocabulary of {vocab}",
        config.display(),
        tokenizer.display()
    )]
    Vocabulary {
        config: PathBuf,
        tokenizer: PathBuf,
        tokens: usize,
        vocab: usize,
    },
    /// A checkpoint trained without actions, asked for actions.
    #[error(
        "{}: no \"actions\" statistics, so predicted actions cannot be denormalised (was this \
         checkpoint trained on data without actions?)",
        norm_stats.display()
    )]
    NoActionStats { norm_stats: PathBuf },
    /// A data source index past the checkpoint config's sources.
    #[error(
        "{} has {} data source(s) (0..={}), so there is no data source {index}: {}",
        config.display(),
        sources.len(),
        sources.len().saturating_sub(1),
        list(sources)
    )]
    SourceIndex {
        index: usize,
        config: PathBuf,
        sources: Vec<PathBuf>,
    },
    /// A source without robot episodes where episodes are needed.
    #[error(
        "data source {index} ({}) is a ScanNet source, which has no robot episodes; pick one \
         of: {}",
        sources[*index].display(),
        list(sources)
    )]
    NoEpisodes { index: usize, sources: Vec<PathBuf> },
    /// An episode position past the source's episodes.
    #[error(
        "source {source_index} ({}) has {count} episode(s) (0..={}), so there is no episode \
         {episode}",
        source_path.display(),
        count.saturating_sub(1)
    )]
    EpisodeIndex {
        episode: usize,
        source_index: usize,
        source_path: PathBuf,
        count: usize,
    },
    /// An episode without end-effector poses, where a robot episode is needed.
    #[error(
        "episode {episode} of {} has no end-effector poses: inference needs a robot episode",
        source_path.display()
    )]
    NotRobotEpisode {
        episode: usize,
        source_path: PathBuf,
    },
    /// A start frame with no next frame to act towards.
    #[error(
        "episode {episode} has {frames} frames, so frame {start} has no next frame to act \
         towards (a start is one of 0..={})",
        frames.saturating_sub(2)
    )]
    StartFrame {
        start: usize,
        episode: usize,
        frames: usize,
    },
    /// An option that counts something (`steps`, `batch_size`) set to 0.
    #[error("{option} must be at least 1")]
    Zero { option: &'static str },
    /// A live window ([`crate::policy::act::LiveWindow`]) the model cannot observe.
    #[error("live window: expected {expected}, found {found}")]
    LiveWindow { expected: String, found: usize },
    /// Evaluation over sources that hold no sample.
    #[error("the sources hold no samples")]
    NoSamples,
}

/// The checkpoint a failed run can go back to, for its message (`None`: none was saved yet).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LastGood(pub Option<PathBuf>);

impl fmt::Display for LastGood {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.0 {
            Some(dir) => write!(f, "the last good checkpoint is {}", dir.display()),
            None => f.write_str("no checkpoint was saved yet"),
        }
    }
}

/// `0 = path, 1 = path, …`.
fn list(sources: &[PathBuf]) -> String {
    sources
        .iter()
        .enumerate()
        .map(|(i, s)| format!("{i} = {}", s.display()))
        .collect::<Vec<_>>()
        .join(", ")
}
