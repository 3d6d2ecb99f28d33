//! The metadata TFDS writes beside an RLDS release's shards (`droid/1.0.1/`), as far as `check`
//! holds the shards to it: `features.json`, the nested feature tree whose image features give
//! the stored JPEG size, and `dataset_info.json`, whose splits give the episodes per shard. Both
//! are the proto3 JSON of TFDS's messages, so 64-bit integers are written as strings.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{DataError, Location, Result, parse_json, read_text};
use crate::tfrecord::TfRecordFile;

pub const FEATURES_FILE: &str = "features.json";
pub const DATASET_INFO_FILE: &str = "dataset_info.json";

/// A proto3 JSON int64: a string by the spec, a number from some writers.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum Int64 {
    Text(String),
    Number(i64),
}

impl Int64 {
    fn value(&self) -> Option<i64> {
        match self {
            Int64::Text(s) => s.trim().parse().ok(),
            Int64::Number(n) => Some(*n),
        }
    }
}

/// One node of the feature tree: a dict of named features, a sequence (`steps`) of one feature,
/// or a leaf; of the leaves only images matter here.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Feature {
    features_dict: Option<FeaturesDict>,
    sequence: Option<Box<Sequence>>,
    image: Option<ImageInfo>,
}

#[derive(Debug, Deserialize)]
struct FeaturesDict {
    features: BTreeMap<String, Feature>,
}

#[derive(Debug, Deserialize)]
struct Sequence {
    feature: Feature,
}

#[derive(Debug, Deserialize)]
struct ImageInfo {
    shape: Shape,
}

#[derive(Debug, Deserialize)]
struct Shape {
    #[serde(default)]
    dimensions: Vec<Int64>,
}

/// `features.json`.
#[derive(Debug)]
pub struct Features {
    pub path: PathBuf,
    root: Feature,
}

impl Features {
    pub fn read(path: &Path) -> Result<Self> {
        Ok(Features {
            path: path.to_path_buf(),
            root: parse_json(path, &read_text(path)?)?,
        })
    }

    /// Width and height of the image feature `key`, named as the shards flatten it
    /// (`steps/observation/wrist_image_left`); `None` where the shape leaves them open (-1).
    pub fn image_size(&self, key: &str) -> Result<Option<(u32, u32)>> {
        let at = || Location::at(&self.path).field(key);
        let mut node = &self.root;
        for part in key.split('/') {
            // A sequence's feature is the dict of its per-step features.
            while let Some(sequence) = &node.sequence {
                node = &sequence.feature;
            }
            node = node
                .features_dict
                .as_ref()
                .and_then(|d| d.features.get(part))
                .ok_or_else(|| {
                    DataError::invalid(at(), format!("a feature `{part}` on the way"), "none")
                })?;
        }
        let dims = node.image.as_ref().map(|i| {
            i.shape
                .dimensions
                .iter()
                .map(Int64::value)
                .collect::<Vec<_>>()
        });
        match dims.as_deref() {
            Some(&[Some(h), Some(w), Some(_)]) if h > 0 && w > 0 => {
                match (w.try_into(), h.try_into()) {
                    (Ok(w), Ok(h)) => Ok(Some((w, h))),
                    _ => Err(DataError::invalid(
                        at(),
                        "an image size that fits 32 bits",
                        format!("{h}×{w}"),
                    )),
                }
            }
            Some(&[Some(-1), _, _] | &[_, Some(-1), _]) => Ok(None),
            _ => Err(DataError::invalid(
                at(),
                "an Image feature of shape [height, width, channels]",
                format!("{dims:?}"),
            )),
        }
    }
}

/// `dataset_info.json`, its splits only.
#[derive(Debug)]
pub struct DatasetInfo {
    pub path: PathBuf,
    splits: Vec<SplitInfo>,
}

#[derive(Debug, Deserialize)]
struct RawDatasetInfo {
    #[serde(default)]
    splits: Vec<SplitInfo>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct SplitInfo {
    name: String,
    #[serde(default)]
    shard_lengths: Vec<Int64>,
}

/// What a shard's file name says: TFDS names them `<name>-<split>.tfrecord-<i>-of-<n>`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShardName {
    pub split: String,
    pub index: usize,
    pub count: usize,
}

impl ShardName {
    pub fn parse(path: &Path) -> Option<Self> {
        let name = path.file_name()?.to_str()?;
        let (stem, numbers) = name.rsplit_once(".tfrecord-")?;
        let (_, split) = stem.rsplit_once('-')?;
        let (index, count) = numbers.split_once("-of-")?;
        Some(ShardName {
            split: split.to_string(),
            index: index.parse().ok()?,
            count: count.parse().ok()?,
        })
    }
}

impl DatasetInfo {
    pub fn read(path: &Path) -> Result<Self> {
        let raw: RawDatasetInfo = parse_json(path, &read_text(path)?)?;
        Ok(DatasetInfo {
            path: path.to_path_buf(),
            splits: raw.splits,
        })
    }

    /// Holds each TFDS-named shard's episode count to its split's `shardLengths`, and, where
    /// `all_shards` says the whole folder was opened, each split's shard count to its list.
    /// Shards named otherwise are not TFDS's and have no entry to compare with.
    pub fn check_shards(&self, shards: &[TfRecordFile], all_shards: bool) -> Vec<DataError> {
        let mut problems = Vec::new();
        let mut found: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
        let named: Vec<(&TfRecordFile, ShardName)> = shards
            .iter()
            .filter_map(|s| Some((s, ShardName::parse(&s.path)?)))
            .collect();
        for (shard, name) in &named {
            let Some((k, split)) = self
                .splits
                .iter()
                .enumerate()
                .find(|(_, s)| s.name == name.split)
            else {
                problems.push(DataError::invalid(
                    Location::at(&self.path).field("splits"),
                    format!(
                        "a split named {:?} (from {})",
                        name.split,
                        shard.path.display()
                    ),
                    format!(
                        "{:?}",
                        self.splits.iter().map(|s| &s.name).collect::<Vec<_>>()
                    ),
                ));
                continue;
            };
            let field = format!("splits[{k}].shardLengths");
            if split.shard_lengths.len() != name.count {
                problems.push(DataError::invalid(
                    Location::at(&self.path).field(field),
                    format!(
                        "{} entries, as {} is one of {}",
                        name.count,
                        shard.path.display(),
                        name.count
                    ),
                    split.shard_lengths.len().to_string(),
                ));
                continue;
            }
            found.entry(&split.name).or_default().push(name.index);
            let listed = split.shard_lengths.get(name.index).and_then(Int64::value);
            if listed != Some(shard.records.len() as i64) {
                problems.push(DataError::invalid(
                    Location::at(&shard.path),
                    format!(
                        "{} episodes ({}, field `{field}[{}]`)",
                        listed.map_or("a number of".into(), |n| n.to_string()),
                        self.path.display(),
                        name.index
                    ),
                    shard.records.len().to_string(),
                ));
            }
        }
        if all_shards {
            for (split, indices) in found {
                let count = named
                    .iter()
                    .find(|(_, n)| n.split == split)
                    .map_or(0, |(_, n)| n.count);
                let missing: Vec<usize> = (0..count).filter(|i| !indices.contains(i)).collect();
                if !missing.is_empty() {
                    let folder = self.path.parent().unwrap_or(Path::new("."));
                    problems.push(DataError::invalid(
                        Location::at(folder),
                        format!("the {count} shards of split {split:?}"),
                        format!("{} (missing shard numbers {missing:?})", indices.len()),
                    ));
                }
            }
        }
        problems
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tfrecord::RecordSpan;

    #[test]
    fn shard_names_follow_the_tfds_pattern() {
        assert_eq!(
            ShardName::parse(Path::new("d/droid-train.tfrecord-00003-of-02048")),
            Some(ShardName {
                split: "train".into(),
                index: 3,
                count: 2048
            })
        );
        assert_eq!(ShardName::parse(Path::new("episodes.tfrecord")), None);
    }

    fn features(json: &str) -> Features {
        Features {
            path: "features.json".into(),
            root: serde_json::from_str(json).unwrap(),
        }
    }

    #[test]
    fn image_sizes_are_found_through_dicts_and_the_steps_sequence() {
        let f = features(
            r#"{"featuresDict": {"features": {"steps": {"sequence": {"feature": {"featuresDict":
                {"features": {"observation": {"featuresDict": {"features": {
                  "wrist": {"image": {"shape": {"dimensions": ["180", "320", "3"]}}},
                  "open": {"image": {"shape": {"dimensions": ["-1", "-1", "3"]}}},
                  "state": {"tensor": {"shape": {"dimensions": ["7"]}}}}}}}}}, "length": "-1"}}}}}"#,
        );
        assert_eq!(
            f.image_size("steps/observation/wrist").unwrap(),
            Some((320, 180))
        );
        assert_eq!(f.image_size("steps/observation/open").unwrap(), None);
        let e = f.image_size("steps/observation/state").unwrap_err();
        assert!(
            e.to_string().starts_with(
                "features.json, field `steps/observation/state`: expected an Image feature"
            ),
            "{e}"
        );
        let e = f.image_size("steps/observation/left").unwrap_err();
        assert!(e.to_string().contains("a feature `left` on the way"), "{e}");
    }

    fn shard(name: &str, episodes: usize) -> TfRecordFile {
        TfRecordFile {
            path: PathBuf::from("d").join(name),
            records: vec![
                RecordSpan {
                    data_offset: 0,
                    len: 0
                };
                episodes
            ],
        }
    }

    #[test]
    fn shard_lengths_and_counts_are_held_to_the_info() {
        let info = DatasetInfo {
            path: "d/dataset_info.json".into(),
            splits: serde_json::from_str(r#"[{"name": "train", "shardLengths": ["2", "3", "1"]}]"#)
                .unwrap(),
        };
        let shards = [
            shard("x-train.tfrecord-00000-of-00003", 2),
            shard("x-train.tfrecord-00001-of-00003", 4),
        ];
        let p: Vec<String> = info
            .check_shards(&shards, true)
            .iter()
            .map(ToString::to_string)
            .collect();
        assert_eq!(
            p,
            [
                "d/x-train.tfrecord-00001-of-00003: expected 3 episodes (d/dataset_info.json, \
                 field `splits[0].shardLengths[1]`), found 4",
                "d: expected the 3 shards of split \"train\", found 2 (missing shard numbers [2])",
            ]
        );
        // One shard opened on its own: only its own count is checked.
        assert!(info.check_shards(&shards[..1], false).is_empty());
        let p = info.check_shards(&[shard("x-test.tfrecord-00000-of-00001", 1)], false);
        assert!(
            p[0].to_string()
                .contains("field `splits`: expected a split named \"test\""),
            "{}",
            p[0]
        );
    }
}
