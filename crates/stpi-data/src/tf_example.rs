//! `tf.train.Example` (tensorflow/core/example/{example,feature}.proto) as hand-written prost
//! messages, so the build needs neither `.proto` files nor protoc — and typed access to its
//! features that turns a missing key or a wrong kind into an error naming the field.

use std::collections::HashMap;

use crate::error::{DataError, Location, Result};

#[derive(Clone, PartialEq, prost::Message)]
pub struct Example {
    #[prost(message, optional, tag = "1")]
    pub features: Option<Features>,
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct Features {
    #[prost(map = "string, message", tag = "1")]
    pub feature: HashMap<String, Feature>,
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct Feature {
    #[prost(oneof = "Kind", tags = "1, 2, 3")]
    pub kind: Option<Kind>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum Kind {
    #[prost(message, tag = "1")]
    BytesList(BytesList),
    #[prost(message, tag = "2")]
    FloatList(FloatList),
    #[prost(message, tag = "3")]
    Int64List(Int64List),
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct BytesList {
    #[prost(bytes = "vec", repeated, tag = "1")]
    pub value: Vec<Vec<u8>>,
}

/// prost decodes both packed and unpacked encodings of repeated scalars, as protobuf requires.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FloatList {
    #[prost(float, repeated, tag = "1")]
    pub value: Vec<f32>,
}

#[derive(Clone, PartialEq, prost::Message)]
pub struct Int64List {
    #[prost(int64, repeated, tag = "1")]
    pub value: Vec<i64>,
}

fn kind_name(kind: &Option<Kind>) -> &'static str {
    match kind {
        Some(Kind::BytesList(_)) => "bytes_list",
        Some(Kind::FloatList(_)) => "float_list",
        Some(Kind::Int64List(_)) => "int64_list",
        None => "an empty feature",
    }
}

/// A decoded example's features with checked, typed access. `at` is where the example came
/// from; each accessor adds the feature key as the field.
#[derive(Debug)]
pub struct FeatureMap {
    at: Location,
    features: HashMap<String, Feature>,
}

impl FeatureMap {
    pub fn decode(at: Location, bytes: &[u8]) -> Result<Self> {
        let example = <Example as prost::Message>::decode(bytes)
            .map_err(|e| DataError::malformed(at.clone(), "tf.train.Example protobuf", e))?;
        Ok(FeatureMap {
            at,
            features: example.features.map(|f| f.feature).unwrap_or_default(),
        })
    }

    /// Changes the location reported from here on (once the episode's name is known).
    pub fn relocate(&mut self, at: Location) {
        self.at = at;
    }

    fn get(&self, key: &str) -> Result<&Option<Kind>> {
        self.features.get(key).map(|f| &f.kind).ok_or_else(|| {
            DataError::invalid(
                self.at.clone().field(key),
                "the feature to be present",
                "no such key",
            )
        })
    }

    fn wrong_kind(&self, key: &str, want: &str, kind: &Option<Kind>) -> DataError {
        DataError::invalid(self.at.clone().field(key), want, kind_name(kind))
    }

    fn wrong_len(&self, key: &str, want: String, found: usize) -> DataError {
        DataError::invalid(self.at.clone().field(key), want, format!("{found} values"))
    }

    /// A float feature with exactly `len` values.
    pub fn floats(&self, key: &str, len: usize) -> Result<&[f32]> {
        match self.get(key)? {
            Some(Kind::FloatList(l)) if l.value.len() == len => Ok(&l.value),
            Some(Kind::FloatList(l)) => {
                Err(self.wrong_len(key, format!("a float_list of {len} values"), l.value.len()))
            }
            kind => Err(self.wrong_kind(key, "a float_list", kind)),
        }
    }

    /// A float feature of `rows` equal rows of any width (a per-step vector flattened).
    pub fn float_rows(&self, key: &str, rows: usize) -> Result<Vec<&[f32]>> {
        match self.get(key)? {
            Some(Kind::FloatList(l)) if rows > 0 && l.value.len() % rows == 0 => {
                Ok(l.value.chunks_exact(l.value.len() / rows).collect())
            }
            Some(Kind::FloatList(l)) => Err(self.wrong_len(
                key,
                format!("a float_list of a multiple of {rows} values (one row per step)"),
                l.value.len(),
            )),
            kind => Err(self.wrong_kind(key, "a float_list", kind)),
        }
    }

    pub fn int64s(&self, key: &str) -> Result<&[i64]> {
        match self.get(key)? {
            Some(Kind::Int64List(l)) => Ok(&l.value),
            kind => Err(self.wrong_kind(key, "an int64_list", kind)),
        }
    }

    /// A bytes feature with exactly `len` values.
    pub fn bytes(&self, key: &str, len: usize) -> Result<&[Vec<u8>]> {
        match self.get(key)? {
            Some(Kind::BytesList(l)) if l.value.len() == len => Ok(&l.value),
            Some(Kind::BytesList(l)) => {
                Err(self.wrong_len(key, format!("a bytes_list of {len} values"), l.value.len()))
            }
            kind => Err(self.wrong_kind(key, "a bytes_list", kind)),
        }
    }

    /// A one-value text feature.
    pub fn text(&self, key: &str) -> Result<String> {
        let value = &self.bytes(key, 1)?[0];
        String::from_utf8(value.clone())
            .map_err(|e| DataError::malformed(self.at.clone().field(key), "UTF-8 text", e))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use prost::Message;

    pub(crate) fn example(features: Vec<(&str, Kind)>) -> Vec<u8> {
        Example {
            features: Some(Features {
                feature: features
                    .into_iter()
                    .map(|(k, v)| (k.to_string(), Feature { kind: Some(v) }))
                    .collect(),
            }),
        }
        .encode_to_vec()
    }

    pub(crate) fn floats(v: &[f32]) -> Kind {
        Kind::FloatList(FloatList { value: v.to_vec() })
    }

    pub(crate) fn bytes(v: &[&[u8]]) -> Kind {
        Kind::BytesList(BytesList {
            value: v.iter().map(|b| b.to_vec()).collect(),
        })
    }

    #[test]
    fn typed_access_names_the_key_on_error() {
        let bytes = example(vec![("a", floats(&[1.0, 2.0])), ("b", bytes(&[b"x"]))]);
        let m = FeatureMap::decode(Location::at("shard"), &bytes).unwrap();
        assert_eq!(m.floats("a", 2).unwrap(), [1.0, 2.0]);
        assert_eq!(m.text("b").unwrap(), "x");
        let e = m.floats("a", 3).unwrap_err().to_string();
        assert_eq!(
            e,
            "shard, field `a`: expected a float_list of 3 values, found 2 values"
        );
        let e = m.floats("b", 1).unwrap_err().to_string();
        assert_eq!(
            e,
            "shard, field `b`: expected a float_list, found bytes_list"
        );
        let e = m.int64s("c").unwrap_err().to_string();
        assert!(
            e.contains("field `c`: expected the feature to be present"),
            "{e}"
        );
    }

    #[test]
    fn garbage_is_a_protobuf_error() {
        let e = FeatureMap::decode(Location::at("shard"), &[0x0a, 0xff, 0xff]).unwrap_err();
        assert!(
            e.to_string()
                .contains("malformed tf.train.Example protobuf"),
            "{e}"
        );
    }
}
