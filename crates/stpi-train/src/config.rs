//! The training config file (TOML). Unknown keys are errors, and every error names the file,
//! the line and the field.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use stpi_model::dual_generator::Generators;
use stpi_model::fusion::Observation;
use stpi_model::prompts::PromptMask;
use stpi_model::stpi::StPiConfig;

use crate::stage::Stage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// `1`, `2a`, `2b` or `3` (SPEC §6).
    pub stage: String,
    pub model: ModelConfig,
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
    /// K, prompts planned at once.
    pub prompts: Option<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Paper,
    Tiny,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: {message}", path.display())]
    Read { path: PathBuf, message: String },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: field `{field}`: {message}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        message: String,
    },
}

impl TrainConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        toml::from_str(&text).map_err(|e| {
            let line = e
                .span()
                .map_or(0, |span| text[..span.start].matches('\n').count() + 1);
            ConfigError::Parse {
                path: path.to_path_buf(),
                line,
                message: e.message().to_string(),
            }
        })
    }

    /// The stage, checked against `--stage` when both are given.
    pub fn stage(&self, path: &Path, cli: Option<&str>) -> Result<Stage, ConfigError> {
        let field = |message: String| ConfigError::Field {
            path: path.to_path_buf(),
            field: "stage".into(),
            message,
        };
        let stage = Stage::parse(&self.stage).map_err(field)?;
        if let Some(cli) = cli {
            let asked = Stage::parse(cli).map_err(|e| field(format!("--stage: {e}")))?;
            if asked != stage {
                return Err(field(format!(
                    "the config is for stage {stage}, but --stage asks for {asked}"
                )));
            }
        }
        Ok(stage)
    }

    /// The resolved model sizes, validated.
    pub fn model(&self, path: &Path) -> Result<StPiConfig, ConfigError> {
        let m = &self.model;
        let mut config = match m.preset {
            Preset::Paper => StPiConfig::paper(),
            Preset::Tiny => StPiConfig::tiny(),
        };
        if let Some(mode) = m.prompt_mask {
            config.prompt_mask = mode;
        }
        if let Some(observation) = m.observation {
            config.observation = observation;
        }
        if let Some(generators) = m.generators {
            config.generators = generators;
        }
        if let Some(k) = m.prompts {
            config.shape.prompts = k;
        }
        config.validate().map_err(|e| ConfigError::Field {
            path: path.to_path_buf(),
            field: "model".into(),
            message: e.to_string(),
        })?;
        Ok(config)
    }
}
