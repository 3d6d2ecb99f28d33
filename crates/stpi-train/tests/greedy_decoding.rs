//! Greedy caption decoding (`stpi_train::policy::decode_greedy`) on a random tiny model.

use burn::tensor::{Device, Tensor, TensorData};
use stpi_model::stpi::{StPiConfig, TextInputs};
use stpi_model::synthetic::synthetic_inputs;
use stpi_train::policy::{decode_greedy, to_vec};

const EOS: u32 = 1;
const PAD: u32 = 0;

/// Teacher-forcing the greedy captions reproduces them (the argmax at every decoded slot
/// is the decoded token), and the decoding plan's heads and actions equal those of a plan
/// with the captions filled in: captions change nothing the heads or the expert read.
#[test]
fn greedy_captions_are_their_own_argmax_and_leave_the_plan_alone() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    device.seed(3);
    let model = config.init(&device);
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
}
