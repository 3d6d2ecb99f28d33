//! One `[[data.sources]]` table: a dataset, its mixing weight and how to read it.
//!
//! A LeRobot role left out is guessed from `meta/info.json` (`lerobot::roles`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Location, Result};
use crate::lerobot::{LeRobotConfig, LeRobotDataset};
use crate::rlds::{RldsConfig, RldsDataset};
use crate::scannet::{ScanNetConfig, ScanNetDataset};
use crate::source::{EpisodeReader, EpisodeSource, SampleSource, ScanNetSource, SubtaskSource};
use crate::state::StateConfig;
use crate::subtasks::SubtaskMode;

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum SourceConfig {
    Lerobot {
        path: PathBuf,
        #[serde(default = "one")]
        weight: f64,
        /// Default: `<path>/meta/subtasks.jsonl`.
        #[serde(default)]
        sidecar: Option<PathBuf>,
        #[serde(default)]
        subtasks: SubtaskMode,
        #[serde(default)]
        features: LeRobotConfig,
        /// The proprioceptive state its episodes hand on; none when left out.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        state: Option<StateConfig>,
    },
    Rlds {
        path: PathBuf,
        #[serde(default = "one")]
        weight: f64,
        #[serde(default)]
        sidecar: Option<PathBuf>,
        #[serde(default)]
        subtasks: SubtaskMode,
        #[serde(default)]
        features: RldsConfig,
        /// The proprioceptive state its episodes hand on; none when left out.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        state: Option<StateConfig>,
    },
    Scannet {
        path: PathBuf,
        #[serde(default = "one")]
        weight: f64,
        #[serde(default)]
        layout: ScanNetConfig,
    },
}

impl SourceConfig {
    pub fn path(&self) -> &Path {
        match self {
            SourceConfig::Lerobot { path, .. }
            | SourceConfig::Rlds { path, .. }
            | SourceConfig::Scannet { path, .. } => path,
        }
    }

    pub fn weight(&self) -> f64 {
        match self {
            SourceConfig::Lerobot { weight, .. }
            | SourceConfig::Rlds { weight, .. }
            | SourceConfig::Scannet { weight, .. } => *weight,
        }
    }

    /// Where an episode source's sub-tasks come from; `None` for ScanNet.
    pub fn subtasks(&self) -> Option<SubtaskMode> {
        match self {
            SourceConfig::Lerobot { subtasks, .. } | SourceConfig::Rlds { subtasks, .. } => {
                Some(*subtasks)
            }
            SourceConfig::Scannet { .. } => None,
        }
    }

    /// The state an episode source reads; `None` for ScanNet, which has no robot.
    pub fn state(&self) -> Option<&StateConfig> {
        match self {
            SourceConfig::Lerobot { state, .. } | SourceConfig::Rlds { state, .. } => {
                state.as_ref()
            }
            SourceConfig::Scannet { .. } => None,
        }
    }

    /// The same source with its dataset and sidecar paths resolved against `base` (the config
    /// file's folder).
    pub fn resolved(&self, base: &Path) -> SourceConfig {
        let mut s = self.clone();
        match &mut s {
            SourceConfig::Lerobot { path, sidecar, .. }
            | SourceConfig::Rlds { path, sidecar, .. } => {
                *path = base.join(&*path);
                *sidecar = sidecar.as_deref().map(|p| base.join(p));
            }
            SourceConfig::Scannet { path, .. } => *path = base.join(&*path),
        }
        s
    }

    /// Opens an episode source (LeRobot, RLDS); `None` for ScanNet, which has no episodes.
    pub fn open_episodes(&self) -> Result<Option<EpisodeSource>> {
        match self.episode_reader()? {
            Some((reader, sidecar, mode)) => EpisodeSource::open(reader, sidecar, mode).map(Some),
            None => Ok(None),
        }
    }

    /// The source's episode tables without views, and where their sub-tasks come from:
    /// what the statistics read (`None` for ScanNet).
    pub fn open_tables(&self) -> Result<Option<(EpisodeReader, SubtaskSource)>> {
        let Some((reader, sidecar, mode)) = self.episode_reader()? else {
            return Ok(None);
        };
        let source = SubtaskSource::read(&reader, sidecar, mode)?;
        Ok(Some((reader.without_views(), source)))
    }

    /// The episode reader, sidecar path and sub-task mode of an episode source.
    fn episode_reader(&self) -> Result<Option<(EpisodeReader, Option<PathBuf>, SubtaskMode)>> {
        let (reader, sidecar, mode) = match self {
            SourceConfig::Lerobot {
                path,
                sidecar,
                subtasks,
                features,
                state,
                ..
            } => (
                EpisodeReader::LeRobot(lerobot_with_state(
                    LeRobotDataset::open(path, features.clone())?,
                    state.as_ref(),
                )?),
                sidecar,
                *subtasks,
            ),
            SourceConfig::Rlds {
                path,
                sidecar,
                subtasks,
                features,
                state,
                ..
            } => {
                let mut ds = RldsDataset::open(path, features.clone())?;
                ds.state = state.clone();
                let refs = ds.records().collect();
                (EpisodeReader::Rlds(ds, refs), sidecar, *subtasks)
            }
            SourceConfig::Scannet { .. } => return Ok(None),
        };
        Ok(Some((reader, sidecar.clone(), mode)))
    }

    pub fn open(&self) -> Result<Arc<dyn SampleSource>> {
        if let SourceConfig::Scannet { path, layout, .. } = self {
            let dataset = ScanNetDataset::open(path, layout.clone())?;
            return Ok(Arc::new(ScanNetSource::open(dataset)));
        }
        match self.open_episodes()? {
            Some(source) => Ok(Arc::new(source)),
            None => Err(DataError::invalid(
                Location::at(self.path()),
                "an episode dataset",
                "none",
            )),
        }
    }
}

/// The dataset with the state `state` asks for, if any.
pub(crate) fn lerobot_with_state(
    dataset: LeRobotDataset,
    state: Option<&StateConfig>,
) -> Result<LeRobotDataset> {
    match state {
        Some(state) => dataset.with_state(state),
        None => Ok(dataset),
    }
}
