//! Errors out of a binary: one line on stderr, `error: ` and the library's message with the
//! flag that sets the value at fault, then a non-zero exit status. The libraries' errors name
//! files, fields and values; which flag set them is known only here.

use std::process::ExitCode;

use stpi_train::checkpoint::CheckpointError;
use stpi_train::error::TrainError;

/// The binary whose flags the messages name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tool {
    Train,
    /// `stpi-infer` and `stpi-eval`: a checkpoint put to use.
    Policy,
}

/// A model binary's `main`: the allocator set up, the flags parsed, `run` on the compute pool
/// ([`stpi_kernels::on_compute_pool`]), and an error as one message and the failure status.
pub fn run_on_pool<C: clap::Parser + Send>(run: fn(C) -> Result<(), String>) -> ExitCode {
    crate::pipe::end_on_closed_pipe();
    crate::allocator::keep_freed_memory();
    let cli = C::parse();
    match stpi_kernels::on_compute_pool(|| run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => fail(&message),
    }
}

/// Prints `error: <message>` and gives the failure status.
pub fn fail(message: &str) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::FAILURE
}

/// `error`'s message with the flag hint `tool` gives.
pub fn message(error: &TrainError, tool: Tool) -> String {
    use TrainError as E;
    let hint = |hint: &str| format!("{error}{hint}");
    match error {
        E::ResumeAndInitFrom => {
            "--resume continues this run and --init-from starts it from another; give one".into()
        }
        E::RestartAndResume => {
            "--restart starts the run over and --resume continues it; give one".into()
        }
        E::RunFolderTaken { .. } => hint(
            "; continue it with --resume, start over with --restart (deletes its checkpoints \
             and metrics), or choose another --run-dir",
        ),
        E::ResumeStage { .. } => {
            hint(": --resume continues the same run; start a new stage from it with --init-from")
        }
        E::ResumeShape { .. } => hint(
            "; resume with the config the run started with, or start a new run with \
             --init-from",
        ),
        E::InitShape { .. } => format!("--init-from {error}"),
        E::NonFinite { .. } => hint("; or pass --skip-nonfinite to skip such batches"),
        E::Checkpoint(CheckpointError::Damaged { .. }) => match tool {
            Tool::Train => hint("; resume from an older one with --resume <dir>"),
            Tool::Policy => hint(
                "; pass an older checkpoint folder (<run>/checkpoints/step-NNNNNNNN) to \
                 --checkpoint",
            ),
        },
        E::NoCheckpoint { .. } => format!("--checkpoint {error}"),
        E::CheckpointInput { .. } => hint("; run from there, or pass that folder as --root"),
        E::SourceIndex { index, .. } | E::NoEpisodes { index, .. } => {
            format!("--source {index}: {error}")
        }
        E::EpisodeIndex { episode, .. } => format!("--episode {episode}: {error}"),
        E::StartFrame { start, .. } => format!("--start-frame {start}: {error}"),
        E::UnsupportedPrecision { config, .. } => match (tool, config) {
            (Tool::Train, _) => hint("; set those fields to \"f32\" under [precision]"),
            (Tool::Policy, Some(_)) => hint("; pass --precision f32"),
            (Tool::Policy, None) => format!("--precision {error}; pass --precision f32"),
        },
        E::Zero { option } => format!("--{} must be at least 1", option.replace('_', "-")),
        _ => error.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use stpi_train::error::LastGood;

    use super::*;

    #[test]
    fn each_binary_names_its_own_flag() {
        let damaged = TrainError::Checkpoint(CheckpointError::Damaged {
            path: PathBuf::from("run/checkpoints/step-00000004/model.safetensors"),
            message: "checksum mismatch".into(),
        });
        assert!(message(&damaged, Tool::Train).ends_with("with --resume <dir>"));
        assert!(message(&damaged, Tool::Policy).ends_with("to --checkpoint"));
        let nonfinite = TrainError::NonFinite {
            step: 3,
            what: "loss".into(),
            last_good: LastGood(None),
        };
        assert_eq!(
            message(&nonfinite, Tool::Train),
            "step 3: non-finite loss; stopping (no checkpoint was saved yet). Lower the learning \
             rate or check the data with `stpi-data check`; or pass --skip-nonfinite to skip \
             such batches"
        );
        let zero = TrainError::Zero {
            option: "batch_size",
        };
        assert_eq!(
            message(&zero, Tool::Policy),
            "--batch-size must be at least 1"
        );
        let flag = TrainError::UnsupportedPrecision {
            config: None,
            fields: "bf16".into(),
        };
        assert_eq!(
            message(&flag, Tool::Policy),
            "--precision bf16: this device cannot store and compute in bf16 (Burn reports no \
             bf16 support on it; wgpu's WGSL shaders have no bf16 type); pass --precision f32"
        );
        let table = TrainError::UnsupportedPrecision {
            config: Some(PathBuf::from("configs/stage3.toml")),
            fields: "compute = \"bf16\"".into(),
        };
        assert!(message(&table, Tool::Train).starts_with(
            "configs/stage3.toml: [precision] compute = \"bf16\": this device cannot"
        ));
        assert!(
            message(&table, Tool::Train).ends_with("set those fields to \"f32\" under [precision]")
        );
        // The library's own message names no flag.
        assert_eq!(zero.to_string(), "batch_size must be at least 1");
    }
}
