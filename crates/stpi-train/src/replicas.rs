//! Data parallelism over several devices: one model replica per device, the work of each on its
//! own thread (the first on the calling one), gradients summed across the replicas (all-reduced
//! or gathered onto the first device, [`GradientSum`] decides by backend), the replicas
//! refreshed from the model the optimizer updated. What each replica computes is
//! [`crate::step::train_step`]'s.
//!
//! The replicas' devices also carry the step's activation-memory mode: Burn's gradient
//! checkpointing is a property of the autodiff device, and layer checkpointing one of how a
//! replica runs its micro-step ([`crate::step::train_step`]).

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::Device;
use stpi_model::recompute::Checkpointing;
use stpi_model::stpi::StPi;

use crate::gradient_sum::GradientSum;

pub struct Replicas {
    /// Autodiff devices, the first holding the model the optimizer updates.
    devices: Vec<Device>,
    sum: GradientSum,
    /// Replica 0 as its backward passes need it, when that is not the optimizer's model itself.
    lead: Option<StPi>,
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
            sum: GradientSum::for_devices(devices),
            devices: devices.iter().map(autodiff).collect(),
            lead: None,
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

    /// Whether every replica must run every backward pass, a non-finite loss included: under
    /// Burn's collective each one waits for all the others.
    pub fn backward_is_collective(&self) -> bool {
        self.sum.is_collective()
    }

    /// How the gradients are summed ([`GradientSum::describe`]).
    pub fn summed(&self) -> &'static str {
        self.sum.describe()
    }

    /// Copies the model's current weights and trainability to every other replica.
    pub fn refresh(&mut self, model: &StPi) {
        let sum = &self.sum;
        self.lead = sum.is_collective().then(|| sum.prepare(model.clone()));
        self.others = self.devices[1..]
            .iter()
            .map(|d| sum.prepare(model.clone().fork(d)))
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
        let model = self.lead.as_ref().unwrap_or(model);
        if inputs.len() == 0 {
            return vec![work(model, first)];
        }
        // Replica 0 runs on this thread, which may be one of the kernels' pool threads
        // (`on_compute_pool`), so it waits for the others lending itself to the pool.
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
                .chain(others.into_iter().map(|h| {
                    stpi_kernels::lend_until(|| h.is_finished());
                    h.join().expect("a replica thread panicked")
                }))
                .collect()
        })
    }

    /// `replica`'s share of the step's gradient sum, on the first device
    /// ([`GradientSum::share`]).
    pub fn share(&self, grads: GradientsParams, replica: &StPi) -> Option<GradientsParams> {
        self.sum.share(grads, replica)
    }
}
