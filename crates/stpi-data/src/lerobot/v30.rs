//! LeRobot v3.0 (lerobot ≥ 0.4): many episodes per parquet file and per MP4, found through the
//! episode tables `meta/episodes/chunk-*/file-*.parquet` (file, global row range, and each
//! video's file and start time) and `meta/tasks.parquet`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::info::{Info, TemplateValue, fill_template};
use super::table::{self, Table, cell_error, index_cell, int_cell};
use super::{EPISODE_INDEX, EpisodeMeta, LeRobotConfig, Meta, TASK_INDEX};
use crate::error::{DataError, EpisodeKey, Location, Result};

/// Columns of an episode table that locate a video: `videos/<key>/<part>`.
const VIDEO_PARTS: [&str; 3] = ["chunk_index", "file_index", "from_timestamp"];
/// Global row ranges, where the table has them (LeRobot's writer always does).
const RANGES: [&str; 2] = ["dataset_from_index", "dataset_to_index"];

pub(super) fn read_meta(root: &Path, info: &Info, config: &LeRobotConfig) -> Result<Meta> {
    let files = parquet_files(&root.join("meta/episodes"))?;
    if files.is_empty() {
        return Err(DataError::invalid(
            Location::at(root.join("meta/episodes")),
            "episode tables (chunk-*/file-*.parquet)",
            "none",
        ));
    }
    let videos: Vec<&str> = config
        .visual_features()
        .filter(|v| info.features[*v].dtype == "video")
        .collect();
    let mut episodes = Vec::new();
    for file in files {
        episodes.extend(read_episode_table(&file, &videos)?);
    }
    episodes.sort_by_key(|e| e.index);
    rows_within_files(&mut episodes);
    Ok((episodes, read_tasks(root)?))
}

/// The episodes listed in one episode table.
fn read_episode_table(file: &Path, videos: &[&str]) -> Result<Vec<EpisodeMeta>> {
    let mut columns: Vec<String> = [
        EPISODE_INDEX,
        "tasks",
        "length",
        "data/chunk_index",
        "data/file_index",
    ]
    .map(String::from)
    .to_vec();
    for key in videos {
        for part in VIDEO_PARTS {
            columns.push(format!("videos/{key}/{part}"));
        }
    }
    let has_ranges = {
        let present = Table::column_names(file)?;
        RANGES.iter().all(|r| present.iter().any(|p| p == r))
    };
    if has_ranges {
        columns.extend(RANGES.map(String::from));
    }
    // Only the columns needed: the per-episode stats columns are most of the file.
    let names: Vec<&str> = columns.iter().map(String::as_str).collect();
    let table = Table::read(file, Some(&names))?;
    (0..table.rows.len())
        .map(|r| episode_row(&table, r, videos, has_ranges))
        .collect()
}

/// Row `r` of an episode table.
fn episode_row(table: &Table, r: usize, videos: &[&str], has_ranges: bool) -> Result<EpisodeMeta> {
    let tasks_col = table.column("tasks")?;
    let tasks = table::strings(&table.rows[r][tasks_col])
        .map_err(|found| cell_error(table, r, "tasks", "a list of strings", found))?;
    let mut v = BTreeMap::new();
    for key in videos {
        let from_col = format!("videos/{key}/from_timestamp");
        let c = table.column(&from_col)?;
        let from = table::as_f64(&table.rows[r][c]).ok_or_else(|| {
            cell_error(
                table,
                r,
                &from_col,
                "a float",
                table::describe(&table.rows[r][c]),
            )
        })?;
        v.insert(
            key.to_string(),
            (
                index_cell(table, r, &format!("videos/{key}/chunk_index"))?,
                index_cell(table, r, &format!("videos/{key}/file_index"))?,
                from,
            ),
        );
    }
    Ok(EpisodeMeta {
        index: index_cell(table, r, EPISODE_INDEX)?,
        tasks,
        length: usize::try_from(index_cell(table, r, "length")?).unwrap_or(usize::MAX),
        data_file: Some((
            index_cell(table, r, "data/chunk_index")?,
            index_cell(table, r, "data/file_index")?,
        )),
        rows: if has_ranges {
            Some(index_cell(table, r, RANGES[0])?..index_cell(table, r, RANGES[1])?)
        } else {
            None
        },
        videos: v,
    })
}

/// Turns the global row ranges into ranges within each episode's data file: a data file
/// starts at the first row of its first episode.
fn rows_within_files(episodes: &mut [EpisodeMeta]) {
    let mut file_start: BTreeMap<(u64, u64), u64> = BTreeMap::new();
    for e in episodes.iter() {
        if let (Some(f), Some(r)) = (e.data_file, &e.rows) {
            let start = file_start.entry(f).or_insert(r.start);
            *start = (*start).min(r.start);
        }
    }
    for e in episodes {
        if let (Some(f), Some(r)) = (e.data_file, &e.rows) {
            let start = file_start[&f];
            // Saturating: a malformed range (to < from) then reads nothing and is reported as
            // a row-count mismatch, not an overflow.
            e.rows = Some(r.start - start..r.end.saturating_sub(start));
        }
    }
}

/// task_index → task text from `meta/tasks.parquet`.
fn read_tasks(root: &Path) -> Result<BTreeMap<i64, String>> {
    // tasks.parquet is written from a pandas frame indexed by the task text, so the text is the
    // index column (`__index_level_0__`); its real name is in the `pandas` metadata.
    let path = root.join("meta/tasks.parquet");
    let table = Table::read(&path, None)?;
    let task_col = if table.columns.iter().any(|c| c == "task") {
        "task".to_string()
    } else {
        pandas_index_column(&table).unwrap_or_else(|| "__index_level_0__".into())
    };
    let c = table.column(&task_col)?;
    let mut tasks = BTreeMap::new();
    for r in 0..table.rows.len() {
        let text = table::string(&table.rows[r][c])
            .map_err(|found| cell_error(&table, r, &task_col, "a string", found))?;
        tasks.insert(int_cell(&table, r, TASK_INDEX)?, text.to_string());
    }
    Ok(tasks)
}

/// The parquet field of the first pandas index column (pandas stores the index under a
/// generated name such as `__index_level_0__` and lists it in the `pandas` metadata).
fn pandas_index_column(table: &Table) -> Option<String> {
    let meta: serde_json::Value = serde_json::from_str(table.metadata("pandas")?).ok()?;
    Some(meta.get("index_columns")?.get(0)?.as_str()?.to_string())
}

/// Every `*.parquet` under `dir`'s `chunk-*/` folders, sorted (big datasets split their episode
/// table over several files).
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).map_err(|e| DataError::io(Location::at(&d), e))? {
            let path = entry
                .map_err(|e| DataError::io(Location::at(&d), e))?
                .path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

/// `data_path` filled for data file (`chunk`, `file`).
pub(super) fn data_path(info: &Info, (chunk, file): (u64, u64), at: &Location) -> Result<String> {
    fill_template(
        &info.data_path,
        &[
            ("chunk_index", TemplateValue::Int(chunk)),
            ("file_index", TemplateValue::Int(file)),
        ],
        at,
    )
}

/// `video_path` (the `template`) filled for the episode's `key` video, and the episode's
/// start time in that file.
pub(super) fn video_path(
    root: &Path,
    template: &str,
    meta: &EpisodeMeta,
    key: &str,
    at: &Location,
) -> Result<(String, f64)> {
    let &(chunk, file, from) = meta.videos.get(key).ok_or_else(|| {
        DataError::invalid(
            Location::at(root.join("meta/episodes"))
                .episode(EpisodeKey::Index(meta.index))
                .field(format!("videos/{key}/chunk_index")),
            "the episode's video location",
            "no such columns",
        )
    })?;
    let rel = fill_template(
        template,
        &[
            ("video_key", TemplateValue::Str(key)),
            ("chunk_index", TemplateValue::Int(chunk)),
            ("file_index", TemplateValue::Int(file)),
        ],
        at,
    )?;
    Ok((rel, from))
}
