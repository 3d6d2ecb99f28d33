//! Field paths (`data.sources[1].path`) and where a file sets one.

use std::fmt;

/// One step of a field path: a key or an array index.
#[derive(Clone, Debug, PartialEq)]
pub enum Key {
    Name(String),
    Index(usize),
}

/// A dotted field path such as `data.sources[1].path`.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FieldPath(pub Vec<Key>);

impl FieldPath {
    pub fn parse(text: &str) -> Self {
        let mut keys = Vec::new();
        for part in text.split('.') {
            let mut rest = part;
            if let Some(open) = rest.find('[') {
                keys.push(Key::Name(rest[..open].to_string()));
                rest = &rest[open..];
                while let Some(stripped) = rest.strip_prefix('[') {
                    let close = stripped.find(']').unwrap_or(stripped.len());
                    if let Ok(i) = stripped[..close].parse() {
                        keys.push(Key::Index(i));
                    }
                    rest = stripped.get(close + 1..).unwrap_or("");
                }
            } else if !rest.is_empty() {
                keys.push(Key::Name(rest.to_string()));
            }
        }
        FieldPath(keys)
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, key) in self.0.iter().enumerate() {
            match key {
                Key::Name(name) if i == 0 => write!(f, "{name}")?,
                Key::Name(name) => write!(f, ".{name}")?,
                Key::Index(index) => write!(f, "[{index}]")?,
            }
        }
        Ok(())
    }
}

pub(crate) fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// The line on which `field` (or the deepest part of it present) is set in `text`, and whether
/// the whole field is there.
pub(crate) fn locate(text: &str, field: &FieldPath) -> Option<(usize, bool)> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut span = None;
    let mut depth = 0;
    let mut value: Option<&DeValue> = None;
    for key in &field.0 {
        let next = match (key, value) {
            (Key::Name(name), None | Some(DeValue::Table(_))) => {
                if let Some(DeValue::Table(t)) = value {
                    table = t;
                }
                table
                    .iter()
                    .find(|(k, _)| k.get_ref().as_ref() == name.as_str())
                    .map(|(k, v)| (k.span(), v))
            }
            (Key::Index(i), Some(DeValue::Array(items))) => {
                items.get(*i).map(|item| (item.span(), item))
            }
            _ => None,
        };
        let Some((found, v)) = next else { break };
        span = Some(found);
        depth += 1;
        value = Some(v.get_ref());
    }
    span.map(|s| (line_of(text, s.start), depth == field.0.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths_parse_and_print() {
        let p = FieldPath::parse("data.sources[1].path");
        assert_eq!(
            p.0,
            [
                Key::Name("data".into()),
                Key::Name("sources".into()),
                Key::Index(1),
                Key::Name("path".into())
            ]
        );
        assert_eq!(p.to_string(), "data.sources[1].path");
    }

    #[test]
    fn locate_finds_keys_in_tables_and_arrays_of_tables() {
        let text = "stage = \"1\"\n\n[optim]\nlr = 1e-5\n\n[[phases]]\nrecipe = \"1\"\n\n[[phases]]\nrecipe = \"2a\"\nsteps = 3\n";
        assert_eq!(locate(text, &FieldPath::parse("stage")), Some((1, true)));
        assert_eq!(locate(text, &FieldPath::parse("optim.lr")), Some((4, true)));
        assert_eq!(
            locate(text, &FieldPath::parse("phases[1].steps")),
            Some((11, true))
        );
        // A missing leaf points at the deepest part that exists.
        assert_eq!(
            locate(text, &FieldPath::parse("optim.eps")),
            Some((3, false))
        );
        assert_eq!(locate(text, &FieldPath::parse("schedule")), None);
    }
}
