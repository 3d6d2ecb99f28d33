//! The files of a ScanNet + ScanRefer dataset as they lie on disk: ScanRefer's description JSON,
//! the label TSV, a scan's `<scene>.txt` alignment, segment and aggregation JSON, and the
//! SensReader export's pose and intrinsic text files and numbered frames.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::scene::CameraFrame;
use crate::error::{DataError, Location, Result, parse_json, read_text};
use crate::geometry::{IDENTITY4, Mat4};

/// A ScanRefer entry. The file stores ids as strings; they are parsed on reading.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Description {
    pub scene_id: String,
    pub object_id: u32,
    pub ann_id: u32,
    pub object_name: String,
    pub description: String,
}

#[derive(Deserialize)]
struct RawDescription {
    scene_id: String,
    object_id: String,
    ann_id: String,
    object_name: String,
    description: String,
}

pub fn read_descriptions(path: &Path) -> Result<Vec<Description>> {
    let raw: Vec<RawDescription> = parse_json(path, &read_text(path)?)?;
    raw.into_iter()
        .enumerate()
        .map(|(i, r)| {
            let id = |field: &str, v: &str| {
                v.trim().parse::<u32>().map_err(|_| {
                    DataError::invalid(
                        Location::at(path).field(format!("[{i}].{field}")),
                        "a non-negative integer in a string",
                        format!("{v:?}"),
                    )
                })
            };
            Ok(Description {
                object_id: id("object_id", &r.object_id)?,
                ann_id: id("ann_id", &r.ann_id)?,
                scene_id: r.scene_id,
                object_name: r.object_name,
                description: r.description,
            })
        })
        .collect()
}

/// raw_category → nyu40id from `scannetv2-labels.combined.tsv`, kept with its path so that a
/// missing row is reported against the file that lacks it.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelMap {
    pub path: PathBuf,
    pub nyu40: HashMap<String, u32>,
}

impl LabelMap {
    /// The nyu40 id of `label`, which segment group `group` of `aggregation` uses.
    pub(super) fn id(&self, label: &str, aggregation: &Path, group: usize) -> Result<u32> {
        self.nyu40.get(label).copied().ok_or_else(|| {
            DataError::invalid(
                Location::at(&self.path).field("raw_category"),
                format!(
                    "a row for {label:?} (the label of segGroups[{group}] in {})",
                    aggregation.display()
                ),
                "no such row",
            )
        })
    }
}

/// Reads the label map, its columns found by header name.
pub fn read_label_map(path: &Path) -> Result<LabelMap> {
    let text = read_text(path)?;
    let mut lines = text.lines().enumerate();
    let header: Vec<&str> = lines
        .next()
        .map(|(_, l)| l.split('\t').collect())
        .unwrap_or_default();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).ok_or_else(|| {
            DataError::invalid(
                Location::at(path).line(1).field(name),
                "a header column of that name",
                "none",
            )
        })
    };
    let (raw, nyu) = (col("raw_category")?, col("nyu40id")?);
    let mut map = HashMap::new();
    for (n, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split('\t').collect();
        let (Some(label), Some(id)) = (cells.get(raw), cells.get(nyu)) else {
            return Err(DataError::malformed(
                Location::at(path).line(n + 1),
                "TSV",
                format!("{} cells, fewer than the header", cells.len()),
            ));
        };
        let id = id.trim().parse().map_err(|_| {
            DataError::invalid(
                Location::at(path).line(n + 1).field("nyu40id"),
                "an integer",
                format!("{id:?}"),
            )
        })?;
        map.insert(label.to_string(), id);
    }
    Ok(LabelMap {
        path: path.to_path_buf(),
        nyu40: map,
    })
}

/// `axisAlignment` from `<scene>.txt` (row-major 4×4), identity when absent (test scans).
pub fn read_axis_alignment(path: &Path) -> Result<Mat4> {
    let text = read_text(path)?;
    for (n, line) in text.lines().enumerate() {
        // Split on the first " = ": the key is a prefix, not a character set.
        let Some((key, value)) = line.split_once('=') else {
            continue;
        };
        if key.trim() != "axisAlignment" {
            continue;
        }
        let at = || Location::at(path).line(n + 1).field("axisAlignment");
        let values: Vec<f64> = value
            .split_whitespace()
            .map(|v| v.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| DataError::malformed(at(), "number", e))?;
        return matrix4(&values)
            .ok_or_else(|| DataError::invalid(at(), "16 finite numbers", format!("{values:?}")));
    }
    Ok(IDENTITY4)
}

pub(super) fn matrix4(values: &[f64]) -> Option<Mat4> {
    if values.len() != 16 || !values.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut m = IDENTITY4;
    for (i, v) in values.iter().enumerate() {
        m[i / 4][i % 4] = *v;
    }
    Some(m)
}

/// A 4×4 matrix written as 4 lines of 4 numbers (SensReader poses and intrinsics). Values may
/// be `inf`/`nan` (ScanNet has `-inf` poses); the caller decides what to do with them.
pub(super) fn read_matrix_txt(path: &Path) -> Result<[f64; 16]> {
    let text = read_text(path)?;
    let values: Vec<f64> = text
        .split_whitespace()
        .map(|v| v.parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| DataError::malformed(Location::at(path), "4×4 matrix text", e))?;
    <[f64; 16]>::try_from(values.as_slice())
        .map_err(|_| DataError::invalid(Location::at(path), "16 numbers", values.len().to_string()))
}

#[derive(Deserialize)]
pub(super) struct Segs {
    #[serde(rename = "segIndices")]
    pub(super) seg_indices: Vec<u64>,
}

#[derive(Deserialize)]
pub(super) struct Aggregation {
    #[serde(rename = "segGroups")]
    pub(super) seg_groups: Vec<SegGroup>,
}

#[derive(Deserialize)]
pub(super) struct SegGroup {
    #[serde(rename = "objectId")]
    pub(super) object_id: u32,
    pub(super) segments: Vec<u64>,
    pub(super) label: String,
}

/// The segment id of every vertex of `ply_path`'s mesh, from the scan's `segs.json`.
pub(super) fn read_segments(path: &Path, ply_path: &Path, vertices: usize) -> Result<Vec<u64>> {
    let segs: Segs = parse_json(path, &read_text(path)?)?;
    if segs.seg_indices.len() != vertices {
        return Err(DataError::invalid(
            Location::at(path).field("segIndices"),
            format!(
                "{vertices} entries, one per vertex of {}",
                ply_path.display()
            ),
            segs.seg_indices.len().to_string(),
        ));
    }
    Ok(segs.seg_indices)
}

pub(super) fn read_aggregation(path: &Path) -> Result<Vec<SegGroup>> {
    let agg: Aggregation = parse_json(path, &read_text(path)?)?;
    Ok(agg.seg_groups)
}

/// fx, fy, cx, cy of the colour camera, from the export's `intrinsic/intrinsic_color.txt`.
pub(super) fn read_color_intrinsics(export: &Path) -> Result<[f64; 4]> {
    let path = export.join("intrinsic/intrinsic_color.txt");
    let k = read_matrix_txt(&path)?;
    let intrinsics = [k[0], k[5], k[2], k[6]];
    if !intrinsics.iter().all(|v| v.is_finite()) || k[0] <= 0.0 || k[5] <= 0.0 {
        return Err(DataError::invalid(
            Location::at(&path),
            "finite intrinsics with positive focal lengths",
            format!("{intrinsics:?}"),
        ));
    }
    Ok(intrinsics)
}

/// The export's frames with a finite pose, in frame-number order, and the numbers of those
/// whose pose has non-finite values (ScanNet issue #9).
pub(super) fn read_camera_frames(export: &Path) -> Result<(Vec<CameraFrame>, Vec<usize>)> {
    let mut frames = Vec::new();
    let mut skipped = Vec::new();
    for number in numbered_files(&export.join("pose"), "txt")? {
        let values = read_matrix_txt(&export.join(format!("pose/{number}.txt")))?;
        match matrix4(&values) {
            Some(camera_to_world) => frames.push(CameraFrame {
                number,
                camera_to_world,
                color: export.join(format!("color/{number}.jpg")),
                depth: export.join(format!("depth/{number}.png")),
            }),
            None => skipped.push(number),
        }
    }
    Ok((frames, skipped))
}

/// Frame numbers of `dir`'s `<n>.<ext>` files, sorted numerically (SensReader does not pad).
fn numbered_files(dir: &Path, ext: &str) -> Result<Vec<usize>> {
    let entries = std::fs::read_dir(dir).map_err(|e| DataError::io(Location::at(dir), e))?;
    let mut numbers = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| DataError::io(Location::at(dir), e))?
            .path();
        if path.extension().is_some_and(|e| e == ext)
            && let Some(n) = path.file_stem().and_then(|s| s.to_str()?.parse().ok())
        {
            numbers.push(n);
        }
    }
    numbers.sort_unstable();
    Ok(numbers)
}
