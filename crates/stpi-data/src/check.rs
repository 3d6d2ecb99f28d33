//! `stpi-data check`: validates every episode of a dataset — frame counts, feature shapes,
//! non-finite values, sidecar ranges and overlaps, decodable media — and collects every
//! problem instead of stopping at the first.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;

use crate::config::SourceConfig;
use crate::config::lerobot_with_state;
use crate::depth::{decode_depth_png, frames_depth};
use crate::episode::FrameSource;
use crate::error::{DataError, Location, Result};
use crate::image_io::frames_rgb;
use crate::lerobot::info::Info;
use crate::lerobot::roles::Gap;
use crate::lerobot::{LeRobotConfig, LeRobotDataset};
use crate::rlds::RldsDataset;
use crate::sample::sample_frames;
use crate::scannet::ScanNetDataset;
use crate::sidecar::SubtaskSidecar;
use crate::source::{EpisodeReader, ScanNetSource};
use crate::subtasks::{SubtaskMode, missing_sidecar, whole_episode};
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
    /// The source settings the check used, as lines of a `[[data.sources]]` table (guesses filled
    /// in), so a bare dataset's mapping can be pasted into a config.
    pub mapping: Vec<String>,
    /// Roles no guess could fill, as what to set ([`Mapping::Guessed`] only; from a config
    /// they are problems).
    pub to_set: Vec<String>,
}

/// Where a checked source's settings come from, which decides what a mapping gap is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mapping {
    /// Guessed from a bare dataset by [`detect`]: the format is checked, and a role no guess
    /// fills is reported as what to set.
    Guessed,
    /// Given by a data config: every gap is a problem, as it would stop training.
    Config,
}

/// Guesses how to read `path` for `check` without a config: LeRobot if it has
/// `meta/info.json`, RLDS if it holds `*.tfrecord*` shards, ScanNet if it has `scans/`.
/// LeRobot roles left unguessed stay unset (see [`LeRobotConfig::filled`]); sub-tasks come
/// from the sidecar where its file exists, else from whole episodes ([`crate::subtasks`]).
pub fn detect(path: &Path) -> Result<SourceConfig> {
    let subtasks_for = |root: &Path| match root.join(SIDECAR).exists() {
        true => SubtaskMode::Sidecar,
        false => SubtaskMode::Episode,
    };
    if path.join("meta/info.json").exists() {
        let (info, _) = Info::read(&path.join("meta/info.json"))?;
        let (mut features, _) = LeRobotConfig::default().filled(&info);
        let depth = info
            .features
            .iter()
            .filter(|(_, f)| f.is_visual() && f.is_depth_map())
            .map(|(k, _)| k.clone())
            .collect();
        features.depth = pair_depth(&features.views, depth);
        return Ok(SourceConfig::Lerobot {
            path: path.to_path_buf(),
            weight: 1.0,
            sidecar: None,
            subtasks: subtasks_for(path),
            features,
            state: None,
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
            subtasks: subtasks_for(&crate::rlds::dataset_folder(path)),
            features: Default::default(),
            state: None,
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

/// The default sidecar, relative to an episode dataset's root.
const SIDECAR: &str = "meta/subtasks.jsonl";

/// A TOML basic string (JSON's escapes are TOML's for the text a feature key holds).
fn quoted(text: &str) -> String {
    serde_json::Value::from(text).to_string()
}

fn mapping_lines(subtasks: SubtaskMode, features: Option<&LeRobotConfig>) -> Vec<String> {
    let mode = match subtasks {
        SubtaskMode::Sidecar => "sidecar",
        SubtaskMode::Episode => "episode",
    };
    let mut lines = vec![format!("subtasks = {}", quoted(mode))];
    let Some(f) = features else {
        return lines;
    };
    lines.push("[data.sources.features]".into());
    for (role, reference) in [("ee_pose", &f.ee_pose), ("gripper", &f.gripper)] {
        lines.push(match reference {
            Some(r) => format!("{role} = {}", quoted(r)),
            None => format!("# {role} = ?   (not found: see below)"),
        });
    }
    let list = |items: Vec<String>| items.join(", ");
    lines.push(format!(
        "views = [{}]",
        list(f.views.iter().map(|v| quoted(v)).collect())
    ));
    if !f.depth.is_empty() {
        let pairs = f
            .depth
            .iter()
            .map(|(v, d)| format!("{} = {}", quoted(v), quoted(d)))
            .collect();
        lines.push(format!("depth = {{ {} }}", list(pairs)));
    }
    lines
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
pub fn check(source: &SourceConfig, mapping: Mapping, progress: &ProgressBar) -> Report {
    let mut report = Report {
        dataset: source.path().to_path_buf(),
        ..Default::default()
    };
    match source {
        SourceConfig::Lerobot {
            path,
            sidecar,
            subtasks,
            features,
            state,
            ..
        } => {
            report.kind = "LeRobot";
            let sidecar = sidecar.clone().unwrap_or_else(|| path.join(SIDECAR));
            let opened = LeRobotDataset::open_mapping(path, features.clone())
                .and_then(|(ds, gaps)| Ok((lerobot_with_state(ds, state.as_ref())?, gaps)));
            match opened {
                Ok((ds, gaps)) => {
                    report.mapping = mapping_lines(*subtasks, Some(&ds.config));
                    report_gaps(gaps, mapping, &path.join("meta/info.json"), &mut report);
                    let shapes = lerobot_image_sizes(&ds);
                    let reader = EpisodeReader::LeRobot(ds);
                    let sidecar = (sidecar.as_path(), *subtasks);
                    check_episodes(&reader, sidecar, &shapes, progress, &mut report);
                }
                Err(e) => report.problems.push(e),
            }
        }
        SourceConfig::Rlds {
            path,
            sidecar,
            subtasks,
            features,
            state,
            ..
        } => {
            report.kind = "DROID RLDS";
            report.mapping = mapping_lines(*subtasks, None);
            match RldsDataset::open(path, features.clone()) {
                Ok(mut ds) => {
                    ds.state = state.clone();
                    let shapes = rlds_image_sizes(&ds, &mut report);
                    check_shard_lengths(&ds, path.is_dir(), &mut report);
                    let refs = ds.records().collect();
                    let reader = EpisodeReader::Rlds(ds, refs);
                    let sidecar = sidecar.clone().unwrap_or_else(|| reader.default_sidecar());
                    let sidecar = (sidecar.as_path(), *subtasks);
                    check_episodes(&reader, sidecar, &shapes, progress, &mut report);
                }
                Err(e) => report.problems.push(e),
            }
        }
        SourceConfig::Scannet { path, layout, .. } => {
            report.kind = "ScanNet + ScanRefer";
            match ScanNetDataset::open(path, layout.clone()) {
                Ok(ds) => check_scannet(&ScanNetSource::open(ds), progress, &mut report),
                Err(e) => report.problems.push(e),
            }
        }
    }
    progress.finish_and_clear();
    report
}

/// Feature roles the mapping could not settle: to be set in the config when they were guessed,
/// problems when the config named them.
fn report_gaps(gaps: Vec<Gap>, mapping: Mapping, info: &Path, report: &mut Report) {
    for gap in gaps {
        match mapping {
            Mapping::Guessed => report.to_set.push(format!(
                "`{}` in [data.sources.features]: {}; found {}",
                gap.role, gap.expected, gap.found
            )),
            Mapping::Config => report.problems.push(gap.into_error(info)),
        }
    }
}

/// (width, height) of each view as `meta/info.json` declares it; `None` where the feature's
/// shape is not [height, width, channels].
fn lerobot_image_sizes(ds: &LeRobotDataset) -> Vec<Option<(u32, u32)>> {
    ds.config
        .views
        .iter()
        .map(|v| match ds.info.features[v.as_str()].shape.as_slice() {
            [h, w, _] => Some((*w as u32, *h as u32)),
            _ => None,
        })
        .collect()
}

/// The sidecar a source names (read only when `mode` asks for it), by the rule of
/// [`crate::subtasks`]: a missing file is a problem where the sidecar is required.
fn read_sidecar_for_check(
    (path, mode): (&Path, SubtaskMode),
    report: &mut Report,
) -> Option<SubtaskSidecar> {
    match (mode, path.exists()) {
        (SubtaskMode::Episode, present) => {
            report.notes.push(match present {
                false => format!(
                    "no sub-task sidecar at {}: {}",
                    path.display(),
                    mode.describe()
                ),
                true => format!("{} is not read: {}", path.display(), mode.describe()),
            });
            None
        }
        (SubtaskMode::Sidecar, false) => {
            report.problems.push(missing_sidecar(path));
            None
        }
        (SubtaskMode::Sidecar, true) => match SubtaskSidecar::read_all(path) {
            Ok((sidecar, problems)) => {
                report.problems.extend(problems);
                Some(sidecar)
            }
            Err(e) => {
                report.problems.push(e);
                None
            }
        },
    }
}

fn check_episodes(
    reader: &EpisodeReader,
    subtasks: (&Path, SubtaskMode),
    shapes: &[Option<(u32, u32)>],
    progress: &ProgressBar,
    report: &mut Report,
) {
    let sidecar = read_sidecar_for_check(subtasks, report);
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
        } else if subtasks.1 == SubtaskMode::Episode {
            match whole_episode(&episode) {
                Ok(whole) => report.samples += sample_frames(&whole).count(),
                Err(e) => report.problems.push(e),
            }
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

fn check_scannet(source: &ScanNetSource, progress: &ProgressBar, report: &mut Report) {
    let ds = &source.dataset;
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
    report.samples = source.samples.len();
    for &d in &source.unused_descriptions {
        let desc = &ds.descriptions[d];
        report.notes.push(format!(
            "description {d} ({} object {} {:?}) has no sample: no box (wall/floor/ceiling or no vertices) or no frame sees it",
            desc.scene_id, desc.object_id, desc.object_name
        ));
    }
}
