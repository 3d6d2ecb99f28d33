//! L_AE and its training pair, in the paper's flow-matching convention (SPEC §3.8): τ = 0 is
//! noise, τ = 1 is data. openpi runs time the other way; the model, not the loss, bridges that.

use burn::tensor::{Bool, Tensor};

use crate::error::{LossError, expect_dims};
use crate::masked::masked_mean;
use crate::reduction::{Reduction, masked_item_sum};

/// Which of the (padded) action dims are real: one mask shared by the batch, or one per sample
/// when a batch mixes embodiments.
#[derive(Debug, Clone)]
pub enum ActionDimMask {
    /// `[action_dim]`
    Shared(Tensor<1, Bool>),
    /// `[batch, action_dim]`
    PerSample(Tensor<2, Bool>),
}

impl From<Tensor<1, Bool>> for ActionDimMask {
    fn from(mask: Tensor<1, Bool>) -> Self {
        Self::Shared(mask)
    }
}

impl From<Tensor<2, Bool>> for ActionDimMask {
    fn from(mask: Tensor<2, Bool>) -> Self {
        Self::PerSample(mask)
    }
}

/// L_AE: (v − u)² over the valid (step, dim) pairs, i.e. the steps inside the current sub-task
/// times the real action dims, by `reduction`: their mean, or each sample's squared L2 norm
/// averaged over the samples; 0 when there are none.
///
/// v, u: `[batch, horizon, action_dim]`, valid_steps: `[batch, horizon]`,
/// dims: `[action_dim]` or `[batch, action_dim]`
pub fn flow_matching_loss(
    v: Tensor<3>,
    u: Tensor<3>,
    valid_steps: Tensor<2, Bool>,
    dims: impl Into<ActionDimMask>,
    reduction: Reduction,
) -> Result<Tensor<1>, LossError> {
    let [batch, horizon, action_dim] = v.dims();
    expect_dims(
        "u",
        &u.dims(),
        &[batch, horizon, action_dim],
        "[batch, horizon, action_dim] of v",
    )?;
    expect_dims(
        "valid_steps",
        &valid_steps.dims(),
        &[batch, horizon],
        "[batch, horizon] of v",
    )?;
    // [batch or 1, 1, action_dim]
    let dims = match dims.into() {
        ActionDimMask::Shared(mask) => {
            expect_dims("dims", &mask.dims(), &[action_dim], "[action_dim] of v")?;
            mask.reshape([1, 1, action_dim])
        }
        ActionDimMask::PerSample(mask) => {
            expect_dims(
                "dims",
                &mask.dims(),
                &[batch, action_dim],
                "[batch, action_dim] of v",
            )?;
            mask.unsqueeze_dim::<3>(1)
        }
    };
    let shape = [batch, horizon, action_dim];
    let valid = valid_steps
        .unsqueeze_dim::<3>(2)
        .expand(shape)
        .bool_and(dims.expand(shape));
    Ok(match reduction {
        Reduction::Mean => masked_mean(v - u, valid, |diff| diff.square()),
        Reduction::Sum => {
            let chunks = [batch, horizon * action_dim];
            masked_item_sum((v - u).reshape(chunks), valid.reshape(chunks), |diff| {
                diff.square()
            })
        }
    })
}

/// The noisy actions the expert sees and the velocity it must predict.
#[derive(Debug, Clone)]
pub struct FlowPair {
    /// A^τ = τ·A* + (1 − τ)·ω: `[batch, horizon, action_dim]`
    pub noisy_actions: Tensor<3>,
    /// u = A* − ω, the same for every τ on the straight path: `[batch, horizon, action_dim]`
    pub velocity: Tensor<3>,
}

/// Builds the training pair for actions A*, noise ω ~ N(0, I) and one flow time per sample.
/// Written as τ·A* + (1 − τ)·ω rather than ω + τ·u so the endpoints are exact: τ = 1 gives A*
/// and τ = 0 gives ω bit for bit.
///
/// actions, noise: `[batch, horizon, action_dim]`, tau: `[batch]`
pub fn flow_pair(
    actions: Tensor<3>,
    noise: Tensor<3>,
    tau: Tensor<1>,
) -> Result<FlowPair, LossError> {
    let [batch, horizon, action_dim] = actions.dims();
    expect_dims(
        "noise",
        &noise.dims(),
        &[batch, horizon, action_dim],
        "[batch, horizon, action_dim] of actions",
    )?;
    expect_dims("tau", &tau.dims(), &[batch], "[batch] of actions")?;
    // [batch] -> [batch, 1, 1], broadcast over steps and dims
    let tau = tau.reshape([batch, 1, 1]);
    let velocity = actions.clone() - noise.clone();
    let noisy_actions = actions * tau.clone() + noise * tau.neg().add_scalar(1.0);
    Ok(FlowPair {
        noisy_actions,
        velocity,
    })
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;

    use super::*;

    /// v = 0 against u = [[1, 2], [3, 4]]: squared errors 1, 4, 9, 16.
    fn one_sample(device: &Device) -> (Tensor<3>, Tensor<3>) {
        let v = Tensor::zeros([1, 2, 2], device);
        let u = Tensor::from_data([[[1.0, 2.0], [3.0, 4.0]]], device);
        (v, u)
    }

    #[test]
    fn mean_over_valid_steps_and_dims_by_hand() {
        let device = Device::flex();
        let (v, u) = one_sample(&device);
        let first_step = Tensor::<2, Bool>::from_data([[true, false]], &device);

        let all_dims = Tensor::<1, Bool>::from_data([true, true], &device);
        let loss = flow_matching_loss(
            v.clone(),
            u.clone(),
            first_step.clone(),
            all_dims,
            Reduction::Mean,
        );
        assert_eq!(loss.unwrap().into_scalar::<f32>(), 2.5);

        let first_dim = Tensor::<2, Bool>::from_data([[true, false]], &device);
        let loss = flow_matching_loss(v.clone(), u.clone(), first_step, first_dim, Reduction::Mean);
        assert_eq!(loss.unwrap().into_scalar::<f32>(), 1.0);

        // Both steps, second dim only: (4 + 16) / 2.
        let both_steps = Tensor::<2, Bool>::from_data([[true, true]], &device);
        let second_dim = Tensor::<1, Bool>::from_data([false, true], &device);
        let loss = flow_matching_loss(v, u, both_steps, second_dim, Reduction::Mean);
        assert_eq!(loss.unwrap().into_scalar::<f32>(), 10.0);
    }

    #[test]
    fn sum_is_each_chunk_squared_norm_averaged_over_samples_by_hand() {
        let device = Device::flex();
        // Sample 0: v − u = [[1, 2], [3, 4]], both steps and dims valid: 1 + 4 + 9 + 16 = 30.
        // Sample 1: [[2, 2], [2, 2]] with only step 0 valid: 4 + 4 = 8. (30 + 8) / 2 = 19.
        let v = Tensor::<3>::zeros([2, 2, 2], &device);
        let u = Tensor::from_data(
            [[[1.0, 2.0], [3.0, 4.0]], [[2.0, 2.0], [2.0, 2.0]]],
            &device,
        );
        let steps = Tensor::<2, Bool>::from_data([[true, true], [true, false]], &device);
        let dims = Tensor::<1, Bool>::from_data([true, true], &device);
        let loss = flow_matching_loss(v.clone(), u.clone(), steps, dims.clone(), Reduction::Sum);
        assert_eq!(loss.unwrap().into_scalar::<f32>(), 19.0);
        // A sample with no valid step is not an item: only sample 0 counts.
        let steps = Tensor::<2, Bool>::from_data([[true, true], [false, false]], &device);
        let loss = flow_matching_loss(v, u, steps, dims, Reduction::Sum);
        assert_eq!(loss.unwrap().into_scalar::<f32>(), 30.0);
    }

    #[test]
    fn dim_mask_of_the_wrong_width_is_an_error() {
        let device = Device::flex();
        let (v, u) = one_sample(&device);
        let steps = Tensor::<2, Bool>::from_data([[true, true]], &device);
        let dims = Tensor::<1, Bool>::from_data([true, true, true], &device);
        let error = flow_matching_loss(v, u, steps, dims, Reduction::Mean).unwrap_err();
        assert_eq!(
            error.to_string(),
            "dims: expected shape [2] ([action_dim] of v), found [3]"
        );
    }

    #[test]
    fn pair_endpoints_are_exact() {
        let device = Device::flex();
        let actions = Tensor::<3>::from_data([[[0.3, -1.7]], [[2.9, 0.1]], [[-0.6, 5.5]]], &device);
        let noise = Tensor::<3>::from_data([[[1.1, 0.4]], [[-2.3, 0.9]], [[0.7, -0.2]]], &device);
        // Sample 0 is pure noise, sample 1 pure data, sample 2 halfway.
        let tau = Tensor::from_data([0.0, 1.0, 0.5], &device);
        let pair = flow_pair(actions.clone(), noise.clone(), tau).unwrap();
        let noisy = pair.noisy_actions.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(&noisy[0..2], &[1.1, 0.4]);
        assert_eq!(&noisy[2..4], &[2.9, 0.1]);
        assert!((noisy[4] - 0.05).abs() < 1e-6 && (noisy[5] - 2.65).abs() < 1e-6);
        let velocity = pair.velocity.into_data().try_to_vec::<f32>().unwrap();
        let expected = (actions - noise).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(velocity, expected);
    }

    #[test]
    fn pair_wants_one_time_per_sample() {
        let device = Device::flex();
        let actions = Tensor::<3>::zeros([2, 3, 4], &device);
        let tau = Tensor::from_data([0.5], &device);
        let error = flow_pair(actions.clone(), actions, tau).unwrap_err();
        assert_eq!(
            error.to_string(),
            "tau: expected shape [2] ([batch] of actions), found [1]"
        );
    }
}
