//! Parameters no checkpoint fills start as the reference implementations start them, so that a
//! model trained from scratch, or a module added to pretrained ones, begins where PyTorch users
//! of the same architecture begin:
//!
//! | module | weight | bias | source |
//! | --- | --- | --- | --- |
//! | Gemma linears, embedding | N(0, 0.02²); the PAD row zero | none | HF `GemmaPreTrainedModel._init_weights` |
//! | PaliGemma projector | N(0, 0.02²) | zero | HF `PaliGemmaPreTrainedModel._init_weights` |
//! | SigLIP attention, MLP | Xavier uniform | zero; MLP N(0, 10⁻¹²) | HF `SiglipPreTrainedModel._init_weights` |
//! | SigLIP patch embedding | LeCun normal, truncated at ±2σ | zero | same |
//! | SigLIP position table | N(0, 1/width) | — | same |
//! | DINOv2 linears, patch embedding | N(0, 0.02²) | zero | HF `Dinov2WithRegistersPreTrainedModel._init_weights` |
//!
//! 0.02 is `initializer_range` in every published config of these models. DINOv2's
//! `trunc_normal_` cuts at ±2 absolute, 100σ, so it is a plain normal here. π0.5's action and
//! time projections keep Burn's default, U(±1/√fan_in) for weight and bias, which is PyTorch's
//! `nn.Linear` default that openpi's PyTorch model uses; ST-π's own modules (fusion, heads,
//! time encoder, geometry adapter) have no reference and keep it too. RMSNorm scales start at
//! zero (applied as `1 + w`) and adaRMS projections at zero, as in HF Gemma and openpi.

use burn::module::{Initializer, Param, ParamId};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Embedding, Linear};
use burn::tensor::{Device, Distribution, Tensor};

/// `initializer_range` of the published Gemma, PaliGemma and DINOv2 configs.
pub const INITIALIZER_RANGE: f64 = 0.02;

/// The ratio of a standard normal truncated at ±2 to its untruncated standard deviation,
/// which LeCun-normal divides out (`trunc_normal_tf_` in HF SigLIP).
const TRUNCATED_STD: f64 = 0.879_625_661_034_239_8;

/// A `d_in → d_out` layer with N(0, std²) weights and, if it has one, a zero bias.
pub fn normal_linear(d_in: usize, d_out: usize, std: f64, bias: bool, device: &Device) -> Linear {
    Linear {
        weight: Initializer::Normal { mean: 0.0, std }.init([d_in, d_out], device),
        bias: bias.then(|| Initializer::Zeros.init([d_out], device)),
    }
}

/// A `d_in → d_out` layer with Xavier-uniform weights and a N(0, bias_std²) bias (zero when
/// `bias_std` is 0).
pub fn xavier_linear(d_in: usize, d_out: usize, bias_std: f64, device: &Device) -> Linear {
    let bias = match bias_std {
        0.0 => Initializer::Zeros,
        std => Initializer::Normal { mean: 0.0, std },
    };
    Linear {
        weight: Initializer::XavierUniform { gain: 1.0 }.init_with(
            [d_in, d_out],
            Some(d_in),
            Some(d_out),
            device,
        ),
        bias: Some(bias.init([d_out], device)),
    }
}

/// A `vocab × width` table with N(0, std²) rows, the `pad` row zero (it never trains: HF's
/// `padding_idx`).
pub fn normal_embedding(
    vocab: usize,
    width: usize,
    std: f64,
    pad: Option<usize>,
    device: &Device,
) -> Embedding {
    let weight = lazy([vocab, width], device, move |device| {
        let table = Tensor::<2>::random([vocab, width], Distribution::Normal(0.0, std), device);
        match pad.filter(|&pad| pad < vocab) {
            Some(pad) => {
                table.slice_assign([pad..pad + 1, 0..width], Tensor::zeros([1, width], device))
            }
            None => table,
        }
    });
    Embedding { weight }
}

/// A parameter drawn by `draw` when first used, as Burn's own initialisers draw theirs: building
/// a model whose weights a checkpoint or an import will fill, or only a memory plan, draws and
/// allocates nothing (Gemma-2B's embedding alone is 2 GiB).
fn lazy<const D: usize>(
    shape: [usize; D],
    device: &Device,
    draw: impl FnOnce(&Device) -> Tensor<D> + Send + Sync + 'static,
) -> Param<Tensor<D>> {
    Param::uninitialized(
        ParamId::new(),
        move |device, require_grad| {
            let tensor = device.memory_persistent_allocations(draw, |draw| draw(device));
            if require_grad {
                tensor.require_grad()
            } else {
                tensor
            }
        },
        device.clone(),
        true,
        shape.into(),
    )
}

/// A patch-embedding convolution (no padding, stride = kernel) whose weight is drawn by
/// `weight` from its fan-in, with a zero bias.
fn patch_conv(
    config: &Conv2dConfig,
    weight: impl FnOnce([usize; 4], usize, &Device) -> Tensor<4> + Send + Sync + 'static,
    device: &Device,
) -> Conv2d {
    let mut conv = config.init(device);
    let [channels_in, channels_out] = config.channels;
    let [kh, kw] = config.kernel_size;
    let shape = [channels_out, channels_in / config.groups, kh, kw];
    let fan_in = channels_in / config.groups * kh * kw;
    conv.weight = lazy(shape, device, move |device| weight(shape, fan_in, device));
    conv.bias = config
        .bias
        .then(|| Initializer::Zeros.init([channels_out], device));
    conv
}

/// DINOv2's patch embedding: N(0, std²) weight, zero bias.
pub fn normal_conv(config: &Conv2dConfig, std: f64, device: &Device) -> Conv2d {
    patch_conv(
        config,
        move |shape, _, device| Tensor::random(shape, Distribution::Normal(0.0, std), device),
        device,
    )
}

/// SigLIP's patch embedding: LeCun normal (variance 1/fan_in, truncated at ±2σ), zero bias.
pub fn lecun_normal_conv(config: &Conv2dConfig, device: &Device) -> Conv2d {
    patch_conv(
        config,
        |shape, fan_in, device| {
            truncated_normal(shape, device) * ((1.0 / fan_in as f64).sqrt() / TRUNCATED_STD)
        },
        device,
    )
}

/// Standard normal values redrawn until all lie within ±2, from the device's seeded generator.
fn truncated_normal<const D: usize>(shape: [usize; D], device: &Device) -> Tensor<D> {
    let draw = || Tensor::<D>::random(shape, Distribution::Normal(0.0, 1.0), device);
    let mut values = draw();
    loop {
        let outside = values.clone().abs().greater_elem(2.0);
        if !outside.clone().any().into_scalar::<bool>() {
            return values;
        }
        values = values.mask_where(outside, draw());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments<const D: usize>(t: Tensor<D>) -> (f64, f64, f64) {
        let v: Vec<f32> = t.into_data().try_to_vec().unwrap();
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        let max = v.iter().map(|&x| (x as f64).abs()).fold(0.0, f64::max);
        (mean, var.sqrt(), max)
    }

    #[test]
    fn draws_have_the_reference_spread() {
        let device = Device::default();
        device.seed(3);
        let (_, std, _) = moments(normal_linear(256, 256, 0.02, false, &device).weight.val());
        assert!((std - 0.02).abs() < 0.001, "{std}");

        // Xavier uniform: bound √(6 / (fan_in + fan_out)), std bound/√3.
        let layer = xavier_linear(128, 384, 1e-6, &device);
        let (_, std, max) = moments(layer.weight.val());
        let bound = (6.0f64 / 512.0).sqrt();
        assert!(
            max <= bound && (std - bound / 3f64.sqrt()).abs() < 0.003,
            "{std} {max}"
        );
        let (_, bias_std, _) = moments(layer.bias.unwrap().val());
        assert!(bias_std < 1e-5, "{bias_std}");

        // LeCun normal: std 1/√fan_in after truncation, nothing beyond 2σ of the parent.
        let conv = Conv2dConfig::new([3, 64], [4, 4]).with_stride([4, 4]);
        let conv = lecun_normal_conv(&conv, &device);
        let (_, std, max) = moments(conv.weight.val());
        let target = (1.0f64 / 48.0).sqrt();
        assert!((std - target).abs() < 0.05 * target, "{std} vs {target}");
        assert!(max <= 2.0 * target / TRUNCATED_STD + 1e-6, "{max}");
        let (mean, std, _) = moments(conv.bias.unwrap().val());
        assert_eq!((mean, std), (0.0, 0.0));
    }

    #[test]
    fn the_pad_row_starts_at_zero() {
        let device = Device::default();
        let embedding = normal_embedding(10, 8, 0.02, Some(0), &device);
        // Drawn on first use only: a model built for a plan or an import draws nothing.
        assert!(!embedding.weight.is_initialized());
        let table = embedding.weight.val();
        let (_, pad_std, pad_max) = moments(table.clone().narrow(0, 0, 1));
        assert_eq!((pad_std, pad_max), (0.0, 0.0));
        let (_, rest_std, _) = moments(table.narrow(0, 1, 9));
        assert!(rest_std > 0.01, "{rest_std}");
    }
}
