//! Timing of a Gemma decoder stack's forward + backward, the unit both we and PyTorch
//! (`scripts/bench_reference.py`) measure, so that the two can be compared as a ratio on the same
//! machine in the same run; and the latency of one re-plan of the rolling-horizon scheme (plan,
//! greedy captions, T Euler steps), the figure that decides a robot's control rate.

use std::time::Instant;

use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use serde::Serialize;
use stpi_model::attention::causal_visibility;
use stpi_model::flow::sample_actions;
use stpi_model::gemma::GemmaConfig;
use stpi_model::stpi::{Observations, StPi, StPiConfig, TextInputs};

use crate::policy::decode_greedy;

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

/// Inputs of the right shapes for `config`: uniform pixels, timestamps 0.5 s apart, every slot
/// valid, ids in 2..52 (clear of PAD 0 and EOS 1).
pub fn synthetic_inputs(
    config: &StPiConfig,
    batch: usize,
    device: &Device,
) -> (Observations, TextInputs) {
    let s = &config.shape;
    let frames = config.observation.frames(s.frames);
    let size = config.vision.image_size;
    let pixels = || {
        Tensor::<5>::random(
            [batch, frames * s.views, 3, size, size],
            Distribution::Uniform(-1.0, 1.0),
            device,
        )
    };
    let times: Vec<f32> = (0..batch * frames)
        .map(|i| -0.5 * (frames - 1 - i % frames) as f32)
        .collect();
    let caption = batch * s.prompts * s.caption_tokens;
    let ids = |n: usize| -> Vec<i64> { (0..n as i64).map(|i| 2 + (i * 7) % 50).collect() };
    (
        Observations {
            siglip_pixels: pixels(),
            dino_pixels: pixels(),
            timestamps: Tensor::from_data(TensorData::new(times, [batch, frames]), device),
        },
        TextInputs {
            instruction_ids: Tensor::from_data(
                TensorData::new(
                    ids(batch * s.instruction_tokens),
                    [batch, s.instruction_tokens],
                ),
                device,
            ),
            caption_ids: Tensor::from_data(
                TensorData::new(ids(caption), [batch, s.prompts, s.caption_tokens]),
                device,
            ),
            prefix_valid: vec![true; batch * config.layout().prefix_len()],
            caption_valid: vec![true; caption],
        },
    )
}

/// Median milliseconds of each part of one re-plan.
#[derive(Debug, Serialize)]
pub struct InferTiming {
    pub batch: usize,
    /// T.
    pub sampler_steps: usize,
    /// One VLM forward (prefix, prompts, captions) with its KV cache.
    pub plan_ms: f64,
    /// Greedy decoding of all K captions: up to caption_tokens VLM forwards.
    pub greedy_captions_ms: f64,
    /// VLM forwards the greedy decoding ran (it stops once every caption has ended).
    pub greedy_passes: usize,
    /// T Euler steps of the dual generator on the cached prefix.
    pub sample_ms: f64,
    pub euler_step_ms: f64,
    /// What a re-plan costs: greedy captions (whose first pass is the plan) + sampling.
    pub replan_ms: f64,
    pub peak_rss_mb: Option<f64>,
}

/// Latency of the inference path on `model` for synthetic inputs: `warmup` untimed repetitions,
/// then `iters` (≥ 1) timed ones, medians reported.
pub fn infer_latency(
    model: &StPi,
    batch: usize,
    steps: usize,
    warmup: usize,
    iters: usize,
    device: &Device,
) -> InferTiming {
    let (obs, text) = synthetic_inputs(&model.config, batch, device);
    let (mut plan_ms, mut greedy_ms, mut sample_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut passes = 0;
    let ms = |start: Instant| start.elapsed().as_secs_f64() * 1e3;
    for i in 0..warmup + iters {
        device.sync().expect("device sync");
        let start = Instant::now();
        let plan = model.plan(&obs, text.clone());
        device.sync().expect("device sync");
        let t_plan = ms(start);

        let start = Instant::now();
        let decoded = decode_greedy(model, &obs, &text, 1, 0);
        device.sync().expect("device sync");
        let t_greedy = ms(start);
        let c = model.config.shape.caption_tokens;
        passes = (0..c)
            .filter(|&slot| decoded.valid.chunks(c).any(|caption| caption[slot]))
            .count();

        let start = Instant::now();
        let actions = sample_actions(model, &plan, steps, i as u64);
        let _ = actions.into_data();
        let t_sample = ms(start);
        if i >= warmup {
            plan_ms.push(t_plan);
            greedy_ms.push(t_greedy);
            sample_ms.push(t_sample);
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (plan_ms, greedy_captions_ms, sample_ms) =
        (median(plan_ms), median(greedy_ms), median(sample_ms));
    InferTiming {
        batch,
        sampler_steps: steps,
        plan_ms,
        greedy_captions_ms,
        greedy_passes: passes,
        sample_ms,
        euler_step_ms: sample_ms / steps.max(1) as f64,
        replan_ms: greedy_captions_ms + sample_ms,
        peak_rss_mb: peak_rss_mb(),
    }
}
