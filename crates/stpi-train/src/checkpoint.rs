//! Checkpoints (SPEC §7), one job: write them so that no crash can leave a half-written one
//! where `--resume` looks, and refuse to read one that is not exactly what was written.
//!
//! `<run>/checkpoints/step-<8 digits>/` holds `model.safetensors`, `optimizer.safetensors`,
//! `trainer.json`, `config.toml`, `norm_stats.json` and `SHA256SUMS` (checkable with
//! `sha256sum -c`), and with `[ema]` also `ema.safetensors`, listed in `SHA256SUMS` after
//! `optimizer.safetensors` (without it the file and its line are absent, so such a checkpoint is
//! byte for byte what it was before the EMA existed). Everything is written into `.tmp-step-…`, each file fsynced, `SHA256SUMS`
//! last, the folder fsynced and renamed into place; only then is `latest` replaced (write,
//! fsync, rename). Saving a step that already exists swaps the new copy in with one atomic
//! exchange. A kill at any moment leaves `latest` naming a complete checkpoint, and retention
//! never removes the one `latest` names.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use stpi_data::loader::Cursor;

use crate::retention::Retention;
use crate::stage::StageNumber;

pub const MODEL: &str = "model.safetensors";
pub const OPTIMIZER: &str = "optimizer.safetensors";
pub const TRAINER: &str = "trainer.json";
pub const CONFIG: &str = "config.toml";
pub const NORM_STATS: &str = "norm_stats.json";
pub const SUMS: &str = "SHA256SUMS";
/// The moving average of the trained weights ([`crate::ema`]), present with `[ema]` only.
pub const EMA: &str = "ema.safetensors";
const FILES: [&str; 5] = [MODEL, OPTIMIZER, TRAINER, CONFIG, NORM_STATS];
pub const LATEST: &str = "latest";

/// Fault injection for the crash-safety test: `<step>:<file>` stops the save of that step
/// after writing that file (for ten minutes), so that a real SIGKILL lands inside it.
pub const PAUSE_ENV: &str = "STPI_TEST_PAUSE_CHECKPOINT_AFTER";

/// Where the run is, beyond the weights and optimizer moments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainerState {
    pub format: u32,
    pub stage: StageNumber,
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
    #[error("{}: checkpoint is damaged: {message}", path.display())]
    Damaged { path: PathBuf, message: String },
    /// `latest` is missing, empty, not a step name, or names a folder that does not exist.
    #[error("{} {why}, so it names no checkpoint to resume from", path.display())]
    NoLatest { path: PathBuf, why: String },
    #[error(
        "{}: saving the checkpoint failed: {message}; {}",
        path.display(),
        space(*needed, *free)
    )]
    SaveFailed {
        path: PathBuf,
        message: String,
        needed: u64,
        /// What `statvfs` reports available to this user; `None` when it cannot tell.
        free: Option<u64>,
    },
}

/// The part of a failed save's message that tells whether the disk is the cause.
fn space(needed: u64, free: Option<u64>) -> String {
    let bytes = |n: u64| format!("{n} bytes ({:.1} MiB)", n as f64 / (1024.0 * 1024.0));
    let free = free.map_or("an unknown amount".into(), bytes);
    format!(
        "a checkpoint needs about {}, and {free} is free on that filesystem; the partial copy \
         was removed and `{LATEST}` is unchanged",
        bytes(needed)
    )
}

fn io(path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes one file of a checkpoint at the given path.
pub type WriteFile<'a> = &'a dyn Fn(&Path) -> Result<(), String>;

/// What a checkpoint holds, as files to be written by their owners.
pub struct Contents<'a> {
    /// Writes `model.safetensors` and `optimizer.safetensors` at the given paths.
    pub write_model: WriteFile<'a>,
    pub write_optimizer: WriteFile<'a>,
    /// Writes `ema.safetensors`, when the run keeps one.
    pub write_ema: Option<WriteFile<'a>>,
    pub trainer: &'a TrainerState,
    pub config_toml: &'a str,
    pub norm_stats_json: &'a str,
    /// About how many bytes the checkpoint takes, for the message when a save fails.
    pub size: u64,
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

/// Steps of the `step-*` folders in `run_dir`, oldest first, complete or not.
pub fn steps(run_dir: &Path) -> Result<Vec<u64>, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    let mut steps = Vec::new();
    let entries = match fs::read_dir(&root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(steps),
        Err(e) => return Err(io(&root, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| io(&root, e))?;
        if let Some(step) = step_of(&entry.file_name().to_string_lossy())
            && entry.path().is_dir()
        {
            steps.push(step);
        }
    }
    steps.sort_unstable();
    Ok(steps)
}

/// The newest checkpoint in `run_dir` whose files match their checksums, whatever `latest`
/// says.
pub fn newest_verified(run_dir: &Path) -> Result<Option<PathBuf>, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    for step in steps(run_dir)?.into_iter().rev() {
        let dir = root.join(step_name(step));
        if verify(&dir).is_ok() {
            return Ok(Some(dir));
        }
    }
    Ok(None)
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
    if let Err(e) = write_into(&tmp, contents) {
        // Left behind, the partial copy would hold the space the next attempt needs.
        let _ = fs::remove_dir_all(&tmp);
        let (path, message) = match e {
            CheckpointError::Io { path, message } => (path, message),
            other => (tmp.clone(), other.to_string()),
        };
        return Err(CheckpointError::SaveFailed {
            path,
            message,
            needed: contents.size,
            free: rustix::fs::statvfs(root.as_path())
                .ok()
                .map(|s| s.f_bavail * s.f_frsize),
        });
    }

    let dir = root.join(&name);
    if dir.exists() {
        replace(&root, &tmp, &name)?;
    } else {
        fs::rename(&tmp, &dir).map_err(|e| io(&dir, e))?;
    }
    sync(&root)?;
    point_latest_at(run_dir, &name)?;
    prune(run_dir, retention, contents.trainer.step)?;
    Ok(dir)
}

/// Every file of the checkpoint, fsynced, into the new folder `tmp`.
fn write_into(tmp: &Path, contents: &Contents) -> Result<(), CheckpointError> {
    if tmp.exists() {
        fs::remove_dir_all(tmp).map_err(|e| io(tmp, e))?;
    }
    fs::create_dir(tmp).map_err(|e| io(tmp, e))?;
    let model = tmp.join(MODEL);
    (contents.write_model)(&model).map_err(|e| io(&model, e))?;
    sync(&model)?;
    pause_after(contents.trainer.step, MODEL);
    let optimizer = tmp.join(OPTIMIZER);
    (contents.write_optimizer)(&optimizer).map_err(|e| io(&optimizer, e))?;
    sync(&optimizer)?;
    if let Some(write_ema) = contents.write_ema {
        let ema = tmp.join(EMA);
        write_ema(&ema).map_err(|e| io(&ema, e))?;
        sync(&ema)?;
        pause_after(contents.trainer.step, EMA);
    }
    let trainer = serde_json::to_string_pretty(contents.trainer).expect("plain data serialises");
    write_synced(&tmp.join(TRAINER), trainer.as_bytes())?;
    write_synced(&tmp.join(CONFIG), contents.config_toml.as_bytes())?;
    write_synced(&tmp.join(NORM_STATS), contents.norm_stats_json.as_bytes())?;
    let mut sums = String::new();
    for file in listed(contents.write_ema.is_some()) {
        sums += &format!("{}  {file}\n", sha256_file(&tmp.join(file))?);
    }
    write_synced(&tmp.join(SUMS), sums.as_bytes())?;
    sync(tmp)
}

/// The files `SHA256SUMS` lists, in its order: with the EMA, `ema.safetensors` after the
/// optimizer's.
fn listed(ema: bool) -> Vec<&'static str> {
    let mut files = FILES.to_vec();
    if ema {
        files.insert(2, EMA);
    }
    files
}

/// Puts the complete copy `tmp` in place of the existing checkpoint `name` of the same step
/// (the one `latest` may name) without a moment where that folder is missing.
fn replace(root: &Path, tmp: &Path, name: &str) -> Result<(), CheckpointError> {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    use rustix::io::Errno;
    let dir = root.join(name);
    match renameat_with(CWD, tmp, CWD, dir.as_path(), RenameFlags::EXCHANGE) {
        // `tmp` now holds the old copy.
        Ok(()) => return fs::remove_dir_all(tmp).map_err(|e| io(tmp, e)),
        Err(e) if ![Errno::INVAL, Errno::NOSYS, Errno::NOTSUP].contains(&e) => {
            return Err(io(&dir, e));
        }
        // The filesystem cannot exchange (NFS, some FUSE): two renames, with a window that
        // `remove_leftovers` repairs if a kill lands in it.
        Err(_) => {}
    }
    let old = root.join(format!(".old-{name}-{}", std::process::id()));
    fs::rename(&dir, &old).map_err(|e| io(&dir, e))?;
    fs::rename(tmp, &dir).map_err(|e| io(&dir, e))?;
    fs::remove_dir_all(&old).map_err(|e| io(&old, e))
}

/// Makes `latest` name the checkpoint `name` (write aside, fsync, rename).
pub fn point_latest_at(run_dir: &Path, name: &str) -> Result<(), CheckpointError> {
    let root = checkpoints_dir(run_dir);
    let latest_tmp = root.join(format!(".{LATEST}.tmp"));
    write_synced(&latest_tmp, format!("{name}\n").as_bytes())?;
    fs::rename(&latest_tmp, root.join(LATEST)).map_err(|e| io(&root.join(LATEST), e))?;
    sync(&root)
}

/// Removes `latest` (a run resumed from another folder's checkpoint has none of its own yet).
pub fn remove_latest(run_dir: &Path) -> Result<(), CheckpointError> {
    let path = checkpoints_dir(run_dir).join(LATEST);
    match fs::remove_file(&path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io(&path, e)),
        _ => Ok(()),
    }
}

/// Removes what interrupted or failed saves left in `run_dir` and returns how many: partial
/// `.tmp-*` copies, and the old copies of re-saved steps, except one whose step folder is
/// missing (a kill between the two renames of [`replace`]), which is put back.
pub fn remove_leftovers(run_dir: &Path) -> Result<usize, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    let entries = match fs::read_dir(&root) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(io(&root, e)),
    };
    let mut removed = 0;
    for entry in entries {
        let entry = entry.map_err(|e| io(&root, e))?;
        let name = entry.file_name().to_string_lossy().to_string();
        let path = entry.path();
        if let Some(old) = name.strip_prefix(".old-") {
            let step_dir = old.rsplit_once('-').map(|(step, _pid)| root.join(step));
            if let Some(step_dir) = step_dir.filter(|d| !d.exists()) {
                fs::rename(&path, &step_dir).map_err(|e| io(&path, e))?;
                continue;
            }
        } else if !name.starts_with(".tmp-") {
            continue;
        }
        fs::remove_dir_all(&path).map_err(|e| io(&path, e))?;
        removed += 1;
    }
    Ok(removed)
}

/// Removes checkpoints outside `retention`, never `latest` (the one just saved), and the
/// leftovers of interrupted saves.
fn prune(run_dir: &Path, retention: Retention, latest: u64) -> Result<(), CheckpointError> {
    remove_leftovers(run_dir)?;
    for step in retention.expired(&steps(run_dir)?, latest) {
        let dir = checkpoints_dir(run_dir).join(step_name(step));
        fs::remove_dir_all(&dir).map_err(|e| io(&dir, e))?;
    }
    Ok(())
}

/// The checkpoint `latest` names in `run_dir`, which exists (complete or not: see [`verify`]).
pub fn latest(run_dir: &Path) -> Result<PathBuf, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    let path = root.join(LATEST);
    let no_latest = |why: String| CheckpointError::NoLatest {
        path: path.clone(),
        why,
    };
    let name = match fs::read_to_string(&path) {
        Ok(name) => name,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(no_latest("does not exist".into()));
        }
        Err(e) => return Err(io(&path, e)),
    };
    let name = name.trim();
    if name.is_empty() {
        return Err(no_latest("is empty".into()));
    }
    if step_of(name).is_none() {
        return Err(no_latest(format!(
            "holds {name:?}, not a step-NNNNNNNN name"
        )));
    }
    let dir = root.join(name);
    if !dir.is_dir() {
        return Err(no_latest(format!("names {name}, which does not exist")));
    }
    Ok(dir)
}

/// Checks every file of the checkpoint at `dir` against `SHA256SUMS`. An `ema.safetensors`
/// must be listed there when it exists (one copied in from elsewhere is not this run's), and
/// is checked like the others when listed.
pub fn verify(dir: &Path) -> Result<(), CheckpointError> {
    let damaged = |path: PathBuf, message: String| CheckpointError::Damaged { path, message };
    let sums_path = dir.join(SUMS);
    let sums = fs::read_to_string(&sums_path)
        .map_err(|e| damaged(sums_path.clone(), format!("cannot read {SUMS}: {e}")))?;
    let ema = sums.lines().any(|line| line.ends_with(&format!("  {EMA}")));
    if !ema && dir.join(EMA).exists() {
        return Err(damaged(
            dir.join(EMA),
            format!("the file is not listed in {SUMS}"),
        ));
    }
    for file in listed(ema) {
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

/// Whether the (verified) checkpoint at `dir` holds the moving average of its weights.
pub fn has_ema(dir: &Path) -> bool {
    dir.join(EMA).exists()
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
            stage: StageNumber::One,
            phase: 0,
            recipe: "1".into(),
            step,
            seed: 0,
            cursor: Cursor::default(),
            skipped_nonfinite: 0,
            config_sha256: String::new(),
        }
    }

    fn keep(keep_last: usize, keep_every: u64) -> Retention {
        Retention {
            every: 0,
            last_step: 0,
            keep_last,
            keep_every,
        }
    }

    fn save_with(
        run: &Path,
        step: u64,
        retention: Retention,
        write_model: &dyn Fn(&Path) -> Result<(), String>,
    ) -> Result<PathBuf, CheckpointError> {
        let write = |p: &Path| fs::write(p, b"weights").map_err(|e| e.to_string());
        let trainer = state(step);
        save(
            run,
            &Contents {
                write_model,
                write_optimizer: &write,
                write_ema: None,
                trainer: &trainer,
                config_toml: "stage = \"1\"\n",
                norm_stats_json: "{}",
                size: 1 << 20,
            },
            retention,
        )
    }

    fn save_step(run: &Path, step: u64, retention: Retention) -> PathBuf {
        let write = |p: &Path| fs::write(p, b"weights").map_err(|e| e.to_string());
        save_with(run, step, retention, &write).unwrap()
    }

    fn names(run: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(checkpoints_dir(run))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        names.sort();
        names
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-ckpt-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn save_verify_latest_and_retention() {
        let run = scratch("retention");
        let keep = keep(2, 4);
        for step in 1..=9 {
            save_step(&run, step, keep);
        }
        assert_eq!(
            names(&run),
            ["latest", "step-00000004", "step-00000008", "step-00000009"]
        );
        let dir = latest(&run).unwrap();
        assert_eq!(read_state(&dir).unwrap().step, 9);
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn corruption_and_truncation_are_named() {
        let run = scratch("corrupt");
        let keep = keep(1, 0);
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
    fn the_ema_file_is_listed_after_the_optimizer_and_checked_like_the_others() {
        let run = scratch("ema");
        let write = |p: &Path| fs::write(p, b"weights").map_err(|e| e.to_string());
        let average = |p: &Path| fs::write(p, b"average").map_err(|e| e.to_string());
        let trainer = state(2);
        let contents = Contents {
            write_model: &write,
            write_optimizer: &write,
            write_ema: Some(&average),
            trainer: &trainer,
            config_toml: "stage = \"1\"\n",
            norm_stats_json: "{}",
            size: 1 << 20,
        };
        let dir = save(&run, &contents, keep(3, 0)).unwrap();
        let sums = fs::read_to_string(dir.join(SUMS)).unwrap();
        let names: Vec<&str> = sums
            .lines()
            .map(|l| l.split_once("  ").unwrap().1)
            .collect();
        assert_eq!(names, [MODEL, OPTIMIZER, EMA, TRAINER, CONFIG, NORM_STATS]);
        assert!(has_ema(&dir));
        read_state(&dir).unwrap();
        fs::write(dir.join(EMA), b"averagf").unwrap();
        let e = verify(&dir).unwrap_err().to_string();
        assert!(
            e.contains("ema.safetensors") && e.contains("corrupted"),
            "{e}"
        );
        fs::remove_file(dir.join(EMA)).unwrap();
        let e = verify(&dir).unwrap_err().to_string();
        assert!(
            e.contains("ema.safetensors") && e.contains("missing"),
            "{e}"
        );
        // A checkpoint saved without one, with an average dropped in beside it.
        let plain = save_step(&run, 3, keep(3, 0));
        assert!(!fs::read_to_string(plain.join(SUMS)).unwrap().contains(EMA));
        fs::write(plain.join(EMA), b"average").unwrap();
        let e = verify(&plain).unwrap_err().to_string();
        assert!(
            e.contains("ema.safetensors") && e.contains("not listed"),
            "{e}"
        );
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn leftovers_of_an_interrupted_save_are_removed_and_never_latest() {
        let run = scratch("leftover");
        let keep = keep(3, 0);
        save_step(&run, 1, keep);
        let stale = checkpoints_dir(&run).join(".tmp-step-00000002-1");
        fs::create_dir_all(&stale).unwrap();
        fs::write(stale.join(MODEL), b"half").unwrap();
        assert!(latest(&run).unwrap().ends_with("step-00000001"));
        save_step(&run, 3, keep);
        assert!(!stale.exists());
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn the_checkpoint_latest_names_is_never_pruned() {
        let run = scratch("never-pruned");
        let keep = keep(2, 0);
        for step in 10..=12 {
            save_step(&run, step, keep);
        }
        // Ranked by step, the newest two are 11 and 12; the one just saved stays anyway.
        let dir = save_step(&run, 9, keep);
        assert!(dir.is_dir());
        assert_eq!(latest(&run).unwrap(), dir);
        verify(&dir).unwrap();
        assert_eq!(
            names(&run),
            ["latest", "step-00000009", "step-00000011", "step-00000012"]
        );
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn latest_that_names_nothing_says_why() {
        let run = scratch("latest-why");
        let keep = keep(3, 0);
        save_step(&run, 4, keep);
        let file = checkpoints_dir(&run).join(LATEST);
        for (text, why) in [
            ("", "is empty"),
            ("garbage\n", "holds \"garbage\", not a step-NNNNNNNN name"),
            (
                "step-00000012\n",
                "names step-00000012, which does not exist",
            ),
        ] {
            fs::write(&file, text).unwrap();
            let e = latest(&run).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains("latest"), "{e}");
        }
        fs::remove_file(&file).unwrap();
        let e = latest(&run).unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        fs::write(
            checkpoints_dir(&run).join("step-00000004").join(MODEL),
            b"bad",
        )
        .unwrap();
        save_step(&run, 2, keep);
        // Step 4 fails its checksums: the newest that verifies is 2.
        assert!(
            newest_verified(&run)
                .unwrap()
                .unwrap()
                .ends_with("step-00000002")
        );
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn a_failed_save_removes_its_partial_copy_and_reports_the_space() {
        let run = scratch("failed-save");
        let keep = keep(3, 0);
        save_step(&run, 1, keep);
        let full = |p: &Path| -> Result<(), String> {
            fs::write(p, b"half").unwrap();
            Err("No space left on device (os error 28)".to_string())
        };
        for _ in 0..2 {
            let e = save_with(&run, 2, keep, &full).unwrap_err().to_string();
            assert!(
                e.contains("model.safetensors")
                    && e.contains("No space left")
                    && e.contains("needs about 1048576 bytes (1.0 MiB)")
                    && e.contains("bytes")
                    && e.contains("is free on that filesystem"),
                "{e}"
            );
            assert_eq!(names(&run), ["latest", "step-00000001"]);
        }
        assert!(latest(&run).unwrap().ends_with("step-00000001"));
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn leftovers_are_removed_and_an_old_copy_whose_step_is_missing_is_put_back() {
        let run = scratch("leftovers");
        let keep = keep(3, 0);
        let dir = save_step(&run, 5, keep);
        let root = checkpoints_dir(&run);
        // A kill between the two renames of a re-save on a filesystem without exchange.
        fs::rename(&dir, root.join(".old-step-00000005-77")).unwrap();
        for stale in [".tmp-step-00000006-1", ".tmp-step-00000006-2"] {
            fs::create_dir(root.join(stale)).unwrap();
            fs::write(root.join(stale).join(MODEL), b"half").unwrap();
        }
        assert_eq!(remove_leftovers(&run).unwrap(), 2);
        assert_eq!(names(&run), ["latest", "step-00000005"]);
        verify(&latest(&run).unwrap()).unwrap();
        fs::remove_dir_all(&run).unwrap();
    }

    #[test]
    fn re_saving_the_step_latest_names_never_leaves_it_naming_nothing() {
        let run = scratch("resave");
        let keep = keep(3, 0);
        save_step(&run, 7, keep);
        let done = std::sync::atomic::AtomicBool::new(false);
        let gaps = std::thread::scope(|scope| {
            let watcher = scope.spawn(|| {
                let mut gaps = 0;
                while !done.load(std::sync::atomic::Ordering::Relaxed) {
                    gaps += usize::from(!latest(&run).is_ok_and(|d| d.join(SUMS).exists()));
                }
                gaps
            });
            for _ in 0..300 {
                save_step(&run, 7, keep);
            }
            done.store(true, std::sync::atomic::Ordering::Relaxed);
            watcher.join().unwrap()
        });
        assert_eq!(gaps, 0, "latest named a missing checkpoint {gaps} time(s)");
        assert_eq!(names(&run), ["latest", "step-00000007"]);
        fs::remove_dir_all(&run).unwrap();
    }
}
