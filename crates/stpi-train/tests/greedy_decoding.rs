//! Greedy caption decoding (`stpi_train::policy::decode_greedy`) on a random tiny model.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use stpi_model::rms_norm::RmsNorm;
use stpi_model::stpi::{StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::{Noise, synthetic_inputs};
use stpi_train::policy::{decode_greedy, to_vec};

const EOS: u32 = 1;
const PAD: u32 = 0;

/// The model with the expert's adaRMS projections redrawn. They start at zero, which closes
/// every residual branch of the expert: a fresh expert then never reads the plan's keys and
/// values, and two plans give the same actions whatever they hold.
fn with_open_adarms(mut model: StPi) -> StPi {
    let open = |norm: &mut RmsNorm| {
        norm.dense = norm.dense.take().map(|d| {
            d.map(&mut Noise {
                std: 0.3,
                replace: true,
            })
        })
    };
    for layer in &mut model.expert.layers {
        open(&mut layer.input_layernorm);
        open(&mut layer.post_attention_layernorm);
    }
    open(&mut model.expert.norm);
    model
}

/// Teacher-forcing the greedy captions reproduces them (the argmax at every decoded slot
/// is the decoded token), and the decoding plan's heads and actions equal those of a plan
/// with the captions filled in: captions change nothing the heads or the expert read. The
/// expert's adaRMS layers are opened so that its actions depend on the plan at all.
#[test]
fn greedy_captions_are_their_own_argmax_and_leave_the_plan_alone() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    device.seed(3);
    let model = with_open_adarms(config.init(&device));
    let (obs, text) = synthetic_inputs(&config, 2, &device);
    let decoded = decode_greedy(&model, &obs, &text, EOS, PAD);
    let [b, k, c] = text.caption_ids.dims();
    assert_eq!(decoded.ids.len(), b * k * c);

    let forced = TextInputs {
        caption_ids: Tensor::from_data(
            TensorData::new(
                decoded
                    .ids
                    .iter()
                    .map(|&t| i64::from(t))
                    .collect::<Vec<_>>(),
                [b, k, c],
            ),
            &device,
        ),
        caption_valid: decoded.valid.clone(),
        ..text.clone()
    };
    let plan = model.plan(&obs, forced);
    let readout = model.readout(&plan);
    let argmax: Vec<i64> = readout
        .caption_logits
        .clone()
        .argmax(3)
        .into_data()
        .iter::<i64>()
        .collect();
    for (i, &valid) in decoded.valid.iter().enumerate() {
        if valid {
            assert_eq!(argmax[i], i64::from(decoded.ids[i]), "slot {i}");
        }
    }
    let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
    assert!(close(&decoded.spatial, &to_vec(readout.reported_boxes())));
    assert!(close(&decoded.temporal, &to_vec(readout.temporal)));
    let a = to_vec(stpi_model::flow::sample_actions(
        &model,
        &decoded.plan,
        3,
        7,
    ));
    let b = to_vec(stpi_model::flow::sample_actions(&model, &plan, 3, 7));
    assert!(close(&a, &b));
    // The comparison can fail: a plan of another observation gives other actions.
    let (other_obs, _) = synthetic_inputs(&config, 2, &device);
    let other = model.plan(&other_obs, text.clone());
    let c = to_vec(stpi_model::flow::sample_actions(&model, &other, 3, 7));
    assert!(!close(&a, &c), "the expert ignores the plan");
}
