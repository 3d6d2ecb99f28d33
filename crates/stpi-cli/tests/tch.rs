//! The smoke stages on Burn's LibTorch backend against the same runs on Flex
//! (`support/against_flex.rs`), a resumed run included.
//!
//! Built with `--features tch` only (`required-features`, README "GPU backends" for the build),
//! and run only where `STPI_TCH` names the device: `STPI_TCH=tch` (LibTorch's CPU, which the
//! CPU-only `torch` wheel provides) or `STPI_TCH=tch:cuda:0`. Elsewhere the tests skip with a
//! note.

mod support;

use support::against_flex;

/// The largest difference allowed between a LibTorch and a Flex value, relative to the Flex
/// value (absolute below 1): the same f32 runs from the same initial weights and draws, with
/// the order of the sums as the one difference (`tests/wgpu.rs` allows the same).
const TOLERANCE: f64 = 2e-3;

fn device() -> Option<String> {
    let device = std::env::var("STPI_TCH").ok();
    if device.is_none() {
        eprintln!("skipped: set STPI_TCH=tch (or tch:cuda:N) in a build with `--features tch`");
    }
    device
}

#[test]
fn the_smoke_stages_give_the_losses_on_libtorch_that_they_give_on_flex() {
    if let Some(device) = device() {
        against_flex::smoke_stages(&device, TOLERANCE);
    }
}

#[test]
fn a_run_resumed_on_libtorch_gives_the_losses_of_the_uninterrupted_run_on_flex() {
    if let Some(device) = device() {
        against_flex::resumed_stage3(&device, TOLERANCE);
    }
}
