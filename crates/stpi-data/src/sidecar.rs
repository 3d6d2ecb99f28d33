//! The sub-task sidecar `meta/subtasks.jsonl` of SPEC §5.1 (DROID-ST and STAR): one JSON line
//! per episode, keyed by `episode_index` (LeRobot layouts) or by `file_path` (RLDS, the
//! episode's `episode_metadata/file_path`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{DataError, EpisodeKey, Location, Result, read_text};
use crate::geometry::Vec3;

/// Spatial target of a sub-task in the robot base frame (metres).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Target {
    pub center: Vec3,
    /// `null` for a point target (SPEC §4: its size dims are masked).
    pub size: Option<Vec3>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Subtask {
    pub start_frame: usize,
    /// Exclusive.
    pub end_frame: usize,
    pub description: String,
    /// Absent or `null` when the annotation has no target; the spatial loss is then masked.
    #[serde(default)]
    pub target: Option<Target>,
    #[serde(default)]
    pub duration_s: Option<f64>,
}

impl Subtask {
    /// `duration_s`, or (end − start)/fps when the sidecar leaves it out (SPEC §5.1).
    pub fn duration(&self, fps: f64) -> f64 {
        self.duration_s
            .unwrap_or((self.end_frame - self.start_frame) as f64 / fps)
    }

    pub fn contains(&self, frame: usize) -> bool {
        (self.start_frame..self.end_frame).contains(&frame)
    }
}

#[derive(Deserialize)]
struct Line {
    episode_index: Option<u64>,
    file_path: Option<String>,
    subtasks: Vec<Subtask>,
}

#[derive(Debug, Clone, Default)]
pub struct SubtaskSidecar {
    pub path: PathBuf,
    episodes: BTreeMap<EpisodeKey, Vec<Subtask>>,
    /// Lines that parsed but broke a rule: never used for samples, still range-checked so
    /// `check` reports everything wrong with them at once.
    rejected: BTreeMap<EpisodeKey, Vec<Subtask>>,
}

impl SubtaskSidecar {
    /// Reads the sidecar and fails on its first problem.
    pub fn read(path: &Path) -> Result<Self> {
        let (sidecar, mut problems) = Self::read_all(path)?;
        match problems.is_empty() {
            true => Ok(sidecar),
            false => Err(problems.swap_remove(0)),
        }
    }

    /// Reads the sidecar, keeping every valid line and returning every problem found (for
    /// `stpi-data check`). Only an unreadable file is an `Err`.
    pub fn read_all(path: &Path) -> Result<(Self, Vec<DataError>)> {
        let text = read_text(path)?;
        Ok(Self::parse(path, &text))
    }

    pub fn parse(path: &Path, text: &str) -> (Self, Vec<DataError>) {
        let mut sidecar = SubtaskSidecar {
            path: path.to_path_buf(),
            episodes: BTreeMap::new(),
            rejected: BTreeMap::new(),
        };
        let mut problems = Vec::new();
        // Separate from `episodes`, which holds only clean lines: a duplicate of a bad line
        // is still a duplicate.
        let mut seen = BTreeSet::new();
        for (n, raw) in text.lines().enumerate() {
            if raw.trim().is_empty() {
                continue;
            }
            let at = Location::at(path).line(n + 1);
            let line: Line = match serde_json::from_str(raw) {
                Ok(line) => line,
                Err(e) => {
                    problems.push(DataError::malformed(at, "JSON", e));
                    continue;
                }
            };
            let key = match (line.episode_index, line.file_path) {
                (Some(i), None) => EpisodeKey::Index(i),
                (None, Some(p)) => EpisodeKey::Name(p),
                (a, b) => {
                    problems.push(DataError::invalid(
                        at.field("episode_index"),
                        "exactly one of `episode_index` and `file_path`",
                        format!("episode_index {a:?}, file_path {b:?}"),
                    ));
                    continue;
                }
            };
            let at = at.episode(key.clone());
            let line_problems = validate_subtasks(&at, &line.subtasks);
            if !seen.insert(key.clone()) {
                problems.push(DataError::invalid(
                    at,
                    "one line per episode",
                    "a second line for this episode",
                ));
            } else if line_problems.is_empty() {
                sidecar.episodes.insert(key, line.subtasks);
            } else {
                sidecar.rejected.insert(key, line.subtasks);
            }
            problems.extend(line_problems);
        }
        (sidecar, problems)
    }

    pub fn get(&self, key: &EpisodeKey) -> Option<&[Subtask]> {
        self.episodes.get(key).map(Vec::as_slice)
    }

    pub fn episodes(&self) -> impl Iterator<Item = (&EpisodeKey, &[Subtask])> {
        self.episodes.iter().map(|(k, v)| (k, v.as_slice()))
    }

    /// Checks the episode's sub-tasks against its real length (the sidecar alone cannot know it).
    pub fn check_episode(&self, key: &EpisodeKey, frames: usize) -> Vec<DataError> {
        let Some(subtasks) = self.episodes.get(key).or(self.rejected.get(key)) else {
            return vec![DataError::invalid(
                Location::at(&self.path).episode(key.clone()),
                "a line for every episode of the dataset",
                "no line",
            )];
        };
        subtasks
            .iter()
            .enumerate()
            .filter(|(_, s)| s.end_frame > frames)
            .map(|(j, s)| {
                DataError::invalid(
                    Location::at(&self.path)
                        .episode(key.clone())
                        .field(format!("subtasks[{j}].end_frame")),
                    format!("end_frame <= {frames} (the episode's frame count)"),
                    s.end_frame.to_string(),
                )
            })
            .collect()
    }
}

/// Structural rules a line must satisfy on its own: non-empty ranges in increasing order that do
/// not overlap, finite targets and positive durations.
fn validate_subtasks(at: &Location, subtasks: &[Subtask]) -> Vec<DataError> {
    let mut problems = Vec::new();
    let field = |j: usize, name: &str| at.clone().field(format!("subtasks[{j}].{name}"));
    if subtasks.is_empty() {
        problems.push(DataError::invalid(
            at.clone().field("subtasks"),
            "at least one sub-task",
            "[]",
        ));
    }
    for (j, s) in subtasks.iter().enumerate() {
        if s.start_frame >= s.end_frame {
            problems.push(DataError::invalid(
                field(j, "end_frame"),
                format!("end_frame > start_frame ({})", s.start_frame),
                s.end_frame.to_string(),
            ));
        }
        if s.description.trim().is_empty() {
            problems.push(DataError::invalid(
                field(j, "description"),
                "a non-empty description",
                format!("{:?}", s.description),
            ));
        }
        if let Some(target) = &s.target {
            let finite = target.center.iter().all(|v| v.is_finite())
                && target
                    .size
                    .is_none_or(|size| size.iter().all(|v| v.is_finite() && *v >= 0.0));
            if !finite {
                problems.push(DataError::invalid(
                    field(j, "target"),
                    "finite centre and non-negative finite size",
                    format!("{target:?}"),
                ));
            }
        }
        if let Some(d) = s.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            problems.push(DataError::invalid(
                field(j, "duration_s"),
                "a positive number of seconds",
                d.to_string(),
            ));
        }
        if j > 0 {
            let prev = &subtasks[j - 1];
            if s.start_frame < prev.start_frame {
                problems.push(DataError::invalid(
                    field(j, "start_frame"),
                    format!(
                        "sub-tasks in frame order (after start_frame {})",
                        prev.start_frame
                    ),
                    s.start_frame.to_string(),
                ));
            } else if s.start_frame < prev.end_frame {
                problems.push(DataError::invalid(
                    field(j, "start_frame"),
                    format!(
                        "no overlap with subtasks[{}] ({}..{})",
                        j - 1,
                        prev.start_frame,
                        prev.end_frame
                    ),
                    s.start_frame.to_string(),
                ));
            }
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> (SubtaskSidecar, Vec<String>) {
        let (s, p) = SubtaskSidecar::parse(Path::new("meta/subtasks.jsonl"), text);
        (s, p.iter().map(|e| e.to_string()).collect())
    }

    #[test]
    fn reads_both_keyings() {
        let (s, p) = parse(concat!(
            r#"{"episode_index": 0, "subtasks": [{"start_frame": 0, "end_frame": 42, "description": "pick up the cup", "target": {"center": [0.1, 0.2, 0.3], "size": null}, "duration_s": 2.8}]}"#,
            "\n\n",
            r#"{"file_path": "/r2d2/success/ep1/trajectory.h5", "subtasks": [{"start_frame": 0, "end_frame": 15, "description": "open the drawer", "target": {"center": [0, 0, 0], "size": [0.1, 0.1, 0.1]}}]}"#,
        ));
        assert!(p.is_empty(), "{p:?}");
        let a = &s.get(&EpisodeKey::Index(0)).unwrap()[0];
        assert_eq!(a.duration(15.0), 2.8);
        assert_eq!(a.target.as_ref().unwrap().size, None);
        let key = EpisodeKey::Name("/r2d2/success/ep1/trajectory.h5".into());
        let b = &s.get(&key).unwrap()[0];
        assert_eq!(b.duration(15.0), 1.0);
        assert_eq!(b.target.as_ref().unwrap().size, Some([0.1, 0.1, 0.1]));
    }

    #[test]
    fn reports_every_bad_line_with_its_place() {
        let (s, p) = parse(concat!(
            // 1: overlap of the second with the first
            r#"{"episode_index": 0, "subtasks": [{"start_frame": 0, "end_frame": 10, "description": "a"}, {"start_frame": 8, "end_frame": 20, "description": "b"}]}"#,
            "\n",
            // 2: out of order and an empty range
            r#"{"episode_index": 1, "subtasks": [{"start_frame": 10, "end_frame": 20, "description": "a"}, {"start_frame": 5, "end_frame": 5, "description": "b"}]}"#,
            "\n",
            // 3: malformed JSON
            r#"{"episode_index": 2, "subtasks": [{"start_frame": 0,"#,
            "\n",
            // 4: NaN cannot be written in JSON, but a negative size and duration can
            r#"{"episode_index": 3, "subtasks": [{"start_frame": 0, "end_frame": 4, "description": "a", "target": {"center": [0, 0, 0], "size": [-1, 0, 0]}, "duration_s": 0}]}"#,
            "\n",
            // 5: both keys
            r#"{"episode_index": 4, "file_path": "x", "subtasks": []}"#,
            "\n",
            // 6: duplicate of a good line, 7: the good line
            r#"{"episode_index": 5, "subtasks": [{"start_frame": 0, "end_frame": 4, "description": "a"}]}"#,
            "\n",
            r#"{"episode_index": 5, "subtasks": [{"start_frame": 0, "end_frame": 4, "description": "a"}]}"#,
        ));
        let expect = [
            "line 1, field `subtasks[1].start_frame`: expected no overlap with subtasks[0] (0..10), found 8",
            "line 2, field `subtasks[1].end_frame`: expected end_frame > start_frame (5), found 5",
            "line 2, field `subtasks[1].start_frame`: expected sub-tasks in frame order",
            "line 3: malformed JSON",
            "line 4, field `subtasks[0].target`",
            "line 4, field `subtasks[0].duration_s`",
            "line 5, field `episode_index`: expected exactly one of",
            "line 7: expected one line per episode",
        ];
        assert_eq!(p.len(), expect.len(), "{p:#?}");
        for (msg, want) in p.iter().zip(expect) {
            assert!(msg.contains(want), "{msg:?} should contain {want:?}");
        }
        // Only the clean episode survives.
        assert_eq!(s.episodes().count(), 1);
    }

    #[test]
    fn checks_ranges_against_the_episode_length() {
        let (s, _) = parse(
            r#"{"episode_index": 0, "subtasks": [{"start_frame": 0, "end_frame": 10, "description": "a"}, {"start_frame": 10, "end_frame": 31, "description": "b"}]}"#,
        );
        assert!(s.check_episode(&EpisodeKey::Index(0), 31).is_empty());
        let p = s.check_episode(&EpisodeKey::Index(0), 30);
        assert_eq!(p.len(), 1);
        assert!(
            p[0].to_string()
                .ends_with("episode 0, field `subtasks[1].end_frame`: expected end_frame <= 30 (the episode's frame count), found 31")
        );
        assert!(
            s.check_episode(&EpisodeKey::Index(9), 30)[0]
                .to_string()
                .contains("no line")
        );
    }
}
