//! Everything a run decides before its first step: the config checked, the run folder claimed
//! (or the checkpoint to resume checked against the config), the model built and loaded, the
//! action statistics, the tokenizer checked against the vocabulary, the optimizer state and the
//! loader positioned where the run left off.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use indicatif::ProgressBar;
use stpi_config::StateInput;
use stpi_data::loader::{Cursor, Loader, Mixture};
use stpi_data::normalize::{DimStats, Gathered, NormStats, all_cores};
use stpi_data::subtasks::SubtaskMode;
use stpi_data::tokenize::TextTokenizer;
use stpi_model::groups::{ALL_GROUPS, Group};
use stpi_model::import::{Checkpoint, Layout, import_into};
use stpi_model::lora::{LoraConfig, apply_lora};
use stpi_model::stpi::{StPi, StPiConfig};

use crate::batch::BatchBuilder;
use crate::checkpoint::{self, TrainerState};
use crate::config::{FieldPath, LoadedConfig, Phase, TrainConfig, model_config};
use crate::ema::Ema;
use crate::error::TrainError;
use crate::optimizer::AdamW;
use crate::precision::{self, Precision};
use crate::replicas::Replicas;
use crate::run_folder;
use crate::stage::StageNumber;
use crate::train::{ResumeFrom, TrainOptions};
use crate::trained::{Trained, load_native};

/// A run ready for its next step.
pub struct Setup {
    pub loaded: LoadedConfig,
    pub stage: StageNumber,
    pub phases: Vec<Phase>,
    pub model_config: StPiConfig,
    pub run_dir: PathBuf,
    /// The resolved config as saved in every checkpoint.
    pub config_toml: String,
    pub norm_stats_json: String,
    pub optim: AdamW,
    pub builder: BatchBuilder,
    /// Where the run stands: steps done, loader cursor, skipped steps.
    pub step: u64,
    pub cursor: Cursor,
    pub skipped: u64,
    /// The checkpoint resumed from, if any.
    pub resumed: Option<PathBuf>,
    /// `[precision]` over the backend's default.
    pub precision: Precision,
    /// The moving average `[ema]` asks for, on the first replica's device.
    pub ema: Option<Ema>,
}

impl Setup {
    pub fn total_steps(&self) -> u64 {
        self.phases.iter().map(|p| p.steps).sum()
    }

    pub fn config(&self) -> &TrainConfig {
        &self.loaded.config
    }

    /// The loader, started at the run's cursor.
    pub fn loader(&self) -> Result<Loader, TrainError> {
        let config = self.config();
        let mixture = open_mixture(&self.loaded)?;
        // Training without annotations changes what the prompts learn: say so once, up front.
        for source in config.data.sources.iter() {
            if source.subtasks() == Some(SubtaskMode::Episode) {
                println!(
                    "note: {}: {}",
                    source.path().display(),
                    SubtaskMode::Episode.describe()
                );
            }
        }
        // Built as `stpi-data sample` builds them from the same file, so it shows these samples.
        let shape = self.model_config.sample_shape();
        let sample = config.data.sample_config(&shape);
        let loader = config.data.loader_config(config.seed, &shape);
        Ok(Loader::start(mixture, sample, loader, self.cursor)?)
    }
}

/// Opens every source of the config, refusing a mixture with fewer samples than one batch.
/// `--dry-run` calls it too, so that this is found before a run.
pub fn open_mixture(loaded: &LoadedConfig) -> Result<Mixture, TrainError> {
    let data = &loaded.config.data;
    let mixture = data.open_sources()?;
    let samples = mixture.epoch_len();
    if data.batch_size > samples {
        return Err(loaded
            .field_error(
                &FieldPath::parse("data.batch_size"),
                format!(
                    "at most the {samples} sample(s) the sources weighted above 0 hold, found {}",
                    data.batch_size
                ),
            )
            .into());
    }
    Ok(mixture)
}

/// Prepares the run `options` describe, its replicas (the devices made autodiff as the
/// config's `[memory]` says), and its model on the first replica's device.
pub fn setup(options: &TrainOptions) -> Result<(Setup, StPi, Replicas), TrainError> {
    let loaded = LoadedConfig::load(&options.config)?;
    loaded.validate()?;
    loaded.check_inputs()?;
    let stage = loaded.stage(options.stage)?;
    let phases = loaded.phases(stage)?;
    let model_config = loaded.model()?;
    let config = &loaded.config;
    let run_dir = loaded.run_dir(options.run_dir.as_deref());
    let config_toml = loaded.resolved_toml();

    // Before the run folder is claimed: `--restart` would already have cleared it.
    let first = &options.devices[0];
    if let Some(fields) = config
        .precision
        .unsupported_on(options.default_precision, first)
    {
        return Err(TrainError::UnsupportedPrecision {
            config: Some(options.config.clone()),
            fields,
        });
    }
    let resumed = claim(
        options,
        &run_dir,
        stage,
        config,
        &model_config,
        &config_toml,
    )?;
    let resumed_dir = resumed.as_ref().map(|(dir, _)| dir.as_path());
    let replicas = Replicas::new(&options.devices, config.memory.checkpointing);
    let device = replicas.device(0);
    let model = build_model(options, &loaded, &model_config, resumed_dir, device)?;
    let precision = config.precision.resolve(options.default_precision);
    let model = precision::apply(model, &frozen_throughout(&phases), precision);
    let ema = start_ema(config, &phases, &model, resumed_dir)?;

    // A resumed run saves the statistics it read byte for byte: written again from the parsed
    // values, the file differed from the uninterrupted run's.
    let (norm_stats, norm_stats_json) = match &resumed {
        Some((dir, _)) => {
            let text = checkpoint::read_text(dir, checkpoint::NORM_STATS)?;
            (
                parse_norm_stats(&dir.join(checkpoint::NORM_STATS), &text)?,
                text,
            )
        }
        None => {
            let stats = compute_norm_stats(config)?;
            let text = serde_json::to_string_pretty(&stats).expect("plain data serialises");
            (stats, text)
        }
    };
    let builder = batch_builder(&loaded, &phases, &model_config, &norm_stats)?;

    let mut optim = AdamW::new(&config.optim);
    let (mut step, mut cursor, mut skipped) = (0, Cursor::default(), 0);
    if let Some((dir, state)) = &resumed {
        optim.load(&dir.join(checkpoint::OPTIMIZER))?;
        (step, cursor, skipped) = (state.step, state.cursor, state.skipped_nonfinite);
    }
    std::fs::create_dir_all(&run_dir).map_err(|e| TrainError::Io {
        path: run_dir.clone(),
        message: e.to_string(),
    })?;
    if let Some((dir, state)) = &resumed {
        run_folder::claim_for_resume(&run_dir, dir, state.step)?;
    }
    let setup = Setup {
        norm_stats_json,
        stage,
        phases,
        model_config,
        run_dir,
        config_toml,
        optim,
        builder,
        step,
        cursor,
        skipped,
        resumed: resumed.map(|(dir, _)| dir),
        precision,
        ema,
        loaded,
    };
    Ok((setup, model, replicas))
}

/// The groups no phase of the stage trains: the ones stored in `[precision] frozen`. A group
/// that trains in a later phase (2b after 2a) keeps its f32 master weights throughout.
fn frozen_throughout(phases: &[Phase]) -> Vec<Group> {
    let trained = trained_in_stage(phases);
    ALL_GROUPS
        .into_iter()
        .filter(|g| !trained.contains(g))
        .collect()
}

/// The groups some phase of the stage trains: the ones the moving average covers.
pub fn trained_in_stage(phases: &[Phase]) -> Vec<Group> {
    ALL_GROUPS
        .into_iter()
        .filter(|g| phases.iter().any(|p| p.trainable.contains(g)))
        .collect()
}

/// The moving average `[ema]` asks for: the one the resumed checkpoint saved, or from the
/// weights the run starts with (a new run, or a checkpoint saved without `[ema]`). A change of
/// `decay` on resume is accepted (the config difference is noted): it weighs the steps to come.
fn start_ema(
    config: &TrainConfig,
    phases: &[Phase],
    model: &StPi,
    resumed: Option<&Path>,
) -> Result<Option<Ema>, TrainError> {
    let Some(ema) = config.ema else {
        if let Some(dir) = resumed.filter(|dir| checkpoint::has_ema(dir)) {
            println!(
                "note: the config has no [ema], so the moving average in {} is not carried on",
                dir.join(checkpoint::EMA).display()
            );
        }
        return Ok(None);
    };
    let groups = trained_in_stage(phases);
    Ok(Some(match resumed {
        Some(dir) if checkpoint::has_ema(dir) => {
            Ema::resume(ema.decay, model, &groups, &dir.join(checkpoint::EMA))?
        }
        Some(dir) => {
            println!(
                "note: {} has no {}; the moving average starts from its weights",
                dir.display(),
                checkpoint::EMA
            );
            Ema::start(ema.decay, model, &groups)
        }
        None => Ema::start(ema.decay, model, &groups),
    }))
}

/// Claims the run folder for a new run, or finds and checks the checkpoint a resume continues
/// from (its folder and state).
fn claim(
    options: &TrainOptions,
    run_dir: &Path,
    stage: StageNumber,
    config: &TrainConfig,
    model_config: &StPiConfig,
    config_toml: &str,
) -> Result<Option<(PathBuf, TrainerState)>, TrainError> {
    if options.resume.is_some() && options.init_from.is_some() {
        return Err(TrainError::ResumeAndInitFrom);
    }
    if options.restart && options.resume.is_some() {
        return Err(TrainError::RestartAndResume);
    }
    let Some(from) = &options.resume else {
        run_folder::claim_fresh(run_dir, options.restart)?;
        return Ok(None);
    };
    let dir = match from {
        ResumeFrom::Latest => run_folder::resume_point(run_dir)?,
        ResumeFrom::Dir(dir) => dir.clone(),
    };
    let state = checkpoint::read_state(&dir)?;
    check_resumable(&dir, &state, stage, config, model_config, config_toml)?;
    Ok(Some((dir, state)))
}

/// The model, built from the seed, then pretrained weights or the previous stage, then LoRA;
/// a resumed run (`resumed`: its checkpoint) then overwrites every parameter with its
/// checkpoint's.
fn build_model(
    options: &TrainOptions,
    loaded: &LoadedConfig,
    model_config: &StPiConfig,
    resumed: Option<&Path>,
    device: &Device,
) -> Result<StPi, TrainError> {
    let config = &loaded.config;
    let host = host_device(device);
    host.seed(config.seed);
    let mut model = model_config.init(&host);
    if resumed.is_none() {
        for (i, p) in config.init.pretrained.iter().enumerate() {
            model = import_pretrained(model, loaded, i, &p.layout, &p.path)?;
        }
        if let Some(dir) = &options.init_from {
            model = init_from(dir, model_config, &host)?;
        }
    }
    if let Some(lora) = &config.lora {
        model = apply_lora(model, lora)?;
    }
    if let Some(dir) = resumed {
        model = load_native(model, &dir.join(checkpoint::MODEL))?;
    }
    materialize(&model);
    Ok(if host == *device {
        model
    } else {
        model.fork(device)
    })
}

/// Where the model is built: on the CPU whatever the device, since every backend has its own
/// random generator and a run must start where its seed says (a GPU run from the weights the
/// same run starts from on the CPU, so that their losses compare); the Flex device itself when
/// the run is on the CPU.
fn host_device(device: &Device) -> Device {
    let flex = Device::flex();
    match (*device == flex, device.is_autodiff()) {
        (true, _) => device.clone(),
        (false, true) => flex.autodiff(),
        (false, false) => flex,
    }
}

/// Loader batches → tensors with the run's tokenizer and action statistics, both checked: the
/// statistics exist where a phase trains the flow loss, the tokenizer fits the vocabulary.
fn batch_builder(
    loaded: &LoadedConfig,
    phases: &[Phase],
    model_config: &StPiConfig,
    norm_stats: &NormStats,
) -> Result<BatchBuilder, TrainError> {
    let config = &loaded.config;
    let action_stats = norm_stats.norm_stats.get("actions").cloned();
    if phases.iter().any(|p| p.loss.flow > 0.0) && action_stats.is_none() {
        return Err(loaded
            .field_error(
                &FieldPath::parse("data.sources"),
                "the flow-matching loss needs action statistics, and no source has actions",
            )
            .into());
    }
    let state_stats = match config.model.state() {
        StateInput::None => None,
        StateInput::Tokens => {
            Some(norm_stats.norm_stats.get("state").cloned().ok_or_else(|| {
                let (field, why) = match config.data.norm_stats {
                    Some(_) => (
                        "data.norm_stats",
                        "has no `state` entry (`stpi-data stats` writes one",
                    ),
                    None => ("data.sources", "gave no state to compute statistics from ("),
                };
                loaded.field_error(
                    &FieldPath::parse(field),
                    format!(
                        "[model] state = \"tokens\" needs state statistics, and this {why} \
                         for sources with a `state` table)"
                    ),
                )
            })?)
        }
    };
    let tokenizer_path = loaded.tokenizer()?;
    let tokenizer = TextTokenizer::open(tokenizer_path)?;
    let vocab = model_config.llm.vocab_size.unwrap_or(0);
    if tokenizer.vocab_size() > vocab {
        return Err(loaded
            .field_error(
                &FieldPath::parse("data.tokenizer"),
                format!(
                    "{} has {} tokens but the model's vocabulary has {vocab} rows",
                    tokenizer_path.display(),
                    tokenizer.vocab_size()
                ),
            )
            .into());
    }
    Ok(BatchBuilder {
        config: model_config.clone(),
        tokenizer,
        action_stats,
        state_stats,
        normalization: config.data.normalization,
    })
}

/// Initialises every lazy parameter now, in module order. Left lazy, a parameter would draw its
/// initial value when first used, so a copy made for another device before that use (a data-
/// parallel replica) would draw a different value than the original.
fn materialize(model: &StPi) {
    struct Touch;
    impl ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    model.visit(&mut Touch);
}

/// A resume must continue the same run: same stage, same model shapes.
fn check_resumable(
    dir: &Path,
    state: &TrainerState,
    stage: StageNumber,
    config: &TrainConfig,
    model: &StPiConfig,
    config_toml: &str,
) -> Result<(), TrainError> {
    if state.stage != stage {
        return Err(TrainError::ResumeStage {
            checkpoint: dir.to_path_buf(),
            saved: state.stage,
            config: stage,
        });
    }
    let saved_text = checkpoint::read_text(dir, checkpoint::CONFIG)?;
    let saved: TrainConfig = toml::from_str(&saved_text).map_err(|e| TrainError::Io {
        path: dir.join(checkpoint::CONFIG),
        message: e.message().to_string(),
    })?;
    let shape = |m: &StPiConfig, lora: &Option<LoraConfig>| {
        let mut t = toml::Table::try_from(m).expect("configs serialise");
        if let Some(lora) = lora {
            t.insert(
                "lora".into(),
                toml::Value::try_from(lora).expect("serialises"),
            );
        }
        toml::Value::Table(t)
    };
    let differences = diff(
        &shape(&model_config(&saved.model), &saved.lora),
        &shape(model, &config.lora),
    );
    if !differences.is_empty() {
        return Err(TrainError::ResumeShape {
            checkpoint: dir.to_path_buf(),
            differences,
        });
    }
    if checkpoint::sha256_hex(config_toml.as_bytes()) != state.config_sha256 {
        let now: toml::Value = toml::from_str(config_toml).expect("written by us");
        let then: toml::Value = toml::from_str(&saved_text).expect("parsed above");
        println!(
            "note: the config differs from the checkpoint's in {}",
            diff(&then, &now).join(", ")
        );
    }
    Ok(())
}

/// Dotted paths whose values differ, as `path: old → new`.
fn diff(old: &toml::Value, new: &toml::Value) -> Vec<String> {
    fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = match prefix {
                        "" => k.clone(),
                        _ => format!("{prefix}.{k}"),
                    };
                    flatten(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let (mut a, mut b) = (BTreeMap::new(), BTreeMap::new());
    flatten("", old, &mut a);
    flatten("", new, &mut b);
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            let show = |v: Option<&String>| v.cloned().unwrap_or_else(|| "(unset)".into());
            format!("{k}: {} → {}", show(a.get(k)), show(b.get(k)))
        })
        .collect()
}

/// Starts from another stage's final weights (LoRA adapters merged), refusing a checkpoint of a
/// differently shaped model. Where that stage kept a moving average, the next starts from it:
/// it is the model the stage produced, as an openpi checkpoint's `params` are its EMA.
fn init_from(dir: &Path, config: &StPiConfig, device: &Device) -> Result<StPi, TrainError> {
    let trained = Trained::load(dir, device, true)?;
    if &trained.model_config != config {
        let to_value = |m: &StPiConfig| toml::Value::try_from(m).expect("configs serialise");
        return Err(TrainError::InitShape {
            checkpoint: trained.dir,
            differences: diff(&to_value(&trained.model_config), &to_value(config)),
        });
    }
    println!(
        "initialised from {}{}",
        trained.dir.display(),
        if trained.ema {
            " (its moving average)"
        } else {
            ""
        }
    );
    Ok(trained.model)
}

fn import_pretrained(
    model: StPi,
    loaded: &LoadedConfig,
    index: usize,
    layout: &str,
    path: &Path,
) -> Result<StPi, TrainError> {
    let field = |name: &str| FieldPath::parse(&format!("init.pretrained[{index}].{name}"));
    let layout: Layout = layout
        .parse()
        .map_err(|e: String| loaded.field_error(&field("layout"), e))?;
    let checkpoint = Checkpoint::open(path)?;
    let (model, report) = import_into(model, &checkpoint, layout, "")?;
    if !report.unexpected.is_empty() {
        return Err(loaded
            .field_error(
                &field("path"),
                format!(
                    "{} has keys the {} layout does not know: {}",
                    path.display(),
                    layout.name(),
                    report.unexpected.join(", ")
                ),
            )
            .into());
    }
    println!(
        "imported {} tensor(s) from {} ({} layout)",
        report.loaded.len(),
        path.display(),
        layout.name()
    );
    Ok(model)
}

fn parse_norm_stats(path: &Path, text: &str) -> Result<NormStats, TrainError> {
    serde_json::from_str(text).map_err(|e| TrainError::Io {
        path: path.to_path_buf(),
        message: format!("not a norm_stats.json ({e})"),
    })
}

/// The run's action statistics: the configured file, or computed over every episode source.
fn compute_norm_stats(config: &TrainConfig) -> Result<NormStats, TrainError> {
    if let Some(path) = &config.data.norm_stats {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
        return parse_norm_stats(path, &text);
    }
    let Gathered {
        actions: rows,
        states,
    } = Gathered::of(&config.data, all_cores(), &ProgressBar::hidden())?;
    let mut stats = BTreeMap::new();
    if !states.is_empty() {
        stats.insert("state".to_string(), DimStats::compute(states));
    }
    if !rows.is_empty() {
        let s = DimStats::compute(rows);
        let flat = s.near_constant();
        if !flat.is_empty() {
            println!(
                "warning: action dimension(s) {flat:?} are near-constant; quantile \
                 normalisation will amplify their noise (run `stpi-data stats` for details)"
            );
        }
        stats.insert("actions".to_string(), s);
    }
    Ok(NormStats { norm_stats: stats })
}
