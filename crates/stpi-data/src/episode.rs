//! One recorded episode as every reader hands it on: per-frame timestamps, end-effector poses
//! and gripper values in the robot base frame, and the camera views as still-encoded media, so
//! that building a sample decodes only the frames it uses.

use std::path::PathBuf;

use crate::depth::DepthEncoding;
use crate::error::{DataError, EpisodeKey, Location};
use crate::geometry::{Mat3, Vec3};

/// An end-effector pose in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: Vec3,
    pub rotation: Mat3,
}

/// Where the pixels of one camera view live.
#[derive(Debug, Clone)]
pub enum FrameSource {
    /// One JPEG or PNG byte string per frame (RLDS images, LeRobot `image` features).
    Encoded(Vec<Vec<u8>>),
    /// One image file per frame (ScanNet's SensReader export).
    Files(Vec<PathBuf>),
    /// Frames of an MP4 file at the given presentation times in seconds (LeRobot `video`
    /// features; in v3.0 many episodes share a file, so times include the episode's offset).
    Video { path: PathBuf, times: Vec<f64> },
}

impl FrameSource {
    pub fn len(&self) -> usize {
        match self {
            FrameSource::Encoded(v) => v.len(),
            FrameSource::Files(v) => v.len(),
            FrameSource::Video { times, .. } => times.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Depth taken with a view's colour frames, one per frame, and how its values map to metres.
/// Resolution and intrinsics may differ from the colour frames (ScanNet: 640×480 depth beside
/// 1296×968 colour), so they are handed out as they are, not resampled.
#[derive(Debug, Clone)]
pub struct DepthSource {
    pub frames: FrameSource,
    pub encoding: DepthEncoding,
}

#[derive(Debug, Clone)]
pub struct View {
    /// The dataset's own name for the camera (`observation/wrist_image_left`, `color`, …).
    pub name: String,
    pub frames: FrameSource,
    /// Depth for this camera, where the dataset records it.
    pub depth: Option<DepthSource>,
}

#[derive(Debug, Clone)]
pub struct Episode {
    pub key: EpisodeKey,
    /// The file or folder it was read from, for error messages.
    pub source: PathBuf,
    pub instruction: String,
    /// Nominal frame rate, used for default sub-task durations (SPEC §5.1).
    pub fps: f64,
    /// Seconds from the episode start, one per frame.
    pub timestamps: Vec<f64>,
    /// One per frame, or empty for data without a robot (ScanNet).
    pub ee_poses: Vec<Pose>,
    /// Gripper value in [0, 1] as the dataset records it, one per frame (or empty with `ee_poses`).
    pub gripper: Vec<f64>,
    /// The proprioceptive state vector of each frame (`crate::state`), all of one width, or
    /// empty where the source reads no state (ScanNet, or no `features.state`).
    pub state: Vec<Vec<f64>>,
    pub views: Vec<View>,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.timestamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.timestamps.is_empty()
    }

    pub fn has_actions(&self) -> bool {
        !self.ee_poses.is_empty()
    }

    /// The episode, or its first problem as [`Episode::validate`] finds them: what readers
    /// hand on when a caller does not need every problem listed.
    pub fn validated(self) -> Result<Self, DataError> {
        match self.validate().into_iter().next() {
            Some(first) => Err(first),
            None => Ok(self),
        }
    }

    fn at(&self) -> Location {
        Location::at(&self.source).episode(self.key.clone())
    }

    /// Every problem with the episode's per-frame data: mismatched lengths, non-finite or
    /// decreasing timestamps, non-finite poses or gripper values, a non-positive fps.
    pub fn validate(&self) -> Vec<DataError> {
        let mut errors = Vec::new();
        let n = self.len();
        if !(self.fps.is_finite() && self.fps > 0.0) {
            errors.push(DataError::invalid(
                self.at().field("fps"),
                "a positive frame rate",
                self.fps.to_string(),
            ));
        }
        if n == 0 {
            errors.push(DataError::invalid(
                self.at().field("timestamps"),
                "at least one frame",
                "0 frames",
            ));
        }
        for (field, len) in [
            ("ee_poses", self.ee_poses.len()),
            ("gripper", self.gripper.len()),
        ] {
            if len != n && !(len == 0 && self.ee_poses.is_empty() && self.gripper.is_empty()) {
                errors.push(DataError::invalid(
                    self.at().field(field),
                    format!("{n} values (one per frame)"),
                    format!("{len}"),
                ));
            }
        }
        if !self.state.is_empty() && self.state.len() != n {
            errors.push(DataError::invalid(
                self.at().field("state"),
                format!("{n} values (one per frame)"),
                self.state.len().to_string(),
            ));
        }
        for view in &self.views {
            let depth = view.depth.as_ref().map(|d| d.frames.len());
            for (field, len) in [
                (view.name.clone(), Some(view.frames.len())),
                (format!("{} depth", view.name), depth),
            ] {
                if let Some(len) = len.filter(|&len| len != n) {
                    errors.push(DataError::invalid(
                        self.at().field(field),
                        format!("{n} frames"),
                        format!("{len}"),
                    ));
                }
            }
        }
        errors.extend(self.value_errors());
        errors
    }

    /// Non-finite or decreasing timestamps, non-finite poses, gripper and state values.
    fn value_errors(&self) -> Vec<DataError> {
        let mut errors = Vec::new();
        for (i, w) in self.timestamps.windows(2).enumerate() {
            if w[1].is_nan() || w[1] < w[0] {
                errors.push(DataError::invalid(
                    self.at().frame(i + 1).field("timestamp"),
                    format!("a finite timestamp >= {}", w[0]),
                    w[1].to_string(),
                ));
            }
        }
        if let Some(&t0) = self.timestamps.first()
            && !t0.is_finite()
        {
            errors.push(DataError::invalid(
                self.at().frame(0).field("timestamp"),
                "a finite timestamp",
                t0.to_string(),
            ));
        }
        for (i, pose) in self.ee_poses.iter().enumerate() {
            let finite = pose.position.iter().all(|v| v.is_finite())
                && pose.rotation.iter().flatten().all(|v| v.is_finite());
            if !finite {
                errors.push(DataError::invalid(
                    self.at().frame(i).field("ee_pose"),
                    "finite values",
                    format!("{:?}", pose.position),
                ));
            }
        }
        for (i, g) in self.gripper.iter().enumerate() {
            if !g.is_finite() {
                errors.push(DataError::invalid(
                    self.at().frame(i).field("gripper"),
                    "a finite value",
                    g.to_string(),
                ));
            }
        }
        for (i, state) in self.state.iter().enumerate() {
            if !state.iter().all(|v| v.is_finite()) {
                errors.push(DataError::invalid(
                    self.at().frame(i).field("state"),
                    "finite values",
                    format!("{state:?}"),
                ));
            }
        }
        errors
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::rotation_from_extrinsic_xyz;

    /// A 10-frame, 10 Hz episode moving 1 cm along x per frame and yawing 0.1 rad per frame,
    /// gripper closing linearly. Shared by the sample-assembly tests.
    pub(crate) fn straight_line_episode() -> Episode {
        let n = 10;
        Episode {
            key: EpisodeKey::Index(0),
            source: PathBuf::from("memory"),
            instruction: "move the cup slowly".into(),
            fps: 10.0,
            timestamps: (0..n).map(|i| i as f64 * 0.1).collect(),
            ee_poses: (0..n)
                .map(|i| Pose {
                    position: [0.01 * i as f64, 0.0, 0.5],
                    rotation: rotation_from_extrinsic_xyz(0.0, 0.0, 0.1 * i as f64),
                })
                .collect(),
            gripper: (0..n).map(|i| i as f64 / (n - 1) as f64).collect(),
            state: (0..n).map(|i| vec![0.1 * i as f64, -0.2]).collect(),
            views: vec![View {
                name: "cam".into(),
                frames: FrameSource::Encoded(vec![Vec::new(); n]),
                depth: None,
            }],
        }
    }

    #[test]
    fn a_clean_episode_validates() {
        assert!(straight_line_episode().validate().is_empty());
    }

    #[test]
    fn validation_reports_every_problem_with_its_frame() {
        let mut ep = straight_line_episode();
        ep.ee_poses[3].position[1] = f64::NAN;
        ep.gripper[5] = f64::INFINITY;
        ep.state[6][1] = f64::NAN;
        ep.timestamps[7] = 0.0;
        ep.views[0].frames = FrameSource::Encoded(vec![Vec::new(); 9]);
        ep.views[0].depth = Some(DepthSource {
            frames: FrameSource::Encoded(vec![Vec::new(); 11]),
            encoding: DepthEncoding::Units { per_metre: 1000.0 },
        });
        let msgs: Vec<String> = ep.validate().iter().map(|e| e.to_string()).collect();
        assert_eq!(msgs.len(), 6, "{msgs:#?}");
        assert!(msgs.iter().any(|m| m.contains("frame 6, field `state`")));
        assert!(
            msgs.iter()
                .any(|m| m.contains("field `cam depth`: expected 10 frames, found 11"))
        );
        assert!(msgs.iter().any(|m| m.contains("frame 3, field `ee_pose`")));
        assert!(msgs.iter().any(|m| m.contains("frame 5, field `gripper`")));
        assert!(
            msgs.iter()
                .any(|m| m.contains("frame 7, field `timestamp`"))
        );
        assert!(
            msgs.iter()
                .any(|m| m.contains("field `cam`: expected 10 frames"))
        );
    }
}
