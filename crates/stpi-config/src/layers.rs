//! A config file and what it includes, merged into one TOML table. A file may `include` another
//! (a path relative to itself) and override any of its fields: tables merge key by key,
//! everything else (numbers, strings, arrays such as `[[phases]]` or `[[data.sources]]`) is
//! replaced whole. Path-valued fields are resolved against the folder of the file that sets
//! them, before the merge, so an override's path means what it says where it is written.
//!
//! Unknown keys are errors of the typed sections that read the table, and every error names
//! the file, the line (when the key exists) and the field, e.g.
//! `configs/smoke/stage1.toml:14: field \`optim.lr\`: expected a float`.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use crate::error::{ConfigError, Invalid};
use crate::field::{FieldPath, line_of, locate};

/// A config file with the files it includes, merged, and their text, so that later checks can
/// point at a line.
#[derive(Clone, Debug)]
pub struct Layers {
    /// The named file first, then what it includes, in order.
    files: Vec<(PathBuf, String)>,
    merged: toml::Table,
}

/// One file, parsed, its paths resolved and its `include` taken out.
struct Layer {
    table: toml::Table,
    text: String,
    include: Option<PathBuf>,
}

impl Layers {
    /// Reads `path` and every file it includes. `path_fields` names the path-valued fields as
    /// key lists, `*` matching every element of an array (`["data", "sources", "*", "path"]`).
    pub fn load(path: &Path, path_fields: &[&[&str]]) -> Result<Self, ConfigError> {
        let mut files: Vec<(PathBuf, String)> = Vec::new();
        let mut tables = Vec::new();
        let mut next = Some(path.to_path_buf());
        while let Some(file) = next.take() {
            if files.iter().any(|(seen, _)| same_file(seen, &file)) {
                let message = format!("{} is already included (a cycle)", file.display());
                return Err(include_error(
                    files.last().expect("a file includes it"),
                    message,
                ));
            }
            let layer = read_layer(&file, files.last(), path_fields)?;
            next = layer.include;
            tables.push(layer.table);
            files.push((file, layer.text));
        }
        // The named file wins over what it includes: merge from the innermost include outwards.
        let mut merged = toml::Table::new();
        for table in tables.into_iter().rev() {
            merge(&mut merged, table);
        }
        Ok(Layers { files, merged })
    }

    /// The named file.
    pub fn path(&self) -> &Path {
        &self.files[0].0
    }

    /// The merged table as `T`; a failure names the field and the file and line that set it.
    pub fn deserialize<T: DeserializeOwned>(&self) -> Result<T, ConfigError> {
        self.deserialize_table(self.merged.clone())
    }

    /// As [`Layers::deserialize`], with the fields `skip` names (dotted paths) left out first:
    /// sections that another tool owns and checks.
    pub fn deserialize_except<T: DeserializeOwned>(&self, skip: &[&str]) -> Result<T, ConfigError> {
        let mut table = self.merged.clone();
        for field in skip {
            remove(&mut table, &field.split('.').collect::<Vec<_>>());
        }
        self.deserialize_table(table)
    }

    fn deserialize_table<T: DeserializeOwned>(&self, table: toml::Table) -> Result<T, ConfigError> {
        serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let field = FieldPath::parse(&e.path().to_string());
            self.field_error(&field, e.inner().message().to_string())
        })
    }

    /// An error about `field`, pointing at the file and line that set it last (the named file
    /// first, then its includes), or at the named file when no file sets it.
    pub fn field_error(&self, field: &FieldPath, message: impl Into<String>) -> ConfigError {
        // The file that sets the whole field wins; else the first that sets part of it (the
        // table a missing key belongs in); else the named file.
        let found: Vec<_> = self
            .files
            .iter()
            .filter_map(|(path, text)| locate(text, field).map(|(line, whole)| (path, line, whole)))
            .collect();
        let (path, line) = found
            .iter()
            .find(|(_, _, whole)| *whole)
            .or(found.first())
            .map_or((&self.files[0].0, None), |(path, line, _)| {
                (*path, Some(*line))
            });
        ConfigError::Field {
            path: path.clone(),
            line,
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// `invalid`, pinned to the file and line that set its field.
    pub fn locate(&self, invalid: Invalid) -> ConfigError {
        self.field_error(&FieldPath::parse(&invalid.field), invalid.message)
    }
}

/// Reads one file; `including` is the file whose `include` names it, blamed when it cannot be
/// read.
fn read_layer(
    file: &Path,
    including: Option<&(PathBuf, String)>,
    path_fields: &[&[&str]],
) -> Result<Layer, ConfigError> {
    let text = std::fs::read_to_string(file).map_err(|e| match including {
        None => ConfigError::Read {
            path: file.to_path_buf(),
            message: e.to_string(),
        },
        Some(including) => include_error(including, format!("cannot read {}: {e}", file.display())),
    })?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Parse {
        path: file.to_path_buf(),
        line: e.span().map_or(0, |s| line_of(&text, s.start)),
        message: e.message().to_string(),
    })?;
    let base = file.parent().unwrap_or(Path::new(""));
    for field in path_fields {
        resolve_path_field(&mut table, field, base);
    }
    let include = match table.remove("include") {
        None => None,
        Some(toml::Value::String(included)) => Some(base.join(included)),
        Some(other) => {
            let message = format!("expected a path string, found {}", other.type_str());
            return Err(include_error(&(file.to_path_buf(), text), message));
        }
    };
    Ok(Layer {
        table,
        text,
        include,
    })
}

/// An error at the `include` line of `file`.
fn include_error((path, text): &(PathBuf, String), message: String) -> ConfigError {
    let field = FieldPath::parse("include");
    ConfigError::Field {
        path: path.clone(),
        line: locate(text, &field).map(|(l, _)| l),
        field: field.to_string(),
        message,
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// Tables merge key by key; any other value in `top` replaces the one below.
fn merge(below: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (below.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
            (_, value) => {
                below.insert(key, value);
            }
        }
    }
}

/// Takes the value at `field` out of `table`, if it is there.
fn remove(table: &mut toml::Table, field: &[&str]) {
    match field {
        [] => {}
        [last] => {
            table.remove(*last);
        }
        [first, rest @ ..] => {
            if let Some(toml::Value::Table(inner)) = table.get_mut(*first) {
                remove(inner, rest);
            }
        }
    }
}

/// Joins `base` onto the string at `field` (`*` matches every array element), unless absolute.
fn resolve_path_field(table: &mut toml::Table, field: &[&str], base: &Path) {
    let Some((first, rest)) = field.split_first() else {
        return;
    };
    let Some(value) = table.get_mut(*first) else {
        return;
    };
    resolve_value(value, rest, base);
}

fn resolve_value(value: &mut toml::Value, field: &[&str], base: &Path) {
    match (value, field.split_first()) {
        (toml::Value::String(s), None) => *s = base.join(&*s).display().to_string(),
        (toml::Value::Array(items), Some((&"*", rest))) => {
            for item in items {
                resolve_value(item, rest, base);
            }
        }
        (toml::Value::Table(t), Some(_)) => resolve_path_field(t, field, base),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_overrides_leaves_and_keeps_siblings() {
        let mut below: toml::Table = toml::from_str("[a]\nx = 1\ny = 2\n[[b]]\nz = 1\n").unwrap();
        let top: toml::Table = toml::from_str("[a]\ny = 3\n").unwrap();
        merge(&mut below, top);
        assert_eq!(below["a"]["x"].as_integer(), Some(1));
        assert_eq!(below["a"]["y"].as_integer(), Some(3));
        assert!(below["b"].is_array());
    }

    #[test]
    fn remove_takes_out_nested_keys_only() {
        let mut table: toml::Table = toml::from_str("x = 1\n[a]\nb = 2\nc = 3\n").unwrap();
        remove(&mut table, &["a", "b"]);
        remove(&mut table, &["missing", "key"]);
        assert!(table["a"].get("b").is_none());
        assert_eq!(table["a"]["c"].as_integer(), Some(3));
        assert_eq!(table["x"].as_integer(), Some(1));
    }
}
