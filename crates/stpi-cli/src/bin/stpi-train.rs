//! `stpi-train`: the staged ST-π trainer.

use std::path::PathBuf;
use std::process::ExitCode;

use burn::tensor::Device;
use clap::Parser;
use stpi_cli::args::parse_memory_size;
use stpi_cli::device::DeviceList;
use stpi_cli::exit::{Tool, fail, message};
use stpi_model::stpi::StPiConfig;
use stpi_train::config::LoadedConfig;
use stpi_train::config::Phase;
use stpi_train::memory;
use stpi_train::memory_plan::{
    Dtype, PlanStep, gib, largest_micro_batch, plan, plan_table, policy_weights, split,
};
use stpi_train::precision::Precision;
use stpi_train::setup::{open_mixture, trained_in_stage};
use stpi_train::signals;
use stpi_train::stage::StageNumber;
use stpi_train::table::group_table;
use stpi_train::train::{Outcome, ResumeFrom, TrainOptions, train};

/// Train ST-π in the paper's three stages (SPEC §6) from a TOML config.
///
/// A run writes into its run folder (`--run-dir`, the config's `run_dir`, or
/// runs/<config name>): checkpoints/step-NNNNNNNN/ every `checkpoint.every` steps and at the
/// end, checkpoints/latest, metrics.jsonl (every loss term, lr, gradient norm and samples/s per
/// step) and loss.png.
///
/// The three stages, chained (the smoke configs train on the fixture datasets in minutes):
///
///   stpi-train --config configs/smoke/stage1.toml --stage 1
///   stpi-train --config configs/smoke/stage2.toml --stage 2 --init-from runs/smoke/stage1
///   stpi-train --config configs/smoke/stage3.toml --stage 3 --init-from runs/smoke/stage2
///
/// Continue an interrupted run (Ctrl-C and SIGTERM save a checkpoint after the step and exit
/// with 130 and 143; a killed run resumes from its last complete one):
///
///   stpi-train --config configs/smoke/stage1.toml --resume
///
/// Check a config and see what each stage trains, without allocating the model:
///
///   stpi-train --config configs/stage1.toml --dry-run
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    /// The run's TOML config (see configs/ and the README's config reference).
    #[arg(long)]
    config: PathBuf,
    /// 1, 2 or 3; must agree with the config's `stage`.
    #[arg(long, value_parser = StageNumber::parse)]
    stage: Option<StageNumber>,
    /// The run folder (default: the config's `run_dir`, else runs/<config file stem>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue this run from its latest checkpoint, or from the checkpoint folder given.
    #[arg(long, num_args = 0..=1, value_name = "CHECKPOINT")]
    resume: Option<Option<PathBuf>>,
    /// Start from another stage's final weights: a run folder (its latest checkpoint) or a
    /// checkpoint folder. LoRA adapters in it are merged into the base weights.
    #[arg(long, value_name = "RUN_OR_CHECKPOINT")]
    init_from: Option<PathBuf>,
    /// flex (CPU), cuda:N (build with --features cuda), wgpu (--features wgpu), tch or
    /// tch:cuda:N (--features tch). Several, comma-separated (cuda:0,cuda:1), train
    /// data-parallel: each optimizer step takes one micro-batch per device per accumulation step.
    #[arg(long, default_value = "flex")]
    device: DeviceList,
    /// Skip a batch whose loss or gradient is NaN/inf (counted and logged) instead of stopping,
    /// up to the config's `skip_nonfinite.max_consecutive` in a row and `max_total` in all.
    #[arg(long)]
    skip_nonfinite: bool,
    /// Save a checkpoint and stop once the stage has done this many steps (resume later).
    #[arg(long, value_name = "STEPS")]
    stop_after: Option<u64>,
    /// Start over in a run folder that already holds a run (deletes its checkpoints and
    /// metrics). Without it, such a folder is refused unless --resume is given.
    #[arg(long)]
    restart: bool,
    /// Print the resolved configuration, the per-phase parameter table and the memory plan
    /// per device (for as many devices as --device names), then exit.
    #[arg(long)]
    dry_run: bool,
    /// With --dry-run: each device's memory (80GiB, 96GB), to say whether the config fits and
    /// which micro-batch and accumulation reach its batch.
    #[arg(long, value_name = "SIZE", value_parser = parse_memory_size, requires = "dry_run")]
    device_memory: Option<f64>,
}

fn main() -> ExitCode {
    stpi_cli::pipe::end_on_closed_pipe();
    stpi_cli::allocator::keep_freed_memory();
    let cli = Cli::parse();
    if cli.dry_run {
        return match dry_run(&cli) {
            Ok(()) => ExitCode::SUCCESS,
            Err(message) => fail(&message),
        };
    }
    // Before any thread starts, so that every thread inherits the blocked signals.
    let stop = signals::listen();
    let devices = match cli.device.devices() {
        Ok(devices) => devices,
        Err(message) => return fail(&message),
    };
    let options = TrainOptions {
        config: cli.config,
        stage: cli.stage,
        run_dir: cli.run_dir,
        resume: cli.resume.map(|dir| match dir {
            Some(dir) => ResumeFrom::Dir(dir),
            None => ResumeFrom::Latest,
        }),
        init_from: cli.init_from,
        devices,
        skip_nonfinite: cli.skip_nonfinite,
        stop_after: cli.stop_after,
        restart: cli.restart,
        default_precision: cli.device.default_precision(),
    };
    match stpi_kernels::on_compute_pool(|| train(&options, &stop)) {
        Ok(Outcome::Finished(dir)) => {
            println!("done: {}", dir.display());
            ExitCode::SUCCESS
        }
        Ok(Outcome::Stopped(dir)) => {
            println!("stopped at {}; continue with --resume", dir.display());
            ExitCode::SUCCESS
        }
        Ok(Outcome::Interrupted { dir, signal }) => {
            println!(
                "interrupted ({}); saved {}; continue with --resume",
                signal.name(),
                dir.display()
            );
            ExitCode::from(signal.exit_code())
        }
        Err(e) => fail(&message(&e, Tool::Train)),
    }
}

fn dry_run(cli: &Cli) -> Result<(), String> {
    let loaded = LoadedConfig::load(&cli.config).map_err(|e| e.to_string())?;
    loaded.validate().map_err(|e| e.to_string())?;
    let stage = loaded.stage(cli.stage).map_err(|e| e.to_string())?;
    let phases = loaded.phases(stage).map_err(|e| e.to_string())?;
    let model_config = loaded.model().map_err(|e| e.to_string())?;
    // The datasets may live only where the run will: a missing one is a warning here, and
    // the sources that are present are opened to check the batch against their samples.
    match loaded.check_inputs() {
        Err(e) => println!("warning: {e} (a run would stop here)"),
        Ok(()) => {
            open_mixture(&loaded).map_err(|e| message(&e, Tool::Train))?;
        }
    }
    println!("# {} — stage {stage}, resolved", cli.config.display());
    println!("{}", loaded.resolved_toml());
    let floor = memory::micro_batch_floor(&model_config, loaded.config.data.batch_size);
    println!(
        "# model: one micro-batch of {} needs at least {} (pixels and one attention map)",
        loaded.config.data.batch_size,
        memory::human(floor)
    );
    println!(
        "{}",
        toml::to_string_pretty(&model_config).map_err(|e| e.to_string())?
    );

    // Parameters are lazy: building the model reads no weights and allocates none.
    let model = model_config.init(&Device::default());
    let lora = loaded
        .config
        .lora
        .map_or(0, |l| l.parameters(&model_config.llm));
    for (i, phase) in phases.iter().enumerate() {
        println!(
            "# phase {} of {}: recipe {}, {} steps, losses {:?}",
            i + 1,
            phases.len(),
            phase.recipe,
            phase.steps,
            phase.loss
        );
        print!("{}", group_table(&model, &phase.trainable, lora));
    }
    let precision = loaded
        .config
        .precision
        .resolve(cli.device.default_precision());
    memory_plan(cli, &loaded, &model_config, &phases, precision);
    let f32_size = match precision.frozen {
        Dtype::F32 => String::new(),
        _ => format!(
            " ({} in f32)",
            gib(policy_weights(&model_config, Dtype::F32))
        ),
    };
    println!(
        "# a policy of this model (stpi-infer, stpi-eval) holds {} of weights in {}{f32_size}",
        gib(policy_weights(&model_config, precision.frozen)),
        precision.frozen.name(),
    );
    Ok(())
}

/// How the plan's replicas sum their gradients, as its header says.
fn gradient_sum(all_reduce: bool) -> &'static str {
    if all_reduce {
        "the replicas all-reduce their gradients (NCCL assumed)"
    } else {
        "it gathers every replica's gradients"
    }
}

/// The memory plan of every phase on each of `--device`'s devices, and with `--device-memory`
/// the verdict: the largest phase decides.
fn memory_plan(
    cli: &Cli,
    loaded: &LoadedConfig,
    model: &StPiConfig,
    phases: &[Phase],
    precision: Precision,
) {
    let c = &loaded.config;
    let replicas = cli.device.0.len();
    let averaged = match c.ema {
        Some(_) => trained_in_stage(phases),
        None => Vec::new(),
    };
    let steps: Vec<PlanStep> = phases
        .iter()
        .map(|phase| PlanStep {
            trainable: &phase.trainable,
            lora: c.lora,
            loss: phase.loss,
            micro_batch: c.data.batch_size,
            accumulation: c.optim.accumulation,
            replicas,
            all_reduce: cli.device.all_reduces(),
            precision,
            checkpointing: c.memory.checkpointing,
            ema: &averaged,
        })
        .collect();
    let (frozen, compute) = (precision.frozen.name(), precision.compute.name());
    let sum = gradient_sum(cli.device.all_reduces());
    println!(
        "# memory plan per device: micro-batch {}, accumulation {}, {replicas} device(s), frozen \
         groups {frozen}, compute {compute} (with several, the first holds the optimizer and \
         {sum})",
        c.data.batch_size, c.optim.accumulation
    );
    let mut largest = (0.0, String::new());
    for (phase, step) in phases.iter().zip(&steps) {
        let planned = plan(model, step);
        println!("# phase {}:", phase.recipe);
        print!("{}", plan_table(&planned, step.precision));
        if planned.total() > largest.0 {
            largest = (planned.total(), phase.recipe.to_string());
        }
    }
    if let Some(capacity) = cli.device_memory {
        verdict(loaded, model, &steps, largest, capacity);
    }
}

/// Whether the largest phase (`largest`: its peak and recipe) fits `capacity` bytes per
/// device, the largest micro-batch that does, and the micro-batch × accumulation that reaches
/// the configured batch.
fn verdict(
    loaded: &LoadedConfig,
    model: &StPiConfig,
    steps: &[PlanStep],
    largest: (f64, String),
    capacity: f64,
) {
    let c = &loaded.config;
    let replicas = steps.first().map_or(1, |s| s.replicas);
    let (needed, recipe) = largest;
    let verdict = if needed <= capacity {
        format!("fits, {} to spare", gib(capacity - needed))
    } else {
        format!("does not fit, {} short", gib(needed - capacity))
    };
    println!(
        "# {} per device: phase {recipe} needs {} at micro-batch {}: {verdict}",
        gib(capacity),
        gib(needed),
        c.data.batch_size
    );
    match largest_micro_batch(model, steps, capacity) {
        Some(b) => println!("# largest micro-batch that fits: {b}"),
        None => println!("# not even a micro-batch of 1 fits"),
    }
    let samples = c.data.batch_size * c.optim.accumulation;
    let target = format!(
        "{samples} samples per optimizer step (data.batch_size {} × optim.accumulation {}) \
         on {replicas} device(s)",
        c.data.batch_size, c.optim.accumulation
    );
    match split(model, steps, samples, capacity) {
        Some(s) => {
            let needs = steps
                .iter()
                .map(|step| {
                    let step = PlanStep {
                        micro_batch: s.micro_batch,
                        accumulation: s.accumulation,
                        ..step.clone()
                    };
                    plan(model, &step).total()
                })
                .fold(0.0, f64::max);
            println!(
                "# suggested for {target}: micro-batch {} × accumulation {} per device \
                 (data.batch_size = {}, optim.accumulation = {}), needing {}",
                s.micro_batch,
                s.accumulation,
                s.micro_batch,
                s.accumulation,
                gib(needs)
            );
        }
        None => println!("# no micro-batch reaches {target} within {}", gib(capacity)),
    }
}
