//! The training config file (TOML), typed. Files layer as every config does
//! ([`stpi_config::Layers`]: `include`, merge, paths relative to the file that sets them) and
//! every error names the file, the line (when the key exists) and the field, e.g.
//! `configs/smoke/stage1.toml:14: field \`optim.lr\`: expected a float`; unknown keys are
//! errors.
//!
//! `schema` holds the sections as serde types: `[data]` is the data crate's
//! ([`stpi_data::config::DataConfig`], which `stpi-data` reads from the same file), `[model]`
//! sets the sample shape both sides use. `validation` holds the checks serde cannot express,
//! each with the reason for its bound.

mod schema;
mod validation;

use std::path::{Path, PathBuf};

pub use schema::{
    CheckpointConfig, EmaConfig, InitConfig, LossOverride, MemoryConfig, ModelConfig, OptimConfig,
    PhaseConfig, Pretrained, ScheduleConfig, SkipConfig, TrainConfig, model_config,
};
pub use stpi_config::{ConfigError, FieldPath, Key, Preset};
pub use stpi_data::config::Normalization;
pub use validation::{MAX_LR, MAX_WEIGHT_DECAY, Phase};

/// A loaded config with the files it came from, so later checks can point at a line.
#[derive(Clone, Debug)]
pub struct LoadedConfig {
    pub config: TrainConfig,
    layers: stpi_config::Layers,
}

/// Path-valued fields the trainer adds to the data's.
const PATH_FIELDS: [&[&str]; 1] = [&["init", "pretrained", "*", "path"]];

impl LoadedConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let path_fields: Vec<&[&str]> = stpi_data::config::PATH_FIELDS
            .into_iter()
            .chain(PATH_FIELDS)
            .collect();
        let layers = stpi_config::Layers::load(path, &path_fields)?;
        let config = layers.deserialize()?;
        Ok(LoadedConfig { config, layers })
    }

    pub fn path(&self) -> &Path {
        self.layers.path()
    }

    /// An error about `field`, pointing at the file and line that set it last (the named file
    /// first, then its includes), or at the named file when no file sets it.
    pub fn field_error(&self, field: &FieldPath, message: impl Into<String>) -> ConfigError {
        self.layers.field_error(field, message)
    }

    fn error(&self, field: &str, message: impl Into<String>) -> ConfigError {
        self.field_error(&FieldPath::parse(field), message)
    }

    /// The run folder: `--run-dir`, else the config's `run_dir`, else `runs/<file stem>`.
    pub fn run_dir(&self, cli: Option<&Path>) -> PathBuf {
        cli.map(Path::to_path_buf)
            .or_else(|| self.config.run_dir.clone())
            .unwrap_or_else(|| {
                let stem = self.path().file_stem().unwrap_or_default();
                Path::new("runs").join(stem)
            })
    }

    /// The resolved config as one self-contained TOML document (no `include`), as saved in
    /// every checkpoint.
    pub fn resolved_toml(&self) -> String {
        toml::to_string_pretty(&self.config).expect("a config read from TOML writes back")
    }
}
