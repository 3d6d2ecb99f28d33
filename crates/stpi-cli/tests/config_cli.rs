//! `stpi-data` reads training configs as the trainer does: includes followed, `[model]` giving
//! the sample shape, `[data]` the sources, unknown keys refused at their file and line; inputs a
//! paper-scale config names that are not here are warnings.

use std::path::{Path, PathBuf};
use std::process::Command;

use stpi_data::config::SourceConfig;
use stpi_data::sample::SampleConfig;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Exit status, stdout and stderr of `stpi-data args…`, run from the repository root.
fn data(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn configs() -> Vec<String> {
    let mut configs = Vec::new();
    for (dir, prefix) in [("configs/smoke", ""), ("configs", "stage")] {
        for entry in std::fs::read_dir(root().join(dir)).unwrap() {
            let name = entry.unwrap().file_name().into_string().unwrap();
            if name.starts_with(prefix) && name.ends_with(".toml") {
                configs.push(format!("{dir}/{name}"));
            }
        }
    }
    configs.sort();
    configs
}

#[test]
fn check_accepts_every_smoke_and_paper_config() {
    let configs = configs();
    // Every smoke stage, the files they include, and the three paper stages.
    assert!(configs.len() >= 8, "{configs:?}");
    for config in &configs {
        let (ok, stdout, stderr) = data(&["check", "--config", config]);
        assert!(ok, "{config}:\n{stdout}\n{stderr}");
        if config.starts_with("configs/smoke") {
            assert!(!stdout.contains("warning"), "{config}:\n{stdout}");
        }
    }
    // The paper's datasets and tokenizer are not in the repository: each is named, at its line.
    let (_, stdout, _) = data(&["check", "--config", "configs/stage3.toml"]);
    assert!(
        stdout.contains("warning: configs/stage3.toml:10: field `data.sources[0].path`")
            && stdout.contains("data/droid_st does not exist (not checked)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("warning: configs/paper.toml:22: field `data.tokenizer`"),
        "{stdout}"
    );
}

#[test]
fn sample_on_a_training_config_is_the_trainers_sample() {
    let (ok, stdout, stderr) = data(&[
        "sample",
        "configs/smoke/stage3.toml",
        "--index",
        "0",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    // What the trainer builds for the first source of smoke stage 3: the tiny preset's shape
    // (W = 2, K = 2, H = 4, 8-wide actions), stride 1, the source as the config sets it.
    let source: SourceConfig = toml::from_str(&format!(
        "kind = \"lerobot\"\npath = {:?}\n[features]\nviews = {:?}\n",
        root().join("datasets/lerobot_v21_droid"),
        [
            "observation.images.exterior_1_left",
            "observation.images.wrist_left"
        ]
    ))
    .unwrap();
    let tiny = SampleConfig {
        window: 2,
        stride: 1,
        prompts: 2,
        horizon: 4,
        action_dim: 8,
    };
    let (sample, _) = source.open().unwrap().sample(0, &tiny).unwrap();
    let value = serde_json::to_value(&sample).unwrap();
    assert_eq!(stdout, serde_json::to_string_pretty(&value).unwrap() + "\n");
}

#[test]
fn a_plain_data_config_still_samples() {
    let (ok, stdout, stderr) = data(&["sample", "datasets/fixtures.toml", "--index", "0"]);
    assert!(ok && stdout.contains("instruction"), "{stdout}\n{stderr}");
}

fn write(name: &str, body: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-data-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    path
}

#[test]
fn an_unknown_key_in_a_training_configs_data_is_refused_at_its_line() {
    let base = root().join("configs/smoke/stage3.toml");
    let config = write(
        "typo.toml",
        &format!("include = {base:?}\n\n[data]\nbatch_size = 2\nworkrs = 4\n"),
    );
    for command in ["check", "sample"] {
        let args: &[&str] = match command {
            "check" => &["check", "--config", config.to_str().unwrap()],
            _ => &["sample", config.to_str().unwrap()],
        };
        let (ok, _, stderr) = data(args);
        assert!(
            !ok && stderr.contains("typo.toml:5") && stderr.contains("workrs"),
            "{command}: {stderr}"
        );
    }
    // So is one beside the trainer's sections, which the data tool leaves to the trainer.
    let config = write("top.toml", &format!("include = {base:?}\nsede = 1\n"));
    let (ok, _, stderr) = data(&["sample", config.to_str().unwrap()]);
    assert!(
        !ok && stderr.contains("top.toml:2") && stderr.contains("sede"),
        "{stderr}"
    );
    // And one in `[model]` that is neither a shape field nor one of the model's switches.
    let config = write(
        "model.toml",
        &format!("include = {base:?}\n[model]\nwindow = 3\n"),
    );
    let (ok, _, stderr) = data(&["sample", config.to_str().unwrap()]);
    assert!(
        !ok && stderr.contains("model.toml:3") && stderr.contains("window"),
        "{stderr}"
    );
}

#[test]
fn model_overrides_reach_the_sample() {
    let base = root().join("configs/smoke/stage3.toml");
    let config = write(
        "horizon.toml",
        &format!("include = {base:?}\n[model]\nhorizon = 6\nprompts = 3\n"),
    );
    let (ok, stdout, stderr) = data(&["sample", config.to_str().unwrap(), "--json"]);
    assert!(ok, "{stderr}");
    let sample: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(sample["actions"]["step_mask"].as_array().unwrap().len(), 6);
    assert_eq!(sample["prompts"].as_array().unwrap().len(), 3);
}
