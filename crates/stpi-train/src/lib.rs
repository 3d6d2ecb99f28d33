//! The ST-π trainer and the use of what it trains. This crate owns a run from config to final
//! checkpoint and a trained checkpoint put to work. It builds on stpi-model, stpi-losses,
//! stpi-data and stpi-kernels and must not depend on stpi-cli: it holds no argument parsing,
//! device choice or allocator (those are the binaries'), takes its options as typed values
//! (a stage is a [`stage::StageNumber`]), and its errors ([`error`]) name the file, field and
//! value at fault, never a command-line flag.
//!
//! - the run: [`config`] (TOML with includes), [`stage`] (the SPEC §6 recipe as data),
//!   [`setup`] (a run prepared: resume checks, model, statistics), [`train`] (the loop),
//!   [`batch`] (loader batches → tensors), [`objective`] (SPEC §4 on a batch), [`optimizer`]
//!   (AdamW, global-norm clipping), [`replicas`] (data parallelism), [`gradient_sum`] (how the
//!   replicas sum their gradients: Burn's all-reduce or a gather), [`schedule`] (warmup +
//!   cosine), [`ema`] (the moving average of the weights, `[ema]`), [`checkpoint`] (SPEC §7,
//!   atomic and checksummed), [`run_folder`] (a run folder
//!   claimed without destroying an earlier run), [`metrics`] (`metrics.jsonl`), [`loss_plot`]
//!   (`loss.png` from it), [`table`] (the per-group parameter table), [`trained`] (a checkpoint
//!   opened as a model), [`memory`] (what a micro-batch needs at least), [`memory_plan`]
//!   (what a training step holds at its peak, per device), [`precision`] (bf16 storage and
//!   compute, `[precision]`), [`signals`] (Ctrl-C
//!   and SIGTERM: save, then stop);
//! - the step: [`step`] (one optimizer step, the trainer's and the benchmark's), [`skip`] (what
//!   follows a non-finite step), [`retention`] (when a run saves, which checkpoints it keeps);
//! - using a trained model: [`policy`] (a checkpoint checked and ready to act: greedy caption
//!   decoding, action denormalisation), with [`policy::rollout`] (the rolling-horizon
//!   execution of `stpi-infer`) and [`policy::metrics`] (the dataset metrics of `stpi-eval`).

pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod ema;
pub mod error;
pub mod gradient_sum;
pub mod loss_plot;
pub mod memory;
pub mod memory_plan;
pub mod metrics;
pub mod objective;
pub mod optimizer;
pub mod policy;
pub mod precision;
pub mod replicas;
pub mod retention;
pub mod run_folder;
pub mod schedule;
pub mod setup;
pub mod signals;
pub mod skip;
pub mod stage;
pub mod step;
pub mod table;
pub mod train;
pub mod trained;
