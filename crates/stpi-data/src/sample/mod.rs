//! Assembly of one training sample from an episode and its sub-tasks, exactly as SPEC §5.2
//! says; pixels are left to the loader so that `stpi-data sample` can show targets cheaply.

use serde::Serialize;

use crate::actions::{ACTION_REAL_DIM, ActionChunk};
use crate::episode::Episode;
use crate::error::{DataError, EpisodeKey, Location, Result};
use crate::sidecar::{Subtask, Target};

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
}

/// The sub-task containing frame `t`, as an index into `subtasks`.
pub fn current_subtask(subtasks: &[Subtask], t: usize) -> Option<usize> {
    subtasks.iter().position(|s| s.contains(t))
}

/// Frames that can be a sample's current frame: those covered by a sub-task (frames between
/// sub-tasks have no c(t) and so no targets).
pub fn sample_frames(subtasks: &[Subtask]) -> impl Iterator<Item = usize> + '_ {
    subtasks.iter().flat_map(|s| s.start_frame..s.end_frame)
}

/// Builds the sample for frame `t`. The sub-tasks are the episode's validated sidecar line.
pub fn assemble(
    episode: &Episode,
    subtasks: &[Subtask],
    t: usize,
    config: &SampleConfig,
) -> Result<Sample> {
    config.validate()?;
    let at = || {
        Location::at(&episode.source)
            .episode(episode.key.clone())
            .frame(t)
    };
    if t >= episode.len() {
        return Err(DataError::invalid(
            at(),
            format!("a frame below {}", episode.len()),
            t.to_string(),
        ));
    }
    let c = current_subtask(subtasks, t).ok_or_else(|| {
        DataError::invalid(
            at().field("subtasks"),
            "a sub-task covering the frame",
            "none",
        )
    })?;

    let window_frames = config.window_frames(t);
    let now = episode.timestamps[t];
    let timestamps = window_frames
        .iter()
        .map(|&f| (episode.timestamps[f] - now) as f32)
        .collect();

    let prompts = (0..config.prompts)
        .map(|k| match subtasks.get(c + k) {
            None => PromptTarget::padding(),
            Some(s) => {
                let full = s.duration(episode.fps);
                let duration = match k {
                    // Elapsed time is read from the timestamps, not frame counts, because STAR's
                    // fast/medium/slow demonstrations change the time per frame.
                    0 => (full - (now - episode.timestamps[s.start_frame])).max(0.0),
                    _ => full,
                };
                PromptTarget::new(&s.description, s.target.as_ref(), Some(duration))
            }
        })
        .collect();

    let actions = match episode.has_actions() {
        true => ActionChunk::build(
            episode,
            t,
            subtasks[c].end_frame,
            config.horizon,
            config.action_dim,
        ),
        false => ActionChunk::empty(config.horizon, config.action_dim),
    };

    Ok(Sample {
        episode: episode.key.clone(),
        frame: t,
        // Kept verbatim: STAR's fast/medium/slow descriptor is part of what the model reads.
        instruction: episode.instruction.clone(),
        window_frames,
        timestamps,
        prompts,
        actions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::tests::straight_line_episode;
    use std::path::Path;

    fn subtasks() -> Vec<Subtask> {
        let text = concat!(
            r#"{"episode_index": 0, "subtasks": ["#,
            r#"{"start_frame": 0, "end_frame": 4, "description": "reach the cup", "target": {"center": [0.1, 0.2, 0.3], "size": [0.05, 0.05, 0.1]}},"#,
            r#"{"start_frame": 4, "end_frame": 7, "description": "lift it", "target": {"center": [0.1, 0.2, 0.5], "size": null}, "duration_s": 0.6},"#,
            r#"{"start_frame": 8, "end_frame": 10, "description": "put it down"}"#,
            "]}"
        );
        let (s, p) = crate::sidecar::SubtaskSidecar::parse(Path::new("s.jsonl"), text);
        assert!(p.is_empty(), "{p:?}");
        s.get(&EpisodeKey::Index(0)).unwrap().to_vec()
    }

    fn config() -> SampleConfig {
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
    fn sample_in_the_second_sub_task() {
        let ep = straight_line_episode();
        let s = assemble(&ep, &subtasks(), 5, &config()).unwrap();
        assert_eq!(s.window_frames, [0, 1, 3, 5]);
        let want_t = [-0.5, -0.4, -0.2, 0.0];
        for (got, want) in s.timestamps.iter().zip(want_t) {
            assert!((got - want).abs() < 1e-6, "{:?}", s.timestamps);
        }
        assert_eq!(s.instruction, "move the cup slowly");

        // k = 1: "lift it", 0.6 s long, 0.1 s elapsed at frame 5 → 0.5 s remaining;
        // point target → size dims masked.
        let p = &s.prompts[0];
        assert_eq!(p.description, "lift it");
        assert!((p.duration_s - 0.5).abs() < 1e-6);
        assert_eq!(p.spatial_mask, [true, true, true, false, false, false]);
        assert_eq!(p.spatial[2], 0.5);
        // k = 2: "put it down", no duration → (10 − 8)/10 fps = 0.2 s; no target → all masked.
        let p = &s.prompts[1];
        assert_eq!(p.description, "put it down");
        assert!((p.duration_s - 0.2).abs() < 1e-6);
        assert!(p.duration_mask);
        assert_eq!(p.spatial_mask, [false; 6]);
        // k = 3: past the last sub-task.
        assert_eq!(s.prompts[2], PromptTarget::padding());

        // Steps 5 and 6 lie in "lift it" (end 7); 7 and 8 are past it.
        assert_eq!(s.actions.step_mask, [true, true, false, false]);
    }

    #[test]
    fn first_sub_task_has_full_box_and_remaining_time() {
        let ep = straight_line_episode();
        let s = assemble(&ep, &subtasks(), 1, &config()).unwrap();
        let p = &s.prompts[0];
        // (4 − 0)/10 = 0.4 s, 0.1 s elapsed.
        assert!((p.duration_s - 0.3).abs() < 1e-6);
        assert_eq!(p.spatial, [0.1, 0.2, 0.3, 0.05, 0.05, 0.1]);
        assert_eq!(p.spatial_mask, [true; 6]);
        assert_eq!(s.prompts[1].description, "lift it");
        assert!((s.prompts[1].duration_s - 0.6).abs() < 1e-6);
        assert_eq!(s.prompts[2].description, "put it down");
        assert_eq!(s.actions.step_mask, [true, true, true, false]);
    }

    #[test]
    fn uncovered_and_out_of_range_frames_are_errors() {
        let ep = straight_line_episode();
        let e = assemble(&ep, &subtasks(), 7, &config()).unwrap_err();
        assert!(e.to_string().contains("frame 7, field `subtasks`"), "{e}");
        let e = assemble(&ep, &subtasks(), 10, &config()).unwrap_err();
        assert!(e.to_string().contains("expected a frame below 10"), "{e}");
        assert_eq!(sample_frames(&subtasks()).count(), 9);
    }

    #[test]
    fn episodes_without_poses_have_masked_actions() {
        let mut ep = straight_line_episode();
        ep.ee_poses.clear();
        ep.gripper.clear();
        let s = assemble(&ep, &subtasks(), 1, &config()).unwrap();
        assert_eq!(s.actions.step_mask, [false; 4]);
        assert_eq!(s.actions.dim_mask.iter().filter(|m| **m).count(), 8);
    }

    #[test]
    fn config_rejects_degenerate_shapes() {
        let mut c = config();
        c.action_dim = 7;
        assert!(c.validate().unwrap_err().to_string().contains("action_dim"));
        assert!(SampleConfig::paper().validate().is_ok());
    }
}
