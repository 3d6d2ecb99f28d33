//! DROID in its RLDS release (`droid/1.0.1`, also `droid_100`): TFDS TFRecord shards holding
//! one `tf.train.Example` per episode, with the `steps` sequence flattened — feature
//! `steps/observation/cartesian_position` holds T·6 floats, `steps/observation/wrist_image_left`
//! T JPEG strings, and so on (tensorflow_datasets' example serializer).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::episode::{Episode, FrameSource, Pose, View};
use crate::error::{DataError, EpisodeKey, Location, Result};
use crate::geometry::rotation_from_extrinsic_xyz;
use crate::state::{StateConfig, StateKind};
use crate::tf_example::FeatureMap;
use crate::tfrecord::TfRecordFile;

/// Which features make an episode. The defaults are DROID's; other RLDS datasets with the same
/// flattened layout differ only in these names.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct RldsConfig {
    /// DROID records at 15 Hz and RLDS stores no timestamps, so t_i = i / fps.
    pub fps: f64,
    /// 6 values per step: x, y, z, roll, pitch, yaw (extrinsic XYZ, radians), base frame.
    pub pose_key: String,
    /// 1 value per step in [0, 1]. DROID's commanded gripper position (1 = closed).
    pub gripper_key: String,
    pub instruction_key: String,
    /// Image features, in the order the sample's views use them.
    pub views: Vec<String>,
}

impl Default for RldsConfig {
    fn default() -> Self {
        RldsConfig {
            fps: 15.0,
            pose_key: "steps/observation/cartesian_position".into(),
            gripper_key: "steps/action_dict/gripper_position".into(),
            instruction_key: "steps/language_instruction".into(),
            views: vec![
                "steps/observation/exterior_image_1_left".into(),
                "steps/observation/exterior_image_2_left".into(),
                "steps/observation/wrist_image_left".into(),
            ],
        }
    }
}

const STEP_COUNT_KEY: &str = "steps/is_first";
const FILE_PATH_KEY: &str = "episode_metadata/file_path";

/// Where an episode is: shard number and record number within it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordRef {
    pub shard: usize,
    pub record: usize,
}

#[derive(Debug, Clone)]
pub struct RldsDataset {
    /// The dataset's folder (`droid/1.0.1`), also when one shard of it was opened: its
    /// `meta/subtasks.jsonl` and TFDS's metadata files are found here.
    pub root: PathBuf,
    pub shards: Vec<TfRecordFile>,
    pub config: RldsConfig,
    /// The state each episode hands on (`[data.sources.state]`), `None` to read none.
    pub state: Option<StateConfig>,
}

impl RldsDataset {
    /// Opens one shard, or every `*.tfrecord*` file of a folder (TFDS names shards
    /// `<name>-<split>.tfrecord-<i>-of-<n>`), sorted by name.
    pub fn open(path: &Path, config: RldsConfig) -> Result<Self> {
        let root = dataset_folder(path);
        let paths = if path.is_dir() {
            let entries =
                std::fs::read_dir(path).map_err(|e| DataError::io(Location::at(path), e))?;
            let mut paths = Vec::new();
            for entry in entries {
                let entry = entry.map_err(|e| DataError::io(Location::at(path), e))?;
                let name = entry.file_name();
                if name.to_string_lossy().contains(".tfrecord") {
                    paths.push(entry.path());
                }
            }
            paths.sort();
            paths
        } else {
            vec![path.to_path_buf()]
        };
        if paths.is_empty() {
            return Err(DataError::invalid(
                Location::at(path),
                "TFRecord shards (files named *.tfrecord*)",
                "none",
            ));
        }
        let shards = paths
            .iter()
            .map(|p| TfRecordFile::open(p))
            .collect::<Result<_>>()?;
        Ok(RldsDataset {
            root,
            shards,
            config,
            state: None,
        })
    }

    pub fn records(&self) -> impl Iterator<Item = RecordRef> + '_ {
        self.shards.iter().enumerate().flat_map(|(shard, f)| {
            (0..f.records.len()).map(move |record| RecordRef { shard, record })
        })
    }

    /// Reads an episode and fails on its first problem.
    pub fn read_episode(&self, r: RecordRef) -> Result<Episode> {
        self.read_episode_unvalidated(r)?.validated()
    }

    /// Reads an episode without [`Episode::validate`], so `check` can list all its problems.
    pub fn read_episode_unvalidated(&self, r: RecordRef) -> Result<Episode> {
        let shard = self.shards.get(r.shard).ok_or_else(|| {
            DataError::invalid(
                Location::at(&self.root),
                format!("a shard index below {}", self.shards.len()),
                r.shard.to_string(),
            )
        })?;
        let bytes = shard.read(r.record)?;
        read_example(
            &shard.path,
            r.record,
            &bytes,
            &self.config,
            self.state.as_ref(),
        )
    }
}

/// The folder of the dataset at `path`: `path` itself, or the folder of a single shard.
pub fn dataset_folder(path: &Path) -> PathBuf {
    match path.parent() {
        Some(parent) if !path.is_dir() => match parent.as_os_str().is_empty() {
            true => PathBuf::from("."),
            false => parent.to_path_buf(),
        },
        _ => path.to_path_buf(),
    }
}

/// DROID's measured joint positions and gripper, the state π0.5's DROID policy reads.
const JOINTS_KEY: &str = "steps/observation/joint_position";
const STATE_GRIPPER_KEY: &str = "steps/observation/gripper_position";

/// Turns one serialized episode without its state into an [`Episode`], checking every
/// feature's kind and length (not the values: see [`Episode::validate`]).
pub fn episode_from_example(
    path: &Path,
    record: usize,
    bytes: &[u8],
    config: &RldsConfig,
) -> Result<Episode> {
    read_example(path, record, bytes, config, None)
}

/// Each step's state: the `values` feature's row (any width), then the gripper's one value.
fn states(
    features: &FeatureMap,
    steps: usize,
    config: &RldsConfig,
    state: &StateConfig,
) -> Result<Vec<Vec<f64>>> {
    let default = match state.kind {
        StateKind::Joints => JOINTS_KEY,
        StateKind::EePose => &config.pose_key,
    };
    let values = features.float_rows(state.values.as_deref().unwrap_or(default), steps)?;
    let gripper = features.floats(state.gripper.as_deref().unwrap_or(STATE_GRIPPER_KEY), steps)?;
    Ok(values
        .iter()
        .zip(gripper)
        .map(|(row, &g)| row.iter().chain([&g]).map(|&v| f64::from(v)).collect())
        .collect())
}

fn read_example(
    path: &Path,
    record: usize,
    bytes: &[u8],
    config: &RldsConfig,
    state: Option<&StateConfig>,
) -> Result<Episode> {
    let mut features =
        FeatureMap::decode(Location::at(path).field(format!("record {record}")), bytes)?;
    let file_path = features.text(FILE_PATH_KEY)?;
    let key = EpisodeKey::Name(file_path);
    let at = Location::at(path).episode(key.clone());
    features.relocate(at.clone());

    // TFDS writes bools as int64, one per step: the cheapest way to learn T.
    let steps = features.int64s(STEP_COUNT_KEY)?.len();
    if steps == 0 {
        return Err(DataError::invalid(
            at.field(STEP_COUNT_KEY),
            "at least one step",
            "0",
        ));
    }

    // Floats are f32 on disk even where the TFDS schema says float64.
    let pose = features.floats(&config.pose_key, steps * 6)?;
    let ee_poses = pose
        .chunks_exact(6)
        .map(|p| {
            let p: Vec<f64> = p.iter().map(|&v| f64::from(v)).collect();
            Pose {
                position: [p[0], p[1], p[2]],
                rotation: rotation_from_extrinsic_xyz(p[3], p[4], p[5]),
            }
        })
        .collect();
    let gripper = features
        .floats(&config.gripper_key, steps)?
        .iter()
        .map(|&v| f64::from(v))
        .collect();

    // The instruction is repeated on every step; DROID leaves it empty where unannotated.
    let instruction = features
        .bytes(&config.instruction_key, steps)?
        .iter()
        .find(|b| !b.is_empty())
        .map(|b| {
            String::from_utf8(b.clone()).map_err(|e| {
                DataError::malformed(at.clone().field(&config.instruction_key), "UTF-8 text", e)
            })
        })
        .transpose()?
        .unwrap_or_default();

    let views = config
        .views
        .iter()
        .map(|name| {
            Ok(View {
                name: name.clone(),
                frames: FrameSource::Encoded(features.bytes(name, steps)?.to_vec()),
                depth: None,
            })
        })
        .collect::<Result<_>>()?;
    let state = match state {
        Some(state) => states(&features, steps, config, state)?,
        None => Vec::new(),
    };

    Ok(Episode {
        key,
        source: path.to_path_buf(),
        instruction,
        fps: config.fps,
        timestamps: (0..steps).map(|i| i as f64 / config.fps).collect(),
        ee_poses,
        gripper,
        state,
        views,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tf_example::tests::{bytes, example, floats};
    use crate::tf_example::{Int64List, Kind};
    use crate::tfrecord::tests::{frame, write_temp};

    fn config() -> RldsConfig {
        RldsConfig {
            views: vec!["steps/observation/wrist_image_left".into()],
            ..RldsConfig::default()
        }
    }

    fn two_step_episode(pose: &[f32]) -> Vec<u8> {
        example(vec![
            (FILE_PATH_KEY, bytes(&[b"/data/success/ep0/trajectory.h5"])),
            (
                STEP_COUNT_KEY,
                Kind::Int64List(Int64List { value: vec![1, 0] }),
            ),
            ("steps/observation/cartesian_position", floats(pose)),
            ("steps/action_dict/gripper_position", floats(&[0.0, 1.0])),
            (
                "steps/language_instruction",
                bytes(&[b"", b"wipe the table"]),
            ),
            (
                "steps/observation/wrist_image_left",
                bytes(&[b"jpg0", b"jpg1"]),
            ),
        ])
    }

    #[test]
    fn flattened_steps_become_frames() {
        let bytes = two_step_episode(&[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.2, 0.2, 0.3, 0.0, 0.0, 0.5]);
        let ep = episode_from_example(Path::new("s"), 0, &bytes, &config()).unwrap();
        assert_eq!(
            ep.key,
            EpisodeKey::Name("/data/success/ep0/trajectory.h5".into())
        );
        assert_eq!(ep.len(), 2);
        assert_eq!(ep.instruction, "wipe the table");
        assert!((ep.timestamps[1] - 1.0 / 15.0).abs() < 1e-12);
        assert!((ep.ee_poses[1].position[0] - 0.2).abs() < 1e-6);
        assert!((ep.ee_poses[1].rotation[1][0] - 0.5f64.sin()).abs() < 1e-6);
        assert_eq!(ep.gripper, [0.0, 1.0]);
        assert!(matches!(&ep.views[0].frames, FrameSource::Encoded(v) if v[1] == b"jpg1"));
    }

    #[test]
    fn wrong_lengths_and_non_finite_values_name_the_field() {
        let e = episode_from_example(Path::new("s"), 0, &two_step_episode(&[0.0; 11]), &config())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("field `steps/observation/cartesian_position`: expected a float_list of 12 values, found 11"),
            "{e}"
        );
        let mut pose = [0.0f32; 12];
        pose[7] = f32::NAN;
        let ep =
            episode_from_example(Path::new("s"), 0, &two_step_episode(&pose), &config()).unwrap();
        let e = ep.validate()[0].to_string();
        assert!(e.contains("frame 1, field `ee_pose`"), "{e}");
    }

    #[test]
    fn opens_a_folder_of_shards_and_reads_by_reference() {
        let ep = two_step_episode(&[0.0; 12]);
        let path = write_temp("rlds-train.tfrecord-00000-of-00001", &frame(&[&ep, &ep]));
        let ds = RldsDataset::open(&path, config()).unwrap();
        let refs: Vec<_> = ds.records().collect();
        assert_eq!(refs.len(), 2);
        assert_eq!(ds.read_episode(refs[1]).unwrap().len(), 2);
    }
}
