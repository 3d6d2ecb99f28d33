//! The proprioceptive state (SPEC §3.5, issue 19): what each reader hands on for it, and its
//! discrete text form against openpi's own code (`tests/fixtures/state_tokens.json`, written by
//! `scripts/make_state_fixture.py` from openpi's `PaligemmaTokenizer.tokenize` and `Normalize`).

use std::path::{Path, PathBuf};

use stpi_data::config::{DataFile, Normalization};
use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};
use stpi_data::normalize::DimStats;
use stpi_data::rlds::{RldsConfig, RldsDataset};
use stpi_data::state::{StateConfig, StateKind, StateText};
use stpi_data::tokenize::TextTokenizer;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn state(kind: StateKind) -> StateConfig {
    StateConfig {
        kind,
        values: None,
        gripper: None,
    }
}

/// `scripts/data/motion.py`: the fixtures' joints and gripper at frame `i` of `n`, as f32.
fn motion(i: usize, n: usize) -> Vec<f64> {
    let i = i as f64;
    let joints = (0..7).map(|j| 0.1 * f64::from(j) + 0.05 * (0.3 * i + f64::from(j)).sin());
    let grip = (std::f64::consts::PI * i / n as f64).sin().powi(2);
    joints.chain([grip]).map(|v| f64::from(v as f32)).collect()
}

fn assert_close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
    }
}

#[test]
fn droid_joints_come_from_joint_position_and_the_measured_gripper() {
    // LeRobot's DROID port: observation.state.joint_position + observation.state.gripper_position.
    let ds = LeRobotDataset::open(
        &root().join("datasets/lerobot_v21_droid"),
        LeRobotConfig::default(),
    )
    .unwrap()
    .with_state(&state(StateKind::Joints))
    .unwrap();
    let s = ds.state.as_ref().unwrap();
    assert_eq!(s.values.key, "observation.state.joint_position");
    assert_eq!(s.gripper.key, "observation.state.gripper_position");
    let ep = ds.read_episode(0).unwrap();
    for t in [0, 3, ep.len() - 1] {
        assert_close(&ep.state[t], &motion(t, ep.len()));
    }

    // DROID RLDS: steps/observation/joint_position + steps/observation/gripper_position.
    let mut ds = RldsDataset::open(
        &root().join("datasets/droid_rlds/droid/1.0.1"),
        RldsConfig::default(),
    )
    .unwrap();
    ds.state = Some(state(StateKind::Joints));
    let ep = ds.read_episode(ds.records().next().unwrap()).unwrap();
    for t in [0, 2, ep.len() - 1] {
        assert_close(&ep.state[t], &motion(t, ep.len()));
    }
}

#[test]
fn star_joints_are_the_named_elements_and_ee_pose_the_pose_role() {
    let star = LeRobotConfig {
        ee_pose: Some("observation.ee_pose".into()),
        gripper: Some("observation.gripper_position".into()),
        ..LeRobotConfig::default()
    };
    let open = |kind| {
        LeRobotDataset::open(&root().join("datasets/lerobot_v30_star"), star.clone())
            .unwrap()
            .with_state(&state(kind))
            .unwrap()
    };
    let joints = open(StateKind::Joints);
    let s = joints.state.as_ref().unwrap();
    // Guessed from the names joint_0 … joint_6 of observation.state's first 7 elements.
    assert_eq!(
        (s.values.key.as_str(), s.values.offset, s.values.len),
        ("observation.state", 0, 7)
    );
    assert_eq!(s.gripper.key, "observation.gripper_position");
    let ep = joints.read_episode(1).unwrap();
    assert_close(&ep.state[2], &motion(2, ep.len()));

    let pose = open(StateKind::EePose).read_episode(1).unwrap();
    let (p, grip) = (&pose.state[2], pose.gripper[2]);
    assert_eq!(p.len(), 7);
    assert_close(&p[..3], &pose.ee_poses[2].position);
    assert_eq!(p[6], grip);
    // Without a state table nothing is read.
    let plain = LeRobotDataset::open(&root().join("datasets/lerobot_v30_star"), star)
        .unwrap()
        .read_episode(1)
        .unwrap();
    assert!(plain.state.is_empty());
}

#[test]
fn a_state_reference_that_resolves_to_nothing_names_the_role() {
    let err = LeRobotDataset::open(
        &root().join("datasets/lerobot_v30_generic"),
        LeRobotConfig::default(),
    )
    .unwrap()
    .with_state(&state(StateKind::Joints))
    .unwrap_err()
    .to_string();
    assert!(err.contains("state.values"), "{err}");
    assert!(err.contains("observation.state[0:7]"), "{err}");
}

#[derive(serde::Deserialize)]
struct Fixture {
    stats: DimStats,
    cases: Vec<Case>,
}

#[derive(serde::Deserialize)]
struct Case {
    instruction: String,
    state: Vec<f64>,
    normalization: Normalization,
    normalized: Vec<f64>,
    bins: Vec<i32>,
    text: String,
}

#[test]
fn state_text_is_openpis_byte_for_byte() {
    let path = root().join("tests/fixtures/state_tokens.json");
    let fixture: Fixture = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let tokenizer = TextTokenizer::open(&root().join("datasets/tokenizer/tokenizer.json")).unwrap();
    assert_eq!(fixture.cases.len(), 12);
    for case in &fixture.cases {
        let got = StateText::new(
            &case.instruction,
            &case.state,
            &fixture.stats,
            case.normalization,
        );
        // The same float64 operations in numpy's order, on the statistics parsed exactly
        // (serde_json's `float_roundtrip`): equal to the last bit.
        assert_eq!(got.normalized, case.normalized, "{:?}", case.instruction);
        assert_eq!(got.bins, case.bins, "{:?}", case.instruction);
        assert_eq!(got.text, case.text);
        // The slot is BOS and the text's tokens. (The ids PaliGemma's SentencePiece model gives
        // cannot be checked here: the model is not downloadable, and the fixture tokenizer's
        // small vocabulary has no `S` or `A`, so its ids do not decode back to the text.)
        let slot = tokenizer.state_instruction(&got.text, 200).unwrap();
        let ids = tokenizer.encode(&case.text).unwrap();
        assert_eq!(slot.ids[0], tokenizer.bos);
        assert_eq!(&slot.ids[1..=ids.len()], ids.as_slice());
        assert_eq!(slot.len(), ids.len() + 1);
    }
    // The fixture covers both sides of the range: bins −1 (below q01) and 255 (above q99).
    let all: Vec<i32> = fixture.cases.iter().flat_map(|c| c.bins.clone()).collect();
    assert!(all.contains(&-1) && all.contains(&255) && all.contains(&0));
}

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-state-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn config(model_state: &str, sources: &str) -> String {
    let datasets = root().join("datasets");
    format!(
        "[model]\npreset = \"tiny\"\n{model_state}\n[data]\nbatch_size = 1\n{}",
        sources.replace("DATASETS", datasets.to_str().unwrap())
    )
}

const STAR: &str = r#"
[[data.sources]]
kind = "lerobot"
path = "DATASETS/lerobot_v30_star"
features = { ee_pose = "observation.ee_pose", gripper = "observation.gripper_position" }
"#;
const DROID: &str = r#"
[[data.sources]]
kind = "rlds"
path = "DATASETS/droid_rlds/droid/1.0.1"
"#;

#[test]
fn configs_say_which_source_lacks_a_state_and_which_disagrees() {
    let tokens = "state = \"tokens\"";
    let with = |source: &str, state: &str| format!("{source}state = {{ kind = \"{state}\" }}\n");
    let err =
        |name: &str, text: String| DataFile::load(&write(name, &text)).unwrap_err().to_string();
    let e = err(
        "missing.toml",
        config(tokens, &format!("{}{DROID}", with(STAR, "joints"))),
    );
    assert!(e.contains("data.sources[1].state"), "{e}");
    assert!(e.contains("[model] state = \"tokens\""), "{e}");
    let e = err(
        "mixed.toml",
        config(
            "",
            &format!("{}{}", with(STAR, "joints"), with(DROID, "ee_pose")),
        ),
    );
    assert!(e.contains("data.sources[1].state.kind"), "{e}");
    assert!(e.contains("\"joints\""), "{e}");
    let scannet =
        "[[data.sources]]\nkind = \"scannet\"\npath = \"x\"\nstate = { kind = \"joints\" }\n";
    let e = err("scannet.toml", config(tokens, scannet));
    assert!(e.contains("state"), "{e}");

    let ok = config(
        tokens,
        &format!("{}{}", with(STAR, "joints"), with(DROID, "joints")),
    );
    let file = DataFile::load(&write("ok.toml", &ok)).unwrap();
    assert_eq!(file.state, stpi_data::config::StateInput::Tokens);
    // Without tokens a source may leave the state out, and ScanNet never has one.
    DataFile::load(&write("none.toml", &config("", &format!("{STAR}{DROID}")))).unwrap();
}
