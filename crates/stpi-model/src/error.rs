//! The model crate's one error type: every variant names the file, key or field at fault.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error("{}: not a valid safetensors file: {message}", path.display())]
    Safetensors { path: PathBuf, message: String },
    #[error("{}: tensor `{key}` has dtype {found}; expected {expected}", path.display())]
    Dtype {
        path: PathBuf,
        key: String,
        found: String,
        expected: &'static str,
    },
    #[error("{}: tensor `{key}` (imported as `{target}`) has shape {found:?}; the model expects {expected:?}", path.display())]
    Shape {
        path: PathBuf,
        key: String,
        target: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("{}: tensor `{key}` appears in more than one shard", path.display())]
    DuplicateKey { path: PathBuf, key: String },
    #[error("{source_name}: field `{field}`: {message}")]
    HfConfig {
        source_name: String,
        field: String,
        message: String,
    },
    #[error("model config field `{field}`: {message}")]
    Config { field: String, message: String },
    #[error("import left {} parameter(s) without weights (first: `{}`) and {} checkpoint tensor(s) unused (first: `{}`)", missing.len(), missing.first().map_or("", String::as_str), unexpected.len(), unexpected.first().map_or("", String::as_str))]
    Incomplete {
        missing: Vec<String>,
        unexpected: Vec<String>,
    },
}

impl ModelError {
    pub(crate) fn io(path: impl Into<PathBuf>, err: impl std::fmt::Display) -> Self {
        Self::Io {
            path: path.into(),
            message: err.to_string(),
        }
    }
}
