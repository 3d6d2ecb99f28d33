//! The smoke stages on Burn's wgpu backend against the same runs on Flex, the CPU: every
//! step's losses and gradient norm within [`TOLERANCE`], a run stopped and resumed on wgpu
//! included. Every fused CPU kernel panics on a wgpu tensor, so a finished run also shows that
//! the model ran Burn's own ops there.
//!
//! Built with `--features wgpu` only (`required-features`), and run only where `STPI_WGPU` is
//! set, as `.ci/run` sets it after installing Mesa's software Vulkan driver (lavapipe):
//! elsewhere the tests skip with a note.

mod support;

use support::{max_difference, train_on as train};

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
