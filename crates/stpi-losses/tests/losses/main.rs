//! Integration tests of stpi-losses: values and gradients against PyTorch (`reference`), and
//! masks that hide what they mask (`masking`). One test binary, so burn is linked once.

#[rustfmt::skip]
mod data;
mod masking;
mod reference;
mod support;
