//! A loader batch (plain Rust data from `stpi-data`) turned into the model's tensors: pixels for
//! both encoders, token slots with their validity, and every target with its mask (SPEC §5.2).

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use stpi_data::actions::ActionChunk;
use stpi_data::loader::{Batch, LoadedSample};
use stpi_data::normalize::DimStats;
use stpi_data::preprocess::{dinov2_normalize, siglip_normalize};
use stpi_data::sample::Sample;
use stpi_data::state::StateText;
use stpi_data::tokenize::{TextTokenizer, TokenSlot};
use stpi_model::stpi::{Observations, StPiConfig, TextInputs};

use crate::config::Normalization;

/// The training targets of a batch; each mask is true where the target counts.
#[derive(Clone)]
pub struct Targets {
    /// [batch, K, caption_tokens]
    pub captions: Tensor<3, Int>,
    pub caption_mask: Tensor<3, Bool>,
    /// [batch, K, 6]
    pub spatial: Tensor<3>,
    pub spatial_mask: Tensor<3, Bool>,
    /// [batch, K], seconds
    pub temporal: Tensor<2>,
    pub temporal_mask: Tensor<2, Bool>,
    /// Normalised action chunk, [batch, horizon, action_dim].
    pub actions: Tensor<3>,
    /// [batch, horizon]
    pub step_mask: Tensor<2, Bool>,
    /// [action_dim]
    pub dim_mask: Tensor<1, Bool>,
}

impl Targets {
    /// [batch · horizon]: which action steps are real, as the expert's padded pass reads them.
    pub fn step_valid(&self) -> Vec<bool> {
        self.step_mask.clone().into_data().iter::<bool>().collect()
    }
}

#[derive(Clone)]
pub struct ModelBatch {
    pub observations: Observations,
    pub text: TextInputs,
    pub targets: Targets,
    pub samples: usize,
    /// Tokens cut from instructions and captions that did not fit their slots.
    pub truncated_tokens: usize,
}

/// Everything needed to turn loader batches into model batches.
pub struct BatchBuilder {
    pub config: StPiConfig,
    pub tokenizer: TextTokenizer,
    /// Statistics of the real action dimensions; `None` when the run has no actions.
    pub action_stats: Option<DimStats>,
    /// Statistics of the state under `[model] state = "tokens"`; `None` leaves the state out.
    pub state_stats: Option<DimStats>,
    pub normalization: Normalization,
}

impl BatchBuilder {
    pub fn build(&self, batch: &Batch, device: &Device) -> stpi_data::Result<ModelBatch> {
        let mut host = HostBatch::new(&self.config, batch.samples.len());
        for loaded in &batch.samples {
            self.push_observation(loaded, &mut host);
            self.push_text(&loaded.sample, &mut host)?;
            self.push_actions(&loaded.sample.actions, &mut host);
        }
        Ok(host.into_tensors(&self.config, device))
    }

    /// The observed frames' pixels for both encoders, their timestamps, and the validity of
    /// their f_4D tokens.
    fn push_observation(&self, loaded: &LoadedSample, host: &mut HostBatch) {
        let c = &self.config;
        let s = &c.shape;
        let size = c.vision.image_size;
        let per_image = 3 * size * size;
        // Under the 2d/3d ablations only the current frame is observed.
        let frames = c.observation.frames(s.frames);
        let first = s.frames - frames;
        for image in loaded.images.chunks_exact(per_image).skip(first * s.views) {
            let mut x = image.to_vec();
            siglip_normalize(&mut x);
            host.siglip.extend_from_slice(&x);
            let mut x = image.to_vec();
            dinov2_normalize(&mut x);
            host.dino.extend_from_slice(&x);
        }
        host.timestamps
            .extend_from_slice(&loaded.sample.timestamps[first..]);
        // f_4D token order: history frames (pooled), then the current frame; views within.
        let grid = c.grid();
        let (tokens, pooled) = (grid * grid, (grid / s.history_pool).pow(2));
        for f in 0..frames {
            let per_view = if f + 1 == frames { tokens } else { pooled };
            for &seen in &loaded.view_mask {
                host.prefix_valid
                    .extend(std::iter::repeat_n(seen, per_view));
            }
        }
    }

    /// The instruction's token slot, then each prompt's caption slot and its targets.
    fn push_text(&self, sample: &Sample, host: &mut HostBatch) -> stpi_data::Result<()> {
        let s = &self.config.shape;
        let slot = self.instruction(sample)?;
        host.truncated += slot.truncated;
        host.instruction_ids
            .extend(slot.ids.iter().map(|&id| i64::from(id)));
        host.prefix_valid.extend_from_slice(&slot.mask);
        for prompt in &sample.prompts {
            let slot = self
                .tokenizer
                .caption(&prompt.description, s.caption_tokens)?;
            if prompt.valid {
                host.truncated += slot.truncated;
            }
            host.caption_ids
                .extend(slot.ids.iter().map(|&id| i64::from(id)));
            host.caption_valid
                .extend(slot.mask.iter().map(|&m| m && prompt.valid));
            host.spatial.extend_from_slice(&prompt.spatial);
            host.spatial_mask
                .extend(prompt.spatial_mask.iter().map(|&m| m && prompt.valid));
            host.temporal.push(prompt.duration_s);
            host.temporal_mask
                .push(prompt.duration_mask && prompt.valid);
        }
        Ok(())
    }

    /// The instruction's token slot, with π0.5's state text where the run reads the state and
    /// the sample has one (ScanNet's samples have none and keep the plain instruction).
    fn instruction(&self, sample: &Sample) -> stpi_data::Result<TokenSlot> {
        let width = self.config.shape.instruction_tokens;
        match &self.state_stats {
            Some(stats) if !sample.state.is_empty() => {
                let state = StateText::new(
                    &sample.instruction,
                    &sample.state,
                    stats,
                    self.normalization,
                );
                self.tokenizer.state_instruction(&state.text, width)
            }
            _ => self.tokenizer.instruction(&sample.instruction, width),
        }
    }

    /// The action chunk, normalised with the run's statistics.
    fn push_actions(&self, chunk: &ActionChunk, host: &mut HostBatch) {
        for row in chunk.values.chunks_exact(self.config.action_dim) {
            let mut row = row.to_vec();
            if let Some(stats) = &self.action_stats {
                match self.normalization {
                    Normalization::Quantile => stats.quantile_normalize(&mut row),
                    Normalization::Zscore => stats.zscore_normalize(&mut row),
                }
            }
            host.actions.extend_from_slice(&row);
        }
        host.step_mask.extend_from_slice(&chunk.step_mask);
        for (dst, &m) in host.dim_mask.iter_mut().zip(&chunk.dim_mask) {
            *dst |= m;
        }
    }
}

/// A batch's values on the host, filled sample by sample in the tensors' row-major order.
struct HostBatch {
    samples: usize,
    siglip: Vec<f32>,
    dino: Vec<f32>,
    timestamps: Vec<f32>,
    instruction_ids: Vec<i64>,
    prefix_valid: Vec<bool>,
    caption_ids: Vec<i64>,
    caption_valid: Vec<bool>,
    spatial: Vec<f32>,
    spatial_mask: Vec<bool>,
    temporal: Vec<f32>,
    temporal_mask: Vec<bool>,
    actions: Vec<f32>,
    step_mask: Vec<bool>,
    /// True for an action dimension that any sample's chunk has.
    dim_mask: Vec<bool>,
    truncated: usize,
}

impl HostBatch {
    fn new(c: &StPiConfig, b: usize) -> Self {
        let s = &c.shape;
        let (k, cap) = (s.prompts, s.caption_tokens);
        let pixels = b * c.observation.frames(s.frames) * s.views * 3 * c.vision.image_size.pow(2);
        Self {
            samples: b,
            siglip: Vec::with_capacity(pixels),
            dino: Vec::with_capacity(pixels),
            timestamps: Vec::with_capacity(b * s.frames),
            instruction_ids: Vec::with_capacity(b * s.instruction_tokens),
            prefix_valid: Vec::with_capacity(b * c.layout().prefix_len()),
            caption_ids: Vec::with_capacity(b * k * cap),
            caption_valid: Vec::with_capacity(b * k * cap),
            spatial: Vec::with_capacity(b * k * 6),
            spatial_mask: Vec::with_capacity(b * k * 6),
            temporal: Vec::with_capacity(b * k),
            temporal_mask: Vec::with_capacity(b * k),
            actions: Vec::with_capacity(b * s.horizon * c.action_dim),
            step_mask: Vec::with_capacity(b * s.horizon),
            dim_mask: vec![false; c.action_dim],
            truncated: 0,
        }
    }

    fn into_tensors(self, c: &StPiConfig, device: &Device) -> ModelBatch {
        let s = &c.shape;
        let b = self.samples;
        let (k, cap, horizon, a) = (s.prompts, s.caption_tokens, s.horizon, c.action_dim);
        let (frames, size) = (c.observation.frames(s.frames), c.vision.image_size);
        let pixels = |data: Vec<f32>| {
            let shape = [b, frames * s.views, 3, size, size];
            Tensor::<5>::from_data(TensorData::new(data, shape), device)
        };
        let caption_ids =
            Tensor::<3, Int>::from_data(TensorData::new(self.caption_ids, [b, k, cap]), device);
        let caption_mask = Tensor::<3, Bool>::from_data(
            TensorData::new(self.caption_valid.clone(), [b, k, cap]),
            device,
        );
        ModelBatch {
            observations: Observations {
                siglip_pixels: pixels(self.siglip),
                dino_pixels: pixels(self.dino),
                timestamps: Tensor::from_data(
                    TensorData::new(self.timestamps, [b, frames]),
                    device,
                ),
            },
            text: TextInputs {
                instruction_ids: Tensor::from_data(
                    TensorData::new(self.instruction_ids, [b, s.instruction_tokens]),
                    device,
                ),
                caption_ids: caption_ids.clone(),
                prefix_valid: self.prefix_valid,
                caption_valid: self.caption_valid,
            },
            targets: Targets {
                captions: caption_ids,
                caption_mask,
                spatial: Tensor::from_data(TensorData::new(self.spatial, [b, k, 6]), device),
                spatial_mask: Tensor::from_data(
                    TensorData::new(self.spatial_mask, [b, k, 6]),
                    device,
                ),
                temporal: Tensor::from_data(TensorData::new(self.temporal, [b, k]), device),
                temporal_mask: Tensor::from_data(
                    TensorData::new(self.temporal_mask, [b, k]),
                    device,
                ),
                actions: Tensor::from_data(TensorData::new(self.actions, [b, horizon, a]), device),
                step_mask: Tensor::from_data(TensorData::new(self.step_mask, [b, horizon]), device),
                dim_mask: Tensor::from_data(TensorData::new(self.dim_mask, [a]), device),
            },
            samples: b,
            truncated_tokens: self.truncated,
        }
    }
}
