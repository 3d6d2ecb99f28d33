//! The smoke stages on another backend against the same runs on Flex, the CPU: every step's
//! losses and gradient norm within a tolerance, a run stopped and resumed on that backend
//! included. Every fused CPU kernel panics on a tensor of another backend, so a finished run also
//! shows that the model ran Burn's own ops there. `tests/wgpu.rs` and `tests/tch.rs` run these.

use std::path::Path;
use std::process::Command;

use stpi_train::metrics::{self, StepMetrics};

use super::{root, scratch, text};

/// `stpi-train --config <config> --run-dir <run> --device <device> …`
fn train(config: &str, run: &Path, device: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "--config",
        config,
        "--run-dir",
        run.to_str().unwrap(),
        "--device",
        device,
    ];
    args.extend_from_slice(extra);
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(&args)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(out.status.success(), "{args:?} failed:\n{}", text(&out));
    text(&out)
}

/// The largest difference between two runs' values, step by step, relative to the Flex value
/// (absolute below 1), after checking that they logged the same steps with the same terms.
fn max_difference(flex: &Path, other: &Path) -> f64 {
    let read = |run: &Path| metrics::read(&run.join("metrics.jsonl")).unwrap();
    let (flex, other) = (read(flex), read(other));
    assert_eq!(flex.len(), other.len(), "steps logged");
    let values = |m: &StepMetrics| {
        let terms = [Some(m.loss), m.lm, m.spatial, m.temporal, m.flow];
        let mut v: Vec<Option<f64>> = terms.iter().map(|t| t.map(f64::from)).collect();
        v.push(Some(m.grad_norm));
        v
    };
    let mut worst = 0f64;
    for (f, o) in flex.iter().zip(&other) {
        assert_eq!((f.step, &f.phase, f.skipped), (o.step, &o.phase, o.skipped));
        for (a, b) in values(f).into_iter().zip(values(o)) {
            match (a, b) {
                (Some(a), Some(b)) => worst = worst.max((a - b).abs() / a.abs().max(1.0)),
                (None, None) => {}
                _ => panic!("step {}: a term logged on one backend only", f.step),
            }
        }
    }
    worst
}

/// The three smoke stages chained on `device` and on Flex (stage 2 from each backend's stage 1,
/// stage 3 from its stage 2), each stage's largest difference within `tolerance`.
pub fn smoke_stages(device: &str, tolerance: f64) {
    let dir = scratch(&device.replace(':', "-"), "stages");
    for (stage, init) in [("1", None), ("2", Some("1")), ("3", Some("2"))] {
        let config = format!("configs/smoke/stage{stage}.toml");
        let run = |device: &str| {
            let name = device.replace(':', "-");
            let run = dir.join(format!("{name}-{stage}"));
            let from = init.map(|s| dir.join(format!("{name}-{s}")));
            let mut extra = vec!["--stage", stage];
            if let Some(from) = &from {
                extra.extend(["--init-from", from.to_str().unwrap()]);
            }
            train(&config, &run, device, &extra);
            run
        };
        let (flex, other) = (run("flex"), run(device));
        let worst = max_difference(&flex, &other);
        eprintln!("stage {stage}: largest {device} − Flex difference {worst:.2e}");
        assert!(worst <= tolerance, "stage {stage}: {worst:e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Smoke stage 3 (every loss, flow noise and times, LoRA, the loader mixing three sources)
/// stopped after 4 steps on `device` and resumed there, against the uninterrupted run on Flex.
pub fn resumed_stage3(device: &str, tolerance: f64) {
    let dir = scratch(&device.replace(':', "-"), "resume");
    let config = "configs/smoke/stage3.toml";
    let (flex, split) = (dir.join("flex"), dir.join("other"));
    train(config, &flex, "flex", &[]);
    let out = train(config, &split, device, &["--stop-after", "4"]);
    assert!(out.contains("continue with --resume"), "{out}");
    let out = train(config, &split, device, &["--resume"]);
    assert!(out.contains("at step 4"), "{out}");
    let worst = max_difference(&flex, &split);
    eprintln!("stage 3 resumed: largest {device} − Flex difference {worst:.2e}");
    assert!(worst <= tolerance, "{worst:e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
