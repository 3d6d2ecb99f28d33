//! The smoke stages on another backend against the same runs on Flex, the CPU: every step's
//! losses and gradient norm within a tolerance, a run stopped and resumed on that backend
//! included. Every fused CPU kernel panics on a tensor of another backend, so a finished run also
//! shows that the model ran Burn's own ops there. `tests/wgpu.rs` and `tests/tch.rs` run these.

use super::{max_difference, scratch, train_on as train};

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
