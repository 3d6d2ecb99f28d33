//! The training objective of SPEC §4 on one model batch: one VLM forward, the readouts and
//! the flow-matching pass, computing only the terms the phase weights (a term weighted 0 costs
//! nothing and is logged as absent).

use burn::tensor::Tensor;
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use stpi_losses::{
    LossBreakdown, LossError, LossTerms, LossWeights, caption_cross_entropy, flow_matching_loss,
    flow_pair, sample_flow_times, spatial_l1, temporal_l1, weighted_total,
};
use stpi_model::flow::seeded_noise;
use stpi_model::stpi::StPi;

use stpi_data::seed;

use crate::batch::ModelBatch;

/// Where a micro-batch's random draws come from. Every draw is a function of (run seed,
/// optimizer step, micro-batch), so a resumed run draws exactly what an uninterrupted one
/// would, with no generator state to save.
#[derive(Clone, Copy, Debug)]
pub struct Draw {
    pub seed: u64,
    pub step: u64,
    pub micro: u64,
}

impl Draw {
    fn stream(self, purpose: u64) -> u64 {
        // Mixed so that nearby steps get unrelated seeds.
        seed::mix(
            self.seed
                ^ self.step.wrapping_mul(seed::GOLDEN_GAMMA)
                ^ self.micro.rotate_left(40)
                ^ purpose.rotate_left(56),
        )
    }
}

pub fn objective(
    model: &StPi,
    batch: &ModelBatch,
    weights: &LossWeights,
    draw: Draw,
) -> Result<LossBreakdown, LossError> {
    let t = &batch.targets;
    let plan = model.plan(&batch.observations, batch.text.clone());
    let vlm = weights.vlm > 0.0;
    let mut terms = LossTerms::default();
    if vlm && (weights.lm > 0.0 || weights.spatial > 0.0 || weights.temporal > 0.0) {
        let readout = model.readout(&plan);
        if weights.lm > 0.0 {
            let [b, k, c, vocab] = readout.caption_logits.dims();
            terms.lm = Some(caption_cross_entropy(
                readout.caption_logits.reshape([b, k * c, vocab]),
                t.captions.clone().reshape([b, k * c]),
                t.caption_mask.clone().reshape([b, k * c]),
            )?);
        }
        if weights.spatial > 0.0 {
            terms.spatial = Some(spatial_l1(
                readout.spatial,
                t.spatial.clone(),
                t.spatial_mask.clone(),
                weights.reduction,
            )?);
        }
        if weights.temporal > 0.0 {
            terms.temporal = Some(temporal_l1(
                readout.temporal,
                t.temporal.clone(),
                t.temporal_mask.clone(),
            )?);
        }
    }
    if weights.flow > 0.0 {
        let [b, horizon, action_dim] = t.actions.dims();
        let device = t.actions.device();
        let tau = sample_flow_times(&mut ChaCha8Rng::seed_from_u64(draw.stream(1)), b);
        let noise = seeded_noise([b, horizon, action_dim], draw.stream(2), &device);
        let pair = flow_pair(
            t.actions.clone(),
            noise,
            Tensor::from_floats(tau.as_slice(), &device),
        )?;
        let velocity = model.padded_velocity(&plan, pair.noisy_actions, &tau, &t.step_valid());
        terms.flow = Some(flow_matching_loss(
            velocity,
            pair.velocity,
            t.step_mask.clone(),
            t.dim_mask.clone(),
            weights.reduction,
        )?);
    }
    weighted_total(weights, terms)
}
