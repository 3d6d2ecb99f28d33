//! A parquet file read into rows of `parquet::record::Field`s through the row API (no arrow:
//! see the Cargo.toml note), with typed cell access whose errors say what was found.
//!
//! pyarrow writes fixed-size lists as the 3-level LIST (`group (List) { repeated group list {
//! optional element } }`), which the row API hands back as `Field::ListInternal`; LeRobot's
//! `image` struct `{bytes, path}` arrives as `Field::Group`.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use parquet::schema::types::Type;

use crate::error::{DataError, Location, Result};

#[derive(Debug, Clone)]
pub struct Table {
    pub path: PathBuf,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<Field>>,
    /// The file's key-value metadata (`pandas`, `ARROW:schema`, `huggingface`).
    pub metadata: Vec<(String, String)>,
}

fn parquet_error(path: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::malformed(Location::at(path), "parquet", e)
}

/// The schema of `columns` (every column when `None`); a requested column the file lacks is an
/// error.
fn projection(path: &Path, fields: &[Arc<Type>], columns: Option<&[&str]>) -> Result<Option<Type>> {
    let Some(names) = columns else {
        return Ok(None);
    };
    let selected = names
        .iter()
        .map(|name| {
            fields
                .iter()
                .find(|f| f.name() == *name)
                .cloned()
                .ok_or_else(|| {
                    DataError::invalid(
                        Location::at(path).field(*name),
                        "a column of that name",
                        "none",
                    )
                })
        })
        .collect::<Result<Vec<Arc<Type>>>>()?;
    Type::group_type_builder("schema")
        .with_fields(selected)
        .build()
        .map(Some)
        .map_err(|e| parquet_error(path, e))
}

/// A reader of the file that has read its footer only.
fn footer(path: &Path) -> Result<SerializedFileReader<File>> {
    let file = File::open(path).map_err(|e| DataError::io(Location::at(path), e))?;
    SerializedFileReader::new(file).map_err(|e| parquet_error(path, e))
}

impl Table {
    /// Reads `columns` (all when `None`); a requested column the file lacks is an error.
    pub fn read(path: &Path, columns: Option<&[&str]>) -> Result<Self> {
        Self::read_rows(path, columns, None)
    }

    /// As [`Table::read`], but with `rows` (a range of the file's rows) only the row groups
    /// that overlap it are read: LeRobot v3.0 files hold hundreds of episodes, one row group
    /// each as LeRobot writes them, and one episode should not cost the whole file. The rows
    /// returned are those of the overlapping groups, a superset of `rows`.
    pub fn read_rows(
        path: &Path,
        columns: Option<&[&str]>,
        rows: Option<std::ops::Range<u64>>,
    ) -> Result<Self> {
        let reader = footer(path)?;
        let file_meta = reader.metadata().file_metadata();
        let metadata = file_meta
            .key_value_metadata()
            .map(|kv| {
                kv.iter()
                    .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
                    .collect()
            })
            .unwrap_or_default();
        let fields = file_meta.schema().get_fields();
        let projection = projection(path, fields, columns)?;
        let names: Vec<String> = match &projection {
            Some(p) => p
                .get_fields()
                .iter()
                .map(|f| f.name().to_string())
                .collect(),
            None => fields.iter().map(|f| f.name().to_string()).collect(),
        };
        let mut groups = Vec::new();
        let mut start = 0u64;
        for (i, group) in reader.metadata().row_groups().iter().enumerate() {
            let end = start + u64::try_from(group.num_rows()).unwrap_or(0);
            if rows.as_ref().is_none_or(|r| start < r.end && r.start < end) {
                groups.push(i);
            }
            start = end;
        }
        let mut out = Vec::new();
        for i in groups {
            let group = reader
                .get_row_group(i)
                .map_err(|e| parquet_error(path, e))?;
            for row in group
                .get_row_iter(projection.clone())
                .map_err(|e| parquet_error(path, e))?
            {
                let row = row.map_err(|e| parquet_error(path, e))?;
                out.push(row.into_columns().into_iter().map(|(_, f)| f).collect());
            }
        }
        Ok(Table {
            path: path.to_path_buf(),
            columns: names,
            rows: out,
            metadata,
        })
    }

    /// The names of the file's top-level columns, from its footer alone.
    pub fn column_names(path: &Path) -> Result<Vec<String>> {
        let reader = footer(path)?;
        Ok(reader
            .metadata()
            .file_metadata()
            .schema()
            .get_fields()
            .iter()
            .map(|f| f.name().to_string())
            .collect())
    }

    /// The first row of each of the file's row groups, from its footer alone.
    pub fn row_group_starts(path: &Path) -> Result<Vec<u64>> {
        let reader = footer(path)?;
        let mut start = 0u64;
        let mut starts = Vec::new();
        for group in reader.metadata().row_groups() {
            starts.push(start);
            start += u64::try_from(group.num_rows()).unwrap_or(0);
        }
        Ok(starts)
    }

    pub fn column(&self, name: &str) -> Result<usize> {
        self.columns.iter().position(|c| c == name).ok_or_else(|| {
            DataError::invalid(
                Location::at(&self.path).field(name),
                "a column of that name",
                "none",
            )
        })
    }

    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// A cell of `column` in `row` that is not what the reader expected.
pub fn cell_error(
    table: &Table,
    row: usize,
    column: &str,
    expected: &str,
    found: String,
) -> DataError {
    DataError::invalid(
        Location::at(&table.path).field(format!("{column} (row {row})")),
        expected,
        found,
    )
}

pub fn int_cell(table: &Table, row: usize, column: &str) -> Result<i64> {
    let c = table.column(column)?;
    as_i64(&table.rows[row][c]).ok_or_else(|| {
        cell_error(
            table,
            row,
            column,
            "an integer",
            describe(&table.rows[row][c]),
        )
    })
}

pub fn index_cell(table: &Table, row: usize, column: &str) -> Result<u64> {
    let v = int_cell(table, row, column)?;
    u64::try_from(v)
        .map_err(|_| cell_error(table, row, column, "a non-negative integer", v.to_string()))
}

/// A short description of a cell's type for error messages.
pub fn describe(field: &Field) -> String {
    match field {
        Field::ListInternal(l) => format!(
            "a list of {} ({})",
            l.elements().len(),
            l.elements().first().map(describe).unwrap_or_default()
        ),
        Field::Group(_) => "a struct".into(),
        Field::Null => "null".into(),
        Field::Str(_) => "a string".into(),
        Field::Bytes(_) => "binary".into(),
        Field::Bool(_) => "a bool".into(),
        Field::Float(_) | Field::Double(_) | Field::Float16(_) => "a float".into(),
        _ => "an integer".into(),
    }
}

pub fn as_f64(field: &Field) -> Option<f64> {
    Some(match field {
        Field::Float(v) => f64::from(*v),
        Field::Double(v) => *v,
        Field::Float16(v) => f64::from(v.to_f32()),
        _ => return None,
    })
}

pub fn as_i64(field: &Field) -> Option<i64> {
    Some(match field {
        Field::Byte(v) => i64::from(*v),
        Field::Short(v) => i64::from(*v),
        Field::Int(v) => i64::from(*v),
        Field::Long(v) => *v,
        Field::UByte(v) => i64::from(*v),
        Field::UShort(v) => i64::from(*v),
        Field::UInt(v) => i64::from(*v),
        Field::ULong(v) => i64::try_from(*v).ok()?,
        _ => return None,
    })
}

/// A float feature of `len` values: a scalar column for shape (1,), a list otherwise.
pub fn floats(field: &Field, len: usize) -> std::result::Result<Vec<f64>, String> {
    let values: Option<Vec<f64>> = match field {
        Field::ListInternal(l) => l.elements().iter().map(as_f64).collect(),
        other => as_f64(other).map(|v| vec![v]),
    };
    match values {
        Some(v) if v.len() == len => Ok(v),
        _ => Err(describe(field)),
    }
}

pub fn string(field: &Field) -> std::result::Result<&str, String> {
    match field {
        Field::Str(s) => Ok(s),
        other => Err(describe(other)),
    }
}

pub fn strings(field: &Field) -> std::result::Result<Vec<String>, String> {
    match field {
        Field::ListInternal(l) => l
            .elements()
            .iter()
            .map(|e| string(e).map(str::to_string))
            .collect(),
        other => Err(describe(other)),
    }
}

/// The encoded bytes of a LeRobot `image` cell (struct `{bytes, path}`).
pub fn image_bytes(field: &Field) -> std::result::Result<Vec<u8>, String> {
    if let Field::Group(row) = field {
        for (name, f) in row.get_column_iter() {
            if name == "bytes"
                && let Field::Bytes(b) = f
            {
                return Ok(b.data().to_vec());
            }
        }
        return Err("a struct without `bytes`".into());
    }
    Err(describe(field))
}
