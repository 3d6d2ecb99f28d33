//! LeRobot v2.1 (lerobot ≤ 0.3): one parquet file and one MP4 per episode and camera, named
//! by episode index and chunk, with JSONL metadata (`meta/episodes.jsonl`, `meta/tasks.jsonl`).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::info::{Info, TemplateValue, fill_template};
use super::{EpisodeMeta, Meta};
use crate::error::{DataError, Location, Result, read_text};

#[derive(Deserialize)]
struct EpisodeLine {
    episode_index: u64,
    #[serde(default)]
    tasks: Vec<String>,
    length: usize,
}

#[derive(Deserialize)]
struct TaskLine {
    task_index: i64,
    task: String,
}

fn jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    read_text(path)?
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| {
            serde_json::from_str(l)
                .map_err(|e| DataError::malformed(Location::at(path).line(n + 1), "JSON", e))
        })
        .collect()
}

pub(super) fn read_meta(root: &Path) -> Result<Meta> {
    let episodes = jsonl::<EpisodeLine>(&root.join("meta/episodes.jsonl"))?
        .into_iter()
        .map(|e| EpisodeMeta {
            index: e.episode_index,
            tasks: e.tasks,
            length: e.length,
            data_file: None,
            rows: None,
            videos: BTreeMap::new(),
        })
        .collect();
    let tasks = jsonl::<TaskLine>(&root.join("meta/tasks.jsonl"))?
        .into_iter()
        .map(|t| (t.task_index, t.task))
        .collect();
    Ok((episodes, tasks))
}

/// The episode's chunk: v2.1 files are grouped `chunks_size` episodes to a folder.
fn chunk(info: &Info, meta: &EpisodeMeta) -> TemplateValue<'static> {
    TemplateValue::Int(meta.index / info.chunks_size.max(1))
}

/// `data_path` filled for the episode.
pub(super) fn data_path(info: &Info, meta: &EpisodeMeta, at: &Location) -> Result<String> {
    fill_template(
        &info.data_path,
        &[
            ("episode_chunk", chunk(info, meta)),
            ("episode_index", TemplateValue::Int(meta.index)),
        ],
        at,
    )
}

/// `video_path` (the `template`) filled for the episode's `key` video.
pub(super) fn video_path(
    info: &Info,
    template: &str,
    meta: &EpisodeMeta,
    key: &str,
    at: &Location,
) -> Result<String> {
    fill_template(
        template,
        &[
            ("video_key", TemplateValue::Str(key)),
            ("episode_chunk", chunk(info, meta)),
            ("episode_index", TemplateValue::Int(meta.index)),
        ],
        at,
    )
}
