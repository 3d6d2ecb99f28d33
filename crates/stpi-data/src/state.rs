//! The robot's proprioceptive state as π0.5 reads it (SPEC §3.5): which values make the state
//! vector of a source, and the discrete text form openpi's `PaligemmaTokenizer.tokenize` writes
//! into the prefix, `"Task: {instruction}, State: {b_1 … b_n};\nAction: "`, so that imported
//! π0.5 weights see the exact text they were trained on.

use serde::{Deserialize, Serialize};

use crate::config::Normalization;
use crate::normalize::DimStats;

/// Which proprioceptive values a source hands on, the gripper last in both.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateKind {
    /// Joint positions, then the measured gripper (π0.5's DROID state).
    Joints,
    /// End-effector pose as recorded (x, y, z, roll, pitch, yaw), then the measured gripper.
    EePose,
}

impl StateKind {
    /// The name a config writes.
    pub fn name(self) -> &'static str {
        match self {
            StateKind::Joints => "joints",
            StateKind::EePose => "ee_pose",
        }
    }
}

/// `[data.sources.state]`: what a robot source hands on as its state, `values` then `gripper`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateConfig {
    pub kind: StateKind,
    /// The non-gripper values. LeRobot: a feature reference as for the roles
    /// (`"observation.state[0:7]"`; left out: DROID's `observation.state.joint_position`, or
    /// elements named `joint…`, for `joints`; the `ee_pose` role for `ee_pose`). RLDS: a feature
    /// key (left out: `steps/observation/joint_position`, or the pose key for `ee_pose`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<String>,
    /// The measured gripper, one value. LeRobot left out: DROID's
    /// `observation.state.gripper_position`, else the `gripper` role; RLDS left out:
    /// `steps/observation/gripper_position`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper: Option<String>,
}

/// Bins per state dimension over [−1, 1].
pub const STATE_BINS: i32 = 256;

/// openpi's `np.digitize(x, np.linspace(-1, 1, 257)[:-1]) - 1`. The bin edges −1 + i/128 are
/// exact in f64, so the bin is the floor of (x + 1)·128, and it is kept unclamped below: a
/// value under −1 (below q01) is written as `-1`, as openpi writes it. numpy sorts NaN above
/// every edge, hence the last bin.
pub fn discretize(x: f64) -> i32 {
    if x.is_nan() {
        return STATE_BINS - 1;
    }
    let edges = ((x + 1.0) * f64::from(STATE_BINS / 2)).floor();
    edges.clamp(-1.0, f64::from(STATE_BINS - 1)) as i32
}

/// Python's `str.strip()` whitespace: Rust's `char::is_whitespace` less the four separators
/// U+001C…U+001F that Python also strips.
fn python_space(c: char) -> bool {
    c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c)
}

/// The prompt text of π0.5's discrete state input, byte for byte as openpi builds it: the
/// instruction stripped with `_` and newlines made spaces, then the bins. BOS is not part of it.
pub fn state_prompt(instruction: &str, bins: &[i32]) -> String {
    let cleaned = instruction
        .trim_matches(python_space)
        .replace(['_', '\n'], " ");
    let state: Vec<String> = bins.iter().map(i32::to_string).collect();
    format!("Task: {cleaned}, State: {};\nAction: ", state.join(" "))
}

/// A sample's state as the model reads it under `state = "tokens"`: normalised with the run's
/// statistics, binned, and written into the instruction's text.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StateText {
    pub normalized: Vec<f64>,
    pub bins: Vec<i32>,
    /// The whole instruction text with the state, without BOS.
    pub text: String,
}

impl StateText {
    pub fn new(
        instruction: &str,
        state: &[f64],
        stats: &DimStats,
        normalization: Normalization,
    ) -> Self {
        let normalized = stats.normalize_state(state, normalization);
        let bins: Vec<i32> = normalized.iter().map(|&x| discretize(x)).collect();
        let text = state_prompt(instruction, &bins);
        StateText {
            normalized,
            bins,
            text,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_match_numpy_digitize_at_and_between_edges() {
        // Edges −1, −1 + 1/128, …, 1 − 1/128; digitize − 1 is the index of the last edge ≤ x.
        for (x, bin) in [
            (-1.0, 0),
            (-1.0 - 1e-9, -1),
            (-5.0, -1),
            (-1.0 + 1.0 / 128.0, 1),
            (-1.0 + 1.0 / 128.0 - 1e-12, 0),
            (0.0, 128),
            (-1e-12, 127),
            (1.0 - 1.0 / 128.0, 255),
            (1.0, 255),
            (7.0, 255),
            (f64::NAN, 255),
        ] {
            assert_eq!(discretize(x), bin, "x = {x}");
        }
    }

    #[test]
    fn prompt_is_openpis_text() {
        assert_eq!(
            state_prompt("  pick_up the\ncup \n", &[0, 128, 255, -1]),
            "Task: pick up the cup, State: 0 128 255 -1;\nAction: "
        );
        assert_eq!(
            state_prompt("\u{1f}x\u{1c}", &[]),
            "Task: x, State: ;\nAction: "
        );
    }
}
