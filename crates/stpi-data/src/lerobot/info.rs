//! `meta/info.json`, which drives everything else: format version, fps, path templates and the
//! feature table. Unknown keys are ignored, as LeRobot itself does.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use crate::error::{DataError, Location, Result, parse_json, read_text};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Version {
    /// lerobot ≤ 0.3: one parquet and one MP4 per episode, JSONL metadata.
    V21,
    /// lerobot ≥ 0.4: many episodes per file, parquet metadata.
    V30,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    /// `null`, a list, or `{"motors": [...]}` depending on the dataset: kept opaque.
    #[serde(default)]
    pub names: serde_json::Value,
    #[serde(default)]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// Number of scalar values per frame.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn is_visual(&self) -> bool {
        self.dtype == "image" || self.dtype == "video"
    }

    /// LeRobot's depth marker: `info.is_depth_map`, or the older `info.video.is_depth_map`.
    pub fn is_depth_map(&self) -> bool {
        let flag = |key: &str| {
            self.info
                .as_ref()
                .and_then(|i| i.get(key))
                .and_then(serde_json::Value::as_bool)
                .unwrap_or(false)
        };
        flag("is_depth_map") || flag("video.is_depth_map")
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    pub fps: f64,
    pub total_episodes: u64,
    pub total_frames: u64,
    #[serde(default = "default_chunks_size")]
    pub chunks_size: u64,
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
}

fn default_chunks_size() -> u64 {
    1000
}

impl Info {
    pub fn read(path: &Path) -> Result<(Self, Version)> {
        let info: Info = parse_json(path, &read_text(path)?)?;
        let version = match info.codebase_version.as_str() {
            "v2.1" | "v2.0" => Version::V21,
            "v3.0" => Version::V30,
            other => {
                return Err(DataError::Unsupported {
                    at: Box::new(Location::at(path).field("codebase_version")),
                    what: format!("LeRobot format {other:?}"),
                    hint: " (this reader knows v2.0, v2.1 and v3.0)".into(),
                });
            }
        };
        if !(info.fps.is_finite() && info.fps > 0.0) {
            return Err(DataError::invalid(
                Location::at(path).field("fps"),
                "a positive frame rate",
                info.fps.to_string(),
            ));
        }
        Ok((info, version))
    }

    pub fn feature(&self, info_path: &Path, key: &str) -> Result<&Feature> {
        self.features.get(key).ok_or_else(|| {
            DataError::invalid(
                Location::at(info_path).field(format!("features.{key}")),
                "the feature named in the loader config",
                format!(
                    "no such feature (the dataset has: {})",
                    self.features.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }
}

/// Fills a Python format-string path template such as
/// `data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`.
/// Only `{name}` and `{name:0Nd}` occur in LeRobot templates.
pub fn fill_template(
    template: &str,
    values: &[(&str, TemplateValue<'_>)],
    at: &Location,
) -> Result<String> {
    let bad = |what: String| DataError::invalid(at.clone(), "a LeRobot path template", what);
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .map(|c| open + c)
            .ok_or_else(|| bad(format!("unclosed `{{` in {template:?}")))?;
        let spec = &rest[open + 1..close];
        let (name, format) = spec.split_once(':').unwrap_or((spec, ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
            .ok_or_else(|| bad(format!("unknown placeholder `{name}` in {template:?}")))?;
        match (value, format) {
            (TemplateValue::Str(s), "") => out.push_str(s),
            (TemplateValue::Int(v), "") => out.push_str(&v.to_string()),
            (TemplateValue::Int(v), f) => {
                let width = f
                    .strip_prefix('0')
                    .and_then(|w| w.strip_suffix('d'))
                    .and_then(|w| w.parse::<usize>().ok())
                    .ok_or_else(|| bad(format!("format `{f}` in {template:?}")))?;
                out.push_str(&format!("{v:0width$}"));
            }
            (TemplateValue::Str(_), f) => {
                return Err(bad(format!("format `{f}` on a text placeholder")));
            }
        }
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[derive(Debug, Clone, Copy)]
pub enum TemplateValue<'a> {
    Int(u64),
    Str(&'a str),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_both_versions_templates() {
        let at = Location::at("info.json");
        let v21 = fill_template(
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            &[
                ("episode_chunk", TemplateValue::Int(1)),
                ("video_key", TemplateValue::Str("observation.images.top")),
                ("episode_index", TemplateValue::Int(1042)),
            ],
            &at,
        )
        .unwrap();
        assert_eq!(
            v21,
            "videos/chunk-001/observation.images.top/episode_001042.mp4"
        );
        let e = fill_template(
            "data/{chunk:03x}.parquet",
            &[("chunk", TemplateValue::Int(1))],
            &at,
        )
        .unwrap_err();
        assert!(e.to_string().contains("format `03x`"), "{e}");
        let e = fill_template("data/{oops}.parquet", &[], &at).unwrap_err();
        assert!(e.to_string().contains("unknown placeholder `oops`"), "{e}");
    }
}
