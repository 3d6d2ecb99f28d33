//! The smoke stages on Burn's wgpu backend against the same runs on Flex, the CPU: every
//! step's losses and gradient norm within [`TOLERANCE`], a run stopped and resumed on wgpu
//! included. Every fused CPU kernel panics on a wgpu tensor, so a finished run also shows that
//! the model ran Burn's own ops there.
//!
//! Built with `--features wgpu` only (`required-features`), and run only where `STPI_WGPU` is
//! set, as `.ci/run` sets it after installing Mesa's software Vulkan driver (lavapipe):
//! elsewhere the tests skip with a note.

use std::path::Path;
use std::process::Command;

use stpi_train::metrics::{self, StepMetrics};

mod support;

use support::{root, text};

/// The largest difference allowed between a wgpu and a Flex value, relative to the Flex value
/// (absolute below 1). Both runs compute in f32 from the same initial weights and draws; only
/// the order of the backends' sums differs, and eight AdamW steps carry that difference
/// forward.
const TOLERANCE: f64 = 2e-3;

fn enabled() -> bool {
    let on = std::env::var_os("STPI_WGPU").is_some();
    if !on {
        eprintln!("skipped: set STPI_WGPU where a Vulkan driver (lavapipe will do) is installed");
    }
    on
}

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

/// The largest difference between two runs' values, step by step, after checking that they
/// logged the same steps with the same terms.
fn max_difference(flex: &Path, wgpu: &Path) -> f64 {
    let read = |run: &Path| metrics::read(&run.join("metrics.jsonl")).unwrap();
    let (flex, wgpu) = (read(flex), read(wgpu));
    assert_eq!(flex.len(), wgpu.len(), "steps logged");
    let values = |m: &StepMetrics| {
        let terms = [Some(m.loss), m.lm, m.spatial, m.temporal, m.flow];
        let mut v: Vec<Option<f64>> = terms.iter().map(|t| t.map(f64::from)).collect();
        v.push(Some(m.grad_norm));
        v
    };
    let mut worst = 0f64;
    for (f, w) in flex.iter().zip(&wgpu) {
        assert_eq!((f.step, &f.phase, f.skipped), (w.step, &w.phase, w.skipped));
        for (a, b) in values(f).into_iter().zip(values(w)) {
            match (a, b) {
                (Some(a), Some(b)) => worst = worst.max((a - b).abs() / a.abs().max(1.0)),
                (None, None) => {}
                _ => panic!("step {}: a term logged on one backend only", f.step),
            }
        }
    }
    worst
}

#[test]
fn the_smoke_stages_give_the_losses_on_wgpu_that_they_give_on_flex() {
    if !enabled() {
        return;
    }
    let dir = support::scratch("wgpu", "stages");
    for (stage, init) in [("1", None), ("2", Some("1")), ("3", Some("2"))] {
        let config = format!("configs/smoke/stage{stage}.toml");
        let run = |device: &str| {
            let run = dir.join(format!("{device}-{stage}"));
            let from = init.map(|s| dir.join(format!("{device}-{s}")));
            let mut extra = vec!["--stage", stage];
            if let Some(from) = &from {
                extra.extend(["--init-from", from.to_str().unwrap()]);
            }
            train(&config, &run, device, &extra);
            run
        };
        let (flex, wgpu) = (run("flex"), run("wgpu"));
        let worst = max_difference(&flex, &wgpu);
        eprintln!("stage {stage}: largest wgpu − Flex difference {worst:.2e}");
        assert!(worst <= TOLERANCE, "stage {stage}: {worst:e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_resumed_on_wgpu_gives_the_losses_of_the_uninterrupted_run_on_flex() {
    if !enabled() {
        return;
    }
    let dir = support::scratch("wgpu", "resume");
    // Stage 3: every loss, flow noise and times, LoRA, the loader mixing three sources.
    let config = "configs/smoke/stage3.toml";
    let (flex, split) = (dir.join("flex"), dir.join("wgpu"));
    train(config, &flex, "flex", &[]);
    let out = train(config, &split, "wgpu", &["--stop-after", "4"]);
    assert!(out.contains("continue with --resume"), "{out}");
    let out = train(config, &split, "wgpu", &["--resume"]);
    assert!(out.contains("at step 4"), "{out}");
    let worst = max_difference(&flex, &split);
    eprintln!("stage 3 resumed: largest wgpu − Flex difference {worst:.2e}");
    assert!(worst <= TOLERANCE, "{worst:e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
