//! Helpers shared by the binaries' integration tests.
#![allow(dead_code, reason = "each test binary uses the helpers it needs")]

use std::path::{Path, PathBuf};
use std::process::Output;

use stpi_train::metrics::{self, StepMetrics};

pub mod against_flex;

/// The repository root: configs, datasets and fixtures are named relative to it.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A fresh, empty folder for test `name` of test binary `binary`, unique to this process.
pub fn scratch(binary: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-{binary}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A finished command's stdout and stderr, for messages and for the phrases a test looks for.
pub fn text(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr)
}

/// The steps of a `metrics.jsonl`, without the timing (the one field a resumed run may change).
pub fn losses(metrics_file: &Path) -> Vec<StepMetrics> {
    metrics::read(metrics_file)
        .unwrap()
        .into_iter()
        .map(|m| StepMetrics {
            samples_per_s: 0.0,
            ..m
        })
        .collect()
}
