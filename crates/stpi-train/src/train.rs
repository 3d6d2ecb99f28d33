//! One stage of the recipe, from config to final checkpoint. Every decision (what trains, the
//! loss weights, the learning rate of each group, when to save) is made from the config before
//! the loop ([`crate::setup`]); each pass of the loop is batch → [`train_step`] → the
//! non-finite policy → the log → a checkpoint when one is due.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::Device;
use stpi_model::groups::{Group, set_trainable};
use stpi_model::import::save_safetensors;
use stpi_model::stpi::StPi;

use crate::checkpoint::{self, CheckpointError, Contents, TrainerState};
use crate::config::{Phase, TrainConfig};
use crate::error::{LastGood, TrainError};
use crate::metrics::Logger;
use crate::precision::Precision;
use crate::replicas::Replicas;
use crate::retention::Retention;
use crate::schedule::Schedule;
use crate::setup::{Setup, setup};
use crate::signals::{StopRequest, StopSignal};
use crate::skip::{Halt, SkipPolicy};
use crate::stage::StageNumber;
use crate::step::{Step, Unwatched, Update, train_step};
use crate::table::group_table;

#[derive(Clone, Debug)]
pub enum ResumeFrom {
    /// The checkpoint `latest` names in the run folder.
    Latest,
    Dir(PathBuf),
}

pub struct TrainOptions {
    pub config: PathBuf,
    pub stage: Option<StageNumber>,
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
    /// The precision of the devices' backend, for the fields `[precision]` leaves unset.
    pub default_precision: Precision,
}

#[derive(Debug)]
pub enum Outcome {
    /// The stage is complete; its final checkpoint.
    Finished(PathBuf),
    /// `--stop-after` reached.
    Stopped(PathBuf),
    /// Ctrl-C or SIGTERM: saved, not finished.
    Interrupted { dir: PathBuf, signal: StopSignal },
}

/// Runs (or continues) one stage. `stop` is raised by Ctrl-C or SIGTERM
/// ([`crate::signals::listen`]).
pub fn train(options: &TrainOptions, stop: &StopRequest) -> Result<Outcome, TrainError> {
    let (mut run, mut model, mut replicas) = setup(options)?;
    if replicas.len() > 1 {
        println!(
            "{} replicas, gradients {}",
            replicas.len(),
            replicas.summed()
        );
    }
    let total = run.total_steps();
    if let Some(dir) = &run.resumed {
        println!("resuming {} at step {} of {total}", dir.display(), run.step);
        if run.step >= total {
            println!("stage {} is already complete ({total} steps)", run.stage);
            return Ok(Outcome::Finished(dir.clone()));
        }
    }
    let mut loader = run.loader()?;
    let mut logger = Logger::open(&run.run_dir, run.step, total)?;
    let rates = LearningRates::new(run.config(), total);
    let retention = Retention::new(&run.config().checkpoint, total);
    let mut skips = SkipPolicy::new(
        &run.config().skip_nonfinite,
        options.skip_nonfinite,
        total,
        run.skipped,
    );
    let (mut phase, mut last_saved) = (usize::MAX, None);
    while run.step < total {
        if phase_at(&run.phases, run.step) != phase {
            phase = phase_at(&run.phases, run.step);
            let table;
            (model, table) = enter_phase(model, &run, phase, &mut replicas);
            logger.print(&table);
        }
        let (started, index) = (Instant::now(), run.step);
        let lr = |path: &str| rates.of(path, index);
        let step = step_of(&run, phase, &lr);
        let mut next_batch = |device: &Device| {
            let batch = loader.next_batch()?;
            run.cursor = batch.cursor;
            run.builder.build(&batch, device)
        };
        let report;
        (model, report) = train_step(
            model,
            &step,
            &mut replicas,
            &mut run.optim,
            &mut next_batch,
            &Unwatched,
        )?;
        skips
            .after(&report.update)
            .map_err(|halt| halted(&run, halt))?;
        if let (Some(ema), Update::Applied) = (&mut run.ema, &report.update) {
            ema.update(&model, &run.phases[phase].trainable);
        }
        (run.step, run.skipped) = (index + 1, skips.skipped());
        let recipe = run.phases[phase].recipe.code();
        let seconds = started.elapsed().as_secs_f64();
        logger.step(&report.metrics(run.step, recipe, rates.base(index), seconds))?;

        let early = stops_early(run.step, total, options.stop_after, stop);
        if retention.due(run.step) || early.is_some() {
            let dir = save(&run, &model, retention)?;
            logger.print(&format!("saved {}\n", dir.display()));
            if let Some(early) = early {
                logger.abandon();
                return Ok(early.outcome(dir));
            }
            last_saved = Some(dir);
        }
    }
    finish(&run, &logger, stop)?;
    Ok(Outcome::Finished(
        last_saved.expect("the last step always saves"),
    ))
}

/// The end of a complete stage: what came during its last step, what it skipped, its loss
/// curves.
fn finish(run: &Setup, logger: &Logger, stop: &StopRequest) -> Result<(), TrainError> {
    logger.finish();
    if let Some(signal) = stop.get() {
        println!(
            "{} came during the last step; the stage is complete",
            signal.name()
        );
    }
    if run.skipped > 0 {
        println!("{} step(s) skipped for non-finite values", run.skipped);
    }
    let plot = run.run_dir.join("loss.png");
    match crate::loss_plot::plot_losses(logger.path(), &plot)? {
        true => println!("loss curves: {}", plot.display()),
        false => println!("loss curves: none, no step logged a finite positive loss"),
    }
    Ok(())
}

/// The run's next step, in phase `phase`.
fn step_of<'a>(run: &Setup, phase: usize, lr: &'a dyn Fn(&str) -> f64) -> Step<'a> {
    let config = run.config();
    Step {
        index: run.step,
        seed: config.seed,
        weights: run.phases[phase].loss,
        accumulation: config.optim.accumulation,
        clip_norm: config.optim.clip_norm,
        lr,
    }
}

/// Why the run stops before its stage is complete.
enum Early {
    Signal(StopSignal),
    StopAfter,
}

impl Early {
    fn outcome(self, dir: PathBuf) -> Outcome {
        match self {
            Early::Signal(signal) => Outcome::Interrupted { dir, signal },
            Early::StopAfter => Outcome::Stopped(dir),
        }
    }
}

/// Whether the run stops once `step` of `total` steps are done. A signal during the last step
/// leaves nothing to resume: the stage finishes.
fn stops_early(
    step: u64,
    total: u64,
    stop_after: Option<u64>,
    stop: &StopRequest,
) -> Option<Early> {
    let signal = stop.get();
    if step >= total {
        return None;
    }
    match signal {
        Some(signal) => Some(Early::Signal(signal)),
        None => stop_after
            .is_some_and(|s| step >= s)
            .then_some(Early::StopAfter),
    }
}

/// The run stops after its step `run.step + 1`.
fn halted(run: &Setup, halt: Halt) -> TrainError {
    let (step, last_good) = (run.step + 1, last_good(&run.run_dir));
    match halt {
        Halt::Diverged { path } => TrainError::Diverged {
            step,
            parameter: path,
            last_good,
        },
        Halt::NonFinite { what } => TrainError::NonFinite {
            step,
            what,
            last_good,
        },
        Halt::PastLimit { what, limit } => TrainError::SkipLimit {
            step,
            what,
            limit: limit.to_string(),
            last_good,
        },
    }
}

/// The checkpoint a failed run can go back to, for its message. Every checkpoint is good: a
/// run saves only after a step whose update stayed finite, or one that changed nothing.
fn last_good(run_dir: &Path) -> LastGood {
    LastGood(checkpoint::latest(run_dir).ok())
}

/// Freezes by the phase's groups; returns the model and the table to print.
fn enter_phase(model: StPi, run: &Setup, phase: usize, replicas: &mut Replicas) -> (StPi, String) {
    let p = &run.phases[phase];
    let model = set_trainable(model, &p.trainable);
    replicas.refresh(&model);
    let table = format!(
        "phase {} of {}: recipe {}, {} steps, losses {:?}\n{}",
        phase + 1,
        run.phases.len(),
        p.recipe,
        p.steps,
        p.loss,
        group_table(&model, &p.trainable, 0)
    );
    (model, table)
}

/// Each parameter's learning rate: its group's peak (`optim.group_lr`, else `optim.lr`) times
/// the schedule's factor.
struct LearningRates {
    base: f64,
    groups: BTreeMap<Group, f64>,
    schedule: Schedule,
}

impl LearningRates {
    fn new(config: &TrainConfig, total_steps: u64) -> Self {
        LearningRates {
            base: config.optim.lr,
            groups: config
                .optim
                .group_lr
                .iter()
                .map(|(name, lr)| (name.parse().expect("validated with the config"), *lr))
                .collect(),
            schedule: Schedule::new(&config.schedule, total_steps),
        }
    }

    /// The rate of the parameter at `path` in 0-based step `step`.
    fn of(&self, path: &str, step: u64) -> f64 {
        let peak = Group::of(path)
            .and_then(|g| self.groups.get(&g))
            .copied()
            .unwrap_or(self.base);
        peak * self.schedule.factor(step)
    }

    /// The base rate in step `step`, the one logged (groups with their own rate are scaled
    /// alike).
    fn base(&self, step: u64) -> f64 {
        self.base * self.schedule.factor(step)
    }
}

/// Writes the run's checkpoint at its current step.
fn save(run: &Setup, model: &StPi, retention: Retention) -> Result<PathBuf, CheckpointError> {
    let total = run.total_steps();
    let phase = phase_at(&run.phases, run.step.min(total.saturating_sub(1)));
    let trainer = TrainerState {
        format: checkpoint::FORMAT,
        stage: run.stage,
        phase,
        recipe: run.phases[phase].recipe.code().into(),
        step: run.step,
        seed: run.config().seed,
        cursor: run.cursor,
        skipped_nonfinite: run.skipped,
        config_sha256: checkpoint::sha256_hex(run.config_toml.as_bytes()),
    };
    let write_model = |p: &Path| save_safetensors(model, p, "", None).map_err(|e| e.to_string());
    let write_optimizer = |p: &Path| run.optim.save(p).map_err(|e| e.to_string());
    let write_ema = run
        .ema
        .as_ref()
        .map(|ema| move |p: &Path| ema.save(model, p));
    let ema_elements = run.ema.as_ref().map_or(0, |ema| ema.elements());
    // The trainer holds every parameter in f32; safetensors headers and trainer.json add a few
    // KB at most.
    let size = 4 * (model.num_params() + ema_elements) as u64
        + run.optim.state_bytes()
        + (run.config_toml.len() + run.norm_stats_json.len()) as u64;
    checkpoint::save(
        &run.run_dir,
        &Contents {
            write_model: &write_model,
            write_optimizer: &write_optimizer,
            write_ema: write_ema.as_ref().map(|w| w as checkpoint::WriteFile),
            trainer: &trainer,
            config_toml: &run.config_toml,
            norm_stats_json: &run.norm_stats_json,
            size,
        },
        retention,
    )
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
