//! Checkpointing changes what a training step keeps, not what it computes: one micro-batch's
//! loss and gradients under `ops` and `layers` against the taped backward of `none`, with
//! every group trainable so that every stack is recomputed.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use stpi_cli::bench::synthetic_batch;
use stpi_losses::LossWeights;
use stpi_model::recompute::{self, Checkpointing};
use stpi_model::stpi::StPiConfig;
use stpi_model::synthetic::Noise;
use stpi_train::objective::{Draw, objective};
use stpi_train::replicas::Replicas;

/// Every parameter's gradient, in module order; empty for one the loss does not reach.
struct Collect<'a>(&'a GradientsParams, Vec<Vec<f32>>);

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let grad = self.0.get::<D>(param.id);
        self.1
            .push(grad.map_or_else(Vec::new, |g| g.into_data().try_to_vec().expect("f32")));
    }
}

fn step(mode: Checkpointing) -> (f32, Vec<Vec<f32>>) {
    let replicas = Replicas::new(&[burn::tensor::Device::flex()], mode);
    let device = replicas.device(0);
    device.seed(7);
    let config = StPiConfig::tiny();
    let model = config.init(device).map(&mut Noise {
        // Random weights everywhere: zero-initialised adaRMS gates would close the expert's
        // residual branches and leave most of its gradients zero.
        std: 0.2,
        replace: true,
    });
    let batch = synthetic_batch(&config, 2, device);
    let draw = Draw {
        seed: 3,
        step: 0,
        micro: 0,
    };
    let run = || objective(&model, &batch, &LossWeights::default(), draw).expect("shapes");
    let (total, grads) = match mode {
        Checkpointing::Layers => {
            let (breakdown, recording) = recompute::record(run);
            let total = breakdown.total.clone().into_scalar();
            (total, recording.backward(breakdown.total, &model))
        }
        Checkpointing::None | Checkpointing::Ops => {
            let breakdown = run();
            let total = breakdown.total.clone().into_scalar();
            let grads = GradientsParams::from_grads(breakdown.total.backward(), &model);
            (total, grads)
        }
    };
    let mut collect = Collect(&grads, Vec::new());
    model.visit(&mut collect);
    (total, collect.1)
}

/// The largest difference between two gradient sets, relative to the largest magnitude.
fn relative_difference(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    let scale = a.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .flatten()
        .zip(b.iter().flatten())
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    diff / scale
}

#[test]
fn ops_and_layers_give_the_taped_gradients() {
    let (loss, taped) = step(Checkpointing::None);
    let (ops_loss, ops) = step(Checkpointing::Ops);
    assert_eq!(loss, ops_loss);
    // Burn recomputes the same elementwise ops from the same inputs: bit for bit.
    assert_eq!(ops, taped);

    let reached = taped.iter().filter(|g| !g.is_empty()).count();
    assert!(
        reached > taped.len() * 9 / 10,
        "{reached} of {}",
        taped.len()
    );

    let (layers_loss, layers) = step(Checkpointing::Layers);
    let shapes = |grads: &[Vec<f32>]| grads.iter().map(Vec::len).collect::<Vec<_>>();
    assert_eq!(shapes(&layers), shapes(&taped));
    // The forward of each layer is the same computation, so the loss is bit-exact; a
    // gradient summed over several consumers (a layer's keys and values read by both
    // generators and the VLM itself) may be added in another order.
    assert_eq!(loss, layers_loss);
    let difference = relative_difference(&taped, &layers);
    // Measured: 1.9e-7 of the largest gradient.
    assert!(difference < 1e-6, "relative difference {difference}");
}
