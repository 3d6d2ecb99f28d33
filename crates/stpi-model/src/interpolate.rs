//! Resampling a grid of position embeddings to another patch grid, as HF DINOv2 does when the
//! input resolution differs from the one the checkpoint was trained at (518 → 224 for ST-π).
//!
//! HF calls `F.interpolate(size=(h, w), mode="bicubic", align_corners=False, antialias=True)`
//! in f32. `antialias=True` selects PyTorch's separable, PIL-style kernel rather than plain
//! bicubic, even when upsampling: Keys' cubic with a = −0.5 (plain bicubic uses −0.75), taps
//! that fall outside the grid dropped and the rest renormalised (plain bicubic clamps them to the
//! edge), and, when downsampling, the kernel stretched by the scale factor. Separable means the
//! result is one weight matrix per axis; they are computed on the host and applied with two
//! matmuls, so the output stays differentiable in the embeddings.

use burn::tensor::{DType, Device, FloatDType, Tensor, TensorData};

/// Keys' cubic convolution kernel with a = −0.5.
fn cubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A
    } else {
        0.0
    }
}

/// The 1-D resampling matrix from `input` to `output` samples, row-major [output, input].
fn weights(input: usize, output: usize) -> Vec<f32> {
    let scale = input as f64 / output as f64;
    let stretch = scale.max(1.0);
    let support = 2.0 * stretch;
    let mut matrix = vec![0.0; output * input];
    for (i, row) in matrix.chunks_exact_mut(input).enumerate() {
        let center = scale * (i as f64 + 0.5);
        // `as` truncates toward zero like ATen's `static_cast<int64_t>`, which picks the first
        // and one-past-last tap; truncation, not flooring, decides the window at the left edge.
        let first = ((center - support + 0.5) as i64).max(0) as usize;
        let end = ((center + support + 0.5) as i64).min(input as i64) as usize;
        let taps: Vec<f64> = (first..end)
            .map(|j| cubic((j as f64 - center + 0.5) / stretch))
            .collect();
        let total: f64 = taps.iter().sum();
        for (j, tap) in (first..end).zip(taps) {
            row[j] = (tap / total) as f32;
        }
    }
    matrix
}

fn weight_tensor(input: usize, output: usize, device: &Device) -> Tensor<2> {
    let data = TensorData::new(weights(input, output), [output, input]);
    Tensor::from_data(data, (device, DType::F32))
}

/// Resamples a grid of embeddings with PyTorch's antialiased bicubic interpolation
/// (`align_corners=False`, output size given explicitly). Computed in f32 whatever the input
/// dtype, as HF does, and returned in the input's dtype.
///
/// pos: [1, in_h, in_w, width] → [1, out_h, out_w, width]
pub fn bicubic_antialiased(pos: Tensor<4>, [out_h, out_w]: [usize; 2]) -> Tensor<4> {
    let [one, in_h, in_w, width] = pos.dims();
    assert_eq!(one, 1, "position grids are resampled one at a time");
    let dtype = pos.dtype();
    let device = pos.device();
    let rows = weight_tensor(in_h, out_h, &device); // [out_h, in_h]
    let cols = weight_tensor(in_w, out_w, &device); // [out_w, in_w]
    let x = pos.cast(FloatDType::F32).reshape([in_h, in_w * width]);
    let x = rows.matmul(x).reshape([out_h, in_w, width]);
    let x = x.swap_dims(0, 1).reshape([in_w, out_h * width]);
    let x = cols.matmul(x).reshape([out_w, out_h, width]); // [out_w, out_h, width]
    x.swap_dims(0, 1)
        .reshape([1, out_h, out_w, width])
        .cast(dtype)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The test grid: `sin(0.3 + 0.7 i + 1.1 j + 0.5 c)` at row i, column j, channel c.
    fn grid(h: usize, w: usize, c: usize, device: &Device) -> Tensor<4> {
        let values: Vec<f32> = (0..h)
            .flat_map(|i| (0..w).flat_map(move |j| (0..c).map(move |k| (i, j, k))))
            .map(|(i, j, k)| (0.3 + 0.7 * i as f64 + 1.1 * j as f64 + 0.5 * k as f64).sin() as f32)
            .collect();
        Tensor::from_data(TensorData::new(values, [1, h, w, c]), device)
    }

    fn assert_close(actual: Tensor<4>, expected: &[f32], tolerance: f32) {
        let actual = actual.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(actual.len(), expected.len());
        for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
            assert!((a - e).abs() <= tolerance, "element {i}: {a} vs torch {e}");
        }
    }

    // Expected values from torch 2.9.1 (the parity venv):
    //
    //   import math, torch
    //   import torch.nn.functional as F
    //   def grid(h, w, c):
    //       return torch.tensor([[[math.sin(0.3 + 0.7 * i + 1.1 * j + 0.5 * k) for k in range(c)]
    //                             for j in range(w)] for i in range(h)], dtype=torch.float32)
    //   for (h0, w0, h, w) in [(2, 2, 3, 4), (5, 5, 2, 3)]:
    //       x = grid(h0, w0, 2).permute(2, 0, 1).unsqueeze(0)
    //       y = F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False, antialias=True)
    //       print([f"{v:.7}" for v in y[0].permute(1, 2, 0).flatten().tolist()])

    #[test]
    fn upsampling_matches_torch() {
        let device = Device::default();
        let expected = [
            0.1948475, 0.674598, 0.4116224, 0.7560385, 0.841472, 0.9175295, 1.058247, 0.99897,
            0.5370985, 0.8685895, 0.642204, 0.8312169, 0.8506211, 0.7571095, 0.9557266, 0.7197368,
            0.8793495, 1.062581, 0.8727859, 0.9063952, 0.8597703, 0.5966894, 0.8532065, 0.4405035,
        ];
        assert_close(
            bicubic_antialiased(grid(2, 2, 2, &device), [3, 4]),
            &expected,
            2e-6,
        );
    }

    #[test]
    fn downsampling_matches_torch() {
        let device = Device::default();
        let expected = [
            0.7941414, 0.7699659, 0.01347106, -0.3493015, -0.799081, -0.6418787, 0.1667928,
            -0.2329634, -0.7528716, -0.6737426, 0.1092815, 0.4800215,
        ];
        assert_close(
            bicubic_antialiased(grid(5, 5, 2, &device), [2, 3]),
            &expected,
            2e-6,
        );
    }

    #[test]
    fn same_size_is_the_identity() {
        let device = Device::default();
        let pos = grid(3, 4, 2, &device);
        let expected = pos.clone().into_data().try_to_vec::<f32>().unwrap();
        assert_close(bicubic_antialiased(pos, [3, 4]), &expected, 0.0);
    }

    #[test]
    fn every_row_of_weights_sums_to_one() {
        for (input, output) in [(37, 16), (16, 37), (5, 2), (2, 3), (1, 4)] {
            for row in weights(input, output).chunks_exact(input) {
                let sum: f32 = row.iter().sum();
                assert!(
                    (sum - 1.0).abs() < 1e-6,
                    "{input} → {output}: row sums to {sum}"
                );
            }
        }
    }
}
