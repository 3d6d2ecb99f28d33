//! A LeRobot dataset shaped like most published ones (`datasets/lerobot_v30_generic`: pose and
//! gripper inside the vector `observation.state`, a vector `action`, non-DROID camera names, no
//! sub-task sidecar) is usable: `check` without a config guesses its mapping, `check --config`
//! holds the config to it, and `sample` reads elements of vector features and builds
//! whole-episode sub-tasks.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn generic() -> PathBuf {
    datasets().join("lerobot_v30_generic")
}

fn run(args: &[&str]) -> (Output, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    (out, stdout, stderr)
}

/// A scratch folder for this test process and `name`.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-generic-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(e.file_name());
        match e.path().is_dir() {
            true => copy_dir(&e.path(), &target),
            false => {
                std::fs::copy(e.path(), target).unwrap();
            }
        }
    }
}

/// A data config over `dataset` with the given `[[data.sources]]` lines, horizon 4.
fn config(dir: &Path, dataset: &Path, source_lines: &str) -> PathBuf {
    let path = dir.join("data.toml");
    let text = format!(
        "[model]\npreset = \"paper\"\nframes = 2\nprompts = 2\nhorizon = 4\n\n\
         [data]\nbatch_size = 1\n\n\
         [[data.sources]]\nkind = \"lerobot\"\npath = {:?}\n{source_lines}\n",
        dataset.to_str().unwrap()
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn sample_json(config: &Path, index: usize) -> serde_json::Value {
    let (out, stdout, stderr) = run(&[
        "sample",
        config.to_str().unwrap(),
        "--index",
        &index.to_string(),
        "--json",
    ]);
    assert!(out.status.success(), "{stderr}");
    serde_json::from_str(&stdout).unwrap()
}

/// The gripper value of action step `h` (dimension 6 of SPEC §3.9's action).
fn gripper_action(sample: &serde_json::Value, h: usize) -> f64 {
    sample["actions"]["values"][h * 32 + 6].as_f64().unwrap()
}

#[test]
fn check_without_a_config_guesses_the_mapping_and_passes() {
    let (out, stdout, _) = run(&["check", generic().to_str().unwrap()]);
    assert!(out.status.success(), "{stdout}");
    for line in [
        "2 episodes, 14 frames, 14 samples",
        "subtasks = \"episode\"",
        "ee_pose = \"observation.state[0:6]\"",
        // A command before a measurement (SPEC §3.9's g), found by its name in `names`.
        "gripper = \"action[gripper]\"",
        "views = [\"observation.images.front\", \"observation.images.wrist\"]",
        "note: no sub-task sidecar at",
        "one sub-task per episode",
        "no problems found",
    ] {
        assert!(stdout.contains(line), "{line:?} not in\n{stdout}");
    }
}

/// The fixture with `names` that say nothing about a gripper.
fn without_gripper_names(name: &str) -> (PathBuf, PathBuf) {
    let dir = scratch(name);
    let root = dir.join("dataset");
    copy_dir(&generic(), &root);
    let info_path = root.join("meta/info.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
    info["features"]["action"]["names"] = serde_json::Value::Null;
    info["features"]["observation.state"]["names"] =
        serde_json::json!({"motors": ["x", "y", "z", "roll", "pitch", "yaw", "finger"]});
    std::fs::write(&info_path, info.to_string()).unwrap();
    (dir, root)
}

#[test]
fn check_without_a_config_reports_a_gap_as_what_to_set() {
    let (_, root) = without_gripper_names("gap");
    let (out, stdout, _) = run(&["check", root.to_str().unwrap()]);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains("# gripper = ?"), "{stdout}");
    assert!(
        stdout.contains("to set: `gripper` in [data.sources.features]"),
        "{stdout}"
    );
    assert!(
        stdout.contains(
            "observation.state: float32 of shape [7], names [x, y, z, roll, pitch, yaw, finger]"
        ),
        "{stdout}"
    );
    // The format is still checked: every episode and frame was read.
    assert!(stdout.contains("2 episodes, 14 frames"), "{stdout}");
    assert!(stdout.contains("no problems found"), "{stdout}");
}

#[test]
fn check_with_a_config_makes_every_gap_a_problem() {
    let (dir, root) = without_gripper_names("config-gap");
    // Neither the gripper nor the sub-task mode is set: the first cannot be guessed, the second
    // defaults to the sidecar, which this dataset lacks.
    let unset = config(&dir, &root, "");
    let (out, stdout, _) = run(&["check", "--config", unset.to_str().unwrap()]);
    assert!(!out.status.success(), "{stdout}");
    assert!(stdout.contains("2 problem(s)"), "{stdout}");
    assert!(
        stdout.contains(
            "info.json, field `[data.sources.features] gripper`: expected one float per frame"
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("meta/subtasks.jsonl: expected the sub-task sidecar that `subtasks = \"sidecar\"` (the default) requires"),
        "{stdout}"
    );
    assert!(!stdout.contains("to set:"), "{stdout}");

    // Setting both makes the same dataset pass.
    let set = config(
        &dir,
        &root,
        "subtasks = \"episode\"\n[data.sources.features]\ngripper = \"observation.state[finger]\"",
    );
    let (out, stdout, _) = run(&["check", "--config", set.to_str().unwrap()]);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("gripper = \"observation.state[finger]\""),
        "{stdout}"
    );
}

#[test]
fn sample_needs_the_sidecar_unless_sub_tasks_are_whole_episodes() {
    let dir = scratch("sidecar-rule");
    let sidecar = config(&dir, &generic(), "");
    let (out, _, stderr) = run(&["sample", sidecar.to_str().unwrap(), "--json"]);
    assert!(!out.status.success());
    assert!(
        stderr.contains("lerobot_v30_generic/meta/subtasks.jsonl: expected the sub-task sidecar"),
        "{stderr}"
    );
    assert!(stderr.contains("set `subtasks = \"episode\"`"), "{stderr}");

    let episode = config(&dir, &generic(), "subtasks = \"episode\"");
    let (out, _, stderr) = run(&["sample", episode.to_str().unwrap(), "--index", "10"]);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("note: ") && stderr.contains("one sub-task per episode"),
        "{stderr}"
    );

    // Sample 10 is episode 1 (6 frames at 10 fps), frame 2.
    let s = sample_json(&episode, 10);
    assert_eq!(s["episode"], 1);
    assert_eq!(s["frame"], 2);
    let task = "pick up the red block and place it in the bowl slowly";
    assert_eq!(s["instruction"], task);
    let p = &s["prompts"][0];
    assert_eq!(p["description"], task);
    assert_eq!(
        p["spatial_mask"],
        serde_json::json!([false, false, false, false, false, false])
    );
    // 0.6 s long, 0.2 s gone.
    assert!(
        (p["duration_s"].as_f64().unwrap() - 0.4).abs() < 1e-6,
        "{p}"
    );
    assert_eq!(p["duration_mask"], true);
    assert_eq!(s["prompts"][1]["valid"], false);
    // The chunk runs to the episode's end: frames 2..6 give 3 steps of the 4.
    assert_eq!(
        s["actions"]["step_mask"],
        serde_json::json!([true, true, true, false])
    );
}

#[test]
fn sample_reads_the_gripper_inside_a_vector_feature() {
    let dir = scratch("elements");
    // observation.state[6] is the measured gripper, sin²(πi/8) in episode 0 (fully closed at
    // frame 4); action[6], the command, leads it by a frame.
    let measured = |reference: &str| {
        let lines = format!(
            "subtasks = \"episode\"\n[data.sources.features]\nee_pose = \"observation.state[0:6]\"\n\
             gripper = \"{reference}\""
        );
        sample_json(&config(&dir, &generic(), &lines), 2)
    };
    let by_index = measured("observation.state[6]");
    let by_name = measured("observation.state[gripper]");
    assert_eq!(by_index["actions"], by_name["actions"]);
    // Step 0 at frame 2 takes frame 3's gripper, step 1 frame 4's.
    let g3 = (3.0 * std::f64::consts::PI / 8.0).sin().powi(2);
    assert!((gripper_action(&by_index, 0) - g3).abs() < 1e-6);
    assert_eq!(gripper_action(&by_index, 1), 1.0);
    // Δx from the pose slice: 0.01 + 0.001·(2·2 + 1) (scripts/data/motion.py).
    let dx = by_index["actions"]["values"][0].as_f64().unwrap();
    assert!((dx - 0.015).abs() < 1e-5, "{dx}");

    let guessed = sample_json(&config(&dir, &generic(), "subtasks = \"episode\""), 2);
    assert_eq!(gripper_action(&guessed, 0), 1.0);

    let bad = config(
        &dir,
        &generic(),
        "subtasks = \"episode\"\n[data.sources.features]\ngripper = \"observation.state[7]\"",
    );
    let (out, _, stderr) = run(&["sample", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        stderr.contains("field `features.observation.state`: expected an element index below 7"),
        "{stderr}"
    );
    assert!(
        stderr.contains("names [x, y, z, roll, pitch, yaw, gripper]"),
        "{stderr}"
    );
}
