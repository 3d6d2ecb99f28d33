//! The weighted objective (SPEC §4): L_VLM = λ_L L_LM + λ_s L_s + λ_τ L_τ and
//! L = λ_1 L_VLM + λ_2 L_AE, with every term kept for logging.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::{LossError, expect_dims};
use crate::reduction::Reduction;

/// The λ of SPEC §4 and how the regression and flow terms reduce before they apply. The default
/// is the paper's full recipe (stage 3) on per-element means; earlier stages set the terms they
/// do not train to 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossWeights {
    /// λ_L, on the caption cross-entropy L_LM.
    pub lm: f32,
    /// λ_s, on the spatial L1 L_s.
    pub spatial: f32,
    /// λ_τ, on the temporal L1 L_τ.
    pub temporal: f32,
    /// λ_1, on L_VLM.
    pub vlm: f32,
    /// λ_2, on the flow-matching loss L_AE.
    pub flow: f32,
    /// Per-element means (openpi's) or the paper's norms for L_s and L_AE.
    pub reduction: Reduction,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            lm: 1.0,
            spatial: 5.0,
            temporal: 5.0,
            vlm: 1.0,
            flow: 10.0,
            reduction: Reduction::Mean,
        }
    }
}

impl LossWeights {
    /// Every weight finite and ≥ 0. A negative weight would train the model to increase a
    /// loss, and a non-finite one turns the total into NaN or ±inf.
    pub fn validate(&self) -> Result<(), LossError> {
        let named = [
            ("lm", self.lm),
            ("spatial", self.spatial),
            ("temporal", self.temporal),
            ("vlm", self.vlm),
            ("flow", self.flow),
        ];
        match named.iter().find(|(_, w)| !(w.is_finite() && *w >= 0.0)) {
            Some(&(name, value)) => Err(LossError::Weight { name, value }),
            None => Ok(()),
        }
    }
}

/// The unweighted losses a training step computed; a stage leaves out those it has no data or
/// head for. Each is a one-element tensor, as the loss functions return.
#[derive(Debug, Clone, Default)]
pub struct LossTerms {
    pub lm: Option<Tensor<1>>,
    pub spatial: Option<Tensor<1>>,
    pub temporal: Option<Tensor<1>>,
    pub flow: Option<Tensor<1>>,
}

/// The objective and its parts. `total` is what to call `backward` on; the parts are the
/// unweighted terms as given (also those weighted 0), and `vlm` is the weighted L_VLM, present
/// when one of its terms contributes. Tensors are `[1]`.
#[derive(Debug, Clone)]
pub struct LossBreakdown {
    pub total: Tensor<1>,
    pub lm: Option<Tensor<1>>,
    pub spatial: Option<Tensor<1>>,
    pub temporal: Option<Tensor<1>>,
    pub vlm: Option<Tensor<1>>,
    pub flow: Option<Tensor<1>>,
}

/// [`LossBreakdown`] read back to the host, for the step log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LossLog {
    pub total: f32,
    pub lm: Option<f32>,
    pub spatial: Option<f32>,
    pub temporal: Option<f32>,
    pub vlm: Option<f32>,
    pub flow: Option<f32>,
}

impl LossBreakdown {
    /// All values in one device read, so logging every step costs one synchronisation.
    pub fn to_log(&self) -> LossLog {
        let parts = [
            &self.lm,
            &self.spatial,
            &self.temporal,
            &self.vlm,
            &self.flow,
        ];
        // Detached first: the concatenation is for the host only, and tracked ops that never
        // reach `backward` would keep their part of the graph alive.
        let gathered = std::iter::once(&self.total)
            .chain(parts.iter().copied().flatten())
            .map(|tensor| tensor.clone().detach())
            .collect();
        let values: Vec<f32> = Tensor::cat(gathered, 0).into_data().iter().collect();
        // values = [total, then each present part in order]
        let mut present = values[1..].iter().copied();
        let [lm, spatial, temporal, vlm, flow] =
            parts.map(|part| part.as_ref().and_then(|_| present.next()));
        LossLog {
            total: values[0],
            lm,
            spatial,
            temporal,
            vlm,
            flow,
        }
    }
}

/// Combines the terms as L = λ_1 (λ_L L_LM + λ_s L_s + λ_τ L_τ) + λ_2 L_AE. A term that is
/// absent, or whose weight (or λ_1 for the VLM terms) is 0, is left out of the sum rather than
/// multiplied by 0, so a NaN in an unused term cannot leak into the total.
pub fn weighted_total(weights: &LossWeights, terms: LossTerms) -> Result<LossBreakdown, LossError> {
    weights.validate()?;
    for (argument, term) in [
        ("lm", &terms.lm),
        ("spatial", &terms.spatial),
        ("temporal", &terms.temporal),
        ("flow", &terms.flow),
    ] {
        if let Some(term) = term {
            expect_dims(argument, &term.dims(), &[1], "a scalar loss")?;
        }
    }
    let vlm = weighted_sum([
        (weights.lm, &terms.lm),
        (weights.spatial, &terms.spatial),
        (weights.temporal, &terms.temporal),
    ]);
    let total = weighted_sum([(weights.vlm, &vlm), (weights.flow, &terms.flow)])
        .ok_or(LossError::NoTerms)?;
    Ok(LossBreakdown {
        total,
        lm: terms.lm,
        spatial: terms.spatial,
        temporal: terms.temporal,
        vlm,
        flow: terms.flow,
    })
}

/// Σ weight·term over the present terms with a non-zero weight; `None` when there are none.
fn weighted_sum<const N: usize>(terms: [(f32, &Option<Tensor<1>>); N]) -> Option<Tensor<1>> {
    terms
        .into_iter()
        .filter(|(weight, _)| *weight != 0.0)
        .filter_map(|(weight, term)| term.clone().map(|term| term.mul_scalar(weight)))
        .reduce(|sum, term| sum + term)
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;

    use super::*;

    fn scalar(value: f32, device: &Device) -> Tensor<1> {
        Tensor::from_data([value], device)
    }

    #[test]
    fn paper_weights_combine_by_hand() {
        let device = Device::flex();
        let terms = LossTerms {
            lm: Some(scalar(2.0, &device)),
            spatial: Some(scalar(0.5, &device)),
            temporal: Some(scalar(0.25, &device)),
            flow: Some(scalar(0.125, &device)),
        };
        let log = weighted_total(&LossWeights::default(), terms)
            .unwrap()
            .to_log();
        // L_VLM = 2 + 5·0.5 + 5·0.25 = 5.75; L = 5.75 + 10·0.125 = 7.
        assert_eq!(
            log,
            LossLog {
                total: 7.0,
                lm: Some(2.0),
                spatial: Some(0.5),
                temporal: Some(0.25),
                vlm: Some(5.75),
                flow: Some(0.125),
            }
        );
    }

    #[test]
    fn absent_and_zero_weighted_terms_contribute_nothing() {
        let device = Device::flex();
        // Stage 1: spatial only; the flow term exists but is weighted 0 and is NaN.
        let weights = LossWeights {
            lm: 0.0,
            spatial: 1.0,
            temporal: 0.0,
            vlm: 1.0,
            flow: 0.0,
            reduction: Reduction::Mean,
        };
        let terms = LossTerms {
            spatial: Some(scalar(0.75, &device)),
            flow: Some(scalar(f32::NAN, &device)),
            ..LossTerms::default()
        };
        let log = weighted_total(&weights, terms).unwrap().to_log();
        assert_eq!(log.total, 0.75);
        assert_eq!(log.vlm, Some(0.75));
        assert_eq!((log.lm, log.temporal), (None, None));
        assert!(log.flow.is_some_and(f32::is_nan), "logged as given");
    }

    #[test]
    fn gradient_reaches_each_term_with_its_weight() {
        let device = Device::flex().autodiff();
        let leaf = |value| scalar(value, &device).require_grad();
        let (lm, spatial, temporal, flow) = (leaf(1.0), leaf(1.0), leaf(1.0), leaf(1.0));
        let terms = LossTerms {
            lm: Some(lm.clone()),
            spatial: Some(spatial.clone()),
            temporal: Some(temporal.clone()),
            flow: Some(flow.clone()),
        };
        let weights = LossWeights {
            vlm: 2.0,
            ..LossWeights::default()
        };
        let grads = weighted_total(&weights, terms).unwrap().total.backward();
        let grad = |t: &Tensor<1>| t.grad(&grads).unwrap().into_scalar::<f32>();
        assert_eq!(
            [grad(&lm), grad(&spatial), grad(&temporal), grad(&flow)],
            [2.0, 10.0, 10.0, 10.0]
        );
    }

    #[test]
    fn nothing_to_optimise_is_an_error() {
        let device = Device::flex();
        let only_lm = || LossTerms {
            lm: Some(scalar(1.0, &device)),
            ..LossTerms::default()
        };
        let no_lm = LossWeights {
            lm: 0.0,
            ..LossWeights::default()
        };
        assert_eq!(
            weighted_total(&no_lm, only_lm()).unwrap_err(),
            LossError::NoTerms
        );
        assert_eq!(
            weighted_total(&LossWeights::default(), LossTerms::default()).unwrap_err(),
            LossError::NoTerms
        );
        let no_vlm = LossWeights {
            vlm: 0.0,
            ..LossWeights::default()
        };
        assert_eq!(
            weighted_total(&no_vlm, only_lm()).unwrap_err(),
            LossError::NoTerms
        );
    }

    #[test]
    fn bad_weights_and_terms_are_errors() {
        let device = Device::flex();
        let terms = || LossTerms {
            flow: Some(scalar(1.0, &device)),
            ..LossTerms::default()
        };
        for (weights, name, value) in [
            (
                LossWeights {
                    temporal: -1.0,
                    ..LossWeights::default()
                },
                "temporal",
                -1.0,
            ),
            (
                LossWeights {
                    flow: f32::INFINITY,
                    ..LossWeights::default()
                },
                "flow",
                f32::INFINITY,
            ),
        ] {
            assert_eq!(
                weighted_total(&weights, terms()).unwrap_err(),
                LossError::Weight { name, value }
            );
        }
        let not_scalar = LossTerms {
            flow: Some(Tensor::from_data([1.0, 2.0], &device)),
            ..LossTerms::default()
        };
        let error = weighted_total(&LossWeights::default(), not_scalar).unwrap_err();
        assert_eq!(
            error.to_string(),
            "flow: expected shape [1] (a scalar loss), found [2]"
        );
    }

    #[test]
    fn weights_read_from_partial_config() {
        let weights: LossWeights = serde_json::from_str(r#"{"lm": 0.0, "flow": 2.5}"#).unwrap();
        assert_eq!(
            weights,
            LossWeights {
                lm: 0.0,
                flow: 2.5,
                ..LossWeights::default()
            }
        );
        assert!(serde_json::from_str::<LossWeights>(r#"{"lambda": 1.0}"#).is_err());
    }
}
