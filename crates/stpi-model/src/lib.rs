//! The ST-π network in Burn: the pretrained building blocks (Gemma, SigLIP, DINOv2 with
//! registers, PaliGemma, π0.5's joint two-expert stack) and the import of their published
//! checkpoints.

pub mod attention;
pub mod dinov2;
pub mod dual_generator;
pub mod error;
pub mod flow;
pub mod fusion;
pub mod gemma;
pub mod geometry_adapter;
pub mod groups;
pub mod heads;
pub mod hf_config;
pub mod import;
pub mod interpolate;
pub mod layer_norm;
pub mod lora;
pub mod mixture;
pub mod paligemma;
pub mod pi05;
pub mod prompts;
pub mod rms_norm;
pub mod rope;
pub mod siglip;
pub mod stpi;
pub mod synthetic;
pub mod time_encoder;

pub use error::ModelError;
