use burn::tensor::{Bool, Tensor};

/// Σ loss(x) over the elements where `valid` is true, divided by how many there are; 0 when
/// there are none (the count is clamped to 1, so an empty mask never divides by zero).
///
/// Masked elements are zeroed *before* `loss` is applied. That is what makes the mask hide
/// them completely: `mask_fill`'s backward writes an exact 0 into their gradient, and whatever
/// they hold (a padded NaN target, a huge prediction) never reaches `loss` or the sum, so the
/// result is bit-identical whatever their value. `loss` must therefore map 0 to 0.
///
/// x, valid: same shape
pub(crate) fn masked_mean<const D: usize>(
    x: Tensor<D>,
    valid: Tensor<D, Bool>,
    loss: impl FnOnce(Tensor<D>) -> Tensor<D>,
) -> Tensor<1> {
    let count = valid.clone().float().sum();
    let x = x.mask_fill(valid.bool_not(), 0.0);
    loss(x).sum().div(count.clamp_min(1.0))
}
