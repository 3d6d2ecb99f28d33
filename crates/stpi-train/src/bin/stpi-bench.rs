//! `stpi-bench`: throughput of the model's building blocks, printed as one JSON line.

use clap::{Parser, Subcommand};
use stpi_train::bench::{GemmaCase, gemma_forward_backward, matmul_gflops};
use stpi_train::device::DeviceChoice;

/// Time ST-π's building blocks on a chosen device and print the figures as JSON.
///
/// Compare against PyTorch with `scripts/bench_reference.py` using the same flags and thread
/// count (RAYON_NUM_THREADS here, --threads there); docs/performance.md has the procedure.
#[derive(Parser)]
#[command(version, about, long_about)]
struct Cli {
    /// Device to run on: flex (CPU), cuda:N (build with --features cuda) or wgpu.
    #[arg(long, default_value = "flex", global = true)]
    device: DeviceChoice,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Forward + backward of a Gemma decoder stack fed random embeddings under a causal mask.
    Gemma {
        #[arg(long, default_value_t = 256)]
        width: usize,
        #[arg(long, default_value_t = 4)]
        depth: usize,
        #[arg(long, default_value_t = 8)]
        heads: usize,
        #[arg(long, default_value_t = 1)]
        kv_heads: usize,
        #[arg(long, default_value_t = 32)]
        head_dim: usize,
        #[arg(long, default_value_t = 1024)]
        mlp: usize,
        #[arg(long, default_value_t = 128)]
        seq: usize,
        #[arg(long, default_value_t = 4)]
        batch: usize,
        /// Untimed steps before measuring.
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Timed steps; the median is reported.
        #[arg(long, default_value_t = 5)]
        iters: usize,
    },
}

fn main() {
    let cli = Cli::parse();
    let device = match cli.device.device() {
        Ok(device) => device,
        Err(message) => {
            eprintln!("error: --device: {message}");
            std::process::exit(2);
        }
    };
    match cli.command {
        Command::Gemma {
            width,
            depth,
            heads,
            kv_heads,
            head_dim,
            mlp,
            seq,
            batch,
            warmup,
            iters,
        } => {
            let case = GemmaCase {
                width,
                depth,
                heads,
                kv_heads,
                head_dim,
                mlp,
                seq,
                batch,
            };
            if let Err(e) = case.config().validate() {
                eprintln!("error: {e}");
                std::process::exit(2);
            }
            if iters == 0 || seq == 0 || batch == 0 {
                eprintln!("error: --iters, --seq and --batch must be at least 1");
                std::process::exit(2);
            }
            let timing = gemma_forward_backward(&case, &device, warmup, iters);
            let report = serde_json::json!({
                "impl": "stpi-burn",
                "device": format!("{:?}", cli.device),
                "threads": std::env::var("RAYON_NUM_THREADS").ok(),
                "config": case,
                "step_ms_median": timing.step_ms_median,
                "step_ms_min": timing.step_ms_min,
                "tokens_per_s": timing.tokens_per_s,
                "peak_rss_mb": timing.peak_rss_mb,
                "matmul_gflops": matmul_gflops(&device, 10),
            });
            println!("{report}");
        }
    }
}
