//! Data parallelism on CUDA through Burn's collective: two replicas whose backward passes
//! all-reduce their gradients (NCCL) train what one device trains with the whole batch, and
//! what the same two replicas train on Flex, where the gradients are gathered: every step's
//! losses and gradient norm, and the final weights, within [`TOLERANCE`].
//!
//! Built with `--features cuda` only (`required-features`; `.ci/run` compile-checks it), and
//! run only where `STPI_CUDA_DEVICES` says at least two CUDA devices and NCCL are there:
//! elsewhere the test skips with a note.

use std::path::Path;

use safetensors::SafeTensors;
use stpi_train::checkpoint;

mod support;

use support::{max_difference, root, scratch, train_on};

/// The largest difference allowed, relative to the reference value (absolute below 1): the
/// three runs differ in the order of their sums (NCCL's ring, CUDA's kernels, Flex's), and eight
/// AdamW steps carry that forward, as on wgpu (`tests/wgpu.rs`).
const TOLERANCE: f64 = 2e-3;

#[test]
fn two_cuda_replicas_all_reduce_to_the_update_of_one_device() {
    let devices: usize = std::env::var("STPI_CUDA_DEVICES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    if devices < 2 {
        eprintln!("skipped: set STPI_CUDA_DEVICES (at least 2) where CUDA and NCCL are installed");
        return;
    }
    let dir = scratch("cuda", "replicas");
    let base = root().join("configs/smoke/stage3.toml");
    let accumulate = dir.join("accumulate.toml");
    std::fs::write(
        &accumulate,
        format!("include = {base:?}\n\n[optim]\naccumulation = 2\n"),
    )
    .unwrap();
    let config = "configs/smoke/stage3.toml";
    let (one, two, gather) = (dir.join("one"), dir.join("two"), dir.join("gather"));
    train_on(accumulate.to_str().unwrap(), &one, "cuda:0", &[]);
    let out = train_on(config, &two, "cuda:0,cuda:1", &[]);
    assert!(out.contains("all-reduced"), "{out}");
    let out = train_on(config, &gather, "flex,flex", &[]);
    assert!(out.contains("gathered"), "{out}");
    for (reference, name) in [(&one, "one device"), (&gather, "Flex replicas")] {
        let losses = max_difference(reference, &two);
        let weights = weight_difference(reference, &two);
        eprintln!("against {name}: losses {losses:.2e}, final weights {weights:.2e}");
        assert!(losses <= TOLERANCE, "{name}: losses {losses:e}");
        assert!(weights <= TOLERANCE, "{name}: weights {weights:e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The largest difference between the final weights of two runs, relative to the first run's
/// value (absolute below 1).
fn weight_difference(a: &Path, b: &Path) -> f64 {
    let read = |run: &Path| {
        std::fs::read(checkpoint::latest(run).unwrap().join(checkpoint::MODEL)).unwrap()
    };
    let (a, b) = (read(a), read(b));
    let (a, b) = (
        SafeTensors::deserialize(&a).unwrap(),
        SafeTensors::deserialize(&b).unwrap(),
    );
    let floats = |bytes: &[u8]| -> Vec<f32> {
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    let mut worst = 0f64;
    for (name, x) in a.tensors() {
        if x.dtype() != safetensors::Dtype::F32 {
            continue;
        }
        let y = b.tensor(&name).unwrap();
        for (x, y) in floats(x.data()).into_iter().zip(floats(y.data())) {
            worst = worst.max(f64::from((x - y).abs() / x.abs().max(1.0)));
        }
    }
    worst
}
