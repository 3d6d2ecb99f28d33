//! `stpi-train` end to end on the smoke configs and fixture datasets: the three stages chained,
//! freezing that holds across stages, exact resume (after `--stop-after`, after SIGKILL in the
//! middle of a checkpoint write, after Ctrl-C or SIGTERM), a signal in the last step, and the
//! refusals: damaged checkpoints, a resume that changes the model's shape, non-finite losses
//! past the skip limits.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use safetensors::SafeTensors;
use stpi_model::groups::Group;
use stpi_model::import::Layout;
use stpi_model::import::layout::Route;
use stpi_train::checkpoint;
use stpi_train::metrics;
use stpi_train::stage::Stage;

mod support;

use support::{losses, root, text, train_killed_in_save};

fn scratch(name: &str) -> PathBuf {
    support::scratch("train", name)
}

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stpi-train"));
    c.args(args).current_dir(root());
    c
}

fn run(args: &[&str]) -> Output {
    command(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(out.status.success(), "{args:?} failed:\n{}", text(&out));
    text(&out)
}

fn fails(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        !out.status.success(),
        "{args:?} should fail:\n{}",
        text(&out)
    );
    text(&out)
}

/// `stpi-train --config <config> --run-dir <run> …`
fn train(config: &str, run: &Path, extra: &[&str]) -> String {
    let run = run.to_str().unwrap();
    let mut args = vec!["--config", config, "--run-dir", run];
    args.extend_from_slice(extra);
    ok(&args)
}

/// Every tensor of a checkpoint's model file, as raw bytes by key.
fn tensors(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(dir.join(checkpoint::MODEL)).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    file.tensors()
        .into_iter()
        .map(|(k, v)| (k, v.data().to_vec()))
        .collect()
}

fn final_checkpoint(run: &Path) -> PathBuf {
    checkpoint::latest(run).unwrap()
}

/// Keys whose tensors differ between two checkpoints, restricted to those `keep` selects.
fn changed(a: &Path, b: &Path, keep: impl Fn(Group) -> bool) -> (usize, usize) {
    let (a, b) = (tensors(a), tensors(b));
    let mut counts = (0, 0);
    for (key, value) in &a {
        let Some(group) = Group::of(key) else {
            panic!("{key} is in no group")
        };
        if !keep(group) || key.contains(".lora.") {
            continue;
        }
        if b.get(key) == Some(value) {
            counts.0 += 1;
        } else {
            counts.1 += 1;
        }
    }
    counts
}

#[test]
#[expect(
    clippy::too_many_lines,
    reason = "one scenario end to end: three chained stages, each checked as it finishes"
)]
fn the_three_smoke_stages_chain_and_freezing_holds() {
    let dir = scratch("chain");
    let (s1, s2, s3) = (dir.join("s1"), dir.join("s2"), dir.join("s3"));
    train("configs/smoke/stage1.toml", &s1, &["--stage", "1"]);
    let init = s1.to_str().unwrap();
    let out = train(
        "configs/smoke/stage2.toml",
        &s2,
        &["--stage", "2", "--init-from", init],
    );
    assert!(
        out.contains("recipe 2a") && out.contains("recipe 2b"),
        "{out}"
    );
    let init = s2.to_str().unwrap();
    train(
        "configs/smoke/stage3.toml",
        &s3,
        &["--stage", "3", "--init-from", init],
    );

    for (run, steps) in [(&s1, 8), (&s2, 8), (&s3, 8)] {
        let m = metrics::read(&run.join("metrics.jsonl")).unwrap();
        assert_eq!(m.len(), steps, "{}", run.display());
        assert!(
            m.iter()
                .all(|m| m.loss.is_finite() && m.grad_norm.is_finite())
        );
        let png = std::fs::read(run.join("loss.png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        checkpoint::verify(&final_checkpoint(run)).unwrap();
    }
    // Every term a phase weights is logged, and only those.
    let m1 = metrics::read(&s1.join("metrics.jsonl")).unwrap();
    assert!(
        m1.iter()
            .all(|m| m.spatial.is_some() && m.lm.is_none() && m.flow.is_none())
    );
    let m2 = metrics::read(&s2.join("metrics.jsonl")).unwrap();
    let phases: Vec<&str> = m2.iter().map(|m| m.phase.as_str()).collect();
    assert_eq!(phases, ["2a", "2a", "2a", "2a", "2b", "2b", "2b", "2b"]);
    assert!(
        m2[..4]
            .iter()
            .all(|m| m.temporal.is_none() && m.lm.is_some())
    );
    assert!(m2[4..].iter().all(|m| m.temporal.is_some()));
    let m3 = metrics::read(&s3.join("metrics.jsonl")).unwrap();
    assert!(m3.iter().all(|m| m.flow.is_some() && m.temporal.is_some()));

    // What a stage freezes leaves the stage unchanged, bit for bit; what it trains moves.
    let (c1, c2, c3) = (
        final_checkpoint(&s1),
        final_checkpoint(&s2),
        final_checkpoint(&s3),
    );
    let trained_in_2 = |g: Group| {
        [Stage::BehaviourPlanning, Stage::TemporalPlanning]
            .iter()
            .any(|s| s.trainable().contains(&g))
    };
    let (same, moved) = changed(&c1, &c2, |g| !trained_in_2(g));
    assert!(
        same > 0 && moved == 0,
        "stage 2 moved {moved} frozen tensors"
    );
    let (_, moved) = changed(&c1, &c2, |g| trained_in_2(g) && g != Group::LlmLora);
    assert!(moved > 0, "stage 2 trained nothing");
    // Stage 3 starts from stage 2 with its adapters merged into `llm`, so compare the rest.
    let frozen_in_3 =
        |g: Group| !Stage::RoboticFineTuning.trainable().contains(&g) && g != Group::Llm;
    let (same, moved) = changed(&c2, &c3, frozen_in_3);
    assert!(
        same > 0 && moved == 0,
        "stage 3 moved {moved} frozen tensors"
    );
    let (_, moved) = changed(&c2, &c3, |g| g == Group::Expert);
    assert!(moved > 0, "stage 3 did not train the expert");

    // Optimizer state exists for exactly the trainable parameters.
    for (ckpt, stage) in [
        (&c1, Stage::RepresentationAlignment),
        (&c3, Stage::RoboticFineTuning),
    ] {
        let bytes = std::fs::read(ckpt.join(checkpoint::OPTIMIZER)).unwrap();
        let state = SafeTensors::deserialize(&bytes).unwrap();
        let paths: std::collections::BTreeSet<String> = state
            .names()
            .iter()
            .map(|k| k.rsplit_once(".exp_avg").unwrap().0.to_string())
            .collect();
        let trainable: std::collections::BTreeSet<String> = tensors(ckpt)
            .keys()
            .filter(|k| stage.trainable().contains(&Group::of(k).unwrap()))
            .cloned()
            .collect();
        assert_eq!(paths, trainable, "{}", ckpt.display());
    }

    // The exported stage-3 weights have the LoRA adapters folded in: no factor keys, and the
    // VLM projections differ from the unmerged base.
    let exported = dir.join("merged.safetensors");
    let convert = env!("CARGO_BIN_EXE_stpi-convert");
    let out = Command::new(convert)
        .args([
            "export",
            s3.to_str().unwrap(),
            "--output",
            exported.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("LoRA merged"), "{}", text(&out));
    let bytes = std::fs::read(&exported).unwrap();
    let merged = SafeTensors::deserialize(&bytes).unwrap();
    assert!(merged.names().iter().all(|k| !k.contains(".lora.")));
    let base = tensors(&c3);
    let q = "llm.layers.0.self_attn.q_proj.weight";
    assert_ne!(merged.tensor(q).unwrap().data(), base[q].as_slice());

    // Under π0.5's published names: the merged VLM projection under LeRobot's key, every name
    // routed by the pi05 import, and ST-π's own parts reported as left out.
    let published = dir.join("pi05.safetensors");
    let out = Command::new(convert)
        .args([
            "export",
            s3.to_str().unwrap(),
            "--layout",
            "pi05",
            "--output",
        ])
        .arg(&published)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("no place for fusion") && text(&out).contains("geometry"),
        "{}",
        text(&out)
    );
    let bytes = std::fs::read(&published).unwrap();
    let pi05 = SafeTensors::deserialize(&bytes).unwrap();
    let lerobot_q =
        "paligemma_with_expert.paligemma.model.language_model.layers.0.self_attn.q_proj.weight";
    assert_eq!(
        pi05.tensor(lerobot_q).unwrap().data(),
        merged.tensor(q).unwrap().data()
    );
    for name in pi05.names() {
        assert!(
            matches!(Layout::Pi05.route(name), Route::Import(_)),
            "{name}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Largest |Δ| per group between two checkpoints.
fn drift(a: &Path, b: &Path) -> BTreeMap<Group, f32> {
    let floats = |bytes: &[u8]| -> Vec<f32> {
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let (a, b) = (tensors(a), tensors(b));
    let mut out = BTreeMap::new();
    for (key, value) in &a {
        let worst = floats(value)
            .iter()
            .zip(floats(&b[key]))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        let entry = out.entry(Group::of(key).unwrap()).or_insert(0.0f32);
        *entry = entry.max(worst);
    }
    out
}

#[test]
fn group_learning_rates_apply_to_their_group_only() {
    let dir = scratch("group-lr");
    let config = dir.join("group_lr.toml");
    let base = root().join("configs/smoke/stage1.toml");
    std::fs::write(
        &config,
        format!("include = {base:?}\n\n[optim]\nlr = 1e-3\n[optim.group_lr]\n\"heads.spatial\" = 1e-30\n"),
    )
    .unwrap();
    let run = dir.join("run");
    train(config.to_str().unwrap(), &run, &[]);
    let root = checkpoint::checkpoints_dir(&run);
    let d = drift(&root.join("step-00000004"), &root.join("step-00000008"));
    assert!(d[&Group::HeadsSpatial] < 1e-20, "{d:?}");
    assert!(
        d[&Group::Fusion] > 1e-6 && d[&Group::PromptsSpatial] > 1e-6,
        "{d:?}"
    );
    assert_eq!(d[&Group::Vision], 0.0, "{d:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn pretrained_weights_named_in_the_config_are_imported() {
    let dir = scratch("pretrained");
    let source = dir.join("source");
    train("configs/smoke/stage1.toml", &source, &["--stop-after", "4"]);
    let weights = final_checkpoint(&source).join(checkpoint::MODEL);
    let base = root().join("configs/smoke/stage1.toml");
    let config = dir.join("pretrained.toml");
    std::fs::write(
        &config,
        format!(
            "include = {base:?}\n\n[[init.pretrained]]\nlayout = \"native\"\npath = {weights:?}\n"
        ),
    )
    .unwrap();
    let run = dir.join("run");
    let out = train(config.to_str().unwrap(), &run, &["--stop-after", "4"]);
    assert!(
        out.contains("imported") && out.contains("native layout"),
        "{out}"
    );
    // Frozen in stage 1, so still exactly the imported values.
    let (same, moved) = changed(&final_checkpoint(&source), &final_checkpoint(&run), |g| {
        !Stage::RepresentationAlignment.trainable().contains(&g)
    });
    assert!(
        same > 0 && moved == 0,
        "{moved} frozen tensors differ from the import"
    );

    // A published checkpoint of other sizes is refused with the key and both shapes.
    let pi05 = root().join("tests/fixtures/checkpoints/pi05");
    std::fs::write(
        &config,
        format!("include = {base:?}\n\n[[init.pretrained]]\nlayout = \"pi05\"\npath = {pi05:?}\n"),
    )
    .unwrap();
    let e = fails(&[
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        dir.join("bad").to_str().unwrap(),
    ]);
    assert!(e.contains("shape") && e.contains("pi05"), "{e}");
    std::fs::write(
        &config,
        format!("include = {base:?}\n\n[[init.pretrained]]\nlayout = \"llama\"\npath = {pi05:?}\n"),
    )
    .unwrap();
    let e = fails(&[
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        dir.join("bad").to_str().unwrap(),
    ]);
    assert!(
        e.contains("init.pretrained[0].layout") && e.contains("unknown layout"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn data_parallel_replicas_equal_gradient_accumulation() {
    let dir = scratch("replicas");
    let accumulate = dir.join("accumulate.toml");
    let base = root().join("configs/smoke/stage3.toml");
    std::fs::write(
        &accumulate,
        format!("include = {base:?}\n\n[optim]\nlr = 1e-3\naccumulation = 2\n"),
    )
    .unwrap();
    let (one, two) = (dir.join("one"), dir.join("two"));
    train(accumulate.to_str().unwrap(), &one, &[]);
    // One pool thread, which replica 0 holds while it waits for replica 1's kernels: it must
    // lend itself to the pool while it waits, or the run never ends.
    let out = command(&[
        "--config",
        "configs/smoke/stage3.toml",
        "--run-dir",
        two.to_str().unwrap(),
        "--device",
        "flex,flex",
    ])
    .env("RAYON_NUM_THREADS", "1")
    .output()
    .unwrap();
    assert!(out.status.success(), "two replicas failed:\n{}", text(&out));
    let (a, b) = (final_checkpoint(&one), final_checkpoint(&two));
    assert!(
        tensors(&a) == tensors(&b),
        "two replicas differ from accumulation over two"
    );
    assert_eq!(
        losses(&one.join("metrics.jsonl")),
        losses(&two.join("metrics.jsonl"))
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_resumed_run_matches_an_uninterrupted_one() {
    let dir = scratch("resume");
    let (straight, split) = (dir.join("straight"), dir.join("split"));
    // Stage 3: every loss, flow noise and times, LoRA, the loader mixing three sources.
    let config = "configs/smoke/stage3.toml";
    train(config, &straight, &[]);
    let out = train(config, &split, &["--stop-after", "3"]);
    assert!(out.contains("continue with --resume"), "{out}");
    assert_eq!(
        metrics::read(&split.join("metrics.jsonl")).unwrap().len(),
        3
    );
    let out = train(config, &split, &["--resume"]);
    assert!(
        out.contains("resuming") && out.contains("at step 3"),
        "{out}"
    );

    let (a, b) = (final_checkpoint(&straight), final_checkpoint(&split));
    assert_eq!(a.file_name(), b.file_name());
    assert!(tensors(&a) == tensors(&b), "parameters differ after resume");
    let optimizer = |d: &Path| std::fs::read(d.join(checkpoint::OPTIMIZER)).unwrap();
    assert!(
        optimizer(&a) == optimizer(&b),
        "optimizer state differs after resume"
    );
    assert_eq!(
        losses(&straight.join("metrics.jsonl")),
        losses(&split.join("metrics.jsonl"))
    );
    // Every file of the checkpoint, the statistics the resumed run read included.
    let sums = |d: &Path| std::fs::read_to_string(d.join(checkpoint::SUMS)).unwrap();
    assert_eq!(sums(&a), sums(&b));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_killed_while_saving_resumes_from_the_last_complete_checkpoint() {
    let dir = scratch("kill");
    let (straight, killed) = (dir.join("straight"), dir.join("killed"));
    let config = "configs/smoke/stage2.toml";
    train(config, &straight, &[]);

    // Checkpoints every 4 steps: stop inside the step-8 save, after model.safetensors.
    train_killed_in_save(
        &["--config", config, "--run-dir", killed.to_str().unwrap()],
        8,
        "model.safetensors",
    );
    let root = checkpoint::checkpoints_dir(&killed);
    let leftovers: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with(".tmp-step-00000008"))
        .collect();
    assert_eq!(
        leftovers.len(),
        1,
        "the interrupted save should be left half-written"
    );
    assert!(final_checkpoint(&killed).ends_with("step-00000004"));

    let out = train(config, &killed, &["--resume"]);
    assert!(out.contains("at step 4"), "{out}");
    let (a, b) = (final_checkpoint(&straight), final_checkpoint(&killed));
    assert!(
        tensors(&a) == tensors(&b),
        "parameters differ after the crash"
    );
    assert_eq!(
        losses(&straight.join("metrics.jsonl")),
        losses(&killed.join("metrics.jsonl"))
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn damaged_checkpoints_stage_mismatches_and_shape_changes_are_refused() {
    let dir = scratch("refuse");
    let run = dir.join("run");
    let run_arg = run.to_str().unwrap();
    train("configs/smoke/stage1.toml", &run, &["--stop-after", "4"]);
    let ckpt = final_checkpoint(&run);

    // Starting again in the same folder would overwrite the run.
    let e = fails(&[
        "--config",
        "configs/smoke/stage1.toml",
        "--run-dir",
        run_arg,
    ]);
    assert!(
        e.contains("already holds a run") && e.contains("--restart"),
        "{e}"
    );

    // A config that changes K.
    let changed = dir.join("changed.toml");
    let base = root().join("configs/smoke/stage1.toml");
    std::fs::write(
        &changed,
        format!(
            "include = {:?}\n\n[model]\npreset = \"tiny\"\nprompts = 3\n",
            base
        ),
    )
    .unwrap();
    let e = fails(&[
        "--config",
        changed.to_str().unwrap(),
        "--run-dir",
        run_arg,
        "--resume",
    ]);
    assert!(
        e.contains("model's shape") && e.contains("shape.prompts: 2 → 3"),
        "{e}"
    );

    let e = fails(&[
        "--config",
        "configs/smoke/stage2.toml",
        "--run-dir",
        run_arg,
        "--resume",
    ]);
    assert!(
        e.contains("stage 1 checkpoint") && e.contains("--init-from"),
        "{e}"
    );

    // Truncate the optimizer state: the checksum names the file.
    let optimizer = ckpt.join(checkpoint::OPTIMIZER);
    let bytes = std::fs::read(&optimizer).unwrap();
    std::fs::write(&optimizer, &bytes[..bytes.len() / 2]).unwrap();
    let e = fails(&[
        "--config",
        "configs/smoke/stage1.toml",
        "--run-dir",
        run_arg,
        "--resume",
    ]);
    assert!(
        e.contains("optimizer.safetensors") && e.contains("truncated or corrupted"),
        "{e}"
    );
    let e = fails(&[
        "--config",
        "configs/smoke/stage1.toml",
        "--run-dir",
        dir.join("none").to_str().unwrap(),
        "--resume",
    ]);
    assert!(e.contains("no checkpoint to resume from"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_non_finite_loss_stops_the_run_or_is_skipped_within_the_limits() {
    let dir = scratch("nonfinite");
    let base = root().join("configs/smoke/stage1.toml");
    // A spatial loss weight whose gradients square past f32: every step's norm is inf.
    let config = |name: &str, extra: &str| {
        let path = dir.join(name);
        std::fs::write(
            &path,
            format!(
                "include = {base:?}\n\n[[phases]]\nrecipe = \"1\"\nsteps = 8\n\
                 [phases.loss]\nspatial = 1e30\n{extra}"
            ),
        )
        .unwrap();
        path.to_str().unwrap().to_string()
    };
    let run = |config: &str, name: &str, extra: &[&str]| {
        let run = dir.join(name);
        let mut args = vec!["--config", config, "--run-dir", run.to_str().unwrap()];
        args.extend_from_slice(extra);
        (fails(&args), run)
    };

    let diverge = config("diverge.toml", "");
    let (e, _) = run(&diverge, "stop", &[]);
    assert!(
        e.contains("step 1: non-finite") && e.contains("no checkpoint was saved"),
        "{e}"
    );
    // The default total is 1% of the stage's steps, at least 1: the second skip stops 8 steps.
    let (e, stopped) = run(&diverge, "default", &["--skip-nonfinite"]);
    assert!(
        e.contains("step 2: non-finite")
            && e.contains("2 steps of the stage were non-finite (skip_nonfinite.max_total = 1)"),
        "{e}"
    );
    let m = metrics::read(&stopped.join("metrics.jsonl")).unwrap();
    assert!(m.len() == 1 && m[0].skipped, "{m:?}");

    let limited = config(
        "limited.toml",
        "\n[skip_nonfinite]\nmax_consecutive = 2\nmax_total = 100\n",
    );
    let (e, stopped) = run(&limited, "limited", &["--skip-nonfinite"]);
    assert!(
        e.contains("step 3: non-finite")
            && e.contains("3 steps in a row were non-finite (skip_nonfinite.max_consecutive = 2)")
            && e.contains("no checkpoint was saved"),
        "{e}"
    );
    assert!(checkpoint::latest(&stopped).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A run of `steps` steps of the smoke stage 1 in `dir`, started with its output piped.
fn spawn_long(dir: &Path, steps: u64, extra: &str) -> (std::process::Child, PathBuf) {
    let config = dir.join("long.toml");
    let base = root().join("configs/smoke/stage1.toml");
    std::fs::write(
        &config,
        format!("include = {base:?}\n\n[[phases]]\nrecipe = \"1\"\nsteps = {steps}\n{extra}"),
    )
    .unwrap();
    let run = dir.join("run");
    let child = command(&[
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        run.to_str().unwrap(),
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    (child, run)
}

/// Waits until `run` has logged `steps` steps, then sends `signal` (`INT`, `TERM`).
fn signal_after(child: &std::process::Child, run: &Path, steps: usize, signal: &str) {
    let metrics_path = run.join("metrics.jsonl");
    while std::fs::read_to_string(&metrics_path).map_or(0, |t| t.lines().count()) < steps {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

#[test]
fn ctrl_c_and_sigterm_save_a_checkpoint_and_exit_with_the_signal_status() {
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let dir = scratch(&format!("sig{signal}"));
        let (child, run) = spawn_long(&dir, 100_000, "");
        signal_after(&child, &run, 2, signal);
        let out = child.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(code), "SIG{signal}: {}", text(&out));
        assert!(
            text(&out).contains(&format!("interrupted (SIG{signal}); saved")),
            "{}",
            text(&out)
        );
        let saved = checkpoint::read_state(&final_checkpoint(&run)).unwrap();
        let logged = metrics::read(&run.join("metrics.jsonl")).unwrap().len() as u64;
        assert_eq!(saved.step, logged);
        // The run continues from there.
        let out = train(
            dir.join("long.toml").to_str().unwrap(),
            &run,
            &["--resume", "--stop-after", &(logged + 1).to_string()],
        );
        assert!(out.contains(&format!("at step {logged}")), "{out}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn a_signal_during_the_last_step_finishes_the_stage() {
    let dir = scratch("last-step");
    // Sent once step 7 of 8 is logged, the signal lands in step 8, which 16 micro-batches make
    // last far longer than the few milliseconds `kill` takes to start.
    let (child, run) = spawn_long(&dir, 8, "\n[optim]\naccumulation = 16\n");
    signal_after(&child, &run, 7, "TERM");
    let out = child.wait_with_output().unwrap();
    let out_text = text(&out);
    assert_eq!(out.status.code(), Some(0), "{out_text}");
    assert!(
        out_text.contains("SIGTERM: saving a checkpoint after this step")
            && out_text.contains("SIGTERM came during the last step; the stage is complete")
            && out_text.contains("done: ")
            && !out_text.contains("--resume"),
        "{out_text}"
    );
    assert!(run.join("loss.png").exists());
    assert!(final_checkpoint(&run).ends_with("step-00000008"));
    std::fs::remove_dir_all(&dir).unwrap();
}
