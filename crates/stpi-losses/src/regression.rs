//! L_s and L_τ: L1 regression of the spatial and temporal heads (SPEC §3.6, §4).

use burn::tensor::{Bool, Tensor};

use crate::error::{LossError, expect_dims};
use crate::masked::masked_mean;
use crate::reduction::{Reduction, masked_item_sum};

/// Width of a spatial target: box centre and size, [cx, cy, cz, sx, sy, sz] in metres.
pub const SPATIAL_DIMS: usize = 6;

/// L_s: |pred − target| over the valid elements, by `reduction`: the mean over them, or each
/// box's L1 norm averaged over the boxes; 0 when none is valid. The mask is per element because
/// a point target (no size) masks the three size dims and a padded prompt masks all six.
///
/// pred, target, valid: `[batch, prompts, 6]`
pub fn spatial_l1(
    pred: Tensor<3>,
    target: Tensor<3>,
    valid: Tensor<3, Bool>,
    reduction: Reduction,
) -> Result<Tensor<1>, LossError> {
    let [batch, prompts, dims] = pred.dims();
    if dims != SPATIAL_DIMS {
        return Err(LossError::Shape {
            argument: "pred",
            expected: format!("[batch, prompts, {SPATIAL_DIMS}]"),
            found: pred.dims().to_vec(),
        });
    }
    let meaning = "[batch, prompts, 6] of pred";
    expect_dims("target", &target.dims(), &[batch, prompts, dims], meaning)?;
    expect_dims("valid", &valid.dims(), &[batch, prompts, dims], meaning)?;
    Ok(match reduction {
        Reduction::Mean => masked_mean(pred - target, valid, Tensor::abs),
        Reduction::Sum => {
            let boxes = [batch * prompts, dims];
            masked_item_sum(
                (pred - target).reshape(boxes),
                valid.reshape(boxes),
                Tensor::abs,
            )
        }
    })
}

/// L_τ: mean |pred − target| in seconds over the valid prompts; 0 when none is valid. A
/// duration is one number, so its L1 norm is its absolute error and both reductions agree.
///
/// pred, target, valid: `[batch, prompts]`
pub fn temporal_l1(
    pred: Tensor<2>,
    target: Tensor<2>,
    valid: Tensor<2, Bool>,
) -> Result<Tensor<1>, LossError> {
    let dims = pred.dims();
    let meaning = "[batch, prompts] of pred";
    expect_dims("target", &target.dims(), &dims, meaning)?;
    expect_dims("valid", &valid.dims(), &dims, meaning)?;
    Ok(masked_mean(pred - target, valid, Tensor::abs))
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;

    use super::*;

    #[test]
    fn spatial_mean_over_valid_dims_by_hand() {
        let device = Device::flex();
        let pred = Tensor::<3>::zeros([1, 2, 6], &device);
        // Prompt 1 is a full box (|error| sums to 21), prompt 2 a point target whose size dims
        // are masked (3 counted, the 9s ignored): 24 / 9.
        let target = Tensor::from_data(
            [[
                [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                [1.0, -1.0, 1.0, 9.0, 9.0, 9.0],
            ]],
            &device,
        );
        let valid = Tensor::from_data(
            [[[true; 6], [true, true, true, false, false, false]]],
            &device,
        );
        let loss = spatial_l1(pred, target, valid, Reduction::Mean).unwrap();
        assert!((loss.into_scalar::<f32>() - 24.0 / 9.0).abs() < 1e-6);
    }

    #[test]
    fn spatial_sum_is_each_box_l1_norm_averaged_over_boxes_by_hand() {
        let device = Device::flex();
        let pred = Tensor::<3>::zeros([1, 3, 6], &device);
        // Box 1: |error| sums to 21; box 2 a point target, 1 + 1 + 1 = 3 (sizes masked);
        // box 3 a padded prompt, not counted: (21 + 3) / 2.
        let target = Tensor::from_data(
            [[
                [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                [1.0, -1.0, 1.0, 9.0, 9.0, 9.0],
                [7.0; 6],
            ]],
            &device,
        );
        let valid = Tensor::from_data(
            [[
                [true; 6],
                [true, true, true, false, false, false],
                [false; 6],
            ]],
            &device,
        );
        let loss = spatial_l1(pred, target, valid, Reduction::Sum).unwrap();
        assert_eq!(loss.into_scalar::<f32>(), 12.0);
    }

    #[test]
    fn spatial_wants_six_dims() {
        let device = Device::flex();
        let box3 = Tensor::<3>::zeros([1, 2, 3], &device);
        let valid = Tensor::<3, Bool>::from_data([[[true; 3], [true; 3]]], &device);
        let error = spatial_l1(box3.clone(), box3, valid, Reduction::Mean).unwrap_err();
        assert_eq!(
            error.to_string(),
            "pred: expected shape [batch, prompts, 6], found [1, 2, 3]"
        );
    }

    #[test]
    fn temporal_mean_over_valid_prompts_by_hand() {
        let device = Device::flex();
        let pred = Tensor::<2>::from_data([[1.0, 4.0, 100.0]], &device);
        let target = Tensor::from_data([[2.0, 2.0, 0.0]], &device);
        let valid = Tensor::from_data([[true, true, false]], &device);
        let loss = temporal_l1(pred, target, valid).unwrap();
        assert_eq!(loss.into_scalar::<f32>(), 1.5);
    }

    #[test]
    fn temporal_shape_mismatch_is_an_error() {
        let device = Device::flex();
        let pred = Tensor::<2>::zeros([2, 3], &device);
        let target = Tensor::<2>::zeros([3, 2], &device);
        let valid = Tensor::<2, Bool>::from_data([[true; 3], [true; 3]], &device);
        let error = temporal_l1(pred, target, valid).unwrap_err();
        assert_eq!(
            error,
            LossError::Shape {
                argument: "target",
                expected: "[2, 3] ([batch, prompts] of pred)".into(),
                found: vec![3, 2],
            }
        );
    }
}
