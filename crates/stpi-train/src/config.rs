//! The training config file (TOML), typed. A file may `include` another (a path relative to
//! itself) and override any of its fields: tables merge key by key, everything else (numbers,
//! strings, arrays such as `[[phases]]` or `[[data.sources]]`) is replaced whole. Paths are
//! relative to the file that sets them.
//!
//! Unknown keys are errors, and every error names the file, the line (when the key exists) and
//! the field, e.g. `configs/smoke/stage1.toml:14: field \`optim.lr\`: expected a float`.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use stpi_data::config::SourceConfig;
use stpi_losses::LossWeights;
use stpi_model::dual_generator::Generators;
use stpi_model::fusion::Observation;
use stpi_model::groups::Group;
use stpi_model::lora::LoraConfig;
use stpi_model::prompts::PromptMask;
use stpi_model::stpi::{SampleShape, StPiConfig};

use crate::memory;
use crate::stage::Stage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// `1`, `2` or `3` (SPEC §6); stage 2 runs its phases 2a and 2b in order.
    pub stage: String,
    /// Seeds the model initialisation, the data order, the flow times and the noise.
    #[serde(default)]
    pub seed: u64,
    /// Where checkpoints and metrics go (relative to the working directory); `--run-dir`
    /// overrides it. Default: `runs/<config file stem>`.
    #[serde(default)]
    pub run_dir: Option<PathBuf>,
    pub model: ModelConfig,
    /// LoRA on the VLM's projections; required when a phase trains `llm_lora`.
    #[serde(default)]
    pub lora: Option<LoraConfig>,
    pub data: DataConfig,
    /// The stage's phases, run in order: one for stages 1 and 3, 2a then 2b for stage 2.
    pub phases: Vec<PhaseConfig>,
    pub optim: OptimConfig,
    #[serde(default)]
    pub schedule: ScheduleConfig,
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    #[serde(default)]
    pub init: InitConfig,
    #[serde(default)]
    pub skip_nonfinite: SkipConfig,
}

/// The model: a named preset, with the paper's ablation switches on top.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// `paper` (SigLIP So400m, DINOv2-L, Gemma-2B, Gemma-300M) or `tiny` (CPU smoke runs).
    pub preset: Preset,
    pub prompt_mask: Option<PromptMask>,
    pub observation: Option<Observation>,
    pub generators: Option<Generators>,
    /// K, prompts planned at once.
    pub prompts: Option<usize>,
    /// W, frames in the observation window.
    pub frames: Option<usize>,
    /// V, camera views per frame.
    pub views: Option<usize>,
    /// M, semantic queries per prompt.
    pub semantic: Option<usize>,
    /// H, action steps per chunk.
    pub horizon: Option<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Paper,
    Tiny,
}

/// Where samples come from. W, V, K, H, the action width and the image size are the model's
/// (`[model]`), so data and model cannot disagree.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// PaliGemma's `tokenizer.json` (or one with the same special tokens).
    pub tokenizer: PathBuf,
    /// Samples per micro-batch; the optimizer sees `batch_size × optim.accumulation`.
    pub batch_size: usize,
    /// Frames between consecutive window frames.
    #[serde(default = "one")]
    pub stride: usize,
    #[serde(default = "two")]
    pub workers: usize,
    #[serde(default = "four")]
    pub prefetch: usize,
    #[serde(default)]
    pub normalization: Normalization,
    /// `norm_stats.json` from `stpi-data stats`; computed from the episode sources at start
    /// when absent.
    #[serde(default)]
    pub norm_stats: Option<PathBuf>,
    pub sources: Vec<SourceConfig>,
}

fn one() -> usize {
    1
}
fn two() -> usize {
    2
}
fn four() -> usize {
    4
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Normalization {
    /// π0.5: q01/q99 → [−1, 1].
    #[default]
    Quantile,
    Zscore,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseConfig {
    /// The recipe row of SPEC §6 this phase follows: `1`, `2a`, `2b` or `3`.
    pub recipe: String,
    /// Optimizer steps in this phase.
    pub steps: u64,
    /// Parameter groups to train instead of the recipe's (names as in `--dry-run`).
    #[serde(default)]
    pub trainable: Option<Vec<String>>,
    /// Loss weights over the recipe's (SPEC §6 λ).
    #[serde(default)]
    pub loss: LossOverride,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossOverride {
    pub lm: Option<f32>,
    pub spatial: Option<f32>,
    pub temporal: Option<f32>,
    pub vlm: Option<f32>,
    pub flow: Option<f32>,
}

/// AdamW with decoupled weight decay (PyTorch's `torch.optim.AdamW`), global-norm clipping.
///
/// Bounds ([`LoadedConfig::validate`]): `0 < lr ≤` [`MAX_LR`] (also per group), betas in
/// [0, 1), `eps > 0`, `0 ≤ weight_decay ≤` [`MAX_WEIGHT_DECAY`], `clip_norm > 0`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Peak learning rate.
    pub lr: f64,
    #[serde(default = "beta1")]
    pub beta1: f64,
    #[serde(default = "beta2")]
    pub beta2: f64,
    #[serde(default = "eps")]
    pub eps: f64,
    #[serde(default = "weight_decay")]
    pub weight_decay: f64,
    /// Global gradient-norm bound over every trainable parameter; none turns clipping off.
    #[serde(default = "clip_norm")]
    pub clip_norm: Option<f64>,
    /// Micro-batches per optimizer step.
    #[serde(default = "accumulation")]
    pub accumulation: usize,
    /// Peak learning rate per parameter group, where it differs from `lr`.
    #[serde(default)]
    pub group_lr: BTreeMap<String, f64>,
}

/// The largest learning rate accepted. Adam moves each parameter by about `lr` per step
/// whatever the gradient's scale (the update is `m̂ / √v̂`, of magnitude ≤ 1 in a steady
/// state), and this model's weights are initialised at scales of 0.02 to 1: a rate of 1 already
/// rewrites them in one step, so a larger one is a typo, not a schedule.
pub const MAX_LR: f64 = 1.0;

/// The largest weight decay accepted: decoupled decay multiplies each weight by
/// `1 − lr · weight_decay` per step, and with `lr ≤ MAX_LR` this bound keeps that factor in
/// [0, 1]; past it the factor goes negative and every step flips the weights' sign.
pub const MAX_WEIGHT_DECAY: f64 = 1.0;

fn beta1() -> f64 {
    0.9
}
fn beta2() -> f64 {
    0.95
}
fn eps() -> f64 {
    1e-8
}
fn weight_decay() -> f64 {
    1e-10
}
fn clip_norm() -> Option<f64> {
    Some(1.0)
}
fn accumulation() -> usize {
    1
}

/// Linear warmup, then cosine decay to `final_lr_ratio × lr` over the stage's steps.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    pub warmup_steps: u64,
    pub final_lr_ratio: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            warmup_steps: 0,
            final_lr_ratio: 0.1,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Save every this many steps (0: only at the end and on Ctrl-C).
    pub every: u64,
    /// Checkpoints kept, newest first…
    pub keep_last: usize,
    /// …plus every one whose step is a multiple of this (0: none).
    pub keep_every: u64,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig {
            every: 0,
            keep_last: 3,
            keep_every: 0,
        }
    }
}

/// How far `--skip-nonfinite` goes. One batch with a non-finite loss or gradient is a data
/// problem worth skipping; steps that keep failing mean the run has diverged, and skipping them
/// all would end a "successful" run that learned nothing. Past either limit the run stops
/// without saving.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SkipConfig {
    /// Non-finite steps in a row that may be skipped.
    pub max_consecutive: u64,
    /// Non-finite steps of the stage that may be skipped, counting those before a resume.
    /// Default: 1% of the stage's steps, at least 1.
    pub max_total: Option<u64>,
}

impl Default for SkipConfig {
    fn default() -> Self {
        SkipConfig {
            max_consecutive: 3,
            max_total: None,
        }
    }
}

impl SkipConfig {
    pub fn max_total_for(&self, stage_steps: u64) -> u64 {
        self.max_total.unwrap_or((stage_steps / 100).max(1))
    }
}

/// Weights the stage starts from, before `--init-from`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitConfig {
    /// Published checkpoints imported into the model (stage 1), in order.
    pub pretrained: Vec<Pretrained>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pretrained {
    /// `paligemma`, `pi05`, `dinov2` or `vggt` (see `stpi-convert --help`).
    pub layout: String,
    /// A `.safetensors` file, a sharded index or a folder holding one.
    pub path: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: {message}", path.display())]
    Read { path: PathBuf, message: String },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}{}: field `{field}`: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Field {
        path: PathBuf,
        line: Option<usize>,
        field: String,
        message: String,
    },
}

/// A loaded config with the files it came from, so later checks can point at a line.
#[derive(Clone, Debug)]
pub struct LoadedConfig {
    pub config: TrainConfig,
    /// The named file first, then what it includes, in order.
    files: Vec<(PathBuf, String)>,
}

/// One step of a field path: a key or an array index.
#[derive(Clone, Debug, PartialEq)]
pub enum Key {
    Name(String),
    Index(usize),
}

/// A dotted field path such as `data.sources[1].path`.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FieldPath(pub Vec<Key>);

impl FieldPath {
    pub fn parse(text: &str) -> Self {
        let mut keys = Vec::new();
        for part in text.split('.') {
            let mut rest = part;
            if let Some(open) = rest.find('[') {
                keys.push(Key::Name(rest[..open].to_string()));
                rest = &rest[open..];
                while let Some(stripped) = rest.strip_prefix('[') {
                    let close = stripped.find(']').unwrap_or(stripped.len());
                    if let Ok(i) = stripped[..close].parse() {
                        keys.push(Key::Index(i));
                    }
                    rest = stripped.get(close + 1..).unwrap_or("");
                }
            } else if !rest.is_empty() {
                keys.push(Key::Name(rest.to_string()));
            }
        }
        FieldPath(keys)
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, key) in self.0.iter().enumerate() {
            match key {
                Key::Name(name) if i == 0 => write!(f, "{name}")?,
                Key::Name(name) => write!(f, ".{name}")?,
                Key::Index(index) => write!(f, "[{index}]")?,
            }
        }
        Ok(())
    }
}

/// Path-valued fields, resolved against the folder of the file that sets them.
const PATH_FIELDS: [&[&str]; 5] = [
    &["data", "tokenizer"],
    &["data", "norm_stats"],
    &["data", "sources", "*", "path"],
    &["data", "sources", "*", "sidecar"],
    &["init", "pretrained", "*", "path"],
];

impl LoadedConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut files: Vec<(PathBuf, String)> = Vec::new();
        let mut layers = Vec::new();
        let mut next = Some(path.to_path_buf());
        while let Some(file) = next.take() {
            if files.iter().any(|(seen, _)| same_file(seen, &file)) {
                let (including, text) = files.last().expect("a file includes this one");
                return Err(ConfigError::Field {
                    path: including.clone(),
                    line: locate(text, &FieldPath::parse("include")).map(|(l, _)| l),
                    field: "include".into(),
                    message: format!("{} is already included (a cycle)", file.display()),
                });
            }
            let text = std::fs::read_to_string(&file).map_err(|e| match files.last() {
                None => ConfigError::Read {
                    path: file.clone(),
                    message: e.to_string(),
                },
                Some((including, text)) => ConfigError::Field {
                    path: including.clone(),
                    line: locate(text, &FieldPath::parse("include")).map(|(l, _)| l),
                    field: "include".into(),
                    message: format!("cannot read {}: {e}", file.display()),
                },
            })?;
            let mut table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Parse {
                path: file.clone(),
                line: e.span().map_or(0, |s| line_of(&text, s.start)),
                message: e.message().to_string(),
            })?;
            let base = file.parent().unwrap_or(Path::new("")).to_path_buf();
            for field in PATH_FIELDS {
                resolve_path_field(&mut table, field, &base);
            }
            match table.remove("include") {
                None => {}
                Some(toml::Value::String(included)) => next = Some(base.join(included)),
                Some(other) => {
                    return Err(ConfigError::Field {
                        path: file.clone(),
                        line: locate(&text, &FieldPath::parse("include")).map(|(l, _)| l),
                        field: "include".into(),
                        message: format!("expected a path string, found {}", other.type_str()),
                    });
                }
            }
            layers.push(table);
            files.push((file, text));
        }
        // The named file wins over what it includes: merge from the innermost include outwards.
        let mut merged = toml::Table::new();
        for layer in layers.into_iter().rev() {
            merge(&mut merged, layer);
        }
        let config: TrainConfig = serde_path_to_error::deserialize(toml::Value::Table(merged))
            .map_err(|e| {
                let field = FieldPath::parse(&e.path().to_string());
                field_error(&files, &field, e.inner().message().to_string())
            })?;
        Ok(LoadedConfig { config, files })
    }

    pub fn path(&self) -> &Path {
        &self.files[0].0
    }

    /// An error about `field`, pointing at the file and line that set it last (the named file
    /// first, then its includes), or at the named file when no file sets it.
    pub fn field_error(&self, field: &FieldPath, message: impl Into<String>) -> ConfigError {
        field_error(&self.files, field, message.into())
    }

    fn error(&self, field: &str, message: impl Into<String>) -> ConfigError {
        self.field_error(&FieldPath::parse(field), message)
    }

    /// The stage, checked against `--stage` when both are given.
    pub fn stage(&self, asked: Option<StageNumber>) -> Result<StageNumber, ConfigError> {
        let stage = StageNumber::parse(&self.config.stage).map_err(|e| self.error("stage", e))?;
        if let Some(asked) = asked
            && asked != stage
        {
            return Err(self.error(
                "stage",
                format!("the config is for stage {stage}, but --stage asks for {asked}"),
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
        let mut phases = Vec::new();
        for (i, p) in c.phases.iter().enumerate() {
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
            if trainable.contains(&Group::LlmLora) && c.lora.is_none() {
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
            loss.validate()
                .map_err(|e| self.error(&at("loss"), e.to_string()))?;
            let vlm = loss.vlm * (loss.lm + loss.spatial + loss.temporal);
            if vlm + loss.flow == 0.0 {
                return Err(self.error(&at("loss"), "at least one loss weighted above 0"));
            }
            phases.push(Phase {
                recipe,
                steps: p.steps,
                trainable,
                loss,
            });
        }
        Ok(phases)
    }

    /// Range checks that serde cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = &self.config;
        let o = &c.optim;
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
                "at least 1 (the newest checkpoint is what --resume reads)",
            ));
        }
        let skip = &c.skip_nonfinite;
        if skip.max_consecutive == 0 {
            return Err(self.error(
                "skip_nonfinite.max_consecutive",
                "at least 1 (to skip nothing, leave out --skip-nonfinite)",
            ));
        }
        if skip.max_total == Some(0) {
            return Err(self.error(
                "skip_nonfinite.max_total",
                "at least 1 (to skip nothing, leave out --skip-nonfinite)",
            ));
        }
        if let Some(lora) = &c.lora {
            lora.validate()
                .map_err(|e| self.error("lora", e.to_string()))?;
        }
        let d = &c.data;
        for (field, value) in [
            ("data.batch_size", d.batch_size),
            ("data.stride", d.stride),
            ("data.workers", d.workers),
            ("data.prefetch", d.prefetch),
        ] {
            if value == 0 {
                return Err(self.error(field, "at least 1"));
            }
        }
        if d.sources.is_empty() {
            return Err(self.error("data.sources", "at least one [[data.sources]] table"));
        }
        for (i, source) in d.sources.iter().enumerate() {
            if !(source.weight().is_finite() && source.weight() >= 0.0) {
                return Err(self.error(
                    &format!("data.sources[{i}].weight"),
                    format!("a finite weight >= 0, found {}", source.weight()),
                ));
            }
        }
        if d.sources.iter().all(|s| s.weight() == 0.0) {
            return Err(self.error(
                "data.sources[0].weight",
                "at least one source weighted above 0 (every weight is 0, so nothing would be \
                 sampled)",
            ));
        }
        Ok(())
    }

    /// Every input path (tokenizer, datasets, statistics, pretrained weights) exists.
    pub fn check_inputs(&self) -> Result<(), ConfigError> {
        let (c, d) = (&self.config, &self.config.data);
        let mut inputs = vec![("data.tokenizer".to_string(), d.tokenizer.clone())];
        inputs.extend(
            d.norm_stats
                .iter()
                .map(|p| ("data.norm_stats".into(), p.clone())),
        );
        for (i, source) in d.sources.iter().enumerate() {
            inputs.push((
                format!("data.sources[{i}].path"),
                source.path().to_path_buf(),
            ));
        }
        for (i, p) in c.init.pretrained.iter().enumerate() {
            inputs.push((format!("init.pretrained[{i}].path"), p.path.clone()));
        }
        for (field, path) in inputs {
            if !path.exists() {
                return Err(self.error(&field, format!("{} does not exist", path.display())));
            }
        }
        Ok(())
    }

    /// The run folder: `--run-dir`, else the config's `run_dir`, else `runs/<file stem>`.
    pub fn run_dir(&self, cli: Option<&Path>) -> PathBuf {
        cli.map(Path::to_path_buf)
            .or_else(|| self.config.run_dir.clone())
            .unwrap_or_else(|| {
                let stem = self.path().file_stem().unwrap_or_default();
                Path::new("runs").join(stem)
            })
    }

    /// The resolved config as one self-contained TOML document (no `include`), as saved in
    /// every checkpoint.
    pub fn resolved_toml(&self) -> String {
        toml::to_string_pretty(&self.config).expect("a config read from TOML writes back")
    }
}

/// The model a `[model]` table describes: the preset with the ablation switches applied.
pub fn model_config(m: &ModelConfig) -> StPiConfig {
    let mut config = preset_config(m.preset);
    if let Some(mode) = m.prompt_mask {
        config.prompt_mask = mode;
    }
    if let Some(observation) = m.observation {
        config.observation = observation;
    }
    if let Some(generators) = m.generators {
        config.generators = generators;
    }
    let shape = &mut config.shape;
    for (slot, value) in [
        (&mut shape.prompts, m.prompts),
        (&mut shape.frames, m.frames),
        (&mut shape.views, m.views),
        (&mut shape.semantic, m.semantic),
        (&mut shape.horizon, m.horizon),
    ] {
        if let Some(value) = value {
            *slot = value;
        }
    }
    config
}

fn preset_config(preset: Preset) -> StPiConfig {
    match preset {
        Preset::Paper => StPiConfig::paper(),
        Preset::Tiny => StPiConfig::tiny(),
    }
}

/// A stage as `--stage` names it.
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

/// One phase, resolved: what trains and what it is trained on.
#[derive(Clone, Debug, PartialEq)]
pub struct Phase {
    pub recipe: Stage,
    pub steps: u64,
    pub trainable: Vec<Group>,
    pub loss: LossWeights,
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// Tables merge key by key; any other value in `top` replaces the one below.
fn merge(below: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (below.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
            (_, value) => {
                below.insert(key, value);
            }
        }
    }
}

/// Joins `base` onto the string at `field` (`*` matches every array element), unless absolute.
fn resolve_path_field(table: &mut toml::Table, field: &[&str], base: &Path) {
    let Some((first, rest)) = field.split_first() else {
        return;
    };
    let Some(value) = table.get_mut(*first) else {
        return;
    };
    resolve_value(value, rest, base);
}

fn resolve_value(value: &mut toml::Value, field: &[&str], base: &Path) {
    match (value, field.split_first()) {
        (toml::Value::String(s), None) => *s = base.join(&*s).display().to_string(),
        (toml::Value::Array(items), Some((&"*", rest))) => {
            for item in items {
                resolve_value(item, rest, base);
            }
        }
        (toml::Value::Table(t), Some(_)) => resolve_path_field(t, field, base),
        _ => {}
    }
}

/// The line on which `field` (or the deepest part of it present) is set in `text`, and whether
/// the whole field is there.
fn locate(text: &str, field: &FieldPath) -> Option<(usize, bool)> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut span = None;
    let mut depth = 0;
    let mut value: Option<&DeValue> = None;
    for key in &field.0 {
        let next = match (key, value) {
            (Key::Name(name), None | Some(DeValue::Table(_))) => {
                if let Some(DeValue::Table(t)) = value {
                    table = t;
                }
                table
                    .iter()
                    .find(|(k, _)| k.get_ref().as_ref() == name.as_str())
                    .map(|(k, v)| (k.span(), v))
            }
            (Key::Index(i), Some(DeValue::Array(items))) => {
                items.get(*i).map(|item| (item.span(), item))
            }
            _ => None,
        };
        let Some((found, v)) = next else { break };
        span = Some(found);
        depth += 1;
        value = Some(v.get_ref());
    }
    span.map(|s| (line_of(text, s.start), depth == field.0.len()))
}

fn field_error(files: &[(PathBuf, String)], field: &FieldPath, message: String) -> ConfigError {
    // The file that sets the whole field wins; else the first that sets part of it (the table a
    // missing key belongs in); else the named file.
    let found: Vec<_> = files
        .iter()
        .filter_map(|(path, text)| locate(text, field).map(|(line, whole)| (path, line, whole)))
        .collect();
    let (path, line) = found
        .iter()
        .find(|(_, _, whole)| *whole)
        .or(found.first())
        .map_or((&files[0].0, None), |(path, line, _)| (*path, Some(*line)));
    ConfigError::Field {
        path: path.clone(),
        line,
        field: field.to_string(),
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths_parse_and_print() {
        let p = FieldPath::parse("data.sources[1].path");
        assert_eq!(
            p.0,
            [
                Key::Name("data".into()),
                Key::Name("sources".into()),
                Key::Index(1),
                Key::Name("path".into())
            ]
        );
        assert_eq!(p.to_string(), "data.sources[1].path");
    }

    #[test]
    fn locate_finds_keys_in_tables_and_arrays_of_tables() {
        let text = "stage = \"1\"\n\n[optim]\nlr = 1e-5\n\n[[phases]]\nrecipe = \"1\"\n\n[[phases]]\nrecipe = \"2a\"\nsteps = 3\n";
        assert_eq!(locate(text, &FieldPath::parse("stage")), Some((1, true)));
        assert_eq!(locate(text, &FieldPath::parse("optim.lr")), Some((4, true)));
        assert_eq!(
            locate(text, &FieldPath::parse("phases[1].steps")),
            Some((11, true))
        );
        // A missing leaf points at the deepest part that exists.
        assert_eq!(
            locate(text, &FieldPath::parse("optim.eps")),
            Some((3, false))
        );
        assert_eq!(locate(text, &FieldPath::parse("schedule")), None);
    }

    #[test]
    fn merge_overrides_leaves_and_keeps_siblings() {
        let mut below: toml::Table = toml::from_str("[a]\nx = 1\ny = 2\n[[b]]\nz = 1\n").unwrap();
        let top: toml::Table = toml::from_str("[a]\ny = 3\n").unwrap();
        merge(&mut below, top);
        assert_eq!(below["a"]["x"].as_integer(), Some(1));
        assert_eq!(below["a"]["y"].as_integer(), Some(3));
        assert!(below["b"].is_array());
    }
}
