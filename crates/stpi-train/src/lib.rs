//! The ST-π trainer and its tools.
//!
//! - the run: [`config`] (TOML with includes), [`stage`] (the SPEC §6 recipe as data),
//!   [`setup`] (a run prepared: resume checks, model, statistics), [`train`] (the loop),
//!   [`batch`] (loader batches → tensors), [`objective`] (SPEC §4 on a batch), [`optimizer`]
//!   (AdamW, global-norm clipping), [`replicas`] (data parallelism), [`schedule`] (warmup +
//!   cosine), [`checkpoint`] (SPEC §7, atomic and checksummed), [`run_folder`] (a run folder
//!   claimed without destroying an earlier run), [`metrics`] (`metrics.jsonl`), [`loss_plot`]
//!   (`loss.png` from it), [`table`] (the per-group parameter table), [`trained`] (a checkpoint
//!   opened as a model), [`memory`] (what a micro-batch needs at least), [`signals`] (Ctrl-C
//!   and SIGTERM: save, then stop);
//! - using a trained model: [`policy`] (a checkpoint checked and ready to act: greedy caption
//!   decoding, action denormalisation), [`infer`] (the rolling-horizon rollout of
//!   `stpi-infer`), [`eval`] (the dataset metrics of `stpi-eval`);
//! - the tools: [`device`] (`--device`), [`convert`] (weight import), [`bench`];
//! - [`allocator`]: mimalloc, which every binary and test of this crate allocates through.

pub mod allocator;
pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod convert;
pub mod device;
pub mod eval;
pub mod infer;
pub mod loss_plot;
pub mod memory;
pub mod metrics;
pub mod objective;
pub mod optimizer;
pub mod policy;
pub mod replicas;
pub mod run_folder;
pub mod schedule;
pub mod setup;
pub mod signals;
pub mod stage;
pub mod table;
pub mod train;
pub mod trained;
