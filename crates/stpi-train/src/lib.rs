//! The ST-π trainer and its tools: configs, the stage recipe, device selection, weight
//! conversion, benchmarks.

pub mod bench;
pub mod config;
pub mod convert;
pub mod device;
pub mod stage;
