//! A config file as `stpi-data` reads it: a training config, or a plain data config, which is
//! a training config's `seed`, `[model]` and `[data]` alone.

use std::path::Path;

use serde::Deserialize;
use stpi_config::shape::MODEL_SWITCHES;
use stpi_config::{ConfigError, Invalid, Layers, ModelShape, Shape, StateInput};

use super::{DataConfig, PATH_FIELDS};
use crate::loader::LoaderConfig;
use crate::sample::SampleConfig;

/// The sections of a training config that only the trainer reads (and `stpi-train --dry-run`
/// checks). They are taken out before the rest is typed here, so that any other unknown key is
/// still an error.
const TRAINER_SECTIONS: [&str; 9] = [
    "stage",
    "run_dir",
    "lora",
    "phases",
    "optim",
    "schedule",
    "checkpoint",
    "init",
    "skip_nonfinite",
];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Sections {
    #[serde(default)]
    seed: u64,
    model: ModelShape,
    data: DataConfig,
}

/// A config file with its includes applied, its `[data]` checked.
#[derive(Clone, Debug)]
pub struct DataFile {
    /// Seeds the data order.
    pub seed: u64,
    /// What one sample holds, from `[model]`.
    pub shape: Shape,
    /// Whether the model reads the state (`[model] state`).
    pub state: StateInput,
    pub data: DataConfig,
    layers: Layers,
}

impl DataFile {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let layers = Layers::load(path, &PATH_FIELDS)?;
        let skip: Vec<String> = TRAINER_SECTIONS
            .iter()
            .map(|s| s.to_string())
            .chain(MODEL_SWITCHES.iter().map(|s| format!("model.{s}")))
            .collect();
        let skip: Vec<&str> = skip.iter().map(String::as_str).collect();
        let sections: Sections = layers.deserialize_except(&skip)?;
        let data = &sections.data;
        // A file meant to be included (`configs/smoke/common.toml`) may have no sources yet.
        let checked = match data.sources.is_empty() {
            true => data.validate_settings(),
            false => data
                .validate()
                .and_then(|()| data.validate_state(sections.model.state)),
        };
        checked.map_err(|e| layers.locate(e))?;
        Ok(DataFile {
            seed: sections.seed,
            shape: sections.model.shape(),
            state: sections.model.state,
            data: sections.data,
            layers,
        })
    }

    /// The named file.
    pub fn path(&self) -> &Path {
        self.layers.path()
    }

    pub fn sample_config(&self) -> SampleConfig {
        self.data.sample_config(&self.shape)
    }

    pub fn loader_config(&self) -> LoaderConfig {
        self.data.loader_config(self.seed, &self.shape)
    }

    /// The inputs the file names that do not exist, each as an error at the line that names
    /// it (a paper-scale config read where its datasets are not).
    pub fn missing_inputs(&self) -> Vec<ConfigError> {
        self.data
            .inputs()
            .into_iter()
            .filter(|(_, path)| !path.exists())
            .map(|(field, path)| {
                let message = format!("{} does not exist", path.display());
                self.layers.locate(Invalid::new(field, message))
            })
            .collect()
    }
}
