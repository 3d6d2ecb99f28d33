//! LeRobot datasets, format v2.1 and v3.0, read as `meta/info.json` describes them: the loader
//! config names which features (or elements of vector features) are the end-effector pose, the
//! gripper and the camera views, and [`roles`] guesses those it leaves out from the features'
//! keys and `names`.
//!
//! - [`info`]: `meta/info.json` and its path templates; [`table`]: parquet files as rows;
//! - [`v21`] and [`v30`]: where each version keeps its episodes, tasks, data and videos;
//! - [`episode`]: one episode's rows read into an [`Episode`], the same for both versions.

pub mod episode;
pub mod info;
pub mod roles;
pub mod table;
pub mod v21;
pub mod v30;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::depth::{DepthEncoding, DepthQuantisation};
use crate::error::{DataError, Location, Result, parse_json, read_text};
use crate::state::{StateConfig, StateKind};
use info::{Info, Version};
use roles::{Gap, Slot};

/// Which features play which role. A role left out is guessed from `meta/info.json` (see
/// [`roles`]): LeRobot's DROID-port keys where the dataset has them, else features and elements
/// whose names say what they are. Roles that name features take [`roles`]' references, so a
/// value inside a vector feature is `"observation.state[7]"` or `"observation.state[gripper]"`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct LeRobotConfig {
    /// 6 floats: x, y, z, roll, pitch, yaw (extrinsic XYZ, radians) in the robot base frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ee_pose: Option<String>,
    /// 1 float in [0, 1]: the commanded gripper position, as SPEC §3.9's g is a command
    /// (DROID: `action.gripper_position`, 1 = closed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gripper: Option<String>,
    /// `image` or `video` features, in the order the sample's views use them; empty: DROID's
    /// two cameras where present, else every colour image/video feature in key order.
    pub views: Vec<String>,
    /// Depth recorded with a view: view feature → depth feature. A depth `image` feature holds
    /// 16-bit PNGs in `info.depth_unit` (default millimetres); a depth `video` feature is
    /// LeRobot's quantised 12-bit depth (`info.is_depth_map`, `video.depth_min`, …), decoded
    /// through ffmpeg.
    pub depth: BTreeMap<String, String>,
}

impl LeRobotConfig {
    /// The views and their depth features.
    pub fn visual_features(&self) -> impl Iterator<Item = &str> {
        self.views
            .iter()
            .chain(self.depth.values())
            .map(String::as_str)
    }

    /// The config with every role it leaves out filled by a guess from `info`, and the roles
    /// no guess could fill.
    pub fn filled(&self, info: &Info) -> (LeRobotConfig, Vec<Gap>) {
        let mut gaps = Vec::new();
        let mut keep = |guess: std::result::Result<String, Gap>| match guess {
            Ok(reference) => Some(reference),
            Err(gap) => {
                gaps.push(gap);
                None
            }
        };
        let ee_pose = self
            .ee_pose
            .clone()
            .or_else(|| keep(roles::guess_ee_pose(info)));
        let gripper = self
            .gripper
            .clone()
            .or_else(|| keep(roles::guess_gripper(info)));
        let views = match self.views.is_empty() {
            false => self.views.clone(),
            true => roles::guess_views(info).unwrap_or_else(|gap| {
                gaps.push(gap);
                Vec::new()
            }),
        };
        let config = LeRobotConfig {
            ee_pose,
            gripper,
            views,
            depth: self.depth.clone(),
        };
        (config, gaps)
    }
}

/// Where the pose and the gripper are in a data row. Both or neither: an episode without one
/// of them has no actions.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionSlots {
    pub ee_pose: Slot,
    pub gripper: Slot,
}

/// Where one episode's rows and videos are.
/// Where the state's values and its gripper are (`[data.sources.state]`).
#[derive(Debug, Clone, PartialEq)]
pub struct StateSlots {
    pub values: Slot,
    pub gripper: Slot,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    pub index: u64,
    pub tasks: Vec<String>,
    pub length: usize,
    /// v3.0 only: (chunk, file) of the data parquet.
    data_file: Option<(u64, u64)>,
    /// v3.0 only: the episode's rows in that file, from `dataset_from_index`/`_to_index`.
    rows: Option<std::ops::Range<u64>>,
    /// v3.0 only: per video key, (chunk, file, start time of the episode in that file).
    videos: BTreeMap<String, (u64, u64, f64)>,
}

#[derive(Debug, Clone)]
pub struct LeRobotDataset {
    pub root: PathBuf,
    pub info: Info,
    pub version: Version,
    /// The config as used: every role it left out filled by a guess where one was found.
    pub config: LeRobotConfig,
    /// `None` where the pose or the gripper is a gap (only after [`LeRobotDataset::open_mapping`]).
    pub actions: Option<ActionSlots>,
    /// `None` unless [`LeRobotDataset::with_state`] asked for a state.
    pub state: Option<StateSlots>,
    pub episodes: Vec<EpisodeMeta>,
    /// task_index → task text.
    pub tasks: BTreeMap<i64, String>,
}

const TIMESTAMP: &str = "timestamp";
const FRAME_INDEX: &str = "frame_index";
const EPISODE_INDEX: &str = "episode_index";
const TASK_INDEX: &str = "task_index";

/// Episodes in index order, and task_index → task text.
type Meta = (Vec<EpisodeMeta>, BTreeMap<i64, String>);

impl LeRobotDataset {
    /// Opens the dataset with every role resolved: a role the config leaves out and no guess
    /// fills is an error saying what to set.
    pub fn open(root: &Path, config: LeRobotConfig) -> Result<Self> {
        let (dataset, gaps) = Self::open_mapping(root, config)?;
        match gaps.into_iter().next() {
            Some(gap) => Err(gap.into_error(&dataset.info_path())),
            None => Ok(dataset),
        }
    }

    /// Opens the dataset with the roles that resolve and returns the gaps, so that `check`
    /// without a config can validate the format and say what to set. Episodes read from it
    /// have no actions while the pose or the gripper is a gap, and no views while the views are.
    /// A reference the config does give must resolve.
    pub fn open_mapping(root: &Path, config: LeRobotConfig) -> Result<(Self, Vec<Gap>)> {
        let info_path = root.join("meta/info.json");
        let (info, version) = Info::read(&info_path)?;
        let (config, gaps) = config.filled(&info);
        let actions = check_features(&info, &info_path, &config)?;
        let (episodes, tasks) = match version {
            Version::V21 => v21::read_meta(root)?,
            Version::V30 => v30::read_meta(root, &info, &config)?,
        };
        let dataset = LeRobotDataset {
            root: root.to_path_buf(),
            info,
            version,
            config,
            actions,
            state: None,
            episodes,
            tasks,
        };
        Ok((dataset, gaps))
    }

    /// The dataset with each episode's state read as `config` says, its references left out
    /// filled as [`StateConfig`] documents.
    pub fn with_state(mut self, config: &StateConfig) -> Result<Self> {
        let info_path = self.info_path();
        let has = |key: &str| {
            self.info
                .features
                .contains_key(key)
                .then(|| key.to_string())
        };
        let values = match (&config.values, config.kind) {
            (Some(values), _) => Some(values.clone()),
            (None, StateKind::Joints) => {
                Some(roles::guess_joints(&self.info).map_err(|gap| gap.into_error(&info_path))?)
            }
            (None, StateKind::EePose) => self.config.ee_pose.clone(),
        };
        let gripper = config
            .gripper
            .clone()
            .or_else(|| has(roles::DROID_STATE_GRIPPER))
            .or_else(|| self.config.gripper.clone());
        let resolve = |role: &str, reference: Option<String>, width: Option<usize>| {
            let reference = reference.ok_or_else(|| {
                DataError::invalid(
                    Location::at(&info_path).field(format!("[data.sources.state] {role}")),
                    "a feature reference (no guess fills it)",
                    "none",
                )
            })?;
            match width {
                Some(len) => roles::resolve(&self.info, &info_path, role, &reference, len),
                None => roles::resolve_any(&self.info, &info_path, role, &reference),
            }
        };
        let state = StateSlots {
            values: resolve("state.values", values, None)?,
            gripper: resolve("state.gripper", gripper, Some(1))?,
        };
        self.state = Some(state);
        Ok(self)
    }

    fn info_path(&self) -> PathBuf {
        self.root.join("meta/info.json")
    }

    fn data_path(&self, meta: &EpisodeMeta) -> Result<PathBuf> {
        let at = Location::at(self.info_path()).field("data_path");
        let rel = match (self.version, meta.data_file) {
            (Version::V30, Some(file)) => v30::data_path(&self.info, file, &at)?,
            _ => v21::data_path(&self.info, meta, &at)?,
        };
        Ok(self.root.join(rel))
    }

    /// The MP4 holding `key` for this episode, and the episode's start time in it.
    fn video_path(&self, meta: &EpisodeMeta, key: &str) -> Result<(PathBuf, f64)> {
        let at = Location::at(self.info_path()).field("video_path");
        let template = self.info.video_path.as_deref().ok_or_else(|| {
            DataError::invalid(
                at.clone(),
                "a video_path template for video features",
                "null",
            )
        })?;
        let (rel, offset) = match self.version {
            Version::V30 => v30::video_path(&self.root, template, meta, key, &at)?,
            Version::V21 => (v21::video_path(&self.info, template, meta, key, &at)?, 0.0),
        };
        Ok((self.root.join(rel), offset))
    }

    /// The dataset without its views and depth: episodes read from it hold the table only,
    /// and reading one opens no video and reads no image column (the statistics need neither).
    pub fn without_views(mut self) -> Self {
        self.config.views.clear();
        self.config.depth.clear();
        self
    }

    /// Episode positions grouped so that each group is read with one
    /// [`read_episodes_unvalidated`](Self::read_episodes_unvalidated): the episodes whose rows
    /// share a row group of a data file. A v3.0 file written in one row group (as LeRobot's
    /// v2.1 → v3.0 conversion and `aggregate` write it) is then decoded once, not once per
    /// episode it holds. Groups are in order of their first position.
    pub fn shared_reads(&self) -> Result<Vec<Vec<usize>>> {
        let mut by_file: BTreeMap<PathBuf, Vec<usize>> = BTreeMap::new();
        for (pos, meta) in self.episodes.iter().enumerate() {
            by_file.entry(self.data_path(meta)?).or_default().push(pos);
        }
        let mut groups = Vec::new();
        for (path, positions) in by_file {
            let ranges: Option<Vec<_>> = positions
                .iter()
                .map(|&p| self.episodes[p].rows.clone())
                .collect();
            match (self.version, ranges) {
                (Version::V30, Some(ranges)) => {
                    let starts = table::Table::row_group_starts(&path)?;
                    groups.extend(sharing_row_groups(&positions, &ranges, &starts));
                }
                // v2.1: a file per episode; v3.0 without row ranges: each read is the whole file.
                (Version::V21, _) => groups.extend(positions.into_iter().map(|p| vec![p])),
                (Version::V30, None) => groups.push(positions),
            }
        }
        groups.sort_by_key(|g| g.first().copied());
        Ok(groups)
    }

    /// `meta/stats.json` (v2.0, v3.0), if present.
    pub fn stats(&self) -> Result<Option<serde_json::Value>> {
        let path = self.root.join("meta/stats.json");
        if !path.exists() {
            return Ok(None);
        }
        parse_json(&path, &read_text(&path)?).map(Some)
    }
}

/// `positions` (with their row `ranges` in one file whose row groups start at `starts`)
/// grouped where their row groups overlap.
fn sharing_row_groups(
    positions: &[usize],
    ranges: &[std::ops::Range<u64>],
    starts: &[u64],
) -> Vec<Vec<usize>> {
    let group_of = |row: u64| starts.partition_point(|&s| s <= row).saturating_sub(1);
    let mut order: Vec<usize> = (0..positions.len()).collect();
    order.sort_by_key(|&i| ranges[i].start);
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut last_group = None;
    for i in order {
        let (first, last) = (
            group_of(ranges[i].start),
            group_of(ranges[i].end.saturating_sub(1).max(ranges[i].start)),
        );
        match groups.last_mut() {
            Some(group) if last_group.is_some_and(|g| first <= g) => group.push(positions[i]),
            _ => groups.push(vec![positions[i]]),
        }
        last_group = Some(last_group.map_or(last, |g: usize| g.max(last)));
    }
    groups
}

/// The config's features must exist with a usable dtype and shape; returns where the pose
/// and the gripper are, when both are set.
fn check_features(
    info: &Info,
    info_path: &Path,
    config: &LeRobotConfig,
) -> Result<Option<ActionSlots>> {
    let resolve = |role: &str, reference: &Option<String>, len: usize| {
        reference
            .as_deref()
            .map(|r| roles::resolve(info, info_path, role, r, len))
            .transpose()
    };
    let ee_pose = resolve("ee_pose", &config.ee_pose, 6)?;
    let gripper = resolve("gripper", &config.gripper, 1)?;
    for key in config.visual_features() {
        let f = info.feature(info_path, key)?;
        if !f.is_visual() {
            return Err(DataError::invalid(
                Location::at(info_path).field(format!("features.{key}")),
                "an image or video feature",
                f.dtype.clone(),
            ));
        }
    }
    for (view, key) in &config.depth {
        if !config.views.contains(view) {
            return Err(DataError::invalid(
                Location::at(info_path).field(format!("depth.{view}")),
                "a view listed in `views`",
                format!("{view:?} (views: {})", config.views.join(", ")),
            ));
        }
        depth_encoding(info, info_path, key)?;
    }
    Ok(ee_pose
        .zip(gripper)
        .map(|(ee_pose, gripper)| ActionSlots { ee_pose, gripper }))
}

/// How a depth feature's values map to metres, from its `info`.
fn depth_encoding(info: &Info, info_path: &Path, key: &str) -> Result<DepthEncoding> {
    let f = info.feature(info_path, key)?;
    let at = Location::at(info_path).field(format!("features.{key}.info"));
    let text = |name: &str| {
        f.info
            .as_ref()
            .and_then(|i| i.get(name))
            .and_then(|v| v.as_str())
    };
    if f.dtype == "video" {
        if !f.is_depth_map() {
            return Err(DataError::invalid(
                at.field(format!("features.{key}.info.is_depth_map")),
                "true (a depth video is LeRobot's quantised depth)",
                "absent or false",
            ));
        }
        // LeRobot's codes are 12-bit; an 8-bit stream would come back scaled by ffmpeg.
        if let Some(pix_fmt) = text("video.pix_fmt").filter(|p| !p.contains("12")) {
            return Err(DataError::invalid(
                at.field(format!("features.{key}.info.video.pix_fmt")),
                "a 12-bit pixel format (gray12le)",
                pix_fmt.to_string(),
            ));
        }
        return DepthQuantisation::from_info(f.info.as_ref(), &at).map(DepthEncoding::Quantised);
    }
    match text("depth_unit").unwrap_or("mm") {
        "mm" => Ok(DepthEncoding::Units { per_metre: 1000.0 }),
        other => Err(DataError::invalid(
            at.field(format!("features.{key}.info.depth_unit")),
            "\"mm\" for a 16-bit depth image",
            format!("{other:?}"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::sharing_row_groups;

    #[test]
    fn episodes_sharing_a_row_group_are_read_together() {
        // Positions 0..4 with 10 rows each, in a file whose rows start at 0.
        let ranges: Vec<_> = (0..4u64).map(|e| e * 10..e * 10 + 10).collect();
        let positions = [0, 1, 2, 3];
        // One row group per episode (LeRobot's recorder): each alone.
        let each = sharing_row_groups(&positions, &ranges, &[0, 10, 20, 30]);
        assert_eq!(each, [vec![0], vec![1], vec![2], vec![3]]);
        // One row group for the file (its v2.1 → v3.0 conversion): one read.
        let one = sharing_row_groups(&positions, &ranges, &[0]);
        assert_eq!(one, [vec![0, 1, 2, 3]]);
        // Groups of 15 rows: episode 1 (rows 10..20) spans groups 0 and 1, episode 2 lies in
        // group 1, episode 3 in group 2 only from row 30 on (group 2 is 30..45).
        let mixed = sharing_row_groups(&positions, &ranges, &[0, 15, 30]);
        assert_eq!(mixed, [vec![0, 1, 2], vec![3]]);
        // Positions need not be in row order.
        let shuffled = sharing_row_groups(&[7, 5], &[10..20, 0..10], &[0, 10]);
        assert_eq!(shuffled, [vec![5], vec![7]]);
    }
}
