//! LeRobot datasets, format v2.1 and v3.0, read as `meta/info.json` describes them: the loader
//! config names which features (or elements of vector features) are the end-effector pose, the
//! gripper and the camera views, and [`roles`] guesses those it leaves out from the features'
//! keys and `names`.

pub mod info;
pub mod roles;
pub mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use parquet::record::Field;
use serde::Deserialize;

use crate::depth::{DepthEncoding, DepthQuantisation};
use crate::episode::{DepthSource, Episode, FrameSource, Pose, View};
use crate::error::{DataError, EpisodeKey, Location, Result, parse_json, read_text};
use crate::geometry::rotation_from_extrinsic_xyz;
use info::{Info, TemplateValue, Version, fill_template};
use roles::{Gap, Slot};
use table::Table;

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
    pub episodes: Vec<EpisodeMeta>,
    /// task_index → task text.
    pub tasks: BTreeMap<i64, String>,
}

const TIMESTAMP: &str = "timestamp";
const FRAME_INDEX: &str = "frame_index";
const EPISODE_INDEX: &str = "episode_index";
const TASK_INDEX: &str = "task_index";

#[derive(Deserialize)]
struct EpisodeLine {
    episode_index: u64,
    #[serde(default)]
    tasks: Vec<String>,
    length: usize,
}

#[derive(Deserialize)]
struct TaskLine {
    task_index: i64,
    task: String,
}

fn jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    read_text(path)?
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| {
            serde_json::from_str(l)
                .map_err(|e| DataError::malformed(Location::at(path).line(n + 1), "JSON", e))
        })
        .collect()
}

fn cell_error(table: &Table, row: usize, column: &str, expected: &str, found: String) -> DataError {
    DataError::invalid(
        Location::at(&table.path).field(format!("{column} (row {row})")),
        expected,
        found,
    )
}

fn int_cell(table: &Table, row: usize, column: &str) -> Result<i64> {
    let c = table.column(column)?;
    table::as_i64(&table.rows[row][c]).ok_or_else(|| {
        cell_error(
            table,
            row,
            column,
            "an integer",
            table::describe(&table.rows[row][c]),
        )
    })
}

fn index_cell(table: &Table, row: usize, column: &str) -> Result<u64> {
    let v = int_cell(table, row, column)?;
    u64::try_from(v)
        .map_err(|_| cell_error(table, row, column, "a non-negative integer", v.to_string()))
}

/// Every `*.parquet` under `dir`'s `chunk-*/` folders, sorted (big datasets split their episode
/// table over several files).
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).map_err(|e| DataError::io(Location::at(&d), e))? {
            let path = entry
                .map_err(|e| DataError::io(Location::at(&d), e))?
                .path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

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
            Version::V21 => read_v21_meta(root)?,
            Version::V30 => read_v30_meta(root, &info, &config)?,
        };
        let dataset = LeRobotDataset {
            root: root.to_path_buf(),
            info,
            version,
            config,
            actions,
            episodes,
            tasks,
        };
        Ok((dataset, gaps))
    }

    fn info_path(&self) -> PathBuf {
        self.root.join("meta/info.json")
    }

    fn data_path(&self, meta: &EpisodeMeta) -> Result<PathBuf> {
        let at = Location::at(self.info_path()).field("data_path");
        let rel = match (self.version, meta.data_file) {
            (Version::V30, Some((chunk, file))) => fill_template(
                &self.info.data_path,
                &[
                    ("chunk_index", TemplateValue::Int(chunk)),
                    ("file_index", TemplateValue::Int(file)),
                ],
                &at,
            )?,
            _ => fill_template(
                &self.info.data_path,
                &[
                    (
                        "episode_chunk",
                        TemplateValue::Int(meta.index / self.info.chunks_size.max(1)),
                    ),
                    ("episode_index", TemplateValue::Int(meta.index)),
                ],
                &at,
            )?,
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
            Version::V30 => {
                let &(chunk, file, from) = meta.videos.get(key).ok_or_else(|| {
                    DataError::invalid(
                        Location::at(self.root.join("meta/episodes"))
                            .episode(EpisodeKey::Index(meta.index))
                            .field(format!("videos/{key}/chunk_index")),
                        "the episode's video location",
                        "no such columns",
                    )
                })?;
                let rel = fill_template(
                    template,
                    &[
                        ("video_key", TemplateValue::Str(key)),
                        ("chunk_index", TemplateValue::Int(chunk)),
                        ("file_index", TemplateValue::Int(file)),
                    ],
                    &at,
                )?;
                (rel, from)
            }
            Version::V21 => {
                let rel = fill_template(
                    template,
                    &[
                        ("video_key", TemplateValue::Str(key)),
                        (
                            "episode_chunk",
                            TemplateValue::Int(meta.index / self.info.chunks_size.max(1)),
                        ),
                        ("episode_index", TemplateValue::Int(meta.index)),
                    ],
                    &at,
                )?;
                (rel, 0.0)
            }
        };
        Ok((self.root.join(rel), offset))
    }

    /// Reads episode number `i` (position in `episodes`, not necessarily its index) and fails
    /// on its first problem.
    pub fn read_episode(&self, i: usize) -> Result<Episode> {
        let episode = self.read_episode_unvalidated(i)?;
        match episode.validate().into_iter().next() {
            Some(first) => Err(first),
            None => Ok(episode),
        }
    }

    /// Reads an episode without [`Episode::validate`], so `check` can list all its problems.
    pub fn read_episode_unvalidated(&self, i: usize) -> Result<Episode> {
        let meta = self.episodes.get(i).ok_or_else(|| {
            DataError::invalid(
                Location::at(&self.root),
                format!("an episode position below {}", self.episodes.len()),
                i.to_string(),
            )
        })?;
        let key = EpisodeKey::Index(meta.index);
        let path = self.data_path(meta)?;
        let images: Vec<&str> = self
            .config
            .visual_features()
            .filter(|v| self.info.features[*v].dtype == "image")
            .collect();
        let mut columns = vec![TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, TASK_INDEX];
        // The pose and the gripper may share a column (`observation.state[0:6]` and `[6]`).
        for slot in self.actions.iter().flat_map(|a| [&a.ee_pose, &a.gripper]) {
            if !columns.contains(&slot.key.as_str()) {
                columns.push(&slot.key);
            }
        }
        columns.extend(&images);
        // Rows are still matched by episode_index below: the range only picks row groups.
        let table = Table::read_rows(&path, Some(&columns), meta.rows.clone())?;
        let at = |frame: usize, field: &str| {
            Location::at(&path)
                .episode(key.clone())
                .frame(frame)
                .field(field)
        };
        let col = |name: &str| table.column(name);
        let (c_ts, c_fi, c_ei, c_ti) = (
            col(TIMESTAMP)?,
            col(FRAME_INDEX)?,
            col(EPISODE_INDEX)?,
            col(TASK_INDEX)?,
        );
        let actions = match &self.actions {
            Some(a) => Some((
                col(&a.ee_pose.key)?,
                &a.ee_pose,
                col(&a.gripper.key)?,
                &a.gripper,
            )),
            None => None,
        };

        // v3.0 files hold many episodes; v2.1 files one, but checking costs nothing.
        let mut rows: Vec<(i64, &Vec<Field>)> = Vec::new();
        for (r, row) in table.rows.iter().enumerate() {
            let ep = table::as_i64(&row[c_ei]).ok_or_else(|| {
                cell_error(
                    &table,
                    r,
                    EPISODE_INDEX,
                    "an integer",
                    table::describe(&row[c_ei]),
                )
            })?;
            if u64::try_from(ep) == Ok(meta.index) {
                let fi = table::as_i64(&row[c_fi]).ok_or_else(|| {
                    cell_error(
                        &table,
                        r,
                        FRAME_INDEX,
                        "an integer",
                        table::describe(&row[c_fi]),
                    )
                })?;
                rows.push((fi, row));
            }
        }
        rows.sort_by_key(|(fi, _)| *fi);
        if rows.len() != meta.length {
            return Err(DataError::invalid(
                Location::at(&path).episode(key).field(EPISODE_INDEX),
                format!("{} rows (the episode's length in meta)", meta.length),
                format!("{} rows", rows.len()),
            ));
        }
        for (n, (fi, _)) in rows.iter().enumerate() {
            if *fi != n as i64 {
                return Err(DataError::invalid(
                    at(n, FRAME_INDEX),
                    format!("frame_index {n} (frames 0..{} without gaps)", meta.length),
                    fi.to_string(),
                ));
            }
        }

        let mut timestamps = Vec::with_capacity(rows.len());
        let mut ee_poses = Vec::with_capacity(rows.len());
        let mut gripper = Vec::with_capacity(rows.len());
        for (n, (_, row)) in rows.iter().enumerate() {
            let floats = |c: usize, name: &str, len: usize| {
                table::floats(&row[c], len).map_err(|found| {
                    DataError::invalid(at(n, name), format!("{len} floats"), found)
                })
            };
            timestamps.push(floats(c_ts, TIMESTAMP, 1)?[0]);
            let Some((c_pose, pose, c_grip, grip)) = actions else {
                continue;
            };
            let values = |c: usize, slot: &Slot| -> Result<Vec<f64>> {
                let all = floats(c, &slot.key, slot.width)?;
                Ok(all[slot.offset..slot.offset + slot.len].to_vec())
            };
            let p = values(c_pose, pose)?;
            ee_poses.push(Pose {
                position: [p[0], p[1], p[2]],
                rotation: rotation_from_extrinsic_xyz(p[3], p[4], p[5]),
            });
            gripper.push(values(c_grip, grip)?[0]);
        }
        let task_index = rows
            .first()
            .and_then(|(_, row)| table::as_i64(&row[c_ti]))
            .unwrap_or_default();
        let instruction = self.tasks.get(&task_index).cloned().ok_or_else(|| {
            DataError::invalid(
                at(0, TASK_INDEX),
                "a task_index listed in the tasks table",
                task_index.to_string(),
            )
        })?;

        let frames = |name: &str| -> Result<FrameSource> {
            Ok(match self.info.features[name].dtype.as_str() {
                "image" => {
                    let c = col(name)?;
                    let bytes = rows
                        .iter()
                        .enumerate()
                        .map(|(n, (_, row))| {
                            table::image_bytes(&row[c]).map_err(|found| {
                                DataError::invalid(
                                    at(n, name),
                                    "an image struct {bytes, path}",
                                    found,
                                )
                            })
                        })
                        .collect::<Result<_>>()?;
                    FrameSource::Encoded(bytes)
                }
                _ => {
                    let (video, offset) = self.video_path(meta, name)?;
                    FrameSource::Video {
                        path: video,
                        times: timestamps.iter().map(|t| offset + t).collect(),
                    }
                }
            })
        };
        let mut views = Vec::new();
        for name in &self.config.views {
            let depth = match self.config.depth.get(name) {
                Some(key) => Some(DepthSource {
                    frames: frames(key)?,
                    encoding: depth_encoding(&self.info, &self.info_path(), key)?,
                }),
                None => None,
            };
            views.push(View {
                name: name.clone(),
                frames: frames(name)?,
                depth,
            });
        }

        Ok(Episode {
            key,
            source: path,
            instruction,
            fps: self.info.fps,
            timestamps,
            ee_poses,
            gripper,
            views,
        })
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

type Meta = (Vec<EpisodeMeta>, BTreeMap<i64, String>);

fn read_v21_meta(root: &Path) -> Result<Meta> {
    let episodes = jsonl::<EpisodeLine>(&root.join("meta/episodes.jsonl"))?
        .into_iter()
        .map(|e| EpisodeMeta {
            index: e.episode_index,
            tasks: e.tasks,
            length: e.length,
            data_file: None,
            rows: None,
            videos: BTreeMap::new(),
        })
        .collect();
    let tasks = jsonl::<TaskLine>(&root.join("meta/tasks.jsonl"))?
        .into_iter()
        .map(|t| (t.task_index, t.task))
        .collect();
    Ok((episodes, tasks))
}

fn read_v30_meta(root: &Path, info: &Info, config: &LeRobotConfig) -> Result<Meta> {
    let mut episodes = Vec::new();
    let files = parquet_files(&root.join("meta/episodes"))?;
    if files.is_empty() {
        return Err(DataError::invalid(
            Location::at(root.join("meta/episodes")),
            "episode tables (chunk-*/file-*.parquet)",
            "none",
        ));
    }
    for file in files {
        let videos: Vec<&str> = config
            .visual_features()
            .filter(|v| info.features[*v].dtype == "video")
            .collect();
        let mut columns: Vec<String> = [
            EPISODE_INDEX,
            "tasks",
            "length",
            "data/chunk_index",
            "data/file_index",
        ]
        .map(String::from)
        .to_vec();
        for key in &videos {
            for part in ["chunk_index", "file_index", "from_timestamp"] {
                columns.push(format!("videos/{key}/{part}"));
            }
        }
        // Global row ranges, where the table has them (LeRobot's writer always does).
        let ranges = ["dataset_from_index", "dataset_to_index"];
        let has_ranges = {
            let present = Table::column_names(&file)?;
            ranges.iter().all(|r| present.iter().any(|p| p == r))
        };
        if has_ranges {
            columns.extend(ranges.map(String::from));
        }
        // Only the columns needed: the per-episode stats columns are most of the file.
        let names: Vec<&str> = columns.iter().map(String::as_str).collect();
        let table = Table::read(&file, Some(&names))?;
        for r in 0..table.rows.len() {
            let tasks_col = table.column("tasks")?;
            let tasks = table::strings(&table.rows[r][tasks_col])
                .map_err(|found| cell_error(&table, r, "tasks", "a list of strings", found))?;
            let mut v = BTreeMap::new();
            for key in &videos {
                let from_col = format!("videos/{key}/from_timestamp");
                let c = table.column(&from_col)?;
                let from = table::as_f64(&table.rows[r][c]).ok_or_else(|| {
                    cell_error(
                        &table,
                        r,
                        &from_col,
                        "a float",
                        table::describe(&table.rows[r][c]),
                    )
                })?;
                v.insert(
                    key.to_string(),
                    (
                        index_cell(&table, r, &format!("videos/{key}/chunk_index"))?,
                        index_cell(&table, r, &format!("videos/{key}/file_index"))?,
                        from,
                    ),
                );
            }
            episodes.push(EpisodeMeta {
                index: index_cell(&table, r, EPISODE_INDEX)?,
                tasks,
                length: usize::try_from(index_cell(&table, r, "length")?).unwrap_or(usize::MAX),
                data_file: Some((
                    index_cell(&table, r, "data/chunk_index")?,
                    index_cell(&table, r, "data/file_index")?,
                )),
                rows: if has_ranges {
                    Some(
                        index_cell(&table, r, "dataset_from_index")?
                            ..index_cell(&table, r, "dataset_to_index")?,
                    )
                } else {
                    None
                },
                videos: v,
            });
        }
    }
    episodes.sort_by_key(|e| e.index);
    // The ranges are global; a data file starts at the first row of its first episode.
    let mut file_start: BTreeMap<(u64, u64), u64> = BTreeMap::new();
    for e in &episodes {
        if let (Some(f), Some(r)) = (e.data_file, &e.rows) {
            let start = file_start.entry(f).or_insert(r.start);
            *start = (*start).min(r.start);
        }
    }
    for e in &mut episodes {
        if let (Some(f), Some(r)) = (e.data_file, &e.rows) {
            let start = file_start[&f];
            // Saturating: a malformed range (to < from) then reads nothing and is reported as
            // a row-count mismatch, not an overflow.
            e.rows = Some(r.start - start..r.end.saturating_sub(start));
        }
    }

    // tasks.parquet is written from a pandas frame indexed by the task text, so the text is the
    // index column (`__index_level_0__`); its real name is in the `pandas` metadata.
    let path = root.join("meta/tasks.parquet");
    let table = Table::read(&path, None)?;
    let task_col = if table.columns.iter().any(|c| c == "task") {
        "task".to_string()
    } else {
        pandas_index_column(&table).unwrap_or_else(|| "__index_level_0__".into())
    };
    let c = table.column(&task_col)?;
    let mut tasks = BTreeMap::new();
    for r in 0..table.rows.len() {
        let text = table::string(&table.rows[r][c])
            .map_err(|found| cell_error(&table, r, &task_col, "a string", found))?;
        tasks.insert(int_cell(&table, r, TASK_INDEX)?, text.to_string());
    }
    Ok((episodes, tasks))
}

/// The parquet field of the first pandas index column (pandas stores the index under a
/// generated name such as `__index_level_0__` and lists it in the `pandas` metadata).
fn pandas_index_column(table: &Table) -> Option<String> {
    let meta: serde_json::Value = serde_json::from_str(table.metadata("pandas")?).ok()?;
    Some(meta.get("index_columns")?.get(0)?.as_str()?.to_string())
}
