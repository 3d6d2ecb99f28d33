//! Every bad-input case of the issue gives an error naming the file, the episode/frame and the
//! field, and `check` lists every problem of a dataset rather than the first.

use std::path::{Path, PathBuf};
use std::process::Command;

use indicatif::ProgressBar;
use stpi_data::check::{Mapping, check, detect};
use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn problems(path: &Path) -> Vec<String> {
    let report = check(
        &detect(path).unwrap(),
        Mapping::Guessed,
        &ProgressBar::hidden(),
    );
    report.problems.iter().map(|p| p.to_string()).collect()
}

fn contains(messages: &[String], parts: &[&str]) {
    assert!(
        messages.iter().any(|m| parts.iter().all(|p| m.contains(p))),
        "no message with {parts:?} in {messages:#?}"
    );
}

#[test]
fn check_lists_every_problem_of_a_broken_dataset() {
    let p = problems(&datasets().join("bad/lerobot_problems"));
    assert_eq!(p.len(), 5, "{p:#?}");
    // NaN in a state, with file, episode, frame and field.
    contains(
        &p,
        &[
            "episode_000000.parquet, episode 0, frame 2, field `ee_pose`",
            "NaN",
        ],
    );
    // Overlapping sub-tasks and a sub-task past the episode end.
    contains(
        &p,
        &[
            "subtasks.jsonl, episode 0, line 1, field `subtasks[1].start_frame`",
            "no overlap",
        ],
    );
    contains(
        &p,
        &["episode 0, field `subtasks[1].end_frame`: expected end_frame <= 4"],
    );
    // A truncated (undecodable) video and a malformed parquet file.
    contains(&p, &["exterior_1_left/episode_000000.mp4", "malformed MP4"]);
    contains(&p, &["episode_000001.parquet: malformed parquet"]);
}

#[test]
fn bad_crc_is_found_by_check() {
    let p = problems(&datasets().join("bad/droid_rlds_bad_crc"));
    contains(
        &p,
        &[
            "droid-train.tfrecord-00000-of-00001",
            "record 0",
            "CRC mismatch in record data",
        ],
    );
}

#[test]
fn clean_fixtures_have_no_problems() {
    for d in [
        "lerobot_v30_star",
        "lerobot_v21_droid",
        "droid_rlds/droid/1.0.1",
        "scannet",
    ] {
        assert_eq!(problems(&datasets().join(d)), Vec::<String>::new(), "{d}");
    }
}

fn temp_copy(name: &str, from: &Path) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-bad-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    copy_dir(from, &dir);
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

#[test]
fn missing_and_malformed_metadata_name_the_file() {
    let root = temp_copy("v21", &datasets().join("lerobot_v21_droid"));
    std::fs::remove_file(root.join("meta/tasks.jsonl")).unwrap();
    let e = LeRobotDataset::open(&root, LeRobotConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("meta/tasks.jsonl: cannot read"), "{e}");

    std::fs::write(
        root.join("meta/info.json"),
        "{\"codebase_version\": \"v2.1\", ",
    )
    .unwrap();
    let e = LeRobotDataset::open(&root, LeRobotConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("meta/info.json: malformed JSON: EOF"), "{e}");

    let e = detect(&root.join("meta")).unwrap_err().to_string();
    assert!(e.contains("expected a LeRobot dataset"), "{e}");
}

#[test]
fn wrong_dtype_or_shape_names_the_feature() {
    let config = LeRobotConfig {
        ee_pose: Some("observation.state.joint_position".into()),
        ..LeRobotConfig::default()
    };
    let e = LeRobotDataset::open(&datasets().join("lerobot_v21_droid"), config)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("field `features.observation.state.joint_position`: expected float32/float64 of shape [6]"),
        "{e}"
    );
    assert!(
        e.contains("found float32 of shape [7] without names"),
        "{e}"
    );
    let config = LeRobotConfig {
        gripper: Some("language_instruction".into()),
        ..LeRobotConfig::default()
    };
    let e = LeRobotDataset::open(&datasets().join("lerobot_v21_droid"), config)
        .unwrap_err()
        .to_string();
    assert!(e.contains("found string of shape [1]"), "{e}");
}

#[test]
fn the_tool_reports_and_exits_non_zero() {
    let bin = env!("CARGO_BIN_EXE_stpi-data");
    let out = Command::new(bin)
        .args([
            "check",
            datasets().join("bad/lerobot_problems").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("5 problem(s)"), "{text}");

    let out = Command::new(bin)
        .args([
            "sample",
            datasets().join("fixtures.toml").to_str().unwrap(),
            "--index",
            "3",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sample: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(sample["prompts"][0]["description"], "reach the marker");
    assert_eq!(sample["actions"]["step_mask"].as_array().unwrap().len(), 16);

    let out = Command::new(bin).arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    for cmd in ["check", "sample", "stats"] {
        assert!(help.contains(cmd), "{help}");
    }
}

#[test]
fn a_frame_size_unlike_the_feature_shape_names_the_video() {
    let root = temp_copy("v21-shape", &datasets().join("lerobot_v21_droid"));
    let info_path = root.join("meta/info.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
    info["features"]["observation.images.exterior_1_left"]["shape"] =
        serde_json::json!([48, 80, 3]);
    std::fs::write(&info_path, info.to_string()).unwrap();
    let p = problems(&root);
    contains(
        &p,
        &[
            "observation.images.exterior_1_left/episode_000000.mp4, episode 0, frame 0, \
             field `observation.images.exterior_1_left`",
            "expected 80×48 pixels (the feature's shape), found 64×64",
        ],
    );
    assert!(!p.iter().any(|m| m.contains(".parquet")), "{p:#?}");
}

#[test]
fn the_av1_decoders_diagnostics_are_in_the_problem_not_on_stderr() {
    let root = temp_copy("v21-av1", &datasets().join("lerobot_v21_droid"));
    let video = root.join("videos/chunk-000/observation.images.wrist_left/episode_000000.mp4");
    let mut bytes = std::fs::read(&video).unwrap();
    // The first sample starts right after the `mdat` box header: make it a sequence-header OBU
    // of profile 7 (AV1 has 0–2), which rav1d rejects with a logged diagnostic.
    let data = bytes.windows(4).position(|w| w == b"mdat").unwrap() + 4;
    bytes[data..data + 4].copy_from_slice(&[0b0000_1010, 2, 0xff, 0xff]);
    std::fs::write(&video, bytes).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .args(["check", root.to_str().unwrap()])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(!out.status.success());
    assert!(
        stdout.contains("wrist_left/episode_000000.mp4")
            && stdout.contains("malformed AV1 stream: decoder error -22"),
        "{stdout}"
    );
    assert!(!stderr.contains("Error parsing"), "{stderr}");
}
