//! Measuring a trained ST-π over a dataset (`stpi-eval`): every sample of the sources visited
//! once, in a fixed order (the sources interleaved, each in its own sample order), and per
//! metric one sum and one count over all batches, so a metric is a mean over valid elements
//! of the whole set, not a mean of batch means.
//!
//! - captions: token accuracy and exact match, teacher-forced (the argmax at each slot given
//!   the true previous tokens, as training sees them) and greedy (decoded as at inference);
//! - boxes: L1 over the valid dims (a point target has no size), centre L1, and the 3D IoU of
//!   the axis-aligned boxes where the target has a size (a negative predicted size counts as
//!   0);
//! - durations: L1 in seconds;
//! - actions (episode sources only): the flow-matching loss L_AE with flow times and noise drawn
//!   as training draws them, and the MSE per action dim between chunks sampled with T Euler
//!   steps and the recorded chunks, over the valid steps, both normalised (model units) and
//!   denormalised (m, rad, gripper, s);
//! - trajectory quality of the sampled chunks (denormalised, all H steps, in the per-step units
//!   of the recording): mean jerk ‖Δ³p‖ = ‖Δx_{h+2} − 2Δx_{h+1} + Δx_h‖ and the spread (std)
//!   of the per-step displacement ‖Δx_h‖ within a chunk, with the same figures of the recorded
//!   chunks (their valid steps) as the reference.

use std::sync::Arc;

use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use serde::Serialize;
use stpi_data::actions::ACTION_REAL_DIM;
use stpi_data::loader::{Batch, Cursor, LoadedSample, load_sample};
use stpi_data::source::SampleSource;
use stpi_losses::{flow_pair, sample_flow_times};
use stpi_model::flow::{sample_actions, seeded_noise};

use crate::policy::{Policy, decode_greedy, to_vec};
use crate::train::TrainError;

/// Names of the real action dims, in order (SPEC §3.9).
pub const ACTION_DIMS: [&str; ACTION_REAL_DIM] =
    ["dx", "dy", "dz", "drx", "dry", "drz", "gripper", "dt"];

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
pub struct CaptionMetrics {
    /// Prompts with a caption target.
    pub prompts: u64,
    /// Valid caption tokens (EOS included).
    pub tokens: u64,
    pub token_accuracy_teacher_forced: Option<f64>,
    pub exact_match_teacher_forced: Option<f64>,
    /// `None` under `--no-greedy`.
    pub token_accuracy_greedy: Option<f64>,
    pub exact_match_greedy: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct SpatialMetrics {
    /// Valid box values (centre and, where known, size).
    pub values: u64,
    /// Mean |pred − target| over the valid values, metres.
    pub l1_m: Option<f64>,
    /// The same over the centre values only.
    pub center_l1_m: Option<f64>,
    /// Targets with a size, the ones IoU is measured on.
    pub boxes: u64,
    pub iou_3d: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TemporalMetrics {
    pub prompts: u64,
    pub duration_l1_s: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ActionMetrics {
    /// Valid (step, dim) pairs of the recorded chunks.
    pub values: u64,
    /// L_AE as training computes it, normalised units.
    pub flow_loss: Option<f64>,
    /// The names of the per-dim vectors' entries.
    pub dims: Vec<String>,
    /// Sampled against recorded chunks, normalised units: mean and per dim.
    pub mse_normalized: Option<f64>,
    pub mse_normalized_per_dim: Vec<Option<f64>>,
    /// The same denormalised (m², rad², gripper², s²).
    pub mse_per_dim: Vec<Option<f64>>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TrajectoryMetrics {
    /// Sampled chunks of samples with actions.
    pub chunks: u64,
    /// Mean ‖Δ³p‖ per step of the sampled chunks (m); needs H ≥ 3.
    pub mean_jerk_m: Option<f64>,
    /// Mean over chunks of the std of ‖Δx_h‖ (m).
    pub step_spread_m: Option<f64>,
    /// Mean ‖Δx_h‖ (m), for scale.
    pub mean_step_m: Option<f64>,
    /// The same three figures of the recorded chunks, over their valid steps.
    pub recorded_mean_jerk_m: Option<f64>,
    pub recorded_step_spread_m: Option<f64>,
    pub recorded_mean_step_m: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub checkpoint: std::path::PathBuf,
    pub trained_steps: u64,
    pub sources: Vec<std::path::PathBuf>,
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
    n: u64,
}

impl Mean {
    fn add(&mut self, v: f64) {
        self.sum += v;
        self.n += 1;
    }

    fn get(self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / self.n as f64)
    }
}

#[derive(Default)]
struct Sums {
    token_tf: Mean,
    exact_tf: Mean,
    token_greedy: Mean,
    exact_greedy: Mean,
    spatial: Mean,
    center: Mean,
    iou: Mean,
    duration: Mean,
    flow: Mean,
    mse_norm: Mean,
    mse_norm_dim: [Mean; ACTION_REAL_DIM],
    mse_dim: [Mean; ACTION_REAL_DIM],
    chunks: u64,
    jerk: Mean,
    spread: Mean,
    step: Mean,
    rec_jerk: Mean,
    rec_spread: Mean,
    rec_step: Mean,
}

/// splitmix64 over (seed, batch, purpose): unrelated streams for neighbouring batches.
fn stream(seed: u64, batch: u64, purpose: u64) -> u64 {
    let mut z = seed ^ batch.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ purpose.rotate_left(56);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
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
    let refused = TrainError::Refused;
    if options.steps == 0 || options.batch_size == 0 {
        return Err(refused(
            "--steps and --batch-size must be at least 1".into(),
        ));
    }
    let model = policy.model();
    let config = &policy.trained.model_config;
    let sample_config = policy.sample_config();
    let loader = policy.loader_config(options.batch_size);
    let tokenizer = &policy.builder.tokenizer;
    let stats = policy.builder.action_stats.as_ref();
    let (k, c) = (config.shape.prompts, config.shape.caption_tokens);
    let (h, a) = (config.shape.horizon, config.action_dim);

    let order = visit_order(sources);
    let mut batches: Vec<&[(usize, usize)]> = order.chunks(options.batch_size).collect();
    if let Some(n) = options.batches {
        batches.truncate(n);
    }
    if batches.is_empty() {
        return Err(refused("the sources hold no samples".into()));
    }
    let mut sums = Sums::default();
    let mut samples = 0;
    for (bi, pairs) in batches.iter().enumerate() {
        let loaded = pairs
            .iter()
            .map(|&(s, i)| {
                let (sample, images, view_mask) =
                    load_sample(sources[s].as_ref(), i, &sample_config, &loader)?;
                Ok(LoadedSample {
                    sample,
                    source: s,
                    images,
                    view_mask,
                })
            })
            .collect::<stpi_data::Result<Vec<_>>>()?;
        let batch = Batch {
            samples: loaded,
            cursor: Cursor::default(),
        };
        let mb = policy.builder.build(&batch, device)?;
        let b = mb.samples;
        samples += b;
        let t = &mb.targets;
        let plan = model.plan(&mb.observations, mb.text.clone());
        let readout = model.readout(&plan);

        // Captions: [b, K, C] targets and masks on the host.
        let target_ids: Vec<i64> = t.captions.clone().into_data().iter::<i64>().collect();
        let mask: Vec<bool> = mb.text.caption_valid.clone();
        let predicted: Vec<i64> = readout
            .caption_logits
            .argmax(3)
            .into_data()
            .iter::<i64>()
            .collect();
        let greedy = options.greedy.then(|| {
            decode_greedy(
                model,
                &mb.observations,
                &mb.text,
                tokenizer.eos,
                tokenizer.pad,
            )
        });
        for p in 0..b * k {
            let slot = p * c..(p + 1) * c;
            if !mask[slot.clone()].iter().any(|&m| m) {
                continue;
            }
            let mut all_tf = true;
            for i in slot.clone().filter(|&i| mask[i]) {
                let hit = predicted[i] == target_ids[i];
                sums.token_tf.add(f64::from(u8::from(hit)));
                all_tf &= hit;
            }
            sums.exact_tf.add(f64::from(u8::from(all_tf)));
            if let Some(g) = &greedy {
                for i in slot.clone().filter(|&i| mask[i]) {
                    let hit = g.valid[i] && i64::from(g.ids[i]) == target_ids[i];
                    sums.token_greedy.add(f64::from(u8::from(hit)));
                }
                let same = slot.clone().all(|i| {
                    g.valid[i] == mask[i] && (!mask[i] || i64::from(g.ids[i]) == target_ids[i])
                });
                sums.exact_greedy.add(f64::from(u8::from(same)));
            }
        }

        // Boxes and durations.
        let spatial = to_vec(readout.spatial);
        let spatial_t = to_vec(t.spatial.clone());
        let spatial_m: Vec<bool> = t.spatial_mask.clone().into_data().iter::<bool>().collect();
        for p in 0..b * k {
            let (pred, want, m) = (
                &spatial[p * 6..p * 6 + 6],
                &spatial_t[p * 6..p * 6 + 6],
                &spatial_m[p * 6..p * 6 + 6],
            );
            for d in (0..6).filter(|&d| m[d]) {
                let e = f64::from((pred[d] - want[d]).abs());
                sums.spatial.add(e);
                if d < 3 {
                    sums.center.add(e);
                }
            }
            if m.iter().all(|&v| v) {
                sums.iou.add(iou_3d(pred, want));
            }
        }
        let temporal = to_vec(readout.temporal);
        let temporal_t = to_vec(t.temporal.clone());
        let temporal_m: Vec<bool> = t.temporal_mask.clone().into_data().iter::<bool>().collect();
        for p in (0..b * k).filter(|&p| temporal_m[p]) {
            sums.duration
                .add(f64::from((temporal[p] - temporal_t[p]).abs()));
        }

        // Actions: only with statistics (the targets are normalised with them).
        let Some(stats) = stats else { continue };
        let step_mask: Vec<bool> = t.step_mask.clone().into_data().iter::<bool>().collect();
        let dim_mask: Vec<bool> = t.dim_mask.clone().into_data().iter::<bool>().collect();
        let targets = to_vec(t.actions.clone());
        let tau = sample_flow_times(
            &mut ChaCha8Rng::seed_from_u64(stream(options.seed, bi as u64, 1)),
            b,
        );
        let noise = seeded_noise([b, h, a], stream(options.seed, bi as u64, 2), device);
        let pair = flow_pair(
            t.actions.clone(),
            noise,
            Tensor::from_floats(tau.as_slice(), device),
        )
        .map_err(|e| refused(e.to_string()))?;
        let v = to_vec(model.velocity(&plan, pair.noisy_actions, &tau));
        let u = to_vec(pair.velocity);
        let sampled = to_vec(sample_actions(
            model,
            &plan,
            options.steps,
            stream(options.seed, bi as u64, 3),
        ));
        for s in 0..b {
            let valid_step = |step: usize| step_mask[s * h + step];
            if !(0..h).any(valid_step) {
                continue;
            }
            let row = |step: usize| (s * h + step) * a;
            let sampled_rows: Vec<Vec<f32>> = (0..h)
                .map(|step| {
                    let mut r = sampled[row(step)..row(step) + a].to_vec();
                    policy.denormalize(stats, &mut r);
                    r
                })
                .collect();
            let recorded_rows = &batch.samples[s].sample.actions.values;
            for step in (0..h).filter(|&step| valid_step(step)) {
                let o = row(step);
                for d in (0..a).filter(|&d| dim_mask[d]) {
                    sums.flow.add(f64::from(v[o + d] - u[o + d]).powi(2));
                    let e = f64::from(sampled[o + d] - targets[o + d]).powi(2);
                    sums.mse_norm.add(e);
                    if d < ACTION_REAL_DIM {
                        sums.mse_norm_dim[d].add(e);
                        let raw = f64::from(recorded_rows[step * a + d]);
                        sums.mse_dim[d].add((f64::from(sampled_rows[step][d]) - raw).powi(2));
                    }
                }
            }
            sums.chunks += 1;
            let dx = |rows: &[&[f32]]| -> Vec<[f64; 3]> {
                rows.iter()
                    .map(|r| [f64::from(r[0]), f64::from(r[1]), f64::from(r[2])])
                    .collect()
            };
            let sampled_dx = dx(&sampled_rows.iter().map(Vec::as_slice).collect::<Vec<_>>());
            let valid_prefix = (0..h).take_while(|&step| valid_step(step)).count();
            let recorded_dx = dx(&(0..valid_prefix)
                .map(|step| &recorded_rows[step * a..step * a + 3])
                .collect::<Vec<_>>());
            smoothness(
                &sampled_dx,
                &mut sums.jerk,
                &mut sums.spread,
                &mut sums.step,
            );
            smoothness(
                &recorded_dx,
                &mut sums.rec_jerk,
                &mut sums.rec_spread,
                &mut sums.rec_step,
            );
        }
    }

    let actions = stats.map(|_| ActionMetrics {
        values: sums.mse_norm.n,
        flow_loss: sums.flow.get(),
        dims: ACTION_DIMS.iter().map(|s| s.to_string()).collect(),
        mse_normalized: sums.mse_norm.get(),
        mse_normalized_per_dim: sums.mse_norm_dim.iter().map(|m| m.get()).collect(),
        mse_per_dim: sums.mse_dim.iter().map(|m| m.get()).collect(),
    });
    let trajectory = stats.map(|_| TrajectoryMetrics {
        chunks: sums.chunks,
        mean_jerk_m: sums.jerk.get(),
        step_spread_m: sums.spread.get(),
        mean_step_m: sums.step.get(),
        recorded_mean_jerk_m: sums.rec_jerk.get(),
        recorded_step_spread_m: sums.rec_spread.get(),
        recorded_mean_step_m: sums.rec_step.get(),
    });
    Ok(EvalReport {
        checkpoint: policy.trained.dir.clone(),
        trained_steps: policy.trained.state.step,
        sources: sources.iter().map(|s| s.root().to_path_buf()).collect(),
        batches: batches.len(),
        samples,
        sampler_steps: options.steps,
        seed: options.seed,
        normalization: format!("{:?}", policy.builder.normalization).to_lowercase(),
        captions: CaptionMetrics {
            prompts: sums.exact_tf.n,
            tokens: sums.token_tf.n,
            token_accuracy_teacher_forced: sums.token_tf.get(),
            exact_match_teacher_forced: sums.exact_tf.get(),
            token_accuracy_greedy: sums.token_greedy.get(),
            exact_match_greedy: sums.exact_greedy.get(),
        },
        spatial: SpatialMetrics {
            values: sums.spatial.n,
            l1_m: sums.spatial.get(),
            center_l1_m: sums.center.get(),
            boxes: sums.iou.n,
            iou_3d: sums.iou.get(),
        },
        temporal: TemporalMetrics {
            prompts: sums.duration.n,
            duration_l1_s: sums.duration.get(),
        },
        actions,
        trajectory,
    })
}

/// IoU of two axis-aligned boxes given as [cx, cy, cz, sx, sy, sz]; a negative size is an
/// empty box.
pub fn iou_3d(a: &[f32], b: &[f32]) -> f64 {
    let mut inter = 1.0;
    let (mut va, mut vb) = (1.0, 1.0);
    for d in 0..3 {
        let (sa, sb) = (f64::from(a[d + 3]).max(0.0), f64::from(b[d + 3]).max(0.0));
        let (ca, cb) = (f64::from(a[d]), f64::from(b[d]));
        let lo = (ca - sa / 2.0).max(cb - sb / 2.0);
        let hi = (ca + sa / 2.0).min(cb + sb / 2.0);
        inter *= (hi - lo).max(0.0);
        va *= sa;
        vb *= sb;
    }
    let union = va + vb - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Adds one chunk's mean jerk, step spread and mean step (per-step displacements `dx`) to the
/// running means; a figure needs 3, 2 and 1 steps.
fn smoothness(dx: &[[f64; 3]], jerk: &mut Mean, spread: &mut Mean, step: &mut Mean) {
    let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let steps: Vec<f64> = dx.iter().map(|&v| norm(v)).collect();
    if !steps.is_empty() {
        step.add(steps.iter().sum::<f64>() / steps.len() as f64);
    }
    if steps.len() >= 2 {
        let mean = steps.iter().sum::<f64>() / steps.len() as f64;
        let var = steps.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / steps.len() as f64;
        spread.add(var.sqrt());
    }
    if dx.len() >= 3 {
        let jerks: Vec<f64> = dx
            .windows(3)
            .map(|w| norm([0, 1, 2].map(|d| w[2][d] - 2.0 * w[1][d] + w[0][d])))
            .collect();
        jerk.add(jerks.iter().sum::<f64>() / jerks.len() as f64);
    }
}

/// The report as an aligned table for the terminal.
pub fn table(report: &EvalReport) -> String {
    let show = |v: Option<f64>| match v {
        None => "n/a".to_string(),
        // Small errors (m² of 1 cm steps) would print as 0.0000.
        Some(v) if v != 0.0 && v.abs() < 1e-3 => format!("{v:.3e}"),
        Some(v) => format!("{v:.4}"),
    };
    let mut rows: Vec<(String, String, String)> = Vec::new();
    let mut row = |name: &str, value: Option<f64>, note: String| {
        rows.push((name.to_string(), show(value), note));
    };
    let cap = &report.captions;
    let note = |n: u64, what: &str| format!("{n} {what}");
    row(
        "caption token accuracy (teacher-forced)",
        cap.token_accuracy_teacher_forced,
        note(cap.tokens, "tokens"),
    );
    row(
        "caption exact match (teacher-forced)",
        cap.exact_match_teacher_forced,
        note(cap.prompts, "captions"),
    );
    row(
        "caption token accuracy (greedy)",
        cap.token_accuracy_greedy,
        note(cap.tokens, "tokens"),
    );
    row(
        "caption exact match (greedy)",
        cap.exact_match_greedy,
        note(cap.prompts, "captions"),
    );
    let sp = &report.spatial;
    row("spatial L1 (m)", sp.l1_m, note(sp.values, "values"));
    row("box centre L1 (m)", sp.center_l1_m, String::new());
    row("box 3D IoU", sp.iou_3d, note(sp.boxes, "boxes with a size"));
    let tp = &report.temporal;
    row(
        "duration L1 (s)",
        tp.duration_l1_s,
        note(tp.prompts, "prompts"),
    );
    if let Some(ac) = &report.actions {
        row(
            "flow-matching loss",
            ac.flow_loss,
            "normalised units".into(),
        );
        row(
            "action MSE (normalised)",
            ac.mse_normalized,
            format!("{} values, T = {}", ac.values, report.sampler_steps),
        );
        for (d, name) in ac.dims.iter().enumerate() {
            row(
                &format!("  MSE {name} (normalised)"),
                ac.mse_normalized_per_dim[d],
                format!("denormalised {}", show(ac.mse_per_dim[d])),
            );
        }
    }
    if let Some(tr) = &report.trajectory {
        row(
            "mean jerk (m/step³)",
            tr.mean_jerk_m,
            format!("recorded {}", show(tr.recorded_mean_jerk_m)),
        );
        row(
            "step-size spread (m)",
            tr.step_spread_m,
            format!("recorded {}", show(tr.recorded_step_spread_m)),
        );
        row(
            "mean step (m)",
            tr.mean_step_m,
            format!(
                "recorded {}; {} chunks",
                show(tr.recorded_mean_step_m),
                tr.chunks
            ),
        );
    }
    let width = rows.iter().map(|r| r.0.chars().count()).max().unwrap_or(0);
    let value_width = rows.iter().map(|r| r.1.len()).max().unwrap_or(0);
    let mut out = format!(
        "{} ({} trained steps): {} samples in {} batches\n",
        report.checkpoint.display(),
        report.trained_steps,
        report.samples,
        report.batches
    );
    for (name, value, note) in rows {
        let pad = width - name.chars().count();
        out.push_str(&format!(
            "{name}{}  {value:>value_width$}  {note}\n",
            " ".repeat(pad)
        ));
    }
    out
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
    fn iou_of_boxes_by_hand() {
        let unit = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        assert_eq!(iou_3d(&unit, &unit), 1.0);
        // Shifted by half a side along x: overlap 0.5, union 1.5.
        let shifted = [0.5, 0.0, 0.0, 1.0, 1.0, 1.0];
        assert!((iou_3d(&unit, &shifted) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou_3d(&unit, &[3.0, 0.0, 0.0, 1.0, 1.0, 1.0]), 0.0);
        assert_eq!(iou_3d(&unit, &[0.0, 0.0, 0.0, -1.0, 1.0, 1.0]), 0.0);
    }

    #[test]
    fn smoothness_of_a_constant_and_an_accelerating_path() {
        let (mut j, mut s, mut m) = (Mean::default(), Mean::default(), Mean::default());
        smoothness(&[[0.01, 0.0, 0.0]; 4], &mut j, &mut s, &mut m);
        assert_eq!((j.get(), s.get()), (Some(0.0), Some(0.0)));
        assert!((m.get().unwrap() - 0.01).abs() < 1e-12);
        // Steps 0, 1, 4 (x = h²): the third difference of the positions is 2 each time.
        let (mut j, mut s, mut m) = (Mean::default(), Mean::default(), Mean::default());
        smoothness(
            &[[0.0; 3], [1.0, 0.0, 0.0], [4.0, 0.0, 0.0]],
            &mut j,
            &mut s,
            &mut m,
        );
        assert_eq!(j.get(), Some(2.0));
        assert!(s.get().unwrap() > 0.0);
    }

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
