//! Safetensors checkpoints as published: one file, or shards listed by
//! `model.safetensors.index.json`. Files are memory-mapped so a 6 GB checkpoint costs no copy
//! until a tensor is read, and each tensor is widened to f32 as it is read.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use safetensors::{Dtype, SafeTensors};

use crate::error::ModelError;

/// A tensor as stored: where it lives and what it claims to be.
#[derive(Clone, Debug)]
pub struct StoredTensor {
    pub file: usize,
    /// The name inside the file (differs from the logical key under [`Checkpoint::subtree`]).
    pub stored_key: String,
    pub dtype: Dtype,
    pub shape: Vec<usize>,
}

/// A tensor's stored bytes, borrowed from the memory map.
struct RawTensor<'a> {
    bytes: &'a [u8],
    dtype: Dtype,
    shape: Vec<usize>,
    path: &'a Path,
}

pub struct Checkpoint {
    paths: Vec<PathBuf>,
    maps: Vec<Mmap>,
    tensors: BTreeMap<String, StoredTensor>,
    metadata: BTreeMap<String, String>,
}

impl Checkpoint {
    /// `path` is a `.safetensors` file, a `model.safetensors.index.json`, or a directory holding
    /// either.
    pub fn open(path: &Path) -> Result<Self, ModelError> {
        let files = if path.is_dir() {
            let index = path.join("model.safetensors.index.json");
            if index.is_file() {
                shard_files(&index)?
            } else if path.join("model.safetensors").is_file() {
                vec![path.join("model.safetensors")]
            } else {
                return Err(ModelError::io(
                    path,
                    "directory holds neither model.safetensors nor model.safetensors.index.json",
                ));
            }
        } else if path.extension().is_some_and(|e| e == "json") {
            shard_files(path)?
        } else {
            vec![path.to_path_buf()]
        };

        let mut checkpoint = Self {
            paths: Vec::new(),
            maps: Vec::new(),
            tensors: BTreeMap::new(),
            metadata: BTreeMap::new(),
        };
        for file in files {
            checkpoint.add_file(file)?;
        }
        Ok(checkpoint)
    }

    fn add_file(&mut self, path: PathBuf) -> Result<(), ModelError> {
        let file = File::open(&path).map_err(|e| ModelError::io(&path, e))?;
        // SAFETY: the map is read-only and the file is not modified while a checkpoint is open;
        // a concurrent writer would be a user error that at worst yields garbage values.
        let map = unsafe { Mmap::map(&file) }.map_err(|e| ModelError::io(&path, e))?;
        let index = self.maps.len();
        {
            let (_, header) =
                SafeTensors::read_metadata(&map).map_err(|e| ModelError::Safetensors {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
            if let Some(meta) = header.metadata() {
                self.metadata
                    .extend(meta.iter().map(|(k, v)| (k.clone(), v.clone())));
            }
            let st = SafeTensors::deserialize(&map).map_err(|e| ModelError::Safetensors {
                path: path.clone(),
                message: e.to_string(),
            })?;
            for (name, view) in st.tensors() {
                let stored = StoredTensor {
                    file: index,
                    stored_key: name.clone(),
                    dtype: view.dtype(),
                    shape: view.shape().to_vec(),
                };
                if self.tensors.insert(name.clone(), stored).is_some() {
                    return Err(ModelError::DuplicateKey { path, key: name });
                }
            }
        }
        self.paths.push(path);
        self.maps.push(map);
        Ok(())
    }

    /// Only the tensors under `prefix`, renamed without it: a model stored inside a larger
    /// file (a training checkpoint, a fixture that also holds inputs and outputs).
    pub fn subtree(mut self, prefix: &str) -> Self {
        self.tensors = std::mem::take(&mut self.tensors)
            .into_iter()
            .filter_map(|(k, t)| k.strip_prefix(prefix).map(|rest| (rest.to_string(), t)))
            .collect();
        self
    }

    /// The `__metadata__` header entries of every file.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    pub fn get(&self, key: &str) -> Option<&StoredTensor> {
        self.tensors.get(key)
    }

    /// The file a tensor lives in, for error messages.
    pub fn path_of(&self, key: &str) -> &Path {
        self.tensors
            .get(key)
            .map_or(self.paths[0].as_path(), |t| self.paths[t.file].as_path())
    }

    /// Raw little-endian bytes of a tensor with its dtype and shape.
    fn view(&self, key: &str) -> Result<RawTensor<'_>, ModelError> {
        let stored = self
            .tensors
            .get(key)
            .ok_or_else(|| ModelError::io(&self.paths[0], format!("no tensor named `{key}`")))?;
        let path = self.paths[stored.file].as_path();
        let st = SafeTensors::deserialize(&self.maps[stored.file]).map_err(|e| {
            ModelError::Safetensors {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })?;
        let view = st
            .tensor(&stored.stored_key)
            .map_err(|e| ModelError::Safetensors {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        Ok(RawTensor {
            bytes: view.data(),
            dtype: view.dtype(),
            shape: view.shape().to_vec(),
            path,
        })
    }

    /// The tensor's values widened to f32, row-major, with its stored shape.
    pub fn read_f32(&self, key: &str) -> Result<(Vec<f32>, Vec<usize>), ModelError> {
        let RawTensor {
            bytes,
            dtype,
            shape,
            path,
        } = self.view(key)?;
        let values = match dtype {
            Dtype::F32 => bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::BF16 => bytes
                .chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::F16 => bytes
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::F64 => bytes
                .chunks_exact(8)
                .map(|b| {
                    f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32
                })
                .collect(),
            other => {
                return Err(ModelError::Dtype {
                    path: path.to_path_buf(),
                    key: key.to_string(),
                    found: format!("{other:?}"),
                    expected: "a float tensor (f32, f16, bf16 or f64)",
                });
            }
        };
        Ok((values, shape))
    }

    /// An integer tensor (token ids, positions) as i64.
    pub fn read_i64(&self, key: &str) -> Result<(Vec<i64>, Vec<usize>), ModelError> {
        let RawTensor {
            bytes,
            dtype,
            shape,
            path,
        } = self.view(key)?;
        let values = match dtype {
            Dtype::I64 => bytes
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect(),
            Dtype::I32 => bytes
                .chunks_exact(4)
                .map(|b| i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])))
                .collect(),
            other => {
                return Err(ModelError::Dtype {
                    path: path.to_path_buf(),
                    key: key.to_string(),
                    found: format!("{other:?}"),
                    expected: "an integer tensor (i64 or i32)",
                });
            }
        };
        Ok((values, shape))
    }
}

/// The distinct shard files named by an index, in first-mention order.
fn shard_files(index: &Path) -> Result<Vec<PathBuf>, ModelError> {
    let text = std::fs::read_to_string(index).map_err(|e| ModelError::io(index, e))?;
    let json: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| ModelError::io(index, format!("invalid JSON: {e}")))?;
    let map = json
        .get("weight_map")
        .and_then(|m| m.as_object())
        .ok_or_else(|| {
            ModelError::io(
                index,
                "field `weight_map`: missing; expected an object of key → shard file",
            )
        })?;
    let dir = index.parent().unwrap_or(Path::new("."));
    let mut files: Vec<PathBuf> = Vec::new();
    for (key, file) in map {
        let name = file.as_str().ok_or_else(|| {
            ModelError::io(
                index,
                format!("field `weight_map.{key}`: expected a file name string"),
            )
        })?;
        let path = dir.join(name);
        if !files.contains(&path) {
            files.push(path);
        }
    }
    Ok(files)
}
