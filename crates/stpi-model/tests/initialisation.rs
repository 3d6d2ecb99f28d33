//! A freshly initialised ST-π starts where its losses say an untrained model should (issue 18.3):
//! with HF's N(0, 0.02²) embedding behind the tied LM head the caption logits are nearly flat,
//! so the caption cross-entropy is about ln(vocabulary); and the flow loss is what a velocity
//! uncorrelated with its target gives. Burn's default N(0, 1) embedding started the caption loss
//! near 50 nats instead.

use burn::tensor::{Bool, Device, Distribution, Int, Tensor, TensorData};
use stpi_losses::{Reduction, caption_cross_entropy, flow_matching_loss, flow_pair};
use stpi_model::flow::seeded_noise;
use stpi_model::stpi::StPiConfig;
use stpi_model::synthetic::synthetic_inputs;

const BATCH: usize = 4;

fn mean_square(t: Tensor<3>) -> f64 {
    let v: Vec<f32> = t.into_data().try_to_vec().unwrap();
    v.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / v.len() as f64
}

#[test]
fn a_fresh_model_starts_at_the_losses_of_an_untrained_one() {
    let device = Device::default();
    device.seed(11);
    let config = StPiConfig::tiny();
    let model = config.init(&device);
    let (obs, text) = synthetic_inputs(&config, BATCH, &device);
    let plan = model.plan(&obs, text);

    let vocab = config.llm.vocab_size.unwrap();
    let logits = model.readout(&plan).caption_logits;
    let [b, k, c, _] = logits.dims();
    let targets = Tensor::<2, Int>::random(
        [b, k * c],
        Distribution::Uniform(0.0, vocab as f64),
        &device,
    );
    let every =
        Tensor::<2, Bool>::from_data(TensorData::new(vec![true; b * k * c], [b, k * c]), &device);
    let caption: f32 = caption_cross_entropy(logits.reshape([b, k * c, vocab]), targets, every)
        .unwrap()
        .into_scalar();
    let uniform = (vocab as f64).ln();
    assert!(
        (caption as f64 - uniform).abs() < 0.2 * uniform,
        "initial caption cross-entropy {caption} against ln({vocab}) = {uniform}"
    );

    // Normalised actions lie in [-1, 1]; the target velocity is u = ε − a.
    let [horizon, dims] = [config.shape.horizon, config.action_dim];
    let actions = Tensor::<3>::random(
        [BATCH, horizon, dims],
        Distribution::Uniform(-1.0, 1.0),
        &device,
    );
    let noise = seeded_noise([BATCH, horizon, dims], 5, &device);
    let tau = [0.1f32, 0.4, 0.7, 0.95];
    let pair = flow_pair(actions, noise, Tensor::from_floats(tau, &device)).unwrap();
    let target = mean_square(pair.velocity.clone());
    let velocity = model.velocity(&plan, pair.noisy_actions, &tau);
    let steps = Tensor::<2, Bool>::from_data(
        TensorData::new(vec![true; BATCH * horizon], [BATCH, horizon]),
        &device,
    );
    let all_dims = Tensor::<1, Bool>::from_data(TensorData::new(vec![true; dims], [dims]), &device);
    let flow: f32 = flow_matching_loss(velocity, pair.velocity, steps, all_dims, Reduction::Mean)
        .unwrap()
        .into_scalar();
    // v = W·h + b reads the expert's last norm, whose output h has mean square 1 over its d
    // features (the adaptive scale starts at zero). For W independent of h, E[v_i²] =
    // ‖W_·i‖²·E[h_j²] + b_i², and v is uncorrelated with u at initialisation, so the expected
    // loss is E[u²] + mean_i(‖W_·i‖² + b_i²).
    let proj = &model.action_io.action_out_proj;
    let w: Vec<f32> = proj.weight.val().into_data().try_to_vec().unwrap();
    let bias: Vec<f32> = proj
        .bias
        .as_ref()
        .unwrap()
        .val()
        .into_data()
        .try_to_vec()
        .unwrap();
    let output_power = (w.iter().map(|&x| (x as f64).powi(2)).sum::<f64>()
        + bias.iter().map(|&x| (x as f64).powi(2)).sum::<f64>())
        / dims as f64;
    let expected = target + output_power;
    assert!(
        (flow as f64 - expected).abs() < 0.2 * expected,
        "initial flow loss {flow} against E[u²] {target} + E[v²] {output_power} = {expected}"
    );
}
