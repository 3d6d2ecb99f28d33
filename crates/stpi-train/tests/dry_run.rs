//! `stpi-train --dry-run` on the committed configs, and config errors that name the file, the
//! line and the field.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn train(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn dry_run_prints_the_group_table_for_smoke_and_paper_configs() {
    for config in [
        "configs/smoke/stage1.toml",
        "configs/smoke/stage2.toml",
        "configs/smoke/stage3.toml",
        "configs/stage1.toml",
        "configs/stage2.toml",
        "configs/stage3.toml",
    ] {
        let (ok, text) = train(&["--config", config, "--dry-run"]);
        assert!(ok, "{config}: {text}");
        assert!(
            text.contains("geometry.encoder") && text.contains("total"),
            "{config}: {text}"
        );
    }
    let (_, text) = train(&["--config", "configs/stage1.toml", "--dry-run"]);
    assert!(
        text.contains("vision                 412,442,352  frozen"),
        "{text}"
    );
    assert!(
        text.contains("fusion                   8,914,944  trainable"),
        "{text}"
    );
    let (_, text) = train(&["--config", "configs/stage3.toml", "--dry-run"]);
    assert!(
        text.contains("expert                 427,932,672  trainable"),
        "{text}"
    );
}

fn write(name: &str, body: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-dry-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    path
}

#[test]
fn bad_configs_are_clear_errors() {
    let unknown = write(
        "unknown.toml",
        "stage = \"1\"\n\n[model]\npreset = \"tiny\"\nlearning_rat = 3\n",
    );
    let (ok, text) = train(&["--config", unknown.to_str().unwrap(), "--dry-run"]);
    assert!(
        !ok && text.contains("unknown.toml:5") && text.contains("learning_rat"),
        "{text}"
    );

    let preset = write("preset.toml", "stage = \"1\"\n[model]\npreset = \"huge\"\n");
    let (ok, text) = train(&["--config", preset.to_str().unwrap(), "--dry-run"]);
    assert!(
        !ok && text.contains("preset.toml:3") && text.contains("huge"),
        "{text}"
    );

    let (ok, text) = train(&[
        "--config",
        "configs/smoke/stage1.toml",
        "--stage",
        "3",
        "--dry-run",
    ]);
    assert!(
        !ok && text.contains("stage") && text.contains("robotic fine-tuning"),
        "{text}"
    );

    let (ok, text) = train(&["--config", "configs/absent.toml", "--dry-run"]);
    assert!(!ok && text.contains("absent.toml"), "{text}");

    let zero = write(
        "zero.toml",
        "stage = \"2b\"\n[model]\npreset = \"tiny\"\nprompts = 0\n",
    );
    let (ok, text) = train(&["--config", zero.to_str().unwrap(), "--dry-run"]);
    assert!(!ok && text.contains("shape.prompts"), "{text}");
}
