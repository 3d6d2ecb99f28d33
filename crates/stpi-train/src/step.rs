//! One optimizer step, the whole of it: on every replica and micro-batch the objective (SPEC
//! §4) and its backward pass, the gradients summed, their global norm, the clip, AdamW. The
//! trainer's loop and `stpi-bench step` both run exactly this function. Nothing is updated when
//! a loss or the gradient norm is not finite; what the loop does then is
//! [`crate::skip::SkipPolicy`]'s decision.

use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{Device, Tensor};
use stpi_losses::{LossError, LossLog, LossWeights};
use stpi_model::recompute::{self, Checkpointing, Recording};
use stpi_model::stpi::StPi;

use crate::batch::ModelBatch;
use crate::metrics::{LossSums, StepMetrics};
use crate::objective::{Draw, objective};
use crate::optimizer::{AdamW, clip_factor, global_grad_norm};
use crate::replicas::Replicas;

/// What one step computes, decided before the loop from the config, the phase and the
/// schedule.
pub struct Step<'a> {
    /// 0-based. With `seed` it fixes every random draw of the step ([`Draw`]).
    pub index: u64,
    pub seed: u64,
    pub weights: LossWeights,
    /// Micro-batches per replica.
    pub accumulation: usize,
    pub clip_norm: Option<f64>,
    /// The learning rate of each parameter, by module path.
    pub lr: &'a dyn Fn(&str) -> f64,
}

/// What a step did.
pub struct StepReport {
    /// Every micro-batch's losses, summed.
    pub losses: LossSums,
    /// Before clipping; NaN when a loss was already non-finite.
    pub grad_norm: f64,
    pub samples: usize,
    pub update: Update,
}

#[derive(Debug)]
pub enum Update {
    Applied,
    /// Not applied: this value was not finite.
    Skipped(NonFinite),
    /// Applied, and it left this parameter (or its second moment) non-finite: such a model and
    /// optimizer state must not be saved.
    Diverged(String),
}

#[derive(Debug)]
pub enum NonFinite {
    /// The losses of the last micro-batch whose total was not finite.
    Loss(LossLog),
    GradNorm(f64),
}

impl std::fmt::Display for NonFinite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NonFinite::Loss(log) => write!(f, "loss {log:?}"),
            NonFinite::GradNorm(norm) => write!(f, "gradient norm {norm}"),
        }
    }
}

/// The parts of a step, as `stpi-bench` times them.
#[derive(Clone, Copy, Debug)]
pub enum Part {
    /// VLM forward, readouts, both generators, losses read back.
    Objective,
    /// Backward pass, gradients gathered onto the first device or all-reduced.
    Backward,
    /// Gradients summed, global norm, clip factor, AdamW, replicas refreshed.
    Update,
}

/// Told as each part of a step ends, on the thread that ran it (each replica's own for
/// [`Part::Objective`] and [`Part::Backward`]).
pub trait Watch: Sync {
    fn ended(&self, part: Part);
}

/// The trainer's [`Watch`]: its steps are not timed by part.
pub struct Unwatched;

impl Watch for Unwatched {
    fn ended(&self, _: Part) {}
}

#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error(transparent)]
    Batch(#[from] stpi_data::DataError),
    /// 1-based `step`: a batch the losses refuse (shapes that do not match).
    #[error("step {step}: {source}")]
    Loss { step: u64, source: LossError },
}

/// One optimizer step of `model`: `step.accumulation` micro-batches per replica, each drawn
/// from `next_batch` onto that replica's device.
pub fn train_step(
    model: StPi,
    step: &Step,
    replicas: &mut Replicas,
    optim: &mut AdamW,
    next_batch: &mut dyn FnMut(&Device) -> Result<ModelBatch, stpi_data::DataError>,
    watch: &dyn Watch,
) -> Result<(StPi, StepReport), StepError> {
    let width = replicas.len();
    // Micro-batch m of replica r is the step's micro-batch m·R + r, with that index's draws and
    // its loss scaled by 1/(R·A): R replicas with accumulation A compute exactly what one device
    // computes with R·A (tested bit for bit on CPU replicas).
    let (scale, weights) = (1.0 / (step.accumulation * width) as f64, step.weights);
    // One micro-batch on one replica. A non-finite loss is not backpropagated (its step updates
    // nothing) unless the replicas' backward passes all-reduce: there every replica joins each
    // one, and the step drops the sum. The losses fail alike on every replica (config and
    // shapes), so no replica is left alone in a collective.
    let layers = replicas.checkpointing() == Checkpointing::Layers;
    let micro_step = |replica: &StPi, (batch, draw): (ModelBatch, Draw)| {
        let run = || objective(replica, &batch, &weights, draw);
        let (breakdown, recording) = if layers {
            let (breakdown, recording) = recompute::record(run);
            (breakdown?, Some(recording))
        } else {
            (run()?, None)
        };
        let log = breakdown.to_log();
        watch.ended(Part::Objective);
        if !log.total.is_finite() && !replicas.backward_is_collective() {
            return Ok((log, None));
        }
        let grads = replicas.share(
            backward(breakdown.total, scale, replica, recording),
            replica,
        );
        watch.ended(Part::Backward);
        Ok::<_, LossError>((log, grads))
    };
    let mut accumulator = GradientsAccumulator::new();
    let (mut losses, mut samples, mut nonfinite) = (LossSums::default(), 0, None);
    for micro in 0..step.accumulation {
        let mut work = Vec::with_capacity(width);
        for r in 0..width {
            let batch = next_batch(replicas.device(r))?;
            samples += batch.samples;
            work.push((batch, step.draw(micro * width + r)));
        }
        let results = replicas.run(&model, work, micro_step);
        for result in results {
            let (log, grads) = result.map_err(|source| StepError::Loss {
                step: step.index + 1,
                source,
            })?;
            losses.add(&log);
            if !log.total.is_finite() {
                nonfinite = Some(NonFinite::Loss(log));
            } else if let Some(grads) = grads {
                accumulator.accumulate(&model, grads);
            }
        }
    }

    let mut grads = accumulator.grads();
    let grad_norm = match nonfinite {
        None => global_grad_norm(&model, &grads),
        Some(_) => f64::NAN,
    };
    if nonfinite.is_none() && !grad_norm.is_finite() {
        nonfinite = Some(NonFinite::GradNorm(grad_norm));
    }
    let report = |update| StepReport {
        losses,
        grad_norm,
        samples,
        update,
    };
    if let Some(what) = nonfinite {
        return Ok((model, report(Update::Skipped(what))));
    }
    let clip = clip_factor(grad_norm, step.clip_norm);
    let (model, diverged) = optim.step(model, &mut grads, clip, step.lr);
    replicas.refresh(&model);
    watch.ended(Part::Update);
    Ok((
        model,
        report(diverged.map_or(Update::Applied, Update::Diverged)),
    ))
}

/// The gradients of `loss · scale` with respect to `replica`'s parameters, through the
/// layers its forward `recording` left for recomputation when there is one.
fn backward(
    loss: Tensor<1>,
    scale: f64,
    replica: &StPi,
    recording: Option<Recording>,
) -> GradientsParams {
    let loss = if scale == 1.0 {
        loss
    } else {
        loss.mul_scalar(scale)
    };
    match recording {
        Some(recording) => recording.backward(loss, replica),
        None => GradientsParams::from_grads(loss.backward(), replica),
    }
}

impl Step<'_> {
    fn draw(&self, micro: usize) -> Draw {
        Draw {
            seed: self.seed,
            step: self.index,
            micro: micro as u64,
        }
    }
}

impl StepReport {
    /// The step's line of `metrics.jsonl`; `step` is 1-based, `seconds` the step's wall time.
    pub fn metrics(&self, step: u64, phase: &str, lr: f64, seconds: f64) -> StepMetrics {
        self.losses.metrics(
            step,
            phase,
            lr,
            self.grad_norm,
            self.samples as f64 / seconds.max(1e-9),
            matches!(self.update, Update::Skipped(_)),
        )
    }
}
