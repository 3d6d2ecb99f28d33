//! Samples of ScanNet scenes (stage 1 of SPEC §6): one per (description, frame) whose camera
//! sees the described object. The description is the instruction and the caption of the one
//! prompt, whose target is the object's box in that frame's camera coordinates; there is no
//! duration and no action (SPEC §5.2).

use super::{PromptTarget, Sample, SampleConfig};
use crate::actions::ActionChunk;
use crate::error::{DataError, EpisodeKey, Location, Result};
use crate::scannet::{Description, ScanNetDataset, ScanNetScene};
use crate::sidecar::Target;

/// The samples of `dataset` as (index into its descriptions, position into its scene's
/// frames), and the descriptions with none: their object has no box (an excluded class, or no
/// vertices) or, with `require_visible`, no frame sees it.
pub fn grounding_index(dataset: &ScanNetDataset) -> (Vec<(usize, usize)>, Vec<usize>) {
    let mut samples = Vec::new();
    let mut unused = Vec::new();
    for (i, d) in dataset.descriptions.iter().enumerate() {
        let scene = &dataset.scenes[&d.scene_id];
        let before = samples.len();
        if scene.boxes.contains_key(&d.object_id) {
            samples.extend(
                (0..scene.frames.len())
                    .filter(|&p| !dataset.config.require_visible || scene.sees(d.object_id, p))
                    .map(|p| (i, p)),
            );
        }
        if samples.len() == before {
            unused.push(i);
        }
    }
    (samples, unused)
}

/// The sample of `description` seen from `scene.frames[position]`.
pub fn assemble_scene(
    scene: &ScanNetScene,
    description: &Description,
    position: usize,
    fps: f64,
    config: &SampleConfig,
) -> Result<Sample> {
    config.validate()?;
    let episode = || Location::at(&scene.scan_dir).episode(EpisodeKey::Name(scene.id.clone()));
    let frame = scene.frames.get(position).ok_or_else(|| {
        DataError::invalid(
            episode(),
            format!("a frame position below {}", scene.frames.len()),
            position.to_string(),
        )
    })?;
    let (center, size) = scene
        .box_in_camera(description.object_id, position)
        .ok_or_else(|| {
            DataError::invalid(
                episode().frame(frame.number).field("object_id"),
                "an object with a box (not wall/floor/ceiling) and a frame of the scene",
                description.object_id.to_string(),
            )
        })?;
    let target = Target {
        center,
        size: Some(size),
    };
    let mut prompts = vec![PromptTarget::new(
        &description.description,
        Some(&target),
        None,
    )];
    prompts.resize(config.prompts, PromptTarget::padding());
    let (window_frames, timestamps) = config.window(&scene.timestamps(fps), position);
    Ok(Sample {
        episode: EpisodeKey::Name(scene.id.clone()),
        // The export's number (its file name): positions skip the dropped frames.
        frame: frame.number,
        instruction: description.description.clone(),
        window_frames,
        timestamps,
        prompts,
        actions: ActionChunk::empty(config.horizon, config.action_dim),
        state: Vec::new(),
    })
}
