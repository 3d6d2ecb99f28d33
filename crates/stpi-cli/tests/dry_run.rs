//! `stpi-train --dry-run` on the committed configs, and config errors that name the file, the
//! line and the field.

use std::path::{Path, PathBuf};
use std::process::Command;

mod support;

use support::root;

fn train(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn dry_run_prints_the_group_table_for_smoke_and_paper_configs() {
    for config in [
        "configs/smoke/stage1.toml",
        "configs/smoke/stage2.toml",
        "configs/smoke/stage3.toml",
        "configs/stage1.toml",
        "configs/stage2.toml",
        "configs/stage3.toml",
    ] {
        let (ok, text) = train(&["--config", config, "--dry-run"]);
        assert!(ok, "{config}: {text}");
        assert!(
            text.contains("geometry.encoder") && text.contains("total"),
            "{config}: {text}"
        );
    }
    let (_, text) = train(&["--config", "configs/stage1.toml", "--dry-run"]);
    assert!(
        text.contains("vision                 412,442,352  frozen"),
        "{text}"
    );
    assert!(
        text.contains("fusion                   8,914,944  trainable"),
        "{text}"
    );
    let (_, text) = train(&["--config", "configs/stage3.toml", "--dry-run"]);
    assert!(
        text.contains("expert                 427,932,672  trainable"),
        "{text}"
    );
}

fn write(name: &str, body: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-dry-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    path
}

/// A config that includes the smoke stage 1 config and adds `body`.
fn over_stage1(name: &str, body: &str) -> PathBuf {
    let base = root().join("configs/smoke/stage1.toml");
    write(name, &format!("include = {base:?}\n{body}"))
}

fn dry(config: &Path, extra: &[&str]) -> (bool, String) {
    let mut args = vec!["--config", config.to_str().unwrap(), "--dry-run"];
    args.extend_from_slice(extra);
    train(&args)
}

#[test]
fn bad_configs_name_the_file_line_and_field() {
    // Unknown key, at its line.
    let c = over_stage1("unknown.toml", "\n[optim]\nlr = 1e-3\nlearning_rat = 3\n");
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("unknown.toml:5") && text.contains("learning_rat"),
        "{text}"
    );
    // Wrong type.
    let c = over_stage1("type.toml", "\n[optim]\nlr = \"fast\"\n");
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("type.toml:4") && text.contains("optim.lr"),
        "{text}"
    );
    // Missing required field: no file sets it, so the named file is blamed.
    let c = write(
        "missing.toml",
        "stage = \"1\"\n[model]\npreset = \"tiny\"\n",
    );
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("missing.toml") && text.contains("missing field `data`"),
        "{text}"
    );
    // A bad value in an included file points at that file.
    let (ok, text) = dry(
        &over_stage1("preset.toml", "\n[model]\npreset = \"huge\"\n"),
        &[],
    );
    assert!(
        !ok && text.contains("preset.toml:4") && text.contains("huge"),
        "{text}"
    );
    // An unknown parameter group.
    let c = over_stage1(
        "group.toml",
        "\n[[phases]]\nrecipe = \"1\"\nsteps = 2\ntrainable = [\"fusion\", \"decoder\"]\n",
    );
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("phases[0].trainable[1]")
            && text.contains("unknown parameter group `decoder`"),
        "{text}"
    );
    // A recipe outside the stage, and a stage that contradicts --stage.
    let c = over_stage1("recipe.toml", "\n[[phases]]\nrecipe = \"2b\"\nsteps = 2\n");
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("recipe.toml:4") && text.contains("not part of stage 1"),
        "{text}"
    );
    let (ok, text) = train(&[
        "--config",
        "configs/smoke/stage1.toml",
        "--stage",
        "3",
        "--dry-run",
    ]);
    assert!(
        !ok && text.contains("stage1.toml:3") && text.contains("but stage 3 was asked for"),
        "{text}"
    );
    // Out-of-range numbers.
    let c = over_stage1("beta.toml", "\n[optim]\nlr = 1e-3\nbeta2 = 1.5\n");
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("beta.toml:5") && text.contains("optim.beta2"),
        "{text}"
    );
    // LoRA trained without a [lora] table.
    let c = over_stage1(
        "lora.toml",
        "\n[[phases]]\nrecipe = \"1\"\nsteps = 2\ntrainable = [\"llm_lora\"]\n",
    );
    let (ok, text) = dry(&c, &[]);
    assert!(!ok && text.contains("[lora]"), "{text}");
    // An include cycle.
    let a = write("a.toml", "include = \"b.toml\"\n");
    write("b.toml", "include = \"a.toml\"\n");
    let (ok, text) = dry(&a, &[]);
    assert!(!ok && text.contains("cycle"), "{text}");

    let (ok, text) = train(&["--config", "configs/absent.toml", "--dry-run"]);
    assert!(!ok && text.contains("absent.toml"), "{text}");
}

#[test]
fn a_missing_dataset_is_a_warning_in_a_dry_run_and_an_error_in_a_run() {
    let c = over_stage1(
        "nodata.toml",
        "\n[[data.sources]]\nkind = \"scannet\"\npath = \"no/such/scans\"\n",
    );
    let (ok, text) = dry(&c, &[]);
    assert!(
        ok && text.contains("warning") && text.contains("data.sources[0].path"),
        "{text}"
    );
    let (ok, text) = train(&["--config", c.to_str().unwrap()]);
    assert!(
        !ok && text.contains("nodata.toml:5") && text.contains("no/such/scans does not exist"),
        "{text}"
    );
}

#[test]
fn values_no_one_means_are_refused_with_the_bound() {
    for (name, body, field, bound) in [
        ("lr.toml", "\n[optim]\nlr = 1e38\n", "optim.lr", "(0, 1]"),
        (
            "group_lr.toml",
            "\n[optim.group_lr]\nfusion = 10.0\n",
            "optim.group_lr.fusion",
            "(0, 1]",
        ),
        (
            "decay.toml",
            "\n[optim]\nweight_decay = 2.0\n",
            "optim.weight_decay",
            "[0, 1]",
        ),
        (
            "skips.toml",
            "\n[skip_nonfinite]\nmax_consecutive = 0\n",
            "skip_nonfinite.max_consecutive",
            "at least 1",
        ),
    ] {
        let (ok, text) = dry(&over_stage1(name, body), &[]);
        assert!(
            !ok && text.contains(&format!("{name}:4: field `{field}`")) && text.contains(bound),
            "{text}"
        );
    }
}

/// `[phases.loss] reduction` reaches the phase's objective, and only the two reductions exist.
#[test]
fn the_loss_reduction_is_a_phase_setting() {
    // Array tables replace the included ones: this is stage 1's phase with another reduction.
    let phase = |name: &str, reduction: &str| {
        over_stage1(
            name,
            &format!(
                "\n[[phases]]\nrecipe = \"1\"\nsteps = 8\n[phases.loss]\nreduction = {reduction}\n"
            ),
        )
    };
    let (ok, text) = dry(&phase("sum.toml", "\"sum\""), &[]);
    assert!(ok && text.contains("reduction: Sum"), "{text}");
    let (ok, text) = dry(&root().join("configs/smoke/stage3.toml"), &[]);
    assert!(ok && text.contains("reduction: Mean"), "{text}");
    let (ok, text) = dry(&phase("norm.toml", "\"l2\""), &[]);
    assert!(
        !ok && text.contains("norm.toml:7") && text.contains("`mean`") && text.contains("`sum`"),
        "{text}"
    );
}

#[test]
fn an_include_that_cannot_be_read_names_the_including_file_and_line() {
    let c = write(
        "includes.toml",
        "stage = \"1\"\ninclude = \"no/such.toml\"\n",
    );
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("includes.toml:2: field `include`") && text.contains("no/such.toml"),
        "{text}"
    );
}

/// The smoke stage 1 ScanNet source, with `extra` lines in its table.
fn scannet_source(extra: &str) -> String {
    let scans = root().join("datasets/scannet");
    format!(
        "\n[[data.sources]]\nkind = \"scannet\"\npath = {scans:?}\n{extra}\
         [data.sources.layout]\ndescriptions = \"ScanRefer_filtered_val.json\"\n"
    )
}

#[test]
fn loader_checks_run_in_a_dry_run() {
    // Every source weighted 0.
    let c = over_stage1("zero.toml", &scannet_source("weight = 0.0\n"));
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("zero.toml:6: field `data.sources[0].weight`")
            && text.contains("every weight is 0"),
        "{text}"
    );
    // A batch larger than the fixture's samples.
    let c = over_stage1("batch.toml", "\n[data]\nbatch_size = 1000\n");
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("batch.toml:4: field `data.batch_size`")
            && text.contains("found 1000"),
        "{text}"
    );
}

#[test]
fn shapes_that_no_device_could_hold_are_refused_naming_the_field() {
    let c = over_stage1(
        "frames.toml",
        "\n[model]\npreset = \"tiny\"\nframes = 100000\n",
    );
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("frames.toml:5: field `model.frames`")
            && text.contains("100000 makes one micro-batch")
            && text.contains("more than one device holds"),
        "{text}"
    );
    let c = over_stage1("huge_batch.toml", "\n[data]\nbatch_size = 1000000000\n");
    let (ok, text) = dry(&c, &[]);
    assert!(
        !ok && text.contains("huge_batch.toml:4: field `data.batch_size`")
            && text.contains("more than one device holds"),
        "{text}"
    );
    // The paper config's plan is printed.
    let (ok, text) = train(&["--config", "configs/stage1.toml", "--dry-run"]);
    assert!(
        ok && text.contains("one micro-batch of 64 needs at least"),
        "{text}"
    );
}

#[test]
fn the_data_tool_reads_every_config_as_the_trainer_does() {
    use stpi_data::config::DataFile;
    use stpi_train::config::LoadedConfig;
    let mut configs = Vec::new();
    for dir in ["configs", "configs/smoke", "configs/ablations"] {
        for entry in std::fs::read_dir(root().join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                configs.push(path);
            }
        }
    }
    let mut compared = 0;
    for path in configs {
        let file = DataFile::load(&path).unwrap_or_else(|e| panic!("{e}"));
        // Include fragments (paper.toml, smoke/common.toml) are no training config of their own.
        let Ok(loaded) = LoadedConfig::load(&path) else {
            continue;
        };
        let shape = loaded.model().unwrap().sample_shape();
        let data = &loaded.config.data;
        assert_eq!(file.shape, shape, "{}", path.display());
        assert_eq!(file.data, *data, "{}", path.display());
        assert_eq!(file.sample_config(), data.sample_config(&shape));
        assert_eq!(
            file.loader_config(),
            data.loader_config(loaded.config.seed, &shape)
        );
        compared += 1;
    }
    assert!(compared >= 6, "{compared} configs compared");
}

#[test]
fn device_memory_gives_a_verdict_and_the_micro_batch_that_fits() {
    let paper = [
        "--config",
        "configs/stage3.toml",
        "--stage",
        "3",
        "--dry-run",
        "--device-memory",
    ];
    let (ok, text) = train(&[&paper[..], &["80GiB"]].concat());
    assert!(ok, "{text}");
    for line in [
        "# memory plan per device: micro-batch 32, accumulation 1, 1 device(s)",
        "optimizer        3.41 GiB  AdamW",
        "# 80.00 GiB per device: phase 3 (robotic fine-tuning) needs",
        "does not fit",
        "# largest micro-batch that fits: ",
        "# suggested for 32 samples per optimizer step (data.batch_size 32 × optim.accumulation 1) \
         on 1 device(s): micro-batch 8 × accumulation 4 per device",
    ] {
        assert!(text.contains(line), "{line}\n{text}");
    }
    // Eight devices share the 32 samples; CUDA replicas all-reduce, so each holds one gradient
    // set, where Flex replicas gather eight on the first device.
    let eight = "cuda:0,cuda:1,cuda:2,cuda:3,cuda:4,cuda:5,cuda:6,cuda:7";
    let (ok, text) = train(&[&paper[..], &["96GB", "--device", eight]].concat());
    assert!(
        ok && text.contains("f32, 1 set(s) alive at once")
            && text.contains("on 8 device(s): micro-batch 4 × accumulation 1"),
        "{text}"
    );
    let flex = "flex,flex,flex,flex,flex,flex,flex,flex";
    let (ok, text) = train(&[&paper[..], &["96GB", "--device", flex]].concat());
    assert!(ok && text.contains("f32, 8 set(s) alive at once"), "{text}");
    // The smoke config fits anywhere.
    let (ok, text) = train(&[
        "--config",
        "configs/smoke/stage1.toml",
        "--dry-run",
        "--device-memory",
        "1GiB",
    ]);
    assert!(ok && text.contains(": fits, "), "{text}");

    for (bad, why) in [
        ("80XB", "unknown unit `XB`"),
        ("GiB", "expected a size such as 80GiB"),
    ] {
        let (ok, text) = train(&[&paper[..], &[bad]].concat());
        assert!(
            !ok && text.contains("--device-memory") && text.contains(why),
            "{bad}: {text}"
        );
    }
}

/// `stpi-train --dry-run | head` with the reader gone before the report is written: the
/// process ends on SIGPIPE like any Unix filter, without a panic message.
#[cfg(unix)]
#[test]
fn a_closed_pipe_ends_the_report_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;

    let mut child = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(["--config", "configs/stage3.toml", "--dry-run"])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Closed long before the child has read its config and printed anything.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    // SIGPIPE is 13 on Linux and macOS.
    assert_eq!(out.status.signal(), Some(13), "{:?}", out.status);
}

#[test]
fn the_plan_takes_the_devices_default_precision_unless_the_config_sets_it() {
    let paper = [
        "--config",
        "configs/stage3.toml",
        "--stage",
        "3",
        "--dry-run",
    ];
    let (ok, text) = train(&paper);
    assert!(ok, "{text}");
    for line in [
        "1 device(s), frozen groups f32, compute f32",
        "holds 13.72 GiB of weights in f32\n",
    ] {
        assert!(text.contains(line), "{line}\n{text}");
    }
    let (ok, text) = train(&[&paper[..], &["--device", "cuda:0"]].concat());
    assert!(ok, "{text}");
    for line in [
        "1 device(s), frozen groups bf16, compute bf16",
        "458.1 M trainable f32, 3243.1 M frozen bf16",
        "holds 6.86 GiB of weights in bf16 (13.72 GiB in f32)",
    ] {
        assert!(text.contains(line), "{line}\n{text}");
    }
    let config = over_stage1("precision.toml", "\n[precision]\ncompute = \"f32\"\n");
    let (ok, text) = dry(&config, &["--device", "cuda:0"]);
    assert!(
        ok && text.contains("frozen groups bf16, compute f32"),
        "{text}"
    );
    let config = over_stage1("precision-bad.toml", "\n[precision]\nmaster = \"f32\"\n");
    let (ok, text) = dry(&config, &[]);
    assert!(
        !ok && text.contains("precision-bad.toml:4") && text.contains("master"),
        "{text}"
    );
}
