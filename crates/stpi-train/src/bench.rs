//! Timing of a Gemma decoder stack's forward + backward, the unit both we and PyTorch
//! (`scripts/bench_reference.py`) measure, so that the two can be compared as a ratio on the same
//! machine in the same run.

use std::time::Instant;

use burn::tensor::{Device, Distribution, Int, Tensor};
use serde::Serialize;
use stpi_model::attention::causal_visibility;
use stpi_model::gemma::GemmaConfig;

/// The shape of one benchmark case (flags of `stpi-bench gemma`).
#[derive(Clone, Debug, Serialize)]
pub struct GemmaCase {
    pub width: usize,
    pub depth: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
    pub mlp: usize,
    pub seq: usize,
    pub batch: usize,
}

#[derive(Debug, Serialize)]
pub struct Timing {
    pub step_ms_median: f64,
    pub step_ms_min: f64,
    pub tokens_per_s: f64,
    pub peak_rss_mb: Option<f64>,
}

impl GemmaCase {
    /// The decoder being timed: embeddings in, no vocabulary, plain norms.
    pub fn config(&self) -> GemmaConfig {
        GemmaConfig {
            width: self.width,
            depth: self.depth,
            mlp_width: self.mlp,
            heads: self.heads,
            kv_heads: self.kv_heads,
            head_dim: self.head_dim,
            vocab_size: None,
            adarms_cond_width: None,
            ..GemmaConfig::tiny()
        }
    }
}

/// Forward + backward of `case` on `device` (made autodiff here), `warmup` untimed steps then
/// `iters` (≥ 1) timed ones. Each step builds its inputs outside the timed region.
pub fn gemma_forward_backward(
    case: &GemmaCase,
    device: &Device,
    warmup: usize,
    iters: usize,
) -> Timing {
    let device = device.clone().autodiff();
    let model = case.config().init(&device);
    let visible = causal_visibility(case.batch, case.seq, &device);
    let positions = Tensor::<1, Int>::arange(0..case.seq as i64, &device)
        .unsqueeze::<2>()
        .expand([case.batch, case.seq]);

    let mut times = Vec::with_capacity(iters);
    for step in 0..warmup + iters {
        let x = Tensor::<3>::random(
            [case.batch, case.seq, case.width],
            Distribution::Normal(0.0, 1.0),
            &device,
        );
        device.sync().expect("device sync");
        let start = Instant::now();
        let hidden = model.forward_embeddings(x, visible.clone(), positions.clone(), None);
        let loss = hidden.square().mean();
        let grads = loss.backward();
        drop(grads);
        device.sync().expect("device sync");
        if step >= warmup {
            times.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    Timing {
        step_ms_median: median,
        step_ms_min: times[0],
        tokens_per_s: (case.batch * case.seq) as f64 / (median / 1e3),
        peak_rss_mb: peak_rss_mb(),
    }
}

/// f32 matmul throughput at 1024³ in GFLOP/s, the machine's practical peak for this backend.
pub fn matmul_gflops(device: &Device, iters: usize) -> f64 {
    let n = 1024;
    let a = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), device);
    let b = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), device);
    let _ = a.clone().matmul(b.clone());
    device.sync().expect("device sync");
    let start = Instant::now();
    for _ in 0..iters {
        let _ = a.clone().matmul(b.clone());
    }
    device.sync().expect("device sync");
    let seconds = start.elapsed().as_secs_f64();
    2.0 * (n * n * n) as f64 * iters as f64 / seconds / 1e9
}

/// Peak resident memory of this process (Linux `VmHWM`), in MiB.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}
