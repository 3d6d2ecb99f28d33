//! Timing of a Gemma decoder stack's forward + backward and of a full ST-π training step, the
//! units both we and PyTorch (`scripts/bench_reference.py`) measure, so that the two can be
//! compared as a ratio on the same machine in the same run; and the latency of one re-plan of the
//! rolling-horizon scheme (plan, greedy captions, T Euler steps), the figure that decides a
//! robot's control rate; the samples per second of the data loader, which LeRobot's
//! (`scripts/bench_loader_lerobot.py`) is compared with; and frames/s of the in-process AV1
//! decoder, against PyAV's libdav1d (`scripts/bench_decode.py`) on the same file.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Bool, Device, Distribution, Int, Tensor, TensorData};
use serde::Serialize;
use stpi_data::DataError;
use stpi_data::config::DataFile;
use stpi_data::loader::{Cursor, Loader, LoaderConfig};
use stpi_data::sample::SampleConfig;
use stpi_data::seed::SplitMix64;
use stpi_data::video::{Av1Options, Decoders, VideoFile};
use stpi_losses::LossWeights;
use stpi_model::attention::causal_visibility;
use stpi_model::dinov2::Dinov2Config;
use stpi_model::flow::{sample_actions, seeded_noise};
use stpi_model::gemma::GemmaConfig;
use stpi_model::groups::{ALL_GROUPS, Group};
use stpi_model::recompute::Checkpointing;
use stpi_model::siglip::SiglipConfig;
use stpi_model::stpi::{Observations, SampleShape, StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::synthetic_inputs;
use stpi_model::time_encoder::TimeEncoderConfig;
use stpi_serve::client::{Client, libero_observation};
use stpi_serve::numpy::get;
use stpi_serve::session::Session;
use stpi_serve::{Mapping, ServeOptions, Server};
use stpi_train::batch::{ModelBatch, Targets};
use stpi_train::config::OptimConfig;
use stpi_train::memory_plan::{PlanStep, plan};
use stpi_train::optimizer::AdamW;
use stpi_train::policy::{Policy, decode_greedy};
use stpi_train::precision::{self, Precision};
use stpi_train::replicas::Replicas;
use stpi_train::step::{Part, Step, Watch, train_step};

use crate::allocator;

/// The shape of one benchmark case (flags of `stpi-bench gemma`).
#[derive(Clone, Debug, Serialize, clap::Args)]
pub struct GemmaCase {
    #[arg(long, default_value_t = 256)]
    pub width: usize,
    #[arg(long, default_value_t = 4)]
    pub depth: usize,
    #[arg(long, default_value_t = 8)]
    pub heads: usize,
    #[arg(long, default_value_t = 1)]
    pub kv_heads: usize,
    #[arg(long, default_value_t = 32)]
    pub head_dim: usize,
    #[arg(long, default_value_t = 1024)]
    pub mlp: usize,
    #[arg(long, default_value_t = 128)]
    pub seq: usize,
    #[arg(long, default_value_t = 4)]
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
    status_mb("VmHWM:")
}

/// Resident memory of this process now (Linux `VmRSS`), in MiB.
pub fn rss_mb() -> Option<f64> {
    status_mb("VmRSS:")
}

fn status_mb(key: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(key))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The mid-size model of the throughput benchmark (91.8 M parameters): every part present at
/// widths where a 2-core CPU step takes seconds, not minutes. The VLM's Gemma shape is the one
/// `scripts/bench_reference.py --stpi mid` builds in PyTorch; images are 112² (8×8 patches of 14)
/// at the paper's W = 4, V = 2, K = 3, M = 4, H = 16, so the VLM sequence is 338 tokens.
pub fn mid_size() -> StPiConfig {
    let llm = GemmaConfig {
        width: 768,
        depth: 6,
        mlp_width: 3072,
        heads: 8,
        kv_heads: 1,
        head_dim: 64,
        vocab_size: Some(8192),
        ..GemmaConfig::tiny()
    };
    let expert = GemmaConfig {
        width: 384,
        mlp_width: 1536,
        vocab_size: None,
        adarms_cond_width: Some(384),
        ..llm.clone()
    };
    let vision = SiglipConfig {
        width: 384,
        depth: 4,
        mlp_width: 1536,
        heads: 6,
        patch_size: 14,
        image_size: 112,
        ..SiglipConfig::tiny()
    };
    StPiConfig {
        geometry: Dinov2Config {
            width: 384,
            depth: 4,
            mlp_width: 1536,
            heads: 6,
            image_size: 112,
            ..Dinov2Config::tiny()
        },
        time_encoder: TimeEncoderConfig {
            fourier_features: 128,
            width: 128,
            sigma: 1.0,
        },
        action_dim: 32,
        shape: SampleShape {
            frames: 4,
            views: 2,
            prompts: 3,
            semantic: 4,
            horizon: 16,
            instruction_tokens: 48,
            caption_tokens: 16,
            history_pool: 2,
        },
        vision,
        llm,
        expert,
        ..StPiConfig::tiny()
    }
}

/// `tiny` (the smoke config) or `mid` ([`mid_size`]).
pub fn step_preset(name: &str) -> Option<StPiConfig> {
    match name {
        "tiny" => Some(StPiConfig::tiny()),
        "mid" => Some(mid_size()),
        _ => None,
    }
}

/// A synthetic model batch for `config`: [`synthetic_inputs`] plus targets of the right shapes
/// with every mask set, so that every loss term runs.
pub fn synthetic_batch(config: &StPiConfig, batch: usize, device: &Device) -> ModelBatch {
    let (observations, text) = synthetic_inputs(config, batch, device);
    let s = &config.shape;
    let (k, c, h, a) = (s.prompts, s.caption_tokens, s.horizon, config.action_dim);
    let normal = Distribution::Normal(0.0, 1.0);
    let all = |n: usize| vec![true; n];
    let targets = Targets {
        captions: text.caption_ids.clone(),
        caption_mask: Tensor::<3, Bool>::from_data(
            TensorData::new(all(batch * k * c), [batch, k, c]),
            device,
        ),
        spatial: Tensor::random([batch, k, 6], normal, device),
        spatial_mask: Tensor::from_data(TensorData::new(all(batch * k * 6), [batch, k, 6]), device),
        temporal: Tensor::random([batch, k], Distribution::Uniform(0.0, 5.0), device),
        temporal_mask: Tensor::from_data(TensorData::new(all(batch * k), [batch, k]), device),
        actions: Tensor::random([batch, h, a], normal, device),
        step_mask: Tensor::from_data(TensorData::new(all(batch * h), [batch, h]), device),
        dim_mask: Tensor::from_data(TensorData::new(all(a), [a]), device),
    };
    ModelBatch {
        observations,
        text,
        targets,
        samples: batch,
        truncated_tokens: 0,
    }
}

/// Median milliseconds of one training step and of its parts.
#[derive(Debug, Serialize)]
pub struct StepTiming {
    pub params: usize,
    pub batch: usize,
    /// VLM sequence length (f_4D, instruction, prompt blocks, captions) per sample.
    pub vlm_tokens: usize,
    pub step_ms_median: f64,
    pub step_ms_min: f64,
    /// Objective (VLM forward, readouts, both generators, losses).
    pub forward_ms: f64,
    pub backward_ms: f64,
    /// Global gradient norm, clip factor and AdamW update.
    pub optimizer_ms: f64,
    pub samples_per_s: f64,
    /// VLM sequence tokens per second.
    pub tokens_per_s: f64,
    /// Resident memory before the model was built, and the process's peak after the steps.
    pub base_rss_mb: Option<f64>,
    pub peak_rss_mb: Option<f64>,
    /// The most heap bytes the model, batch and steps held at once, in MiB: the heap's peak
    /// over what was live before the model was built ([`crate::allocator`]).
    pub heap_peak_mb: f64,
    /// The memory plan's peak for this step (`stpi_train::memory_plan`), in MiB.
    pub planned_peak_mb: f64,
    /// `planned_peak_mb / heap_peak_mb`: within 0.8–1.2 the plan holds.
    pub planned_over_measured: f64,
    /// The weighted total loss of every step, warm-up included (every step trains on the same
    /// batch from the same weights), to compare precisions step by step.
    pub losses: Vec<f32>,
}

/// Full training steps of `config` on a synthetic batch, the trainer's [`train_step`] with
/// every loss weighted (SPEC §4 defaults), global-norm clip at 1, AdamW with weight decay,
/// activations in `compute` (every group trains, so every weight is an f32 master), under
/// `checkpointing`. `warmup` untimed steps, then `iters` (≥ 1) timed ones.
pub fn training_step(
    config: &StPiConfig,
    batch: usize,
    device: &Device,
    compute: precision::Dtype,
    checkpointing: Checkpointing,
    (warmup, iters): (usize, usize),
) -> StepTiming {
    let base_rss_mb = rss_mb();
    let base_heap = allocator::reset_heap_peak();
    let mut replicas = Replicas::new(std::slice::from_ref(device), checkpointing);
    let device = replicas.device(0).clone();
    // The same weights and batch in every process, so that two runs' losses compare.
    device.seed(0);
    let precision = Precision {
        frozen: precision::Dtype::F32,
        compute,
    };
    let mut model = precision::apply(config.init(&device), &[], precision);
    let params = model.num_params();
    let data = synthetic_batch(config, batch, &device);
    let mut optim = AdamW::new(&OptimConfig {
        lr: 1e-4,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 1e-2,
        clip_norm: Some(1.0),
        accumulation: 1,
        group_lr: BTreeMap::new(),
    });
    let lr = |_: &str| 1e-4;
    let watch = Stopwatch::new(&device);
    let (mut total, mut forward, mut backward, mut update) = (vec![], vec![], vec![], vec![]);
    let mut losses = Vec::with_capacity(warmup + iters);
    for step in 0..warmup + iters {
        let spec = Step {
            index: step as u64,
            seed: 0,
            weights: LossWeights::default(),
            accumulation: 1,
            clip_norm: Some(1.0),
            lr: &lr,
        };
        let start = watch.start();
        let report;
        (model, report) = train_step(
            model,
            &spec,
            &mut replicas,
            &mut optim,
            &mut |_| Ok(data.clone()),
            &watch,
        )
        .expect("synthetic batch shapes match the config");
        let [t_forward, t_backward, t_update] = watch.laps();
        losses.push(report.metrics(1, "", 0.0, 1.0).loss);
        if step >= warmup {
            total.push(ms(start));
            forward.push(t_forward);
            backward.push(t_backward);
            update.push(t_update);
        }
    }
    let step_ms_min = total.iter().copied().fold(f64::INFINITY, f64::min);
    let step_ms_median = median(total);
    let vlm_tokens = config.layout().len();
    let mib = f64::from(1u32 << 20);
    let heap_peak_mb = allocator::heap_peak().saturating_sub(base_heap) as f64 / mib;
    let planned_peak_mb = planned_peak(config, batch, precision, checkpointing) / mib;
    StepTiming {
        params,
        batch,
        vlm_tokens,
        step_ms_median,
        step_ms_min,
        forward_ms: median(forward),
        backward_ms: median(backward),
        optimizer_ms: median(update),
        samples_per_s: batch as f64 / (step_ms_median / 1e3),
        tokens_per_s: (batch * vlm_tokens) as f64 / (step_ms_median / 1e3),
        base_rss_mb,
        peak_rss_mb: peak_rss_mb(),
        heap_peak_mb,
        planned_peak_mb,
        planned_over_measured: planned_peak_mb / heap_peak_mb,
        losses,
    }
}

/// The plan of [`training_step`]'s step: every group trains, every loss term runs, one device.
pub fn planned_peak(
    config: &StPiConfig,
    batch: usize,
    precision: Precision,
    checkpointing: Checkpointing,
) -> f64 {
    let trainable: Vec<Group> = ALL_GROUPS
        .into_iter()
        .filter(|g| *g != Group::LlmLora)
        .collect();
    let step = PlanStep {
        trainable: &trainable,
        lora: None,
        loss: LossWeights::default(),
        micro_batch: batch,
        accumulation: 1,
        replicas: 1,
        all_reduce: false,
        precision,
        checkpointing,
        // The benchmark's step keeps no moving average.
        ema: &[],
    };
    plan(config, &step).total()
}

/// Times the [`Part`]s of a step of one replica, waiting for the device at the end of each so
/// that a part's time is its own work rather than work still queued from the one before.
struct Stopwatch {
    device: Device,
    /// When the last part ended, and each part's milliseconds in this step.
    laps: Mutex<(Instant, [f64; 3])>,
}

impl Stopwatch {
    fn new(device: &Device) -> Self {
        Stopwatch {
            device: device.clone(),
            laps: Mutex::new((Instant::now(), [0.0; 3])),
        }
    }

    /// Waits for the device, then starts timing a step; returns when it started.
    fn start(&self) -> Instant {
        self.device.sync().expect("device sync");
        let start = Instant::now();
        *self.laps.lock().expect("not poisoned") = (start, [0.0; 3]);
        start
    }

    /// Objective, backward and update milliseconds of the step since [`Stopwatch::start`].
    fn laps(&self) -> [f64; 3] {
        self.laps.lock().expect("not poisoned").1
    }
}

impl Watch for Stopwatch {
    fn ended(&self, part: Part) {
        self.device.sync().expect("device sync");
        let mut laps = self.laps.lock().expect("not poisoned");
        let now = Instant::now();
        laps.1[part as usize] += (now - laps.0).as_secs_f64() * 1e3;
        laps.0 = now;
    }
}

fn ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Latency of one action chunk (the plan, then T Euler steps over its cache) and, unless only
/// the chunk is timed, of the rest of a re-plan; milliseconds, medians unless named otherwise.
#[derive(Debug, Serialize)]
pub struct InferTiming {
    pub batch: usize,
    /// T.
    pub sampler_steps: usize,
    /// One action chunk: the plan, then the T steps, ending with the chunk on the host. The
    /// unit `scripts/bench_reference.py --infer` times in PyTorch.
    pub chunk_ms_p50: f64,
    pub chunk_ms_p90: f64,
    /// One VLM forward (prefix, prompts, captions) with its KV cache.
    pub plan_ms: f64,
    /// T Euler steps of the dual generator on the cached prefix.
    pub sample_ms: f64,
    pub euler_step_ms: f64,
    /// Greedy decoding of all K captions: up to caption_tokens VLM forwards.
    pub greedy_captions_ms: Option<f64>,
    /// VLM forwards the greedy decoding ran (it stops once every caption has ended).
    pub greedy_passes: Option<usize>,
    /// The same T steps without the prefix cache: each step runs the whole VLM forward again
    /// before the expert, as a model without a KV cache would.
    pub sample_uncached_ms: Option<f64>,
    /// What a re-plan costs: greedy captions (whose first pass is the plan) + sampling.
    pub replan_ms: Option<f64>,
    pub peak_rss_mb: Option<f64>,
}

/// What [`infer_latency`] times.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InferParts {
    /// The action chunk alone (plan + T steps).
    Chunk,
    /// Also greedy caption decoding and the uncached T steps.
    Replan,
}

/// The rest of a re-plan, per repetition.
struct ReplanTimes {
    greedy_ms: f64,
    passes: usize,
    uncached_ms: f64,
}

/// Latency of the inference path on `model` for synthetic inputs: `warmup` untimed repetitions,
/// then `iters` (≥ 1) timed ones.
pub fn infer_latency(
    model: &StPi,
    (batch, steps): (usize, usize),
    (warmup, iters): (usize, usize),
    parts: InferParts,
    device: &Device,
) -> InferTiming {
    let (obs, text) = synthetic_inputs(&model.config, batch, device);
    let (mut plan_ms, mut sample_ms, mut chunk_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut replans = Vec::new();
    for i in 0..warmup + iters {
        device.sync().expect("device sync");
        let start = Instant::now();
        let plan = model.plan(&obs, text.clone());
        device.sync().expect("device sync");
        let t_plan = ms(start);
        let start = Instant::now();
        let _ = sample_actions(model, &plan, steps, i as u64).into_data();
        let t_sample = ms(start);
        drop(plan);
        let replan = (parts == InferParts::Replan).then(|| replan_times(model, &obs, &text, steps));
        if i >= warmup {
            plan_ms.push(t_plan);
            sample_ms.push(t_sample);
            chunk_ms.push(t_plan + t_sample);
            replans.extend(replan);
        }
    }
    let sample_ms = median(sample_ms);
    let greedy_captions_ms =
        (!replans.is_empty()).then(|| median(replans.iter().map(|r| r.greedy_ms).collect()));
    InferTiming {
        batch,
        sampler_steps: steps,
        chunk_ms_p50: percentile(chunk_ms.clone(), 0.5),
        chunk_ms_p90: percentile(chunk_ms, 0.9),
        plan_ms: median(plan_ms),
        sample_ms,
        euler_step_ms: sample_ms / steps.max(1) as f64,
        greedy_captions_ms,
        greedy_passes: replans.last().map(|r| r.passes),
        sample_uncached_ms: (!replans.is_empty())
            .then(|| median(replans.iter().map(|r| r.uncached_ms).collect())),
        replan_ms: greedy_captions_ms.map(|greedy| greedy + sample_ms),
        peak_rss_mb: peak_rss_mb(),
    }
}

/// Greedy caption decoding, and T steps that each rerun the VLM instead of reading its cache.
fn replan_times(model: &StPi, obs: &Observations, text: &TextInputs, steps: usize) -> ReplanTimes {
    let device = text.instruction_ids.device();
    let start = Instant::now();
    let decoded = decode_greedy(model, obs, text, 1, 0);
    device.sync().expect("device sync");
    let greedy_ms = ms(start);
    let c = model.config.shape.caption_tokens;
    let passes = (0..c)
        .filter(|&slot| decoded.valid.chunks(c).any(|caption| caption[slot]))
        .count();
    drop(decoded);

    let batch = text.instruction_ids.dims()[0];
    let noise = seeded_noise(
        [batch, model.config.shape.horizon, model.config.action_dim],
        0,
        &device,
    );
    let tau = vec![0.5f32; batch];
    let start = Instant::now();
    for _ in 0..steps {
        let fresh = model.plan(obs, text.clone());
        let _ = model.velocity(&fresh, noise.clone(), &tau).into_data();
    }
    ReplanTimes {
        greedy_ms,
        passes,
        uncached_ms: ms(start),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timed_step_is_its_three_parts() {
        let t = training_step(
            &StPiConfig::tiny(),
            1,
            &Device::flex(),
            precision::Dtype::F32,
            Checkpointing::None,
            (1, 1),
        );
        let parts = [t.forward_ms, t.backward_ms, t.optimizer_ms];
        assert!(parts.iter().all(|&ms| ms > 0.0), "{t:?}");
        // The parts are consecutive spans inside the step: together at most all of it.
        assert!(parts.iter().sum::<f64>() <= t.step_ms_median, "{t:?}");
    }

    #[test]
    fn a_timed_loader_run_counts_the_batches_it_timed() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/fixtures.toml");
        let file = DataFile::load(&path).unwrap();
        let case = LoaderCase {
            window: 4,
            views: 2,
            image_size: 32,
            batch: 2,
            workers: 1,
            prefetch: None,
            warmup: 1,
            batches: 3,
        };
        let t = loader_throughput(&file, &case).unwrap();
        assert_eq!(t.samples, 6, "{t:?}");
        assert_eq!(
            t.dataset_samples,
            file.data.open_sources().unwrap().epoch_len()
        );
        assert!(
            t.samples_per_s > 0.0 && t.samples_per_s.is_finite(),
            "{t:?}"
        );
        let expected = 1e3 / t.samples_per_s;
        assert!(
            (t.worker_ms_per_sample - expected).abs() < 1e-9 * expected,
            "{t:?}"
        );
        let empty = LoaderCase {
            batch: 10_000,
            ..case
        };
        let e = loader_throughput(&file, &empty).unwrap_err().to_string();
        assert!(e.contains("batch_size"), "{e}");
    }
}

/// Round trips through `stpi-serve`'s server against the same plan called in process.
#[derive(Debug, Serialize)]
pub struct ServeTiming {
    pub requests: usize,
    /// `Policy::act_live` on the same window, in this process.
    pub in_process_p50_ms: f64,
    pub in_process_p99_ms: f64,
    /// Request sent → reply read, over a 127.0.0.1 websocket.
    pub round_trip_p50_ms: f64,
    pub round_trip_p99_ms: f64,
    /// The server's own `server_timing.infer_ms`.
    pub server_infer_p50_ms: f64,
    /// Round trip − in process (medians): packing, socket, unpacking, the request's decoding.
    pub overhead_p50_ms: f64,
    /// `overhead_p50_ms / in_process_p50_ms`.
    pub overhead_fraction: f64,
    /// Bytes of one request (two 224² uint8 images, an 8-dim state, a prompt).
    pub request_bytes: usize,
}

/// Serves `served` on a free 127.0.0.1 port and sends it `warmup + iters` LIBERO-keyed
/// requests from one client, each followed by the same window planned by `local` in process
/// (interleaved, so that a shared machine's load hits both alike). Runs the model on the
/// compute pool as the server does, so it must not itself be called from the pool.
pub fn serve_latency(
    served: Policy,
    local: &Policy,
    (steps, warmup, iters): (usize, usize, usize),
    device: &Device,
) -> Result<ServeTiming, String> {
    let options = ServeOptions {
        mapping: Mapping::libero(),
        api_key: None,
        max_request_bytes: 32 << 20,
        steps,
        seed: 0,
    };
    let (mapping, _) = Mapping::libero().fit_views(local.views());
    let server =
        Server::bind("127.0.0.1:0", served, device.clone(), options).map_err(|e| e.to_string())?;
    let address = server.local_addr().map_err(|e| e.to_string())?;
    std::thread::spawn(move || server.run());
    let mut client = Client::connect(address)?;
    let mut session = Session::new(local.sample_config().window, local.views());
    let (mut local_ms, mut trip_ms, mut infer_ms) = (Vec::new(), Vec::new(), Vec::new());
    let mut request_bytes = 0;
    for i in 0..warmup + iters {
        let request = libero_observation(i as u64, "pick up the red block");
        request_bytes = request.len();
        let start = Instant::now();
        let reply = client.request(request.clone())?;
        let t_trip = ms(start);
        let infer = reply_infer_ms(&reply)?;

        let Ok(rmpv::Value::Map(entries)) = rmpv::decode::read_value(&mut &request[..]) else {
            unreachable!("the request was packed above");
        };
        let observed = mapping.decode(&entries).map_err(|e| e.to_string())?;
        let window = session.observe(observed);
        let start = Instant::now();
        stpi_kernels::on_compute_pool(|| local.act_live(&window, steps, i as u64, device))
            .map_err(|e| e.to_string())?;
        let t_local = ms(start);
        if i >= warmup {
            local_ms.push(t_local);
            trip_ms.push(t_trip);
            infer_ms.push(infer);
        }
    }
    let (local_p50, trip_p50) = (median(local_ms.clone()), median(trip_ms.clone()));
    Ok(ServeTiming {
        requests: iters,
        in_process_p50_ms: local_p50,
        in_process_p99_ms: percentile(local_ms, 0.99),
        round_trip_p50_ms: trip_p50,
        round_trip_p99_ms: percentile(trip_ms, 0.99),
        server_infer_p50_ms: median(infer_ms),
        overhead_p50_ms: trip_p50 - local_p50,
        overhead_fraction: (trip_p50 - local_p50) / local_p50,
        request_bytes,
    })
}

fn reply_infer_ms(reply: &[u8]) -> Result<f64, String> {
    let value = rmpv::decode::read_value(&mut &reply[..]).map_err(|e| e.to_string())?;
    let timing = value.as_map().and_then(|m| get(m, "server_timing"));
    timing
        .and_then(|t| t.as_map())
        .and_then(|t| get(t, "infer_ms"))
        .and_then(rmpv::Value::as_f64)
        .ok_or_else(|| format!("a reply without server_timing.infer_ms: {value}"))
}

/// The `q` quantile (nearest rank) of `v`, which is not empty.
fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

/// The flags of `stpi-bench loader`: the sample shape and loader settings that override a data
/// config's, and how many batches to time.
#[derive(Clone, Debug, Serialize, clap::Args)]
pub struct LoaderCase {
    /// W: frames per sample window.
    #[arg(long, default_value_t = 4)]
    pub window: usize,
    /// V: camera views per frame.
    #[arg(long, default_value_t = 2)]
    pub views: usize,
    #[arg(long, default_value_t = 224)]
    pub image_size: u32,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Worker threads building batches.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Batches built ahead (default: twice the workers, so none waits for the consumer).
    #[arg(long)]
    pub prefetch: Option<usize>,
    /// Untimed batches first (opening files, filling the episode cache).
    #[arg(long, default_value_t = 4)]
    pub warmup: usize,
    /// Timed batches.
    #[arg(long, default_value_t = 40)]
    pub batches: usize,
}

/// Samples per second of the full loader on a data config's sources.
#[derive(Debug, Serialize)]
pub struct LoaderTiming {
    /// Samples in the mixture's epoch.
    pub dataset_samples: usize,
    pub samples: usize,
    pub seconds: f64,
    pub samples_per_s: f64,
    /// Milliseconds of worker time per sample (`workers / samples_per_s`).
    pub worker_ms_per_sample: f64,
    pub peak_rss_mb: Option<f64>,
    /// The machine's 1-minute load average when the timing ended, to label a loaded run.
    pub loadavg_1m: Option<f64>,
}

/// The loader's throughput as training sees it: [`Loader`] batches in order, each sample's
/// targets, every view of its W window frames decoded and preprocessed to `image_size`, the
/// consumer taking batches as fast as the workers build them. The data config's `[data]`
/// settings and `[model]` shape are overridden by `case`.
pub fn loader_throughput(file: &DataFile, case: &LoaderCase) -> Result<LoaderTiming, DataError> {
    let sample_config = SampleConfig {
        window: case.window,
        ..file.sample_config()
    };
    let config = LoaderConfig {
        batch_size: case.batch,
        workers: case.workers,
        prefetch: case.prefetch.unwrap_or(2 * case.workers),
        views: case.views,
        image_size: case.image_size,
        ..file.loader_config()
    };
    let mixture = file.data.open_sources()?;
    let dataset_samples = mixture.epoch_len();
    let mut loader = Loader::start(mixture, sample_config, config, Cursor::default())?;
    for _ in 0..case.warmup {
        loader.next_batch()?;
    }
    let start = Instant::now();
    let mut samples = 0;
    for _ in 0..case.batches {
        samples += loader.next_batch()?.samples.len();
    }
    let seconds = start.elapsed().as_secs_f64();
    let samples_per_s = samples as f64 / seconds;
    Ok(LoaderTiming {
        dataset_samples,
        samples,
        seconds,
        samples_per_s,
        worker_ms_per_sample: 1e3 * case.workers as f64 / samples_per_s,
        peak_rss_mb: peak_rss_mb(),
        loadavg_1m: loadavg_1m(),
    })
}

fn loadavg_1m() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Frames/s of the in-process AV1 decoder on one file, pictures converted to RGB as the
/// loader takes them: `sequential` over its first frames, and `windows` of W consecutive
/// frames at random starts, each from a freshly opened file as a lone `load_window` does
/// (`fresh`) or through one kept [`Decoders`] as a loader worker does (`kept`).
#[derive(Debug, Serialize)]
pub struct DecodeTiming {
    pub frames: usize,
    pub passes: usize,
    pub sequential_frames_per_s: f64,
    pub window: Option<WindowTiming>,
}

#[derive(Debug, Serialize)]
pub struct WindowTiming {
    pub window: usize,
    pub windows: usize,
    pub fresh_frames_per_s: f64,
    pub kept_frames_per_s: f64,
    /// `kept` with the windows in increasing order, as a rollout or a sequential reader asks.
    pub kept_sorted_frames_per_s: f64,
}

/// Median over `passes` of each figure in [`DecodeTiming`]; the variants alternate within a
/// pass so that a loaded machine slows them alike.
pub fn decode_rate(
    path: &Path,
    frames: usize,
    window: Option<usize>,
    options: Av1Options,
    passes: usize,
) -> Result<DecodeTiming, DataError> {
    let times = VideoFile::open(path)?.frame_times().to_vec();
    let n = frames.min(times.len());
    let starts: Vec<usize> = match window {
        Some(w) if w <= times.len() => {
            let mut rng = SplitMix64::new(0);
            (0..n / w)
                .map(|_| (rng.unit() * (times.len() - w + 1) as f64) as usize)
                .collect()
        }
        _ => Vec::new(),
    };
    let mut sorted = starts.clone();
    sorted.sort_unstable();
    let (mut sequential, mut fresh, mut kept, mut kept_sorted) = (vec![], vec![], vec![], vec![]);
    for _ in 0..passes.max(1) {
        let start = Instant::now();
        let mut decoders = Decoders::new(options);
        // In chunks, as a loader asks, so that memory stays flat however many frames.
        for chunk in times[..n].chunks(32) {
            decoders.decode_at(path, chunk)?;
        }
        sequential.push(n as f64 / start.elapsed().as_secs_f64());
        let Some(w) = window.filter(|_| !starts.is_empty()) else {
            continue;
        };
        let delivered = (starts.len() * w) as f64;
        let start = Instant::now();
        for &s in &starts {
            VideoFile::open(path)?.decode_at(&times[s..s + w])?;
        }
        fresh.push(delivered / start.elapsed().as_secs_f64());
        for (order, rates) in [(&starts, &mut kept), (&sorted, &mut kept_sorted)] {
            let start = Instant::now();
            let mut decoders = Decoders::new(options);
            for &s in order {
                decoders.decode_at(path, &times[s..s + w])?;
            }
            rates.push(delivered / start.elapsed().as_secs_f64());
        }
    }
    Ok(DecodeTiming {
        frames: n,
        passes: passes.max(1),
        sequential_frames_per_s: median(sequential),
        window: window.filter(|_| !starts.is_empty()).map(|w| WindowTiming {
            window: w,
            windows: starts.len(),
            fresh_frames_per_s: median(fresh),
            kept_frames_per_s: median(kept),
            kept_sorted_frames_per_s: median(kept_sorted),
        }),
    })
}
