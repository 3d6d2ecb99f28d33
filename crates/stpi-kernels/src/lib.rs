//! Fused CPU kernels for Burn's Flex backend, behind op functions that run on any backend.
//! This crate owns the ops that dominate a training step on the CPU (matmul, GELU / GeGLU, RMS
//! and layer normalisation, rotary embedding, the attention softmax under its mask, the
//! token-embedding lookup, and the squared norm of a gradient), each one pass over its data on
//! the rayon pool with a one-step backward; the Burn backend extension and autodiff steps that
//! reach them; the compute pool a program runs them on ([`on_compute_pool`]); and the same ops
//! composed from Burn's own ([`reference`]). The op functions take and return plain
//! `burn::Tensor`s and run the kernels only on f32 tensors of the Flex device, with or without
//! autodiff; every other backend and dtype, and Flex itself after [`set_enabled`]`(false)`, runs
//! the composed ops. The crate depends on Burn, gemm and rayon only, never on `stpi-model` or
//! any other stpi crate: the model calls these functions without naming a backend, and the
//! crate is a candidate for burn-flex itself.
//!
//! Composed from Burn ops, the same functions cost a chain of elementwise passes (six for the
//! tanh-GELU, each kept for backward), and Flex 0.22.1 runs elementwise passes on one thread;
//! its matmul zero-fills a byte vector for every output and then copies it into an aligned one.

mod autodiff;
mod extension;
mod host;
mod ops;
mod pool;
pub mod reference;

pub use ops::{
    attention, conv2d, embedding, gelu_erf, gelu_glu, gelu_tanh, layer_norm, linear,
    masked_softmax, matmul, rms_normalize, rope, set_enabled, square_sum,
};
pub use pool::{lend_until, on_compute_pool};
