//! The memory plan against the heap peak `stpi-bench step` measures at the smoke preset, under
//! each `--checkpointing` mode
//! (the mid preset's figures, a minute to measure, are in docs/performance.md).

use std::process::Command;

/// Measured: 0.90 without checkpointing, 0.91 with `ops`, 0.81 with `layers`.
#[test]
fn the_plan_of_a_smoke_step_is_within_a_fifth_of_its_measured_peak() {
    for mode in ["none", "ops", "layers"] {
        let out = Command::new(env!("CARGO_BIN_EXE_stpi-bench"))
            .args(["step", "--preset", "tiny", "--batch", "2", "--warmup", "1"])
            .args(["--iters", "1", "--checkpointing", mode])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{text}");
        let report: serde_json::Value = serde_json::from_str(&text).unwrap();
        let timing = &report["timing"];
        let ratio = timing["planned_over_measured"].as_f64().unwrap();
        assert!((0.8..=1.2).contains(&ratio), "{mode}: {timing}");
    }
}
