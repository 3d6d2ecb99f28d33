//! Mixed precision (the `[precision]` table), the split openpi's JAX trainer uses: frozen groups
//! may be stored in bf16; activations and matmul inputs may run in bf16 while every trainable
//! parameter keeps an f32 master copy with f32 AdamW moments, and softmax, norms, reductions
//! and losses compute in f32 (`stpi_kernels`' ops and the model's input and output sites cast).
//!
//! A field left unset takes the backend's default, which the binary picks with the device
//! (README "Config reference": f32 on the CPU, where Flex's bf16 matmul widens to f32 and back
//! and so only costs time; bf16 on CUDA). Checkpoints stay f32 throughout: a bf16-stored group
//! is written widened, which is exact, so a resumed run casts back the very values it had.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{DType, Device, FloatDType, Tensor};
use serde::{Deserialize, Serialize};
use stpi_model::groups::Group;
use stpi_model::paths::{ModulePath, PathMapper, map_paths};
use stpi_model::stpi::StPi;

/// How a tensor is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    F32,
    Bf16,
}

impl Dtype {
    pub fn bytes(self) -> f64 {
        match self {
            Dtype::F32 => 4.0,
            Dtype::Bf16 => 2.0,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "f32",
            Dtype::Bf16 => "bf16",
        }
    }

    pub fn float(self) -> FloatDType {
        match self {
            Dtype::F32 => FloatDType::F32,
            Dtype::Bf16 => FloatDType::BF16,
        }
    }
}

impl std::str::FromStr for Dtype {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f32" => Ok(Dtype::F32),
            "bf16" => Ok(Dtype::Bf16),
            _ => Err(format!("unknown precision `{s}`; expected f32 or bf16")),
        }
    }
}

/// The storage of what a step holds. Trainable weights, their gradients and AdamW's moments
/// are f32 whatever this says (master weights); `frozen` is how frozen groups are stored and
/// `compute` the dtype of activations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Precision {
    pub frozen: Dtype,
    pub compute: Dtype,
}

impl Default for Precision {
    fn default() -> Self {
        Precision::F32
    }
}

impl Precision {
    /// Everything f32: how every run on the CPU trains by default.
    pub const F32: Precision = Precision {
        frozen: Dtype::F32,
        compute: Dtype::F32,
    };

    /// Frozen groups and activations in bf16.
    pub const BF16: Precision = Precision {
        frozen: Dtype::Bf16,
        compute: Dtype::Bf16,
    };

    /// Both fields at `dtype` (the binaries' `--precision`).
    pub fn uniform(dtype: Dtype) -> Self {
        Precision {
            frozen: dtype,
            compute: dtype,
        }
    }
}

/// The `[precision]` table: each field unset takes the backend's default.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrecisionConfig {
    /// How parameter groups frozen in every phase of the stage are stored.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frozen: Option<Dtype>,
    /// The dtype of activations and matmul inputs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub compute: Option<Dtype>,
}

impl PrecisionConfig {
    /// Whether the table sets nothing (then it is not written into the resolved config, which
    /// stays byte for byte what it was before the table existed).
    pub fn is_unset(&self) -> bool {
        *self == PrecisionConfig::default()
    }

    /// The configured precision, `default` (the backend's) where a field is unset.
    pub fn resolve(&self, default: Precision) -> Precision {
        Precision {
            frozen: self.frozen.unwrap_or(default.frozen),
            compute: self.compute.unwrap_or(default.compute),
        }
    }

    /// The fields of this table over `default` whose dtype `device` cannot run, as
    /// `frozen = "bf16", compute = "bf16"`, each marked where the table left it to the
    /// default; `None` where the device runs both.
    pub fn unsupported_on(&self, default: Precision, device: &Device) -> Option<String> {
        let resolved = self.resolve(default);
        let fields: Vec<String> = [
            ("frozen", self.frozen, resolved.frozen),
            ("compute", self.compute, resolved.compute),
        ]
        .into_iter()
        .filter(|&(_, _, dtype)| !runs(dtype, device))
        .map(|(field, set, dtype)| match set {
            Some(_) => format!("{field} = \"{}\"", dtype.name()),
            None => format!(
                "{field} = \"{}\" (unset: the device's default)",
                dtype.name()
            ),
        })
        .collect();
        (!fields.is_empty()).then(|| fields.join(", "))
    }
}

/// Whether `device` can store and compute in `dtype` (Burn's `supports_dtype`). wgpu's WGSL
/// shaders have no bf16 type: there the first bf16 kernel panics in CubeCL's shader compiler,
/// so a run must be refused before it starts.
pub fn runs(dtype: Dtype, device: &Device) -> bool {
    device.supports_dtype(dtype.float())
}

/// `model` set to run at `precision` with the parameters of `frozen` groups stored in
/// `precision.frozen` (trainable ones stay f32 whatever it says).
pub fn apply(model: StPi, frozen: &[Group], precision: Precision) -> StPi {
    let mut model = store_groups(model, frozen, precision.frozen);
    model.compute = precision.compute.float();
    model
}

/// Every parameter of a group in `groups` cast to `dtype`, detached: a frozen parameter's
/// stored value, never a trainable's master weight.
pub fn store_groups<M: Module>(module: M, groups: &[Group], dtype: Dtype) -> M {
    if dtype == Dtype::F32 {
        return module;
    }
    let mut mapper = Store {
        groups,
        dtype: dtype.float(),
    };
    map_paths(module, &mut mapper)
}

struct Store<'a> {
    groups: &'a [Group],
    dtype: FloatDType,
}

impl PathMapper for Store<'_> {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>> {
        let path = path.dotted();
        if !Group::of(&path).is_some_and(|g| self.groups.contains(&g)) {
            return param;
        }
        let dtype = self.dtype;
        param
            .map(|t| t.cast(dtype).detach())
            .set_require_grad(false)
    }
}

/// Bytes the parameters of `module` occupy, by their stored dtype.
pub fn weight_bytes<M: Module>(module: &M) -> usize {
    struct Bytes(usize);
    impl ModuleVisitor for Bytes {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val();
            let size = match value.dtype() {
                DType::BF16 | DType::F16 => 2,
                DType::F64 => 8,
                _ => 4,
            };
            self.0 += size * value.shape().num_elements();
        }
    }
    let mut bytes = Bytes(0);
    module.visit(&mut bytes);
    bytes.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use stpi_model::groups::ALL_GROUPS;
    use stpi_model::stpi::StPiConfig;

    #[test]
    fn the_table_reads_each_field_and_leaves_the_rest_to_the_backend() {
        let config: PrecisionConfig = toml::from_str("compute = \"bf16\"").unwrap();
        assert_eq!(
            config.resolve(Precision::F32),
            Precision {
                frozen: Dtype::F32,
                compute: Dtype::Bf16
            }
        );
        assert_eq!(
            PrecisionConfig::default().resolve(Precision::BF16),
            Precision::BF16
        );
        assert!(toml::from_str::<PrecisionConfig>("frozen = \"f16\"").is_err());
        assert!(toml::from_str::<PrecisionConfig>("master = \"f32\"").is_err());
    }

    #[test]
    fn the_cpu_runs_both_dtypes() {
        let device = Device::flex();
        assert!(runs(Dtype::Bf16, &device) && runs(Dtype::F32, &device));
        let table = PrecisionConfig {
            compute: Some(Dtype::Bf16),
            ..PrecisionConfig::default()
        };
        assert_eq!(table.unsupported_on(Precision::BF16, &device), None);
    }

    #[cfg(feature = "wgpu")]
    #[test]
    fn wgpu_refuses_bf16_and_names_where_each_field_came_from() {
        if std::env::var_os("STPI_WGPU").is_none() {
            eprintln!("skipped: set STPI_WGPU where a Vulkan driver is installed");
            return;
        }
        let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
        assert!(!runs(Dtype::Bf16, &device) && runs(Dtype::F32, &device));
        let table = PrecisionConfig {
            compute: Some(Dtype::Bf16),
            ..PrecisionConfig::default()
        };
        assert_eq!(
            table.unsupported_on(Precision::BF16, &device).as_deref(),
            Some("frozen = \"bf16\" (unset: the device's default), compute = \"bf16\"")
        );
        assert_eq!(
            table.unsupported_on(Precision::F32, &device).as_deref(),
            Some("compute = \"bf16\"")
        );
        assert_eq!(
            PrecisionConfig::default().unsupported_on(Precision::F32, &device),
            None
        );
    }

    #[test]
    fn only_the_named_groups_are_stored_in_bf16() {
        let model = StPiConfig::tiny().init(&Device::flex());
        let f32 = weight_bytes(&model);
        let frozen: Vec<Group> = ALL_GROUPS
            .into_iter()
            .filter(|g| *g != Group::Fusion)
            .collect();
        let model = apply(model, &frozen, Precision::BF16);
        let fusion = 4 * model.fusion.num_params();
        assert_eq!(weight_bytes(&model), (f32 - fusion) / 2 + fusion);
        assert_eq!(model.fusion.linear.weight.val().dtype(), DType::F32);
        assert_eq!(model.compute, FloatDType::BF16);
    }
}
