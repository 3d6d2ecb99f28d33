//! Filling a module's parameters from a checkpoint through a [`Layout`].

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use burn::module::{Module, Param};
use burn::tensor::{Tensor, TensorData};

use super::checkpoint::Checkpoint;
use super::layout::{Layout, Route, Target};
use crate::error::ModelError;
use crate::paths::{ModulePath, PathMapper, map_paths};

/// What an import did, so a user sees every key that was not used and why.
#[derive(Debug, Default)]
pub struct ImportReport {
    /// Our parameter paths that received a tensor.
    pub loaded: Vec<String>,
    /// Our parameter paths with no tensor in the checkpoint (left at their initial values).
    pub missing: Vec<String>,
    /// Checkpoint keys that fit nothing in the module.
    pub unexpected: Vec<String>,
    /// Checkpoint keys deliberately not used, with the reason.
    pub ignored: Vec<(String, &'static str)>,
}

impl ImportReport {
    /// Fails unless every parameter was filled and every checkpoint key was accounted for.
    pub fn strict(self) -> Result<Self, ModelError> {
        if self.missing.is_empty() && self.unexpected.is_empty() {
            Ok(self)
        } else {
            Err(ModelError::Incomplete {
                missing: self.missing,
                unexpected: self.unexpected,
            })
        }
    }
}

impl fmt::Display for ImportReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "loaded {} parameter tensor(s); {} missing, {} unexpected, {} ignored",
            self.loaded.len(),
            self.missing.len(),
            self.unexpected.len(),
            self.ignored.len()
        )?;
        for key in &self.missing {
            writeln!(f, "  missing:    {key}")?;
        }
        for key in &self.unexpected {
            writeln!(f, "  unexpected: {key}")?;
        }
        for (key, why) in &self.ignored {
            writeln!(f, "  ignored:    {key} ({why})")?;
        }
        Ok(())
    }
}

/// A checkpoint tensor (or a row block of it) destined for one of our paths.
struct Source {
    key: String,
    rows: Option<(usize, usize)>,
    fallback: bool,
}

const TIED: &str = "tied to the embedding table, which the checkpoint also stores";

/// Loads `checkpoint` into `module`, whose parameter paths are the layout's paths under `scope`
/// (`""` for a whole model, `"llm."` for a bare Gemma, …). Keys routed outside `scope` are
/// reported as ignored. Shape mismatches are errors; missing and unexpected keys are reported,
/// and [`ImportReport::strict`] turns them into an error. A LoRA-adapted module is filled like any
/// other: its base weights and adapter factors are separate parameters under their own paths
/// (see [`super::export`]), so adapters a checkpoint lacks are missing and adapters a module lacks
/// are unexpected.
pub fn import_into<M: Module>(
    module: M,
    checkpoint: &Checkpoint,
    layout: Layout,
    scope: &str,
) -> Result<(M, ImportReport), ModelError> {
    let mut report = ImportReport::default();
    let mut plan: BTreeMap<String, Source> = BTreeMap::new();
    for key in checkpoint.keys() {
        match layout.route(key) {
            Route::Import(targets) => {
                for Target {
                    path,
                    rows,
                    fallback,
                } in targets
                {
                    let Some(local) = path.strip_prefix(scope) else {
                        report
                            .ignored
                            .push((key.to_string(), "outside the module being loaded"));
                        continue;
                    };
                    let source = Source {
                        key: key.to_string(),
                        rows,
                        fallback,
                    };
                    match plan.get(local) {
                        Some(held) if held.fallback && !fallback => {
                            report.ignored.push((held.key.clone(), TIED));
                            plan.insert(local.to_string(), source);
                        }
                        Some(_) if fallback => report.ignored.push((key.to_string(), TIED)),
                        _ => {
                            plan.insert(local.to_string(), source);
                        }
                    }
                }
            }
            Route::Ignore(why) => report.ignored.push((key.to_string(), why)),
            Route::Unknown => report.unexpected.push(key.to_string()),
        }
    }
    report.ignored.dedup();

    let mut filler = Filler {
        checkpoint,
        plan: &plan,
        used: BTreeSet::new(),
        missing: Vec::new(),
        error: None,
    };
    let module = map_paths(module, &mut filler);
    if let Some(err) = filler.error {
        return Err(err);
    }
    report.missing = filler.missing;
    report.loaded = filler.used.iter().cloned().collect();
    for (local, source) in &plan {
        if !filler.used.contains(local) {
            report
                .unexpected
                .push(format!("{} (→ {scope}{local})", source.key));
        }
    }
    Ok((module, report))
}

struct Filler<'a> {
    checkpoint: &'a Checkpoint,
    plan: &'a BTreeMap<String, Source>,
    used: BTreeSet<String>,
    missing: Vec<String>,
    error: Option<ModelError>,
}

impl Filler<'_> {
    /// The source tensor in our layout (a `linear` weight transposed).
    fn fetch(
        &self,
        local: &str,
        expected: &[usize],
        linear: bool,
    ) -> Result<Option<TensorData>, ModelError> {
        let Some(source) = self.plan.get(local) else {
            return Ok(None);
        };
        let (mut values, mut shape) = self.checkpoint.read_f32(&source.key)?;
        // A scalar has no rows to split (it used to panic on `shape[1..]`); left whole, it
        // fails the shape check below like any tensor whose rows do not divide.
        if let Some((part, parts)) = source.rows
            && let Some((&rows, rest)) = shape.split_first()
            && rows % parts == 0
        {
            let per_row: usize = rest.iter().product();
            let block = rows / parts;
            values = values[part * block * per_row..(part + 1) * block * per_row].to_vec();
            shape[0] = block;
        }
        if linear && shape.len() == 2 {
            values = transpose(&values, shape[0], shape[1]);
            shape.swap(0, 1);
        }
        if shape != expected {
            return Err(ModelError::Shape {
                path: self.checkpoint.path_of(&source.key).to_path_buf(),
                key: source.key.clone(),
                target: local.to_string(),
                expected: expected.to_vec(),
                found: shape,
            });
        }
        Ok(Some(TensorData::new(values, shape)))
    }
}

fn transpose(values: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = values[r * cols + c];
        }
    }
    out
}

impl PathMapper for Filler<'_> {
    fn map<const D: usize>(
        &mut self,
        path: &ModulePath,
        param: Param<Tensor<D>>,
    ) -> Param<Tensor<D>> {
        if self.error.is_some() {
            return param;
        }
        let local = path.dotted();
        let expected = param.lazy_shape().to_vec();
        match self.fetch(&local, &expected, super::is_linear_weight(path)) {
            Ok(Some(data)) => {
                let id = param.id;
                let tensor = Tensor::<D>::from_data(data, &param.lazy_device());
                self.used.insert(local);
                param.transform_for_load(tensor, id)
            }
            Ok(None) => {
                self.missing.push(local);
                param
            }
            Err(err) => {
                self.error = Some(err);
                param
            }
        }
    }
}
