//! Data parallelism over several devices: one model replica per device, the work of each on its
//! own thread (the first on the calling one), gradients gathered onto the first device, the
//! replicas refreshed from the model the optimizer updated. What each replica computes, and how
//! the gradients are summed, is [`crate::step::train_step`]'s.
//!
//! The replicas' devices also carry the step's activation-memory mode: Burn's gradient
//! checkpointing is a property of the autodiff device, and layer checkpointing one of how a
//! replica runs its micro-step ([`crate::step::train_step`]).
//!
//! Burn 0.22's collectives (`burn::tensor::distributed::all_reduce`) exist only on its CubeCL
//! backends, so the gather is a device-to-device copy rather than an all-reduce.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::Device;
use stpi_model::recompute::Checkpointing;
use stpi_model::stpi::StPi;

pub struct Replicas {
    /// Autodiff devices, the first holding the model the optimizer updates.
    devices: Vec<Device>,
    /// The first device without autodiff: where gradients (plain tensors) are gathered.
    gather: Device,
    /// Copies of the model on `devices[1..]`.
    others: Vec<StPi>,
    checkpointing: Checkpointing,
}

impl Replicas {
    /// `devices` without autodiff, the first being the main one.
    pub fn new(devices: &[Device], checkpointing: Checkpointing) -> Self {
        let autodiff = |d: &Device| match checkpointing {
            Checkpointing::Ops => d.clone().autodiff().gradient_checkpointing(),
            Checkpointing::None | Checkpointing::Layers => d.clone().autodiff(),
        };
        Replicas {
            gather: devices[0].clone(),
            devices: devices.iter().map(autodiff).collect(),
            others: Vec::new(),
            checkpointing,
        }
    }

    pub fn checkpointing(&self) -> Checkpointing {
        self.checkpointing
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

    /// `work(replica r, inputs[r])` for every replica (all in parallel when there are several),
    /// the results in replica order.
    pub fn run<T: Send, R: Send>(
        &self,
        model: &StPi,
        inputs: Vec<T>,
        work: impl Fn(&StPi, T) -> R + Sync,
    ) -> Vec<R> {
        let mut inputs = inputs.into_iter();
        let first = inputs.next().expect("one input per replica");
        if inputs.len() == 0 {
            return vec![work(model, first)];
        }
        // Replica 0 runs on this thread, which may be one of the kernels' pool threads
        // (`on_compute_pool`): waiting in `join` would leave that thread idle.
        std::thread::scope(|scope| {
            let work = &work;
            let others: Vec<_> = self
                .others
                .iter()
                .zip(inputs)
                .map(|(replica, input)| scope.spawn(move || work(replica, input)))
                .collect();
            let first = work(model, first);
            std::iter::once(first)
                .chain(
                    others
                        .into_iter()
                        .map(|h| h.join().expect("a replica thread panicked")),
                )
                .collect()
        })
    }

    /// `replica`'s gradients on the first device, where they are summed.
    pub fn gather(&self, grads: GradientsParams, replica: &StPi) -> GradientsParams {
        if replica.devices().first() == Some(&self.gather) {
            grads
        } else {
            grads.to_device(&self.gather, replica)
        }
    }
}
