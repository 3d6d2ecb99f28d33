//! The run folder as a whole (`checkpoints/`, `metrics.jsonl`, `loss.png`) and how a run claims
//! it, without destroying what an earlier run left unless told to: a new run refuses a folder
//! that holds a run however damaged its `latest` is, a restart clears it, and a run resumed
//! from a checkpoint older than the folder's newest moves the later ones aside.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::checkpoint::{self, CheckpointError, checkpoints_dir, step_name};
use crate::error::TrainError;

pub const METRICS: &str = "metrics.jsonl";
pub const PLOT: &str = "loss.png";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError {
    let path = path.to_path_buf();
    move |e| TrainError::Io {
        path,
        message: e.to_string(),
    }
}

/// Claims `run_dir` for a new run. A folder that holds a run is refused, or with `restart`
/// cleared of its checkpoints, metrics and plot.
pub fn claim_fresh(run_dir: &Path, restart: bool) -> Result<(), TrainError> {
    if let Some(held) = existing_run(run_dir)? {
        if !restart {
            return Err(TrainError::RunFolderTaken {
                run_dir: run_dir.to_path_buf(),
                held,
            });
        }
        let checkpoints = checkpoints_dir(run_dir);
        if checkpoints.exists() {
            fs::remove_dir_all(&checkpoints).map_err(io(&checkpoints))?;
        }
        for file in [METRICS, PLOT] {
            let path = run_dir.join(file);
            if path.exists() {
                fs::remove_file(&path).map_err(io(&path))?;
            }
        }
    }
    checkpoint::remove_leftovers(run_dir)?;
    Ok(())
}

/// What shows that `run_dir` holds a run, for the refusal; `None` when a new run may use it.
/// A `latest` that names nothing does not make the folder free: its checkpoints and metrics
/// are still there.
fn existing_run(run_dir: &Path) -> Result<Option<String>, TrainError> {
    let why = match checkpoint::latest(run_dir) {
        Ok(dir) => return Ok(Some(format!("latest checkpoint {}", dir.display()))),
        Err(CheckpointError::NoLatest { path, why }) => format!("{} {why}", path.display()),
        Err(e) => return Err(e.into()),
    };
    let latest_file = checkpoints_dir(run_dir).join(checkpoint::LATEST).exists();
    let metrics = run_dir.join(METRICS);
    let steps = checkpoint::steps(run_dir)?;
    if steps.is_empty() && !metrics.exists() && !latest_file {
        return Ok(None);
    }
    let newest = match checkpoint::newest_verified(run_dir)? {
        Some(dir) => format!(
            "the newest checkpoint whose checksums verify is {}",
            dir.display()
        ),
        None if !steps.is_empty() => format!("none of its {} checkpoint(s) verifies", steps.len()),
        None if metrics.exists() => format!("no checkpoint, but {} exists", metrics.display()),
        None => "no checkpoint".into(),
    };
    Ok(Some(format!("{why}; {newest}")))
}

/// The checkpoint a plain `--resume` continues from: the one `latest` names, or, when `latest`
/// names none (a kill or a hand edit), the newest whose checksums verify, saying why.
pub fn resume_point(run_dir: &Path) -> Result<PathBuf, TrainError> {
    match checkpoint::latest(run_dir) {
        Ok(dir) => Ok(dir),
        Err(CheckpointError::NoLatest { path, why }) => match checkpoint::newest_verified(run_dir)?
        {
            Some(dir) => {
                println!(
                    "note: {} {why}; resuming from {}, the newest checkpoint whose checksums \
                     verify",
                    path.display(),
                    dir.display()
                );
                Ok(dir)
            }
            None => Err(CheckpointError::NoLatest { path, why }.into()),
        },
        Err(e) => Err(e.into()),
    }
}

/// Makes `from`, the checkpoint of `step` a run resumes from, the folder's newest. Checkpoints
/// of later steps (a continuation being abandoned) would otherwise outrank the new saves in
/// retention and be overwritten by them: they move to `checkpoints/abandoned-<UTC time>/` with
/// a copy of `metrics.jsonl`. `latest` then names `from` if it is in this folder; a checkpoint
/// from elsewhere gets no `latest` until the first save.
pub fn claim_for_resume(run_dir: &Path, from: &Path, step: u64) -> Result<(), TrainError> {
    checkpoint::remove_leftovers(run_dir)?;
    let root = checkpoints_dir(run_dir);
    let here = root.canonicalize().ok();
    let local = from
        .file_name()
        .filter(|_| here.is_some() && from.parent().and_then(|p| p.canonicalize().ok()) == here);
    if let Some(name) = local {
        checkpoint::point_latest_at(run_dir, &name.to_string_lossy())?;
    }
    let later: Vec<String> = checkpoint::steps(run_dir)?
        .into_iter()
        .filter(|&s| s > step)
        .map(step_name)
        .collect();
    if later.is_empty() {
        return Ok(());
    }
    let aside = abandoned_dir(&root)?;
    for name in &later {
        let dir = root.join(name);
        fs::rename(&dir, aside.join(name)).map_err(io(&dir))?;
    }
    let metrics = run_dir.join(METRICS);
    if metrics.exists() {
        fs::copy(&metrics, aside.join(METRICS)).map_err(io(&metrics))?;
    }
    if local.is_none() {
        checkpoint::remove_latest(run_dir)?;
    }
    println!(
        "note: resuming from step {step} abandons the later checkpoint(s) {}; moved them and a \
         copy of {METRICS} to {} (delete it when no longer needed)",
        later.join(", "),
        aside.display()
    );
    Ok(())
}

/// A new `abandoned-<UTC time>` folder in `root`.
fn abandoned_dir(root: &Path) -> Result<PathBuf, TrainError> {
    let stamp = utc_stamp(SystemTime::now());
    let mut dir = root.join(format!("abandoned-{stamp}"));
    for n in 2.. {
        match fs::create_dir(&dir) {
            Ok(()) => break,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                dir = root.join(format!("abandoned-{stamp}-{n}"));
            }
            Err(e) => return Err(io(&dir)(e)),
        }
    }
    Ok(dir)
}

/// `20261218T051502Z`: sorts by time and is a valid file name everywhere.
fn utc_stamp(time: SystemTime) -> String {
    let secs = time.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (mut days, clock) = (secs / 86_400, secs % 86_400);
    let leap = |y: u64| (y.is_multiple_of(4) && !y.is_multiple_of(100)) || y.is_multiple_of(400);
    let mut year = 1970;
    while days >= if leap(year) { 366 } else { 365 } {
        days -= if leap(year) { 366 } else { 365 };
        year += 1;
    }
    let february = if leap(year) { 29 } else { 28 };
    let mut month = 1;
    for length in [31, february, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31] {
        if days < length {
            break;
        }
        days -= length;
        month += 1;
    }
    format!(
        "{year}{month:02}{:02}T{:02}{:02}{:02}Z",
        days + 1,
        clock / 3600,
        clock / 60 % 60,
        clock % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn utc_stamps_match_the_calendar() {
        let at = |secs| utc_stamp(UNIX_EPOCH + Duration::from_secs(secs));
        assert_eq!(at(0), "19700101T000000Z");
        // 2000 is a leap year (divisible by 400), 2100 is not.
        assert_eq!(at(951_782_400), "20000229T000000Z");
        assert_eq!(at(4_107_542_399), "21000228T235959Z");
        assert_eq!(at(4_107_542_400), "21000301T000000Z");
        assert_eq!(at(1_797_571_502), "20261218T052502Z");
    }
}
