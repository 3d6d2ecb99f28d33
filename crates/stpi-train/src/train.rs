//! One stage of the recipe, from config to final checkpoint. Every decision (what trains, the
//! loss weights, the learning rate of each group, when to save) is made from the config before
//! the loop ([`crate::setup`]); a step reads top to bottom: batch → forward → losses → backward
//! → clip → step, then the loop logs and maybe checkpoints.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::GradientsAccumulator;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use stpi_data::loader::Loader;
use stpi_model::groups::{Group, set_trainable};
use stpi_model::import::save_safetensors;
use stpi_model::stpi::StPi;

use crate::checkpoint::{self, CheckpointError, Contents, Retention, TrainerState};
use crate::config::{ConfigError, Phase};
use crate::metrics::{LossSums, MetricsLog};
use crate::objective::Draw;
use crate::optimizer::{clip_factor, global_grad_norm};
use crate::replicas::Replicas;
use crate::schedule::Schedule;
use crate::setup::{Setup, setup};
use crate::signals::{StopRequest, StopSignal};
use crate::table::group_table;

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
    /// Ctrl-C or SIGTERM: saved, not finished.
    Interrupted { dir: PathBuf, signal: StopSignal },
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
    #[error(transparent)]
    LossPlot(#[from] crate::loss_plot::LossPlotError),
    #[error("{0}")]
    Refused(String),
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
}

pub(crate) fn refused(message: impl Into<String>) -> TrainError {
    TrainError::Refused(message.into())
}

/// Runs (or continues) one stage. `stop` is raised by Ctrl-C or SIGTERM
/// ([`crate::signals::listen`]).
pub fn train(options: &TrainOptions, stop: &StopRequest) -> Result<Outcome, TrainError> {
    let replicas = Replicas::new(&options.devices);
    let (run, mut model) = setup(options, replicas.device(0))?;
    let total = run.total_steps();
    if let Some(dir) = &run.resumed {
        println!("resuming {} at step {} of {total}", dir.display(), run.step);
        if run.step >= total {
            println!("stage {} is already complete ({total} steps)", run.stage);
            return Ok(Outcome::Finished(dir.clone()));
        }
    }
    let metrics_path = run.run_dir.join("metrics.jsonl");
    let mut metrics = MetricsLog::open(&metrics_path, run.step).map_err(|e| TrainError::Io {
        path: metrics_path.clone(),
        message: e.to_string(),
    })?;
    let mut trainer = Trainer {
        loader: run.loader()?,
        schedule: Schedule::new(&run.config().schedule, total),
        group_lr: run
            .config()
            .optim
            .group_lr
            .iter()
            .map(|(name, lr)| (name.parse().expect("validated with the config"), *lr))
            .collect(),
        run,
        replicas,
    };
    let progress = progress_bar(total, trainer.run.step);
    let quiet_every = (total / 10).max(1);
    let mut phase = usize::MAX;
    let mut last_saved = None;
    let mut skips = SkipBudget::new(
        &trainer.run.config().skip_nonfinite,
        total,
        trainer.run.skipped,
    );

    while trainer.run.step < total {
        if phase_at(&trainer.run.phases, trainer.run.step) != phase {
            phase = phase_at(&trainer.run.phases, trainer.run.step);
            let table;
            (model, table) = trainer.enter_phase(model, phase);
            progress.suspend(|| print!("{table}"));
        }
        let started = Instant::now();
        let report;
        (model, report) = trainer.step(model, phase)?;
        let run = &mut trainer.run;
        check_finite(&report, options.skip_nonfinite, &mut skips, run)?;
        if report.nonfinite.is_some() {
            run.skipped += 1;
        }
        run.step += 1;
        let step = run.step;

        let m = report.sums.metrics(
            step,
            run.phases[phase].recipe.code(),
            report.lr,
            report.grad_norm,
            report.samples as f64 / started.elapsed().as_secs_f64().max(1e-9),
            report.nonfinite.is_some(),
        );
        metrics.write(&m).map_err(|e| TrainError::Io {
            path: metrics_path.clone(),
            message: e.to_string(),
        })?;
        progress.set_position(step);
        let line = format!(
            "loss {:.4}  lr {:.2e}  {:.1} samples/s",
            m.loss, m.lr, m.samples_per_s
        );
        if progress.is_hidden() && (step.is_multiple_of(quiet_every) || step == total) {
            println!("step {step}/{total}  {line}");
        }
        progress.set_message(line);

        let every = run.config().checkpoint.every;
        let stop_after = options.stop_after.is_some_and(|s| step >= s);
        let signal = stop.get();
        if (every > 0 && step.is_multiple_of(every))
            || step == total
            || stop_after
            || signal.is_some()
        {
            let dir = save(run, &model)?;
            progress.suspend(|| println!("saved {}", dir.display()));
            last_saved = Some(dir.clone());
            // A signal during the last step leaves nothing to resume: finish the stage.
            if step < total {
                if let Some(signal) = signal {
                    progress.abandon();
                    return Ok(Outcome::Interrupted { dir, signal });
                }
                if stop_after {
                    progress.abandon();
                    return Ok(Outcome::Stopped(dir));
                }
            }
        }
    }
    progress.finish();
    if let Some(signal) = stop.get() {
        println!(
            "{} came during the last step; the stage is complete",
            signal.name()
        );
    }
    let run = &trainer.run;
    if run.skipped > 0 {
        println!(
            "{} step(s) skipped for non-finite values (--skip-nonfinite)",
            run.skipped
        );
    }
    let plot = run.run_dir.join("loss.png");
    match crate::loss_plot::plot_losses(&metrics_path, &plot)? {
        true => println!("loss curves: {}", plot.display()),
        false => println!("loss curves: none, no step logged a finite positive loss"),
    }
    Ok(Outcome::Finished(
        last_saved.expect("the last step always saves"),
    ))
}

/// The run and what its steps need beyond it.
struct Trainer {
    run: Setup,
    replicas: Replicas,
    loader: Loader,
    schedule: Schedule,
    group_lr: BTreeMap<Group, f64>,
}

/// What one optimizer step did.
struct StepReport {
    sums: LossSums,
    /// Before clipping; NaN when the loss was already non-finite.
    grad_norm: f64,
    /// The base rate at this step (groups with their own rate are scaled alike).
    lr: f64,
    samples: usize,
    /// What was not finite, when the update was not applied.
    nonfinite: Option<String>,
    /// The first parameter the applied update left non-finite.
    diverged: Option<String>,
}

/// How many more non-finite steps `--skip-nonfinite` may skip ([`crate::config::SkipConfig`]).
#[derive(Debug)]
struct SkipBudget {
    max_consecutive: u64,
    max_total: u64,
    consecutive: u64,
    total: u64,
}

impl SkipBudget {
    /// `skipped`: what the run skipped before it was resumed.
    fn new(config: &crate::config::SkipConfig, total_steps: u64, skipped: u64) -> Self {
        SkipBudget {
            max_consecutive: config.max_consecutive,
            max_total: config.max_total_for(total_steps),
            consecutive: 0,
            total: skipped,
        }
    }

    /// Counts one more skipped step; the limit it passes, if any.
    fn skip(&mut self) -> Result<(), String> {
        self.consecutive += 1;
        self.total += 1;
        if self.consecutive > self.max_consecutive {
            return Err(format!(
                "{} steps in a row were non-finite (skip_nonfinite.max_consecutive = {})",
                self.consecutive, self.max_consecutive
            ));
        }
        if self.total > self.max_total {
            return Err(format!(
                "{} steps of the stage were non-finite (skip_nonfinite.max_total = {})",
                self.total, self.max_total
            ));
        }
        Ok(())
    }

    /// A step whose update was applied ends a run of skips.
    fn applied(&mut self) {
        self.consecutive = 0;
    }
}

/// Whether the run may go on after `report`: not when the update left a parameter non-finite,
/// nor after a non-finite loss or gradient without `--skip-nonfinite` or past its limits.
fn check_finite(
    report: &StepReport,
    skip_nonfinite: bool,
    skips: &mut SkipBudget,
    run: &Setup,
) -> Result<(), TrainError> {
    let step = run.step + 1;
    if let Some(path) = &report.diverged {
        return Err(refused(format!(
            "step {step}: the update left `{path}` non-finite; stopping without saving it ({}). \
             Lower the learning rate (optim.lr, optim.group_lr) or the loss weights",
            last_good(&run.run_dir)
        )));
    }
    let Some(what) = &report.nonfinite else {
        skips.applied();
        return Ok(());
    };
    if !skip_nonfinite {
        return Err(refused(format!(
            "step {step}: non-finite {what}; stopping ({}). Lower the learning rate, check the \
             data with `stpi-data check`, or pass --skip-nonfinite to skip such batches",
            last_good(&run.run_dir)
        )));
    }
    skips.skip().map_err(|limit| {
        refused(format!(
            "step {step}: non-finite {what}; {limit}, so the run has diverged rather than met a \
             bad batch; stopping ({}). Lower the learning rate or check the data with \
             `stpi-data check`",
            last_good(&run.run_dir)
        ))
    })
}

/// The checkpoint a failed run can go back to, for its message. Every checkpoint is good: a
/// run saves only after a step whose update stayed finite, or one that changed nothing.
fn last_good(run_dir: &Path) -> String {
    checkpoint::latest(run_dir)
        .map(|d| format!("the last good checkpoint is {}", d.display()))
        .unwrap_or_else(|_| "no checkpoint was saved yet".into())
}

impl Trainer {
    /// Freezes by the phase's groups; returns the model and the table to print.
    fn enter_phase(&mut self, model: StPi, phase: usize) -> (StPi, String) {
        let run = &self.run;
        let p = &run.phases[phase];
        let model = set_trainable(model, &p.trainable);
        self.replicas.refresh(&model);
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

    /// One optimizer step: `accumulation` micro-batches per replica, forward, losses and
    /// backward on each, gradients summed, the global norm clipped, AdamW. Nothing is updated
    /// when a loss or the gradient norm is not finite.
    fn step(&mut self, mut model: StPi, phase: usize) -> Result<(StPi, StepReport), TrainError> {
        let run = &mut self.run;
        let config = &run.loaded.config;
        let (step, weights) = (run.step, run.phases[phase].loss);
        let width = self.replicas.len();
        let accumulation = config.optim.accumulation;
        let scale = 1.0 / (accumulation * width) as f64;

        let mut accumulator = GradientsAccumulator::new();
        let mut sums = LossSums::default();
        let mut nonfinite = None;
        let mut samples = 0;
        for micro in 0..accumulation {
            let mut batches = Vec::with_capacity(width);
            for r in 0..width {
                let batch = self.loader.next_batch()?;
                run.cursor = batch.cursor;
                batches.push(run.builder.build(&batch, self.replicas.device(r))?);
            }
            samples += batches.iter().map(|b| b.samples).sum::<usize>();
            let draws: Vec<Draw> = (0..width)
                .map(|r| Draw {
                    seed: config.seed,
                    step,
                    micro: (micro * width + r) as u64,
                })
                .collect();
            let results = self
                .replicas
                .run(&model, &batches, &weights, &draws, scale)
                .map_err(|e| refused(format!("step {}: {e}", step + 1)))?;
            for result in results {
                sums.add(&result.log);
                match result.grads {
                    None => nonfinite = Some(format!("loss {:?}", result.log)),
                    Some(grads) => accumulator.accumulate(&model, grads),
                }
            }
        }

        let factor = self.schedule.factor(step);
        let mut grads = accumulator.grads();
        let mut grad_norm = f64::NAN;
        let mut diverged = None;
        if nonfinite.is_none() {
            grad_norm = global_grad_norm(&model, &grads);
            if !grad_norm.is_finite() {
                nonfinite = Some(format!("gradient norm {grad_norm}"));
            }
        }
        if nonfinite.is_none() {
            let lr_of = |path: &str| {
                let peak = Group::of(path)
                    .and_then(|g| self.group_lr.get(&g))
                    .copied()
                    .unwrap_or(config.optim.lr);
                peak * factor
            };
            let clip = clip_factor(grad_norm, config.optim.clip_norm);
            (model, diverged) = run.optim.step(model, &mut grads, clip, &lr_of);
            self.replicas.refresh(&model);
        }
        let report = StepReport {
            sums,
            grad_norm,
            lr: config.optim.lr * factor,
            samples,
            nonfinite,
            diverged,
        };
        Ok((model, report))
    }
}

/// Writes the run's checkpoint at its current step.
fn save(run: &Setup, model: &StPi) -> Result<PathBuf, CheckpointError> {
    let total = run.total_steps();
    let phase = phase_at(&run.phases, run.step.min(total.saturating_sub(1)));
    let trainer = TrainerState {
        format: checkpoint::FORMAT,
        stage: run.stage.to_string(),
        phase,
        recipe: run.phases[phase].recipe.code().into(),
        step: run.step,
        seed: run.config().seed,
        cursor: run.cursor,
        skipped_nonfinite: run.skipped,
        config_sha256: checkpoint::sha256_hex(run.config_toml.as_bytes()),
    };
    let config = &run.config().checkpoint;
    let write_model = |p: &Path| save_safetensors(model, p, "", None).map_err(|e| e.to_string());
    let write_optimizer = |p: &Path| run.optim.save(p).map_err(|e| e.to_string());
    // The trainer holds every parameter in f32; safetensors headers and trainer.json add a few
    // KB at most.
    let size = 4 * model.num_params() as u64
        + run.optim.state_bytes()
        + (run.config_toml.len() + run.norm_stats_json.len()) as u64;
    checkpoint::save(
        &run.run_dir,
        &Contents {
            write_model: &write_model,
            write_optimizer: &write_optimizer,
            trainer: &trainer,
            config_toml: &run.config_toml,
            norm_stats_json: &run.norm_stats_json,
            size,
        },
        Retention {
            keep_last: config.keep_last,
            keep_every: config.keep_every,
        },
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
