//! Data parallelism over several devices: one model replica per device, each micro-batch of a
//! step on its own replica in its own thread (the first on the calling one), gradients gathered
//! onto the first device and summed there in a fixed order, one optimizer step, replicas
//! refreshed from the result.
//!
//! Micro-batch `m` of replica `r` is the step's micro-batch `m·R + r`, with that index's random
//! draws and a loss scaled by 1/(R·accumulation), so R replicas with accumulation A compute
//! exactly what one device computes with accumulation R·A (tested bit for bit on CPU replicas).
//! Burn 0.22's collectives (`burn::tensor::distributed::all_reduce`) exist only on its CubeCL
//! backends, so the gather is a device-to-device copy rather than an all-reduce.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::Device;
use stpi_losses::{LossError, LossLog, LossWeights};
use stpi_model::stpi::StPi;

use crate::batch::ModelBatch;
use crate::objective::{Draw, objective};

/// What one micro-batch produced; `grads` is `None` when the loss was not finite (nothing is
/// backpropagated then).
pub struct MicroResult {
    pub log: LossLog,
    pub grads: Option<GradientsParams>,
}

pub struct Replicas {
    /// Autodiff devices, the first holding the model the optimizer updates.
    devices: Vec<Device>,
    /// The first device without autodiff: where gradients (plain tensors) are gathered.
    gather: Device,
    /// Copies of the model on `devices[1..]`.
    others: Vec<StPi>,
}

impl Replicas {
    /// `devices` without autodiff, the first being the main one.
    pub fn new(devices: &[Device]) -> Self {
        Replicas {
            gather: devices[0].clone(),
            devices: devices.iter().map(|d| d.clone().autodiff()).collect(),
            others: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.devices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.devices.is_empty()
    }

    /// The autodiff device of replica `r` (where its batches are built).
    pub fn device(&self, r: usize) -> &Device {
        &self.devices[r]
    }

    /// Copies the model's current weights and trainability to every other replica.
    pub fn refresh(&mut self, model: &StPi) {
        self.others = self.devices[1..]
            .iter()
            .map(|d| model.clone().fork(d))
            .collect();
    }

    /// Runs `batches[r]` on replica r (all in parallel when there are several), each loss
    /// multiplied by `scale` before its backward pass.
    pub fn run(
        &self,
        model: &StPi,
        batches: &[ModelBatch],
        weights: &LossWeights,
        draws: &[Draw],
        scale: f64,
    ) -> Result<Vec<MicroResult>, LossError> {
        let one = |replica: &StPi, batch: &ModelBatch, draw: Draw| {
            let breakdown = objective(replica, batch, weights, draw)?;
            let log = breakdown.to_log();
            if !log.total.is_finite() {
                return Ok(MicroResult { log, grads: None });
            }
            let loss = if scale == 1.0 {
                breakdown.total
            } else {
                breakdown.total.mul_scalar(scale)
            };
            let grads = GradientsParams::from_grads(loss.backward(), replica);
            let grads = if replica.devices().first() == Some(&self.gather) {
                grads
            } else {
                grads.to_device(&self.gather, replica)
            };
            Ok(MicroResult {
                log,
                grads: Some(grads),
            })
        };
        if batches.len() == 1 {
            return Ok(vec![one(model, &batches[0], draws[0])?]);
        }
        // Replica 0 runs on this thread, which may be one of the kernels' pool threads
        // (`on_compute_pool`): waiting in `join` would leave that thread idle.
        std::thread::scope(|scope| {
            let others: Vec<_> = self
                .others
                .iter()
                .zip(&batches[1..])
                .zip(&draws[1..])
                .map(|((replica, batch), draw)| scope.spawn(move || one(replica, batch, *draw)))
                .collect();
            let first = one(model, &batches[0], draws[0]);
            std::iter::once(first)
                .chain(
                    others
                        .into_iter()
                        .map(|h| h.join().expect("a replica thread panicked")),
                )
                .collect()
        })
    }
}
