//! The smoke stages on Burn's wgpu backend against the same runs on Flex
//! (`support/against_flex.rs`), a resumed run included.
//!
//! Built with `--features wgpu` only (`required-features`), and run only where `STPI_WGPU` is
//! set, as `.ci/run` sets it after installing Mesa's software Vulkan driver (lavapipe):
//! elsewhere the tests skip with a note.

mod support;

use support::against_flex;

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
    if enabled() {
        against_flex::smoke_stages("wgpu", TOLERANCE);
    }
}

#[test]
fn a_run_resumed_on_wgpu_gives_the_losses_of_the_uninterrupted_run_on_flex() {
    if enabled() {
        against_flex::resumed_stage3("wgpu", TOLERANCE);
    }
}
