//! Checkpoints (SPEC §7), one job: write them so that no crash can leave a half-written one
//! where `--resume` looks, and refuse to read one that is not exactly what was written.
//!
//! `<run>/checkpoints/step-<8 digits>/` holds `model.safetensors`, `optimizer.safetensors`,
//! `trainer.json`, `config.toml`, `norm_stats.json` and `SHA256SUMS` (checkable with
//! `sha256sum -c`). Everything is written into `.tmp-step-…`, each file fsynced, `SHA256SUMS`
//! last, the folder fsynced and renamed into place; only then is `latest` replaced (write,
//! fsync, rename). A kill at any moment leaves `latest` naming a complete checkpoint.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use stpi_data::loader::Cursor;

pub const MODEL: &str = "model.safetensors";
pub const OPTIMIZER: &str = "optimizer.safetensors";
pub const TRAINER: &str = "trainer.json";
pub const CONFIG: &str = "config.toml";
pub const NORM_STATS: &str = "norm_stats.json";
pub const SUMS: &str = "SHA256SUMS";
const FILES: [&str; 5] = [MODEL, OPTIMIZER, TRAINER, CONFIG, NORM_STATS];
const LATEST: &str = "latest";

/// Fault injection for the crash-safety test: `<step>:<file>` stops the save of that step
/// after writing that file (for ten minutes), so that a real SIGKILL lands inside it.
pub const PAUSE_ENV: &str = "STPI_TEST_PAUSE_CHECKPOINT_AFTER";

/// Where the run is, beyond the weights and optimizer moments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainerState {
    pub format: u32,
    /// `1`, `2` or `3`.
    pub stage: String,
    /// Index into the config's `[[phases]]` of the phase the next step belongs to.
    pub phase: usize,
    /// That phase's recipe (`2b`, …), for people reading the file.
    pub recipe: String,
    /// Optimizer steps completed.
    pub step: u64,
    /// Every random draw of the run derives from this seed and the step (see
    /// `objective::Draw`), so the seed is the whole RNG state.
    pub seed: u64,
    /// Where the loader continues.
    pub cursor: Cursor,
    /// Batches skipped under `--skip-nonfinite`.
    pub skipped_nonfinite: u64,
    /// SHA-256 of `config.toml`.
    pub config_sha256: String,
}

pub const FORMAT: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error(
        "{}: checkpoint is damaged: {message}; resume from an older one with --resume <dir>",
        path.display()
    )]
    Damaged { path: PathBuf, message: String },
}

fn io(path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Which checkpoints survive pruning: the newest `keep_last`, and every multiple of
/// `keep_every`.
#[derive(Clone, Copy, Debug)]
pub struct Retention {
    pub keep_last: usize,
    pub keep_every: u64,
}

/// What a checkpoint holds, as files to be written by their owners.
pub struct Contents<'a> {
    /// Writes `model.safetensors` and `optimizer.safetensors` at the given paths.
    pub write_model: &'a dyn Fn(&Path) -> Result<(), String>,
    pub write_optimizer: &'a dyn Fn(&Path) -> Result<(), String>,
    pub trainer: &'a TrainerState,
    pub config_toml: &'a str,
    pub norm_stats_json: &'a str,
}

pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

pub fn step_name(step: u64) -> String {
    format!("step-{step:08}")
}

fn step_of(name: &str) -> Option<u64> {
    name.strip_prefix("step-")?.parse().ok()
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn sha256_file(path: &Path) -> Result<String, CheckpointError> {
    let mut file = File::open(path).map_err(|e| io(path, e))?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(|e| io(path, e))?;
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn sync(path: &Path) -> Result<(), CheckpointError> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(|e| io(path, e))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut file = File::create(path).map_err(|e| io(path, e))?;
    file.write_all(bytes).map_err(|e| io(path, e))?;
    file.sync_all().map_err(|e| io(path, e))
}

fn pause_after(step: u64, file: &str) {
    if std::env::var(PAUSE_ENV).is_ok_and(|at| at == format!("{step}:{file}")) {
        eprintln!("checkpoint paused after {file}");
        std::thread::sleep(std::time::Duration::from_secs(600));
    }
}

/// Writes the checkpoint of `contents.trainer.step`, points `latest` at it and prunes old ones.
/// Returns its folder.
pub fn save(
    run_dir: &Path,
    contents: &Contents,
    retention: Retention,
) -> Result<PathBuf, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    fs::create_dir_all(&root).map_err(|e| io(&root, e))?;
    let name = step_name(contents.trainer.step);
    let tmp = root.join(format!(".tmp-{name}-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    }
    fs::create_dir(&tmp).map_err(|e| io(&tmp, e))?;

    let model = tmp.join(MODEL);
    (contents.write_model)(&model).map_err(|e| io(&model, e))?;
    sync(&model)?;
    pause_after(contents.trainer.step, MODEL);
    let optimizer = tmp.join(OPTIMIZER);
    (contents.write_optimizer)(&optimizer).map_err(|e| io(&optimizer, e))?;
    sync(&optimizer)?;
    let trainer = serde_json::to_string_pretty(contents.trainer).expect("plain data serialises");
    write_synced(&tmp.join(TRAINER), trainer.as_bytes())?;
    write_synced(&tmp.join(CONFIG), contents.config_toml.as_bytes())?;
    write_synced(&tmp.join(NORM_STATS), contents.norm_stats_json.as_bytes())?;
    let mut sums = String::new();
    for file in FILES {
        sums += &format!("{}  {file}\n", sha256_file(&tmp.join(file))?);
    }
    write_synced(&tmp.join(SUMS), sums.as_bytes())?;
    sync(&tmp)?;

    let dir = root.join(&name);
    if dir.exists() {
        // The same step saved again (a resumed run re-saving its start): the new copy replaces
        // it only once it is complete.
        let old = root.join(format!(".old-{name}-{}", std::process::id()));
        fs::rename(&dir, &old).map_err(|e| io(&dir, e))?;
        fs::rename(&tmp, &dir).map_err(|e| io(&dir, e))?;
        fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
    } else {
        fs::rename(&tmp, &dir).map_err(|e| io(&dir, e))?;
    }
    sync(&root)?;

    let latest_tmp = root.join(format!(".{LATEST}.tmp"));
    write_synced(&latest_tmp, format!("{name}\n").as_bytes())?;
    fs::rename(&latest_tmp, root.join(LATEST)).map_err(|e| io(&root.join(LATEST), e))?;
    sync(&root)?;

    prune(&root, retention)?;
    Ok(dir)
}

/// Removes checkpoints outside `retention`, and the leftovers of interrupted saves.
fn prune(root: &Path, retention: Retention) -> Result<(), CheckpointError> {
    let mut steps = Vec::new();
    for entry in fs::read_dir(root).map_err(|e| io(root, e))? {
        let entry = entry.map_err(|e| io(root, e))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with(".tmp-") || name.starts_with(".old-") {
            fs::remove_dir_all(entry.path()).map_err(|e| io(&entry.path(), e))?;
        } else if let Some(step) = step_of(&name) {
            steps.push(step);
        }
    }
    steps.sort_unstable();
    let newest: Vec<u64> = steps
        .iter()
        .rev()
        .take(retention.keep_last)
        .copied()
        .collect();
    for step in steps {
        let milestone = retention.keep_every > 0 && step.is_multiple_of(retention.keep_every);
        if !newest.contains(&step) && !milestone {
            let dir = root.join(step_name(step));
            fs::remove_dir_all(&dir).map_err(|e| io(&dir, e))?;
        }
    }
    Ok(())
}

/// The checkpoint `latest` names in `run_dir`.
pub fn latest(run_dir: &Path) -> Result<PathBuf, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    let path = root.join(LATEST);
    let name = fs::read_to_string(&path).map_err(|e| {
        io(
            &path,
            format!("{e}; no checkpoint to resume from (has this run saved one?)"),
        )
    })?;
    let name = name.trim();
    if step_of(name).is_none() {
        return Err(CheckpointError::Damaged {
            path,
            message: format!("expected a step-NNNNNNNN name, found {name:?}"),
        });
    }
    Ok(root.join(name))
}

/// Checks every file of the checkpoint at `dir` against `SHA256SUMS`.
pub fn verify(dir: &Path) -> Result<(), CheckpointError> {
    let damaged = |path: PathBuf, message: String| CheckpointError::Damaged { path, message };
    let sums_path = dir.join(SUMS);
    let sums = fs::read_to_string(&sums_path)
        .map_err(|e| damaged(sums_path.clone(), format!("cannot read {SUMS}: {e}")))?;
    for file in FILES {
        let want = sums
            .lines()
            .find_map(|line| {
                let (hash, name) = line.split_once("  ")?;
                (name == file).then_some(hash)
            })
            .ok_or_else(|| damaged(sums_path.clone(), format!("no checksum for {file}")))?;
        let path = dir.join(file);
        if !path.exists() {
            return Err(damaged(path, "the file is missing".into()));
        }
        let got = sha256_file(&path)?;
        if got != want {
            return Err(damaged(
                path,
                format!("SHA-256 {got} does not match {want} in {SUMS} (truncated or corrupted)"),
            ));
        }
    }
    Ok(())
}

/// Verifies the checkpoint and reads its `trainer.json`.
pub fn read_state(dir: &Path) -> Result<TrainerState, CheckpointError> {
    verify(dir)?;
    let path = dir.join(TRAINER);
    let text = fs::read_to_string(&path).map_err(|e| io(&path, e))?;
    let state: TrainerState =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Damaged {
            path: path.clone(),
            message: e.to_string(),
        })?;
    if state.format != FORMAT {
        return Err(io(
            &path,
            format!(
                "checkpoint format {} is not the {FORMAT} this build reads",
                state.format
            ),
        ));
    }
    Ok(state)
}

pub fn read_text(dir: &Path, file: &str) -> Result<String, CheckpointError> {
    let path = dir.join(file);
    fs::read_to_string(&path).map_err(|e| io(&path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(step: u64) -> TrainerState {
        TrainerState {
            format: FORMAT,
            stage: "1".into(),
            phase: 0,
            recipe: "1".into(),
            step,
            seed: 0,
            cursor: Cursor::default(),
            skipped_nonfinite: 0,
            config_sha256: String::new(),
        }
    }

    fn save_step(run: &Path, step: u64, retention: Retention) -> PathBuf {
        let write = |p: &Path| fs::write(p, b"weights").map_err(|e| e.to_string());
        let trainer = state(step);
        save(
            run,
            &Contents {
                write_model: &write,
                write_optimizer: &write,
                trainer: &trainer,
                config_toml: "stage = \"1\"\n",
                norm_stats_json: "{}",
            },
            retention,
        )
        .unwrap()
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-ckpt-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn save_verify_latest_and_retention() {
        let run = scratch("retention");
        let keep = Retention {
            keep_last: 2,
            keep_every: 4,
        };
        for step in 1..=9 {
            save_step(&run, step, keep);
        }
        let mut names: Vec<String> = fs::read_dir(checkpoints_dir(&run))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["latest", "step-00000004", "step-00000008", "step-00000009"]
        );
        let dir = latest(&run).unwrap();
        assert_eq!(read_state(&dir).unwrap().step, 9);
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn corruption_and_truncation_are_named() {
        let run = scratch("corrupt");
        let keep = Retention {
            keep_last: 1,
            keep_every: 0,
        };
        let dir = save_step(&run, 3, keep);
        fs::write(dir.join(OPTIMIZER), b"weightz").unwrap();
        let e = read_state(&dir).unwrap_err().to_string();
        assert!(
            e.contains("optimizer.safetensors") && e.contains("corrupted"),
            "{e}"
        );
        fs::write(dir.join(OPTIMIZER), b"weights").unwrap();
        verify(&dir).unwrap();
        fs::remove_file(dir.join(CONFIG)).unwrap();
        let e = verify(&dir).unwrap_err().to_string();
        assert!(e.contains("config.toml") && e.contains("missing"), "{e}");
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn leftovers_of_an_interrupted_save_are_removed_and_never_latest() {
        let run = scratch("leftover");
        let keep = Retention {
            keep_last: 3,
            keep_every: 0,
        };
        save_step(&run, 1, keep);
        let stale = checkpoints_dir(&run).join(".tmp-step-00000002-1");
        fs::create_dir_all(&stale).unwrap();
        fs::write(stale.join(MODEL), b"half").unwrap();
        assert!(latest(&run).unwrap().ends_with("step-00000001"));
        save_step(&run, 3, keep);
        assert!(!stale.exists());
        fs::remove_dir_all(&run).unwrap();
    }
}
