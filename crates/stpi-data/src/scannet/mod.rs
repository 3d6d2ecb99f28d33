//! ScanNet v2 scenes with ScanRefer / Scan2Cap descriptions (stage 1 of SPEC §6).
//!
//! A scene is read from the files ScanRefer downloads (`_vh_clean_2.ply`, `.aggregation.json`,
//! `_vh_clean_2.0.010000.segs.json`, `<scene>.txt`) plus the SensReader export
//! (`color/<i>.jpg`, `depth/<i>.png`, `pose/<i>.txt`, `intrinsic/`):
//! - [`files`]: those files as they lie on disk;
//! - [`boxes`]: objects (their vertices, class and aligned-frame box) found exactly as
//!   ScanRefer's `load_scannet_data.py`/`batch_load_scannet_data.py` do;
//! - [`scene`]: a scene as the reader yields it, with the camera-frame box of an object that a
//!   sample's target is (SPEC §5.1).
//!
//! Which (description, frame) pairs make samples, and the samples themselves, are
//! [`crate::sample::scene`]'s.

pub mod boxes;
pub mod files;
pub mod scene;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::Result;

pub use boxes::ObjectBox;
pub use files::{Description, LabelMap, read_axis_alignment, read_descriptions, read_label_map};
pub use scene::{CameraFrame, SENS_DEPTH_SHIFT, ScanNetScene};

/// Where the parts of a ScanNet + ScanRefer dataset are, relative to its root.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanNetConfig {
    /// Holds `<scene_id>/` folders as ScanNet releases them.
    pub scans: PathBuf,
    /// Holds `<scene_id>/{color,depth,pose,intrinsic}` written by SensReader.
    pub frames: PathBuf,
    /// A ScanRefer (or Scan2Cap, same format) JSON array.
    pub descriptions: PathBuf,
    /// `scannetv2-labels.combined.tsv`: raw_category → nyu40id.
    pub label_map: PathBuf,
    /// The exports carry no timestamps; ScanNet streams at 30 Hz and frame numbers are kept
    /// when SensReader skips frames, so t = number / fps.
    pub fps: f64,
    /// Only frames whose camera sees the box centre (in front, inside the colour image) are
    /// samples.
    pub require_visible: bool,
}

impl Default for ScanNetConfig {
    fn default() -> Self {
        ScanNetConfig {
            scans: "scans".into(),
            frames: "frames".into(),
            descriptions: "ScanRefer_filtered.json".into(),
            label_map: "scannetv2-labels.combined.tsv".into(),
            fps: 30.0,
            require_visible: true,
        }
    }
}

/// A ScanNet + ScanRefer dataset: its descriptions and the scenes they name.
#[derive(Debug, Clone)]
pub struct ScanNetDataset {
    pub root: PathBuf,
    pub config: ScanNetConfig,
    pub descriptions: Vec<Description>,
    pub scenes: BTreeMap<String, ScanNetScene>,
}

impl ScanNetDataset {
    pub fn open(root: &Path, config: ScanNetConfig) -> Result<Self> {
        let descriptions = read_descriptions(&root.join(&config.descriptions))?;
        let label_map = read_label_map(&root.join(&config.label_map))?;
        let mut scenes = BTreeMap::new();
        for d in &descriptions {
            if !scenes.contains_key(&d.scene_id) {
                let scene = ScanNetScene::read(root, &config, &d.scene_id, &label_map)?;
                scenes.insert(d.scene_id.clone(), scene);
            }
        }
        Ok(ScanNetDataset {
            root: root.to_path_buf(),
            config,
            descriptions,
            scenes,
        })
    }
}
