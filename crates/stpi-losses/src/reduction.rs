//! How a regression or flow term reduces over what one prediction holds.
//!
//! The paper writes L_s as the L1 norm of a box's error and L_AE as the squared L2 norm of a
//! chunk's velocity error, summed over their elements; openpi's π0.5, whose weights ST-π starts
//! from, takes the mean over the chunk's elements instead. The two differ by the element count
//! (6 box dims; H × action dims), so the λ that balance the terms differ too: the λ_s = 5 and
//! λ_2 = 10 of the shipped configs are the paper's, applied to per-element means (see the README's
//! "Losses" note for why).

use burn::tensor::{Bool, Tensor};
use serde::{Deserialize, Serialize};

/// `mean`: over every valid element. `sum`: each item's valid elements summed (the norm the
/// paper writes), then the mean over the items with any valid element.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reduction {
    #[default]
    Mean,
    Sum,
}

/// The [`Reduction::Sum`] of `loss(x)` for `x` viewed as `[items, elements]`: each item's sum over
/// its valid elements, averaged over the items that have one; 0 when none has. Masked elements
/// are zeroed before `loss`, as in [`crate::masked::masked_mean`].
pub(crate) fn masked_item_sum(
    x: Tensor<2>,
    valid: Tensor<2, Bool>,
    loss: impl FnOnce(Tensor<2>) -> Tensor<2>,
) -> Tensor<1> {
    let items = valid.clone().any_dim(1).float().sum();
    let x = x.mask_fill(valid.bool_not(), 0.0);
    loss(x).sum().div(items.clamp_min(1.0))
}
