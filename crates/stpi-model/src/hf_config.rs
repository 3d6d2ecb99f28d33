//! Reading sizes out of HF `config.json` objects with errors that name the field.

use serde_json::Value;

use crate::error::ModelError;

fn field_error(source: &str, field: &str, message: &str) -> ModelError {
    ModelError::HfConfig {
        source_name: source.to_string(),
        field: field.to_string(),
        message: message.to_string(),
    }
}

pub fn usize_field(json: &Value, field: &str, source: &str) -> Result<usize, ModelError> {
    optional_usize(json, field, source)?
        .ok_or_else(|| field_error(source, field, "missing; expected a non-negative integer"))
}

pub fn optional_usize(
    json: &Value,
    field: &str,
    source: &str,
) -> Result<Option<usize>, ModelError> {
    match json.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v.as_u64().map(|n| Some(n as usize)).ok_or_else(|| {
            field_error(
                source,
                field,
                &format!("expected a non-negative integer, found {v}"),
            )
        }),
    }
}

pub fn optional_f64(json: &Value, field: &str, source: &str) -> Result<Option<f64>, ModelError> {
    match json.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v
            .as_f64()
            .map(Some)
            .ok_or_else(|| field_error(source, field, &format!("expected a number, found {v}"))),
    }
}

/// A nested object such as PaliGemma's `text_config` / `vision_config`.
pub fn object<'a>(json: &'a Value, field: &str, source: &str) -> Result<&'a Value, ModelError> {
    json.get(field)
        .filter(|v| v.is_object())
        .ok_or_else(|| field_error(source, field, "missing; expected an object"))
}

/// Fails unless `json[field]` is absent (HF's default applies) or equals `supported`: the one
/// variant of an HF option this crate implements.
pub(crate) fn require_value(
    json: &Value,
    field: &str,
    supported: impl Into<Value>,
    source: &str,
) -> Result<(), ModelError> {
    let supported = supported.into();
    match json.get(field) {
        None | Some(Value::Null) => Ok(()),
        Some(found) if *found == supported => Ok(()),
        Some(found) => Err(ModelError::HfConfig {
            source_name: source.to_string(),
            field: field.to_string(),
            message: format!("only {supported} is supported, found {found}"),
        }),
    }
}
