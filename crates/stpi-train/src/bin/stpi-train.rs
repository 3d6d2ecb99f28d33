//! `stpi-train`: the staged ST-π trainer.

use std::path::PathBuf;
use std::process::ExitCode;

use burn::tensor::Device;
use clap::Parser;
use stpi_model::groups::parameter_table;
use stpi_train::config::TrainConfig;

/// Train ST-π in the paper's three stages from a TOML config.
///
/// `--dry-run` resolves the config and prints the model configuration and the per-group
/// parameter table (group, parameters, trainable or frozen in the chosen stage) without
/// allocating any weights, so it works for the paper-scale config on any machine:
///
///   stpi-train --config configs/stage1.toml --dry-run
///   stpi-train --config configs/smoke/stage3.toml --stage 3 --dry-run
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    /// The run's TOML config (see configs/).
    #[arg(long)]
    config: PathBuf,
    /// 1, 2 (= 2a), 2a, 2b or 3; must agree with the config's `stage`.
    #[arg(long)]
    stage: Option<String>,
    /// Print the resolved configuration and parameter table, then exit.
    #[arg(long)]
    dry_run: bool,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let config = TrainConfig::load(&cli.config).map_err(|e| e.to_string())?;
    let stage = config
        .stage(&cli.config, cli.stage.as_deref())
        .map_err(|e| e.to_string())?;
    let model_config = config.model(&cli.config).map_err(|e| e.to_string())?;
    if !cli.dry_run {
        return Err(
            "only --dry-run is available in this version: the training loop is not built yet"
                .into(),
        );
    }
    println!("# {} — stage {stage}", cli.config.display());
    println!(
        "{}",
        toml::to_string_pretty(&model_config).map_err(|e| e.to_string())?
    );

    // Parameters are lazy: building the model reads no weights and allocates none.
    let model = model_config.init(&Device::default());
    let (table, _) = parameter_table(&model);
    let trainable = stage.trainable();
    println!("{:<18} {:>15}  stage", "group", "parameters");
    let mut totals = [0usize; 2];
    for (group, count) in table {
        let is_trainable = trainable.contains(&group);
        totals[usize::from(is_trainable)] += count;
        println!(
            "{:<18} {:>15}  {}",
            group.name(),
            thousands(count),
            if is_trainable { "trainable" } else { "frozen" }
        );
    }
    println!("{:<18} {:>15}", "trainable", thousands(totals[1]));
    println!("{:<18} {:>15}", "frozen", thousands(totals[0]));
    println!("{:<18} {:>15}", "total", thousands(totals[0] + totals[1]));
    Ok(())
}

fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}
