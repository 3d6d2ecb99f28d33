//! `stpi-serve`: a trained ST-π behind openpi's websocket policy protocol.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use stpi_cli::args::PolicyArgs;
use stpi_cli::exit::{Tool, fail, message};
use stpi_serve::{Mapping, ServeError, ServeOptions, Server};
use stpi_train::policy::Policy;

/// Serve a trained ST-π to robots and simulators over openpi's websocket policy protocol, so
/// that `openpi_client.websocket_client_policy.WebsocketClientPolicy` drives it unchanged.
///
/// On connect the server sends a msgpack metadata frame (action horizon and dims, window,
/// image keys, …). Each binary request is an observation dict in openpi-client's
/// msgpack_numpy encoding; the reply holds `actions` (float32 [H, 8]: Δx, Δθ, gripper, Δt,
/// denormalised with the checkpoint's norm_stats.json), `server_timing`, and the plan's K
/// `captions`, `boxes` [K, 6] and `durations` [K]. An observation that cannot be used gets a
/// text frame naming the key and what was expected (openpi's client raises it as an error),
/// and the connection goes on. `{"reset": True}` starts a new episode, as does a new prompt.
/// `GET /healthz` answers 200.
///
/// The server keeps each connection's last W frames with their times (the client's
/// `--observation` timestamp key, else the server's clock at arrival) and plans on every
/// request: clients execute the chunk and ask again, as openpi's examples do.
///
/// Train the smoke stages, serve stage 3, and drive it with openpi-client (README, "Serving"):
///
///   scripts/smoke_train.sh
///   stpi-serve --checkpoint runs/smoke/stage3
///
/// DROID's keys on another port, reachable from other machines, with a key:
///
///   stpi-serve --checkpoint runs/stage3 --observation droid --host 0.0.0.0 --port 8001 \
///       --api-key "$STPI_API_KEY"
///
/// A mapping file names any other keys (unknown keys are errors):
///
///   views = ["cam/front", "cam/wrist"]      # in the model's view order
///   state = ["robot/joints", "robot/gripper"]  # concatenated
///   instruction = "prompt"                  # default
///   timestamp = "time"                      # optional, seconds
#[derive(Parser)]
#[command(version, about, long_about, verbatim_doc_comment)]
struct Cli {
    /// A run folder (its latest checkpoint) or a checkpoint folder (step-NNNNNNNN).
    #[arg(long, value_name = "RUN_OR_CHECKPOINT")]
    checkpoint: PathBuf,
    #[arg(long, default_value_t = 8000)]
    port: u16,
    /// The address to listen on; 0.0.0.0 for every interface.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Which observation keys are views, state and instruction: libero, droid, or a TOML
    /// mapping file.
    #[arg(long, default_value = "libero", value_name = "libero|droid|FILE")]
    observation: String,
    /// Require `Authorization: Api-Key <KEY>` (openpi-client's `api_key=`).
    #[arg(long, value_name = "KEY")]
    api_key: Option<String>,
    /// Refuse requests larger than this many bytes.
    #[arg(long, default_value_t = 32 << 20, value_name = "BYTES")]
    max_request_bytes: usize,
    /// T: Euler steps of the flow sampler per chunk.
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Seed of the sampler's noise; plan i of a connection uses seed + i (default: the
    /// checkpoint config's seed).
    #[arg(long)]
    seed: Option<u64>,
    #[command(flatten)]
    policy: PolicyArgs,
}

fn main() -> ExitCode {
    stpi_cli::pipe::end_on_closed_pipe();
    stpi_cli::allocator::keep_freed_memory();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => fail(&error),
    }
}

fn run(cli: Cli) -> Result<(), String> {
    let mapping = Mapping::resolve(&cli.observation).map_err(|e| format!("--observation {e}"))?;
    if cli.steps == 0 {
        return Err("--steps must be at least 1".into());
    }
    let (device, options) = cli.policy.resolve()?;
    let policy =
        Policy::open(&cli.checkpoint, &device, &options).map_err(|e| message(&e, Tool::Policy))?;
    let options = ServeOptions {
        mapping,
        api_key: cli.api_key,
        max_request_bytes: cli.max_request_bytes,
        steps: cli.steps,
        seed: cli.seed.unwrap_or(policy.trained.config.seed),
    };
    let address = format!("{}:{}", cli.host, cli.port);
    let server = Server::bind(&address, policy, device, options).map_err(|e| match e {
        ServeError::Policy(e) => message(&e, Tool::Policy),
        ServeError::Mapping { .. } => format!("--observation {e}"),
        ServeError::Bind { .. } => format!("--host/--port: {e}"),
    })?;
    let bound = server.local_addr().map_err(|e| e.to_string())?;
    // One line a script can wait for; the port is the bound one (`--port 0` picks a free one).
    println!("stpi-serve: listening on ws://{bound}");
    server.run()
}
