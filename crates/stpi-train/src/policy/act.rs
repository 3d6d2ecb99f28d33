//! One plan from one observed window: the K prompts decoded greedily (caption, box, duration)
//! and the H-step chunk sampled with T Euler steps and denormalised. The rollout over a
//! recording ([`super::rollout`]) and live serving (`stpi-serve`, through [`LiveWindow`]) both
//! act through [`act`], so a served policy plans exactly as `stpi-infer` does.

use burn::tensor::Device;
use serde::Serialize;
use stpi_data::actions::ActionChunk;
use stpi_data::error::EpisodeKey;
use stpi_data::image_io::RgbImage;
use stpi_data::loader::{Batch, Cursor, LoadedSample};
use stpi_data::preprocess::resize_with_pad;
use stpi_data::sample::{PromptTarget, Sample};
use stpi_model::flow::sample_actions;

use super::{Decoded, Policy, decode_greedy, to_vec};
use crate::error::TrainError;

/// Prompt k of one plan, as the model predicts it.
#[derive(Clone, Debug, Serialize)]
pub struct PromptReport {
    pub k: usize,
    /// The greedily decoded caption, special tokens dropped.
    pub caption: String,
    /// The decoded token ids, EOS included when reached.
    pub tokens: Vec<u32>,
    /// Whether decoding reached EOS within the caption slots.
    pub ended: bool,
    /// Box centre in metres.
    pub center: [f32; 3],
    /// Box size in metres.
    pub size: [f32; 3],
    /// Remaining duration of the sub-task (k = 0) or its full duration (k > 0), seconds.
    pub duration_s: f32,
}

/// What one plan predicts.
#[derive(Clone, Debug)]
pub struct Acted {
    /// K prompts.
    pub prompts: Vec<PromptReport>,
    /// [H][action_dim], denormalised with the checkpoint's norm_stats.json: Δx (m), Δθ (rad),
    /// gripper, Δt (s), then the zero padding dims.
    pub chunk: Vec<Vec<f32>>,
}

/// The plan for one loaded sample (its targets are not read): decoding, then `steps` Euler
/// steps of the sampler from noise seeded with `seed`.
pub fn act(
    policy: &Policy,
    loaded: LoadedSample,
    steps: usize,
    seed: u64,
    device: &Device,
) -> Result<Acted, TrainError> {
    if steps == 0 {
        return Err(TrainError::Zero { option: "steps" });
    }
    let stats = policy.action_stats()?;
    let action_dim = policy.trained.model_config.action_dim;
    let batch = Batch {
        samples: vec![loaded],
        cursor: Cursor::default(),
    };
    let batch = policy.builder.build(&batch, device)?;
    let tokenizer = &policy.builder.tokenizer;
    let decoded = decode_greedy(
        policy.model(),
        &batch.observations,
        &batch.text,
        tokenizer.eos,
        tokenizer.pad,
    );
    let prompts = prompt_reports(policy, &decoded)?;
    let normalised = to_vec(sample_actions(policy.model(), &decoded.plan, steps, seed));
    let chunk = normalised
        .chunks_exact(action_dim)
        .map(|row| {
            let mut row = row.to_vec();
            policy.denormalize(stats, &mut row);
            row
        })
        .collect();
    Ok(Acted { prompts, chunk })
}

/// The K decoded prompts with their captions as text.
fn prompt_reports(policy: &Policy, decoded: &Decoded) -> stpi_data::Result<Vec<PromptReport>> {
    let config = &policy.trained.model_config;
    let c = config.shape.caption_tokens;
    // Without decomposition there is no prompt to report.
    (0..config.layout().prompts)
        .map(|p| {
            let slot = p * c..(p + 1) * c;
            let tokens: Vec<u32> = decoded.ids[slot.clone()]
                .iter()
                .zip(&decoded.valid[slot])
                .filter(|(_, v)| **v)
                .map(|(&id, _)| id)
                .collect();
            let s = &decoded.spatial[p * 6..p * 6 + 6];
            Ok(PromptReport {
                k: p,
                caption: policy.builder.tokenizer.decode(&tokens)?,
                tokens,
                ended: decoded.ended[p],
                center: [s[0], s[1], s[2]],
                size: [s[3], s[4], s[5]],
                duration_s: decoded.temporal[p],
            })
        })
        .collect()
}

/// One live frame: the camera images in the model's view order (`None`: a view this robot
/// does not have, black and masked as the loader leaves a source's missing views).
#[derive(Clone, Debug)]
pub struct LiveFrame {
    /// Seconds on the client's (or the server's) clock; only differences are used.
    pub time_s: f64,
    pub views: Vec<Option<RgbImage>>,
}

/// What a live client has observed, oldest → current: at most W frames, fewer at the start of
/// an episode (the oldest then stands in for the missing ones, as the training window clamps
/// at the episode's first frame).
#[derive(Clone, Debug)]
pub struct LiveWindow {
    pub instruction: String,
    pub frames: Vec<LiveFrame>,
    /// The proprioceptive state of the current frame, as the client sent it (unnormalised).
    pub state: Option<Vec<f32>>,
}

impl Policy {
    /// V: camera views per frame the model was trained with.
    pub fn views(&self) -> usize {
        self.trained.model_config.shape.views
    }

    /// The plan for a live window: its frames resized and padded as the loader does, the
    /// timestamps relative to the current frame, no targets.
    pub fn act_live(
        &self,
        window: &LiveWindow,
        steps: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Acted, TrainError> {
        let config = self.sample_config();
        let views = self.views();
        let size = self.loader_config(1).image_size;
        let (Some(current), true) = (window.frames.last(), window.frames.len() <= config.window)
        else {
            return Err(TrainError::LiveWindow {
                expected: format!("1 to {} frames", config.window),
                found: window.frames.len(),
            });
        };
        if let Some(frame) = window.frames.iter().find(|f| f.views.len() != views) {
            return Err(TrainError::LiveWindow {
                expected: format!("{views} views per frame (the model's V)"),
                found: frame.views.len(),
            });
        }
        let state = self.live_state(window)?;
        let missing = config.window - window.frames.len();
        let frames: Vec<&LiveFrame> = std::iter::repeat_n(&window.frames[0], missing)
            .chain(&window.frames)
            .collect();
        let per_image = 3 * (size as usize).pow(2);
        let mut images = vec![0.0f32; frames.len() * views * per_image];
        for (f, frame) in frames.iter().enumerate() {
            for (v, image) in frame.views.iter().enumerate() {
                if let Some(image) = image {
                    let o = (f * views + v) * per_image;
                    images[o..o + per_image].copy_from_slice(&resize_with_pad(image, size));
                }
            }
        }
        let sample = Sample {
            episode: EpisodeKey::Name("live".into()),
            frame: 0,
            instruction: window.instruction.clone(),
            window_frames: vec![0; config.window],
            timestamps: frames
                .iter()
                .map(|f| (f.time_s - current.time_s) as f32)
                .collect(),
            prompts: vec![PromptTarget::padding(); config.prompts],
            actions: ActionChunk::empty(config.horizon, config.action_dim),
            state,
        };
        let loaded = LoadedSample {
            sample,
            source: 0,
            images,
            view_mask: current.views.iter().map(Option::is_some).collect(),
        };
        act(self, loaded, steps, seed, device)
    }

    /// The state a checkpoint trained with `[model] state = "tokens"` reads, of the length its
    /// statistics have; empty for one that reads none, whatever the client sent.
    fn live_state(&self, window: &LiveWindow) -> Result<Vec<f64>, TrainError> {
        let Some(stats) = &self.builder.state_stats else {
            return Ok(Vec::new());
        };
        match &window.state {
            Some(state) if state.len() == stats.mean.len() => {
                Ok(state.iter().map(|&v| f64::from(v)).collect())
            }
            state => Err(TrainError::LiveWindow {
                expected: format!(
                    "a state of {} values (the checkpoint reads the robot state)",
                    stats.mean.len()
                ),
                found: state.as_ref().map_or(0, Vec::len),
            }),
        }
    }
}
