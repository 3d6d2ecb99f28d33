//! f_4D, the 4D fusion (SPEC §3.4), with the history-frame token pooling (§3.2) and the
//! observation ablation that decides which of its inputs exist.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use stpi_kernels::linear;

/// Which observations the prefix carries (the paper's observation ablation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Observation {
    /// All W frames, with geometry and time: the full model.
    #[default]
    #[serde(rename = "4d")]
    FourD,
    /// The current frame only (W = 1), still with geometry.
    #[serde(rename = "3d")]
    ThreeD,
    /// The current frame only and no geometry: the geometry encoder is not run and f_g = 0.
    #[serde(rename = "2d")]
    TwoD,
}

impl Observation {
    /// Frames in the window when the config asks for `window`.
    pub fn frames(self, window: usize) -> usize {
        match self {
            Self::FourD => window,
            Self::ThreeD | Self::TwoD => 1,
        }
    }

    /// Whether the geometry encoder runs (otherwise f_g = 0).
    pub fn uses_geometry(self) -> bool {
        self != Self::TwoD
    }
}

/// Sizes of W_F.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    /// D, the width of f_v, f_g and f_4D.
    pub width: usize,
    /// D_t, the width of φ(t).
    pub time_width: usize,
}

impl FusionConfig {
    /// W_F = [I, 0, 0] and a zero bias, so that f_4D = f_v exactly at initialisation and an
    /// imported π0.5 prefix is reproduced bit for bit: each output is x_j·1 plus exact zeros.
    pub fn init(&self, device: &Device) -> Fusion {
        let d = self.width;
        let weight = Tensor::cat(
            vec![
                Tensor::<2>::eye(d, device),
                Tensor::zeros([d + self.time_width, d], device),
            ],
            0,
        ); // [2D + D_t, D]
        Fusion {
            linear: Linear {
                weight: Param::from_tensor(weight),
                bias: Some(Param::from_tensor(Tensor::zeros([d], device))),
            },
        }
    }
}

/// f_4D = W_F [f_v ‖ f_g ‖ φ(t)].
#[derive(Module, Debug)]
pub struct Fusion {
    /// W_F: Linear(2D + D_t → D), weight [2D + D_t, D] with rows in concatenation order.
    pub linear: Linear,
}

impl Fusion {
    /// Fuses the tokens of one or more frames.
    ///
    /// f_v, f_g: [batch, tokens, D]; phi: [batch, tokens, D_t], or [batch, 1, D_t] for tokens that
    /// all belong to one frame (broadcast over them) → [batch, tokens, D]
    pub fn forward(&self, f_v: Tensor<3>, f_g: Tensor<3>, phi: Tensor<3>) -> Tensor<3> {
        let [batch, tokens, _] = f_v.dims();
        let [_, _, time_width] = phi.dims();
        let phi = phi.expand([batch, tokens, time_width]);
        linear(&self.linear, Tensor::cat(vec![f_v, f_g, phi], 2))
    }
}

/// Average-pools one frame's token grid `pool`×`pool` (SPEC §3.2: history frames, 256 → 64
/// tokens with pool 2).
///
/// tokens: [batch, grid², D], row-major over the grid → [batch, (grid / pool)², D], row-major
pub fn history_pool(tokens: Tensor<3>, grid: usize, pool: usize) -> Tensor<3> {
    let [batch, count, width] = tokens.dims();
    assert_eq!(
        count,
        grid * grid,
        "history_pool: {count} tokens do not form a {grid}×{grid} grid"
    );
    assert!(
        pool > 0 && grid.is_multiple_of(pool),
        "history_pool: a {grid}×{grid} grid does not split into {pool}×{pool} cells"
    );
    let cells = grid / pool;
    tokens
        .reshape([batch, cells, pool, cells, pool, width]) // [b, cell row, dy, cell col, dx, D]
        .mean_dims(&[2, 4])
        .reshape([batch, cells * cells, width])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    fn values<const D: usize>(x: Tensor<D>) -> Vec<f32> {
        x.into_data().try_to_vec::<f32>().unwrap()
    }

    fn tiny() -> FusionConfig {
        FusionConfig {
            width: 8,
            time_width: 4,
        }
    }

    fn inputs(device: &Device) -> [Tensor<3>; 3] {
        let normal = Distribution::Normal(0.0, 1.0);
        [
            Tensor::random([2, 5, 8], normal, device),
            Tensor::random([2, 5, 8], normal, device),
            Tensor::random([2, 1, 4], normal, device),
        ]
    }

    #[test]
    fn fusion_returns_f_v_bit_for_bit_at_initialisation() {
        let device = Device::default();
        let fusion = tiny().init(&device);
        let [f_v, f_g, phi] = inputs(&device);
        let fused = fusion.forward(f_v.clone(), f_g, phi);
        assert_eq!(fused.into_data(), f_v.into_data());
    }

    #[test]
    fn fusion_at_paper_width_returns_f_v_bit_for_bit() {
        // The identity must survive a blocked matmul over 2D + D_t = 4352 inputs too.
        let device = Device::default();
        let fusion = FusionConfig {
            width: 2048,
            time_width: 256,
        }
        .init(&device);
        let normal = Distribution::Normal(0.0, 1.0);
        let f_v = Tensor::<3>::random([1, 16, 2048], normal, &device);
        let f_g = Tensor::<3>::random([1, 16, 2048], normal, &device);
        let phi = Tensor::<3>::random([1, 16, 256], normal, &device);
        let fused = fusion.forward(f_v.clone(), f_g, phi);
        assert_eq!(fused.into_data(), f_v.into_data());
    }

    #[test]
    fn fusion_reads_f_g_once_its_block_is_trained() {
        let device = Device::default();
        let mut fusion = tiny().init(&device);
        let weight = fusion.linear.weight.val();
        let geometry_block = Tensor::<2>::random([8, 8], Distribution::Normal(0.0, 0.1), &device);
        fusion.linear.weight =
            Param::from_tensor(weight.slice_assign([8..16, 0..8], geometry_block));
        let [f_v, f_g, phi] = inputs(&device);
        let with_g = values(fusion.forward(f_v.clone(), f_g.clone(), phi.clone()));
        let with_other_g = values(fusion.forward(f_v, f_g.mul_scalar(2.0), phi));
        let gap = with_g
            .iter()
            .zip(&with_other_g)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(gap > 1e-3, "f_4D ignores f_g (max gap {gap})");
    }

    #[test]
    fn per_frame_phi_broadcasts_over_the_frame_tokens() {
        let device = Device::default();
        let mut fusion = tiny().init(&device);
        fusion.linear.weight = Param::from_tensor(Tensor::random(
            [20, 8],
            Distribution::Normal(0.0, 0.1),
            &device,
        ));
        let [f_v, f_g, phi] = inputs(&device);
        let once = fusion.forward(f_v.clone(), f_g.clone(), phi.clone());
        let per_token = fusion.forward(f_v, f_g, phi.repeat_dim(1, 5));
        assert_eq!(once.into_data(), per_token.into_data());
    }

    #[test]
    fn parameter_count_matches_the_formula() {
        let config = tiny();
        let (d, dt) = (config.width, config.time_width);
        assert_eq!(
            config.init(&Device::default()).num_params(),
            (2 * d + dt) * d + d
        );
    }

    #[test]
    fn history_pool_averages_each_two_by_two_cell() {
        let device = Device::default();
        // A 4×4 grid, row-major, D = 2: token (r, c) = [4r + c, −(4r + c)].
        let grid: Vec<[f32; 2]> = (0..16).map(|i| [i as f32, -(i as f32)]).collect();
        let tokens = Tensor::<3>::from_data(TensorData::new(grid.concat(), [1, 16, 2]), &device);
        // Cell (0, 0) = tokens 0, 1, 4, 5; (0, 1) = 2, 3, 6, 7; (1, 0) = 8, 9, 12, 13; …
        let expected = [2.5f32, -2.5, 4.5, -4.5, 10.5, -10.5, 12.5, -12.5];
        let pooled = history_pool(tokens, 4, 2);
        assert_eq!(pooled.dims(), [1, 4, 2]);
        assert_eq!(values(pooled), expected);
    }

    #[test]
    fn history_pool_takes_the_paper_grid_to_64_tokens() {
        let device = Device::default();
        let tokens = Tensor::<3>::random([2, 256, 8], Distribution::Default, &device);
        assert_eq!(history_pool(tokens, 16, 2).dims(), [2, 64, 8]);
    }

    #[test]
    #[should_panic(expected = "do not form a 4×4 grid")]
    fn history_pool_rejects_a_token_count_off_the_grid() {
        let device = Device::default();
        history_pool(Tensor::<3>::zeros([1, 15, 2], &device), 4, 2);
    }

    #[test]
    fn observation_names_and_what_each_keeps() {
        let names: Vec<Observation> = serde_json::from_str(r#"["4d", "3d", "2d"]"#).unwrap();
        assert_eq!(
            names,
            [Observation::FourD, Observation::ThreeD, Observation::TwoD]
        );
        assert_eq!(
            serde_json::to_string(&Observation::ThreeD).unwrap(),
            r#""3d""#
        );
        assert_eq!(Observation::default(), Observation::FourD);
        let kept = |o: Observation| (o.frames(4), o.uses_geometry());
        assert_eq!(kept(Observation::FourD), (4, true));
        assert_eq!(kept(Observation::ThreeD), (1, true));
        assert_eq!(kept(Observation::TwoD), (1, false));
    }
}
