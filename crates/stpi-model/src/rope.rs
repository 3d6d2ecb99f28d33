//! Rotary position embedding in the split-half (`rotate_half`) layout of HF Gemma and openpi,
//! driven by explicit position ids so that block-wise layouts (SPEC §3.5) can share positions.

use burn::tensor::{Int, Tensor};

/// cos/sin tables for the given positions, each [batch, 1, seq, head_dim].
///
/// positions: [batch, seq]
pub fn rope_tables(positions: Tensor<2, Int>, head_dim: usize, theta: f64) -> RopeTables {
    let device = positions.device();
    let half = head_dim / 2;
    let inv_freq: Vec<f32> = (0..half)
        .map(|i| (1.0 / theta.powf((2 * i) as f64 / head_dim as f64)) as f32)
        .collect();
    let inv_freq = Tensor::<1>::from_floats(inv_freq.as_slice(), &device).reshape([1, 1, half]);
    let angles = positions.float().unsqueeze_dim::<3>(2) * inv_freq; // [b, s, half]
    let angles = Tensor::cat(vec![angles.clone(), angles], 2).unsqueeze_dim::<4>(1);
    RopeTables {
        cos: angles.clone().cos(),
        sin: angles.sin(),
    }
}

/// Precomputed rotation for one sequence layout, shared by every layer.
#[derive(Clone, Debug)]
pub struct RopeTables {
    cos: Tensor<4>,
    sin: Tensor<4>,
}

impl RopeTables {
    /// The (cos, sin) tables, each [batch, 1, seq, head_dim].
    pub fn parts(&self) -> (Tensor<4>, Tensor<4>) {
        (self.cos.clone(), self.sin.clone())
    }

    /// x: [batch, heads, seq, head_dim] → same shape, rotated.
    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        stpi_kernels::rope(x, self.cos.clone(), self.sin.clone())
    }
}
