//! AdamW exactly as `torch.optim.AdamW` computes it (decoupled weight decay, bias-corrected
//! moments, ε outside the square root), with a learning rate per parameter and the gradient
//! pre-scaled by the global-norm clip factor.
//!
//! Written here rather than taken from `burn::optim` for three reasons: Burn's clipping is per
//! tensor, not over the global norm; its state is keyed by `ParamId`, while a checkpoint must
//! name state by module path to survive a rebuilt model; and a phase switch (2a → 2b) must start
//! the newly trainable parameters at their own step 1, which per-parameter step counts give.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, GradientCheckpointingStrategy, Tensor, TensorData};
use safetensors::{Dtype, SafeTensors, View};
use stpi_model::paths::{ModulePath, PathMapper, map_paths};

use crate::config::OptimConfig;

/// The safetensors metadata key holding each parameter's step count.
const STEPS_KEY: &str = "stpi_adamw_steps";

/// Moments of one parameter on its (non-CPU) device, flattened.
struct Moments {
    step: u64,
    exp_avg: Tensor<1>,
    exp_avg_sq: Tensor<1>,
}

/// Moments of one parameter in host memory, flattened: the state of parameters on the CPU
/// backend, updated in place by [`fused_update`], and elsewhere the state a checkpoint loaded,
/// moved to the device on the parameter's first update.
struct HostMoments {
    step: u64,
    exp_avg: Vec<f32>,
    exp_avg_sq: Vec<f32>,
}

pub struct AdamW {
    beta1: f64,
    beta2: f64,
    eps: f64,
    weight_decay: f64,
    state: HashMap<String, Moments>,
    host: HashMap<String, HostMoments>,
    /// Whether parameters on the CPU backend take the fused host path.
    fused_on_cpu: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum OptimizerStateError {
    #[error("{}: {message}", path.display())]
    File {
        path: std::path::PathBuf,
        message: String,
    },
}

impl AdamW {
    pub fn new(config: &OptimConfig) -> Self {
        AdamW {
            beta1: config.beta1,
            beta2: config.beta2,
            eps: config.eps,
            weight_decay: config.weight_decay,
            state: HashMap::new(),
            host: HashMap::new(),
            fused_on_cpu: true,
        }
    }

    /// Updates CPU parameters with tensor ops too, as on every other device: how tests check the
    /// device path (the one CUDA and wgpu runs take) on a machine without a GPU.
    pub fn with_tensor_ops_on_cpu(mut self) -> Self {
        self.fused_on_cpu = false;
        self
    }

    /// Parameters that have optimizer state.
    pub fn len(&self) -> usize {
        self.state.len() + self.host.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes of moments `save` writes: two f32 per element of every parameter with state.
    pub fn state_bytes(&self) -> u64 {
        let device: usize = self
            .state
            .values()
            .map(|m| m.exp_avg.shape().num_elements())
            .sum();
        let host: usize = self.host.values().map(|m| m.exp_avg.len()).sum();
        8 * (device + host) as u64
    }

    /// Paths with optimizer state, sorted.
    pub fn paths(&self) -> Vec<String> {
        let mut paths: Vec<String> = self.state.keys().chain(self.host.keys()).cloned().collect();
        paths.sort();
        paths
    }

    /// One update of every parameter that has a gradient in `grads`, each at `lr(path)`, with
    /// its gradient multiplied by `grad_scale` first (the clip factor). Parameters without a
    /// gradient (frozen ones) are returned untouched and get no state.
    ///
    /// Also returns the path of the first parameter (in module order) that the update left
    /// non-finite, in its value or its second moment, if any: such a module and state must not
    /// be saved. Checking the second moment covers the first, since `g²` overflows before `g`
    /// can push `m` past the f32 range. The CPU path checks as it writes; other devices reduce
    /// each result to one flag and read them all back in one synchronisation.
    #[must_use = "a non-finite update must stop the run before it is saved"]
    pub fn step<M: Module>(
        &mut self,
        module: M,
        grads: &mut GradientsParams,
        grad_scale: f64,
        lr: &dyn Fn(&str) -> f64,
    ) -> (M, Option<String>) {
        let mut mapper = Updater {
            optim: self,
            grads,
            grad_scale,
            lr,
            finite: Vec::new(),
            pending: Vec::new(),
        };
        let module = map_paths(module, &mut mapper);
        let Updater {
            finite, pending, ..
        } = mapper;
        let pending: Vec<f32> = if pending.is_empty() {
            Vec::new()
        } else {
            Tensor::cat(pending, 0)
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("converted to f32 above")
        };
        let first = finite.into_iter().find_map(|(path, check)| {
            let ok = match check {
                Finite::Checked(ok) => ok,
                Finite::Pending(i) => pending[i] == 1.0,
            };
            (!ok).then_some(path)
        });
        (module, first)
    }

    /// Writes the state as safetensors: `<path>.exp_avg` and `<path>.exp_avg_sq` flattened, with the per-parameter step counts in the metadata.
    pub fn save(&self, path: &Path) -> Result<(), OptimizerStateError> {
        let mut tensors: BTreeMap<String, Flat> = BTreeMap::new();
        let mut steps: BTreeMap<String, u64> = BTreeMap::new();
        let host = |t: &Tensor<1>| -> Vec<f32> {
            t.clone()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("converted to f32 above")
        };
        for (name, m) in &self.state {
            steps.insert(name.clone(), m.step);
            tensors.insert(format!("{name}.exp_avg"), Flat::new(host(&m.exp_avg)));
            tensors.insert(format!("{name}.exp_avg_sq"), Flat::new(host(&m.exp_avg_sq)));
        }
        for (name, s) in &self.host {
            steps.insert(name.clone(), s.step);
            tensors.insert(format!("{name}.exp_avg"), Flat::new(s.exp_avg.clone()));
            tensors.insert(
                format!("{name}.exp_avg_sq"),
                Flat::new(s.exp_avg_sq.clone()),
            );
        }
        // One metadata key only: safetensors writes a HashMap in its iteration order, and a
        // checkpoint should be the same bytes whenever the state is the same.
        let metadata = std::collections::HashMap::from([(
            STEPS_KEY.to_string(),
            serde_json::to_string(&steps).expect("a map of integers serialises"),
        )]);
        safetensors::serialize_to_file(tensors, Some(metadata), path).map_err(|e| {
            OptimizerStateError::File {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })
    }

    /// Replaces the state with the one saved by [`AdamW::save`].
    pub fn load(&mut self, path: &Path) -> Result<(), OptimizerStateError> {
        let fail = |message: String| OptimizerStateError::File {
            path: path.to_path_buf(),
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(&bytes)
            .map_err(|e| fail(format!("not safetensors: {e}")))?;
        let steps: BTreeMap<String, u64> = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(STEPS_KEY))
            .ok_or_else(|| {
                fail("no `stpi_adamw_steps` metadata; not an stpi optimizer state".into())
            })
            .and_then(|s| serde_json::from_str(s).map_err(|e| fail(format!("`steps`: {e}"))))?;
        let file =
            SafeTensors::deserialize(&bytes).map_err(|e| fail(format!("not safetensors: {e}")))?;
        let read = |key: &str| -> Result<Vec<f32>, OptimizerStateError> {
            let view = file
                .tensor(key)
                .map_err(|_| fail(format!("missing tensor `{key}`")))?;
            if view.dtype() != Dtype::F32 {
                return Err(fail(format!("`{key}` is {:?}, expected F32", view.dtype())));
            }
            Ok(view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        self.state.clear();
        self.host.clear();
        for (name, step) in steps {
            let stored = HostMoments {
                step,
                exp_avg: read(&format!("{name}.exp_avg"))?,
                exp_avg_sq: read(&format!("{name}.exp_avg_sq"))?,
            };
            self.host.insert(name, stored);
        }
        Ok(())
    }
}

/// The L2 norm over every gradient in `grads` that belongs to a parameter of `module`, read
/// back in one device synchronisation.
pub fn global_grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> f64 {
    let mut visitor = SquareSums {
        grads,
        sums: Vec::new(),
    };
    module.visit(&mut visitor);
    if visitor.sums.is_empty() {
        return 0.0;
    }
    let total = Tensor::cat(visitor.sums, 0).sum().into_scalar::<f32>();
    f64::from(total).sqrt()
}

/// PyTorch's `clip_grad_norm_` factor: gradients are scaled by `max / (norm + 1e-6)` when that
/// is below 1.
pub fn clip_factor(norm: f64, max: Option<f64>) -> f64 {
    match max {
        Some(max) => (max / (norm + 1e-6)).min(1.0),
        None => 1.0,
    }
}

struct SquareSums<'a> {
    grads: &'a GradientsParams,
    sums: Vec<Tensor<1>>,
}

impl ModuleVisitor for SquareSums<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(grad) = self.grads.get::<D>(param.id) {
            self.sums.push(stpi_kernels::square_sum(grad));
        }
    }
}

struct Updater<'a> {
    optim: &'a mut AdamW,
    grads: &'a mut GradientsParams,
    grad_scale: f64,
    lr: &'a dyn Fn(&str) -> f64,
    /// Each updated parameter, in module order, and whether its update stayed finite.
    finite: Vec<(String, Finite)>,
    /// Device-path results still on the device: one number each, 1 when the update stayed
    /// finite and 0 when not.
    pending: Vec<Tensor<1>>,
}

enum Finite {
    Checked(bool),
    /// Index into `Updater::pending`.
    Pending(usize),
}

impl PathMapper for Updater<'_> {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let context = tensor.gradient_checkpointing_strategy();
        let path = path.dotted();
        let shape = tensor.shape();
        let n = shape.num_elements();
        let o = &mut *self.optim;
        let grad = grad.reshape([n]);
        let lr = (self.lr)(&path);
        if o.fused_on_cpu && grad.device() == Device::flex() {
            let (value, finite) =
                host_update(o, path.clone(), tensor.inner(), grad, self.grad_scale, lr);
            self.finite.push((path, Finite::Checked(finite)));
            return Param::from_mapped_value(id, trainable(value, context), mapper);
        }
        let grad = if self.grad_scale == 1.0 {
            grad
        } else {
            grad.mul_scalar(self.grad_scale)
        };
        let device = grad.device();
        let moments = match (o.state.remove(&path), o.host.remove(&path)) {
            (Some(m), _) => m,
            (None, Some(s)) => Moments {
                step: s.step,
                exp_avg: Tensor::from_data(TensorData::new(s.exp_avg, [n]), &device),
                exp_avg_sq: Tensor::from_data(TensorData::new(s.exp_avg_sq, [n]), &device),
            },
            (None, None) => Moments {
                step: 0,
                exp_avg: grad.zeros_like(),
                exp_avg_sq: grad.zeros_like(),
            },
        };
        let step = moments.step + 1;
        let exp_avg = moments.exp_avg.mul_scalar(o.beta1) + grad.clone().mul_scalar(1.0 - o.beta1);
        let exp_avg_sq =
            moments.exp_avg_sq.mul_scalar(o.beta2) + grad.powi_scalar(2).mul_scalar(1.0 - o.beta2);
        let bias1 = 1.0 - o.beta1.powi(step as i32);
        let bias2_sqrt = (1.0 - o.beta2.powi(step as i32)).sqrt();
        let denom = exp_avg_sq
            .clone()
            .sqrt()
            .div_scalar(bias2_sqrt)
            .add_scalar(o.eps);
        let value = tensor.inner().reshape([n]);
        let value = if o.weight_decay == 0.0 {
            value
        } else {
            value.mul_scalar(1.0 - lr * o.weight_decay)
        };
        let value = value - (exp_avg.clone() / denom).mul_scalar(lr / bias1);
        let finite = value.clone().is_finite().all();
        self.pending.push(
            finite
                .bool_and(exp_avg_sq.clone().is_finite().all())
                .float(),
        );
        self.finite
            .push((path.clone(), Finite::Pending(self.pending.len() - 1)));
        o.state.insert(
            path,
            Moments {
                step,
                exp_avg,
                exp_avg_sq,
            },
        );
        Param::from_mapped_value(id, trainable(value.reshape(shape), context), mapper)
    }
}

/// An updated value (without autodiff) as a trainable parameter with the gradient
/// checkpointing of the one it replaces: Burn refuses an op whose operands carry different
/// strategies, and `[memory] checkpointing = "ops"` gives the replicas' devices Burn's.
fn trainable<const D: usize>(
    value: Tensor<D>,
    context: Option<GradientCheckpointingStrategy>,
) -> Tensor<D> {
    let value = Tensor::from_inner(value);
    match context {
        Some(strategy) => value.with_gradient_checkpointing_strategy(strategy),
        None => value,
    }
    .require_grad()
}

/// The CPU path of one parameter's update: the values, gradient and moments as host slices,
/// updated in one fused pass (split over the rayon pool) instead of the device path's fifteen
/// elementwise tensor passes, which Flex runs one by one on one core. Same operations in the
/// same order and precision as the device path. Also returns whether every new value and
/// second moment is finite.
fn host_update<const D: usize>(
    o: &mut AdamW,
    path: String,
    value: Tensor<D>,
    grad: Tensor<1>,
    grad_scale: f64,
    lr: f64,
) -> (Tensor<D>, bool) {
    let shape = value.shape();
    let device = value.device();
    let host = |t: TensorData| t.convert::<f32>().try_into_vec::<f32>();
    let (Ok(mut values), Ok(grad)) = (host(value.into_data()), host(grad.into_data())) else {
        unreachable!("converted to f32 above");
    };
    let n = values.len();
    let mut m = o.host.remove(&path).unwrap_or_else(|| HostMoments {
        step: 0,
        exp_avg: vec![0.0; n],
        exp_avg_sq: vec![0.0; n],
    });
    // Resume refuses a checkpoint whose model shapes differ, so stored moments always fit.
    assert!(
        m.exp_avg.len() == n && m.exp_avg_sq.len() == n && grad.len() == n,
        "AdamW state of `{path}` holds {} values for a parameter of {n}",
        m.exp_avg.len()
    );
    m.step += 1;
    let bias1 = 1.0 - o.beta1.powi(m.step as i32);
    let bias2_sqrt = (1.0 - o.beta2.powi(m.step as i32)).sqrt();
    let k = Coefficients {
        grad_scale: grad_scale as f32,
        beta1: o.beta1 as f32,
        one_minus_beta1: (1.0 - o.beta1) as f32,
        beta2: o.beta2 as f32,
        one_minus_beta2: (1.0 - o.beta2) as f32,
        bias2_sqrt: bias2_sqrt as f32,
        eps: o.eps as f32,
        decay: (1.0 - lr * o.weight_decay) as f32,
        step_size: (lr / bias1) as f32,
    };
    let finite = fused_update(&k, &mut values, &grad, &mut m.exp_avg, &mut m.exp_avg_sq);
    o.host.insert(path, m);
    (
        Tensor::from_data(TensorData::new(values, shape), &device),
        finite,
    )
}

/// AdamW's per-element scalars in f32, as Burn applies a scalar to an f32 tensor.
struct Coefficients {
    grad_scale: f32,
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    bias2_sqrt: f32,
    eps: f32,
    /// 1 − lr·weight_decay.
    decay: f32,
    step_size: f32,
}

/// Elements per rayon task: large enough that scheduling costs nothing, small enough that two
/// threads share even a 1 M-element tensor.
const CHUNK: usize = 1 << 16;

/// Whether every new value and second moment is finite: checked while they are in registers,
/// so the check costs no extra pass over memory.
fn fused_update(k: &Coefficients, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) -> bool {
    use rayon::prelude::*;
    p.par_chunks_mut(CHUNK)
        .zip(g.par_chunks(CHUNK))
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .map(|(((p, g), m), v)| {
            let mut finite = true;
            // Branch-free so it vectorises: a scale or decay of exactly 1 changes no bit.
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = g * k.grad_scale;
                *m = *m * k.beta1 + g * k.one_minus_beta1;
                *v = *v * k.beta2 + g * g * k.one_minus_beta2;
                let denom = v.sqrt() / k.bias2_sqrt + k.eps;
                *p = *p * k.decay - *m / denom * k.step_size;
                finite &= p.is_finite() & v.is_finite();
            }
            finite
        })
        .reduce(|| true, |a, b| a && b)
}

/// A flat f32 tensor for safetensors.
struct Flat {
    values: Vec<f32>,
    shape: [usize; 1],
}

impl Flat {
    fn new(values: Vec<f32>) -> Self {
        let shape = [values.len()];
        Flat { values, shape }
    }
}

impl View for Flat {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Owned(self.values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    fn data_len(&self) -> usize {
        self.values.len() * 4
    }
}
