//! ScanNet v2 scenes with ScanRefer / Scan2Cap descriptions (stage 1 of SPEC §6).
//!
//! A scene is read from the files ScanRefer downloads (`_vh_clean_2.ply`, `.aggregation.json`,
//! `_vh_clean_2.0.010000.segs.json`, `<scene>.txt`) plus the SensReader export
//! (`color/<i>.jpg`, `depth/<i>.png`, `pose/<i>.txt`, `intrinsic/`). Objects (their vertices,
//! class and aligned-frame box) are found exactly as ScanRefer's
//! `load_scannet_data.py`/`batch_load_scannet_data.py` do; a sample's target is the box of the
//! object's vertices taken in the current frame's camera coordinates (SPEC §5.1).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::actions::ActionChunk;
use crate::depth::DepthEncoding;
use crate::episode::{DepthSource, Episode, FrameSource, View};
use crate::error::{DataError, EpisodeKey, Location, Result, parse_json, read_file, read_text};
use crate::geometry::{IDENTITY4, Mat4, Vec3, mat4_mul, rigid_inverse, transform_point};
use crate::image_io::decode_rgb;
use crate::ply;
use crate::sample::{PromptTarget, Sample, SampleConfig};

/// nyu40 classes ScanRefer drops: unannotated, wall, floor, ceiling. Descriptions of these
/// objects have no box.
const EXCLUDED_NYU40: [u32; 4] = [0, 1, 2, 22];

/// Where the parts of a ScanNet + ScanRefer dataset are, relative to its root.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanNetConfig {
    /// Holds `<scene_id>/` folders as ScanNet releases them.
    pub scans: PathBuf,
    /// Holds `<scene_id>/{color,depth,pose,intrinsic}` written by SensReader.
    pub frames: PathBuf,
    /// A ScanRefer (or Scan2Cap, same format) JSON array.
    pub descriptions: PathBuf,
    /// `scannetv2-labels.combined.tsv`: raw_category → nyu40id.
    pub label_map: PathBuf,
    /// The exports carry no timestamps; ScanNet streams at 30 Hz and frame numbers are kept
    /// when SensReader skips frames, so t = number / fps.
    pub fps: f64,
    /// Only frames whose camera sees the box centre (in front, inside the colour image) are
    /// samples.
    pub require_visible: bool,
}

impl Default for ScanNetConfig {
    fn default() -> Self {
        ScanNetConfig {
            scans: "scans".into(),
            frames: "frames".into(),
            descriptions: "ScanRefer_filtered.json".into(),
            label_map: "scannetv2-labels.combined.tsv".into(),
            fps: 30.0,
            require_visible: true,
        }
    }
}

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
    fn id(&self, label: &str, aggregation: &Path, group: usize) -> Result<u32> {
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

fn matrix4(values: &[f64]) -> Option<Mat4> {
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
fn read_matrix_txt(path: &Path) -> Result<[f64; 16]> {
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
struct Segs {
    #[serde(rename = "segIndices")]
    seg_indices: Vec<u64>,
}

#[derive(Deserialize)]
struct Aggregation {
    #[serde(rename = "segGroups")]
    seg_groups: Vec<SegGroup>,
}

#[derive(Deserialize)]
struct SegGroup {
    #[serde(rename = "objectId")]
    object_id: u32,
    segments: Vec<u64>,
    label: String,
}

/// An annotated object: ScanRefer's box of it in the axis-aligned scene frame, and its mesh
/// vertices, from which its box in any camera frame is taken (SPEC §5.1).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObjectBox {
    pub label: String,
    pub nyu40: u32,
    pub center: Vec3,
    pub size: Vec3,
    /// The object's vertices as the PLY stores them, in the original ScanNet frame where the
    /// SensReader poses live: a camera-frame box needs no detour through the aligned frame.
    /// Kept at the file's f32 (a few hundred KB per scene).
    #[serde(skip)]
    pub vertices: Vec<[f32; 3]>,
}

/// The object computation of ScanRefer's preprocessing, step for step (its numbering in
/// shared/reference/dataset-formats.md §1.4): later segment groups overwrite the semantic and
/// instance labels of segments they share with earlier ones, an object's class is the label of
/// the first vertex of its first segment, boxes are taken over the `alignment`-transformed
/// vertices, and excluded classes are dropped.
fn compute_boxes(
    vertices: &[[f32; 3]],
    alignment: &Mat4,
    seg_indices: &[u64],
    groups: &[SegGroup],
    label_map: &LabelMap,
    aggregation_path: &Path,
) -> Result<BTreeMap<u32, ObjectBox>> {
    let mut seg_to_verts: HashMap<u64, Vec<usize>> = HashMap::new();
    for (v, seg) in seg_indices.iter().enumerate() {
        seg_to_verts.entry(*seg).or_default().push(v);
    }
    // Python dicts keep first-insertion order and a re-assigned key keeps its place.
    let mut object_segs: Vec<(u32, &[u64], &str)> = Vec::new();
    // (label, the first group using it, its segments)
    let mut label_segs: Vec<(&str, usize, Vec<u64>)> = Vec::new();
    for (j, g) in groups.iter().enumerate() {
        let inst = g.object_id + 1;
        match object_segs.iter_mut().find(|(i, _, _)| *i == inst) {
            Some(entry) => *entry = (inst, &g.segments, &g.label),
            None => object_segs.push((inst, &g.segments, &g.label)),
        }
        match label_segs.iter_mut().find(|(l, _, _)| *l == g.label) {
            Some((_, _, segs)) => segs.extend(&g.segments),
            None => label_segs.push((&g.label, j, g.segments.clone())),
        }
    }
    for (j, g) in groups.iter().enumerate() {
        if let Some(seg) = g.segments.iter().find(|s| !seg_to_verts.contains_key(s)) {
            return Err(DataError::invalid(
                Location::at(aggregation_path).field(format!("segGroups[{j}].segments")),
                "segment ids that occur in the segs.json",
                seg.to_string(),
            ));
        }
    }
    let verts_of = |seg: u64| {
        seg_to_verts
            .get(&seg)
            .map(Vec::as_slice)
            .unwrap_or_default()
    };
    let mut sem = vec![0u32; vertices.len()];
    for (label, group, segs) in &label_segs {
        let id = label_map.id(label, aggregation_path, *group)?;
        for &seg in segs {
            for &v in verts_of(seg) {
                sem[v] = id;
            }
        }
    }
    let mut ins = vec![0u32; vertices.len()];
    let mut class_of: HashMap<u32, u32> = HashMap::new();
    for (inst, segs, _) in &object_segs {
        for &seg in *segs {
            let verts = verts_of(seg);
            for &v in verts {
                ins[v] = *inst;
            }
            if let Some(&first) = verts.first() {
                class_of.entry(*inst).or_insert(sem[first]);
            }
        }
    }
    let mut boxes = BTreeMap::new();
    for (inst, _, label) in &object_segs {
        let nyu40 = class_of.get(inst).copied().unwrap_or(0);
        if EXCLUDED_NYU40.contains(&nyu40) {
            continue;
        }
        let mine: Vec<[f32; 3]> = vertices
            .iter()
            .zip(&ins)
            .filter(|(_, i)| *i == inst)
            .map(|(v, _)| *v)
            .collect();
        let aligned = mine
            .iter()
            .map(|v| transform_point(alignment, v.map(f64::from)));
        let Some((center, size)) = bounding_box(aligned) else {
            continue; // every vertex went to a later object
        };
        boxes.insert(
            inst - 1,
            ObjectBox {
                label: label.to_string(),
                nyu40,
                center,
                size,
                vertices: mine,
            },
        );
    }
    Ok(boxes)
}

/// Centre and size of the axis-aligned box of `points`; `None` when there are none.
fn bounding_box(points: impl Iterator<Item = Vec3>) -> Option<(Vec3, Vec3)> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo[0] <= hi[0]).then(|| {
        (
            [0, 1, 2].map(|d| (lo[d] + hi[d]) / 2.0),
            [0, 1, 2].map(|d| hi[d] - lo[d]),
        )
    })
}

/// SensReader's `depth_shift`: exported depth PNGs hold millimetres.
pub const SENS_DEPTH_SHIFT: f32 = 1000.0;

/// One exported RGB-D frame with a finite pose.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// SensReader's frame number (the file name).
    pub number: usize,
    /// Camera → world in the original (unaligned) ScanNet frame; OpenCV camera axes.
    pub camera_to_world: Mat4,
    pub color: PathBuf,
    pub depth: PathBuf,
}

#[derive(Debug, Clone)]
pub struct ScanNetScene {
    pub id: String,
    /// The scene's `scans/<id>` folder, for error messages.
    pub scan_dir: PathBuf,
    pub axis_alignment: Mat4,
    /// Kept-class boxes by ScanRefer `object_id`.
    pub boxes: BTreeMap<u32, ObjectBox>,
    /// Frames with finite poses, in frame-number order. A frame's position in this list is what
    /// the scene's episode, the loader and [`Sample::window_frames`] index; its `number` is
    /// what [`Sample::frame`] and messages report.
    pub frames: Vec<CameraFrame>,
    /// Frame numbers whose pose had non-finite values (ScanNet issue #9) and were dropped.
    pub skipped_frames: Vec<usize>,
    /// fx, fy, cx, cy of the colour camera.
    pub color_intrinsics: [f64; 4],
    pub color_size: (u32, u32),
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

impl ScanNetScene {
    pub fn read(
        root: &Path,
        config: &ScanNetConfig,
        id: &str,
        label_map: &LabelMap,
    ) -> Result<Self> {
        let scan = root.join(&config.scans).join(id);
        let axis_alignment = read_axis_alignment(&scan.join(format!("{id}.txt")))?;
        let ply_path = scan.join(format!("{id}_vh_clean_2.ply"));
        let vertices = ply::read_vertices(&ply_path)?;
        let segs_path = scan.join(format!("{id}_vh_clean_2.0.010000.segs.json"));
        let segs: Segs = parse_json(&segs_path, &read_text(&segs_path)?)?;
        if segs.seg_indices.len() != vertices.len() {
            return Err(DataError::invalid(
                Location::at(&segs_path).field("segIndices"),
                format!(
                    "{} entries, one per vertex of {}",
                    vertices.len(),
                    ply_path.display()
                ),
                segs.seg_indices.len().to_string(),
            ));
        }
        let agg_path = scan.join(format!("{id}.aggregation.json"));
        let agg: Aggregation = parse_json(&agg_path, &read_text(&agg_path)?)?;
        let boxes = compute_boxes(
            &vertices,
            &axis_alignment,
            &segs.seg_indices,
            &agg.seg_groups,
            label_map,
            &agg_path,
        )?;

        let export = root.join(&config.frames).join(id);
        let intrinsic_path = export.join("intrinsic/intrinsic_color.txt");
        let k = read_matrix_txt(&intrinsic_path)?;
        let color_intrinsics = [k[0], k[5], k[2], k[6]];
        if !color_intrinsics.iter().all(|v| v.is_finite()) || k[0] <= 0.0 || k[5] <= 0.0 {
            return Err(DataError::invalid(
                Location::at(&intrinsic_path),
                "finite intrinsics with positive focal lengths",
                format!("{color_intrinsics:?}"),
            ));
        }
        let mut frames = Vec::new();
        let mut skipped_frames = Vec::new();
        for number in numbered_files(&export.join("pose"), "txt")? {
            let pose_path = export.join(format!("pose/{number}.txt"));
            let values = read_matrix_txt(&pose_path)?;
            match matrix4(&values) {
                Some(camera_to_world) => frames.push(CameraFrame {
                    number,
                    camera_to_world,
                    color: export.join(format!("color/{number}.jpg")),
                    depth: export.join(format!("depth/{number}.png")),
                }),
                None => skipped_frames.push(number),
            }
        }
        let first = frames.first().ok_or_else(|| {
            DataError::invalid(
                Location::at(export.join("pose")),
                "at least one frame with a finite pose",
                format!("{} frames, none finite", skipped_frames.len()),
            )
        })?;
        let first_image = decode_rgb(&Location::at(&first.color), &read_file(&first.color)?)?;
        let color_size = (first_image.width, first_image.height);
        Ok(ScanNetScene {
            id: id.to_string(),
            scan_dir: scan,
            axis_alignment,
            boxes,
            frames,
            skipped_frames,
            color_intrinsics,
            color_size,
        })
    }

    /// Aligned scene frame → camera frame of `frames[position]`: (A · T_cam→world)⁻¹.
    fn aligned_to_camera(&self, position: usize) -> Option<Mat4> {
        let frame = self.frames.get(position)?;
        Some(rigid_inverse(&mat4_mul(
            &self.axis_alignment,
            &frame.camera_to_world,
        )))
    }

    /// Centre and size of the axis-aligned box of the object's mesh vertices in the camera frame
    /// of `frames[position]` (SPEC §5.1). Boxing the vertices, not the corners of ScanRefer's
    /// aligned box, keeps the box tight: unless the camera's axes happen to line up with the
    /// aligned frame's, the box around the rotated corners is wider than the object.
    pub fn box_in_camera(&self, object_id: u32, position: usize) -> Option<(Vec3, Vec3)> {
        let b = self.boxes.get(&object_id)?;
        // The vertices are in the original frame, like the pose: camera ← world is all it takes.
        let world_to_camera = rigid_inverse(&self.frames.get(position)?.camera_to_world);
        bounding_box(
            b.vertices
                .iter()
                .map(|v| transform_point(&world_to_camera, v.map(f64::from))),
        )
    }

    /// Whether the centre of ScanRefer's box is in front of the camera and projects inside the
    /// colour image. That centre is one fixed point per object, so testing every frame at
    /// opening costs one transform per frame rather than one per vertex.
    pub fn sees(&self, object_id: u32, position: usize) -> bool {
        let (Some(b), Some(m)) = (self.boxes.get(&object_id), self.aligned_to_camera(position))
        else {
            return false;
        };
        let c = transform_point(&m, b.center);
        let [fx, fy, cx, cy] = self.color_intrinsics;
        let (w, h) = self.color_size;
        let (u, v) = (fx * c[0] / c[2] + cx, fy * c[1] / c[2] + cy);
        c[2] > 0.0 && (0.0..f64::from(w)).contains(&u) && (0.0..f64::from(h)).contains(&v)
    }

    /// The scene's finite-pose frames as an episode without a robot, so the loader's window
    /// and image code serve ScanNet too.
    pub fn episode(&self, fps: f64, instruction: &str) -> Episode {
        Episode {
            key: EpisodeKey::Name(self.id.clone()),
            source: self
                .frames
                .first()
                .and_then(|f| f.color.parent())
                .map(Path::to_path_buf)
                .unwrap_or_default(),
            instruction: instruction.to_string(),
            fps,
            timestamps: self.frames.iter().map(|f| f.number as f64 / fps).collect(),
            ee_poses: Vec::new(),
            gripper: Vec::new(),
            views: vec![View {
                name: "color".into(),
                frames: FrameSource::Files(self.frames.iter().map(|f| f.color.clone()).collect()),
                depth: Some(DepthSource {
                    frames: FrameSource::Files(
                        self.frames.iter().map(|f| f.depth.clone()).collect(),
                    ),
                    encoding: DepthEncoding::Units {
                        per_metre: SENS_DEPTH_SHIFT,
                    },
                }),
            }],
        }
    }

    /// The ScanNet sample of SPEC §5.2: the description as instruction, one prompt whose
    /// caption is the description and whose target is the camera-frame box, no duration, no
    /// actions.
    pub fn sample(
        &self,
        description: &Description,
        position: usize,
        fps: f64,
        config: &SampleConfig,
    ) -> Result<Sample> {
        config.validate()?;
        let episode = || Location::at(&self.scan_dir).episode(EpisodeKey::Name(self.id.clone()));
        let frame = self.frames.get(position).ok_or_else(|| {
            DataError::invalid(
                episode(),
                format!("a frame position below {}", self.frames.len()),
                position.to_string(),
            )
        })?;
        let at = || episode().frame(frame.number);
        let (center, size) = self
            .box_in_camera(description.object_id, position)
            .ok_or_else(|| {
                DataError::invalid(
                    at().field("object_id"),
                    "an object with a box (not wall/floor/ceiling) and a frame of the scene",
                    description.object_id.to_string(),
                )
            })?;
        let target = crate::sidecar::Target {
            center,
            size: Some(size),
        };
        let mut prompts = vec![PromptTarget::new(
            &description.description,
            Some(&target),
            None,
        )];
        prompts.resize(config.prompts, PromptTarget::padding());
        let window_frames = config.window_frames(position);
        let now = frame.number as f64 / fps;
        Ok(Sample {
            episode: EpisodeKey::Name(self.id.clone()),
            // The export's number (its file name): positions skip the dropped frames.
            frame: frame.number,
            instruction: description.description.clone(),
            timestamps: window_frames
                .iter()
                .map(|&p| (self.frames[p].number as f64 / fps - now) as f32)
                .collect(),
            window_frames,
            prompts,
            actions: ActionChunk::empty(config.horizon, config.action_dim),
        })
    }
}

/// A ScanNet + ScanRefer dataset: the scenes its descriptions name and the (description,
/// frame) pairs that make samples.
#[derive(Debug, Clone)]
pub struct ScanNetDataset {
    pub root: PathBuf,
    pub config: ScanNetConfig,
    pub descriptions: Vec<Description>,
    pub scenes: BTreeMap<String, ScanNetScene>,
    /// (index into `descriptions`, position into its scene's `frames`).
    pub samples: Vec<(usize, usize)>,
    /// Descriptions with no sample: their object has no box (an excluded class, or no
    /// vertices) or no frame sees it.
    pub unused_descriptions: Vec<usize>,
}

impl ScanNetDataset {
    pub fn open(root: &Path, config: ScanNetConfig) -> Result<Self> {
        let descriptions = read_descriptions(&root.join(&config.descriptions))?;
        let label_map = read_label_map(&root.join(&config.label_map))?;
        let mut scenes = BTreeMap::new();
        for d in &descriptions {
            if !scenes.contains_key(&d.scene_id) {
                let scene = ScanNetScene::read(root, &config, &d.scene_id, &label_map)?;
                scenes.insert(d.scene_id.clone(), scene);
            }
        }
        let mut samples = Vec::new();
        let mut unused_descriptions = Vec::new();
        for (i, d) in descriptions.iter().enumerate() {
            let scene = &scenes[&d.scene_id];
            let before = samples.len();
            if scene.boxes.contains_key(&d.object_id) {
                samples.extend(
                    (0..scene.frames.len())
                        .filter(|&p| !config.require_visible || scene.sees(d.object_id, p))
                        .map(|p| (i, p)),
                );
            }
            if samples.len() == before {
                unused_descriptions.push(i);
            }
        }
        Ok(ScanNetDataset {
            root: root.to_path_buf(),
            config,
            descriptions,
            scenes,
            samples,
            unused_descriptions,
        })
    }

    pub fn sample(&self, index: usize, config: &SampleConfig) -> Result<Sample> {
        let &(d, position) = self.samples.get(index).ok_or_else(|| {
            DataError::invalid(
                Location::at(&self.root),
                format!("a sample index below {}", self.samples.len()),
                index.to_string(),
            )
        })?;
        let description = &self.descriptions[d];
        self.scenes[&description.scene_id].sample(description, position, self.config.fps, config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(object_id: u32, segments: &[u64], label: &str) -> SegGroup {
        SegGroup {
            object_id,
            segments: segments.to_vec(),
            label: label.into(),
        }
    }

    fn labels(rows: &[(&str, u32)]) -> LabelMap {
        LabelMap {
            path: "labels.tsv".into(),
            nyu40: rows.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        }
    }

    #[test]
    fn later_groups_win_shared_segments_and_walls_are_dropped() {
        // Vertices: 0–1 segment 7, 2–3 segment 42, 4 segment 99 (shared), 5 segment 13 (wall).
        let vertices = [
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            [3.0, 0.0, 0.0],
            [4.0, 2.0, 0.5],
            [2.0, 0.5, 0.5],
            [9.0, 9.0, 9.0],
        ];
        let segs = [7, 7, 42, 42, 99, 13];
        let groups = [
            group(0, &[7, 99], "chair"),
            group(1, &[42, 99], "table"),
            group(2, &[13], "wall"),
        ];
        let labels = labels(&[("chair", 5), ("table", 7), ("wall", 1)]);
        let boxes = compute_boxes(
            &vertices,
            &IDENTITY4,
            &segs,
            &groups,
            &labels,
            Path::new("a.json"),
        )
        .unwrap();
        assert_eq!(boxes.len(), 2);
        assert_eq!(boxes[&0].center, [0.5, 0.5, 0.5]);
        assert_eq!(boxes[&0].size, [1.0, 1.0, 1.0]);
        // The shared vertex (2, 0.5, 0.5) belongs to the table.
        assert_eq!(boxes[&1].center, [3.0, 1.0, 0.25]);
        assert_eq!(boxes[&1].size, [2.0, 2.0, 0.5]);
        assert_eq!(boxes[&1].nyu40, 7);
        assert_eq!(boxes[&1].vertices, [vertices[2], vertices[3], vertices[4]]);
    }

    #[test]
    fn boxes_are_taken_after_the_alignment_and_vertices_kept_before_it() {
        // A 90° turn about z: (x, y, z) → (−y, x, z), so the 2 × 1 × 1 box becomes 1 × 2 × 1.
        let mut quarter = IDENTITY4;
        quarter[0][..2].copy_from_slice(&[0.0, -1.0]);
        quarter[1][..2].copy_from_slice(&[1.0, 0.0]);
        let vertices = [[0.0, 0.0, 0.0], [2.0, 1.0, 1.0]];
        let boxes = compute_boxes(
            &vertices,
            &quarter,
            &[3, 3],
            &[group(0, &[3], "chair")],
            &labels(&[("chair", 5)]),
            Path::new("a.json"),
        )
        .unwrap();
        assert_eq!(boxes[&0].center, [-0.5, 1.0, 0.5]);
        assert_eq!(boxes[&0].size, [1.0, 2.0, 1.0]);
        assert_eq!(boxes[&0].vertices, vertices);
    }

    #[test]
    fn a_missing_label_row_names_the_tsv_and_a_bad_segment_the_aggregation() {
        let labels = labels(&[("chair", 5)]);
        let e = compute_boxes(
            &[[0.0; 3]],
            &IDENTITY4,
            &[1],
            &[group(0, &[1], "chair"), group(1, &[1], "sofa")],
            &labels,
            Path::new("a.json"),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "labels.tsv, field `raw_category`: expected a row for \"sofa\" (the label of \
             segGroups[1] in a.json), found no such row"
        );
        let e = compute_boxes(
            &[[0.0; 3]],
            &IDENTITY4,
            &[1],
            &[group(0, &[2], "chair")],
            &labels,
            Path::new("a.json"),
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("a.json, field `segGroups[0].segments`"),
            "{e}"
        );
    }
}
