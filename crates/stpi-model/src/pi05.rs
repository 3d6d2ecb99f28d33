//! π0.5 (openpi / LeRobot `pi05`): PaliGemma plus a Gemma-300M action expert that runs beside
//! it in one joint stack, conditioned on the flow time through adaRMS, with linear maps between
//! the padded action space and the expert width. ST-π reuses these pieces unchanged, so the
//! fields carry ST-π's group names (SPEC §3.1) and a `lerobot/pi05_base` checkpoint imports into
//! this module with no leftovers.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use stpi_kernels::linear;

use crate::error::ModelError;
use crate::gemma::{Gemma, GemmaConfig};
use crate::mixture::{ExpertTokens, KvCache, check_compatible, joint_forward};
use crate::paligemma::{PaliGemma, PaliGemmaConfig};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pi05Config {
    pub paligemma: PaliGemmaConfig,
    pub expert: GemmaConfig,
    /// Padded action width (SPEC §1: 32, of which 8 are real).
    pub action_dim: usize,
}

impl Pi05Config {
    /// `lerobot/pi05_base`.
    pub fn pi05_base() -> Self {
        Self {
            paligemma: PaliGemmaConfig::paligemma_3b_224(),
            expert: GemmaConfig::gemma_300m_expert(),
            action_dim: 32,
        }
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        self.paligemma.validate()?;
        self.expert.validate()?;
        check_compatible(&self.paligemma.llm, &self.expert)?;
        if self.expert.adarms_cond_width != Some(self.expert.width) {
            return Err(ModelError::Config {
                field: "expert.adarms_cond_width".into(),
                message: format!(
                    "π0.5 conditions every expert norm on a time embedding of the expert width ({})",
                    self.expert.width
                ),
            });
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> Pi05 {
        let PaliGemma {
            vision,
            vision_proj,
            llm,
        } = self.paligemma.init(device);
        let width = self.expert.width;
        Pi05 {
            vision,
            vision_proj,
            llm,
            expert: self.expert.init(device),
            action_io: ActionIo {
                action_in_proj: LinearConfig::new(self.action_dim, width).init(device),
                action_out_proj: LinearConfig::new(width, self.action_dim).init(device),
                time_mlp_in: LinearConfig::new(width, width).init(device),
                time_mlp_out: LinearConfig::new(width, width).init(device),
            },
        }
    }
}

#[derive(Module, Debug)]
pub struct Pi05 {
    pub vision: crate::siglip::Siglip,
    pub vision_proj: Linear,
    pub llm: Gemma,
    pub expert: Gemma,
    pub action_io: ActionIo,
}

/// The linear maps between actions/time and the expert (SPEC §3.1 group `action_io`).
#[derive(Module, Debug)]
pub struct ActionIo {
    pub action_in_proj: Linear,
    pub action_out_proj: Linear,
    pub time_mlp_in: Linear,
    pub time_mlp_out: Linear,
}

impl ActionIo {
    /// adaRMS conditioning from a flow time: sincos(t) → time_mlp_in → swish → time_mlp_out →
    /// swish (π0.5's `embed_suffix`).
    ///
    /// t: one time per sample in openpi's convention (1 = noise) → [batch, expert width]
    pub fn time_conditioning(&self, t: &[f32], device: &Device) -> Tensor<2> {
        let width = self.time_mlp_in.weight.dims()[0];
        let emb = sincos_time_embedding(t, width, 4e-3, 4.0, device);
        silu(linear(
            &self.time_mlp_out,
            silu(linear(&self.time_mlp_in, emb)),
        ))
    }
}

/// What π0.5 reads of an observation (openpi's `Observation` after `preprocess_observation`).
pub struct Pi05Observation {
    /// One [batch, 3, height, width] image per camera, in [−1, 1].
    pub images: Vec<Tensor<4>>,
    /// Per camera, whether each sample has that image; a missing one's tokens are masked out.
    pub image_masks: Vec<Vec<bool>>,
    /// Prompt token ids padded to the model's `max_token_len`, [batch, max_token_len].
    pub tokens: Tensor<2, Int>,
    /// [batch · max_token_len] row-major, `false` on padding.
    pub token_mask: Vec<bool>,
}

/// The embedded prefix (images, then prompt) and which of its tokens are real.
pub struct Pi05Prefix {
    /// [batch, prefix_len, VLM width]
    pub tokens: Tensor<3>,
    /// [batch · prefix_len] row-major.
    pub valid: Vec<bool>,
}

impl Pi05Prefix {
    fn dims(&self) -> (usize, usize) {
        let [batch, len, _] = self.tokens.dims();
        (batch, len)
    }
}

impl Pi05 {
    /// openpi's `embed_prefix`: every camera's image tokens (even a missing camera's, masked),
    /// then the prompt embedding; all of it one bidirectional block.
    pub fn embed_prefix(&self, obs: &Pi05Observation) -> Pi05Prefix {
        let [batch, text_len] = obs.tokens.dims();
        let mut parts = Vec::with_capacity(obs.images.len() + 1);
        let mut flags: Vec<Vec<bool>> = vec![Vec::new(); batch];
        for (image, present) in obs.images.iter().zip(&obs.image_masks) {
            let tokens = self.vision_proj.forward(self.vision.forward(image.clone()));
            let n = tokens.dims()[1];
            for (row, &p) in flags.iter_mut().zip(present) {
                row.extend(std::iter::repeat_n(p, n));
            }
            parts.push(tokens);
        }
        parts.push(self.llm.embed(obs.tokens.clone()));
        for (row, mask) in flags.iter_mut().zip(obs.token_mask.chunks(text_len)) {
            row.extend_from_slice(mask);
        }
        Pi05Prefix {
            tokens: Tensor::cat(parts, 1),
            valid: flags.concat(),
        }
    }

    /// The velocity in openpi's convention (t = 1 noise, v ≈ noise − actions) from one joint
    /// prefix + suffix forward, as `compute_loss` runs it.
    ///
    /// x_t: [batch, horizon, action_dim]; t: one time per sample → [batch, horizon, action_dim]
    pub fn velocity(&self, prefix: &Pi05Prefix, x_t: Tensor<3>, t: &[f32]) -> Tensor<3> {
        let device = x_t.device();
        let (batch, p) = prefix.dims();
        let h = x_t.dims()[1];
        let seq = p + h;
        // make_attn_mask with ar_mask = [0]·p + [1, 0, …]: prefix tokens see the valid prefix,
        // action tokens see the valid prefix and every action token.
        let mut valid = Vec::with_capacity(batch * seq);
        let mut visible = Vec::with_capacity(batch * seq * seq);
        for row in prefix.valid.chunks(p) {
            let row: Vec<bool> = row
                .iter()
                .copied()
                .chain(std::iter::repeat_n(true, h))
                .collect();
            for q in 0..seq {
                visible.extend((0..seq).map(|k| row[q] && row[k] && (k < p || q >= p)));
            }
            valid.extend(row);
        }
        let positions = cumulative_positions(&valid, seq, &device);
        let out = joint_forward(
            vec![
                ExpertTokens {
                    decoder: &self.llm,
                    x: prefix.tokens.clone(),
                    positions: positions.clone().narrow(1, 0, p),
                    cond: None,
                },
                self.suffix(x_t, positions.narrow(1, p, h), t),
            ],
            Tensor::from_data(TensorData::new(visible, [batch, seq, seq]), &device),
            None,
        );
        linear(&self.action_io.action_out_proj, out.hidden[1].clone())
    }

    /// The prefix's keys/values, computed once per observation (`sample_actions`' first pass).
    pub fn prefix_cache(&self, prefix: &Pi05Prefix) -> KvCache {
        let device = prefix.tokens.device();
        let (batch, p) = prefix.dims();
        let visible: Vec<bool> = prefix
            .valid
            .chunks(p)
            .flat_map(|row| (0..p).flat_map(move |q| (0..p).map(move |k| row[q] && row[k])))
            .collect();
        joint_forward(
            vec![ExpertTokens {
                decoder: &self.llm,
                x: prefix.tokens.clone(),
                positions: cumulative_positions(&prefix.valid, p, &device),
                cond: None,
            }],
            Tensor::from_data(TensorData::new(visible, [batch, p, p]), &device),
            None,
        )
        .cache
    }

    /// The velocity of action tokens over a cached prefix (one step of `sample_actions`).
    pub fn cached_velocity(
        &self,
        prefix: &Pi05Prefix,
        cache: &KvCache,
        x_t: Tensor<3>,
        t: &[f32],
    ) -> Tensor<3> {
        let device = x_t.device();
        let (batch, p) = prefix.dims();
        let h = x_t.dims()[1];
        let mut visible = Vec::with_capacity(batch * h * (p + h));
        let mut positions = Vec::with_capacity(batch * h);
        for row in prefix.valid.chunks(p) {
            for _ in 0..h {
                visible.extend(row.iter().copied().chain(std::iter::repeat_n(true, h)));
            }
            let after = row.iter().filter(|&&v| v).count() as i64;
            positions.extend((0..h as i64).map(|i| after + i));
        }
        let positions = Tensor::from_data(TensorData::new(positions, [batch, h]), &device);
        let visible: Tensor<3, Bool> =
            Tensor::from_data(TensorData::new(visible, [batch, h, p + h]), &device);
        let out = joint_forward(vec![self.suffix(x_t, positions, t)], visible, Some(cache));
        linear(&self.action_io.action_out_proj, out.hidden[0].clone())
    }

    /// openpi's `sample_actions`: Euler from t = 1 (noise) down to t = 0 with dt = −1/steps,
    /// the time kept in f32 as JAX carries it.
    pub fn sample_actions(&self, prefix: &Pi05Prefix, noise: Tensor<3>, steps: usize) -> Tensor<3> {
        let batch = noise.dims()[0];
        let cache = self.prefix_cache(prefix);
        let dt = -1.0 / steps as f32;
        let (mut x, mut time) = (noise, 1.0f32);
        while time >= -dt / 2.0 {
            let v = self.cached_velocity(prefix, &cache, x.clone(), &vec![time; batch]);
            x = x + v * f64::from(dt);
            time += dt;
        }
        x
    }

    /// openpi's `compute_loss` for given noise and times: the squared velocity error averaged
    /// over the action dimension (padded dimensions included) → [batch, horizon].
    pub fn flow_loss(
        &self,
        prefix: &Pi05Prefix,
        actions: Tensor<3>,
        noise: Tensor<3>,
        t: &[f32],
    ) -> Tensor<2> {
        let device = actions.device();
        let time: Tensor<3> =
            Tensor::<1>::from_data(TensorData::new(t.to_vec(), [t.len()]), &device).reshape([
                t.len(),
                1,
                1,
            ]);
        let x_t = noise.clone() * time.clone() + actions.clone() * (time.neg() + 1.0);
        let v = self.velocity(prefix, x_t, t);
        (v - (noise - actions))
            .powi_scalar(2)
            .mean_dim(2)
            .squeeze_dim(2)
    }

    /// The action expert's share: noisy actions projected in, conditioned on t through adaRMS.
    fn suffix(&self, x_t: Tensor<3>, positions: Tensor<2, Int>, t: &[f32]) -> ExpertTokens<'_> {
        let device = x_t.device();
        ExpertTokens {
            decoder: &self.expert,
            x: linear(&self.action_io.action_in_proj, x_t),
            positions,
            cond: Some(self.action_io.time_conditioning(t, &device)),
        }
    }
}

/// openpi's positions `cumsum(input_mask) − 1`: padding does not advance the position.
///
/// valid: [batch · seq] row-major → [batch, seq]
fn cumulative_positions(valid: &[bool], seq: usize, device: &Device) -> Tensor<2, Int> {
    let mut positions = Vec::with_capacity(valid.len());
    for row in valid.chunks(seq) {
        let mut next = -1i64;
        positions.extend(row.iter().map(|&v| {
            next += i64::from(v);
            next
        }));
    }
    Tensor::from_data(TensorData::new(positions, [valid.len() / seq, seq]), device)
}

/// openpi's `posemb_sincos`: periods geometric from `min_period` to `max_period`, `[sin, cos]`.
///
/// Rounded as openpi's JAX computes it, every step in f32 (`linspace`, the power, `1/period·2·π`,
/// `t·frequency`); only sin/cos of the f32 angle are taken in f64. Angles reach 2π/4e-3 ≈ 1571 rad,
/// so an exact (f64) angle differs from openpi's f32 one by up to ~1e-4 rad, and the expert was
/// trained on openpi's: against openpi's own `posemb_sincos` the f64 embedding was 8.2e-5 off
/// (this one 1.3e-5, XLA's f32 sin/cos), which moved the velocity at t = 1 by up to 1.5e-4 in
/// a 4-layer model (tests/openpi_parity.rs).
///
/// t: one time per sample → [batch, width]
pub fn sincos_time_embedding(
    t: &[f32],
    width: usize,
    min_period: f64,
    max_period: f64,
    device: &Device,
) -> Tensor<2> {
    let half = width / 2;
    // `linspace(0, 1, half)` in f32 is `i / (half − 1)`, one rounding.
    let divisor = half.saturating_sub(1).max(1) as f32;
    let ratio = (max_period / min_period) as f32;
    let frequencies: Vec<f32> = (0..half)
        .map(|i| {
            let period = min_period as f32 * ratio.powf(i as f32 / divisor);
            1.0 / period * 2.0 * std::f32::consts::PI
        })
        .collect();
    let mut values = Vec::with_capacity(t.len() * width);
    for &time in t {
        let angles: Vec<f64> = frequencies.iter().map(|&f| f64::from(time * f)).collect();
        values.extend(angles.iter().map(|a| a.sin() as f32));
        values.extend(angles.iter().map(|a| a.cos() as f32));
    }
    Tensor::from_data(
        burn::tensor::TensorData::new(values, [t.len(), width]),
        device,
    )
}
