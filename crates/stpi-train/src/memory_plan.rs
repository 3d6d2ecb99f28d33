//! The memory plan of a training step: what one device holds at the step's peak for a config,
//! a phase and a micro-batch, counted from the architecture and from what Burn's autodiff (and
//! the fused kernels' backward steps in stpi-kernels) keep for the backward pass.
//!
//! The peak is taken as everything alive at once: the weights, the gradients, AdamW's moments,
//! the activations kept for backward, and the largest transient of one op (its workspace). It
//! is an upper bound in one respect: backward frees activations as it produces gradients, so
//! the two never peak together in full (measured against the CPU peak in docs/performance.md).
//!
//! What autodiff keeps, per op, is decided by which inputs need a gradient: a matmul keeps
//! each operand only when the other one needs a gradient, so a frozen linear layer keeps no
//! input while a trainable one keeps it; an elementwise product keeps each factor for the
//! other's gradient; RMS/LayerNorm, GELU and GeGLU keep their inputs, masked softmax its
//! output; RoPE keeps its (shared) tables; reshapes, concatenations and sums keep shapes only.
//! A part of the network none of whose inputs or weights needs a gradient keeps nothing.
//!
//! Checkpointing changes what is kept. `ops` (Burn's) recomputes only ops Burn marks
//! memory-bound, and every tensor the model keeps is an input of a matmul or of a fused kernel
//! (compute-bound: kept), so its plan is `none`'s (measured: docs/performance.md). `layers`
//! keeps, of each trainable or tracked transformer stack, only the layers' inputs (and a
//! decoder layer's keys and values, which the expert reads), and adds one layer's activations:
//! the one being recomputed in backward.

use burn::tensor::Device;
use stpi_losses::LossWeights;
use stpi_model::gemma::GemmaConfig;
use stpi_model::groups::{Group, parameter_table};
use stpi_model::lora::LoraConfig;
use stpi_model::recompute::Checkpointing;
use stpi_model::stpi::StPiConfig;

pub use crate::precision::{Dtype, Precision};

/// The step being planned: what trains, which loss terms run, and how the batch is split.
#[derive(Clone, Debug)]
pub struct PlanStep<'a> {
    pub trainable: &'a [Group],
    /// Adapters on the VLM (attached whenever the config has a `[lora]` table, trained or not).
    pub lora: Option<LoraConfig>,
    /// Terms weighted 0 are not computed, so they keep nothing.
    pub loss: LossWeights,
    pub micro_batch: usize,
    /// Micro-batches per device per optimizer step.
    pub accumulation: usize,
    /// Data-parallel devices.
    pub replicas: usize,
    /// Whether the replicas all-reduce their gradients in place (CUDA, through Burn's
    /// collective: [`crate::gradient_sum`]) rather than gather them on the first device.
    pub all_reduce: bool,
    pub precision: Precision,
    pub checkpointing: Checkpointing,
    /// The groups `[ema]` averages (every group some phase of the stage trains), empty
    /// without it.
    pub ema: &'a [Group],
}

/// Bytes at the step's peak on the first device (the one holding the optimizer and, unless they
/// all-reduce, receiving every replica's gradients; the others hold no moments and one gradient
/// set).
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryPlan {
    pub trainable_params: usize,
    pub frozen_params: usize,
    pub weights: f64,
    /// Gradient sets alive at once: one per replica where all are gathered on the first device
    /// before they are summed, one where they are all-reduced, plus the accumulator's when
    /// micro-batches accumulate.
    pub gradient_sets: usize,
    pub gradients: f64,
    /// AdamW: two f32 moments per trainable parameter.
    pub optimizer: f64,
    /// `[ema]`: one f32 average per parameter of the groups the stage trains.
    pub ema: f64,
    /// Kept for backward over the micro-batch, the batch's pixels included.
    pub activations: f64,
    /// Of `activations`, the LoRA-adapted projection weights `W + s·A·B`: Burn materialises
    /// each one per forward and a matmul whose input needs a gradient keeps it.
    pub lora_merged: f64,
    /// The largest transient of one op at this micro-batch.
    pub workspace: f64,
    pub micro_batch: usize,
    pub checkpointing: Checkpointing,
}

impl MemoryPlan {
    pub fn total(&self) -> f64 {
        self.weights
            + self.gradients
            + self.optimizer
            + self.ema
            + self.activations
            + self.workspace
    }
}

/// The plan of `step` for a model of `config`.
pub fn plan(config: &StPiConfig, step: &PlanStep) -> MemoryPlan {
    // Parameters are lazy: building the model reads no weights and allocates none.
    let (table, _) = parameter_table(&config.init(&Device::default()));
    let lora_params = step.lora.map_or(0, |l| l.parameters(&config.llm));
    let (mut trainable, mut frozen, mut averaged) = (0, 0, 0);
    for (group, mut count) in table {
        if group == Group::LlmLora {
            count += lora_params;
        }
        if step.trainable.contains(&group) {
            trainable += count;
        } else {
            frozen += count;
        }
        if step.ema.contains(&group) {
            averaged += count;
        }
    }
    let f32 = Dtype::F32.bytes();
    let held = if step.all_reduce {
        1
    } else {
        step.replicas.max(1)
    };
    let gradient_sets = held + usize::from(step.accumulation > 1);
    let kept = kept(config, step);
    let b = step.micro_batch as f64;
    let compute = step.precision.compute.bytes();
    let lora_merged = kept.fixed * compute;
    MemoryPlan {
        trainable_params: trainable,
        frozen_params: frozen,
        weights: trainable as f64 * f32 + frozen as f64 * step.precision.frozen.bytes(),
        gradient_sets,
        gradients: (trainable * gradient_sets) as f64 * f32,
        optimizer: 2.0 * trainable as f64 * f32,
        ema: averaged as f64 * f32,
        activations: b * ((kept.per_sample + kept.layer) * compute + kept.bytes_per_sample)
            + lora_merged,
        lora_merged,
        workspace: b * kept.workspace * compute,
        micro_batch: step.micro_batch,
        checkpointing: step.checkpointing,
    }
}

/// What a step keeps: elements per sample at the compute dtype, bytes per sample stored as
/// they are (masks, pixels), elements independent of the batch (merged LoRA weights), and the
/// largest transient per sample.
#[derive(Default)]
struct Kept {
    per_sample: f64,
    bytes_per_sample: f64,
    fixed: f64,
    workspace: f64,
    /// Layer checkpointing: the stacks keep their layers' inputs only…
    layers: bool,
    /// …plus, per sample, what the largest layer keeps while it is recomputed.
    layer: f64,
}

impl Kept {
    fn transient(&mut self, elements: f64) {
        self.workspace = self.workspace.max(elements);
    }

    /// Under layer checkpointing: what a stack of `depth` layers keeps per layer (`inputs`),
    /// and what its layer keeps in full while it is recomputed.
    fn recomputed(&mut self, depth: f64, inputs: f64, layer: f64) {
        self.per_sample += depth * inputs;
        self.layer = self.layer.max(layer);
    }
}

fn kept(config: &StPiConfig, step: &PlanStep) -> Kept {
    let trains = |g: Group| step.trainable.contains(&g);
    let mut kept = Kept {
        layers: step.checkpointing == Checkpointing::Layers,
        ..Kept::default()
    };
    let images = (config.observation.frames(config.shape.frames) * config.shape.views) as f64;
    let side = config.vision.image_size as f64;
    // The batch's SigLIP and DINOv2 pixels, f32, alive through the step.
    kept.bytes_per_sample += 2.0 * images * 3.0 * side * side * Dtype::F32.bytes();
    let vision = vision(config, step, images, &mut kept);

    let llm = &config.llm;
    let prompts = trains(Group::PromptsSemantic)
        || trains(Group::PromptsSpatial)
        || trains(Group::PromptsTemporal);
    let tracked = vision || prompts || trains(Group::Llm);
    let sequence = config.layout().len() as f64;
    let vlm = Decoder {
        config: llm,
        tokens: sequence,
        keys: sequence,
        weights: trains(Group::Llm),
        lora: step.lora.map(|_| trains(Group::LlmLora)),
    };
    let vlm_out = vlm.keep(tracked, &mut kept);

    let loss = &step.loss;
    // Without decomposition no block plans a caption, so the LM term has nothing to read.
    let layout = config.layout();
    let captions = (layout.prompts * layout.caption) as f64;
    if loss.vlm > 0.0 && loss.lm > 0.0 && (vlm_out || trains(Group::Llm)) {
        let vocab = llm.vocab_size.unwrap_or(0) as f64;
        // The tied head keeps its input when the table trains; log-softmax keeps exp(logits).
        kept.per_sample += captions * (vocab + f(trains(Group::Llm)) * llm.width as f64);
        // Logits, their shifted copy and log-probabilities (forward), or their gradients.
        kept.transient(3.0 * captions * vocab);
    }
    if loss.flow > 0.0 {
        let horizon = config.shape.horizon as f64;
        let expert = Decoder {
            config: &config.expert,
            tokens: horizon,
            keys: sequence + horizon,
            weights: trains(Group::Expert),
            lora: None,
        };
        let suffix = trains(Group::ActionIo);
        for _ in config.generators.passes() {
            let out = expert.keep(suffix || vlm_out, &mut kept);
            // Each pass's mask [H, L + H].
            kept.bytes_per_sample += horizon * (sequence + horizon);
            if out && suffix {
                // action_out_proj keeps its input.
                kept.per_sample += horizon * config.expert.width as f64;
            }
        }
    }
    kept
}

/// The encoders, vision_proj, the geometry adapter and the fusion; returns whether f_4D needs
/// a gradient.
fn vision(config: &StPiConfig, step: &PlanStep, images: f64, kept: &mut Kept) -> bool {
    let trains = |g: Group| step.trainable.contains(&g);
    let grid = config.grid() as f64;
    let patches = grid * grid;
    let v = &config.vision;
    let mut siglip = trains(Group::Vision);
    if siglip {
        let layer = Vit {
            width: v.width as f64,
            mlp: v.mlp_width as f64,
            heads: v.heads as f64,
            tokens: patches,
            layer_scale: false,
        };
        layer.keep(images, v.depth, kept);
    }
    if trains(Group::VisionProj) {
        kept.per_sample += images * patches * v.width as f64;
        siglip = true;
    }
    let d = config.llm.width as f64;
    let mut geometry = false;
    if config.observation.uses_geometry() {
        let g = &config.geometry;
        let width = g.width as f64;
        geometry = trains(Group::GeometryEncoder);
        if geometry {
            let layer = Vit {
                width,
                mlp: g.mlp_width as f64,
                heads: g.heads as f64,
                tokens: 1.0 + g.num_register_tokens as f64 + patches,
                layer_scale: true,
            };
            layer.keep(images, g.depth, kept);
        }
        let adapter = trains(Group::GeometryAdapter);
        if geometry || adapter {
            // LayerNorm and GELU inputs; fc1 and fc2 inputs when they train.
            let per_token = width + d + f(adapter) * (width + d);
            kept.per_sample += images * patches * per_token;
            geometry = true;
        }
    }
    let fusion = trains(Group::Fusion);
    if fusion {
        // Its linear layer keeps [f_v, f_g, φ].
        let time = config.time_encoder.width as f64;
        kept.per_sample += images * patches * (2.0 * d + time);
    }
    siglip || geometry || fusion || trains(Group::TimeEncoder)
}

/// One pre-norm ViT encoder (SigLIP, DINOv2), trainable: every layer keeps its inputs to both
/// norms, to the four attention projections and to both MLP matmuls, q and k for the scores,
/// the probabilities, v, the GELU input and, with layer scale, both branch outputs.
struct Vit {
    width: f64,
    mlp: f64,
    heads: f64,
    tokens: f64,
    layer_scale: bool,
}

impl Vit {
    fn per_token(&self) -> f64 {
        let w = self.width;
        8.0 * w + 2.0 * self.mlp + self.heads * self.tokens + f(self.layer_scale) * 2.0 * w
    }

    /// The patch convolution keeps the batch's pixels, already counted.
    fn keep(&self, images: f64, depth: usize, kept: &mut Kept) {
        let tokens = images * self.tokens;
        // The final norm's input.
        kept.per_sample += tokens * self.width;
        let (depth, layer) = (depth as f64, tokens * self.per_token());
        // The fused attention builds an all-visible mask per layer, one byte per score.
        let mask = tokens * self.tokens;
        if kept.layers {
            kept.recomputed(depth, tokens * self.width, layer);
            kept.bytes_per_sample += mask;
        } else {
            kept.per_sample += depth * layer;
            kept.bytes_per_sample += depth * mask;
        }
        // Scores and their gradient beside the kept probabilities.
        kept.transient(2.0 * tokens * self.heads * self.tokens);
    }
}

/// A Gemma stack (the VLM, or the expert attending over the VLM's cached keys/values).
struct Decoder<'a> {
    config: &'a GemmaConfig,
    /// Query tokens per sample.
    tokens: f64,
    /// Keys per sample: the tokens, plus the cached prefix for the expert.
    keys: f64,
    /// Whether the decoder's own weights (norms included) train.
    weights: bool,
    /// `Some(trains)` when LoRA adapters are attached to its projections.
    lora: Option<bool>,
}

impl Decoder<'_> {
    /// Adds what the stack keeps when its input needs a gradient (`tracked`) or its weights
    /// train; returns whether its output needs a gradient.
    fn keep(&self, tracked: bool, kept: &mut Kept) -> bool {
        let c = self.config;
        let (d, mlp) = (c.width as f64, c.mlp_width as f64);
        let (q, kv) = (
            (c.heads * c.head_dim) as f64,
            (c.kv_heads * c.head_dim) as f64,
        );
        let projections = self.weights || self.lora == Some(true);
        if !tracked && !projections {
            return false;
        }
        let adaptive = c.adarms_cond_width.is_some();
        let w = f(self.weights);
        let p = f(projections);
        // Per query token: x_mid, the GeGLU inputs, q and the probabilities always; both
        // normed outputs (for the norm weights), the projection inputs (y, y2, attended,
        // hidden) when the projections train, and with adaRMS both gated branch outputs.
        let mut per_token = d + 2.0 * mlp + q + c.heads as f64 * self.keys;
        per_token += w * 2.0 * d + p * (2.0 * d + q + mlp) + f(adaptive) * w * 2.0 * d;
        let depth = c.depth as f64;
        // Layer inputs (RMSNorm keeps them) where they need a gradient: all but the first
        // layer's when only the projections make the stack tracked.
        let inputs = if tracked { depth } else { depth - 1.0 };
        // With k and v over every key.
        let layer = self.tokens * (per_token + d) + 2.0 * kv * self.keys;
        if kept.layers {
            // Its keys and values are outputs, which the expert reads.
            kept.recomputed(depth, self.tokens * (d + 2.0 * kv), layer);
        } else {
            kept.per_sample += depth * layer - (depth - inputs) * self.tokens * d;
        }
        // The RoPE tables and the final norm's input.
        kept.per_sample += 2.0 * self.tokens * c.head_dim as f64;
        kept.per_sample += self.tokens * d * (1.0 + w);
        // The mask, one byte per (query, key), shared by every layer.
        kept.bytes_per_sample += self.tokens * self.keys;
        if self.lora.is_some() {
            // q/k/v keep theirs only where the layer input needs a gradient.
            let qkv = d * (q + 2.0 * kv);
            let rest = q * d + 3.0 * d * mlp;
            kept.fixed += depth * rest + inputs * qkv;
        }
        let heads = c.heads as f64;
        kept.transient((2.0 * heads * self.tokens * self.keys).max(3.0 * self.tokens * mlp));
        true
    }
}

/// Bytes of a policy's weights (`stpi-infer`, `stpi-eval`): every parameter, LoRA merged,
/// stored in `dtype` (the run's `[precision] frozen`: nothing trains at inference).
pub fn policy_weights(config: &StPiConfig, dtype: Dtype) -> f64 {
    let (table, _) = parameter_table(&config.init(&Device::default()));
    let params: usize = table.iter().map(|(_, count)| count).sum();
    params as f64 * dtype.bytes()
}

/// The largest micro-batch with which every step of `steps` (a stage's phases) fits in
/// `capacity` bytes at its own accumulation, if any: a plan is affine in the micro-batch, so
/// two plans give each step's.
pub fn largest_micro_batch(
    config: &StPiConfig,
    steps: &[PlanStep],
    capacity: f64,
) -> Option<usize> {
    let mut largest = usize::MAX;
    for step in steps {
        let at = |micro_batch| {
            let step = PlanStep {
                micro_batch,
                ..step.clone()
            };
            plan(config, &step).total()
        };
        let fixed = at(0);
        let per_sample = at(1) - fixed;
        let room = capacity - fixed;
        if room < per_sample {
            return None;
        }
        largest = largest.min((room / per_sample).floor() as usize);
    }
    Some(largest)
}

/// A micro-batch and the accumulation that reach a number of samples per optimizer step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Split {
    pub micro_batch: usize,
    pub accumulation: usize,
}

/// How to reach `samples` per optimizer step on each step's `replicas` devices within
/// `capacity` bytes: the largest micro-batch that divides each device's share and fits every
/// step of `steps`, with the accumulation that makes up the rest. `None` when not even a
/// micro-batch of 1 fits, or when the devices cannot share `samples` evenly.
pub fn split(
    config: &StPiConfig,
    steps: &[PlanStep],
    samples: usize,
    capacity: f64,
) -> Option<Split> {
    let replicas = steps.first().map_or(1, |s| s.replicas.max(1));
    if samples == 0 || !samples.is_multiple_of(replicas) {
        return None;
    }
    let share = samples / replicas;
    let fits = |s: &Split| {
        steps.iter().all(|step| {
            let step = PlanStep {
                micro_batch: s.micro_batch,
                accumulation: s.accumulation,
                ..step.clone()
            };
            plan(config, &step).total() <= capacity
        })
    };
    (1..=share)
        .rev()
        .filter(|b| share.is_multiple_of(*b))
        .map(|micro_batch| Split {
            micro_batch,
            accumulation: share / micro_batch,
        })
        .find(fits)
}

/// The plan as the dry run prints it, one line per part, in GiB.
pub fn plan_table(plan: &MemoryPlan, precision: Precision) -> String {
    let millions = |n: usize| format!("{:.1} M", n as f64 / 1e6);
    let lines = [
        (
            "weights",
            plan.weights,
            format!(
                "{} trainable f32, {} frozen {}",
                millions(plan.trainable_params),
                millions(plan.frozen_params),
                precision.frozen.name()
            ),
        ),
        (
            "gradients",
            plan.gradients,
            format!("f32, {} set(s) alive at once", plan.gradient_sets),
        ),
        (
            "optimizer",
            plan.optimizer,
            "AdamW: two f32 moments per trainable parameter".to_string(),
        ),
        (
            "ema",
            plan.ema,
            "f32 moving average of the weights the stage trains ([ema])".to_string(),
        ),
        (
            "activations",
            plan.activations,
            format!(
                "kept for backward at micro-batch {}, {}{}; LoRA's merged weights {}",
                plan.micro_batch,
                precision.compute.name(),
                match plan.checkpointing {
                    Checkpointing::None => "",
                    Checkpointing::Ops => ", Burn's op checkpointing",
                    Checkpointing::Layers => ", layers recomputed",
                },
                gib(plan.lora_merged)
            ),
        ),
        (
            "workspace",
            plan.workspace,
            "the largest transient of one op".to_string(),
        ),
        ("total", plan.total(), String::new()),
    ];
    lines
        .iter()
        .filter(|(name, bytes, _)| *name != "ema" || *bytes > 0.0)
        .map(|(name, bytes, note)| format!("{name:<12} {:>12}  {note}\n", gib(*bytes)))
        .collect::<String>()
        .replace("  \n", "\n")
}

fn f(flag: bool) -> f64 {
    f64::from(u8::from(flag))
}

/// `12.3 GiB`: binary units, as device memory is reported by its drivers.
pub fn gib(bytes: f64) -> String {
    format!("{:.2} GiB", bytes / f64::from(1u32 << 30))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(trainable: &[Group], loss: LossWeights, micro_batch: usize) -> PlanStep<'_> {
        PlanStep {
            trainable,
            lora: None,
            loss,
            micro_batch,
            accumulation: 1,
            replicas: 1,
            all_reduce: false,
            precision: Precision::F32,
            checkpointing: Checkpointing::None,
            ema: &[],
        }
    }

    const SPATIAL_ONLY: LossWeights = LossWeights {
        lm: 0.0,
        spatial: 1.0,
        temporal: 0.0,
        vlm: 1.0,
        flow: 0.0,
        reduction: stpi_losses::Reduction::Mean,
    };

    #[test]
    fn a_frozen_vlm_behind_a_trainable_fusion_keeps_norm_attention_and_geglu_inputs() {
        // The tiny model: D = 64, F = 128, 4 heads of 16 sharing one kv head, 2 layers;
        // L = 20 observation + 6 instruction + 2 × (2 + 2 + 4) prompt and caption tokens = 42;
        // 2 images of 56² (16 patches each) per sample.
        let config = StPiConfig::tiny();
        let p = plan(&config, &step(&[Group::Fusion], SPATIAL_ONLY, 2));
        // Fusion: [2D + D_t, D] + bias = 144 × 64 + 64.
        assert_eq!(p.trainable_params, 9280);
        assert_eq!(p.trainable_params + p.frozen_params, 244_919);
        assert_eq!(p.weights, 244_919.0 * 4.0);
        assert_eq!(p.gradients, 9280.0 * 4.0);
        assert_eq!(p.optimizer, 9280.0 * 8.0);
        // Per sample, in elements: the fusion's input 2 × 16 × 144 = 4608; per VLM layer and
        // token the x_mid (64), gate and up (2 × 128), q (64) and probabilities (4 × 42), so
        // 2 × 42 × 552 = 46368, plus the layer inputs 2 × 42 × 64 = 5376, k and v
        // 2 × 2 × 16 × 42 = 2688, the RoPE tables 2 × 42 × 16 = 1344 and the final norm's
        // input 42 × 64 = 2688: 63072. In bytes: both pixel tensors 2 × 2 × 3 × 56² × 4 =
        // 150528 and the mask 42² = 1764. Frozen linear layers keep no input.
        let per_sample = 63_072.0 * 4.0 + 150_528.0 + 1764.0;
        assert_eq!(p.activations, 2.0 * per_sample);
        assert_eq!(p.lora_merged, 0.0);
        // The largest transient: one VLM layer's GeGLU, 3 × 42 × 128 per sample (over its
        // scores and their gradient, 2 × 4 × 42²).
        assert_eq!(p.workspace, 2.0 * 3.0 * 42.0 * 128.0 * 4.0);
        let sum = p.weights + p.gradients + p.optimizer + p.activations + p.workspace;
        assert_eq!(p.total(), sum);
    }

    #[test]
    fn the_ema_holds_one_f32_per_parameter_of_every_group_the_stage_trains() {
        let config = StPiConfig::tiny();
        let mut s = step(&[Group::Fusion], SPATIAL_ONLY, 2);
        let without = plan(&config, &s);
        assert_eq!(without.ema, 0.0);
        assert!(!plan_table(&without, Precision::F32).contains("ema"));
        // Phase 2a of a stage whose 2b also trains the time encoder: the average covers both.
        let stage = [Group::Fusion, Group::TimeEncoder];
        s.ema = &stage;
        let with = plan(&config, &s);
        let time_encoder = plan(&config, &step(&[Group::TimeEncoder], SPATIAL_ONLY, 2));
        let averaged = (9280 + time_encoder.trainable_params) as f64 * 4.0;
        assert_eq!(with.ema, averaged);
        assert_eq!(with.total(), without.total() + averaged);
        let table = plan_table(&with, Precision::F32);
        let line = table
            .lines()
            .find(|l| l.starts_with("ema "))
            .unwrap_or_default();
        assert!(
            line.ends_with("f32 moving average of the weights the stage trains ([ema])"),
            "{table}"
        );
    }

    #[test]
    fn layer_checkpointing_keeps_layer_inputs_and_one_layer() {
        let config = StPiConfig::tiny();
        let mut s = step(&[Group::Fusion], SPATIAL_ONLY, 2);
        let none = plan(&config, &s);
        s.checkpointing = Checkpointing::Ops;
        let ops = plan(&config, &s);
        assert_eq!(
            (ops.activations, ops.total()),
            (none.activations, none.total())
        );
        s.checkpointing = Checkpointing::Layers;
        let layers = plan(&config, &s);
        // Per sample, in elements: the fusion's input 4608, the RoPE tables 1344 and the final
        // norm's input 2688 as without checkpointing; per VLM layer its input and its own k
        // and v, 2 × 42 × (64 + 2 × 16) = 8064; and the layer being recomputed, 42 × (552 +
        // 64) + 2 × 16 × 42 = 27216. The bytes (pixels, mask) are unchanged.
        let per_sample = (4608.0 + 1344.0 + 2688.0 + 8064.0 + 27_216.0) * 4.0 + 150_528.0 + 1764.0;
        assert_eq!(layers.activations, 2.0 * per_sample);
        assert_eq!(layers.workspace, none.workspace);
    }

    #[test]
    fn without_decomposition_the_lm_term_keeps_no_caption_logits() {
        let config = StPiConfig {
            decomposition: false,
            ..StPiConfig::tiny()
        };
        let with_lm = LossWeights {
            lm: 1.0,
            ..SPATIAL_ONLY
        };
        let lm = plan(&config, &step(&[Group::Llm], with_lm, 2));
        let none = plan(&config, &step(&[Group::Llm], SPATIAL_ONLY, 2));
        assert_eq!(
            (lm.activations, lm.workspace),
            (none.activations, none.workspace)
        );
        // With decomposition the same term keeps the tied head's input and exp(logits).
        let decomposed = StPiConfig::tiny();
        let lm = plan(&decomposed, &step(&[Group::Llm], with_lm, 2));
        let none = plan(&decomposed, &step(&[Group::Llm], SPATIAL_ONLY, 2));
        assert!(lm.activations > none.activations);
    }

    #[test]
    fn lora_keeps_every_merged_weight_whose_input_needs_a_gradient() {
        let config = StPiConfig::tiny();
        let lm = LossWeights {
            lm: 1.0,
            ..SPATIAL_ONLY
        };
        let mut s = step(&[Group::LlmLora], lm, 1);
        s.lora = Some(LoraConfig {
            rank: 2,
            alpha: 2.0,
        });
        let p = plan(&config, &s);
        // Rank 2 on seven projections of two layers: 2 × 2 × (128 + 80 + 80 + 128 + 3 × 192).
        assert_eq!(p.trainable_params, 3968);
        // Nothing before the VLM trains, so its first layer's q/k/v (64 × 96) keep no merged
        // weight; o (64 × 64), gate, up and down (3 × 64 × 128) of both layers do.
        assert_eq!(p.lora_merged, (2.0 * 28_672.0 + 6144.0) * 4.0);
    }

    #[test]
    fn bf16_halves_frozen_weights_and_activations_but_not_what_trains() {
        let config = StPiConfig::tiny();
        let f32 = plan(&config, &step(&[Group::Fusion], SPATIAL_ONLY, 2));
        let mut s = step(&[Group::Fusion], SPATIAL_ONLY, 2);
        s.precision = Precision {
            frozen: Dtype::Bf16,
            compute: Dtype::Bf16,
        };
        let bf16 = plan(&config, &s);
        assert_eq!(bf16.weights, 9280.0 * 4.0 + 235_639.0 * 2.0);
        assert_eq!(
            (bf16.gradients, bf16.optimizer),
            (f32.gradients, f32.optimizer)
        );
        // The pixels (f32) and the mask (bytes) are stored as they are.
        let stored = 2.0 * (150_528.0 + 1764.0);
        assert_eq!(bf16.activations - stored, (f32.activations - stored) / 2.0);
        assert_eq!(bf16.workspace, f32.workspace / 2.0);
    }

    #[test]
    fn replicas_and_accumulation_add_gradient_sets_on_the_first_device() {
        let config = StPiConfig::tiny();
        let mut s = step(&[Group::Fusion], SPATIAL_ONLY, 2);
        (s.replicas, s.accumulation) = (8, 2);
        let p = plan(&config, &s);
        assert_eq!(p.gradient_sets, 9);
        assert_eq!(p.gradients, 9.0 * 9280.0 * 4.0);
        // Each device holds its own micro-batch only.
        let one = plan(&config, &step(&[Group::Fusion], SPATIAL_ONLY, 2));
        assert_eq!(p.activations, one.activations);
        // All-reduced in place, each device holds its own set and the accumulator's.
        s.all_reduce = true;
        assert_eq!(plan(&config, &s).gradient_sets, 2);
    }

    #[test]
    fn the_suggested_split_is_the_largest_micro_batch_that_fits() {
        let config = StPiConfig::tiny();
        let all: Vec<Group> = stpi_model::groups::ALL_GROUPS
            .into_iter()
            .filter(|g| *g != Group::LlmLora)
            .collect();
        let mut s = step(&all, LossWeights::default(), 4);
        (s.replicas, s.accumulation) = (2, 2);
        let capacity = plan(&config, &s).total();
        let whole = PlanStep {
            micro_batch: 8,
            accumulation: 1,
            ..s.clone()
        };
        assert!(plan(&config, &whole).total() > capacity);
        // 16 samples on 2 devices: 8 each, as 4 × 2.
        let steps = [s.clone()];
        let expected = Split {
            micro_batch: 4,
            accumulation: 2,
        };
        assert_eq!(split(&config, &steps, 16, capacity), Some(expected));
        assert_eq!(split(&config, &steps, 15, capacity), None);
        assert_eq!(split(&config, &steps, 16, 1e3), None);
        // At accumulation 2 the plan is affine in the micro-batch: 4 fits (to the byte).
        assert_eq!(
            largest_micro_batch(&config, &steps, capacity + 1.0),
            Some(4)
        );
        assert_eq!(largest_micro_batch(&config, &steps, 1e3), None);
    }
}
