//! The exponential moving average of the trained weights (`[ema]`), kept as openpi keeps it for
//! π0.5 (`TrainState.ema_params`, updated in `scripts/train.py`'s `train_step`): it starts at
//! the weights the stage starts from, and after every optimizer step that was applied becomes
//! `decay · ema + (1 − decay) · weights`, with no warm-up and no bias correction. The two
//! factors are the f32 values of `decay` and `1 − decay` (worked out in f64, as JAX rounds a
//! Python float), and each update is one f32 multiply per term and one add, so a test can
//! recompute it exactly.
//!
//! Only the groups some phase of the stage trains are averaged: a frozen weight never moves,
//! so its average is itself, and storing it would double a paper-scale checkpoint for nothing.
//! An update touches the groups the current phase trains, the ones the step moved: a group
//! that trains only in 2b keeps its starting value through 2a, exactly, where averaging an
//! unmoved weight with itself could round it by an ulp.
//!
//! The averages live flattened in f32 on the device of the model the optimizer updates (the
//! first replica's), and are written as `ema.safetensors` in `model.safetensors`' own format
//! (same keys, linear weights as [out, in]), holding those tensors only: loading it over the
//! raw weights gives the averaged model.

use std::collections::BTreeMap;
use std::path::Path;

use burn::module::Param;
use burn::tensor::Tensor;
use stpi_model::groups::Group;
use stpi_model::import::export::{collect_parameters_where, write_tensors};
use stpi_model::import::{Checkpoint, Layout, import_into};
use stpi_model::paths::{ModulePath, PathMapper, PathVisitor, map_paths, visit_paths};
use stpi_model::stpi::StPi;

use crate::checkpoint::CheckpointError;

pub struct Ema {
    /// `decay` and `1 − decay` in f32.
    keep: f32,
    take: f32,
    /// Flattened averages by module path (`model.safetensors`' keys), not tracked by autodiff.
    values: BTreeMap<String, Tensor<1>>,
}

impl Ema {
    /// Starts the average of every parameter of `groups` at its value in `model`.
    pub fn start(decay: f64, model: &StPi, groups: &[Group]) -> Self {
        let mut capture = Capture {
            groups,
            values: BTreeMap::new(),
        };
        visit_paths(model, &mut capture);
        Ema {
            keep: decay as f32,
            take: (1.0 - decay) as f32,
            values: capture.values,
        }
    }

    /// Starts from the averages `ema.safetensors` at `path` holds; a parameter of `groups` it
    /// lacks starts at its value in `model`.
    pub fn resume(
        decay: f64,
        model: &StPi,
        groups: &[Group],
        path: &Path,
    ) -> Result<Self, CheckpointError> {
        Ok(Ema::start(decay, &overlay(model.clone(), path)?, groups))
    }

    /// After an applied optimizer step: the average of every parameter of `trained` (the groups
    /// the step's phase trains) moves towards its new value in `model`.
    pub fn update(&mut self, model: &StPi, trained: &[Group]) {
        let mut update = Update { trained, ema: self };
        visit_paths(model, &mut update);
    }

    /// Elements averaged, 4 bytes each in memory and on disk.
    pub fn elements(&self) -> usize {
        self.values.values().map(|t| t.shape().num_elements()).sum()
    }

    /// Writes the averages as `ema.safetensors` at `path`; `model` gives each parameter's
    /// shape and orientation.
    pub fn save(&self, model: &StPi, path: &Path) -> Result<(), String> {
        let averaged = map_paths(
            model.clone(),
            &mut Swap {
                values: &self.values,
            },
        );
        let tensors = collect_parameters_where(&averaged, "", &|key| self.values.contains_key(key));
        write_tensors(tensors, path, None).map_err(|e| e.to_string())
    }
}

/// `model` with the averages an `ema.safetensors` holds in place of its weights. A key that
/// names no parameter of `model` is an error: the file belongs to another model.
pub fn overlay(model: StPi, path: &Path) -> Result<StPi, CheckpointError> {
    let damaged = |message: String| CheckpointError::Damaged {
        path: path.to_path_buf(),
        message,
    };
    let file = Checkpoint::open(path).map_err(|e| damaged(e.to_string()))?;
    let (model, report) =
        import_into(model, &file, Layout::Native, "").map_err(|e| damaged(e.to_string()))?;
    if !report.unexpected.is_empty() {
        return Err(damaged(format!(
            "averages of parameters the model does not have: {}",
            report.unexpected.join(", ")
        )));
    }
    Ok(model)
}

/// The trainer's model tensors carry autodiff; the averages never do.
fn untracked<const D: usize>(param: &Param<Tensor<D>>) -> Tensor<1> {
    let value = param.base().inner();
    let n = value.shape().num_elements();
    value.reshape([n])
}

struct Capture<'a> {
    groups: &'a [Group],
    values: BTreeMap<String, Tensor<1>>,
}

impl PathVisitor for Capture<'_> {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>) {
        let path = path.dotted();
        if Group::of(&path).is_some_and(|g| self.groups.contains(&g)) {
            self.values.insert(path, untracked(param));
        }
    }
}

struct Update<'a> {
    trained: &'a [Group],
    ema: &'a mut Ema,
}

impl PathVisitor for Update<'_> {
    fn visit<const D: usize>(&mut self, path: &ModulePath, param: &Param<Tensor<D>>) {
        let path = path.dotted();
        if !Group::of(&path).is_some_and(|g| self.trained.contains(&g)) {
            return;
        }
        let (keep, take) = (self.ema.keep, self.ema.take);
        if let Some(average) = self.ema.values.remove(&path) {
            let moved = average
                .mul_scalar(keep)
                .add(untracked(param).mul_scalar(take));
            self.ema.values.insert(path, moved);
        }
    }
}

/// Puts the averages in place of the weights they average.
struct Swap<'a> {
    values: &'a BTreeMap<String, Tensor<1>>,
}

impl PathMapper for Swap<'_> {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>> {
        let Some(average) = self.values.get(&path.dotted()) else {
            return param;
        };
        let (id, tensor, mapper) = param.consume();
        let value = average.clone().reshape(tensor.shape());
        Param::from_mapped_value(id, value, mapper)
    }
}

#[cfg(test)]
mod tests {
    use burn::module::{Module, ModuleMapper};
    use burn::tensor::Device;
    use stpi_model::import::export::collect_parameters;
    use stpi_model::stpi::StPiConfig;

    use super::*;

    /// Every parameter by key, as f32 in the file's orientation.
    fn read(model: &StPi) -> BTreeMap<String, Vec<f32>> {
        collect_parameters(model, "")
            .into_iter()
            .map(|(key, (_, bytes))| {
                let values = bytes
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                (key, values)
            })
            .collect()
    }

    /// What an optimizer step does to the weights, for the test: every parameter moves.
    struct Move(f32);

    impl ModuleMapper for Move {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            param.map(|t| t.mul_scalar(0.75).add_scalar(self.0))
        }
    }

    fn bits(values: &[f32]) -> Vec<u32> {
        values.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn the_average_is_decay_times_itself_plus_one_minus_decay_times_the_weights_in_f32() {
        let device = Device::flex();
        let mut model = StPiConfig::tiny().init(&device);
        let start = read(&model);
        let averaged = [Group::Fusion, Group::TimeEncoder];
        let in_ema = |key: &str| Group::of(key).is_some_and(|g| averaged.contains(&g));
        let decay = 0.9;
        let (keep, take) = (decay as f32, (1.0 - decay) as f32);
        let mut ema = Ema::start(decay, &model, &averaged);
        let mut expected: BTreeMap<String, Vec<f32>> = start
            .iter()
            .filter(|(key, _)| in_ema(key))
            .map(|(key, values)| (key.clone(), values.clone()))
            .collect();
        // Three steps that train the fusion only (phase "2a"): the time encoder, which trains
        // in a later phase, keeps its starting value bit for bit.
        for step in 1..=3 {
            model = model.map(&mut Move(0.01 * step as f32));
            ema.update(&model, &[Group::Fusion]);
            let weights = read(&model);
            for (key, average) in expected.iter_mut() {
                if Group::of(key) == Some(Group::Fusion) {
                    for (e, w) in average.iter_mut().zip(&weights[key]) {
                        *e = keep * *e + take * w;
                    }
                }
            }
        }
        let path =
            std::env::temp_dir().join(format!("stpi-ema-{}.safetensors", std::process::id()));
        ema.save(&model, &path).unwrap();
        assert_eq!(
            ema.elements(),
            expected.values().map(Vec::len).sum::<usize>()
        );
        let overlaid = read(&overlay(model.clone(), &path).unwrap());
        let raw = read(&model);
        for (key, values) in &overlaid {
            match expected.get(key) {
                Some(want) => assert_eq!(bits(values), bits(want), "{key}"),
                // Frozen throughout: not in the file, the raw weight.
                None => assert_eq!(bits(values), bits(&raw[key]), "{key}"),
            }
        }
        assert!(
            expected
                .keys()
                .any(|k| Group::of(k) == Some(Group::TimeEncoder))
        );
        for (key, want) in &expected {
            if Group::of(key) == Some(Group::TimeEncoder) {
                assert_eq!(bits(want), bits(&start[key]), "{key}");
            } else {
                assert_ne!(bits(want), bits(&raw[key]), "{key} did not average");
            }
        }
        // Resuming reads back exactly what was saved.
        let resumed = Ema::resume(decay, &model, &averaged, &path).unwrap();
        let again = path.with_extension("again.safetensors");
        resumed.save(&model, &again).unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            std::fs::read(&again).unwrap()
        );
        std::fs::remove_file(&path).unwrap();
        std::fs::remove_file(&again).unwrap();
    }
}
