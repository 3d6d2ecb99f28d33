//! `stpi-convert`: import published checkpoints (PaliGemma, π0.5, DINOv2, VGGT) into ST-π's
//! modules.

use std::path::PathBuf;
use std::process::ExitCode;

use burn::tensor::Device;
use clap::{Parser, Subcommand};
use stpi_cli::convert::import;
use stpi_cli::device::DeviceChoice;
use stpi_cli::exit::fail;
use stpi_model::import::publish::save_published;
use stpi_model::import::{Checkpoint, Layout, layout::Route, save_safetensors};
use stpi_train::trained::Trained;

/// Import published safetensors checkpoints into ST-π's modules.
///
/// A checkpoint is a `.safetensors` file, a sharded `model.safetensors.index.json`, or a
/// directory holding either (with its `config.json`). bf16/f16 weights are widened to f32.
/// Every key of the checkpoint is accounted for: loaded, deliberately ignored (with the
/// reason), or reported as unexpected; parameters the checkpoint lacks are reported as missing.
///
/// Examples:
///
///   stpi-convert inspect tests/fixtures/checkpoints/vggt
///
///   stpi-convert import --layout pi05 tests/fixtures/checkpoints/pi05 \
///       --model-config tests/fixtures/checkpoints/pi05/stpi_model.json --forward
///
///   stpi-convert import --layout paligemma /data/paligemma-3b-pt-224 --output weights/paligemma.safetensors
///
///   stpi-convert export runs/stage3 --output stpi-stage3.safetensors
///
///   stpi-convert export runs/stage3 --layout pi05 --output pi05/model.safetensors
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Load a checkpoint into the model of its layout and report every key.
    Import {
        /// Published layout: paligemma, pi05, dinov2, vggt, gemma or siglip.
        #[arg(long)]
        layout: Layout,
        /// The checkpoint file, index or directory.
        checkpoint: PathBuf,
        /// Model sizes in stpi's own JSON schema, for checkpoints whose config.json does not
        /// describe them (tiny test checkpoints); default: the checkpoint's config.json.
        #[arg(long)]
        model_config: Option<PathBuf>,
        /// Write the imported parameters as f32 safetensors under ST-π's module paths.
        #[arg(long)]
        output: Option<PathBuf>,
        /// Accept missing or unexpected keys instead of failing.
        #[arg(long)]
        allow_partial: bool,
        /// Run one forward pass on random inputs and print output shapes and time.
        #[arg(long)]
        forward: bool,
        /// Device: flex (CPU), cuda:N, wgpu, tch or tch:cuda:N.
        #[arg(long, default_value = "flex")]
        device: DeviceChoice,
    },
    /// Write a trained run's weights as one safetensors file, LoRA adapters merged into the
    /// VLM's projections. `native` (the default) keeps ST-π's module paths and loads back with
    /// `import --layout native`; a published layout (paligemma, pi05, dinov2, gemma, siglip)
    /// writes the parts that layout holds under the names its hub files use, so the file loads
    /// with HF `from_pretrained` or LeRobot, and back with `import --layout <it>`. A run
    /// trained with `[ema]` exports the moving average of its weights unless `--no-ema`.
    Export {
        /// A run folder (its latest checkpoint) or a checkpoint folder.
        checkpoint: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// The names to write under.
        #[arg(long, default_value = "native")]
        layout: Layout,
        /// Export the raw weights instead of their moving average.
        #[arg(long)]
        no_ema: bool,
    },
    /// List a checkpoint's tensors with dtype and shape, and where each layout would put them.
    Inspect {
        checkpoint: PathBuf,
        /// Show routing for this layout only.
        #[arg(long)]
        layout: Option<Layout>,
    },
}

fn main() -> ExitCode {
    stpi_cli::pipe::end_on_closed_pipe();
    stpi_cli::allocator::keep_freed_memory();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => fail(&message),
    }
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Import {
            layout,
            checkpoint,
            model_config,
            output,
            allow_partial,
            forward,
            device,
        } => {
            let device = device.device()?;
            let (model, report) = import(layout, &checkpoint, model_config.as_deref(), &device)
                .map_err(|e| e.to_string())?;
            print!("{}: {report}", checkpoint.display());
            println!("{} parameters", model.num_params());
            if !allow_partial {
                report
                    .strict()
                    .map_err(|e| format!("{}: {e}", checkpoint.display()))?;
            }
            if let Some(output) = output {
                model.save(layout, &output).map_err(|e| e.to_string())?;
                println!("wrote {}", output.display());
            }
            if forward {
                let (outputs, ms) = model.smoke_forward(&device);
                println!("forward: {outputs} in {ms:.1} ms");
            }
            Ok(())
        }
        Command::Export {
            checkpoint,
            output,
            layout,
            no_ema,
        } => {
            let trained = Trained::load(&checkpoint, &Device::default(), !no_ema)
                .map_err(|e| e.to_string())?;
            let tmp = output.with_extension("safetensors.tmp");
            if layout == Layout::Native {
                save_safetensors(&trained.model, &tmp, "", None).map_err(|e| e.to_string())?;
            } else {
                let metadata = Some([("format".to_string(), "pt".to_string())].into());
                let report = save_published(&trained.model, layout, "", &tmp, metadata)
                    .map_err(|e| format!("--layout {layout}: {e}"))?;
                println!("{layout}: {report}");
            }
            std::fs::rename(&tmp, &output).map_err(|e| format!("{}: {e}", output.display()))?;
            println!(
                "wrote {} from {} (step {}{}{})",
                output.display(),
                trained.dir.display(),
                trained.state.step,
                if trained.ema { ", moving average" } else { "" },
                if trained.config.lora.is_some() {
                    ", LoRA merged"
                } else {
                    ""
                }
            );
            Ok(())
        }
        Command::Inspect { checkpoint, layout } => {
            let file = Checkpoint::open(&checkpoint).map_err(|e| e.to_string())?;
            for key in file.keys() {
                let stored = file.get(key).expect("key listed by the checkpoint");
                let route = match layout.map(|l| l.route(key)) {
                    None => String::new(),
                    Some(Route::Import(targets)) => {
                        let paths: Vec<_> = targets.iter().map(|t| t.path.as_str()).collect();
                        format!("  → {}", paths.join(", "))
                    }
                    Some(Route::Ignore(why)) => format!("  (ignored: {why})"),
                    Some(Route::Unknown) => "  (unexpected)".to_string(),
                };
                println!("{key}  {:?} {:?}{route}", stored.dtype, stored.shape);
            }
            Ok(())
        }
    }
}
