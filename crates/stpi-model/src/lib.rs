//! The ST-π network in Burn. This crate owns the pretrained building blocks (Gemma, SigLIP,
//! DINOv2 with registers, PaliGemma, π0.5's joint two-expert stack), the ST-π parts built on
//! them (the time encoder, 4D fusion, the action prompts and their mask, the heads, the
//! dual-generator expert and the flow sampler), the parameter groups the recipe freezes by,
//! LoRA, and the import and export of published checkpoints. It knows tensors, not files of
//! data or runs: it depends on Burn, on `stpi-kernels` for its fused CPU ops (called without
//! naming a backend) and on `stpi-config` for the sample shape of its presets, and must not
//! depend on `stpi-data`, `stpi-losses` or `stpi-train` (tests may use them).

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
pub mod init;
pub mod interpolate;
pub mod layer_norm;
pub mod lora;
pub mod mixture;
pub mod paligemma;
pub mod paths;
pub mod pi05;
pub mod prompts;
pub mod recompute;
pub mod rms_norm;
pub mod rope;
pub mod siglip;
pub mod stpi;
pub mod synthetic;
pub mod time_encoder;

pub use error::ModelError;
