//! The paper's three-stage recipe (SPEC §6) as data: which parameter groups each stage and
//! phase trains. Everything not listed is frozen. A stage as a config or `--stage` names it
//! ([`StageNumber`]) runs one recipe row ([`Stage`]), or two for stage 2.

use std::fmt;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use stpi_losses::{LossWeights, Reduction};
use stpi_model::groups::Group;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// 1: representation alignment on the ScanNet series.
    RepresentationAlignment,
    /// 2a: behaviour planning on DROID-ST (captions and spatial prompts).
    BehaviourPlanning,
    /// 2b: behaviour planning with the temporal prompts and head.
    TemporalPlanning,
    /// 3: robotic fine-tuning of the action expert.
    RoboticFineTuning,
}

impl Stage {
    /// Parses a phase's `recipe`: 1, 2a, 2b or 3.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "1" => Ok(Stage::RepresentationAlignment),
            "2a" => Ok(Stage::BehaviourPlanning),
            "2b" => Ok(Stage::TemporalPlanning),
            "3" => Ok(Stage::RoboticFineTuning),
            other => Err(format!("unknown recipe `{other}`; expected 1, 2a, 2b or 3")),
        }
    }

    /// The name `parse` reads.
    pub fn code(self) -> &'static str {
        match self {
            Stage::RepresentationAlignment => "1",
            Stage::BehaviourPlanning => "2a",
            Stage::TemporalPlanning => "2b",
            Stage::RoboticFineTuning => "3",
        }
    }

    /// The λ of SPEC §6; a term the stage does not train is 0, so it is not even computed.
    pub fn loss_weights(self) -> LossWeights {
        let vlm = |lm, spatial, temporal| LossWeights {
            lm,
            spatial,
            temporal,
            vlm: 1.0,
            flow: 0.0,
            reduction: Reduction::Mean,
        };
        match self {
            Stage::RepresentationAlignment => vlm(0.0, 1.0, 0.0),
            Stage::BehaviourPlanning => vlm(1.0, 5.0, 0.0),
            Stage::TemporalPlanning => vlm(1.0, 5.0, 5.0),
            Stage::RoboticFineTuning => LossWeights {
                flow: 10.0,
                ..vlm(1.0, 5.0, 5.0)
            },
        }
    }

    pub fn trainable(self) -> &'static [Group] {
        use Group::*;
        match self {
            Stage::RepresentationAlignment => &[
                GeometryAdapter,
                Fusion,
                TimeEncoder,
                PromptsSpatial,
                HeadsSpatial,
            ],
            Stage::BehaviourPlanning => &[LlmLora, PromptsSemantic, PromptsSpatial, HeadsSpatial],
            Stage::TemporalPlanning => &[
                LlmLora,
                PromptsSemantic,
                PromptsSpatial,
                HeadsSpatial,
                TimeEncoder,
                PromptsTemporal,
                HeadsTemporal,
            ],
            Stage::RoboticFineTuning => &[LlmLora, Expert, ActionIo, HeadsSpatial, HeadsTemporal],
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Stage::RepresentationAlignment => "1 (representation alignment)",
            Stage::BehaviourPlanning => "2a (behaviour planning)",
            Stage::TemporalPlanning => "2b (temporal planning)",
            Stage::RoboticFineTuning => "3 (robotic fine-tuning)",
        })
    }
}

/// A stage as the config's `stage`, `--stage` and `trainer.json` name it: `"1"`, `"2"` or `"3"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageNumber {
    One,
    Two,
    Three,
}

impl StageNumber {
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "1" => Ok(StageNumber::One),
            "2" => Ok(StageNumber::Two),
            "3" => Ok(StageNumber::Three),
            other => Err(format!("unknown stage `{other}`; expected 1, 2 or 3")),
        }
    }

    /// The recipe rows of SPEC §6 a stage's phases may follow.
    pub fn recipes(self) -> &'static [Stage] {
        match self {
            StageNumber::One => &[Stage::RepresentationAlignment],
            StageNumber::Two => &[Stage::BehaviourPlanning, Stage::TemporalPlanning],
            StageNumber::Three => &[Stage::RoboticFineTuning],
        }
    }
}

impl fmt::Display for StageNumber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StageNumber::One => "1",
            StageNumber::Two => "2",
            StageNumber::Three => "3",
        })
    }
}

impl Serialize for StageNumber {
    fn serialize<S: Serializer>(&self, out: S) -> Result<S::Ok, S::Error> {
        out.collect_str(self)
    }
}

/// Reads `"2"`, and also a bare `2`, which TOML users write as often.
impl<'de> Deserialize<'de> for StageNumber {
    fn deserialize<D: Deserializer<'de>>(input: D) -> Result<Self, D::Error> {
        struct Text;
        impl serde::de::Visitor<'_> for Text {
            type Value = StageNumber;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("the stage: \"1\", \"2\" or \"3\"")
            }
            fn visit_str<E: serde::de::Error>(self, text: &str) -> Result<StageNumber, E> {
                StageNumber::parse(text).map_err(E::custom)
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<StageNumber, E> {
                self.visit_str(&n.to_string())
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<StageNumber, E> {
                self.visit_str(&n.to_string())
            }
        }
        input.deserialize_any(Text)
    }
}
