//! One LeRobot episode read into an [`Episode`]: its rows of the data parquet (in frame order,
//! checked against the episode's length), the pose and gripper of each row, its task text, and
//! its views as PNG bytes or as times in an MP4. The same for v2.1 and v3.0 once the files are
//! found.

use std::collections::BTreeMap;
use std::path::Path;

use parquet::record::Field;

use super::roles::Slot;
use super::table::{self, Table, int_cell};
use super::{
    EPISODE_INDEX, EpisodeMeta, FRAME_INDEX, LeRobotDataset, TASK_INDEX, TIMESTAMP, depth_encoding,
};
use crate::episode::{DepthSource, Episode, FrameSource, Pose, View};
use crate::error::{DataError, EpisodeKey, Location, Result};
use crate::geometry::rotation_from_extrinsic_xyz;

/// An episode's rows of its data table, in frame order.
struct Rows<'t> {
    table: &'t Table,
    path: &'t Path,
    key: EpisodeKey,
    /// (frame_index, row)
    rows: Vec<(i64, &'t Vec<Field>)>,
}

impl Rows<'_> {
    fn at(&self, frame: usize, field: &str) -> Location {
        Location::at(self.path)
            .episode(self.key.clone())
            .frame(frame)
            .field(field)
    }
}

/// Timestamps, poses, gripper values and states, one per frame (poses and gripper empty
/// without actions, states without a state config).
struct PerFrame {
    timestamps: Vec<f64>,
    ee_poses: Vec<Pose>,
    gripper: Vec<f64>,
    state: Vec<Vec<f64>>,
}

impl LeRobotDataset {
    /// Reads episode number `i` (position in `episodes`, not necessarily its index) and fails
    /// on its first problem.
    pub fn read_episode(&self, i: usize) -> Result<Episode> {
        self.read_episode_unvalidated(i)?.validated()
    }

    /// Reads an episode without [`Episode::validate`], so `check` can list all its problems.
    pub fn read_episode_unvalidated(&self, i: usize) -> Result<Episode> {
        let mut episodes = self.read_episodes_unvalidated(&[i])?;
        Ok(episodes.remove(0))
    }

    /// Reads episodes `positions` of one data file (a group of [`LeRobotDataset::shared_reads`])
    /// from one read of the file's rows, without [`Episode::validate`]; in the order given.
    pub fn read_episodes_unvalidated(&self, positions: &[usize]) -> Result<Vec<Episode>> {
        let metas = positions
            .iter()
            .map(|&i| {
                self.episodes.get(i).ok_or_else(|| {
                    DataError::invalid(
                        Location::at(&self.root),
                        format!("an episode position below {}", self.episodes.len()),
                        i.to_string(),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let path = match metas.first() {
            Some(first) => self.data_path(first)?,
            None => return Ok(Vec::new()),
        };
        // Rows are still matched by episode_index below: the range only picks row groups.
        let span = metas.iter().map(|m| m.rows.clone()).reduce(|a, b| {
            a.zip(b)
                .map(|(a, b)| a.start.min(b.start)..a.end.max(b.end))
        });
        let table = Table::read_rows(&path, Some(&self.data_columns()), span.flatten())?;
        let by_episode = rows_by_episode(&table)?;
        metas
            .into_iter()
            .map(|meta| {
                let here = self.data_path(meta)?;
                if here != path {
                    return Err(DataError::invalid(
                        Location::at(&path).episode(EpisodeKey::Index(meta.index)),
                        "episodes of one data file in a shared read",
                        here.display().to_string(),
                    ));
                }
                let rows = by_episode.get(&meta.index).map_or(&[][..], Vec::as_slice);
                self.episode(&episode_rows(&table, &path, rows, meta)?, meta)
            })
            .collect()
    }

    /// The episode `rows` hold.
    fn episode(&self, rows: &Rows, meta: &EpisodeMeta) -> Result<Episode> {
        let per_frame = self.per_frame(rows)?;
        let instruction = self.instruction(rows)?;
        let views = self.views(rows, meta, &per_frame.timestamps)?;
        Ok(Episode {
            key: rows.key.clone(),
            instruction,
            source: rows.path.to_path_buf(),
            fps: self.info.fps,
            timestamps: per_frame.timestamps,
            ee_poses: per_frame.ee_poses,
            gripper: per_frame.gripper,
            state: per_frame.state,
            views,
        })
    }

    /// The data columns an episode is read from.
    fn data_columns(&self) -> Vec<&str> {
        let mut columns = vec![TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, TASK_INDEX];
        // The pose and the gripper may share a column (`observation.state[0:6]` and `[6]`).
        let actions = self.actions.iter().flat_map(|a| [&a.ee_pose, &a.gripper]);
        let state = self.state.iter().flat_map(|s| [&s.values, &s.gripper]);
        for slot in actions.chain(state) {
            if !columns.contains(&slot.key.as_str()) {
                columns.push(&slot.key);
            }
        }
        columns.extend(
            self.config
                .visual_features()
                .filter(|v| self.info.features[*v].dtype == "image"),
        );
        columns
    }

    fn per_frame(&self, rows: &Rows) -> Result<PerFrame> {
        let col = |name: &str| rows.table.column(name);
        let c_ts = col(TIMESTAMP)?;
        let actions = match &self.actions {
            Some(a) => Some([
                (col(&a.ee_pose.key)?, &a.ee_pose),
                (col(&a.gripper.key)?, &a.gripper),
            ]),
            None => None,
        };
        let state = match &self.state {
            Some(s) => Some([
                (col(&s.values.key)?, &s.values),
                (col(&s.gripper.key)?, &s.gripper),
            ]),
            None => None,
        };
        let n = rows.rows.len();
        let mut out = PerFrame {
            timestamps: Vec::with_capacity(n),
            ee_poses: Vec::with_capacity(n),
            gripper: Vec::with_capacity(n),
            state: Vec::with_capacity(n),
        };
        for (n, (_, row)) in rows.rows.iter().enumerate() {
            let floats = |c: usize, name: &str, len: usize| {
                table::floats(&row[c], len).map_err(|found| {
                    DataError::invalid(rows.at(n, name), format!("{len} floats"), found)
                })
            };
            let values = |(c, slot): (usize, &Slot)| -> Result<Vec<f64>> {
                let all = floats(c, &slot.key, slot.width)?;
                Ok(all[slot.offset..slot.offset + slot.len].to_vec())
            };
            out.timestamps.push(floats(c_ts, TIMESTAMP, 1)?[0]);
            if let Some([pose, grip]) = actions {
                let p = values(pose)?;
                out.ee_poses.push(Pose {
                    position: [p[0], p[1], p[2]],
                    rotation: rotation_from_extrinsic_xyz(p[3], p[4], p[5]),
                });
                out.gripper.push(values(grip)?[0]);
            }
            if let Some([state_values, grip]) = state {
                let mut v = values(state_values)?;
                v.extend(values(grip)?);
                out.state.push(v);
            }
        }
        Ok(out)
    }

    /// The task text of the episode's first row.
    fn instruction(&self, rows: &Rows) -> Result<String> {
        let c_ti = rows.table.column(TASK_INDEX)?;
        let task_index = rows
            .rows
            .first()
            .and_then(|(_, row)| table::as_i64(&row[c_ti]))
            .unwrap_or_default();
        self.tasks.get(&task_index).cloned().ok_or_else(|| {
            DataError::invalid(
                rows.at(0, TASK_INDEX),
                "a task_index listed in the tasks table",
                task_index.to_string(),
            )
        })
    }

    fn views(&self, rows: &Rows, meta: &EpisodeMeta, timestamps: &[f64]) -> Result<Vec<View>> {
        let mut views = Vec::new();
        for name in &self.config.views {
            let depth = match self.config.depth.get(name) {
                Some(key) => Some(DepthSource {
                    frames: self.frames(rows, meta, timestamps, key)?,
                    encoding: depth_encoding(&self.info, &self.info_path(), key)?,
                }),
                None => None,
            };
            views.push(View {
                name: name.clone(),
                frames: self.frames(rows, meta, timestamps, name)?,
                depth,
            });
        }
        Ok(views)
    }

    /// Where feature `name`'s frames are: PNG bytes in the rows, or times in an MP4.
    fn frames(
        &self,
        rows: &Rows,
        meta: &EpisodeMeta,
        timestamps: &[f64],
        name: &str,
    ) -> Result<FrameSource> {
        if self.info.features[name].dtype != "image" {
            let (video, offset) = self.video_path(meta, name)?;
            return Ok(FrameSource::Video {
                path: video,
                times: timestamps.iter().map(|t| offset + t).collect(),
            });
        }
        let c = rows.table.column(name)?;
        let bytes = rows
            .rows
            .iter()
            .enumerate()
            .map(|(n, (_, row))| {
                table::image_bytes(&row[c]).map_err(|found| {
                    DataError::invalid(rows.at(n, name), "an image struct {bytes, path}", found)
                })
            })
            .collect::<Result<_>>()?;
        Ok(FrameSource::Encoded(bytes))
    }
}

/// The table's row numbers per episode_index, in file order (rows with a negative index belong
/// to no episode).
fn rows_by_episode(table: &Table) -> Result<BTreeMap<u64, Vec<usize>>> {
    let mut by_episode: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    for r in 0..table.rows.len() {
        if let Ok(episode) = u64::try_from(int_cell(table, r, EPISODE_INDEX)?) {
            by_episode.entry(episode).or_default().push(r);
        }
    }
    Ok(by_episode)
}

/// The rows of episode `meta` (row numbers `mine` of `table`), in frame order: exactly
/// `meta.length` of them with frame indices 0, 1, … (v3.0 files hold many episodes; v2.1
/// files one, but checking costs nothing).
fn episode_rows<'t>(
    table: &'t Table,
    path: &'t Path,
    mine: &[usize],
    meta: &EpisodeMeta,
) -> Result<Rows<'t>> {
    let key = EpisodeKey::Index(meta.index);
    let mut rows = mine
        .iter()
        .map(|&r| Ok((int_cell(table, r, FRAME_INDEX)?, &table.rows[r])))
        .collect::<Result<Vec<(i64, &Vec<Field>)>>>()?;
    rows.sort_by_key(|(fi, _)| *fi);
    let rows = Rows {
        table,
        path,
        key,
        rows,
    };
    if rows.rows.len() != meta.length {
        return Err(DataError::invalid(
            Location::at(path).episode(rows.key).field(EPISODE_INDEX),
            format!("{} rows (the episode's length in meta)", meta.length),
            format!("{} rows", rows.rows.len()),
        ));
    }
    for (n, (fi, _)) in rows.rows.iter().enumerate() {
        if *fi != n as i64 {
            return Err(DataError::invalid(
                rows.at(n, FRAME_INDEX),
                format!("frame_index {n} (frames 0..{} without gaps)", meta.length),
                fi.to_string(),
            ));
        }
    }
    Ok(rows)
}
