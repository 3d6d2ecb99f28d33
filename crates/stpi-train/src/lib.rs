//! The ST-π trainer and its tools: device selection, weight conversion, benchmarks.

pub mod bench;
pub mod convert;
pub mod device;
