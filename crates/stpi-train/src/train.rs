//! One stage of the recipe, from config to final checkpoint. Every decision (what trains, the
//! loss weights, the learning rate of each group, when to save) is made from the config before
//! the loop; the loop itself reads top to bottom: batch → forward → losses → backward → clip →
//! step → log → maybe checkpoint.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsAccumulator;
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use stpi_data::loader::{Cursor, Loader, LoaderConfig, Mixture};
use stpi_data::normalize::{DimStats, NormStats, action_rows};
use stpi_data::sample::SampleConfig;
use stpi_data::tokenize::TextTokenizer;
use stpi_model::groups::{Group, set_trainable};
use stpi_model::import::{Checkpoint, Layout, import_into, save_safetensors};
use stpi_model::lora::{LoraConfig, apply_lora};
use stpi_model::stpi::{StPi, StPiConfig};

use crate::batch::BatchBuilder;
use crate::checkpoint::{self, CheckpointError, Contents, Retention, TrainerState};
use crate::config::{ConfigError, LoadedConfig, Phase, TrainConfig, model_config};
use crate::metrics::{MetricsLog, StepMetrics};
use crate::objective::Draw;
use crate::optimizer::{AdamW, clip_factor, global_grad_norm};
use crate::replicas::Replicas;
use crate::schedule::Schedule;
use crate::table::group_table;
use crate::trained::{Trained, load_native};

#[derive(Clone, Debug)]
pub enum ResumeFrom {
    /// The checkpoint `latest` names in the run folder.
    Latest,
    Dir(PathBuf),
}

pub struct TrainOptions {
    pub config: PathBuf,
    pub stage: Option<String>,
    pub run_dir: Option<PathBuf>,
    pub resume: Option<ResumeFrom>,
    pub init_from: Option<PathBuf>,
    /// The compute devices (not yet autodiff; the trainer wraps them): one, or several for data
    /// parallelism, the first holding the optimizer.
    pub devices: Vec<Device>,
    pub skip_nonfinite: bool,
    /// Save and stop once this many steps of the stage are done.
    pub stop_after: Option<u64>,
    /// Delete the run folder's checkpoints and metrics and start over.
    pub restart: bool,
}

#[derive(Debug)]
pub enum Outcome {
    /// The stage is complete; its final checkpoint.
    Finished(PathBuf),
    /// `--stop-after` reached.
    Stopped(PathBuf),
    /// Ctrl-C: saved, not finished.
    Interrupted(PathBuf),
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Data(#[from] stpi_data::DataError),
    #[error(transparent)]
    Model(#[from] stpi_model::ModelError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{0}")]
    Refused(String),
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
}

fn refused(message: impl Into<String>) -> TrainError {
    TrainError::Refused(message.into())
}

/// Runs (or continues) one stage. `interrupt` is raised by Ctrl-C.
pub fn train(options: &TrainOptions, interrupt: &AtomicBool) -> Result<Outcome, TrainError> {
    let loaded = LoadedConfig::load(&options.config)?;
    loaded.validate()?;
    loaded.check_inputs()?;
    let stage = loaded.stage(options.stage.as_deref())?;
    let phases = loaded.phases(stage)?;
    let model_config = loaded.model()?;
    let config = &loaded.config;
    let run_dir = loaded.run_dir(options.run_dir.as_deref());
    let config_toml = loaded.resolved_toml();
    let total: u64 = phases.iter().map(|p| p.steps).sum();
    let mut replicas = Replicas::new(&options.devices);
    let device = replicas.device(0).clone();

    if options.resume.is_some() && options.init_from.is_some() {
        return Err(refused(
            "--resume continues this run and --init-from starts it from another; give one",
        ));
    }
    if options.restart && options.resume.is_some() {
        return Err(refused(
            "--restart starts the run over and --resume continues it; give one",
        ));
    }
    if options.resume.is_none() {
        start_fresh(&run_dir, options.restart)?;
    }
    let resumed = match &options.resume {
        None => None,
        Some(from) => {
            let dir = match from {
                ResumeFrom::Latest => checkpoint::latest(&run_dir)?,
                ResumeFrom::Dir(dir) => dir.clone(),
            };
            let state = checkpoint::read_state(&dir)?;
            check_resumable(&dir, &state, config, &model_config, &config_toml)?;
            Some((dir, state))
        }
    };

    // Model: built from the seed, then pretrained weights or the previous stage, then LoRA;
    // a resumed run overwrites everything with its checkpoint.
    device.seed(config.seed);
    let mut model = model_config.init(&device);
    if resumed.is_none() {
        for (i, p) in config.init.pretrained.iter().enumerate() {
            model = import_pretrained(model, &loaded, i, &p.layout, &p.path)?;
        }
        if let Some(dir) = &options.init_from {
            model = init_from(dir, &model_config, &device)?;
        }
    }
    if let Some(lora) = &config.lora {
        model = apply_lora(model, lora)?;
    }
    if let Some((dir, _)) = &resumed {
        model = load_native(model, &dir.join(checkpoint::MODEL))?;
    }
    materialize(&model);

    let norm_stats = match &resumed {
        Some((dir, _)) => parse_norm_stats(
            &dir.join(checkpoint::NORM_STATS),
            &checkpoint::read_text(dir, checkpoint::NORM_STATS)?,
        )?,
        None => norm_stats(config)?,
    };
    let norm_json = serde_json::to_string_pretty(&norm_stats).expect("plain data serialises");
    let action_stats = norm_stats.norm_stats.get("actions").cloned();
    if phases.iter().any(|p| p.loss.flow > 0.0) && action_stats.is_none() {
        return Err(loaded
            .field_error(
                &crate::config::FieldPath::parse("data.sources"),
                "the flow-matching loss needs action statistics, and no source has actions",
            )
            .into());
    }
    let tokenizer = TextTokenizer::open(&config.data.tokenizer)?;
    let vocab = model_config.llm.vocab_size.unwrap_or(0);
    if tokenizer.vocab_size() > vocab {
        return Err(loaded
            .field_error(
                &crate::config::FieldPath::parse("data.tokenizer"),
                format!(
                    "{} has {} tokens but the model's vocabulary has {vocab} rows",
                    config.data.tokenizer.display(),
                    tokenizer.vocab_size()
                ),
            )
            .into());
    }
    let builder = BatchBuilder {
        config: model_config.clone(),
        tokenizer,
        action_stats,
        normalization: config.data.normalization,
    };

    let mut optim = AdamW::new(&config.optim);
    let (mut step, mut cursor, mut skipped) = (0, Cursor::default(), 0);
    if let Some((dir, state)) = &resumed {
        optim
            .load(&dir.join(checkpoint::OPTIMIZER))
            .map_err(|e| refused(e.to_string()))?;
        (step, cursor, skipped) = (state.step, state.cursor, state.skipped_nonfinite);
        println!("resuming {} at step {step} of {total}", dir.display());
    }
    std::fs::create_dir_all(&run_dir).map_err(|e| TrainError::Io {
        path: run_dir.clone(),
        message: e.to_string(),
    })?;
    let metrics_path = run_dir.join("metrics.jsonl");
    let mut metrics = MetricsLog::open(&metrics_path, step).map_err(|e| TrainError::Io {
        path: metrics_path.clone(),
        message: e.to_string(),
    })?;

    let retention = Retention {
        keep_last: config.checkpoint.keep_last,
        keep_every: config.checkpoint.keep_every,
    };
    let save = |model: &StPi, optim: &AdamW, step: u64, cursor: Cursor, skipped: u64| {
        let phase = phase_at(&phases, step.min(total.saturating_sub(1)));
        let trainer = TrainerState {
            format: checkpoint::FORMAT,
            stage: stage.to_string(),
            phase,
            recipe: phases[phase].recipe.code().into(),
            step,
            seed: config.seed,
            cursor,
            skipped_nonfinite: skipped,
            config_sha256: checkpoint::sha256_hex(config_toml.as_bytes()),
        };
        let write_model =
            |p: &Path| save_safetensors(model, p, "", None).map_err(|e| e.to_string());
        let write_optimizer = |p: &Path| optim.save(p).map_err(|e| e.to_string());
        checkpoint::save(
            &run_dir,
            &Contents {
                write_model: &write_model,
                write_optimizer: &write_optimizer,
                trainer: &trainer,
                config_toml: &config_toml,
                norm_stats_json: &norm_json,
            },
            retention,
        )
    };
    if step >= total {
        let dir = resumed
            .map(|(dir, _)| dir)
            .expect("only a resumed run starts done");
        println!("stage {stage} is already complete ({total} steps)");
        return Ok(Outcome::Finished(dir));
    }

    let mixture = Mixture {
        sources: config
            .data
            .sources
            .iter()
            .map(|s| Ok((s.open()?, s.weight())))
            .collect::<stpi_data::Result<_>>()?,
    };
    let shape = &model_config.shape;
    let mut loader = Loader::start(
        mixture,
        SampleConfig {
            window: shape.frames,
            stride: config.data.stride,
            prompts: shape.prompts,
            horizon: shape.horizon,
            action_dim: model_config.action_dim,
        },
        LoaderConfig {
            seed: config.seed,
            batch_size: config.data.batch_size,
            workers: config.data.workers,
            prefetch: config.data.prefetch,
            views: shape.views,
            image_size: model_config.vision.image_size as u32,
        },
        cursor,
    )?;

    let schedule = Schedule::new(&config.schedule, total);
    let group_lr: BTreeMap<Group, f64> = config
        .optim
        .group_lr
        .iter()
        .map(|(name, lr)| (name.parse().expect("validated with the config"), *lr))
        .collect();
    let accumulation = config.optim.accumulation;
    let progress = progress_bar(total, step);
    let quiet_every = (total / 10).max(1);
    let mut phase = usize::MAX;
    let mut last_saved = None;

    while step < total {
        if phase_at(&phases, step) != phase {
            phase = phase_at(&phases, step);
            let p = &phases[phase];
            model = set_trainable(model, &p.trainable);
            replicas.refresh(&model);
            progress.suspend(|| {
                println!(
                    "phase {} ({}/{}): recipe {}, {} steps, losses {:?}",
                    phase + 1,
                    phase + 1,
                    phases.len(),
                    p.recipe,
                    p.steps,
                    p.loss
                );
                print!("{}", group_table(&model, &p.trainable, 0));
            });
        }
        let p = &phases[phase];
        let started = Instant::now();
        let factor = schedule.factor(step);
        let lr_of = |path: &str| {
            let peak = Group::of(path)
                .and_then(|g| group_lr.get(&g))
                .copied()
                .unwrap_or(config.optim.lr);
            peak * factor
        };

        let mut accumulator = GradientsAccumulator::new();
        let mut sums = LossSums::default();
        let mut nonfinite = None;
        let mut samples = 0;
        let (width, micro_batches) = (replicas.len(), accumulation * replicas.len());
        let scale = 1.0 / micro_batches as f64;
        for micro in 0..accumulation {
            let mut batches = Vec::with_capacity(width);
            for r in 0..width {
                let batch = loader.next_batch()?;
                cursor = batch.cursor;
                batches.push(builder.build(&batch, replicas.device(r))?);
            }
            samples += batches.iter().map(|b| b.samples).sum::<usize>();
            let draws: Vec<Draw> = (0..width)
                .map(|r| Draw {
                    seed: config.seed,
                    step,
                    micro: (micro * width + r) as u64,
                })
                .collect();
            let results = replicas
                .run(&model, &batches, &p.loss, &draws, scale)
                .map_err(|e| refused(format!("step {}: {e}", step + 1)))?;
            for result in results {
                sums.add(&result.log);
                match result.grads {
                    None => nonfinite = Some(format!("loss {:?}", result.log)),
                    Some(grads) => accumulator.accumulate(&model, grads),
                }
            }
        }
        let mut grads = accumulator.grads();
        let grad_norm = if nonfinite.is_none() {
            global_grad_norm(&model, &grads)
        } else {
            f64::NAN
        };
        if nonfinite.is_none() && !grad_norm.is_finite() {
            nonfinite = Some(format!("gradient norm {grad_norm}"));
        }
        if let Some(what) = &nonfinite {
            if !options.skip_nonfinite {
                let last = checkpoint::latest(&run_dir)
                    .map(|d| format!("the last good checkpoint is {}", d.display()))
                    .unwrap_or_else(|_| "no checkpoint was saved yet".into());
                return Err(refused(format!(
                    "step {}: non-finite {what}; stopping ({last}). Lower the learning rate, \
                     check the data with `stpi-data check`, or pass --skip-nonfinite to skip \
                     such batches",
                    step + 1
                )));
            }
            skipped += 1;
        } else {
            let clip = clip_factor(grad_norm, config.optim.clip_norm);
            model = optim.step(model, &mut grads, clip, &lr_of);
            replicas.refresh(&model);
        }
        step += 1;

        let elapsed = started.elapsed().as_secs_f64();
        let m = sums.metrics(
            step,
            p.recipe.code(),
            config.optim.lr * factor,
            grad_norm,
            samples as f64 / elapsed.max(1e-9),
            nonfinite.is_some(),
        );
        metrics.write(&m).map_err(|e| TrainError::Io {
            path: metrics_path.clone(),
            message: e.to_string(),
        })?;
        progress.set_position(step);
        progress.set_message(format!(
            "loss {:.4}  lr {:.2e}  {:.1} samples/s",
            m.loss, m.lr, m.samples_per_s
        ));
        if progress.is_hidden() && (step.is_multiple_of(quiet_every) || step == total) {
            println!(
                "step {step}/{total}  loss {:.4}  lr {:.2e}  {:.1} samples/s",
                m.loss, m.lr, m.samples_per_s
            );
        }

        let every = config.checkpoint.every;
        let stop = options.stop_after.is_some_and(|s| step >= s);
        let interrupted = interrupt.load(Ordering::SeqCst);
        if (every > 0 && step.is_multiple_of(every)) || step == total || stop || interrupted {
            let dir = save(&model, &optim, step, cursor, skipped)?;
            progress.suspend(|| println!("saved {}", dir.display()));
            last_saved = Some(dir.clone());
            if interrupted {
                progress.abandon();
                return Ok(Outcome::Interrupted(dir));
            }
            if stop && step < total {
                progress.abandon();
                return Ok(Outcome::Stopped(dir));
            }
        }
    }
    progress.finish();
    if skipped > 0 {
        println!("{skipped} step(s) skipped for non-finite values (--skip-nonfinite)");
    }
    let plot = run_dir.join("loss.png");
    stpi_data::plot::plot_metrics(&metrics_path, &plot)?;
    println!("loss curves: {}", plot.display());
    Ok(Outcome::Finished(
        last_saved.expect("the last step always saves"),
    ))
}

/// A new run must not silently overwrite another one's checkpoints: it refuses a run folder
/// that holds one, unless `restart` clears it.
fn start_fresh(run_dir: &Path, restart: bool) -> Result<(), TrainError> {
    let Ok(existing) = checkpoint::latest(run_dir) else {
        return Ok(());
    };
    if !restart {
        return Err(refused(format!(
            "{} already holds a run (latest checkpoint {}); continue it with --resume, start              over with --restart (deletes its checkpoints), or choose another --run-dir",
            run_dir.display(),
            existing.display()
        )));
    }
    let checkpoints = checkpoint::checkpoints_dir(run_dir);
    std::fs::remove_dir_all(&checkpoints).map_err(|e| TrainError::Io {
        path: checkpoints,
        message: e.to_string(),
    })?;
    for file in ["metrics.jsonl", "loss.png"] {
        let path = run_dir.join(file);
        if path.exists() {
            std::fs::remove_file(&path).map_err(|e| TrainError::Io {
                path: path.clone(),
                message: e.to_string(),
            })?;
        }
    }
    Ok(())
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

/// Index of the phase that step `step` (0-based) belongs to.
fn phase_at(phases: &[Phase], step: u64) -> usize {
    let mut end = 0;
    for (i, p) in phases.iter().enumerate() {
        end += p.steps;
        if step < end {
            return i;
        }
    }
    phases.len() - 1
}

fn progress_bar(total: u64, position: u64) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps  {msg}  ETA {eta}",
        )
        .expect("the template is valid"),
    );
    bar.set_position(position);
    bar
}

/// Loss values summed over the micro-batches of a step.
#[derive(Default)]
struct LossSums {
    n: usize,
    total: f32,
    parts: [Option<f32>; 4],
}

impl LossSums {
    fn add(&mut self, log: &stpi_losses::LossLog) {
        self.n += 1;
        self.total += log.total;
        for (sum, value) in self
            .parts
            .iter_mut()
            .zip([log.lm, log.spatial, log.temporal, log.flow])
        {
            if let Some(v) = value {
                *sum = Some(sum.unwrap_or(0.0) + v);
            }
        }
    }

    fn metrics(
        &self,
        step: u64,
        phase: &str,
        lr: f64,
        grad_norm: f64,
        samples_per_s: f64,
        skipped: bool,
    ) -> StepMetrics {
        let n = self.n.max(1) as f32;
        let [lm, spatial, temporal, flow] = self.parts.map(|p| p.map(|v| v / n));
        StepMetrics {
            step,
            phase: phase.into(),
            loss: self.total / n,
            lm,
            spatial,
            temporal,
            flow,
            lr,
            grad_norm,
            samples_per_s,
            skipped,
        }
    }
}

/// A resume must continue the same run: same stage, same model shapes.
fn check_resumable(
    dir: &Path,
    state: &TrainerState,
    config: &TrainConfig,
    model: &StPiConfig,
    config_toml: &str,
) -> Result<(), TrainError> {
    if state.stage != config.stage {
        return Err(refused(format!(
            "{} is a stage {} checkpoint and this config is for stage {}: --resume continues \
             the same run; start a new stage from it with --init-from",
            dir.display(),
            state.stage,
            config.stage
        )));
    }
    let saved_text = checkpoint::read_text(dir, checkpoint::CONFIG)?;
    let saved: TrainConfig = toml::from_str(&saved_text).map_err(|e| {
        refused(format!(
            "{}: {}",
            dir.join(checkpoint::CONFIG).display(),
            e.message()
        ))
    })?;
    let saved_model = model_config(&saved.model);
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
        &shape(&saved_model, &saved.lora),
        &shape(model, &config.lora),
    );
    if !differences.is_empty() {
        return Err(refused(format!(
            "refusing to resume {}: the config changes the model's shape ({}); resume with the \
             config the run started with, or start a new run with --init-from",
            dir.display(),
            differences.join(", ")
        )));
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
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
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
/// differently shaped model.
fn init_from(dir: &Path, config: &StPiConfig, device: &Device) -> Result<StPi, TrainError> {
    let trained = Trained::load(dir, device)?;
    if &trained.model_config != config {
        let to_value = |m: &StPiConfig| toml::Value::try_from(m).expect("configs serialise");
        return Err(refused(format!(
            "--init-from {}: its model differs from this config's ({})",
            trained.dir.display(),
            diff(&to_value(&trained.model_config), &to_value(config)).join(", ")
        )));
    }
    println!("initialised from {}", trained.dir.display());
    Ok(trained.model)
}

fn import_pretrained(
    model: StPi,
    loaded: &LoadedConfig,
    index: usize,
    layout: &str,
    path: &Path,
) -> Result<StPi, TrainError> {
    let field =
        |name: &str| crate::config::FieldPath::parse(&format!("init.pretrained[{index}].{name}"));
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
fn norm_stats(config: &TrainConfig) -> Result<NormStats, TrainError> {
    if let Some(path) = &config.data.norm_stats {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
        return parse_norm_stats(path, &text);
    }
    let mut rows = Vec::new();
    for source in &config.data.sources {
        if let Some(episodes) = source.open_episodes()? {
            let bar = ProgressBar::hidden();
            rows.extend(action_rows(&episodes, &bar)?);
        }
    }
    let mut stats = BTreeMap::new();
    if !rows.is_empty() {
        let s = DimStats::compute(&rows);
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

/// Ctrl-C raises the flag once (the loop saves and exits); a second Ctrl-C exits at once.
pub fn install_interrupt() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let seen = flag.clone();
    let installed = ctrlc::set_handler(move || {
        if seen.swap(true, Ordering::SeqCst) {
            eprintln!("second interrupt: exiting without saving");
            std::process::exit(130);
        }
        eprintln!("interrupt: saving a checkpoint after this step (Ctrl-C again to abort)");
    });
    if let Err(e) = installed {
        eprintln!("warning: Ctrl-C will not save a checkpoint ({e})");
    }
    flag
}
