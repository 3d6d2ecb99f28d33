//! The training objective's flow term does not depend on what a chunk holds past its sub-task
//! end (issue 19.7): those steps are masked out of the loss and out of every expert pass, so
//! the valid steps are trained on what inference feeds them.

use burn::module::Module;
use burn::tensor::{Bool, Device, Tensor, TensorData};
use stpi_cli::bench::synthetic_batch;
use stpi_losses::LossWeights;
use stpi_model::stpi::StPiConfig;
use stpi_model::synthetic::Noise;
use stpi_train::objective::{Draw, objective};

#[test]
fn the_flow_loss_ignores_the_content_of_padded_action_steps() {
    let device = Device::default();
    device.seed(11);
    let config = StPiConfig::tiny();
    let model = config.init(&device).map(&mut Noise {
        std: 0.2,
        replace: true,
    });
    let (h, a) = (config.shape.horizon, config.action_dim);
    let valid_steps = h / 2;
    // Sample 0's sub-task ends after `valid_steps` steps; sample 1 fills its chunk.
    let mut batch = synthetic_batch(&config, 2, &device);
    let step_valid: Vec<bool> = (0..2 * h).map(|i| i >= h || i < valid_steps).collect();
    batch.targets.step_mask =
        Tensor::<2, Bool>::from_data(TensorData::new(step_valid, [2, h]), &device);
    let mut refilled = batch.clone();
    refilled.targets.actions = refilled.targets.actions.slice_assign(
        [0..1, valid_steps..h, 0..a],
        Tensor::ones([1, h - valid_steps, a], &device) * 3.0,
    );
    let weights = LossWeights {
        lm: 0.0,
        spatial: 0.0,
        temporal: 0.0,
        vlm: 0.0,
        flow: 1.0,
        ..LossWeights::default()
    };
    let draw = Draw {
        seed: 5,
        step: 0,
        micro: 0,
    };
    let flow = |batch| {
        let terms = objective(&model, batch, &weights, draw).expect("shapes");
        terms.flow.expect("the flow term runs").into_scalar::<f32>()
    };
    assert_eq!(flow(&batch), flow(&refilled));
}
