//! The ST-π training losses (SPEC §4), as functions of tensors and masks: they know nothing of
//! the model, so each can be tested against reference numbers on its own. The crate depends on
//! Burn and rand only and must not depend on any other stpi crate.
//!
//! - [`caption_cross_entropy`] (L_LM) and [`caption_token_accuracy`] for the sub-task captions,
//! - [`spatial_l1`] (L_s) and [`temporal_l1`] (L_τ) for the regression heads,
//! - [`flow_matching_loss`] (L_AE), with [`flow_pair`] and [`sample_flow_times`] to build its
//!   inputs in the paper's convention (τ = 0 noise, τ = 1 data),
//! - [`weighted_total`], which combines them with [`LossWeights`] into a [`LossBreakdown`].
//!
//! Every loss is a mean over the elements its mask marks valid (or, with [`Reduction::Sum`], of
//! each item's sum), 0 when there are none, and a masked element neither changes the value nor
//! receives gradient.

mod caption;
mod error;
mod flow;
mod masked;
mod reduction;
mod regression;
mod time_sampler;
mod total;

pub use caption::{TokenAccuracy, caption_cross_entropy, caption_token_accuracy};
pub use error::LossError;
pub use flow::{ActionDimMask, FlowPair, flow_matching_loss, flow_pair};
pub use reduction::Reduction;
pub use regression::{SPATIAL_DIMS, spatial_l1, temporal_l1};
pub use time_sampler::{
    BETA_ALPHA, MIN_NOISE_LEVEL, sample_flow_time, sample_flow_times, sample_flow_times_tensor,
};
pub use total::{LossBreakdown, LossLog, LossTerms, LossWeights, weighted_total};
