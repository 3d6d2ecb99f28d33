//! `stpi-bench`: throughput of the model's building blocks and latency of inference, printed
//! as one JSON line.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use clap::{Parser, Subcommand};
use stpi_cli::bench::{
    GemmaCase, InferParts, LoaderCase, decode_rate, gemma_forward_backward, infer_latency,
    loader_throughput, matmul_gflops, mid_size, serve_latency, step_preset, training_step,
};
use stpi_cli::device::DeviceChoice;
use stpi_cli::exit::{self, Tool};
use stpi_data::config::DataFile;
use stpi_data::video::Av1Options;
use stpi_kernels::on_compute_pool;
use stpi_model::groups::ALL_GROUPS;
use stpi_model::recompute::Checkpointing;
use stpi_model::stpi::StPiConfig;
use stpi_train::error::TrainError;
use stpi_train::policy::{OpenOptions, Policy};
use stpi_train::precision::{self, Dtype, Precision};
use stpi_train::trained::Trained;

/// Time ST-π's building blocks on a chosen device and print the figures as JSON.
///
/// Compare against PyTorch with `scripts/bench_reference.py` using the same flags and thread
/// count (RAYON_NUM_THREADS here, --threads there); docs/performance.md has the procedure.
///
/// A full training step (VLM prefix, both generators, every loss, backward, clip, AdamW) on a
/// synthetic batch, at the smoke config or the mid-size one (compare the latter with
/// `scripts/bench_reference.py --stpi mid`):
///
///   stpi-bench step --preset mid --batch 2
///
/// Latency of one re-plan of the rolling-horizon scheme (plan, greedy captions, T Euler
/// steps), on a trained checkpoint or a randomly initialised preset:
///
///   stpi-bench infer --checkpoint runs/smoke/stage3 --steps 10
///   stpi-bench infer --preset mid --chunk-only   (against bench_reference.py --stpi mid --infer)
///   stpi-bench --device cuda:0 infer --preset paper --steps 10
///
/// Round trips through stpi-serve (openpi's websocket protocol on 127.0.0.1) against the same
/// plan called in process, with the trained model or a mid-size one:
///
///   stpi-bench serve --checkpoint runs/smoke/stage3 --iters 20
///   stpi-bench serve --checkpoint runs/smoke/stage3 --preset mid --iters 5
///
/// Samples per second of the data loader (decode both views of W frames, window, preprocess,
/// batch) on a data config's sources; `scripts/bench_compare.sh loader` runs LeRobot's beside it:
///
///   stpi-bench loader --data /work/bench/lerobot_bench/stpi.toml --workers 2
///
/// Frames/s of the in-process AV1 decoder on one LeRobot video (compare with
/// `scripts/bench_decode.py` on the same file and threads, or run both with
/// `scripts/bench_decode.sh`):
///
///   stpi-bench decode --video file-000.mp4 --frames 600 --threads 1 --window 4
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    /// Device to run on: flex (CPU), cuda:N (build with --features cuda), wgpu or tch[:cuda:N].
    #[arg(long, default_value = "flex", global = true)]
    device: DeviceChoice,
    /// Run Burn's composed ops instead of stpi's fused CPU kernels (matmul, GELU/GeGLU, RMS
    /// normalisation, masked softmax), to measure what the kernels gain.
    #[arg(long, global = true)]
    composed_ops: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Forward + backward of a Gemma decoder stack fed random embeddings under a causal mask.
    Gemma {
        #[command(flatten)]
        case: GemmaCase,
        /// Untimed steps before measuring.
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Timed steps; the median is reported.
        #[arg(long, default_value_t = 5)]
        iters: usize,
    },
    /// A full ST-π training step on a synthetic batch: forward, losses, backward, clip, AdamW.
    Step {
        /// tiny (the smoke config) or mid (91.8 M parameters, see bench.rs).
        #[arg(long, default_value = "tiny")]
        preset: String,
        #[arg(long, default_value_t = 2)]
        batch: usize,
        /// Untimed steps before measuring. A fresh process needs about five at `--preset mid`
        /// to reach its steady rate (the allocator's first-touch page faults).
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Timed steps; medians are reported.
        #[arg(long, default_value_t = 5)]
        iters: usize,
        /// Activations and matmul inputs in f32 or bf16 (with f32 master weights: every
        /// group trains, so none is stored in bf16).
        #[arg(long, default_value = "f32")]
        precision: Dtype,
        /// What the step keeps for backward: none, ops (Burn's gradient checkpointing) or
        /// layers (every transformer layer recomputed), as `[memory] checkpointing` says.
        #[arg(long, default_value = "none", value_parser = checkpointing)]
        checkpointing: Checkpointing,
    },
    /// Latency of one re-plan (plan, greedy captions, T Euler steps) on synthetic inputs.
    Infer {
        /// A run or checkpoint folder to time (default: a randomly initialised --preset).
        #[arg(long, value_name = "RUN_OR_CHECKPOINT")]
        checkpoint: Option<PathBuf>,
        /// tiny, mid (91.8 M parameters, `stpi-bench step`'s) or paper; ignored with
        /// --checkpoint.
        #[arg(long, default_value = "tiny")]
        preset: String,
        /// T: Euler steps per chunk.
        #[arg(long, default_value_t = 10)]
        steps: usize,
        #[arg(long, default_value_t = 1)]
        batch: usize,
        /// Untimed repetitions before measuring.
        #[arg(long, default_value_t = 1)]
        warmup: usize,
        /// Timed repetitions; medians (and the chunk's p90) are reported.
        #[arg(long, default_value_t = 5)]
        iters: usize,
        /// Every weight stored, and activations computed, in f32 or bf16.
        #[arg(long, default_value = "f32")]
        precision: Dtype,
        /// Time the action chunk (plan + T steps) only, not greedy captions and uncached
        /// sampling: what `scripts/bench_compare.sh infer` compares with PyTorch.
        #[arg(long)]
        chunk_only: bool,
    },
    /// Frames/s of the in-process AV1 decoder (RGB pictures) on one MP4 file.
    Decode {
        #[arg(long, value_name = "FILE.mp4")]
        video: PathBuf,
        /// Frames decoded in order from the first (at most the file's).
        #[arg(long, default_value_t = 600)]
        frames: usize,
        /// rav1d's n_threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// rav1d's max_frame_delay: frames decoded in parallel; 0 lets rav1d choose from the
        /// threads, as ffmpeg's libdav1d wrapper does.
        #[arg(long, default_value_t = 0)]
        frame_delay: usize,
        /// Also time random windows of this many consecutive frames (frames / W of them),
        /// each from a fresh decoder and through one kept open.
        #[arg(long)]
        window: Option<usize>,
        /// Repetitions; medians are reported.
        #[arg(long, default_value_t = 3)]
        passes: usize,
    },
    /// Round trips through stpi-serve (one client, 127.0.0.1) against the same plan in process.
    Serve {
        /// A run or checkpoint folder: its tokenizer, statistics and, with --preset checkpoint,
        /// its model.
        #[arg(long, value_name = "RUN_OR_CHECKPOINT")]
        checkpoint: PathBuf,
        /// checkpoint (the trained model), or mid: a randomly initialised mid-size model
        /// with the checkpoint's tokenizer and statistics.
        #[arg(long, default_value = "checkpoint")]
        preset: String,
        /// T: Euler steps per chunk.
        #[arg(long, default_value_t = 10)]
        steps: usize,
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Timed requests; p50 and p99 are reported.
        #[arg(long, default_value_t = 20)]
        iters: usize,
    },
    /// Samples per second of the data loader on a data config's sources.
    Loader {
        /// A data or training config (`[model]` and `[data]`); its sources are loaded.
        #[arg(long, value_name = "CONFIG")]
        data: PathBuf,
        #[command(flatten)]
        case: LoaderCase,
    },
}

fn main() {
    stpi_cli::pipe::end_on_closed_pipe();
    stpi_cli::allocator::keep_freed_memory();
    let cli = Cli::parse();
    stpi_kernels::set_enabled(!cli.composed_ops);
    let device = match cli.device.device() {
        Ok(device) => device,
        Err(message) => {
            eprintln!("error: --device: {message}");
            std::process::exit(2);
        }
    };
    // The server runs each request on the compute pool from its own thread, so the client
    // side must stay off the pool.
    if let Command::Serve {
        checkpoint,
        preset,
        steps,
        warmup,
        iters,
    } = &cli.command
    {
        let measured = bench_serve(checkpoint, preset, (*steps, *warmup, *iters), &device);
        return report(measured, &cli.device);
    }
    // The loader's workers are its own threads, not the compute pool's.
    if let Command::Loader { data, case } = &cli.command {
        return report(bench_loader(data, case), &cli.device);
    }
    on_compute_pool(move || run(cli, device));
}

fn run(cli: Cli, device: Device) {
    let measured = match cli.command {
        Command::Gemma {
            case,
            warmup,
            iters,
        } => bench_gemma(case, warmup, iters, &device),
        Command::Step {
            preset,
            batch,
            warmup,
            iters,
            precision,
            checkpointing,
        } => bench_step(
            &preset,
            batch,
            (precision, checkpointing),
            (warmup, iters),
            &device,
        )
        .map(|mut report| {
            report["fused_kernels"] = (!cli.composed_ops).into();
            report
        }),
        Command::Infer {
            checkpoint,
            preset,
            steps,
            batch,
            warmup,
            iters,
            precision,
            chunk_only,
        } => {
            let parts = if chunk_only {
                InferParts::Chunk
            } else {
                InferParts::Replan
            };
            bench_infer(
                checkpoint,
                preset,
                (steps, batch, precision),
                (warmup, iters, parts),
                &device,
            )
        }
        Command::Decode {
            video,
            frames,
            threads,
            frame_delay,
            window,
            passes,
        } => bench_decode(
            &video,
            (frames, window, passes),
            Av1Options {
                threads,
                frame_delay,
            },
        ),
        Command::Serve { .. } | Command::Loader { .. } => {
            unreachable!("run off the compute pool by main")
        }
    };
    report(measured, &cli.device);
}

fn report(measured: Result<serde_json::Value, Refusal>, device: &DeviceChoice) {
    match measured {
        Ok(mut report) => {
            report["impl"] = "stpi-burn".into();
            report["device"] = format!("{device:?}").into();
            report["threads"] = std::env::var("RAYON_NUM_THREADS").ok().into();
            println!("{report}");
        }
        Err(Refusal { message, status }) => {
            eprintln!("error: {message}");
            std::process::exit(status);
        }
    }
}

/// Why a benchmark did not run, and the exit status: 2 for a bad flag, 1 for a bad input.
struct Refusal {
    message: String,
    status: i32,
}

fn usage(message: impl Into<String>) -> Refusal {
    Refusal {
        message: message.into(),
        status: 2,
    }
}

fn bench_gemma(
    case: GemmaCase,
    warmup: usize,
    iters: usize,
    device: &Device,
) -> Result<serde_json::Value, Refusal> {
    case.config().validate().map_err(|e| usage(e.to_string()))?;
    if iters == 0 || case.seq == 0 || case.batch == 0 {
        return Err(usage("--iters, --seq and --batch must be at least 1"));
    }
    let timing = gemma_forward_backward(&case, device, warmup, iters);
    Ok(serde_json::json!({
        "config": case,
        "step_ms_median": timing.step_ms_median,
        "step_ms_min": timing.step_ms_min,
        "tokens_per_s": timing.tokens_per_s,
        "peak_rss_mb": timing.peak_rss_mb,
        "matmul_gflops": matmul_gflops(device, 10),
    }))
}

fn checkpointing(value: &str) -> Result<Checkpointing, String> {
    [
        Checkpointing::None,
        Checkpointing::Ops,
        Checkpointing::Layers,
    ]
    .into_iter()
    .find(|mode| mode.name() == value)
    .ok_or_else(|| format!("expected none, ops or layers, got {value}"))
}

/// Refuses a `--precision` the device cannot run, which would otherwise panic in the backend's
/// shader compiler at the first kernel.
fn runs_on(dtype: Dtype, device: &Device) -> Result<(), Refusal> {
    if precision::runs(dtype, device) {
        return Ok(());
    }
    let error = TrainError::UnsupportedPrecision {
        config: None,
        fields: dtype.name().into(),
    };
    // The policy binaries' message: their `--precision` is this one.
    Err(usage(exit::message(&error, Tool::Policy)))
}

fn bench_step(
    preset: &str,
    batch: usize,
    (precision, checkpointing): (Dtype, Checkpointing),
    (warmup, iters): (usize, usize),
    device: &Device,
) -> Result<serde_json::Value, Refusal> {
    let Some(config) = step_preset(preset) else {
        return Err(usage(format!("--preset {preset}: expected tiny or mid")));
    };
    if iters == 0 || batch == 0 {
        return Err(usage("--iters and --batch must be at least 1"));
    }
    runs_on(precision, device)?;
    let timing = training_step(
        &config,
        batch,
        device,
        precision,
        checkpointing,
        (warmup, iters),
    );
    Ok(serde_json::json!({
        "preset": preset,
        "precision": precision.name(),
        "checkpointing": checkpointing.name(),
        "timing": timing,
        "matmul_gflops": matmul_gflops(device, 10),
    }))
}

fn bench_infer(
    checkpoint: Option<PathBuf>,
    preset: String,
    (steps, batch, precision): (usize, usize, Dtype),
    (warmup, iters, parts): (usize, usize, InferParts),
    device: &Device,
) -> Result<serde_json::Value, Refusal> {
    if iters == 0 || steps == 0 || batch == 0 {
        return Err(usage("--iters, --steps and --batch must be at least 1"));
    }
    runs_on(precision, device)?;
    let model = match &checkpoint {
        Some(path) => {
            // Timing does not depend on which weights: the EMA, as inference would run.
            Trained::load(path, device, true)
                .map_err(|e| Refusal {
                    message: e.to_string(),
                    status: 1,
                })?
                .model
        }
        None => match preset.as_str() {
            "paper" => StPiConfig::paper().init(device),
            name => match step_preset(name) {
                Some(config) => config.init(device),
                None => {
                    return Err(usage(format!(
                        "--preset {name}: expected tiny, mid or paper"
                    )));
                }
            },
        },
    };
    let model = precision::apply(model, &ALL_GROUPS, Precision::uniform(precision));
    let timing = infer_latency(&model, (batch, steps), (warmup, iters), parts, device);
    Ok(serde_json::json!({
        "precision": precision.name(),
        "weight_mb": precision::weight_bytes(&model) as f64 / f64::from(1u32 << 20),
        "model": checkpoint.map_or(preset, |p| p.display().to_string()),
        "shape": model.config.shape,
        "timing": timing,
        "matmul_gflops": matmul_gflops(device, 10),
    }))
}

fn bench_decode(
    video: &Path,
    (frames, window, passes): (usize, Option<usize>, usize),
    options: Av1Options,
) -> Result<serde_json::Value, Refusal> {
    if frames == 0 || passes == 0 || options.threads == 0 || window == Some(0) {
        return Err(usage(
            "--frames, --passes, --threads and --window must be at least 1",
        ));
    }
    let timing = decode_rate(video, frames, window, options, passes).map_err(|e| Refusal {
        message: e.to_string(),
        status: 1,
    })?;
    Ok(serde_json::json!({
        "video": video.display().to_string(),
        "decoder": "rav1d",
        "asm": stpi_data::video::AV1_ASM,
        "decoder_threads": options.threads,
        "frame_delay": options.frame_delay,
        "timing": timing,
    }))
}

fn bench_serve(
    checkpoint: &Path,
    preset: &str,
    (steps, warmup, iters): (usize, usize, usize),
    device: &Device,
) -> Result<serde_json::Value, Refusal> {
    if iters == 0 || steps == 0 {
        return Err(usage("--iters and --steps must be at least 1"));
    }
    let open = || {
        let mut policy =
            Policy::open(checkpoint, device, &OpenOptions::default()).map_err(|e| Refusal {
                message: e.to_string(),
                status: 1,
            })?;
        match preset {
            "checkpoint" => {}
            "mid" => {
                let config = mid_size();
                policy.trained.model = config.init(device);
                policy.trained.model_config = config.clone();
                policy.builder.config = config;
            }
            other => {
                return Err(usage(format!(
                    "--preset {other}: expected checkpoint or mid"
                )));
            }
        }
        Ok(policy)
    };
    let (served, local) = (open()?, open()?);
    let shape = local.trained.model_config.shape.clone();
    let timing =
        serve_latency(served, &local, (steps, warmup, iters), device).map_err(|e| Refusal {
            message: e,
            status: 1,
        })?;
    Ok(serde_json::json!({
        "model": preset,
        "checkpoint": checkpoint.display().to_string(),
        "sampler_steps": steps,
        "shape": shape,
        "timing": timing,
    }))
}

fn bench_loader(data: &Path, case: &LoaderCase) -> Result<serde_json::Value, Refusal> {
    if case.batches == 0 || case.batch == 0 || case.workers == 0 || case.window == 0 {
        return Err(usage(
            "--batches, --batch, --workers and --window must be at least 1",
        ));
    }
    let bad_input = |message: String| Refusal { message, status: 1 };
    let file = DataFile::load(data).map_err(|e| bad_input(e.to_string()))?;
    let timing = loader_throughput(&file, case).map_err(|e| bad_input(e.to_string()))?;
    Ok(serde_json::json!({
        "data": data.display().to_string(),
        "case": case,
        "timing": timing,
    }))
}
