//! The smoke stages on Burn's wgpu backend against the same runs on Flex
//! (`support/against_flex.rs`), a resumed run included, and bf16, which wgpu's WGSL shaders
//! cannot hold, refused with a message instead of a panic in the shader compiler.
//!
//! Built with `--features wgpu` only (`required-features`), and run only where `STPI_WGPU` is
//! set, as `.ci/run` sets it after installing Mesa's software Vulkan driver (lavapipe):
//! elsewhere the tests skip with a note.

use std::process::Command;

mod support;

use support::{against_flex, root, scratch, text};

/// The largest difference allowed between a wgpu and a Flex value, relative to the Flex value
/// (absolute below 1). Both runs compute in f32 from the same initial weights and draws; only
/// the order of the backends' sums differs, and eight AdamW steps carry that difference
/// forward.
const TOLERANCE: f64 = 2e-3;

fn enabled() -> bool {
    let on = std::env::var_os("STPI_WGPU").is_some();
    if !on {
        eprintln!("skipped: set STPI_WGPU where a Vulkan driver (lavapipe will do) is installed");
    }
    on
}

#[test]
fn the_smoke_stages_give_the_losses_on_wgpu_that_they_give_on_flex() {
    if enabled() {
        against_flex::smoke_stages("wgpu", TOLERANCE);
    }
}

#[test]
fn a_run_resumed_on_wgpu_gives_the_losses_of_the_uninterrupted_run_on_flex() {
    if enabled() {
        against_flex::resumed_stage3("wgpu", TOLERANCE);
    }
}

#[test]
fn bf16_is_refused_on_wgpu_before_the_run_folder_is_touched() {
    if !enabled() {
        return;
    }
    let dir = scratch("wgpu", "bf16");
    let config = dir.join("bf16.toml");
    let stage3 = root().join("configs/smoke/stage3.toml");
    std::fs::write(
        &config,
        format!("include = {stage3:?}\n\n[precision]\ncompute = \"bf16\"\n"),
    )
    .unwrap();
    // A finished run that `--restart` would clear, had the refusal come after the claim.
    let run = dir.join("run");
    support::train_on(
        "configs/smoke/stage3.toml",
        &run,
        "wgpu",
        &["--stop-after", "4"],
    );
    let before = support::losses(&run.join("metrics.jsonl"));
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args([
            "--config",
            config.to_str().unwrap(),
            "--device",
            "wgpu",
            "--restart",
        ])
        .args(["--run-dir", run.to_str().unwrap()])
        .current_dir(root())
        .output()
        .unwrap();
    let message = text(&out);
    assert_eq!(out.status.code(), Some(1), "{message}");
    let expected = format!(
        "error: {}: [precision] compute = \"bf16\": this device cannot store and compute in bf16",
        config.display()
    );
    let last = last_line(&message);
    assert!(last.starts_with(&expected), "{message}");
    assert!(
        last.ends_with("set those fields to \"f32\" under [precision]"),
        "{message}"
    );
    assert!(!message.contains("panicked"), "{message}");
    assert_eq!(support::losses(&run.join("metrics.jsonl")), before);

    let out = Command::new(env!("CARGO_BIN_EXE_stpi-bench"))
        .args(["--device", "wgpu", "step", "--preset", "tiny"])
        .args(["--precision", "bf16"])
        .output()
        .unwrap();
    let message = text(&out);
    assert_eq!(out.status.code(), Some(2), "{message}");
    let last = last_line(&message);
    assert!(
        last.starts_with("error: --precision bf16: this device cannot"),
        "{message}"
    );
    assert!(last.ends_with("; pass --precision f32"), "{message}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A binary's own error line: the last, after what Mesa's Vulkan loader prints on a machine
/// without a display session (`error: XDG_RUNTIME_DIR is invalid …`).
fn last_line(output: &str) -> &str {
    output.lines().last().unwrap_or_default()
}
