//! `stpi-data sample` shows what the model will read: the targets and, with `--tokenizer`, the
//! token slots; its output can be piped into `head` without a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn datasets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn sample(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .arg("sample")
        .arg(datasets().join("fixtures.toml"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn token_slots_follow_the_prompt_template() {
    let tokenizer = datasets().join("tokenizer/tokenizer.json");
    let out = sample(&[
        "--index",
        "3",
        "--json",
        "--tokenizer",
        tokenizer.to_str().unwrap(),
        "--instruction-tokens",
        "6",
        "--caption-tokens",
        "5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let instruction = &json["tokens"]["instruction"];
    let ids = instruction["ids"].as_array().unwrap();
    // BOS first; the instruction is longer than 6 slots, so it is cut and the cut is counted.
    assert_eq!(ids.len(), 6);
    assert_eq!(ids[0], 2);
    assert!(
        instruction["truncated"].as_u64().unwrap() > 0,
        "{instruction}"
    );
    let captions = json["tokens"]["captions"].as_array().unwrap();
    assert_eq!(captions.len(), json["prompts"].as_array().unwrap().len());
    for caption in captions {
        let ids = caption["ids"].as_array().unwrap();
        let mask = caption["mask"].as_array().unwrap();
        let valid = mask.iter().filter(|m| m.as_bool().unwrap()).count();
        // Every caption ends with EOS inside its slot, then PAD.
        assert_eq!(ids[valid - 1], 1, "{caption}");
        assert!(ids[valid..].iter().all(|id| id == 0), "{caption}");
    }
}

#[test]
fn a_closed_pipe_ends_the_output_quietly() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .arg("sample")
        .arg(datasets().join("fixtures.toml"))
        .args(["--index", "0", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Hang up before the sample is assembled, as `| head -c 0` would: the write then fails.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
}
