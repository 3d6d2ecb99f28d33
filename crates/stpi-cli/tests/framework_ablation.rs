//! The framework ablation's "no decomposition" end to end (`configs/ablations/framework-*.toml`):
//! a model without action prompts trains stage 3 on flow matching alone, logs no VLM term,
//! saves no prompt or head tensor, resumes exactly, and refuses the stages that supervise only
//! prompts.

use std::path::Path;
use std::process::Command;

use safetensors::SafeTensors;
use stpi_train::checkpoint;
use stpi_train::metrics;

mod support;

use support::{losses, root, scratch, straight_and_resumed, text};

const CONFIG: &str = "configs/ablations/framework-neither.toml";

fn keys(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(dir.join(checkpoint::MODEL)).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let mut keys: Vec<_> = file
        .tensors()
        .into_iter()
        .map(|(k, v)| (k, v.data().to_vec()))
        .collect();
    keys.sort();
    keys
}

#[test]
fn without_decomposition_stage_three_trains_flow_only_and_resumes_exactly() {
    let dir = scratch("framework", "resume");
    let (straight, split) = straight_and_resumed(CONFIG, &dir);

    let steps = metrics::read(&straight.join("metrics.jsonl")).unwrap();
    assert_eq!(steps.len(), 8);
    for m in &steps {
        assert_eq!(
            (m.lm, m.spatial, m.temporal),
            (None, None, None),
            "step {}: a term without prompts was logged",
            m.step
        );
        assert!(m.flow.is_some_and(f32::is_finite), "step {}", m.step);
    }
    assert_eq!(
        losses(&straight.join("metrics.jsonl")),
        losses(&split.join("metrics.jsonl"))
    );

    let (a, b) = (
        checkpoint::latest(&straight).unwrap(),
        checkpoint::latest(&split).unwrap(),
    );
    assert_eq!(a.file_name(), b.file_name());
    let tensors = keys(&a);
    assert!(
        tensors
            .iter()
            .all(|(k, _)| !k.starts_with("prompts.") && !k.starts_with("heads.")),
        "a model without decomposition saved prompt or head tensors"
    );
    assert!(tensors.iter().any(|(k, _)| k.starts_with("expert.")));
    assert!(tensors == keys(&b), "parameters differ after resume");
    let optimizer = |d: &Path| std::fs::read(d.join(checkpoint::OPTIMIZER)).unwrap();
    assert!(optimizer(&a) == optimizer(&b), "optimizer state differs");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `stpi-train --dry-run` on `base` with `extra` TOML on top; the error message it fails with.
fn refusal(dir: &Path, base: &str, extra: &str) -> String {
    let base = root().join(base);
    let config = dir.join("variant.toml");
    std::fs::write(&config, format!("include = {base:?}\n\n{extra}")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-train"))
        .args(["--config", config.to_str().unwrap(), "--dry-run"])
        .current_dir(root())
        .output()
        .unwrap();
    let message = text(&out);
    assert!(!out.status.success(), "{message}");
    message
}

/// Stage 2's recipes supervise only prompts (captions, boxes, durations), so without
/// decomposition they are refused at the phase's recipe, naming the switch; so is a VLM loss
/// term asked for explicitly in stage 3.
#[test]
fn without_decomposition_the_prompt_stages_and_terms_are_refused() {
    let dir = scratch("framework", "refused");
    let flat = "[model]\ndecomposition = false\n";
    let message = refusal(&dir, "configs/smoke/stage2.toml", flat);
    assert!(
        message.contains("phases[0].recipe") && message.contains("model.decomposition = false"),
        "{message}"
    );
    let phase = "[[phases]]\nrecipe = \"3\"\nsteps = 2\n[phases.loss]\nspatial = 5.0\n";
    let message = refusal(&dir, CONFIG, phase);
    assert!(
        message.contains("phases[0].loss.spatial") && message.contains("decomposition = false"),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
