//! A floor on the memory one micro-batch needs, so that shapes no device can hold
//! (`frames = 100000`, `batch_size = 10000000`) are refused by `--dry-run` with the field to
//! blame, instead of aborting mid-run on a failed allocation.
//!
//! The floor counts only what any run of the forward pass holds at one time, so a config it
//! refuses could not have run; a config it accepts may still not fit (activations kept for
//! backward, gradients and optimizer state come on top: [`crate::memory_plan`] counts them).

use stpi_model::stpi::StPiConfig;

/// The most memory one accelerator holds today: 288 GB of HBM3e (NVIDIA B300, AMD MI355X).
/// A micro-batch lives on one device; data parallelism replicates it, it does not split it.
pub const LARGEST_ACCELERATOR_BYTES: f64 = 288e9;

const F32: f64 = 4.0;

/// Bytes one micro-batch of `batch` samples holds at least while it runs:
/// - its pixels, f32 `[B, W, V, 3, S, S]`, alive through the whole forward pass;
/// - plus the larger of one VLM layer's attention probabilities, f32 `[B, heads, L, L]` over
///   the L-token sequence (SPEC §3.5), and one expert layer's, `[B, heads, H, L + H]`: Burn's
///   attention materialises them, one layer at a time at the least.
///
/// Computed in f64 so that absurd sizes cannot overflow.
pub fn micro_batch_floor(config: &StPiConfig, batch: usize) -> f64 {
    let s = &config.shape;
    let (b, w, v) = (batch as f64, s.frames as f64, s.views as f64);
    let side = config.vision.image_size as f64;
    let pixels = b * w * v * 3.0 * side * side * F32;

    let grid = config.grid() as f64;
    let pooled = (grid / s.history_pool.max(1) as f64).floor();
    let history = config.observation.frames(s.frames).saturating_sub(1) as f64;
    let observation = v * (grid * grid + history * pooled * pooled);
    let prompts = s.prompts as f64;
    let sequence = observation
        + s.instruction_tokens as f64
        + prompts * (s.semantic as f64 + 2.0)
        + prompts * s.caption_tokens as f64;
    let vlm = b * config.llm.heads as f64 * sequence * sequence * F32;
    let horizon = s.horizon as f64;
    let expert = b * config.expert.heads as f64 * horizon * (sequence + horizon) * F32;
    pixels + vlm.max(expert)
}

/// The most memory a device of this machine may hold: the largest accelerator, or this host's
/// RAM where that is more (the CPU backend trains in it).
pub fn device_ceiling() -> f64 {
    host_memory().map_or(LARGEST_ACCELERATOR_BYTES, |host| {
        host.max(LARGEST_ACCELERATOR_BYTES)
    })
}

/// `MemTotal` of `/proc/meminfo`, where there is one.
fn host_memory() -> Option<f64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// `1.3 TB`, `512 MB`: decimal units, as memory sizes are sold.
pub fn human(bytes: f64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut value = bytes;
    let mut unit = 0;
    while value >= 1000.0 && unit + 1 < units.len() {
        value /= 1000.0;
        unit += 1;
    }
    format!("{value:.1} {}", units[unit])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_floor_of_the_paper_model_is_its_pixels_and_one_attention_map() {
        let config = StPiConfig::paper();
        // L = 2 views × (256 + 3 history frames × 64) + 48 + 3 × (4 + 2) + 3 × 16 = 1010.
        let pixels = 32.0 * 4.0 * 2.0 * 3.0 * 224.0 * 224.0 * 4.0;
        let scores = 32.0 * 8.0 * 1010.0 * 1010.0 * 4.0;
        let floor = micro_batch_floor(&config, 32);
        assert!((floor - (pixels + scores)).abs() < 1.0, "{floor}");
        // The paper's batch fits on an 80 GB card with room to spare.
        assert!(floor < 2e9, "{}", human(floor));
    }

    #[test]
    fn absurd_sizes_give_a_finite_floor_past_every_device() {
        let mut config = StPiConfig::tiny();
        config.shape.frames = 100_000;
        let floor = micro_batch_floor(&config, 2);
        assert!(floor.is_finite() && floor > 1e12, "{}", human(floor));
        config.shape.frames = usize::MAX;
        assert!(micro_batch_floor(&config, usize::MAX).is_finite());
    }

    #[test]
    fn sizes_print_in_decimal_units() {
        assert_eq!(human(512.0), "512.0 B");
        assert_eq!(human(3.76e9), "3.8 GB");
        assert_eq!(human(1.28e12), "1.3 TB");
    }
}
