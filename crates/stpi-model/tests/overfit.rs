//! A tiny ST-π overfits a handful of fixed samples with every loss term active (SPEC §4): each
//! component falls by at least 90 %, and actions sampled with the fused dual generator approach
//! the target chunk. If a mask, a head, the cache or the flow convention were wired wrongly, some
//! term would stall.

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Bool, Device, Distribution, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use stpi_losses::{
    LossTerms, LossWeights, Reduction, caption_cross_entropy, flow_matching_loss, flow_pair,
    spatial_l1, temporal_l1, weighted_total,
};
use stpi_model::flow::{sample_actions, seeded_noise};
use stpi_model::stpi::{Observations, StPi, StPiConfig, TextInputs};
use stpi_model::synthetic::Noise;

const BATCH: usize = 2;
const STEPS: usize = 450;

struct Fixed {
    obs: Observations,
    text: TextInputs,
    captions: Tensor<3, Int>,
    caption_valid: Tensor<3, Bool>,
    spatial: Tensor<3>,
    temporal: Tensor<2>,
    actions: Tensor<3>,
}

fn fixed_batch(config: &StPiConfig, device: &Device) -> Fixed {
    let s = &config.shape;
    let size = config.vision.image_size;
    let images = s.frames * s.views;
    let uniform = Distribution::Uniform(-1.0, 1.0);
    let vocab = config.llm.vocab_size.unwrap() as i64;
    let (k, c) = (s.prompts, s.caption_tokens);
    let caption_ids: Vec<i64> = (0..(BATCH * k * c) as i64)
        .map(|i| (i * 13 + 5) % vocab)
        .collect();
    let captions =
        Tensor::<1, Int>::from_data(TensorData::new(caption_ids, [BATCH * k * c]), device)
            .reshape([BATCH, k, c]);
    let times: Vec<f32> = (0..BATCH)
        .flat_map(|_| (0..s.frames).map(|i| -0.4 * (s.frames - 1 - i) as f32))
        .collect();
    let layout = config.layout();
    Fixed {
        obs: Observations {
            siglip_pixels: Tensor::random([BATCH, images, 3, size, size], uniform, device),
            dino_pixels: Tensor::random([BATCH, images, 3, size, size], uniform, device),
            timestamps: Tensor::from_data(TensorData::new(times, [BATCH, s.frames]), device),
        },
        text: TextInputs {
            instruction_ids: Tensor::<1, Int>::arange(
                0..(BATCH * s.instruction_tokens) as i64,
                device,
            )
            .reshape([BATCH, s.instruction_tokens])
            .remainder_scalar(vocab),
            caption_ids: captions.clone(),
            prefix_valid: vec![true; BATCH * layout.prefix_len()],
            caption_valid: vec![true; BATCH * k * c],
        },
        captions,
        caption_valid: Tensor::<3, Int>::ones([BATCH, k, c], device).bool(),
        spatial: Tensor::random([BATCH, k, 6], uniform, device),
        temporal: Tensor::random([BATCH, k], Distribution::Uniform(0.5, 3.0), device),
        actions: Tensor::random([BATCH, s.horizon, config.action_dim], uniform, device),
    }
}

/// Every loss component for one batch, at flow times `tau` with noise `noise`.
fn losses(m: &StPi, f: &Fixed, tau: &[f32], noise: Tensor<3>) -> [Tensor<1>; 4] {
    let device = noise.device();
    let text = f.text.clone();
    let plan = m.plan(&f.obs, text);
    let readout = m.readout(&plan);
    let [b, k, c, vocab] = readout.caption_logits.dims();
    let lm = caption_cross_entropy(
        readout.caption_logits.reshape([b, k * c, vocab]),
        f.captions.clone().reshape([b, k * c]),
        f.caption_valid.clone().reshape([b, k * c]),
    )
    .unwrap();
    let all = |shape: Vec<usize>| {
        Tensor::<1, Int>::ones([shape.iter().product::<usize>()], &device).bool()
    };
    let spatial = spatial_l1(
        readout.spatial,
        f.spatial.clone(),
        all(vec![b, k, 6]).reshape([b, k, 6]),
        Reduction::Mean,
    )
    .unwrap();
    let temporal = temporal_l1(
        readout.temporal,
        f.temporal.clone(),
        all(vec![b, k]).reshape([b, k]),
    )
    .unwrap();
    let pair = flow_pair(f.actions.clone(), noise, Tensor::from_floats(tau, &device)).unwrap();
    let v = m.velocity(&plan, pair.noisy_actions, tau);
    let [_, h, a] = v.dims();
    let flow = flow_matching_loss(
        v,
        pair.velocity,
        all(vec![b, h]).reshape([b, h]),
        all(vec![a]),
        Reduction::Mean,
    )
    .unwrap();
    [lm, spatial, temporal, flow]
}

fn scalar(t: &Tensor<1>) -> f32 {
    t.clone().into_scalar::<f32>()
}

/// Fixed probe times and noise, so that the flow loss is measured on the same draws at the start
/// and the end rather than on the training step's random ones.
fn probe(m: &StPi, f: &Fixed) -> [f32; 4] {
    let valid = m.valid();
    let shape = [BATCH, m.config.shape.horizon, m.config.action_dim];
    let mut sum = [0.0; 4];
    for (i, tau) in [0.1, 0.5, 0.9].into_iter().enumerate() {
        let noise = seeded_noise(shape, 1000 + i as u64, &f.actions.device());
        for (acc, loss) in sum.iter_mut().zip(losses(&valid, f, &[tau; BATCH], noise)) {
            *acc += scalar(&loss) / 3.0;
        }
    }
    sum
}

#[test]
fn a_tiny_st_pi_overfits_fixed_samples() {
    let device = Device::default().autodiff();
    device.seed(7);
    let config = StPiConfig::tiny();
    let mut model = config.init(&device).map(&mut Noise {
        std: 0.02,
        replace: false,
    });
    let fixed = fixed_batch(&config, &device);
    let weights = LossWeights::default();
    let mut optim = AdamWConfig::new()
        .with_beta_2(0.95)
        .with_epsilon(1e-8)
        .with_weight_decay(0.0)
        .init();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let shape = [BATCH, config.shape.horizon, config.action_dim];

    let before = probe(&model, &fixed);
    let sample_error = |m: &StPi| {
        let valid = m.valid();
        let text = fixed.text.clone();
        let plan = valid.plan(&fixed.obs, text);
        let sampled = sample_actions(&valid, &plan, 10, 99);
        (sampled - fixed.actions.clone())
            .abs()
            .mean()
            .into_scalar::<f32>()
    };
    let error_before = sample_error(&model);

    for step in 0..STEPS {
        let tau = stpi_losses::sample_flow_times(&mut rng, BATCH);
        let noise = seeded_noise(shape, step as u64, &device);
        let [lm, spatial, temporal, flow] = losses(&model, &fixed, &tau, noise);
        let terms = LossTerms {
            lm: Some(lm),
            spatial: Some(spatial),
            temporal: Some(temporal),
            flow: Some(flow),
        };
        let total = weighted_total(&weights, terms).unwrap().total;
        let grads = GradientsParams::from_grads(total.backward(), &model);
        let lr = if step < STEPS * 2 / 3 { 2e-3 } else { 4e-4 };
        model = optim.step(lr, model, grads);
    }

    let after = probe(&model, &fixed);
    let error_after = sample_error(&model);
    let names = ["lm", "spatial", "temporal", "flow"];
    for i in 0..4 {
        println!("{:>8}: {:.4} → {:.4}", names[i], before[i], after[i]);
    }
    println!("sampled |A − A*|: {error_before:.4} → {error_after:.4}");
    for i in 0..4 {
        assert!(
            after[i] <= 0.1 * before[i],
            "{} fell only from {} to {}",
            names[i],
            before[i],
            after[i]
        );
    }
    assert!(
        error_after < 0.5 * error_before,
        "sampled actions did not approach the target"
    );
}
