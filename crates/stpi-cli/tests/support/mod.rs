//! Helpers shared by the binaries' integration tests.
#![allow(dead_code, reason = "each test binary uses the helpers it needs")]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use stpi_train::checkpoint::PAUSE_ENV;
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

/// `stpi-train --config <config> --run-dir <run> --device <device> …`
pub fn train_on(config: &str, run: &Path, device: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "--config",
        config,
        "--run-dir",
        run.to_str().unwrap(),
        "--device",
        device,
    ];
    args.extend_from_slice(extra);
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(&args)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(out.status.success(), "{args:?} failed:\n{}", text(&out));
    text(&out)
}

/// Trains `config` on Flex twice under `dir`: straight through (`dir/straight`), and stopped
/// after step 3 then resumed (`dir/split`), checking that the stop and the resume say so.
/// Returns (straight, split), for the caller to compare.
pub fn straight_and_resumed(config: &str, dir: &Path) -> (PathBuf, PathBuf) {
    let (straight, split) = (dir.join("straight"), dir.join("split"));
    train_on(config, &straight, "flex", &[]);
    let out = train_on(config, &split, "flex", &["--stop-after", "3"]);
    assert!(out.contains("continue with --resume"), "{out}");
    let out = train_on(config, &split, "flex", &["--resume"]);
    assert!(out.contains("at step 3"), "{out}");
    (straight, split)
}

/// Runs `stpi-train <args>` until its step-`step` save has written `file` (the trainer's pause
/// hook, [`PAUSE_ENV`]) and kills it there with SIGKILL: a crash at that point of the save.
pub fn train_killed_in_save(args: &[&str], step: usize, file: &str) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(args)
        .current_dir(root())
        .env(PAUSE_ENV, format!("{step}:{file}"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    for line in stderr.lines() {
        if line.unwrap().contains("checkpoint paused") {
            break;
        }
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
}

/// The largest difference between two runs' losses and gradient norms, step by step, relative
/// to the first run's value (absolute below 1), after checking that they logged the same steps
/// with the same terms.
pub fn max_difference(a: &Path, b: &Path) -> f64 {
    let read = |run: &Path| metrics::read(&run.join("metrics.jsonl")).unwrap();
    let (a, b) = (read(a), read(b));
    assert_eq!(a.len(), b.len(), "steps logged");
    let values = |m: &StepMetrics| {
        let terms = [Some(m.loss), m.lm, m.spatial, m.temporal, m.flow];
        let mut v: Vec<Option<f64>> = terms.iter().map(|t| t.map(f64::from)).collect();
        v.push(Some(m.grad_norm));
        v
    };
    let mut worst = 0f64;
    for (f, w) in a.iter().zip(&b) {
        assert_eq!((f.step, &f.phase, f.skipped), (w.step, &w.phase, w.skipped));
        for (a, b) in values(f).into_iter().zip(values(w)) {
            match (a, b) {
                (Some(a), Some(b)) => worst = worst.max((a - b).abs() / a.abs().max(1.0)),
                (None, None) => {}
                _ => panic!("step {}: a term logged by one run only", f.step),
            }
        }
    }
    worst
}
