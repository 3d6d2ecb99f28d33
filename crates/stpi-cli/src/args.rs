//! Flags the binaries share, with values parsed as the config spells them.

use std::path::PathBuf;

use burn::tensor::Device;
use stpi_model::dual_generator::Generators;
use stpi_model::prompts::PromptMask;
use stpi_train::policy::OpenOptions;
use stpi_train::precision::Dtype;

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
    /// flex (CPU), cuda:N (build with --features cuda), wgpu (--features wgpu), tch or tch:cuda:N
    /// (--features tch).
    #[arg(long, default_value = "flex")]
    pub device: DeviceChoice,
    /// Store every weight and run activations in f32 or bf16 (default: the run's
    /// `[precision]`, where unset the device's default: f32 on flex and wgpu, bf16 on CUDA).
    #[arg(long)]
    pub precision: Option<Dtype>,
    /// Run the raw weights of a checkpoint trained with `[ema]` instead of their moving
    /// average (the default where the checkpoint has one).
    #[arg(long)]
    pub no_ema: bool,
}

impl PolicyArgs {
    /// The device, and the options to open the checkpoint with.
    pub fn resolve(&self) -> Result<(Device, OpenOptions), String> {
        let options = OpenOptions {
            prompt_mask: self.prompt_mask,
            generators: self.generators,
            root: self.root.clone(),
            precision: self.precision,
            default_precision: self.device.default_precision(),
            ema: !self.no_ema,
        };
        Ok((self.device.device()?, options))
    }
}

/// `--prompt-mask`: none, bidirectional or causal.
pub fn parse_prompt_mask(s: &str) -> Result<PromptMask, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: expected none, bidirectional or causal"))
}

/// `--generators`: spatial, temporal, both or full.
pub fn parse_generators(s: &str) -> Result<Generators, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: expected spatial, temporal, both or full"))
}

/// `--device-memory`: a size in bytes from `80GiB`, `96GB`, `80 GiB` or `1.5TB`: binary units
/// (KiB, MiB, GiB, TiB) as drivers report memory, decimal ones (kB, MB, GB, TB) as cards are
/// sold, or bare bytes.
pub fn parse_memory_size(s: &str) -> Result<f64, String> {
    let expected = "expected a size such as 80GiB or 96GB (units B, kB, MB, GB, TB, KiB, MiB, \
                    GiB, TiB)";
    let text = s.trim();
    let split = text
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let scale = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        "tb" => 1e12,
        "kib" => 1024.0,
        "mib" => 1024f64.powi(2),
        "gib" => 1024f64.powi(3),
        "tib" => 1024f64.powi(4),
        _ => return Err(format!("`{s}`: unknown unit `{}`; {expected}", unit.trim())),
    };
    match number.parse::<f64>() {
        Ok(n) if n > 0.0 && n.is_finite() => Ok(n * scale),
        _ => Err(format!("`{s}`: {expected}")),
    }
}

#[cfg(test)]
mod tests {
    use super::parse_memory_size;

    #[test]
    fn memory_sizes_read_binary_and_decimal_units() {
        assert_eq!(parse_memory_size("80GiB"), Ok(80.0 * 1024f64.powi(3)));
        assert_eq!(parse_memory_size("96GB"), Ok(96e9));
        assert_eq!(parse_memory_size("1.5 TB"), Ok(1.5e12));
        assert_eq!(parse_memory_size("512mib"), Ok(512.0 * 1024f64.powi(2)));
        for bad in ["", "GiB", "80XB", "-4GB", "0GB", "eighty"] {
            let err = parse_memory_size(bad).unwrap_err();
            assert!(
                err.contains("expected a size such as 80GiB"),
                "{bad}: {err}"
            );
        }
    }
}
