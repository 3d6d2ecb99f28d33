//! The edge of ST-π: the six binaries (`stpi-train`, `stpi-infer`, `stpi-eval`, `stpi-convert`,
//! `stpi-bench`, `stpi-data`) and what only a binary decides. This crate owns argument parsing
//! ([`args`] and each binary's `clap` struct), the choice of device and backend ([`device`], the
//! one place a backend is named, with the `cuda` and `wgpu` features), the process's allocator
//! ([`allocator`], mimalloc as the `#[global_allocator]`, so no library imposes one on its users),
//! SIGPIPE's default action restored so piped reports end quietly ([`pipe`]),
//! the orchestration of weight conversion ([`convert`]) and of the benchmarks ([`bench`]), and
//! turning the libraries' typed errors into one message, with the flag that fixes it, and an exit
//! status ([`exit`]). It must not hold training, model or data logic, nor draw pictures itself:
//! what a binary does is a call into `stpi-train`, `stpi-model`, `stpi-data` or `stpi-plot`; the
//! library target exists only so that the binaries share these modules, and no crate depends on it.

pub mod allocator;
pub mod args;
pub mod bench;
pub mod convert;
pub mod device;
pub mod exit;
pub mod pipe;
