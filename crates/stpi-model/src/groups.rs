//! The parameter groups of SPEC §3.1: every parameter belongs to exactly one, decided by its
//! module path, so freezing, LoRA and learning rates are data (a list of group names) rather
//! than code.

use std::fmt;
use std::str::FromStr;

use burn::module::{Module, Param};
use burn::tensor::Tensor;

use crate::paths::{ModulePath, PathMapper, PathVisitor, map_paths, visit_paths};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Group {
    Vision,
    VisionProj,
    GeometryEncoder,
    GeometryAdapter,
    TimeEncoder,
    Fusion,
    Llm,
    LlmLora,
    PromptsSemantic,
    PromptsSpatial,
    PromptsTemporal,
    HeadsSpatial,
    HeadsTemporal,
    Expert,
    ActionIo,
}

pub const ALL_GROUPS: [Group; 15] = [
    Group::Vision,
    Group::VisionProj,
    Group::GeometryEncoder,
    Group::GeometryAdapter,
    Group::TimeEncoder,
    Group::Fusion,
    Group::Llm,
    Group::LlmLora,
    Group::PromptsSemantic,
    Group::PromptsSpatial,
    Group::PromptsTemporal,
    Group::HeadsSpatial,
    Group::HeadsTemporal,
    Group::Expert,
    Group::ActionIo,
];

impl Group {
    pub fn name(self) -> &'static str {
        match self {
            Group::Vision => "vision",
            Group::VisionProj => "vision_proj",
            Group::GeometryEncoder => "geometry.encoder",
            Group::GeometryAdapter => "geometry.adapter",
            Group::TimeEncoder => "time_encoder",
            Group::Fusion => "fusion",
            Group::Llm => "llm",
            Group::LlmLora => "llm_lora",
            Group::PromptsSemantic => "prompts.semantic",
            Group::PromptsSpatial => "prompts.spatial",
            Group::PromptsTemporal => "prompts.temporal",
            Group::HeadsSpatial => "heads.spatial",
            Group::HeadsTemporal => "heads.temporal",
            Group::Expert => "expert",
            Group::ActionIo => "action_io",
        }
    }

    /// The group of a parameter path (`llm.layers.0.self_attn.q_proj.weight`, …). LoRA adapters
    /// live under `llm` but form their own group so that stage 2 can train them alone.
    pub fn of(path: &str) -> Option<Group> {
        if path.starts_with("llm.") && path.split('.').any(|p| p.starts_with("lora")) {
            return Some(Group::LlmLora);
        }
        ALL_GROUPS
            .into_iter()
            .filter(|g| *g != Group::LlmLora)
            .find(|g| {
                path == g.name()
                    || path
                        .strip_prefix(g.name())
                        .is_some_and(|rest| rest.starts_with('.'))
            })
    }
}

impl fmt::Display for Group {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Group {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ALL_GROUPS
            .into_iter()
            .find(|g| g.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = ALL_GROUPS.iter().map(|g| g.name()).collect();
                format!(
                    "unknown parameter group `{s}`; expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// Parameter count of every group, in [`ALL_GROUPS`] order, read from shapes only (lazy
/// parameters are not allocated). A path outside every group is returned separately so that a
/// test can insist there is none.
pub fn parameter_table<M: Module>(module: &M) -> (Vec<(Group, usize)>, Vec<String>) {
    let mut counter = Counter {
        counts: ALL_GROUPS.iter().map(|g| (*g, 0)).collect(),
        orphans: Vec::new(),
    };
    visit_paths(module, &mut counter);
    (counter.counts, counter.orphans)
}

struct Counter {
    counts: Vec<(Group, usize)>,
    orphans: Vec<String>,
}

impl PathVisitor for Counter {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>) {
        let path = path.dotted();
        let n = param.lazy_shape().num_elements();
        match Group::of(&path) {
            Some(group) => {
                let slot = self
                    .counts
                    .iter_mut()
                    .find(|(g, _)| *g == group)
                    .expect("every group is counted");
                slot.1 += n;
            }
            None => self.orphans.push(path),
        }
    }
}

/// Makes exactly the parameters of `trainable` require gradients; every other parameter is
/// frozen (no gradient, hence no optimizer state, and it never moves). On a VLM carrying LoRA
/// adapters ([`crate::lora`]) the mapper sees each adapted weight's base (`llm`) and its factors
/// (`llm_lora`) separately, so `[LlmLora]` trains the adapters alone and adding `Llm` would
/// fine-tune the bases under them too.
pub fn set_trainable<M: Module>(module: M, trainable: &[Group]) -> M {
    map_paths(module, &mut Trainable(trainable))
}

struct Trainable<'a>(&'a [Group]);

impl PathMapper for Trainable<'_> {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>> {
        let group = Group::of(&path.dotted());
        param.set_require_grad(group.is_some_and(|g| self.0.contains(&g)))
    }
}
