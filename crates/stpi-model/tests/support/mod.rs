//! Helpers shared by the integration tests.

use burn::module::{ModuleMapper, Param};
use burn::tensor::{Distribution, Tensor};

/// Adds Gaussian noise of `std` to every parameter, or replaces it with noise when `replace`.
/// Replacing hides nothing behind zero-initialised layers (adaRMS gates, W_F's zero blocks);
/// perturbing keeps the initial structure (W_F's identity) while opening those layers a little.
/// On an autodiff device results are detached, so that every parameter stays a leaf of the graph.
pub struct Noise {
    pub std: f64,
    pub replace: bool,
}

impl ModuleMapper for Noise {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let noise = Tensor::random(
            tensor.shape(),
            Distribution::Normal(0.0, self.std),
            &tensor.device(),
        );
        let value = if self.replace { noise } else { tensor + noise };
        let value = if value.is_autodiff() {
            value.detach().require_grad()
        } else {
            value
        };
        Param::from_mapped_value(id, value, mapper)
    }
}
