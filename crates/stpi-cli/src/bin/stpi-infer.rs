//! `stpi-infer`: the rolling-horizon execution of a trained ST-π over one recorded episode.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use stpi_cli::args::PolicyArgs;
use stpi_cli::exit::{Tool, message, run_on_pool};
use stpi_train::policy::Policy;
use stpi_train::policy::rollout::{RolloutOptions, plot_rollout, rollout, summary};

/// Run a trained ST-π over one episode the way the paper executes it, and write what it
/// planned and did.
///
/// At the current frame the observation window is built as the training loader builds it; the
/// VLM plans K prompts (each sub-task caption decoded greedily, with its 3D box and predicted
/// duration); the action expert samples an H-step chunk with T Euler steps of the fused dual
/// generator, reusing the plan's cached prefix; the chunk is denormalised with the
/// checkpoint's norm_stats.json and executed step by step. A new plan is made when the current
/// sub-task's predicted duration has elapsed or the chunk is used up, until the episode ends.
///
/// The episode is replayed open loop: the model sees the recorded frames, and the predicted
/// end-effector path is the recorded start position plus the predicted Δx, summed.
///
/// Everything comes from the checkpoint: the model, its config (data sources, tokenizer,
/// normalisation, window stride) and norm_stats.json. Relative paths in that config are
/// relative to the folder training ran in: run from there, or pass it as --root.
///
/// Train a smoke checkpoint, then run episode 0 of its first source with 10 Euler steps:
///
///   stpi-train --config configs/smoke/stage3.toml --run-dir runs/smoke/stage3
///   stpi-infer --checkpoint runs/smoke/stage3 --episode 0 --steps 10 \
///       --output runs/smoke/stage3/infer.json --plot runs/smoke/stage3/infer.png
///
/// Another source and episode, from a given checkpoint folder, only the spatial generator:
///
///   stpi-infer --checkpoint runs/smoke/stage3/checkpoints/step-00000008 --source 2 \
///       --episode 1 --generators spatial
///
/// The JSON holds one entry per plan (frame, K prompts with caption, box and duration, the
/// recorded targets at that frame, the denormalised H × action_dim chunk, the steps executed
/// and why it re-planned) and the predicted and recorded end-effector paths. The PNG shows
/// both paths from above (y against x) and from the side (z against x).
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    /// A run folder (its latest checkpoint) or a checkpoint folder (step-NNNNNNNN).
    #[arg(long, value_name = "RUN_OR_CHECKPOINT")]
    checkpoint: PathBuf,
    /// Episode position within the source (0-based).
    #[arg(long)]
    episode: usize,
    /// Index of the data source in the checkpoint's config (`[[data.sources]]`, 0-based).
    #[arg(long, default_value_t = 0)]
    source: usize,
    /// T: Euler steps of the flow sampler per chunk.
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Seed of the sampler's noise (default: the checkpoint config's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// The first current frame (default: the start of the episode's first sub-task).
    #[arg(long)]
    start_frame: Option<usize>,
    /// Stop after this many plans.
    #[arg(long)]
    max_plans: Option<usize>,
    /// Write the full report here as JSON.
    #[arg(long, value_name = "FILE")]
    output: Option<PathBuf>,
    /// Write the predicted and recorded end-effector paths here as a PNG.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    policy: PolicyArgs,
}

fn main() -> ExitCode {
    run_on_pool(run)
}

fn run(cli: Cli) -> Result<(), String> {
    let (device, options) = cli.policy.resolve()?;
    let policy =
        Policy::open(&cli.checkpoint, &device, &options).map_err(|e| message(&e, Tool::Policy))?;
    let options = RolloutOptions {
        source: cli.source,
        episode: cli.episode,
        steps: cli.steps,
        seed: cli.seed.unwrap_or(policy.trained.config.seed),
        start_frame: cli.start_frame,
        max_replans: cli.max_plans,
    };
    let report = rollout(&policy, &options, &device).map_err(|e| message(&e, Tool::Policy))?;
    print!("{}", summary(&report));
    if let Some(path) = &cli.output {
        let json = serde_json::to_string_pretty(&report).expect("plain data serialises");
        std::fs::write(path, json + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
        println!("report: {}", path.display());
    }
    if let Some(path) = &cli.plot {
        plot_rollout(&report, path).map_err(|e| e.to_string())?;
        println!("plot: {}", path.display());
    }
    Ok(())
}
