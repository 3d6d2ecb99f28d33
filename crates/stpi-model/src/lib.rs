//! The ST-π network in Burn: the pretrained building blocks (Gemma, SigLIP, DINOv2 with
//! registers, PaliGemma, π0.5's joint two-expert stack) and the import of their published
//! checkpoints.

pub mod attention;
pub mod dinov2;
pub mod error;
pub mod gemma;
pub mod hf_config;
pub mod import;
pub mod interpolate;
pub mod layer_norm;
pub mod mixture;
pub mod paligemma;
pub mod pi05;
pub mod rms_norm;
pub mod rope;
pub mod siglip;

pub use error::ModelError;
