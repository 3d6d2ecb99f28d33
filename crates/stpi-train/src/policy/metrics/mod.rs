//! Measuring a trained ST-π over a dataset (`stpi-eval`): every sample of the sources visited
//! once, in a fixed order (the sources interleaved, each in its own sample order), and per
//! metric one sum and one count over all batches, so a metric is a mean over valid elements
//! of the whole set, not a mean of batch means. Each family of metrics has its own module, with
//! its running sums and the figures they finish into: [`captions`], [`boxes`], [`durations`],
//! [`actions`] and the trajectory's [`smoothness`].

pub mod actions;
pub mod boxes;
pub mod captions;
pub mod durations;
pub mod smoothness;

use std::path::PathBuf;
use std::sync::Arc;
use stpi_data::seed;

use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use serde::Serialize;
use stpi_data::loader::{Batch, Cursor, LoadedSample, LoaderConfig, load_sample};
use stpi_data::normalize::DimStats;
use stpi_data::sample::SampleConfig;
use stpi_data::source::SampleSource;
use stpi_losses::{flow_pair, sample_flow_times};
use stpi_model::flow::{sample_actions, seeded_noise};
use stpi_model::stpi::{Plan, PlanReadout};

use self::actions::{ActionMetrics, ActionSums, StepRows};
use self::boxes::{BoxSums, SpatialMetrics};
use self::captions::{CaptionMetrics, CaptionSums, Greedy};
use self::durations::{DurationSums, TemporalMetrics};
use self::smoothness::{SmoothnessSums, TrajectoryMetrics};
use super::{Policy, decode_greedy, to_vec};
use crate::batch::ModelBatch;
use crate::error::TrainError;

pub struct EvalOptions {
    /// Stop after this many batches (default: every sample once).
    pub batches: Option<usize>,
    pub batch_size: usize,
    /// T, Euler steps per sampled chunk.
    pub steps: usize,
    /// Seeds the flow times, the flow-matching noise and the sampler's noise.
    pub seed: u64,
    /// Also decode captions greedily (caption_tokens VLM forwards per batch).
    pub greedy: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub checkpoint: PathBuf,
    pub trained_steps: u64,
    pub sources: Vec<PathBuf>,
    pub batches: usize,
    pub samples: usize,
    pub sampler_steps: usize,
    pub seed: u64,
    pub normalization: String,
    pub captions: CaptionMetrics,
    pub spatial: SpatialMetrics,
    pub temporal: TemporalMetrics,
    /// `None` when the checkpoint has no action statistics.
    pub actions: Option<ActionMetrics>,
    pub trajectory: Option<TrajectoryMetrics>,
}

/// A running mean.
#[derive(Clone, Copy, Debug, Default)]
struct Mean {
    sum: f64,
    count: u64,
}

impl Mean {
    fn add(&mut self, value: f64) {
        self.sum += value;
        self.count += 1;
    }

    /// A hit counts 1, a miss 0: the mean is the rate.
    fn add_hit(&mut self, hit: bool) {
        self.add(f64::from(u8::from(hit)));
    }

    fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

/// Every family's running sums.
#[derive(Default)]
struct Sums {
    captions: CaptionSums,
    boxes: BoxSums,
    durations: DurationSums,
    actions: ActionSums,
    smoothness: SmoothnessSums,
}

/// The seed of one (run seed, batch, purpose): unrelated streams for neighbouring batches.
fn stream(seed: u64, batch: u64, purpose: u64) -> u64 {
    seed::mix(seed ^ batch.wrapping_mul(seed::GOLDEN_GAMMA) ^ purpose.rotate_left(56))
}

/// Every (source, sample) pair once: the sources interleaved so that a few batches already
/// see all of them.
fn visit_order(sources: &[Arc<dyn SampleSource>]) -> Vec<(usize, usize)> {
    let longest = sources.iter().map(|s| s.len()).max().unwrap_or(0);
    (0..longest)
        .flat_map(|i| {
            sources
                .iter()
                .enumerate()
                .filter(move |(_, s)| i < s.len())
                .map(move |(s, _)| (s, i))
        })
        .collect()
}

pub fn evaluate(
    policy: &Policy,
    sources: &[Arc<dyn SampleSource>],
    options: &EvalOptions,
    device: &Device,
) -> Result<EvalReport, TrainError> {
    if options.steps == 0 {
        return Err(TrainError::Zero { option: "steps" });
    }
    if options.batch_size == 0 {
        return Err(TrainError::Zero {
            option: "batch_size",
        });
    }
    let order = visit_order(sources);
    let mut batches: Vec<&[(usize, usize)]> = order.chunks(options.batch_size).collect();
    if let Some(n) = options.batches {
        batches.truncate(n);
    }
    if batches.is_empty() {
        return Err(TrainError::NoSamples);
    }
    let stats = policy.builder.action_stats.as_ref();
    let sample_config = policy.sample_config();
    let loader = policy.loader_config(options.batch_size);
    let mut sums = Sums::default();
    let mut samples = 0;
    for (index, pairs) in batches.iter().enumerate() {
        let batch = load_batch(sources, pairs, &sample_config, &loader)?;
        samples += batch.samples.len();
        let mb = policy.builder.build(&batch, device)?;
        let model = policy.model();
        let plan = model.plan(&mb.observations, mb.text.clone());
        let readout = model.readout(&plan);
        measure_captions(policy, &mb, &readout, options.greedy, &mut sums.captions);
        measure_heads(&mb, &readout, &mut sums);
        // Actions: only with statistics (the targets are normalised with them).
        if let Some(stats) = stats {
            let inputs = ChunkInputs {
                loaded: &batch,
                model_batch: &mb,
                plan: &plan,
            };
            let draws = Draws::of_batch(options, index);
            measure_actions(policy, stats, &inputs, &draws, &mut sums, device)?;
        }
    }
    Ok(EvalReport {
        checkpoint: policy.trained.dir.clone(),
        trained_steps: policy.trained.state.step,
        sources: sources.iter().map(|s| s.root().to_path_buf()).collect(),
        batches: batches.len(),
        samples,
        sampler_steps: options.steps,
        seed: options.seed,
        normalization: format!("{:?}", policy.builder.normalization).to_lowercase(),
        captions: sums.captions.finish(),
        spatial: sums.boxes.finish(),
        temporal: sums.durations.finish(),
        actions: stats.map(|_| sums.actions.finish()),
        trajectory: stats.map(|_| sums.smoothness.finish()),
    })
}

/// The samples `pairs` names, loaded as the training loader loads them.
fn load_batch(
    sources: &[Arc<dyn SampleSource>],
    pairs: &[(usize, usize)],
    sample_config: &SampleConfig,
    loader: &LoaderConfig,
) -> Result<Batch, TrainError> {
    let samples = pairs
        .iter()
        .map(|&(source, i)| {
            let (sample, images, view_mask) =
                load_sample(sources[source].as_ref(), i, sample_config, loader)?;
            Ok(LoadedSample {
                sample,
                source,
                images,
                view_mask,
            })
        })
        .collect::<stpi_data::Result<Vec<_>>>()?;
    Ok(Batch {
        samples,
        cursor: Cursor::default(),
    })
}

/// Teacher-forced and, with `greedy`, greedily decoded captions against their targets.
fn measure_captions(
    policy: &Policy,
    mb: &ModelBatch,
    readout: &PlanReadout,
    greedy: bool,
    sums: &mut CaptionSums,
) {
    let shape = &policy.trained.model_config.shape;
    let (k, c) = (shape.prompts, shape.caption_tokens);
    if !policy.trained.model_config.decomposition {
        return; // no captions: the report's caption metrics stay absent
    }
    // [b, K, C] targets, masks and argmaxes on the host.
    let target: Vec<i64> = mb
        .targets
        .captions
        .clone()
        .into_data()
        .iter::<i64>()
        .collect();
    let valid = &mb.text.caption_valid;
    let teacher_forced: Vec<i64> = readout
        .caption_logits
        .clone()
        .argmax(3)
        .into_data()
        .iter::<i64>()
        .collect();
    let tokenizer = &policy.builder.tokenizer;
    let decoded = greedy.then(|| {
        decode_greedy(
            policy.model(),
            &mb.observations,
            &mb.text,
            tokenizer.eos,
            tokenizer.pad,
        )
    });
    for p in 0..mb.samples * k {
        let slot = p * c..(p + 1) * c;
        let greedy = decoded.as_ref().map(|g| Greedy {
            ids: &g.ids[slot.clone()],
            decoded: &g.valid[slot.clone()],
        });
        sums.add(
            &target[slot.clone()],
            &valid[slot.clone()],
            &teacher_forced[slot],
            greedy,
        );
    }
}

/// The box and duration heads against their targets.
fn measure_heads(mb: &ModelBatch, readout: &PlanReadout, sums: &mut Sums) {
    let t = &mb.targets;
    let spatial = to_vec(readout.reported_boxes());
    let spatial_target = to_vec(t.spatial.clone());
    let spatial_valid: Vec<bool> = t.spatial_mask.clone().into_data().iter::<bool>().collect();
    let prompts = spatial.len() / 6;
    for p in 0..prompts {
        let values = p * 6..p * 6 + 6;
        sums.boxes.add(
            &spatial[values.clone()],
            &spatial_target[values.clone()],
            &spatial_valid[values],
        );
    }
    let temporal = to_vec(readout.temporal.clone());
    let temporal_target = to_vec(t.temporal.clone());
    let temporal_valid: Vec<bool> = t.temporal_mask.clone().into_data().iter::<bool>().collect();
    for p in (0..prompts).filter(|&p| temporal_valid[p]) {
        sums.durations.add(temporal[p], temporal_target[p]);
    }
}

/// The random draws of one batch: flow times, flow-matching noise, the sampler's seed.
struct Draws {
    seed: u64,
    batch: u64,
    steps: usize,
}

impl Draws {
    fn of_batch(options: &EvalOptions, batch: usize) -> Self {
        Draws {
            seed: options.seed,
            batch: batch as u64,
            steps: options.steps,
        }
    }

    fn stream(&self, purpose: u64) -> u64 {
        stream(self.seed, self.batch, purpose)
    }
}

/// One batch as the action metrics read it: the recorded chunks in action units, the targets
/// in model units, and the plan the expert acts on.
struct ChunkInputs<'a> {
    loaded: &'a Batch,
    model_batch: &'a ModelBatch,
    plan: &'a Plan,
}

/// The flow-matching loss at drawn flow times, and chunks sampled with T Euler steps, against
/// the recorded chunks; then the smoothness of both.
fn measure_actions(
    policy: &Policy,
    stats: &DimStats,
    inputs: &ChunkInputs<'_>,
    draws: &Draws,
    sums: &mut Sums,
    device: &Device,
) -> Result<(), TrainError> {
    let (batch, mb, plan) = (inputs.loaded, inputs.model_batch, inputs.plan);
    let model = policy.model();
    let shape = &policy.trained.model_config;
    let (b, h, a) = (mb.samples, shape.shape.horizon, shape.action_dim);
    let t = &mb.targets;
    let step_valid = t.step_valid();
    let dim_valid: Vec<bool> = t.dim_mask.clone().into_data().iter::<bool>().collect();
    let targets = to_vec(t.actions.clone());
    let tau = sample_flow_times(&mut ChaCha8Rng::seed_from_u64(draws.stream(1)), b);
    let noise = seeded_noise([b, h, a], draws.stream(2), device);
    let pair = flow_pair(
        t.actions.clone(),
        noise,
        Tensor::from_floats(tau.as_slice(), device),
    )?;
    let velocity = to_vec(model.padded_velocity(plan, pair.noisy_actions, &tau, &step_valid));
    let target_velocity = to_vec(pair.velocity);
    let sampled = to_vec(sample_actions(model, plan, draws.steps, draws.stream(3)));
    for s in 0..b {
        let valid_step = |step: usize| step_valid[s * h + step];
        if !(0..h).any(valid_step) {
            continue;
        }
        let row = |step: usize| (s * h + step) * a..(s * h + step + 1) * a;
        let denormalized: Vec<Vec<f32>> = (0..h)
            .map(|step| {
                let mut r = sampled[row(step)].to_vec();
                policy.denormalize(stats, &mut r);
                r
            })
            .collect();
        let recorded = &batch.samples[s].sample.actions.values;
        for step in (0..h).filter(|&step| valid_step(step)) {
            let rows = StepRows {
                velocity: &velocity[row(step)],
                target_velocity: &target_velocity[row(step)],
                sampled: &sampled[row(step)],
                recorded: &targets[row(step)],
                sampled_denormalized: &denormalized[step],
                recorded_raw: &recorded[step * a..(step + 1) * a],
            };
            sums.actions.add_step(&rows, &dim_valid);
        }
        let dx = |rows: &mut dyn Iterator<Item = &[f32]>| -> Vec<[f64; 3]> {
            rows.map(|r| [0, 1, 2].map(|d| f64::from(r[d]))).collect()
        };
        let valid_prefix = (0..h).take_while(|&step| valid_step(step)).count();
        sums.smoothness.add_chunk(
            &dx(&mut denormalized.iter().map(Vec::as_slice)),
            &dx(&mut (0..valid_prefix).map(|step| &recorded[step * a..step * a + 3])),
        );
    }
    Ok(())
}

/// The report as an aligned table for the terminal.
pub fn table(report: &EvalReport) -> String {
    let mut rows = Rows::default();
    head_rows(report, &mut rows);
    if let Some(actions) = &report.actions {
        action_rows(actions, report.sampler_steps, &mut rows);
    }
    if let Some(trajectory) = &report.trajectory {
        trajectory_rows(trajectory, &mut rows);
    }
    let width = rows
        .0
        .iter()
        .map(|r| r.0.chars().count())
        .max()
        .unwrap_or(0);
    let value_width = rows.0.iter().map(|r| r.1.len()).max().unwrap_or(0);
    let mut out = format!(
        "{} ({} trained steps): {} samples in {} batches\n",
        report.checkpoint.display(),
        report.trained_steps,
        report.samples,
        report.batches
    );
    for (name, value, note) in rows.0 {
        let pad = width - name.chars().count();
        out.push_str(&format!(
            "{name}{}  {value:>value_width$}  {note}\n",
            " ".repeat(pad)
        ));
    }
    out
}

/// A table value: `n/a` when absent; small errors (m² of 1 cm steps) would print as 0.0000.
fn show(v: Option<f64>) -> String {
    match v {
        None => "n/a".to_string(),
        Some(v) if v != 0.0 && v.abs() < 1e-3 => format!("{v:.3e}"),
        Some(v) => format!("{v:.4}"),
    }
}

/// The table's rows: name, value, note.
#[derive(Default)]
struct Rows(Vec<(String, String, String)>);

impl Rows {
    fn add(&mut self, name: &str, value: Option<f64>, note: String) {
        self.0.push((name.to_string(), show(value), note));
    }
}

/// Captions, boxes and durations: the rows every checkpoint has.
fn head_rows(report: &EvalReport, rows: &mut Rows) {
    let cap = &report.captions;
    let note = |n: u64, what: &str| format!("{n} {what}");
    rows.add(
        "caption token accuracy (teacher-forced)",
        cap.token_accuracy_teacher_forced,
        note(cap.tokens, "tokens"),
    );
    rows.add(
        "caption exact match (teacher-forced)",
        cap.exact_match_teacher_forced,
        note(cap.prompts, "captions"),
    );
    rows.add(
        "caption token accuracy (greedy)",
        cap.token_accuracy_greedy,
        note(cap.tokens, "tokens"),
    );
    rows.add(
        "caption exact match (greedy)",
        cap.exact_match_greedy,
        note(cap.prompts, "captions"),
    );
    let sp = &report.spatial;
    rows.add("spatial L1 (m)", sp.l1_m, note(sp.values, "values"));
    rows.add("box centre L1 (m)", sp.center_l1_m, String::new());
    rows.add("box 3D IoU", sp.iou_3d, note(sp.boxes, "boxes with a size"));
    let tp = &report.temporal;
    rows.add(
        "duration L1 (s)",
        tp.duration_l1_s,
        note(tp.prompts, "prompts"),
    );
}

fn action_rows(ac: &ActionMetrics, sampler_steps: usize, rows: &mut Rows) {
    rows.add(
        "flow-matching loss",
        ac.flow_loss,
        "normalised units".into(),
    );
    rows.add(
        "action MSE (normalised)",
        ac.mse_normalized,
        format!("{} values, T = {sampler_steps}", ac.values),
    );
    for (d, name) in ac.dims.iter().enumerate() {
        rows.add(
            &format!("  MSE {name} (normalised)"),
            ac.mse_normalized_per_dim[d],
            format!("denormalised {}", show(ac.mse_per_dim[d])),
        );
    }
}

fn trajectory_rows(tr: &TrajectoryMetrics, rows: &mut Rows) {
    rows.add(
        "mean jerk (m/step³)",
        tr.mean_jerk_m,
        format!("recorded {}", show(tr.recorded_mean_jerk_m)),
    );
    rows.add(
        "step-size spread (m)",
        tr.step_spread_m,
        format!("recorded {}", show(tr.recorded_step_spread_m)),
    );
    rows.add(
        "mean step (m)",
        tr.mean_step_m,
        format!(
            "recorded {}; {} chunks",
            show(tr.recorded_mean_step_m),
            tr.chunks
        ),
    );
}

/// The header of [`markdown_row`]'s table: the paper's ablation tables report success rate
/// and completion time, which need a simulator; these are the offline figures instead.
pub const MARKDOWN_HEADER: &str = "| setting | caption token acc. (TF) ↑ | caption exact (greedy) ↑ \
| box IoU ↑ | box L1 (m) ↓ | duration L1 (s) ↓ | flow loss ↓ | action MSE (norm.) ↓ | jerk (m) ↓ \
| step spread (m) ↓ |\n|---|---|---|---|---|---|---|---|---|---|\n";

/// One row of the ablation table for `report`, labelled `label`.
pub fn markdown_row(report: &EvalReport, label: &str) -> String {
    let show = |v: Option<f64>| match v {
        None => "–".to_string(),
        Some(v) if v != 0.0 && v.abs() < 1e-3 => format!("{v:.2e}"),
        Some(v) => format!("{v:.4}"),
    };
    let actions = report.actions.as_ref();
    let trajectory = report.trajectory.as_ref();
    let cells = [
        report.captions.token_accuracy_teacher_forced,
        report.captions.exact_match_greedy,
        report.spatial.iou_3d,
        report.spatial.l1_m,
        report.temporal.duration_l1_s,
        actions.and_then(|a| a.flow_loss),
        actions.and_then(|a| a.mse_normalized),
        trajectory.and_then(|t| t.mean_jerk_m),
        trajectory.and_then(|t| t.step_spread_m),
    ];
    let cells: Vec<String> = cells.into_iter().map(show).collect();
    format!("| {label} | {} |\n", cells.join(" | "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_are_interleaved_and_each_sample_visited_once() {
        struct Fake(usize);
        impl SampleSource for Fake {
            fn root(&self) -> &std::path::Path {
                std::path::Path::new("fake")
            }
            fn len(&self) -> usize {
                self.0
            }
            fn sample(
                &self,
                _: usize,
                _: &stpi_data::sample::SampleConfig,
            ) -> stpi_data::Result<(stpi_data::sample::Sample, Arc<stpi_data::episode::Episode>)>
            {
                unreachable!()
            }
        }
        let sources: Vec<Arc<dyn SampleSource>> = vec![Arc::new(Fake(1)), Arc::new(Fake(3))];
        assert_eq!(visit_order(&sources), [(0, 0), (1, 0), (1, 1), (1, 2)]);
    }
}
