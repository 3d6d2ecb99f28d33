//! `stpi-infer` and `stpi-eval` end to end on a smoke stage-3 checkpoint trained here: the
//! shapes and ranges of their JSON, the plot a valid PNG of the documented size, the ablation
//! configs valid, `stpi-eval --markdown` and `stpi-bench infer` well formed, and the refusals
//! — damaged checkpoints, missing or inconsistent norm stats or config, out-of-range episode
//! and source indices, relative paths outside the training folder — each naming what is wrong.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;
use stpi_train::checkpoint;

mod support;

use support::{root, text};

fn scratch(name: &str) -> PathBuf {
    support::scratch("infer-eval", name)
}

fn run(binary: &str, args: &[&str]) -> Output {
    Command::new(binary)
        .args(args)
        .current_dir(root())
        .output()
        .unwrap()
}

fn ok(binary: &str, args: &[&str]) -> String {
    let out = run(binary, args);
    assert!(out.status.success(), "{args:?} failed:\n{}", text(&out));
    text(&out)
}

fn fails(binary: &str, args: &[&str]) -> String {
    let out = run(binary, args);
    assert!(
        !out.status.success(),
        "{args:?} should fail:\n{}",
        text(&out)
    );
    text(&out)
}

const TRAIN: &str = env!("CARGO_BIN_EXE_stpi-train");
const INFER: &str = env!("CARGO_BIN_EXE_stpi-infer");
const EVAL: &str = env!("CARGO_BIN_EXE_stpi-eval");
const BENCH: &str = env!("CARGO_BIN_EXE_stpi-bench");

/// The tiny model's K, H and action width (`StPiConfig::tiny`).
const K: usize = 2;
const H: usize = 4;
const ACTION_DIM: usize = 8;

/// One smoke stage-3 run shared by the tests of this file: its run folder.
fn trained_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let run = scratch("run").join("stage3");
        let run_arg = run.to_str().unwrap();
        ok(
            TRAIN,
            &[
                "--config",
                "configs/smoke/stage3.toml",
                "--run-dir",
                run_arg,
            ],
        );
        run
    })
}

/// A copy of the run's latest checkpoint folder, to damage.
fn checkpoint_copy(name: &str) -> PathBuf {
    let from = checkpoint::latest(trained_run()).unwrap();
    let to = scratch(name).join("step-00000008");
    std::fs::create_dir_all(&to).unwrap();
    for entry in std::fs::read_dir(&from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
    to
}

/// Rewrites `file` of a checkpoint and its checksum, so that only its content is wrong.
fn rewrite_consistently(dir: &Path, file: &str, content: &str) {
    std::fs::write(dir.join(file), content).unwrap();
    let sums = std::fs::read_to_string(dir.join(checkpoint::SUMS)).unwrap();
    let hash = checkpoint::sha256_hex(content.as_bytes());
    let sums: String = sums
        .lines()
        .map(|line| match line.split_once("  ") {
            Some((_, name)) if name == file => format!("{hash}  {name}\n"),
            _ => format!("{line}\n"),
        })
        .collect();
    std::fs::write(dir.join(checkpoint::SUMS), sums).unwrap();
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn number(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: expected a number, found {v}"));
    assert!(x.is_finite(), "{what} = {x}");
    x
}

/// A finite number in [lo, hi].
fn in_range(v: &Value, what: &str, lo: f64, hi: f64) -> f64 {
    let x = number(v, what);
    assert!(
        (lo..=hi).contains(&x),
        "{what} = {x}, expected [{lo}, {hi}]"
    );
    x
}

fn every_number_is_finite(v: &Value, at: &str) {
    match v {
        Value::Number(n) => assert!(n.as_f64().is_some_and(f64::is_finite), "{at}: {n}"),
        Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                every_number_is_finite(item, &format!("{at}[{i}]"));
            }
        }
        Value::Object(fields) => {
            for (k, item) in fields {
                every_number_is_finite(item, &format!("{at}.{k}"));
            }
        }
        _ => {}
    }
}

fn points(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let p = p.as_array().unwrap();
            assert_eq!(p.len(), 3);
            [0, 1, 2].map(|i| number(&p[i], "trajectory point"))
        })
        .collect()
}

/// Width and height of a PNG file, after checking its signature and decoding every pixel.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert!(
        bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
        "{} is not a PNG",
        path.display()
    );
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    (info.width, info.height)
}

fn check_rollout(report: &Value, episode_frames: usize) {
    every_number_is_finite(report, "report");
    assert_eq!(report["prompts"], K);
    assert_eq!(report["horizon"], H);
    assert_eq!(report["action_dim"], ACTION_DIM);
    assert_eq!(report["frames"], episode_frames);
    let plans = report["plans"].as_array().unwrap();
    assert!(!plans.is_empty());
    let mut executed = 0;
    let mut frame = plans[0]["frame"].as_u64().unwrap() as usize;
    for plan in plans {
        assert_eq!(plan["frame"], frame, "plans follow each other");
        let prompts = plan["prompts"].as_array().unwrap();
        assert_eq!(prompts.len(), K);
        for p in prompts {
            assert!(p["caption"].is_string());
            assert!(p["tokens"].as_array().unwrap().len() <= 4);
            assert_eq!(p["center"].as_array().unwrap().len(), 3);
            assert_eq!(p["size"].as_array().unwrap().len(), 3);
            number(&p["duration_s"], "duration_s");
        }
        let chunk = plan["chunk"].as_array().unwrap();
        assert_eq!(chunk.len(), H);
        for row in chunk {
            assert_eq!(row.as_array().unwrap().len(), ACTION_DIM);
        }
        let steps = plan["executed_steps"].as_u64().unwrap() as usize;
        assert!((1..=H).contains(&steps), "{steps} steps executed");
        assert_eq!(plan["recorded_actions"].as_array().unwrap().len(), steps);
        let why = plan["replanned"].as_str().unwrap();
        assert!(
            ["duration", "chunk_used", "episode_end"].contains(&why),
            "{why}"
        );
        if why == "chunk_used" {
            assert_eq!(steps, H);
        }
        executed += steps;
        frame += steps;
    }
    assert_eq!(plans.last().unwrap()["replanned"], "episode_end");
    let tr = &report["trajectory"];
    let (predicted, recorded) = (points(&tr["predicted"]), points(&tr["recorded"]));
    let frames = tr["frames"].as_array().unwrap();
    assert_eq!(predicted.len(), executed + 1);
    assert_eq!(recorded.len(), predicted.len());
    assert_eq!(frames.len(), predicted.len());
    assert_eq!(frames.last().unwrap(), episode_frames - 1);
    assert_eq!(
        predicted[0], recorded[0],
        "the path starts at the recorded pose"
    );
    // The fixtures' actions vary within an episode, so a model trained for 8 smoke steps is
    // centimetres off (46 mm when measured). A path error near 0 would mean the predicted
    // actions were not the model's: a denormalisation that maps everything onto the recording.
    in_range(&tr["mean_error_m"], "mean_error_m", 1e-3, 10.0);
}

#[test]
fn infer_plans_samples_and_plots_an_episode() {
    let run = trained_run();
    let out = scratch("infer");
    let (report, plot) = (out.join("infer.json"), out.join("infer.png"));
    let stdout = ok(
        INFER,
        &[
            "--checkpoint",
            run.to_str().unwrap(),
            "--episode",
            "0",
            "--steps",
            "4",
            "--output",
            report.to_str().unwrap(),
            "--plot",
            plot.to_str().unwrap(),
        ],
    );
    assert!(stdout.contains("plan 0 at frame 0"), "{stdout}");
    let r = json(&report);
    // DROID fixture episode 0: 6 frames, sub-tasks from frame 0.
    check_rollout(&r, 6);
    assert_eq!(r["trained_steps"], 8);
    assert_eq!(r["plans"][0]["targets"][0]["caption"], "grasp the marker");
    assert_eq!(png_size(&plot), (1600, 516));

    // Another source, a given checkpoint folder, one generator: still well formed.
    let folder = checkpoint::latest(run).unwrap();
    let report2 = out.join("infer2.json");
    ok(
        INFER,
        &[
            "--checkpoint",
            folder.to_str().unwrap(),
            "--source",
            "2",
            "--episode",
            "1",
            "--steps",
            "2",
            "--generators",
            "spatial",
            "--output",
            report2.to_str().unwrap(),
        ],
    );
    check_rollout(&json(&report2), 6);
}

#[test]
#[expect(
    clippy::too_many_lines,
    reason = "one range check per reported metric, listed where a reader looks for them"
)]
fn eval_reports_every_metric_in_range() {
    let run = trained_run();
    let out = scratch("eval");
    let report = out.join("eval.json");
    let stdout = ok(
        EVAL,
        &[
            "--checkpoint",
            run.to_str().unwrap(),
            "--steps",
            "3",
            "--json",
            report.to_str().unwrap(),
        ],
    );
    for row in ["caption exact match (greedy)", "box 3D IoU", "mean jerk"] {
        assert!(stdout.contains(row), "{row} missing from\n{stdout}");
    }
    let r = json(&report);
    every_number_is_finite(&r, "report");
    assert!(r["samples"].as_u64().unwrap() > 0);
    let captions = &r["captions"];
    for key in [
        "token_accuracy_teacher_forced",
        "exact_match_teacher_forced",
        "token_accuracy_greedy",
        "exact_match_greedy",
    ] {
        in_range(&captions[key], key, 0.0, 1.0);
    }
    in_range(&r["spatial"]["iou_3d"], "iou_3d", 0.0, 1.0);
    assert!(r["spatial"]["boxes"].as_u64().unwrap() > 0);
    for (v, what) in [
        (&r["spatial"]["l1_m"], "spatial l1"),
        (&r["spatial"]["center_l1_m"], "centre l1"),
        (&r["temporal"]["duration_l1_s"], "duration l1"),
        (&r["actions"]["flow_loss"], "flow loss"),
        (&r["actions"]["mse_normalized"], "mse"),
        (&r["trajectory"]["mean_jerk_m"], "jerk"),
        (&r["trajectory"]["step_spread_m"], "spread"),
        (&r["trajectory"]["recorded_mean_step_m"], "recorded step"),
    ] {
        in_range(v, what, 0.0, 1e6);
    }
    for key in ["mse_normalized_per_dim", "mse_per_dim"] {
        let dims = r["actions"][key].as_array().unwrap();
        assert_eq!(dims.len(), 8, "{key}");
        for d in dims {
            in_range(d, key, 0.0, 1e6);
        }
    }

    // --batches and --batch-size bound the work; --config takes another config's data.
    let small = out.join("small.json");
    ok(
        EVAL,
        &[
            "--checkpoint",
            run.to_str().unwrap(),
            "--config",
            "configs/smoke/stage3.toml",
            "--batches",
            "2",
            "--batch-size",
            "3",
            "--no-greedy",
            "--json",
            small.to_str().unwrap(),
        ],
    );
    let s = json(&small);
    assert_eq!(
        (s["batches"].as_u64(), s["samples"].as_u64()),
        (Some(2), Some(6))
    );
    assert!(s["captions"]["exact_match_greedy"].is_null());

    // --markdown: the table header once, then one row per evaluation.
    let table = out.join("table.md");
    std::fs::write(&table, "## Motion generators\n").unwrap();
    for label in ["gen-a", "gen-b"] {
        ok(
            EVAL,
            &[
                "--checkpoint",
                run.to_str().unwrap(),
                "--batches",
                "1",
                "--markdown",
                table.to_str().unwrap(),
                "--label",
                label,
            ],
        );
    }
    let md = std::fs::read_to_string(&table).unwrap();
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(lines[..2], ["## Motion generators", ""], "{md}");
    assert!(
        lines[2].starts_with("| setting |") && lines[3].starts_with("|---|"),
        "{md}"
    );
    assert!(
        lines[4].starts_with("| gen-a |") && lines[5].starts_with("| gen-b |"),
        "{md}"
    );
    let columns = |l: &str| l.matches('|').count();
    assert!(
        lines[2..].iter().all(|l| columns(l) == columns(lines[2])),
        "{md}"
    );
}

#[test]
fn bench_times_a_replan_of_the_checkpoint() {
    let run = trained_run().to_str().unwrap();
    let out = ok(
        BENCH,
        &["infer", "--checkpoint", run, "--steps", "3", "--iters", "2"],
    );
    let report: Value = serde_json::from_str(out.trim()).unwrap();
    let timing = &report["timing"];
    for key in [
        "chunk_ms_p50",
        "chunk_ms_p90",
        "plan_ms",
        "greedy_captions_ms",
        "sample_ms",
        "euler_step_ms",
        "replan_ms",
    ] {
        in_range(&timing[key], key, 0.0, 60_000.0);
    }
    assert_eq!(timing["sampler_steps"], 3);
    assert!((1..=4).contains(&timing["greedy_passes"].as_u64().unwrap()));
    // The chunk is the plan followed by the sampling, each repetition timed as one.
    let p50 = timing["chunk_ms_p50"].as_f64().unwrap();
    assert!(p50 <= timing["chunk_ms_p90"].as_f64().unwrap());

    let out = ok(
        BENCH,
        &["infer", "--checkpoint", run, "--chunk-only", "--iters", "1"],
    );
    let timing = serde_json::from_str::<Value>(out.trim()).unwrap()["timing"].clone();
    in_range(&timing["chunk_ms_p50"], "chunk_ms_p50", 0.0, 60_000.0);
    assert!(timing["greedy_captions_ms"].is_null() && timing["replan_ms"].is_null());
}

#[test]
#[expect(
    clippy::too_many_lines,
    reason = "each damaged file of a checkpoint in turn, with the message it must produce"
)]
fn damaged_checkpoints_and_bad_norm_stats_are_refused_naming_the_file() {
    let dir = checkpoint_copy("damaged");
    let bytes = std::fs::read(dir.join(checkpoint::MODEL)).unwrap();
    std::fs::write(dir.join(checkpoint::MODEL), &bytes[..bytes.len() / 2]).unwrap();
    let ckpt = dir.to_str().unwrap();
    for binary in [INFER, EVAL] {
        let args: &[&str] = if binary == INFER {
            &["--checkpoint", ckpt, "--episode", "0"]
        } else {
            &["--checkpoint", ckpt]
        };
        let message = fails(binary, args);
        assert!(
            message.contains("model.safetensors") && message.contains("damaged"),
            "{message}"
        );
    }

    let dir = checkpoint_copy("no-stats");
    std::fs::remove_file(dir.join(checkpoint::NORM_STATS)).unwrap();
    let message = fails(
        INFER,
        &["--checkpoint", dir.to_str().unwrap(), "--episode", "0"],
    );
    assert!(
        message.contains("norm_stats.json") && message.contains("missing"),
        "{message}"
    );

    // Checksums that match but statistics of the wrong width.
    let dir = checkpoint_copy("short-stats");
    let short = r#"{"norm_stats": {"actions": {"mean": [0, 0, 0], "std": [1, 1, 1],
        "q01": [-1, -1, -1], "q99": [1, 1, 1], "count": 3}}}"#;
    rewrite_consistently(&dir, checkpoint::NORM_STATS, short);
    let message = fails(
        INFER,
        &["--checkpoint", dir.to_str().unwrap(), "--episode", "0"],
    );
    assert!(
        message.contains("norm_stats.json") && message.contains("has 3 dims"),
        "{message}"
    );

    // No action statistics: nothing to denormalise with; evaluation leaves the action figures
    // out instead.
    let dir = checkpoint_copy("no-action-stats");
    rewrite_consistently(&dir, checkpoint::NORM_STATS, r#"{"norm_stats": {}}"#);
    let message = fails(
        INFER,
        &["--checkpoint", dir.to_str().unwrap(), "--episode", "0"],
    );
    assert!(
        message.contains("norm_stats.json") && message.contains("no \"actions\" statistics"),
        "{message}"
    );
    let report = dir.join("eval.json");
    ok(
        EVAL,
        &[
            "--checkpoint",
            dir.to_str().unwrap(),
            "--batches",
            "1",
            "--no-greedy",
            "--json",
            report.to_str().unwrap(),
        ],
    );
    let r = json(&report);
    assert!(r["actions"].is_null() && r["trajectory"].is_null(), "{r}");

    // q01 above q99 cannot be inverted.
    let dir = checkpoint_copy("flipped-stats");
    let text = std::fs::read_to_string(dir.join(checkpoint::NORM_STATS)).unwrap();
    let mut stats: Value = serde_json::from_str(&text).unwrap();
    stats["norm_stats"]["actions"]["q01"][0] = Value::from(5.0);
    rewrite_consistently(&dir, checkpoint::NORM_STATS, &stats.to_string());
    let message = fails(EVAL, &["--checkpoint", dir.to_str().unwrap()]);
    assert!(
        message.contains("norm_stats.json") && message.contains("dim 0"),
        "{message}"
    );

    // A config the model cannot be built from.
    let dir = checkpoint_copy("bad-config");
    let config = std::fs::read_to_string(dir.join(checkpoint::CONFIG)).unwrap();
    rewrite_consistently(&dir, checkpoint::CONFIG, &format!("surprise = 1\n{config}"));
    let message = fails(
        INFER,
        &["--checkpoint", dir.to_str().unwrap(), "--episode", "0"],
    );
    assert!(
        message.contains("config.toml") && message.contains("surprise"),
        "{message}"
    );

    let message = fails(INFER, &["--checkpoint", "/no/such/run", "--episode", "0"]);
    assert!(
        message.contains("--checkpoint /no/such/run: no such folder"),
        "{message}"
    );
}

/// The checkpoint's config holds paths relative to where training ran: elsewhere they are
/// refused with that explained, and `--root` resolves them.
#[test]
fn relative_paths_resolve_against_root() {
    let run = trained_run().to_str().unwrap().to_string();
    let elsewhere = scratch("elsewhere");
    let from = |args: &[&str]| {
        Command::new(INFER)
            .args(args)
            .current_dir(&elsewhere)
            .output()
            .unwrap()
    };
    let out = from(&["--checkpoint", &run, "--episode", "0", "--max-plans", "1"]);
    assert!(!out.status.success());
    let message = text(&out);
    assert!(
        message.contains("tokenizer.json") && message.contains("--root"),
        "{message}"
    );
    let root = root().canonicalize().unwrap();
    let out = from(&[
        "--checkpoint",
        &run,
        "--episode",
        "0",
        "--max-plans",
        "1",
        "--root",
        root.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("plan 0 at frame 0"));
}

#[test]
fn out_of_range_episode_and_source_are_refused_with_the_range() {
    let run = trained_run().to_str().unwrap();
    let message = fails(INFER, &["--checkpoint", run, "--episode", "9"]);
    assert!(
        message.contains("--episode 9") && message.contains("has 2 episode(s)"),
        "{message}"
    );
    let message = fails(
        INFER,
        &["--checkpoint", run, "--source", "7", "--episode", "0"],
    );
    assert!(
        message.contains("--source 7") && message.contains("3 data source(s)"),
        "{message}"
    );
    let message = fails(
        INFER,
        &["--checkpoint", run, "--episode", "0", "--start-frame", "5"],
    );
    assert!(message.contains("--start-frame 5"), "{message}");
}

#[test]
fn help_shows_example_commands() {
    let help = ok(INFER, &["--help"]);
    assert!(
        help.contains("stpi-infer --checkpoint runs/smoke/stage3 --episode 0"),
        "{help}"
    );
    let help = ok(EVAL, &["--help"]);
    assert!(
        help.contains("stpi-eval --checkpoint runs/smoke/stage3"),
        "{help}"
    );
    assert!(help.contains("teacher-forced"), "{help}");
}

/// Every ablation config resolves (includes, `[model]` overrides) and validates; its switch
/// reaches the model the trainer would build.
#[test]
fn ablation_configs_are_valid_and_set_their_switch() {
    let dir = root().join("configs/ablations");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    names.sort();
    assert!(names.len() >= 10, "{names:?}");
    for path in names {
        let relative = path
            .strip_prefix(root())
            .unwrap()
            .to_str()
            .unwrap()
            .to_string();
        let out = ok(TRAIN, &["--config", &relative, "--dry-run"]);
        let model = out.split("# model").nth(1).unwrap_or_default();
        let stem = path.file_stem().unwrap().to_str().unwrap();
        let want = match stem.split_once('-') {
            Some(("mask", v)) => vec![format!("prompt_mask = \"{v}\"")],
            Some(("obs", v)) => vec![format!("observation = \"{v}\"")],
            Some(("gen", v)) => vec![format!("generators = \"{v}\"")],
            Some(("k", v)) => vec![format!("prompts = {v}")],
            Some(("framework", v)) => framework_switches(v),
            _ => panic!(
                "{stem}: ablation configs are named mask-*, obs-*, gen-*, k-* or framework-*"
            ),
        };
        for want in want {
            assert!(model.contains(&want), "{relative}: no `{want}` in\n{model}");
        }
    }
}

/// The `[model]` lines a framework-ablation config (paper: "Effect of the Structured
/// Spatiotemporal Framework") resolves to: decomposition on or off × ST-AE or one full pass.
fn framework_switches(variant: &str) -> Vec<String> {
    let (decomposition, generators) = match variant {
        "full" => (None, "both"),
        "no-stae" => (None, "full"),
        "no-decomposition" => (Some("decomposition = false"), "both"),
        "neither" => (Some("decomposition = false"), "full"),
        other => panic!("framework-{other}: expected full, no-stae, no-decomposition or neither"),
    };
    let mut lines = vec![format!("generators = \"{generators}\"")];
    lines.extend(decomposition.map(String::from));
    lines
}

/// Point 7 of issue 17: a policy opened in bf16 holds half the f32 weight bytes, and its
/// sampled actions (T = 5 Euler steps from the same noise, in normalised units of about ±1)
/// stay within 0.05 of the f32 policy's (measured: at most 0.006 on this checkpoint).
#[test]
fn a_bf16_policy_holds_half_the_weights_and_samples_what_the_f32_one_does() {
    use burn::tensor::Device;
    use stpi_model::flow::sample_actions;
    use stpi_model::synthetic::synthetic_inputs;
    use stpi_train::policy::{OpenOptions, Policy};
    use stpi_train::precision::{Dtype, Precision, weight_bytes};

    let device = Device::flex();
    let open = |dtype| {
        let options = OpenOptions {
            root: Some(root()),
            precision: Some(dtype),
            default_precision: Precision::F32,
            ..OpenOptions::default()
        };
        Policy::open(trained_run(), &device, &options).unwrap()
    };
    let (f32, bf16) = (open(Dtype::F32), open(Dtype::Bf16));
    assert_eq!(
        2 * weight_bytes(bf16.model()),
        weight_bytes(f32.model()),
        "bf16 weights are not half the f32 ones"
    );
    let (obs, text) = synthetic_inputs(&f32.model().config, 2, &device);
    let actions = |policy: &Policy| {
        let model = policy.model();
        let plan = model.plan(&obs, text.clone());
        let chunk = sample_actions(model, &plan, 5, 7).into_data();
        chunk.convert::<f32>().try_into_vec::<f32>().unwrap()
    };
    let (a, b) = (actions(&f32), actions(&bf16));
    let gap = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    println!(
        "bf16 policy: max |Δ action| = {gap:.4} over {} values",
        a.len()
    );
    assert!(gap.is_finite() && gap < 0.05, "max |Δ action| {gap}");
    assert!(
        a.iter().any(|x| *x != 0.0),
        "the f32 policy sampled only zeros"
    );
}
