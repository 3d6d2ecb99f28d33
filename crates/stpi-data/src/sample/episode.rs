//! Samples of robot episodes (LeRobot, RLDS): a sample per frame covered by a sub-task, its
//! prompts the current sub-task c(t) and the K − 1 after it, its actions the chunk from t to
//! the end of c(t) (SPEC §5.2).

use super::{PromptTarget, Sample, SampleConfig};
use crate::actions::ActionChunk;
use crate::episode::Episode;
use crate::error::{DataError, Location, Result};
use crate::sidecar::Subtask;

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

    let (window_frames, timestamps) = config.window(&episode.timestamps, t);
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
        prompts: prompts(episode, subtasks, c, t, config.prompts),
        actions,
        state: episode.state.get(t).cloned().unwrap_or_default(),
    })
}

/// The K prompts of frame `t`, whose sub-task is `subtasks[c]`: remaining time for k = 1,
/// full durations after it, padding past the last sub-task.
fn prompts(
    episode: &Episode,
    subtasks: &[Subtask],
    c: usize,
    t: usize,
    count: usize,
) -> Vec<PromptTarget> {
    let now = episode.timestamps[t];
    (0..count)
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
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::tests::straight_line_episode;
    use crate::error::EpisodeKey;
    use crate::sample::tests::config;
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

        assert_eq!(s.state, ep.state[5]);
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
}
