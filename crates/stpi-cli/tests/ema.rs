//! `[ema]` end to end on the smoke configs: the average each checkpoint saves is the one
//! computed by hand from the weights the run recorded after each step (with gradient
//! accumulation, and equal on two data-parallel replicas), it holds exactly the groups the stage
//! trains, a run killed with SIGKILL and resumed saves the same `ema.safetensors` and
//! `SHA256SUMS` as an uninterrupted one, and `stpi-infer` and `stpi-convert export` use it unless
//! `--no-ema`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use safetensors::SafeTensors;
use serde_json::Value;
use stpi_model::groups::Group;
use stpi_train::checkpoint;
use stpi_train::stage::Stage;

mod support;

use support::{root, text, train_killed_in_save};

const TRAIN: &str = env!("CARGO_BIN_EXE_stpi-train");
const INFER: &str = env!("CARGO_BIN_EXE_stpi-infer");
const CONVERT: &str = env!("CARGO_BIN_EXE_stpi-convert");

fn scratch(name: &str) -> PathBuf {
    support::scratch("ema", name)
}

fn ok(binary: &str, args: &[&str]) -> String {
    let out = Command::new(binary)
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(out.status.success(), "{args:?} failed:\n{}", text(&out));
    text(&out)
}

/// `stpi-train --config <config> --run-dir <run> …`
fn train(config: &Path, run: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        run.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(TRAIN, &args)
}

/// A config in `dir` that includes the smoke config `base` and adds `extra`.
fn config(dir: &Path, name: &str, base: &str, extra: &str) -> PathBuf {
    let path = dir.join(name);
    let base = root().join(base);
    std::fs::write(&path, format!("include = {base:?}\n{extra}")).unwrap();
    path
}

/// Every tensor of a safetensors file as f32 by key.
fn floats(path: &Path) -> BTreeMap<String, Vec<f32>> {
    let bytes = std::fs::read(path).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    file.tensors()
        .into_iter()
        .map(|(key, view)| {
            let values = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (key, values)
        })
        .collect()
}

fn step_dir(run: &Path, step: u64) -> PathBuf {
    checkpoint::checkpoints_dir(run).join(checkpoint::step_name(step))
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn the_saved_average_is_the_hand_computed_ema_of_the_recorded_weights() {
    let dir = scratch("by-hand");
    // Every step saved, two micro-batches per step. The first two steps run without `[ema]`, so
    // the average starts from the weights of step 2 when the run resumes with it.
    let every_step = "[optim]\naccumulation = 2\n[checkpoint]\nevery = 1\nkeep_last = 20\n";
    let plain = config(&dir, "plain.toml", "configs/smoke/stage3.toml", every_step);
    let decay = 0.9;
    let with_ema = format!("{every_step}[ema]\ndecay = {decay}\n");
    let averaged = config(&dir, "ema.toml", "configs/smoke/stage3.toml", &with_ema);
    let run = dir.join("run");
    train(&plain, &run, &["--stop-after", "2"]);
    assert!(!checkpoint::has_ema(&step_dir(&run, 2)));
    let out = train(&averaged, &run, &["--resume"]);
    assert!(
        out.contains("has no ema.safetensors; the moving average starts from its weights"),
        "{out}"
    );

    let trained = Stage::RoboticFineTuning.trainable();
    let (keep, take) = (decay as f32, (1.0 - decay) as f32);
    let mut expected: BTreeMap<String, Vec<f32>> =
        floats(&step_dir(&run, 2).join(checkpoint::MODEL))
            .into_iter()
            .filter(|(key, _)| Group::of(key).is_some_and(|g| trained.contains(&g)))
            .collect();
    for step in 3..=8 {
        let weights = floats(&step_dir(&run, step).join(checkpoint::MODEL));
        for (key, average) in expected.iter_mut() {
            for (e, w) in average.iter_mut().zip(&weights[key]) {
                *e = keep * *e + take * w;
            }
        }
        let saved = floats(&step_dir(&run, step).join(checkpoint::EMA));
        // Exactly the tensors of the groups stage 3 trains: frozen ones have no average.
        assert_eq!(
            saved.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>(),
            "step {step}"
        );
        for (key, want) in &expected {
            assert_eq!(bits(&saved[key]), bits(want), "step {step}: {key}");
        }
        let moved = expected.iter().any(|(k, e)| bits(e) != bits(&weights[k]));
        assert!(moved, "step {step}: the average equals the weights");
    }

    // Two data-parallel replicas compute what accumulation over two does, the average included.
    let replicas = config(
        &dir,
        "replicas.toml",
        "configs/smoke/stage3.toml",
        "[ema]\ndecay = 0.9\n",
    );
    let accumulated = config(
        &dir,
        "accumulated.toml",
        "configs/smoke/stage3.toml",
        "[optim]\naccumulation = 2\n[ema]\ndecay = 0.9\n",
    );
    let (one, two) = (dir.join("one"), dir.join("two"));
    train(&accumulated, &one, &[]);
    train(&replicas, &two, &["--device", "flex,flex"]);
    let ema = |run: &Path| std::fs::read(step_dir(run, 8).join(checkpoint::EMA)).unwrap();
    assert!(ema(&one) == ema(&two), "the replicas' average differs");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_average_survives_a_sigkill_and_resume_bit_for_bit() {
    let dir = scratch("kill");
    // Stage 2: the average spans 2a and 2b, whose groups differ; checkpoints every 4 steps.
    let config = config(
        &dir,
        "stage2.toml",
        "configs/smoke/stage2.toml",
        "[ema]\ndecay = 0.9\n",
    );
    let (straight, killed) = (dir.join("straight"), dir.join("killed"));
    train(&config, &straight, &[]);

    // Stopped inside the step-8 save, just after ema.safetensors, and killed there.
    let (config_arg, run_arg) = (config.to_str().unwrap(), killed.to_str().unwrap());
    let args = ["--config", config_arg, "--run-dir", run_arg];
    train_killed_in_save(&args, 8, "ema.safetensors");
    assert!(
        checkpoint::latest(&killed)
            .unwrap()
            .ends_with("step-00000004")
    );

    let out = train(&config, &killed, &["--resume"]);
    assert!(out.contains("at step 4"), "{out}");
    for step in [4, 8] {
        let (a, b) = (step_dir(&straight, step), step_dir(&killed, step));
        let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
        assert!(
            read(&a, checkpoint::EMA) == read(&b, checkpoint::EMA),
            "step {step}: the average differs after the crash"
        );
        let sums = String::from_utf8(read(&a, checkpoint::SUMS)).unwrap();
        assert!(sums.contains("  ema.safetensors\n"), "{sums}");
        assert_eq!(sums.as_bytes(), read(&b, checkpoint::SUMS));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `stpi-infer` on episode 0 of the run's first source: the plans, without the run's paths.
fn plans(checkpoint: &Path, out: &Path, extra: &[&str]) -> Value {
    let mut args = vec![
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--episode",
        "0",
        "--steps",
        "4",
        "--output",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(INFER, &args);
    let report: Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
    report["plans"].clone()
}

/// A copy of the checkpoint at `from` whose `model.safetensors` holds the averages in place of
/// the weights they average, without `ema.safetensors`, its checksums rewritten.
fn averaged_copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for file in [
        checkpoint::OPTIMIZER,
        checkpoint::TRAINER,
        checkpoint::CONFIG,
    ] {
        std::fs::copy(from.join(file), to.join(file)).unwrap();
    }
    std::fs::copy(
        from.join(checkpoint::NORM_STATS),
        to.join(checkpoint::NORM_STATS),
    )
    .unwrap();
    let model = std::fs::read(from.join(checkpoint::MODEL)).unwrap();
    let ema = std::fs::read(from.join(checkpoint::EMA)).unwrap();
    let (model, ema) = (
        SafeTensors::deserialize(&model).unwrap(),
        SafeTensors::deserialize(&ema).unwrap(),
    );
    let mut tensors: BTreeMap<String, _> = model.tensors().into_iter().collect();
    for (key, view) in ema.tensors() {
        assert!(tensors.insert(key, view).is_some(), "an average of nothing");
    }
    safetensors::serialize_to_file(tensors, None, &to.join(checkpoint::MODEL)).unwrap();
    let files = [
        checkpoint::MODEL,
        checkpoint::OPTIMIZER,
        checkpoint::TRAINER,
        checkpoint::CONFIG,
        checkpoint::NORM_STATS,
    ];
    let sums: String = files
        .iter()
        .map(|f| {
            let hash = checkpoint::sha256_hex(&std::fs::read(to.join(f)).unwrap());
            format!("{hash}  {f}\n")
        })
        .collect();
    std::fs::write(to.join(checkpoint::SUMS), sums).unwrap();
}

#[test]
fn infer_and_export_use_the_average_unless_no_ema() {
    let dir = scratch("infer");
    // A low decay, so that eight steps leave the average well away from the weights.
    let config = config(
        &dir,
        "stage3.toml",
        "configs/smoke/stage3.toml",
        "[ema]\ndecay = 0.5\n",
    );
    let run = dir.join("run");
    train(&config, &run, &[]);
    let latest = checkpoint::latest(&run).unwrap();
    let direct = dir.join("direct").join("step-00000008");
    averaged_copy(&latest, &direct);

    let ema = plans(&run, &dir.join("ema.json"), &[]);
    let raw = plans(&run, &dir.join("raw.json"), &["--no-ema"]);
    assert_ne!(ema, raw, "--no-ema gave the average's actions");
    assert_eq!(ema, plans(&direct, &dir.join("direct.json"), &[]));

    let export = |from: &Path, name: &str, extra: &[&str]| {
        let out = dir.join(name);
        let mut args = vec![
            "export",
            from.to_str().unwrap(),
            "--output",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        (ok(CONVERT, &args), std::fs::read(&out).unwrap())
    };
    let (said, averaged) = export(&run, "ema.safetensors", &[]);
    assert!(said.contains("moving average, LoRA merged"), "{said}");
    let (said, weights) = export(&run, "raw.safetensors", &["--no-ema"]);
    assert!(!said.contains("moving average"), "{said}");
    assert!(averaged != weights, "--no-ema exported the average");
    assert!(averaged == export(&direct, "direct.safetensors", &[]).1);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `stpi-train --config <config> --dry-run`: whether it succeeded, and what it printed.
fn dry_run(config: &Path) -> (bool, String) {
    let out = Command::new(TRAIN)
        .args(["--config", config.to_str().unwrap(), "--dry-run"])
        .current_dir(root())
        .output()
        .unwrap();
    (out.status.success(), text(&out))
}

#[test]
fn the_decay_is_checked_and_the_dry_run_counts_the_average() {
    let dir = scratch("config");
    for (body, why) in [
        ("decay = 1.0", "a decay in (0, 1)"),
        ("decay = 0.0", "a decay in (0, 1)"),
        ("decay = -0.5", "a decay in (0, 1)"),
        ("decay = nan", "a decay in (0, 1)"),
        ("decy = 0.99", "decy"),
        ("", "decay"),
    ] {
        let path = config(
            &dir,
            "bad.toml",
            "configs/smoke/stage3.toml",
            &format!("[ema]\n{body}\n"),
        );
        let (ok, out) = dry_run(&path);
        assert!(
            !ok && out.contains("bad.toml") && out.contains(why),
            "{body}: {out}"
        );
        if !body.is_empty() && !body.starts_with("decy") {
            assert!(
                out.contains("bad.toml:3") && out.contains("ema.decay"),
                "{body}: {out}"
            );
        }
    }
    // The tiny model's average rounds to 0.00 GiB, so only the line is checked here (its sum is
    // checked in memory_plan's unit tests).
    let line = |out: &str, name: &str| {
        out.lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} line:\n{out}"))
            .to_string()
    };
    let (ok, without) = dry_run(&root().join("configs/smoke/stage3.toml"));
    assert!(ok && !without.contains("\nema "), "{without}");
    let path = config(
        &dir,
        "ema.toml",
        "configs/smoke/stage3.toml",
        "[ema]\ndecay = 0.99\n",
    );
    let (ok, with) = dry_run(&path);
    assert!(ok, "{with}");
    assert!(
        line(&with, "ema ").ends_with("f32 moving average of the weights the stage trains ([ema])"),
        "{with}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
