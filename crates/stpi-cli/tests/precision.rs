//! `[precision]` end to end on the smoke stage-3 config (every loss, LoRA, flow matching): a
//! bf16 run (frozen groups stored in bf16, activations in bf16, f32 master weights and AdamW
//! moments) trains like the f32 run within the tolerance README "Config reference" states, and
//! resumes exactly.

use std::path::{Path, PathBuf};
use std::process::Command;

use safetensors::SafeTensors;
use stpi_train::checkpoint;

mod support;

use support::{losses, root, straight_and_resumed, text};

fn scratch(name: &str) -> PathBuf {
    support::scratch("precision", name)
}

/// A config over the smoke stage 3 with `steps` steps at `precision` (both fields), saving
/// every 4 steps as the smoke stage does.
fn config(dir: &Path, precision: &str, steps: u64) -> PathBuf {
    let stage3 = root().join("configs/smoke/stage3.toml");
    let path = dir.join(format!("{precision}-{steps}.toml"));
    let text = format!(
        "include = {:?}\n\n[[phases]]\nrecipe = \"3\"\nsteps = {steps}\n\n\
         [precision]\nfrozen = \"{precision}\"\ncompute = \"{precision}\"\n",
        stage3.to_str().unwrap()
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn train(config: &Path, run: &Path, extra: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(["--config", config.to_str().unwrap()])
        .args(["--run-dir", run.to_str().unwrap()])
        .args(extra)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(out.status.success(), "{extra:?} failed:\n{}", text(&out));
    text(&out)
}

/// At every one of 50 steps the bf16 run's total loss is within 1 % of the f32 run's
/// (measured: at most 0.30 %, the two runs drawing the same batches, times and noise).
#[test]
fn a_bf16_run_trains_within_one_percent_of_the_f32_run_over_50_steps() {
    let dir = scratch("tolerance");
    let runs: Vec<_> = ["f32", "bf16"]
        .into_iter()
        .map(|p| {
            let run = dir.join(p);
            train(&config(&dir, p, 50), &run, &[]);
            losses(&run.join("metrics.jsonl"))
        })
        .collect();
    assert_eq!((runs[0].len(), runs[1].len()), (50, 50));
    let mut worst = 0.0f32;
    for (a, b) in runs[0].iter().zip(&runs[1]) {
        assert!(b.loss.is_finite(), "step {}: bf16 loss {}", b.step, b.loss);
        worst = worst.max((a.loss - b.loss).abs() / a.loss.abs());
    }
    println!("bf16 vs f32 over 50 steps: max relative loss difference {worst:.5}");
    assert!(worst < 0.01, "max relative loss difference {worst}");
    assert_ne!(runs[0], runs[1], "the bf16 run computed in f32");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every tensor of a checkpoint's model file, as raw bytes by key (all f32).
fn tensors(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(dir.join(checkpoint::MODEL)).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<_> = file
        .tensors()
        .into_iter()
        .map(|(k, v)| {
            assert_eq!(v.dtype(), safetensors::Dtype::F32, "{k}");
            (k, v.data().to_vec())
        })
        .collect();
    tensors.sort();
    tensors
}

#[test]
fn a_resumed_bf16_run_matches_an_uninterrupted_one_bit_for_bit() {
    let dir = scratch("resume");
    let config = config(&dir, "bf16", 8);
    let (straight, split) = straight_and_resumed(config.to_str().unwrap(), &dir);

    let (a, b) = (
        checkpoint::latest(&straight).unwrap(),
        checkpoint::latest(&split).unwrap(),
    );
    assert_eq!(a.file_name(), b.file_name());
    let saved = tensors(&a);
    assert!(saved == tensors(&b), "parameters differ after resume");
    // Stage 3 freezes the encoders and trains the expert: the first are stored in bf16 (saved
    // widened, so their low 16 bits are zero), the second keeps f32 master weights.
    let bf16_exact = |prefix: &str| {
        saved
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .flat_map(|(_, bytes)| bytes.chunks_exact(4))
            .all(|b| b[0] == 0 && b[1] == 0)
    };
    assert!(
        bf16_exact("vision."),
        "the frozen encoder is not stored in bf16"
    );
    assert!(
        !bf16_exact("expert."),
        "the trained expert lost its f32 master weights"
    );
    let optimizer = |d: &Path| std::fs::read(d.join(checkpoint::OPTIMIZER)).unwrap();
    assert!(optimizer(&a) == optimizer(&b), "optimizer state differs");
    assert_eq!(
        losses(&straight.join("metrics.jsonl")),
        losses(&split.join("metrics.jsonl"))
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
