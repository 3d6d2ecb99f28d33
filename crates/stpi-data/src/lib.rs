//! Readers for the ST-π training data in the formats it is published in, and the assembly of
//! SPEC §5.2 training samples from them. Readers know formats, not models: everything here is
//! plain Rust data; the trainer turns it into tensors. The crate depends on `stpi-config` (the
//! config layering and the sample shape) and on format crates only; it must not depend on Burn,
//! `stpi-model` or `stpi-train`, so that a data problem can be found without building a model.
//!
//! Data flows reader → [`episode::Episode`] (or ScanNet scene) → [`sample::Sample`] →
//! [`loader::Batch`]:
//! - formats: [`lerobot`] (v2.1/v3.0 parquet + [`video`]), [`rlds`] over [`tfrecord`] and
//!   [`tf_example`] (with TFDS's metadata files in [`tfds`]), [`scannet`] with [`ply`], the
//!   sub-task [`sidecar`], still images in [`image_io`], depth maps in metres in [`depth`];
//!   [`subtasks`] says whether a source's sub-tasks come from the sidecar or are whole
//!   episodes;
//! - targets: [`actions`] (SPEC §3.9, using [`geometry`]) and [`sample`] (SPEC §5.2), where
//!   every source's samples are assembled: readers only yield episodes and scenes; [`state`]
//!   (the proprioceptive state and π0.5's discrete text form of it, SPEC §3.5);
//! - feeding the trainer: [`source`] (datasets opened for sampling), [`loader`] (threads, seed
//!   order, cursor), [`preprocess`] (224² letterbox, SigLIP/DINOv2 normalisation),
//!   [`normalize`] (norm_stats.json), [`tokenize`] (instruction and caption token slots);
//!   [`config`] reads it all from the `[data]` of a training or data config (one dialect,
//!   layered by `stpi-config`, with the sample shape from `[model]`);
//! - the `stpi-data` tool: [`check`], [`preview`] (what a sample's contact sheet shows), plus
//!   `sample` and `stats` in `main.rs`. Pictures are drawn by the binary with `stpi-plot`; this
//!   library draws nothing and does not depend on it.

pub mod actions;
pub mod check;
pub mod config;
pub mod depth;
pub mod episode;
pub mod error;
pub mod geometry;
pub mod image_io;
pub mod lerobot;
pub mod loader;
pub mod normalize;
pub mod ply;
pub mod preprocess;
pub mod preview;
pub mod rlds;
pub mod sample;
pub mod scannet;
pub mod seed;
pub mod sidecar;
pub mod source;
pub mod state;
pub mod subtasks;
pub mod tf_example;
pub mod tfds;
pub mod tfrecord;
pub mod tokenize;
pub mod video;

pub use error::{DataError, EpisodeKey, Location, Result};
