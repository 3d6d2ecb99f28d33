//! `[model] state = "tokens"` end to end (issue 19): a stage-3 smoke run whose sources hand on
//! their joint positions and gripper trains, resumes bit for bit, and saves state statistics;
//! `stpi-data sample` shows the state, its bins and the instruction text with it.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use burn::tensor::Device;
use stpi_data::normalize::NormStats;
use stpi_train::checkpoint;
use stpi_train::policy::act::{LiveFrame, LiveWindow};
use stpi_train::policy::{OpenOptions, Policy};
use stpi_train::precision::Precision;

mod support;

use support::{losses, root, scratch, straight_and_resumed, text};

const CONFIG: &str = "configs/smoke/stage3_state.toml";

/// Every file a checkpoint's checksums list, by name, with its bytes.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            (name, std::fs::read(&p).unwrap())
        })
        .collect()
}

#[test]
fn a_state_token_run_trains_and_resumes_exactly() {
    let dir = scratch("state_tokens", "resume");
    let (straight, split) = straight_and_resumed(CONFIG, &dir);

    let (a, b) = (
        checkpoint::latest(&straight).unwrap(),
        checkpoint::latest(&split).unwrap(),
    );
    assert_eq!(a.file_name(), b.file_name());
    assert!(
        files(&a) == files(&b),
        "checkpoint files differ after resume"
    );
    assert_eq!(
        losses(&straight.join("metrics.jsonl")),
        losses(&split.join("metrics.jsonl"))
    );
    // The statistics the run normalised the state with: joints (7) + gripper, over 3 sources.
    let stats: NormStats = serde_json::from_slice(&files(&a)[checkpoint::NORM_STATS]).unwrap();
    let state = &stats.norm_stats["state"];
    assert_eq!(state.q01.len(), 8);
    assert!(state.q01.iter().zip(&state.q99).all(|(lo, hi)| lo < hi));

    // The checkpoint serves inference: the policy reads the saved state statistics and
    // writes each observed frame's state into the instruction as training did.
    let report = dir.join("infer.json");
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-infer"))
        .current_dir(root())
        .arg("--checkpoint")
        .arg(&straight)
        .args(["--episode", "0", "--steps", "2", "--output"])
        .arg(&report)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert!(!r["plans"].as_array().unwrap().is_empty(), "{r}");
    live_windows_carry_the_state(&straight);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// What `stpi-serve` hands the policy: a live window's state is read (another state, other
/// actions), and one of the wrong length, or none, is refused with the length expected.
fn live_windows_carry_the_state(run: &Path) {
    let device = Device::flex();
    let options = OpenOptions {
        root: Some(root()),
        default_precision: Precision::F32,
        ..OpenOptions::default()
    };
    let policy = Policy::open(run, &device, &options).unwrap();
    let window = |state: Option<Vec<f32>>| LiveWindow {
        instruction: "pick up the cube".into(),
        frames: vec![LiveFrame {
            time_s: 0.0,
            views: vec![None; policy.views()],
        }],
        state,
    };
    let act = |state| policy.act_live(&window(state), 2, 7, &device);
    let chunk = |state: Vec<f32>| act(Some(state)).unwrap().chunk;
    assert_ne!(
        chunk(vec![0.0; 8]),
        chunk(vec![0.5; 8]),
        "the state is not read"
    );
    for wrong in [Some(vec![0.0; 4]), None] {
        let Err(e) = act(wrong) else {
            panic!("a wrong state is accepted")
        };
        let e = e.to_string();
        assert!(e.contains("a state of 8 values"), "{e}");
    }
}

#[test]
fn sample_shows_the_state_its_bins_and_the_text() {
    let tokenizer = root().join("datasets/tokenizer/tokenizer.json");
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .current_dir(root())
        .args(["sample", CONFIG, "--index", "0", "--json", "--tokenizer"])
        .arg(&tokenizer)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let state = json["state"].as_array().unwrap();
    assert_eq!(state.len(), 8, "{json}");
    let shown = &json["state_tokens"];
    let bins: Vec<i64> = shown["bins"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_i64().unwrap())
        .collect();
    assert_eq!(bins.len(), 8);
    assert!(bins.iter().all(|b| (-1..=255).contains(b)), "{bins:?}");
    let words: Vec<String> = bins.iter().map(i64::to_string).collect();
    let text_field = shown["text"].as_str().unwrap();
    let instruction = json["instruction"].as_str().unwrap();
    assert!(text_field.starts_with(&format!("Task: {}, State: ", instruction.trim())));
    assert!(
        text_field.ends_with(&format!("{};\nAction: ", words.join(" "))),
        "{text_field:?}"
    );
    // The instruction slot is BOS then the text, sized for it (200 by default).
    let slot = &json["tokens"]["instruction"];
    assert_eq!(slot["ids"].as_array().unwrap().len(), 200);
    assert_eq!(slot["ids"][0], 2);
    assert_eq!(slot["truncated"], 0);

    // A budget that cannot hold instruction + state is an error naming the field.
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .current_dir(root())
        .args(["sample", CONFIG, "--tokenizer"])
        .arg(&tokenizer)
        .args(["--instruction-tokens", "10"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let message = text(&out);
    assert!(message.contains("max_text_tokens"), "{message}");
}
