//! Paper-scale presets have exactly the parameter counts of the HF reference definitions
//! (SPEC §8). Burn parameters are lazy, so `num_params` on a freshly built 2.5 B-parameter model
//! reads shapes only and allocates no weights.

use burn::module::Module;
use burn::tensor::Device;
use stpi_model::dinov2::Dinov2Config;
use stpi_model::gemma::GemmaConfig;
use stpi_model::pi05::Pi05Config;
use stpi_model::siglip::SiglipConfig;

#[test]
fn siglip_so400m_at_224_without_head() {
    let model = SiglipConfig::so400m_14_224().init(&Device::default());
    assert_eq!(model.num_params(), 412_442_352);
}

#[test]
fn gemma_2b_with_paligemma_vocabulary() {
    let model = GemmaConfig::gemma_2b().init(&Device::default());
    assert_eq!(model.num_params(), 2_508_531_712);
}

#[test]
fn gemma_300m_expert_without_embeddings() {
    let plain = GemmaConfig {
        adarms_cond_width: None,
        ..GemmaConfig::gemma_300m_expert()
    };
    assert_eq!(plain.init(&Device::default()).num_params(), 311_464_960);

    // π0.5 replaces each of the 2·18 + 1 norms' 1024 scales by a Dense(1024 → 3·1024).
    let adaptive = GemmaConfig::gemma_300m_expert().init(&Device::default());
    let norms = 2 * 18 + 1;
    assert_eq!(
        adaptive.num_params(),
        311_464_960 - norms * 1024 + norms * (1024 * 3072 + 3072)
    );
}

#[test]
fn dinov2_large_with_registers_at_224() {
    let config = Dinov2Config {
        image_size: 224,
        ..Dinov2Config::vitl14_reg4_224()
    };
    let model = config.init(&Device::default());
    // HF's count includes the 1024-wide mask token of masked-image pre-training, which feature
    // extraction never uses and our module does not hold.
    assert_eq!(model.num_params() + 1024, 303_233_024);
}

#[test]
fn pi05_base_is_paligemma_plus_expert_plus_action_io() {
    let config = Pi05Config::pi05_base();
    config
        .validate()
        .expect("the published π0.5 sizes are consistent");
    let model = config.init(&Device::default());
    let expert = GemmaConfig::gemma_300m_expert()
        .init(&Device::default())
        .num_params();
    let projector = 1152 * 2048 + 2048;
    let action_io = (32 * 1024 + 1024) + (1024 * 32 + 32) + 2 * (1024 * 1024 + 1024);
    assert_eq!(
        model.num_params(),
        412_442_352 + projector + 2_508_531_712 + expert + action_io
    );
}
