//! L_LM: teacher-forced cross-entropy of the sub-task captions (SPEC §3.6, §4).

use burn::tensor::{Bool, Int, Tensor, activation::log_softmax};

use crate::error::{LossError, expect_dims};
use crate::masked::masked_mean;

/// Mean token cross-entropy over the valid caption tokens of the whole batch (every valid token
/// weighs the same, however the tokens are spread over samples); 0 when no token is valid.
///
/// `logits[b, i]` scores `targets[b, i]`: the caller has already aligned each position with
/// the token it predicts (SPEC §3.6). The log-softmax subtracts the row maximum, so large
/// logits do not overflow. Targets at masked positions may hold anything (a pad id, −100);
/// targets at valid positions must lie in `0..vocab`, which is not checked because that would
/// cost a device read every step. Masked positions get exactly zero gradient and leave the
/// value unchanged provided their logits are finite: their log-softmax row is still computed,
/// because zeroing the logits first would copy the whole `[batch, len, vocab]` tensor.
///
/// logits: `[batch, len, vocab]`, targets: `[batch, len]`, valid: `[batch, len]`
pub fn caption_cross_entropy(
    logits: Tensor<3>,
    targets: Tensor<2, Int>,
    valid: Tensor<2, Bool>,
) -> Result<Tensor<1>, LossError> {
    check_caption_shapes(&logits, &targets, &valid)?;
    let invalid = valid.clone().bool_not();
    // Masked targets may be out of range; send them to id 0 so the gather stays in bounds.
    let targets = targets.mask_fill(invalid, 0);
    let log_probs = log_softmax(logits, 2);
    // [batch, len, 1] -> [batch, len]
    let target_log_probs = log_probs
        .gather(2, targets.unsqueeze_dim(2))
        .squeeze_dim::<2>(2);
    Ok(masked_mean(target_log_probs, valid, Tensor::neg))
}

/// How many valid caption tokens a batch has and how many of them the logits' argmax predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TokenAccuracy {
    pub correct: usize,
    pub valid: usize,
}

impl TokenAccuracy {
    /// correct / valid, or 0 for a batch without valid tokens.
    pub fn ratio(&self) -> f32 {
        if self.valid == 0 {
            0.0
        } else {
            self.correct as f32 / self.valid as f32
        }
    }
}

/// Counts for logging: valid tokens and argmax == target among them. Reads two integers back
/// from the device, in one transfer.
///
/// logits: `[batch, len, vocab]`, targets: `[batch, len]`, valid: `[batch, len]`
pub fn caption_token_accuracy(
    logits: Tensor<3>,
    targets: Tensor<2, Int>,
    valid: Tensor<2, Bool>,
) -> Result<TokenAccuracy, LossError> {
    check_caption_shapes(&logits, &targets, &valid)?;
    // [batch, len, 1] -> [batch, len]
    let predicted = logits.argmax(2).squeeze_dim::<2>(2);
    let hits = predicted.equal(targets).bool_and(valid.clone());
    let counts: Vec<i64> = Tensor::cat(vec![hits.int().sum(), valid.int().sum()], 0)
        .into_data()
        .iter()
        .collect();
    Ok(TokenAccuracy {
        correct: counts[0] as usize,
        valid: counts[1] as usize,
    })
}

fn check_caption_shapes(
    logits: &Tensor<3>,
    targets: &Tensor<2, Int>,
    valid: &Tensor<2, Bool>,
) -> Result<(), LossError> {
    let [batch, len, vocab] = logits.dims();
    if vocab == 0 {
        return Err(LossError::Shape {
            argument: "logits",
            expected: "[batch, len, vocab] with vocab ≥ 1".into(),
            found: logits.dims().to_vec(),
        });
    }
    let meaning = "[batch, len] of logits";
    expect_dims("targets", &targets.dims(), &[batch, len], meaning)?;
    expect_dims("valid", &valid.dims(), &[batch, len], meaning)
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;

    use super::*;

    /// Token 1: uniform over 2 → ln 2. Token 2: logits [ln 3, 0], target 1 → p = 1/4 → ln 4.
    fn two_tokens(device: &Device) -> (Tensor<3>, Tensor<2, Int>) {
        let logits = Tensor::from_data([[[0.0, 0.0], [3.0f32.ln(), 0.0]]], device);
        let targets = Tensor::from_data([[0, 1]], device);
        (logits, targets)
    }

    #[test]
    fn mean_over_valid_tokens_by_hand() {
        let device = Device::flex();
        let (logits, targets) = two_tokens(&device);
        let both = Tensor::from_data([[true, true]], &device);
        let loss = caption_cross_entropy(logits.clone(), targets.clone(), both).unwrap();
        let expected = 1.5 * 2.0f32.ln();
        assert!((loss.into_scalar::<f32>() - expected).abs() < 1e-6);

        let first = Tensor::from_data([[true, false]], &device);
        let loss = caption_cross_entropy(logits, targets, first).unwrap();
        assert!((loss.into_scalar::<f32>() - 2.0f32.ln()).abs() < 1e-6);
    }

    #[test]
    fn no_valid_token_gives_zero() {
        let device = Device::flex();
        let (logits, targets) = two_tokens(&device);
        let none = Tensor::from_data([[false, false]], &device);
        let loss = caption_cross_entropy(logits, targets, none).unwrap();
        assert_eq!(loss.into_scalar::<f32>(), 0.0);
    }

    #[test]
    fn large_logits_stay_finite() {
        let device = Device::flex();
        // A naive exp would overflow f32 at 1000; the max-shifted log-softmax gives 0 and 2000.
        let logits = Tensor::from_data([[[1000.0, -1000.0], [1000.0, -1000.0]]], &device);
        let targets = Tensor::from_data([[0, 1]], &device);
        let valid = Tensor::from_data([[true, true]], &device);
        let loss = caption_cross_entropy(logits, targets, valid).unwrap();
        assert_eq!(loss.into_scalar::<f32>(), 1000.0);
    }

    #[test]
    fn accuracy_counts_valid_argmax_hits() {
        let device = Device::flex();
        // Argmaxes 1, 0, 2; targets 1, 2, 2; the third token is masked.
        let logits = Tensor::from_data(
            [[[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]],
            &device,
        );
        let targets = Tensor::from_data([[1, 2, 2]], &device);
        let valid = Tensor::from_data([[true, true, false]], &device);
        let accuracy = caption_token_accuracy(logits, targets, valid).unwrap();
        assert_eq!(
            accuracy,
            TokenAccuracy {
                correct: 1,
                valid: 2
            }
        );
        assert_eq!(accuracy.ratio(), 0.5);
        let empty = TokenAccuracy {
            correct: 0,
            valid: 0,
        };
        assert_eq!(empty.ratio(), 0.0);
    }

    #[test]
    fn shape_mismatch_is_an_error_naming_the_argument() {
        let device = Device::flex();
        let (logits, targets) = two_tokens(&device);
        let valid = Tensor::<2, Bool>::from_data([[true, true, true]], &device);
        let error = caption_cross_entropy(logits, targets, valid).unwrap_err();
        assert_eq!(
            error.to_string(),
            "valid: expected shape [1, 2] ([batch, len] of logits), found [1, 3]"
        );
    }
}
