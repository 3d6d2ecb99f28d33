//! A finished (or paused) run's checkpoint opened as a model: for `--init-from`, inference and
//! evaluation. The checkpoint is verified against its checksums first, and its own
//! `config.toml` says how to build the model it holds, so no other config is needed. Where the
//! checkpoint holds a moving average of the weights (`ema.safetensors`), it is what a trained
//! model is unless the caller asks for the raw weights, as openpi evaluates its EMA parameters.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use stpi_data::normalize::NormStats;
use stpi_model::import::{Checkpoint, Layout, import_into};
use stpi_model::lora::{apply_lora, merge_lora};
use stpi_model::stpi::{StPi, StPiConfig};

use crate::checkpoint::{self, TrainerState};
use crate::config::{TrainConfig, model_config};
use crate::error::TrainError;

pub struct Trained {
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// The resolved config the run trained with.
    pub config: TrainConfig,
    pub model_config: StPiConfig,
    /// LoRA adapters, if the run had any, are merged into the VLM's weights.
    pub model: StPi,
    pub norm_stats: NormStats,
    pub state: TrainerState,
    /// Whether `model` holds the moving average of the weights rather than the raw weights.
    pub ema: bool,
}

impl Trained {
    /// `path` is a checkpoint folder or a run folder (its `latest` checkpoint). `ema`: the
    /// moving average of the weights where the checkpoint has one, else the raw weights.
    pub fn load(path: &Path, device: &Device, ema: bool) -> Result<Self, TrainError> {
        let dir = resolve(path)?;
        let state = checkpoint::read_state(&dir)?;
        let config = read_config(&dir)?;
        let model_config = model_config(&config.model);
        model_config.validate()?;
        let norm_path = dir.join(checkpoint::NORM_STATS);
        let norm_stats: NormStats =
            serde_json::from_str(&checkpoint::read_text(&dir, checkpoint::NORM_STATS)?).map_err(
                |e| TrainError::Io {
                    path: norm_path.clone(),
                    message: format!("not a norm_stats.json ({e})"),
                },
            )?;
        if let Some(actions) = norm_stats.norm_stats.get("actions") {
            let dims = [
                actions.mean.len(),
                actions.std.len(),
                actions.q01.len(),
                actions.q99.len(),
            ];
            if dims
                .iter()
                .any(|&d| d != dims[0] || d > model_config.action_dim)
            {
                return Err(TrainError::Io {
                    path: norm_path,
                    message: format!(
                        "action statistics have {dims:?} values for mean/std/q01/q99; expected \
                         one length, at most the model's action width {}",
                        model_config.action_dim
                    ),
                });
            }
        }
        device.seed(config.seed);
        let mut model = model_config.init(device);
        if let Some(lora) = &config.lora {
            model = apply_lora(model, lora)?;
        }
        let model = load_native(model, &dir.join(checkpoint::MODEL))?;
        let ema = ema && checkpoint::has_ema(&dir);
        let model = if ema {
            crate::ema::overlay(model, &dir.join(checkpoint::EMA))?
        } else {
            model
        };
        let model = if config.lora.is_some() {
            merge_lora(model)
        } else {
            model
        };
        Ok(Trained {
            dir,
            config,
            model_config,
            model,
            norm_stats,
            state,
            ema,
        })
    }
}

/// A checkpoint folder as given, or the `latest` of a run folder.
pub fn resolve(path: &Path) -> Result<PathBuf, TrainError> {
    if path.join(checkpoint::SUMS).exists() {
        Ok(path.to_path_buf())
    } else {
        Ok(checkpoint::latest(path)?)
    }
}

/// A checkpoint's `config.toml`.
pub fn read_config(dir: &Path) -> Result<TrainConfig, TrainError> {
    let text = checkpoint::read_text(dir, checkpoint::CONFIG)?;
    toml::from_str(&text).map_err(|e| TrainError::Io {
        path: dir.join(checkpoint::CONFIG),
        message: e.message().to_string(),
    })
}

/// Fills every parameter of `model` from one of our own `model.safetensors`; a missing or
/// unexpected key is an error.
pub fn load_native(model: StPi, path: &Path) -> Result<StPi, TrainError> {
    let checkpoint = Checkpoint::open(path)?;
    let (model, report) = import_into(model, &checkpoint, Layout::Native, "")?;
    report.strict()?;
    Ok(model)
}
