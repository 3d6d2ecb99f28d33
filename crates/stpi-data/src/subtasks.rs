//! Where an episode source's sub-tasks come from, set per source by `subtasks` in the data
//! config. One rule for every command:
//!
//! - `subtasks = "sidecar"` (the default): the sub-task sidecar (`sidecar`, default
//!   `<path>/meta/subtasks.jsonl`, SPEC §5.1) must exist; without it `sample`, `stats`,
//!   training and `check --config` fail, naming the file.
//! - `subtasks = "episode"`: no sidecar is read. Each episode is one sub-task, described by the
//!   episode's task text, with no spatial target (the spatial loss is masked) and the episode's
//!   remaining time as its duration. This is how a LeRobot dataset without sub-task
//!   annotations is fine-tuned on.
//! - `check` on a bare dataset (no config to say) uses the sidecar where the file exists, else
//!   `"episode"`, and says which in a note; it exits 0 either way.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::error::{DataError, Location, Result};
use crate::sidecar::{Subtask, SubtaskSidecar};

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SubtaskMode {
    #[default]
    Sidecar,
    Episode,
}

impl SubtaskMode {
    /// What the mode means, for `check`'s and `sample`'s notes.
    pub fn describe(self) -> &'static str {
        match self {
            SubtaskMode::Sidecar => "sub-tasks from the sidecar (subtasks = \"sidecar\")",
            SubtaskMode::Episode => {
                "one sub-task per episode (subtasks = \"episode\"): the episode's task as \
                 description, no spatial target (masked), the episode's remaining time as \
                 duration"
            }
        }
    }
}

/// The error for a sidecar that `subtasks = "sidecar"` requires and that is not there.
pub fn missing_sidecar(path: &Path) -> DataError {
    DataError::invalid(
        Location::at(path),
        "the sub-task sidecar that `subtasks = \"sidecar\"` (the default) requires; without \
         sub-task annotations set `subtasks = \"episode\"` on the source",
        "no such file",
    )
}

/// Reads the sidecar, failing on its first problem; a missing file is [`missing_sidecar`].
pub fn read_sidecar(path: &Path) -> Result<SubtaskSidecar> {
    if !path.exists() {
        return Err(missing_sidecar(path));
    }
    SubtaskSidecar::read(path)
}

/// The episode as its own single sub-task (`subtasks = "episode"`). Its duration is left to
/// [`Subtask::duration`] (frames / fps), so prompt 1 reads the episode's remaining time.
pub fn whole_episode(episode: &Episode) -> Result<Vec<Subtask>> {
    if episode.instruction.trim().is_empty() {
        return Err(DataError::invalid(
            Location::at(&episode.source)
                .episode(episode.key.clone())
                .field("task"),
            "a task text to describe the episode's one sub-task (subtasks = \"episode\"); \
             annotate it in a sidecar instead",
            "an empty task",
        ));
    }
    Ok(vec![Subtask {
        start_frame: 0,
        end_frame: episode.len(),
        description: episode.instruction.clone(),
        target: None,
        duration_s: None,
    }])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::tests::straight_line_episode;

    #[test]
    fn an_episode_is_one_untargeted_sub_task_over_all_its_frames() {
        let ep = straight_line_episode();
        let whole = whole_episode(&ep).unwrap();
        assert_eq!(whole.len(), 1);
        assert_eq!((whole[0].start_frame, whole[0].end_frame), (0, 10));
        assert_eq!(whole[0].description, "move the cup slowly");
        assert_eq!(whole[0].target, None);
        assert_eq!(whole[0].duration(ep.fps), 1.0);
    }

    #[test]
    fn an_episode_without_a_task_cannot_describe_its_sub_task() {
        let mut ep = straight_line_episode();
        ep.instruction = " ".into();
        let e = whole_episode(&ep).unwrap_err().to_string();
        assert!(e.contains("memory, episode 0, field `task`"), "{e}");
        assert!(e.contains("annotate it in a sidecar instead"), "{e}");
    }

    #[test]
    fn a_missing_sidecar_says_how_to_do_without() {
        let e = read_sidecar(Path::new("/nonexistent/meta/subtasks.jsonl"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("/nonexistent/meta/subtasks.jsonl: expected the sub-task sidecar"),
            "{e}"
        );
        assert!(e.contains("set `subtasks = \"episode\"`"), "{e}");
    }
}
