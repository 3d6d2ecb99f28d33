use thiserror::Error;

/// Everything the losses can reject: inputs whose shapes do not fit together, and weights that
/// would turn the total into NaN. Data-dependent failures are errors, never panics, because the
/// shapes come from user datasets and configs.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LossError {
    #[error("{argument}: expected shape {expected}, found {found:?}")]
    Shape {
        argument: &'static str,
        expected: String,
        found: Vec<usize>,
    },
    #[error("loss weight `{name}` must be finite and non-negative, found {value}")]
    Weight { name: &'static str, value: f32 },
    #[error("no loss term contributes: every component is absent or weighted 0")]
    NoTerms,
}

/// `Ok` when `found == expected`; otherwise a [`LossError::Shape`] that shows the expected dims
/// with their meaning, e.g. `[2, 3] ([batch, len] of logits)`.
pub(crate) fn expect_dims(
    argument: &'static str,
    found: &[usize],
    expected: &[usize],
    meaning: &str,
) -> Result<(), LossError> {
    if found == expected {
        Ok(())
    } else {
        Err(LossError::Shape {
            argument,
            expected: format!("{expected:?} ({meaning})"),
            found: found.to_vec(),
        })
    }
}
