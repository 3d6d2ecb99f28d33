//! A loader batch (plain Rust data from `stpi-data`) turned into the model's tensors: pixels for
//! both encoders, token slots with their validity, and every target with its mask (SPEC §5.2).

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use stpi_data::loader::Batch;
use stpi_data::normalize::DimStats;
use stpi_data::preprocess::{dinov2_normalize, siglip_normalize};
use stpi_data::tokenize::TextTokenizer;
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
    pub normalization: Normalization,
}

impl BatchBuilder {
    pub fn build(&self, batch: &Batch, device: &Device) -> stpi_data::Result<ModelBatch> {
        let c = &self.config;
        let s = &c.shape;
        let b = batch.samples.len();
        let (k, cap, horizon, a) = (s.prompts, s.caption_tokens, s.horizon, c.action_dim);
        let size = c.vision.image_size;
        let per_image = 3 * size * size;
        let window = s.frames;
        // Under the 2d/3d ablations only the current frame is observed.
        let frames = c.observation.frames(window);
        let views = s.views;
        let layout = c.layout();

        let mut siglip = Vec::with_capacity(b * frames * views * per_image);
        let mut dino = Vec::with_capacity(b * frames * views * per_image);
        let mut timestamps = Vec::with_capacity(b * frames);
        let mut instruction_ids = Vec::with_capacity(b * s.instruction_tokens);
        let mut prefix_valid = Vec::with_capacity(b * layout.prefix_len());
        let mut caption_ids = Vec::with_capacity(b * k * cap);
        let mut caption_valid = Vec::with_capacity(b * k * cap);
        let mut spatial = Vec::with_capacity(b * k * 6);
        let mut spatial_mask = Vec::with_capacity(b * k * 6);
        let mut temporal = Vec::with_capacity(b * k);
        let mut temporal_mask = Vec::with_capacity(b * k);
        let mut actions = Vec::with_capacity(b * horizon * a);
        let mut step_mask = Vec::with_capacity(b * horizon);
        let mut dim_mask = vec![false; a];
        let mut truncated = 0;

        let grid = c.grid();
        let tokens = grid * grid;
        let pooled = (grid / s.history_pool).pow(2);
        for loaded in &batch.samples {
            let sample = &loaded.sample;
            let first = window - frames;
            for image in loaded.images.chunks_exact(per_image).skip(first * views) {
                let mut x = image.to_vec();
                siglip_normalize(&mut x);
                siglip.extend_from_slice(&x);
                let mut x = image.to_vec();
                dinov2_normalize(&mut x);
                dino.extend_from_slice(&x);
            }
            timestamps.extend_from_slice(&sample.timestamps[first..]);

            // f_4D token order: history frames (pooled), then the current frame; views within.
            for f in 0..frames {
                let per_view = if f + 1 == frames { tokens } else { pooled };
                for &seen in &loaded.view_mask {
                    prefix_valid.extend(std::iter::repeat_n(seen, per_view));
                }
            }
            let slot = self
                .tokenizer
                .instruction(&sample.instruction, s.instruction_tokens)?;
            truncated += slot.truncated;
            instruction_ids.extend(slot.ids.iter().map(|&id| i64::from(id)));
            prefix_valid.extend_from_slice(&slot.mask);

            for prompt in &sample.prompts {
                let slot = self.tokenizer.caption(&prompt.description, cap)?;
                if prompt.valid {
                    truncated += slot.truncated;
                }
                caption_ids.extend(slot.ids.iter().map(|&id| i64::from(id)));
                caption_valid.extend(slot.mask.iter().map(|&m| m && prompt.valid));
                spatial.extend_from_slice(&prompt.spatial);
                spatial_mask.extend(prompt.spatial_mask.iter().map(|&m| m && prompt.valid));
                temporal.push(prompt.duration_s);
                temporal_mask.push(prompt.duration_mask && prompt.valid);
            }

            let chunk = &sample.actions;
            for row in chunk.values.chunks_exact(a) {
                let mut row = row.to_vec();
                if let Some(stats) = &self.action_stats {
                    match self.normalization {
                        Normalization::Quantile => stats.quantile_normalize(&mut row),
                        Normalization::Zscore => stats.zscore_normalize(&mut row),
                    }
                }
                actions.extend_from_slice(&row);
            }
            step_mask.extend_from_slice(&chunk.step_mask);
            for (dst, &m) in dim_mask.iter_mut().zip(&chunk.dim_mask) {
                *dst |= m;
            }
        }

        let images = frames * views;
        let pixels = |data: Vec<f32>| {
            Tensor::<5>::from_data(TensorData::new(data, [b, images, 3, size, size]), device)
        };
        let int3 = |data: Vec<i64>| {
            Tensor::<3, Int>::from_data(TensorData::new(data, [b, k, cap]), device)
        };
        let caption_ids = int3(caption_ids);
        let caption_mask = Tensor::<3, Bool>::from_data(
            TensorData::new(caption_valid.clone(), [b, k, cap]),
            device,
        );
        Ok(ModelBatch {
            observations: Observations {
                siglip_pixels: pixels(siglip),
                dino_pixels: pixels(dino),
                timestamps: Tensor::from_data(TensorData::new(timestamps, [b, frames]), device),
            },
            text: TextInputs {
                instruction_ids: Tensor::from_data(
                    TensorData::new(instruction_ids, [b, s.instruction_tokens]),
                    device,
                ),
                caption_ids: caption_ids.clone(),
                prefix_valid,
                caption_valid,
            },
            targets: Targets {
                captions: caption_ids,
                caption_mask,
                spatial: Tensor::from_data(TensorData::new(spatial, [b, k, 6]), device),
                spatial_mask: Tensor::from_data(TensorData::new(spatial_mask, [b, k, 6]), device),
                temporal: Tensor::from_data(TensorData::new(temporal, [b, k]), device),
                temporal_mask: Tensor::from_data(TensorData::new(temporal_mask, [b, k]), device),
                actions: Tensor::from_data(TensorData::new(actions, [b, horizon, a]), device),
                step_mask: Tensor::from_data(TensorData::new(step_mask, [b, horizon]), device),
                dim_mask: Tensor::from_data(TensorData::new(dim_mask, [a]), device),
            },
            samples: b,
            truncated_tokens: truncated,
        })
    }
}
