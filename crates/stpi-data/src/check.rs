//! `stpi-data check`: validates every episode of a dataset — frame counts, feature shapes,
//! non-finite values, sidecar ranges and overlaps, decodable media — and collects every
//! problem instead of stopping at the first.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;

use crate::config::SourceConfig;
use crate::depth::{decode_depth_png, frames_depth};
use crate::episode::FrameSource;
use crate::error::{DataError, Location, Result};
use crate::image_io::frames_rgb;
use crate::lerobot::LeRobotDataset;
use crate::lerobot::info::Info;
use crate::rlds::RldsDataset;
use crate::sample::sample_frames;
use crate::scannet::ScanNetDataset;
use crate::sidecar::SubtaskSidecar;
use crate::source::EpisodeReader;
use crate::tfds::{DATASET_INFO_FILE, DatasetInfo, FEATURES_FILE, Features};

#[derive(Debug, Default)]
pub struct Report {
    pub dataset: PathBuf,
    pub kind: &'static str,
    pub episodes: usize,
    pub frames: usize,
    pub samples: usize,
    pub problems: Vec<DataError>,
    /// Facts worth knowing that are not errors (skipped frames, unused descriptions).
    pub notes: Vec<String>,
}

/// Guesses how to read `path` for `check` without a config: LeRobot if it has
/// `meta/info.json`, RLDS if it holds `*.tfrecord*` shards, ScanNet if it has `scans/`.
/// LeRobot roles are guessed from feature names and shapes; a config names them exactly.
pub fn detect(path: &Path) -> Result<SourceConfig> {
    if path.join("meta/info.json").exists() {
        let (info, _) = Info::read(&path.join("meta/info.json"))?;
        return Ok(SourceConfig::Lerobot {
            path: path.to_path_buf(),
            weight: 1.0,
            sidecar: None,
            features: guess_lerobot_roles(&info),
        });
    }
    let has_shards = std::fs::read_dir(path).is_ok_and(|entries| {
        entries
            .flatten()
            .any(|e| e.file_name().to_string_lossy().contains(".tfrecord"))
    });
    if has_shards || path.to_string_lossy().contains(".tfrecord") {
        return Ok(SourceConfig::Rlds {
            path: path.to_path_buf(),
            weight: 1.0,
            sidecar: None,
            features: Default::default(),
        });
    }
    if path.join("scans").is_dir() {
        let descriptions = std::fs::read_dir(path)
            .map_err(|e| DataError::io(Location::at(path), e))?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| n.starts_with("ScanRefer") && n.ends_with(".json"))
            .min()
            .unwrap_or_else(|| "ScanRefer_filtered.json".into());
        return Ok(SourceConfig::Scannet {
            path: path.to_path_buf(),
            weight: 1.0,
            layout: crate::scannet::ScanNetConfig {
                descriptions: descriptions.into(),
                ..Default::default()
            },
        });
    }
    Err(DataError::invalid(
        Location::at(path),
        "a LeRobot dataset (meta/info.json), RLDS shards (*.tfrecord*) or a ScanNet root (scans/)",
        "none of them",
    ))
}

fn guess_lerobot_roles(info: &Info) -> crate::lerobot::LeRobotConfig {
    let defaults = crate::lerobot::LeRobotConfig::default();
    let find = |default: &str, len: usize, hints: &[&str]| {
        if info.features.contains_key(default) {
            return default.to_string();
        }
        info.features
            .iter()
            .find(|(k, f)| {
                f.len() == len
                    && f.dtype.starts_with("float")
                    && hints.iter().any(|h| k.contains(h))
            })
            .map_or(default.to_string(), |(k, _)| k.clone())
    };
    let visual = |depth: bool| {
        info.features
            .iter()
            .filter(move |(_, f)| f.is_visual() && f.is_depth_map() == depth)
            .map(|(k, _)| k.clone())
    };
    let views: Vec<String> = visual(false).collect();
    crate::lerobot::LeRobotConfig {
        ee_pose: find(&defaults.ee_pose, 6, &["ee_pose", "cartesian", "eef"]),
        gripper: find(&defaults.gripper, 1, &["gripper"]),
        depth: pair_depth(&views, visual(true).collect()),
        views,
    }
}

/// Pairs each depth feature with the view it was recorded with: the view its key names once
/// "depth" is taken out (`….front_depth` → `….front`), else the first view still unpaired.
fn pair_depth(views: &[String], depth: Vec<String>) -> BTreeMap<String, String> {
    let mut pairs = BTreeMap::new();
    let mut rest = Vec::new();
    for d in depth {
        let stem = d
            .replace("_depth", "")
            .replace(".depth", "")
            .replace("depth", "");
        match views
            .iter()
            .find(|v| **v == stem && !pairs.contains_key(*v))
        {
            Some(v) => {
                pairs.insert(v.clone(), d);
            }
            None => rest.push(d),
        }
    }
    for d in rest {
        if let Some(v) = views.iter().find(|v| !pairs.contains_key(*v)) {
            pairs.insert(v.clone(), d);
        }
    }
    pairs
}

/// Checks one source. Opening problems end the check early (there is nothing to iterate);
/// everything after that is collected.
pub fn check(source: &SourceConfig, progress: &ProgressBar) -> Report {
    let mut report = Report {
        dataset: source.path().to_path_buf(),
        ..Default::default()
    };
    match source {
        SourceConfig::Lerobot {
            path,
            sidecar,
            features,
            ..
        } => {
            report.kind = "LeRobot";
            match LeRobotDataset::open(path, features.clone()) {
                Ok(ds) => {
                    let shapes: Vec<Option<(u32, u32)>> = ds
                        .config
                        .views
                        .iter()
                        .map(|v| match ds.info.features[v.as_str()].shape.as_slice() {
                            [h, w, _] => Some((*w as u32, *h as u32)),
                            _ => None,
                        })
                        .collect();
                    let sidecar = sidecar
                        .clone()
                        .unwrap_or_else(|| path.join("meta/subtasks.jsonl"));
                    check_episodes(
                        &EpisodeReader::LeRobot(ds),
                        &sidecar,
                        &shapes,
                        progress,
                        &mut report,
                    );
                }
                Err(e) => report.problems.push(e),
            }
        }
        SourceConfig::Rlds {
            path,
            sidecar,
            features,
            ..
        } => {
            report.kind = "DROID RLDS";
            match RldsDataset::open(path, features.clone()) {
                Ok(ds) => {
                    let shapes = rlds_image_sizes(&ds, &mut report);
                    check_shard_lengths(&ds, path.is_dir(), &mut report);
                    let refs = ds.records().collect();
                    let reader = EpisodeReader::Rlds(ds, refs);
                    let sidecar = sidecar.clone().unwrap_or_else(|| reader.default_sidecar());
                    check_episodes(&reader, &sidecar, &shapes, progress, &mut report);
                }
                Err(e) => report.problems.push(e),
            }
        }
        SourceConfig::Scannet { path, layout, .. } => {
            report.kind = "ScanNet + ScanRefer";
            match ScanNetDataset::open(path, layout.clone()) {
                Ok(ds) => check_scannet(&ds, progress, &mut report),
                Err(e) => report.problems.push(e),
            }
        }
    }
    progress.finish_and_clear();
    report
}

fn check_episodes(
    reader: &EpisodeReader,
    sidecar_path: &Path,
    shapes: &[Option<(u32, u32)>],
    progress: &ProgressBar,
    report: &mut Report,
) {
    let sidecar = match SubtaskSidecar::read_all(sidecar_path) {
        Ok((sidecar, problems)) => {
            report.problems.extend(problems);
            Some(sidecar)
        }
        Err(e) => {
            report.notes.push(format!(
                "no sub-task sidecar ({e}); no samples can be built"
            ));
            None
        }
    };
    progress.set_length(reader.count() as u64);
    for pos in 0..reader.count() {
        progress.inc(1);
        let episode = match reader.read_unvalidated(pos) {
            Ok(e) => e,
            Err(e) => {
                report.problems.push(e);
                continue;
            }
        };
        report.episodes += 1;
        report.frames += episode.len();
        report.problems.extend(episode.validate());
        if let Some(sidecar) = &sidecar {
            report
                .problems
                .extend(sidecar.check_episode(&episode.key, episode.len()));
            let subtasks = sidecar.get(&episode.key).unwrap_or_default();
            report.samples += sample_frames(subtasks)
                .filter(|&f| f < episode.len())
                .count();
        }
        let all: Vec<usize> = (0..episode.len()).collect();
        for (view, shape) in episode.views.iter().zip(shapes) {
            // Video frames live in their MP4, the others in the episode's own file.
            let file = match &view.frames {
                FrameSource::Video { path, .. } => path,
                FrameSource::Encoded(_) | FrameSource::Files(_) => &episode.source,
            };
            let at = Location::at(file)
                .episode(episode.key.clone())
                .field(view.name.clone());
            match frames_rgb(&view.frames, &at, &all) {
                Ok(frames) => {
                    let wrong = frames
                        .iter()
                        .enumerate()
                        .find(|(_, f)| shape.is_some_and(|s| s != (f.width, f.height)));
                    if let (Some((i, f)), Some((w, h))) = (wrong, shape) {
                        report.problems.push(DataError::invalid(
                            at.clone().frame(i),
                            format!("{w}×{h} pixels (the feature's shape)"),
                            format!("{}×{}", f.width, f.height),
                        ));
                    }
                }
                Err(e) => report.problems.push(e),
            }
            if let Some(depth) = &view.depth {
                let at = at.field(format!("{} depth", view.name));
                if let Err(e) = frames_depth(depth, &at, &all) {
                    report.problems.push(e);
                }
            }
        }
    }
}

/// The stored size of each view's JPEGs from `features.json`, where TFDS wrote one; a view it
/// does not describe as an image is a problem and goes unchecked.
fn rlds_image_sizes(ds: &RldsDataset, report: &mut Report) -> Vec<Option<(u32, u32)>> {
    let unchecked = vec![None; ds.config.views.len()];
    let path = ds.root.join(FEATURES_FILE);
    if !path.exists() {
        report.notes.push(format!(
            "no {} beside the shards; image sizes not checked",
            path.display()
        ));
        return unchecked;
    }
    let features = match Features::read(&path) {
        Ok(f) => f,
        Err(e) => {
            report.problems.push(e);
            return unchecked;
        }
    };
    ds.config
        .views
        .iter()
        .map(|view| {
            features.image_size(view).unwrap_or_else(|e| {
                report.problems.push(e);
                None
            })
        })
        .collect()
}

/// Episodes per shard against `dataset_info.json`'s `shardLengths`, where TFDS wrote one.
fn check_shard_lengths(ds: &RldsDataset, all_shards: bool, report: &mut Report) {
    let path = ds.root.join(DATASET_INFO_FILE);
    if !path.exists() {
        report.notes.push(format!(
            "no {} beside the shards; episode counts not checked",
            path.display()
        ));
        return;
    }
    match DatasetInfo::read(&path) {
        Ok(info) => report
            .problems
            .extend(info.check_shards(&ds.shards, all_shards)),
        Err(e) => report.problems.push(e),
    }
}

fn check_scannet(ds: &ScanNetDataset, progress: &ProgressBar, report: &mut Report) {
    progress.set_length(ds.scenes.len() as u64);
    for scene in ds.scenes.values() {
        progress.inc(1);
        report.episodes += 1;
        report.frames += scene.frames.len();
        if !scene.skipped_frames.is_empty() {
            report.notes.push(format!(
                "{}: {} frame(s) skipped for non-finite poses: {:?}",
                scene.id,
                scene.skipped_frames.len(),
                scene.skipped_frames
            ));
        }
        let episode = scene.episode(ds.config.fps, "");
        let all: Vec<usize> = (0..episode.len()).collect();
        if let Err(e) = frames_rgb(
            &episode.views[0].frames,
            &Location::at(&scene.scan_dir),
            &all,
        ) {
            report.problems.push(e);
        }
        for frame in &scene.frames {
            let decoded = crate::error::read_file(&frame.depth).and_then(|b| {
                decode_depth_png(
                    &Location::at(&frame.depth),
                    &b,
                    crate::scannet::SENS_DEPTH_SHIFT,
                )
            });
            if let Err(e) = decoded {
                report.problems.push(e);
            }
        }
    }
    report.samples = ds.samples.len();
    for &d in &ds.unused_descriptions {
        let desc = &ds.descriptions[d];
        report.notes.push(format!(
            "description {d} ({} object {} {:?}) has no sample: no box (wall/floor/ceiling or no vertices) or no frame sees it",
            desc.scene_id, desc.object_id, desc.object_name
        ));
    }
}
