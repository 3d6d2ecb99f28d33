//! Box sizes (issue 19, point 8): reported boxes never have a negative size, while the loss
//! still trains the head's raw output, so a negative size gets the gradient that makes it
//! positive (README, "The model at a glance").

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use stpi_losses::{Reduction, spatial_l1};
use stpi_model::stpi::{PlanReadout, StPiConfig};
use stpi_model::synthetic::{Noise, synthetic_inputs};

#[test]
fn reported_sizes_are_never_negative_and_centres_are_untouched() {
    let device = Device::default();
    let config = StPiConfig::tiny();
    let mut negative = 0;
    for seed in 0..4 {
        device.seed(seed);
        let m = config.init(&device).map(&mut Noise {
            std: 0.5,
            replace: true,
        });
        let (obs, text) = synthetic_inputs(&config, 2, &device);
        let readout = m.readout(&m.plan(&obs, text));
        let raw: Vec<f32> = readout.spatial.clone().into_data().iter::<f32>().collect();
        let reported: Vec<f32> = readout.reported_boxes().into_data().iter::<f32>().collect();
        for (raw, reported) in raw.chunks(6).zip(reported.chunks(6)) {
            assert_eq!(raw[..3], reported[..3], "centres change");
            for (r, s) in raw[3..].iter().zip(&reported[3..]) {
                assert_eq!(*s, r.max(0.0), "size {r} reported as {s}");
                negative += usize::from(*r < 0.0);
            }
        }
    }
    assert!(negative > 0, "no untrained head predicted a negative size");
}

/// Hand-computed: one box, raw head output [0, 0, 0, −0.5, 0.25, 0.1] against the target
/// [0, 0, 0, 0.3, 0.2, 0.4], every value valid, mean reduction. L_s = (0.8 + 0.05 + 0.3) / 6
/// = 0.191667 and dL_s/dpred = sign(pred − target) / 6 = [0, 0, 0, −1/6, 1/6, −1/6]: the negative
/// size is pushed up at the full rate, which a loss on the clamped size (gradient 0 below 0)
/// would not do. The reported box is [0, 0, 0, 0, 0.25, 0.1].
#[test]
fn the_loss_trains_the_raw_size_and_the_report_clamps_it() {
    let device = Device::default().autodiff();
    let pred = Tensor::<3>::from_data(
        TensorData::new(vec![0.0f32, 0.0, 0.0, -0.5, 0.25, 0.1], [1, 1, 6]),
        &device,
    )
    .require_grad();
    let target = Tensor::<3>::from_data(
        TensorData::new(vec![0.0f32, 0.0, 0.0, 0.3, 0.2, 0.4], [1, 1, 6]),
        &device,
    );
    let valid = Tensor::<3, Int>::ones([1, 1, 6], &device).bool();
    let readout = PlanReadout {
        caption_logits: Tensor::zeros([1, 1, 1, 1], &device),
        spatial: pred.clone(),
        temporal: Tensor::zeros([1, 1], &device),
    };
    let loss = spatial_l1(readout.spatial.clone(), target, valid, Reduction::Mean).unwrap();
    let value = loss.clone().into_scalar::<f32>();
    assert!((value - 1.15 / 6.0).abs() < 1e-6, "{value}");
    let grads = loss.backward();
    let grad: Vec<f32> = pred
        .grad(&grads)
        .unwrap()
        .into_data()
        .iter::<f32>()
        .collect();
    let sixth = 1.0 / 6.0;
    let want = [0.0, 0.0, 0.0, -sixth, sixth, -sixth];
    for (g, w) in grad[3..].iter().zip(&want[3..]) {
        assert!((g - w).abs() < 1e-6, "{grad:?}");
    }
    let reported: Vec<f32> = readout.reported_boxes().into_data().iter::<f32>().collect();
    assert_eq!(reported, [0.0, 0.0, 0.0, 0.0, 0.25, 0.1]);
}
