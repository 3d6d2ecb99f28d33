//! The checks serde cannot express, each with the reason for its bound, and the values they
//! resolve (the stage, its phases, the model).

use std::path::Path;

use stpi_losses::LossWeights;
use stpi_model::groups::Group;
use stpi_model::stpi::{SampleShape, StPiConfig};

use super::schema::{PhaseConfig, model_config, preset_config};
use super::{ConfigError, LoadedConfig};
use crate::memory;
use crate::stage::{Stage, StageNumber};

/// The largest learning rate accepted. Adam moves each parameter by about `lr` per step
/// whatever the gradient's scale (the update is `m̂ / √v̂`, of magnitude ≤ 1 in a steady
/// state), and this model's weights are initialised at scales of 0.02 to 1: a rate of 1 already
/// rewrites them in one step, so a larger one is a typo, not a schedule.
pub const MAX_LR: f64 = 1.0;

/// The largest weight decay accepted: decoupled decay multiplies each weight by
/// `1 − lr · weight_decay` per step, and with `lr ≤ MAX_LR` this bound keeps that factor in
/// [0, 1]; past it the factor goes negative and every step flips the weights' sign.
pub const MAX_WEIGHT_DECAY: f64 = 1.0;

/// One phase, resolved: what trains and what it is trained on.
#[derive(Clone, Debug, PartialEq)]
pub struct Phase {
    pub recipe: Stage,
    pub steps: u64,
    pub trainable: Vec<Group>,
    pub loss: LossWeights,
}

impl LoadedConfig {
    /// The stage, checked against the one asked for (the binary's `--stage`) when both are given.
    pub fn stage(&self, asked: Option<StageNumber>) -> Result<StageNumber, ConfigError> {
        let stage = self.config.stage;
        if let Some(asked) = asked
            && asked != stage
        {
            return Err(self.error(
                "stage",
                format!("the config is for stage {stage}, but stage {asked} was asked for"),
            ));
        }
        Ok(stage)
    }

    /// The resolved model sizes, validated, and small enough that a micro-batch of
    /// `data.batch_size` samples can fit on one device ([`crate::memory`]).
    pub fn model(&self) -> Result<StPiConfig, ConfigError> {
        let config = model_config(&self.config.model);
        config
            .validate()
            .map_err(|e| self.error("model", e.to_string()))?;
        self.check_memory(&config, memory::device_ceiling())?;
        Ok(config)
    }

    /// Refuses shapes whose micro-batch needs more than `ceiling` bytes even at its floor,
    /// blaming the field that, set back to its default (the preset's, or 1 sample), shrinks the
    /// floor most.
    fn check_memory(&self, config: &StPiConfig, ceiling: f64) -> Result<(), ConfigError> {
        let batch = self.config.data.batch_size;
        let floor = memory::micro_batch_floor(config, batch);
        if floor <= ceiling {
            return Ok(());
        }
        let m = &self.config.model;
        let preset = preset_config(m.preset).shape;
        type Reset = fn(&mut SampleShape, usize);
        let shape_fields: [(&str, Option<usize>, usize, Reset); 5] = [
            ("model.frames", m.frames, preset.frames, |s, v| s.frames = v),
            ("model.views", m.views, preset.views, |s, v| s.views = v),
            ("model.prompts", m.prompts, preset.prompts, |s, v| {
                s.prompts = v
            }),
            ("model.semantic", m.semantic, preset.semantic, |s, v| {
                s.semantic = v
            }),
            ("model.horizon", m.horizon, preset.horizon, |s, v| {
                s.horizon = v
            }),
        ];
        // Each candidate with the floor it would leave if set back to its default.
        let mut candidates = vec![(
            "data.batch_size",
            batch,
            memory::micro_batch_floor(config, 1),
        )];
        for (field, value, default, reset) in shape_fields {
            if let Some(value) = value {
                let mut smaller = config.clone();
                reset(&mut smaller.shape, default);
                candidates.push((field, value, memory::micro_batch_floor(&smaller, batch)));
            }
        }
        let (field, value, _) = candidates
            .into_iter()
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .expect("data.batch_size is always a candidate");
        Err(self.error(
            field,
            format!(
                "{value} makes one micro-batch of {batch} sample(s) need at least {} (its pixels \
                 and one layer's attention over the {}-frame, {}-view, {}-prompt sequence), \
                 more than one device holds ({})",
                memory::human(floor),
                config.shape.frames,
                config.shape.views,
                config.shape.prompts,
                memory::human(ceiling)
            ),
        ))
    }

    /// The phases with their trainable groups and loss weights resolved, checked against the
    /// stage and the rest of the config.
    pub fn phases(&self, stage: StageNumber) -> Result<Vec<Phase>, ConfigError> {
        let c = &self.config;
        if c.phases.is_empty() {
            return Err(self.error(
                "phases",
                format!(
                    "at least one [[phases]] table; stage {stage} runs {}",
                    stage
                        .recipes()
                        .iter()
                        .map(|r| r.code())
                        .collect::<Vec<_>>()
                        .join(" then ")
                ),
            ));
        }
        c.phases
            .iter()
            .enumerate()
            .map(|(i, p)| self.phase(stage, i, p))
            .collect()
    }

    /// Phase `i`, resolved.
    fn phase(&self, stage: StageNumber, i: usize, p: &PhaseConfig) -> Result<Phase, ConfigError> {
        let at = |field: &str| format!("phases[{i}].{field}");
        let recipe = Stage::parse(&p.recipe).map_err(|e| self.error(&at("recipe"), e))?;
        if !stage.recipes().contains(&recipe) {
            return Err(self.error(
                &at("recipe"),
                format!("recipe {recipe} is not part of stage {stage}"),
            ));
        }
        if p.steps == 0 {
            return Err(self.error(&at("steps"), "at least 1 step"));
        }
        let trainable = match &p.trainable {
            None => recipe.trainable().to_vec(),
            Some(names) => names
                .iter()
                .enumerate()
                .map(|(j, name)| {
                    name.parse::<Group>()
                        .map_err(|e| self.error(&format!("phases[{i}].trainable[{j}]"), e))
                })
                .collect::<Result<_, _>>()?,
        };
        if trainable.contains(&Group::LlmLora) && self.config.lora.is_none() {
            return Err(self.error(
                &at("trainable"),
                "the phase trains llm_lora, so the config needs a [lora] table (rank, alpha)",
            ));
        }
        let mut loss = recipe.loss_weights();
        let o = &p.loss;
        for (slot, value) in [
            (&mut loss.lm, o.lm),
            (&mut loss.spatial, o.spatial),
            (&mut loss.temporal, o.temporal),
            (&mut loss.vlm, o.vlm),
            (&mut loss.flow, o.flow),
        ] {
            if let Some(value) = value {
                *slot = value;
            }
        }
        if let Some(reduction) = o.reduction {
            loss.reduction = reduction;
        }
        let trainable = self.without_decomposition(i, recipe, p, trainable, &mut loss)?;
        loss.validate()
            .map_err(|e| self.error(&at("loss"), e.to_string()))?;
        let vlm = loss.vlm * (loss.lm + loss.spatial + loss.temporal);
        if vlm + loss.flow == 0.0 {
            return Err(self.error(&at("loss"), "at least one loss weighted above 0"));
        }
        Ok(Phase {
            recipe,
            steps: p.steps,
            trainable,
            loss,
        })
    }

    /// Under `model.decomposition = false` there are no prompts, captions or heads: only
    /// recipe 3 has a loss left (flow matching), its VLM terms cannot exist and are dropped
    /// (logged as absent), and so are the groups that have no parameters. A term asked for
    /// explicitly is an error rather than silently dropped.
    fn without_decomposition(
        &self,
        i: usize,
        recipe: Stage,
        p: &PhaseConfig,
        trainable: Vec<Group>,
        loss: &mut LossWeights,
    ) -> Result<Vec<Group>, ConfigError> {
        if self.config.model.decomposition != Some(false) {
            return Ok(trainable);
        }
        if recipe != Stage::RoboticFineTuning {
            return Err(self.error(
                &format!("phases[{i}].recipe"),
                format!(
                    "recipe {recipe} supervises only action prompts, which model.decomposition \
                     = false removes; this variant trains with recipe 3 (flow matching) alone"
                ),
            ));
        }
        let o = &p.loss;
        for (term, value) in [
            ("lm", o.lm),
            ("spatial", o.spatial),
            ("temporal", o.temporal),
        ] {
            if value.is_some_and(|v| v != 0.0) {
                return Err(self.error(
                    &format!("phases[{i}].loss.{term}"),
                    "0 or absent: model.decomposition = false has no captions, boxes or \
                     durations to supervise",
                ));
            }
        }
        (loss.lm, loss.spatial, loss.temporal) = (0.0, 0.0, 0.0);
        let absent = [
            Group::PromptsSemantic,
            Group::PromptsSpatial,
            Group::PromptsTemporal,
            Group::HeadsSpatial,
            Group::HeadsTemporal,
        ];
        Ok(trainable
            .into_iter()
            .filter(|g| !absent.contains(g))
            .collect())
    }

    /// Range checks that serde cannot express: the optimizer's, then the run's, then the data's
    /// (the data crate's own, which `stpi-data` applies too).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_optim()?;
        self.validate_run()?;
        self.tokenizer()?;
        if self.config.model.max_text_tokens == Some(0) {
            return Err(self.error(
                "model.max_text_tokens",
                "at least 1 token (for BOS), found 0",
            ));
        }
        let data = &self.config.data;
        data.validate()
            .and_then(|()| data.validate_state(self.config.model.state()))
            .map_err(|e| self.layers.locate(e))
    }

    fn validate_optim(&self) -> Result<(), ConfigError> {
        let o = &self.config.optim;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let rate = |v: f64| positive(v) && v <= MAX_LR;
        if !rate(o.lr) {
            return Err(self.error(
                "optim.lr",
                format!("a rate in (0, {MAX_LR}], found {:e}", o.lr),
            ));
        }
        for (name, beta) in [("optim.beta1", o.beta1), ("optim.beta2", o.beta2)] {
            if !(0.0..1.0).contains(&beta) {
                return Err(self.error(name, format!("a value in [0, 1), found {beta}")));
            }
        }
        if !positive(o.eps) {
            return Err(self.error("optim.eps", format!("a value > 0, found {}", o.eps)));
        }
        if !(0.0..=MAX_WEIGHT_DECAY).contains(&o.weight_decay) {
            return Err(self.error(
                "optim.weight_decay",
                format!(
                    "a value in [0, {MAX_WEIGHT_DECAY}] (each step scales weights by 1 − lr · \
                     weight_decay), found {}",
                    o.weight_decay
                ),
            ));
        }
        if let Some(clip) = o.clip_norm
            && !positive(clip)
        {
            return Err(self.error("optim.clip_norm", format!("a norm > 0, found {clip}")));
        }
        if o.accumulation == 0 {
            return Err(self.error("optim.accumulation", "at least 1 micro-batch"));
        }
        for (name, lr) in &o.group_lr {
            let field = format!("optim.group_lr.{name}");
            name.parse::<Group>().map_err(|e| self.error(&field, e))?;
            if !rate(*lr) {
                return Err(self.error(&field, format!("a rate in (0, {MAX_LR}], found {lr:e}")));
            }
        }
        Ok(())
    }

    /// Schedule, checkpoint retention, the non-finite policy, the EMA and LoRA.
    fn validate_run(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let s = &c.schedule;
        if !(0.0..=1.0).contains(&s.final_lr_ratio) {
            return Err(self.error(
                "schedule.final_lr_ratio",
                format!("a ratio in [0, 1], found {}", s.final_lr_ratio),
            ));
        }
        if c.checkpoint.keep_last == 0 {
            return Err(self.error(
                "checkpoint.keep_last",
                "at least 1 (the newest checkpoint is what a resumed run reads)",
            ));
        }
        let skip = &c.skip_nonfinite;
        if skip.max_consecutive == 0 {
            return Err(self.error(
                "skip_nonfinite.max_consecutive",
                "at least 1 (to skip nothing, leave skipping off)",
            ));
        }
        if skip.max_total == Some(0) {
            return Err(self.error(
                "skip_nonfinite.max_total",
                "at least 1 (to skip nothing, leave skipping off)",
            ));
        }
        if let Some(ema) = &c.ema
            && !(ema.decay > 0.0 && ema.decay < 1.0)
        {
            return Err(self.error(
                "ema.decay",
                format!(
                    "a decay in (0, 1) (openpi's π0.5 uses 0.99), found {}",
                    ema.decay
                ),
            ));
        }
        if let Some(lora) = &c.lora {
            lora.validate()
                .map_err(|e| self.error("lora", e.to_string()))?;
        }
        Ok(())
    }

    /// The tokenizer the token slots are cut with: optional for `stpi-data`, needed to train.
    pub fn tokenizer(&self) -> Result<&Path, ConfigError> {
        self.config.data.tokenizer.as_deref().ok_or_else(|| {
            self.error(
                "data.tokenizer",
                "PaliGemma's tokenizer.json (or one with the same special tokens), to cut the \
                 token slots with",
            )
        })
    }

    /// Every input path (tokenizer, datasets, statistics, pretrained weights) exists.
    pub fn check_inputs(&self) -> Result<(), ConfigError> {
        let mut inputs = self.config.data.inputs();
        for (i, p) in self.config.init.pretrained.iter().enumerate() {
            inputs.push((format!("init.pretrained[{i}].path"), p.path.clone()));
        }
        for (field, path) in inputs {
            if !path.exists() {
                return Err(self.error(&field, format!("{} does not exist", path.display())));
            }
        }
        Ok(())
    }
}
