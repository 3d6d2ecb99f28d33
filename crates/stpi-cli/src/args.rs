//! Flags the binaries share, with values parsed as the config spells them.

use std::path::PathBuf;

use burn::tensor::Device;
use stpi_model::dual_generator::Generators;
use stpi_model::prompts::PromptMask;
use stpi_train::policy::OpenOptions;

use crate::device::DeviceChoice;

/// How `stpi-infer` and `stpi-eval` open a checkpoint: the variant to run and where.
#[derive(clap::Args, Debug)]
pub struct PolicyArgs {
    /// Run with this prompt mask instead of the trained one (none, bidirectional, causal).
    #[arg(long, value_parser = parse_prompt_mask)]
    pub prompt_mask: Option<PromptMask>,
    /// Run only this generator, or both fused (spatial, temporal, both).
    #[arg(long, value_parser = parse_generators)]
    pub generators: Option<Generators>,
    /// The folder training ran in: relative paths in the checkpoint's config (tokenizer,
    /// datasets) are resolved against it (default: the current folder).
    #[arg(long, value_name = "DIR")]
    pub root: Option<PathBuf>,
    /// flex (CPU), cuda:N (build with --features cuda) or wgpu (--features wgpu).
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
}

impl PolicyArgs {
    /// The device, and the options to open the checkpoint with.
    pub fn resolve(&self) -> Result<(Device, OpenOptions), String> {
        let options = OpenOptions {
            prompt_mask: self.prompt_mask,
            generators: self.generators,
            root: self.root.clone(),
        };
        Ok((self.device.device()?, options))
    }
}

/// `--prompt-mask`: none, bidirectional or causal.
pub fn parse_prompt_mask(s: &str) -> Result<PromptMask, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: expected none, bidirectional or causal"))
}

/// `--generators`: spatial, temporal or both.
pub fn parse_generators(s: &str) -> Result<Generators, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: expected spatial, temporal or both"))
}
