//! Training samples exactly as SPEC §5.2 says, for every source: which frames make samples,
//! the observation window and its timestamps, the prompt targets and the action chunk. Readers
//! hand over episodes and scenes; everything a sample holds is decided here. Pixels are left to
//! the loader so that `stpi-data sample` can show targets cheaply.
//!
//! - [`episode`]: robot episodes (LeRobot, RLDS) with their sub-tasks;
//! - [`scene`]: ScanNet scenes with a ScanRefer description (grounding, no actions).

pub mod episode;
pub mod scene;

use serde::Serialize;

use crate::actions::{ACTION_REAL_DIM, ActionChunk};
use crate::error::{DataError, EpisodeKey, Location, Result};
use crate::sidecar::Target;

pub use episode::{assemble, current_subtask, sample_frames};
pub use scene::{assemble_scene, grounding_index};

/// The shape of a sample (SPEC §1 symbols).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, Serialize)]
pub struct SampleConfig {
    /// W: frames in the observation window, oldest … current.
    pub window: usize,
    /// Frames between consecutive window frames.
    pub stride: usize,
    /// K: sub-task prompts planned at once.
    pub prompts: usize,
    /// H: action steps per chunk.
    pub horizon: usize,
    /// Padded action width (π0.5: 32).
    pub action_dim: usize,
}

impl SampleConfig {
    pub fn paper() -> Self {
        SampleConfig {
            window: 4,
            stride: 1,
            prompts: 3,
            horizon: 16,
            action_dim: 32,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, expected: String, found: usize| {
            Err(DataError::invalid(
                Location::at("<sample config>").field(field),
                expected,
                found.to_string(),
            ))
        };
        if self.window == 0 {
            return bad("window", "at least 1 frame".into(), self.window);
        }
        if self.stride == 0 {
            return bad("stride", "at least 1".into(), self.stride);
        }
        if self.prompts == 0 {
            return bad("prompts", "at least 1".into(), self.prompts);
        }
        if self.action_dim < ACTION_REAL_DIM {
            return bad(
                "action_dim",
                format!("at least {ACTION_REAL_DIM}"),
                self.action_dim,
            );
        }
        Ok(())
    }

    /// Window frame indices for current frame `t`: t − (W−1−i)·stride, clamped at 0 (SPEC §5.2).
    pub fn window_frames(&self, t: usize) -> Vec<usize> {
        (0..self.window)
            .map(|i| t.saturating_sub((self.window - 1 - i) * self.stride))
            .collect()
    }

    /// The window of current frame `t` and each window frame's time relative to `t`'s (≤ 0),
    /// read from the frames' own `timestamps`: frame counts would be wrong where the time per
    /// frame changes (STAR's speeds, ScanNet's skipped frames).
    fn window(&self, timestamps: &[f64], t: usize) -> (Vec<usize>, Vec<f32>) {
        let frames = self.window_frames(t);
        let now = timestamps[t];
        let times = frames
            .iter()
            .map(|&f| (timestamps[f] - now) as f32)
            .collect();
        (frames, times)
    }
}

/// Targets of prompt k.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PromptTarget {
    /// False past the last sub-task: every other field is then zero/empty and every mask false.
    pub valid: bool,
    pub description: String,
    /// [cx, cy, cz, sx, sy, sz] in metres.
    pub spatial: [f32; 6],
    /// Per dimension of `spatial`; size dims are false for point targets.
    pub spatial_mask: [bool; 6],
    /// Seconds: remaining from the current frame for k = 1, full duration for k > 1.
    pub duration_s: f32,
    pub duration_mask: bool,
}

impl PromptTarget {
    pub fn padding() -> Self {
        PromptTarget {
            valid: false,
            description: String::new(),
            spatial: [0.0; 6],
            spatial_mask: [false; 6],
            duration_s: 0.0,
            duration_mask: false,
        }
    }

    pub fn new(description: &str, target: Option<&Target>, duration_s: Option<f64>) -> Self {
        let mut p = PromptTarget {
            valid: true,
            description: description.to_string(),
            duration_s: duration_s.unwrap_or(0.0) as f32,
            duration_mask: duration_s.is_some(),
            ..Self::padding()
        };
        if let Some(target) = target {
            let size = target.size.unwrap_or_default();
            for (dst, src) in p.spatial.iter_mut().zip(target.center.iter().chain(&size)) {
                *dst = *src as f32;
            }
            let has_size = target.size.is_some();
            p.spatial_mask = [true, true, true, has_size, has_size, has_size];
        }
        p
    }
}

/// Everything the model is trained on for one (episode, frame), minus the pixels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sample {
    pub episode: EpisodeKey,
    /// The current frame as the dataset numbers it, for reports: the episode's frame index
    /// (LeRobot, RLDS) or the SensReader frame number that names the export's files (ScanNet).
    pub frame: usize,
    pub instruction: String,
    /// [W] positions in the episode's frame lists, oldest → current: what the loader decodes.
    /// The last is `frame` except for ScanNet, whose episode keeps only finite-pose frames.
    pub window_frames: Vec<usize>,
    /// [W] seconds relative to the current frame (≤ 0).
    pub timestamps: Vec<f32>,
    /// [K]
    pub prompts: Vec<PromptTarget>,
    pub actions: ActionChunk,
    /// The robot's proprioceptive state at the current frame, raw (`crate::state`); empty where
    /// the source reads none (ScanNet has no robot).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub state: Vec<f64>,
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// W = 4 at stride 2, K = 3, H = 4: shared by the assembly tests of every source.
    pub(crate) fn config() -> SampleConfig {
        SampleConfig {
            window: 4,
            stride: 2,
            prompts: 3,
            horizon: 4,
            action_dim: 32,
        }
    }

    #[test]
    fn window_is_strided_and_clamped_at_zero() {
        assert_eq!(config().window_frames(5), [0, 1, 3, 5]);
        assert_eq!(config().window_frames(9), [3, 5, 7, 9]);
    }

    #[test]
    fn config_rejects_degenerate_shapes() {
        let mut c = config();
        c.action_dim = 7;
        assert!(c.validate().unwrap_err().to_string().contains("action_dim"));
        assert!(SampleConfig::paper().validate().is_ok());
    }
}
