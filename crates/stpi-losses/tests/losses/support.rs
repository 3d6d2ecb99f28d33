//! Tensor builders and comparisons shared by the tests.

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

pub fn autodiff_device() -> Device {
    Device::flex().autodiff()
}

pub fn float<const D: usize>(values: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

pub fn int<const D: usize>(values: &[i64], shape: [usize; D], device: &Device) -> Tensor<D, Int> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

pub fn mask<const D: usize>(
    values: &[bool],
    shape: [usize; D],
    device: &Device,
) -> Tensor<D, Bool> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

pub fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor.into_data().iter().collect()
}

/// The gradient `backward` left for `leaf`, flattened.
pub fn grad<const D: usize>(leaf: &Tensor<D>, grads: &burn::tensor::Gradients) -> Vec<f32> {
    values(leaf.grad(grads).expect("the leaf takes part in the loss"))
}

/// |found − expected| ≤ rtol·|expected|.
pub fn assert_rel(what: &str, found: f32, expected: f64, rtol: f64) {
    let error = (f64::from(found) - expected).abs();
    assert!(
        error <= rtol * expected.abs(),
        "{what}: found {found}, expected {expected} (relative error {:.2e} > {rtol:.0e})",
        error / expected.abs()
    );
}

/// Element-wise |found − expected| ≤ atol + rtol·|expected|.
pub fn assert_all_close(what: &str, found: &[f32], expected: &[f64], rtol: f64, atol: f64) {
    assert_eq!(found.len(), expected.len(), "{what}: length");
    for (i, (&f, &e)) in found.iter().zip(expected).enumerate() {
        let error = (f64::from(f) - e).abs();
        assert!(
            error <= atol + rtol * e.abs(),
            "{what}[{i}]: found {f}, expected {e} (error {error:.2e})"
        );
    }
}

/// `values` with every element where `keep` is false replaced by `with`.
pub fn replace_masked(values: &[f32], keep: &[bool], with: f32) -> Vec<f32> {
    values
        .iter()
        .zip(keep)
        .map(|(&v, &k)| if k { v } else { with })
        .collect()
}
