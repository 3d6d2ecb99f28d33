//! π0.5 (openpi / LeRobot `pi05`): PaliGemma plus a Gemma-300M action expert that runs beside
//! it in one joint stack, conditioned on the flow time through adaRMS, with linear maps between
//! the padded action space and the expert width. ST-π reuses these pieces unchanged, so the
//! fields carry ST-π's group names (SPEC §3.1) and a `lerobot/pi05_base` checkpoint imports into
//! this module with no leftovers.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use stpi_kernels::linear;

use crate::error::ModelError;
use crate::gemma::{Gemma, GemmaConfig};
use crate::mixture::check_compatible;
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

/// openpi's `posemb_sincos`: periods geometric from `min_period` to `max_period`, `[sin, cos]`.
///
/// Rounded as openpi's JAX computes it, every step in f32 (`linspace`, the power, `1/period·2·π`,
/// `t·frequency`); only sin/cos of the f32 angle are taken in f64. Angles reach 2π/4e-3 ≈ 1571 rad,
/// so an exact (f64) angle differs from openpi's f32 one by up to ~1e-4 rad, and the expert was
/// trained on openpi's: measured against openpi's own `posemb_sincos`, the f64 embedding was off
/// by 8e-5 and put a sampled velocity 1.5e-4 away (tests/openpi_parity.rs).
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
