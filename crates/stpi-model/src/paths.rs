//! Parameters by their module path (`llm.layers.3.mlp.up_proj.weight`), the names parameter
//! groups, weight files, the optimizer's per-group rates and the moving average go by. Burn hands
//! a visitor or a mapper each parameter without its path; [`visit_paths`] and [`map_paths`] keep
//! it on the way down, so that each use says only what it does with a parameter.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// Where a parameter sits: the field names from the root and the container type of each level
/// (`Linear`, `Embedding`, …), which says how a stored weight is laid out.
#[derive(Debug, Default)]
pub struct ModulePath {
    pub names: Vec<String>,
    pub containers: Vec<String>,
}

impl ModulePath {
    /// The names joined with dots, as groups and weight files write a path.
    pub fn dotted(&self) -> String {
        self.names.join(".")
    }

    fn enter(&mut self, name: &str, container_type: &str) {
        self.names.push(name.to_string());
        self.containers.push(container_type.to_string());
    }

    fn exit(&mut self) {
        self.names.pop();
        self.containers.pop();
    }
}

/// A [`ModuleVisitor`] of float parameters that is told where each one sits.
pub trait PathVisitor {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>);
}

/// A [`ModuleMapper`] of float parameters that is told where each one sits.
pub trait PathMapper {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>>;
}

/// Runs `visitor` over every float parameter of `module`, with its path.
pub fn visit_paths<M: Module, V: PathVisitor>(module: &M, visitor: &mut V) {
    module.visit(&mut Tracked {
        path: ModulePath::default(),
        inner: visitor,
    });
}

/// `module` with every float parameter replaced by what `mapper` makes of it and its path.
pub fn map_paths<M: Module, P: PathMapper>(module: M, mapper: &mut P) -> M {
    module.map(&mut Tracked {
        path: ModulePath::default(),
        inner: mapper,
    })
}

struct Tracked<'a, T> {
    path: ModulePath,
    inner: &'a mut T,
}

impl<V: PathVisitor> ModuleVisitor for Tracked<'_, V> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.exit();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.inner.visit(&self.path, param);
    }
}

impl<P: PathMapper> ModuleMapper for Tracked<'_, P> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.enter(name, container_type);
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.exit();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.inner.map(&self.path, param)
    }
}
