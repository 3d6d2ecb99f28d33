//! Flow-matching sampling in the paper's convention (SPEC §3.8): τ = 0 is noise, τ = 1 is data;
//! A ← ω, then T Euler steps A ← A + v(A, τ)/T at τ = i/T.

use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::stpi::{Plan, StPi};

/// Standard-normal noise drawn on the host from `seed`, so a sample is the same on every
/// backend and device.
pub fn seeded_noise(shape: [usize; 3], seed: u64, device: &Device) -> Tensor<3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values: Vec<f32> = (0..shape.iter().product())
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// An action chunk from `steps` Euler steps of the fused generator, reusing the plan's cache.
///
/// Returns [batch, horizon, action_dim] in normalised action units.
pub fn sample_actions(model: &StPi, plan: &Plan, steps: usize, seed: u64) -> Tensor<3> {
    let batch = plan.hidden.dims()[0];
    let shape = [batch, model.config.shape.horizon, model.config.action_dim];
    let device = plan.hidden.device();
    let mut actions = seeded_noise(shape, seed, &device);
    for i in 0..steps {
        let tau = vec![i as f32 / steps as f32; batch];
        let v = model.velocity(plan, actions.clone(), &tau);
        actions = actions + v / steps as f64;
    }
    actions
}
