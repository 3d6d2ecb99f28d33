//! The entry functions of the fuzz targets, one per format a user's file is read in. Each runs
//! the reader as the loader, `stpi-data check` or the trainer do and returns the reader's own
//! typed error; a panic, an abort or a runaway allocation is what a fuzzer looks for. The
//! crates' `tests/fuzz_seeded.rs` include these same files, so `cargo test` runs the entries
//! the fuzzer runs.

pub mod data;
#[cfg(feature = "burn-targets")]
pub mod model;
mod scratch;
#[cfg(feature = "burn-targets")]
pub mod train;
