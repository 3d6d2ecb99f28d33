//! `stpi-train` never silently destroys a run folder's checkpoints or metrics: a folder whose
//! `latest` names nothing is still refused, and resumes from its newest checkpoint that
//! verifies; resuming from an older checkpoint moves the later ones aside instead of letting
//! retention delete the new saves; a failed save (a real write error, from a file size limit)
//! leaves no partial copy and says how much space a checkpoint needs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use stpi_train::checkpoint::{self, LATEST};
use stpi_train::metrics;

mod support;

use support::{losses, root, text};

fn scratch(name: &str) -> PathBuf {
    support::scratch("run-folder", name)
}

/// `stpi-train --config <config> --run-dir <run> …`, run through `sh` so that a test can set
/// limits first.
fn stpi_train(shell_prefix: &str, config: &str, dir: &Path, extra: &[&str]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!("{shell_prefix} exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_stpi-train"))
        .args(["--config", config, "--run-dir", dir.to_str().unwrap()])
        .args(extra)
        .current_dir(root())
        .output()
        .unwrap()
}

fn train(config: &str, dir: &Path, extra: &[&str]) -> String {
    let out = stpi_train("", config, dir, extra);
    assert!(out.status.success(), "{extra:?} failed:\n{}", text(&out));
    text(&out)
}

fn fails(config: &str, dir: &Path, extra: &[&str]) -> String {
    let out = stpi_train("", config, dir, extra);
    assert!(
        !out.status.success(),
        "{extra:?} should fail:\n{}",
        text(&out)
    );
    text(&out)
}

/// The folder after `done: ` or `stopped at `, which must exist and verify.
fn reported(out: &str) -> PathBuf {
    let line = out
        .lines()
        .find_map(|l| {
            l.strip_prefix("done: ")
                .or_else(|| l.strip_prefix("stopped at "))
        })
        .unwrap_or_else(|| panic!("no final checkpoint reported:\n{out}"));
    let dir = PathBuf::from(line.split("; continue").next().unwrap());
    checkpoint::verify(&dir).unwrap_or_else(|e| panic!("{e}\n{out}"));
    dir
}

fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    names
}

fn abandoned(run: &Path) -> PathBuf {
    let root = checkpoint::checkpoints_dir(run);
    let found: Vec<String> = names(&root)
        .into_iter()
        .filter(|n| n.starts_with("abandoned-"))
        .collect();
    assert_eq!(found.len(), 1, "{:?}", names(&root));
    root.join(&found[0])
}

fn model(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join(checkpoint::MODEL)).unwrap()
}

const STAGE1: &str = "configs/smoke/stage1.toml";

#[test]
fn a_folder_whose_latest_names_nothing_is_refused_and_resumes_from_what_verifies() {
    let dir = scratch("latest");
    let run = dir.join("run");
    // Checkpoints at 4 and 8; step 8's optimizer state is then cut short.
    train(STAGE1, &run, &[]);
    let root = checkpoint::checkpoints_dir(&run);
    let optimizer = root.join("step-00000008").join(checkpoint::OPTIMIZER);
    let bytes = std::fs::read(&optimizer).unwrap();
    std::fs::write(&optimizer, &bytes[..bytes.len() / 2]).unwrap();
    let metrics_before = std::fs::read(run.join("metrics.jsonl")).unwrap();

    let latest = root.join(LATEST);
    for (content, why) in [
        (None, "latest does not exist"),
        (Some(""), "latest is empty"),
        (Some("garbage\n"), "not a step-NNNNNNNN name"),
        (
            Some("step-00000012\n"),
            "names step-00000012, which does not exist",
        ),
    ] {
        match content {
            None => std::fs::remove_file(&latest).unwrap(),
            Some(text) => std::fs::write(&latest, text).unwrap(),
        }
        let e = fails(STAGE1, &run, &[]);
        assert!(
            e.contains("already holds a run")
                && e.contains(why)
                && e.contains("the newest checkpoint whose checksums verify is")
                && e.contains("step-00000004")
                && e.contains("--resume"),
            "{e}"
        );
        assert_eq!(
            std::fs::read(run.join("metrics.jsonl")).unwrap(),
            metrics_before
        );
        assert_eq!(
            names(&root),
            ["latest", "step-00000004", "step-00000008"]
                .into_iter()
                .filter(|n| content.is_some() || *n != "latest")
                .collect::<Vec<_>>()
        );
    }

    // Metrics alone are a run too.
    let metrics_only = dir.join("metrics-only");
    std::fs::create_dir_all(&metrics_only).unwrap();
    std::fs::write(metrics_only.join("metrics.jsonl"), &metrics_before).unwrap();
    let e = fails(STAGE1, &metrics_only, &[]);
    assert!(
        e.contains("already holds a run") && e.contains("metrics.jsonl exists"),
        "{e}"
    );

    // `latest` still names step 12: the resume says why it is not used and continues from 4;
    // the damaged step 8 is moved aside, not deleted.
    let out = train(STAGE1, &run, &["--resume"]);
    assert!(
        out.contains("names step-00000012, which does not exist; resuming from")
            && out.contains("the newest checkpoint whose checksums verify")
            && out.contains("at step 4"),
        "{out}"
    );
    let done = reported(&out);
    assert_eq!(checkpoint::latest(&run).unwrap(), done);
    assert!(done.ends_with("step-00000008"));
    assert!(
        abandoned(&run)
            .join("step-00000008")
            .join(checkpoint::OPTIMIZER)
            .exists()
    );
    assert_eq!(metrics::read(&run.join("metrics.jsonl")).unwrap().len(), 8);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resuming_from_an_older_checkpoint_moves_the_later_ones_aside() {
    let dir = scratch("older");
    let config = dir.join("every-step.toml");
    let base = root().join(STAGE1);
    std::fs::write(
        &config,
        format!("include = {base:?}\n\n[checkpoint]\nevery = 1\nkeep_last = 2\nkeep_every = 4\n"),
    )
    .unwrap();
    let config = config.to_str().unwrap();
    let run = dir.join("run");
    train(config, &run, &[]);
    let root = checkpoint::checkpoints_dir(&run);
    assert_eq!(
        names(&root),
        ["latest", "step-00000004", "step-00000007", "step-00000008"]
    );

    // Retention ranks by step: without the move, 7 and 8 would outrank (and prune) 5 and 6.
    let from = root.join("step-00000004");
    let out = train(
        config,
        &run,
        &["--resume", from.to_str().unwrap(), "--stop-after", "6"],
    );
    assert!(
        out.contains("abandons the later checkpoint(s) step-00000007, step-00000008"),
        "{out}"
    );
    let stopped = reported(&out);
    assert!(stopped.ends_with("step-00000006"));
    assert_eq!(checkpoint::latest(&run).unwrap(), stopped);
    let aside = abandoned(&run);
    let aside_name = aside.file_name().unwrap().to_string_lossy().to_string();
    assert_eq!(
        names(&root),
        [
            aside_name.as_str(),
            "latest",
            "step-00000004",
            "step-00000005",
            "step-00000006"
        ]
    );
    assert_eq!(
        names(&aside),
        ["metrics.jsonl", "step-00000007", "step-00000008"]
    );
    let (now, then) = (
        losses(&run.join("metrics.jsonl")),
        losses(&aside.join("metrics.jsonl")),
    );
    assert_eq!((now.len(), then.len()), (6, 8));
    assert_eq!(now[..], then[..6]);

    // Continued to the end, the run redoes the abandoned steps exactly.
    let out = train(config, &run, &["--resume"]);
    let done = reported(&out);
    assert!(done.ends_with("step-00000008"));
    assert!(model(&done) == model(&aside.join("step-00000008")));
    assert_eq!(losses(&run.join("metrics.jsonl")), then);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_failed_save_leaves_no_partial_copy_and_names_the_space_needed() {
    let dir = scratch("failed-save");
    let run = dir.join("run");
    train(STAGE1, &run, &["--stop-after", "4"]);
    let root = checkpoint::checkpoints_dir(&run);
    // What an earlier failed attempt left.
    let stale = root.join(".tmp-step-00000008-1");
    std::fs::create_dir(&stale).unwrap();
    std::fs::write(stale.join(checkpoint::MODEL), vec![0u8; 4096]).unwrap();

    // Files may grow to 128 blocks (64 or 128 KiB, by the shell): metrics.jsonl fits, the
    // model does not. With SIGXFSZ ignored the write fails with EFBIG, as on a full disk it
    // fails with ENOSPC.
    let out = stpi_train("trap '' XFSZ; ulimit -f 128;", STAGE1, &run, &["--resume"]);
    let e = text(&out);
    assert!(!out.status.success(), "{e}");
    assert!(
        e.contains("saving the checkpoint failed")
            && e.contains("model.safetensors")
            && e.contains("a checkpoint needs about")
            && e.contains("is free on that filesystem"),
        "{e}"
    );
    assert_eq!(names(&root), ["latest", "step-00000004"]);
    assert!(checkpoint::latest(&run).unwrap().ends_with("step-00000004"));

    // Nothing to clean up by hand: the retry continues.
    let out = train(STAGE1, &run, &["--resume"]);
    assert!(out.contains("at step 4"), "{out}");
    assert!(reported(&out).ends_with("step-00000008"));
    std::fs::remove_dir_all(&dir).unwrap();
}
