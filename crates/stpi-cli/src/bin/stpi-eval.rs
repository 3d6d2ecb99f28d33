//! `stpi-eval`: the metrics of a trained ST-π over a dataset, as a table and as JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use stpi_cli::args::PolicyArgs;
use stpi_cli::exit::{Tool, message, run_on_pool};
use stpi_train::checkpoint;
use stpi_train::config::LoadedConfig;
use stpi_train::policy::metrics::{EvalOptions, MARKDOWN_HEADER, evaluate, markdown_row, table};
use stpi_train::policy::{Policy, open_sources};

/// Measure a trained ST-π on a dataset: every sample of its sources once, in a fixed order.
///
/// Metrics (means over all valid elements of the set):
///   captions    token accuracy and exact match, teacher-forced (argmax given the true
///               previous tokens) and greedy (decoded as at inference; --no-greedy skips it)
///   boxes       L1 over the valid values (m), centre L1, 3D IoU of the axis-aligned boxes
///               where the target has a size
///   durations   L1 (s)
///   actions     flow-matching loss (normalised units, flow times and noise drawn as in
///               training) and the MSE per action dim of chunks sampled with T Euler steps
///               against the recorded chunks, over their valid steps: normalised and
///               denormalised with the checkpoint's norm_stats.json
///   trajectory  of the sampled chunks (denormalised, all H steps): mean jerk ‖Δ³p‖ and the
///               spread (std) of the per-step displacement, beside the recorded chunks' figures
///
/// The data are the checkpoint config's sources, or those of another training config
/// (--config, e.g. one listing a held-out split); the model, tokenizer, normalisation and
/// sample shape always come from the checkpoint. Relative paths in a checkpoint's config are
/// relative to the folder training ran in: run from there, or pass it as --root.
///
///   stpi-train --config configs/smoke/stage3.toml --run-dir runs/smoke/stage3
///   stpi-eval --checkpoint runs/smoke/stage3 --steps 10 --json runs/smoke/stage3/eval.json
///
/// The first 4 batches of another config's data, with only the temporal generator:
///
///   stpi-eval --checkpoint runs/smoke/stage3 --config configs/smoke/stage3.toml \
///       --batches 4 --generators temporal
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    /// A run folder (its latest checkpoint) or a checkpoint folder (step-NNNNNNNN).
    #[arg(long, value_name = "RUN_OR_CHECKPOINT")]
    checkpoint: PathBuf,
    /// Take the data sources and batch size from this training config instead of the
    /// checkpoint's (the model, tokenizer, normalisation, stride and shapes stay the
    /// checkpoint's).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Stop after this many batches (default: every sample once).
    #[arg(long)]
    batches: Option<usize>,
    /// Samples per batch (default: the config's data.batch_size).
    #[arg(long)]
    batch_size: Option<usize>,
    /// T: Euler steps of the flow sampler per chunk.
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Seed of the flow times and noises (default: the checkpoint config's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Skip greedy caption decoding (caption_tokens extra VLM forwards per batch).
    #[arg(long)]
    no_greedy: bool,
    /// Write the report here as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Append the headline figures as one markdown table row to this file (with the table's
    /// header first when the file does not end in a table); scripts/ablations.sh builds its
    /// table this way.
    #[arg(long, value_name = "FILE")]
    markdown: Option<PathBuf>,
    /// The row's first cell for --markdown (default: the checkpoint path).
    #[arg(long)]
    label: Option<String>,
    #[command(flatten)]
    policy: PolicyArgs,
}

fn main() -> ExitCode {
    run_on_pool(run)
}

fn run(cli: Cli) -> Result<(), String> {
    let (device, options) = cli.policy.resolve()?;
    let to_message = |e| message(&e, Tool::Policy);
    let policy = Policy::open(&cli.checkpoint, &device, &options).map_err(to_message)?;
    let (sources, batch_size) = match &cli.config {
        Some(path) => {
            let loaded = LoadedConfig::load(path).map_err(|e| e.to_string())?;
            loaded.check_inputs().map_err(|e| e.to_string())?;
            let data = &loaded.config.data;
            let sources = open_sources(&data.sources, path).map_err(to_message)?;
            (sources, data.batch_size)
        }
        None => {
            let path = policy.trained.dir.join(checkpoint::CONFIG);
            let sources = open_sources(policy.sources(), &path).map_err(to_message)?;
            (sources, policy.trained.config.data.batch_size)
        }
    };
    let options = EvalOptions {
        batches: cli.batches,
        batch_size: cli.batch_size.unwrap_or(batch_size),
        steps: cli.steps,
        seed: cli.seed.unwrap_or(policy.trained.config.seed),
        greedy: !cli.no_greedy,
    };
    let report = evaluate(&policy, &sources, &options, &device).map_err(to_message)?;
    print!("{}", table(&report));
    if let Some(path) = &cli.json {
        let json = serde_json::to_string_pretty(&report).expect("plain data serialises");
        std::fs::write(path, json + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
        println!("report: {}", path.display());
    }
    if let Some(path) = &cli.markdown {
        let label = cli
            .label
            .clone()
            .unwrap_or_else(|| report.checkpoint.display().to_string());
        append_row(path, &markdown_row(&report, &label))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        println!("table row: {}", path.display());
    }
    Ok(())
}

/// Appends `row`, after the table header unless the file already ends in a table.
fn append_row(path: &std::path::Path, row: &str) -> std::io::Result<()> {
    let existing = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e),
    };
    let in_table = existing
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .is_some_and(|l| l.trim_start().starts_with('|'));
    let mut text = existing;
    if !in_table {
        if !text.is_empty() && !text.ends_with("\n\n") {
            text.push('\n');
        }
        text.push_str(MARKDOWN_HEADER);
    }
    text.push_str(row);
    std::fs::write(path, text)
}
