//! Inputs of the right shapes for a configuration, without a dataset: what benchmarks, the
//! structural tests and the policy's self-checks feed the network when only shapes matter.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::stpi::{Observations, StPi, StPiConfig, TextInputs};

/// `batch` samples for `config`: pixels uniform in [−1, 1] (drawn from the device's seeded
/// generator), the window's timestamps 0.5 s apart ending at 0, every slot valid, and token ids
/// in 2..52, clear of PAD (0) and EOS (1) and inside every vocabulary the presets use.
pub fn synthetic_inputs(
    config: &StPiConfig,
    batch: usize,
    device: &Device,
) -> (Observations, TextInputs) {
    let s = &config.shape;
    let frames = config.observation.frames(s.frames);
    let size = config.vision.image_size;
    let pixels = || {
        Tensor::<5>::random(
            [batch, frames * s.views, 3, size, size],
            Distribution::Uniform(-1.0, 1.0),
            device,
        )
    };
    let times: Vec<f32> = (0..batch * frames)
        .map(|i| -0.5 * (frames - 1 - i % frames) as f32)
        .collect();
    let caption = batch * s.prompts * s.caption_tokens;
    let ids = |n: usize| -> Vec<i64> { (0..n as i64).map(|i| 2 + (i * 7) % 50).collect() };
    (
        Observations {
            siglip_pixels: pixels(),
            dino_pixels: pixels(),
            timestamps: Tensor::from_data(TensorData::new(times, [batch, frames]), device),
        },
        TextInputs {
            instruction_ids: Tensor::from_data(
                TensorData::new(
                    ids(batch * s.instruction_tokens),
                    [batch, s.instruction_tokens],
                ),
                device,
            ),
            caption_ids: Tensor::from_data(
                TensorData::new(ids(caption), [batch, s.prompts, s.caption_tokens]),
                device,
            ),
            prefix_valid: vec![true; batch * config.layout().prefix_len()],
            caption_valid: vec![true; caption],
        },
    )
}

/// A model of `config` with every weight drawn from N(0, 0.3²) ([`Noise`]), so that no
/// zero-initialised layer (the adaRMS gates) hides a path a structural test checks.
pub fn random_model(config: &StPiConfig, device: &Device) -> StPi {
    config.validate().expect("valid config");
    config.init(device).map(&mut Noise {
        std: 0.3,
        replace: true,
    })
}

/// Adds N(0, std²) noise to every parameter it maps, or replaces the parameter with it when
/// `replace`. Replacing hides no path behind a zero-initialised layer (the expert's adaRMS gates,
/// W_F's zero blocks); perturbing keeps the initial structure (W_F's identity) while opening those
/// layers a little. On an autodiff device the results are detached, so that every parameter stays
/// a leaf of the graph.
pub struct Noise {
    pub std: f64,
    pub replace: bool,
}

impl ModuleMapper for Noise {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let noise = Tensor::random(
            tensor.shape(),
            Distribution::Normal(0.0, self.std),
            &tensor.device(),
        );
        let value = if self.replace { noise } else { tensor + noise };
        let value = if value.is_autodiff() {
            value.detach().require_grad()
        } else {
            value
        };
        Param::from_mapped_value(id, value, mapper)
    }
}
