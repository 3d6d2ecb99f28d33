//! One ScanNet scene as the reader yields it: its objects' boxes, its RGB-D frames with finite
//! camera poses, and the geometry between them (an object's box in a frame's camera
//! coordinates, whether a frame sees it); as an [`Episode`] without a robot for the loader.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::ScanNetConfig;
use super::boxes::{ObjectBox, bounding_box, compute_boxes};
use super::files::{
    LabelMap, read_aggregation, read_axis_alignment, read_camera_frames, read_color_intrinsics,
    read_segments,
};
use crate::depth::DepthEncoding;
use crate::episode::{DepthSource, Episode, FrameSource, View};
use crate::error::{DataError, EpisodeKey, Location, Result, read_file};
use crate::geometry::{Mat4, Vec3, mat4_mul, rigid_inverse, transform_point};
use crate::image_io::decode_rgb;
use crate::ply;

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
    /// the scene's episode, the loader and [`Sample::window_frames`](crate::sample::Sample::window_frames) index; its `number` is
    /// what [`Sample::frame`](crate::sample::Sample::frame) and messages report.
    pub frames: Vec<CameraFrame>,
    /// Frame numbers whose pose had non-finite values (ScanNet issue #9) and were dropped.
    pub skipped_frames: Vec<usize>,
    /// fx, fy, cx, cy of the colour camera.
    pub color_intrinsics: [f64; 4],
    pub color_size: (u32, u32),
}

impl ScanNetScene {
    /// Reads scene `id`: its mesh, segments and aggregation from `scans/<id>/`, its frames from
    /// the SensReader export `frames/<id>/`.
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
        let seg_indices = read_segments(&segs_path, &ply_path, vertices.len())?;
        let agg_path = scan.join(format!("{id}.aggregation.json"));
        let boxes = compute_boxes(
            &vertices,
            &axis_alignment,
            &seg_indices,
            &read_aggregation(&agg_path)?,
            label_map,
            &agg_path,
        )?;

        let export = root.join(&config.frames).join(id);
        let color_intrinsics = read_color_intrinsics(&export)?;
        let (frames, skipped_frames) = read_camera_frames(&export)?;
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

    /// Seconds of each frame from the scan's start: the exports carry no timestamps, and frame
    /// numbers are kept where SensReader skips frames, so t = number / fps.
    pub fn timestamps(&self, fps: f64) -> Vec<f64> {
        self.frames.iter().map(|f| f.number as f64 / fps).collect()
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
            timestamps: self.timestamps(fps),
            ee_poses: Vec::new(),
            gripper: Vec::new(),
            // No robot, so no state: a ScanNet sample's instruction never has a "State:" part.
            state: Vec::new(),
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
}
