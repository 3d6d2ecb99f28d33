//! openpi-client's `msgpack_numpy` encoding: a NumPy array travels as a map with the binary
//! keys `__ndarray__`, `data` (the raw bytes), `dtype` (NumPy's `dtype.str`, e.g. `<f4`, `|u1`)
//! and `shape`; a NumPy scalar as `__npgeneric__`, `data` (the plain value) and `dtype`. The
//! client's unpacker looks the keys up as bytes, so replies must use binary keys too.

use rmpv::Value;

/// The element types a request may carry, as NumPy names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl Dtype {
    fn parse(s: &str) -> Option<(Self, bool)> {
        let (order, kind) = s.split_at(s.len().min(1));
        let big = match order {
            "<" | "|" | "=" => false,
            ">" => true,
            _ => return None,
        };
        let dtype = match kind {
            "b1" => Dtype::Bool,
            "u1" => Dtype::U8,
            "i1" => Dtype::I8,
            "u2" => Dtype::U16,
            "i2" => Dtype::I16,
            "u4" => Dtype::U32,
            "i4" => Dtype::I32,
            "u8" => Dtype::U64,
            "i8" => Dtype::I64,
            "f4" => Dtype::F32,
            "f8" => Dtype::F64,
            _ => return None,
        };
        Some((dtype, big))
    }

    pub fn size(self) -> usize {
        match self {
            Dtype::Bool | Dtype::U8 | Dtype::I8 => 1,
            Dtype::U16 | Dtype::I16 => 2,
            Dtype::U32 | Dtype::I32 | Dtype::F32 => 4,
            Dtype::U64 | Dtype::I64 | Dtype::F64 => 8,
        }
    }

    pub fn is_float(self) -> bool {
        matches!(self, Dtype::F32 | Dtype::F64)
    }
}

/// A decoded array: little-endian bytes, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct NdArray {
    pub dtype: Dtype,
    /// NumPy's spelling, for messages.
    pub dtype_name: String,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

impl NdArray {
    /// Every element as f64.
    pub fn to_f64(&self) -> Vec<f64> {
        let n = self.dtype.size();
        self.data
            .chunks_exact(n)
            .map(|b| {
                let mut a = [0u8; 8];
                a[..n].copy_from_slice(b);
                match self.dtype {
                    Dtype::Bool | Dtype::U8 => f64::from(b[0]),
                    Dtype::I8 => f64::from(b[0] as i8),
                    Dtype::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
                    Dtype::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
                    Dtype::U32 => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
                    Dtype::I32 => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
                    Dtype::F32 => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
                    Dtype::U64 => u64::from_le_bytes(a) as f64,
                    Dtype::I64 => i64::from_le_bytes(a) as f64,
                    Dtype::F64 => f64::from_le_bytes(a),
                }
            })
            .collect()
    }

    /// `[d0, d1, …]` with the dtype, for messages.
    pub fn describe(&self) -> String {
        format!("{} array of shape {:?}", self.dtype_name, self.shape)
    }
}

/// The value under `key` of an msgpack map, the key given as string or bytes.
pub fn get<'a>(map: &'a [(Value, Value)], key: &str) -> Option<&'a Value> {
    map.iter()
        .find(|(k, _)| match k {
            Value::String(s) => s.as_str() == Some(key),
            Value::Binary(b) => b == key.as_bytes(),
            _ => false,
        })
        .map(|(_, v)| v)
}

/// What `value` is, in NumPy/Python terms, for messages.
pub fn kind(value: &Value) -> String {
    match value {
        Value::Nil => "None".into(),
        Value::Boolean(_) => "a bool".into(),
        Value::Integer(_) => "an int".into(),
        Value::F32(_) | Value::F64(_) => "a float".into(),
        Value::String(_) => "a str".into(),
        Value::Binary(b) => format!("{} bytes", b.len()),
        Value::Array(a) => format!("a list of {}", a.len()),
        Value::Map(m) => match ndarray(m) {
            Some(Ok(a)) => a.describe(),
            _ => "a dict".into(),
        },
        Value::Ext(..) => "an msgpack extension".into(),
    }
}

/// The array a map encodes (`None`: the map is no `__ndarray__`), or why it is malformed.
pub fn ndarray(map: &[(Value, Value)]) -> Option<Result<NdArray, String>> {
    get(map, "__ndarray__")?;
    Some(decode_ndarray(map))
}

fn decode_ndarray(map: &[(Value, Value)]) -> Result<NdArray, String> {
    let dtype_name = match get(map, "dtype") {
        Some(Value::String(s)) => s.as_str().unwrap_or_default().to_string(),
        Some(Value::Binary(b)) => String::from_utf8_lossy(b).into_owned(),
        _ => return Err("an __ndarray__ without a dtype string".into()),
    };
    let (dtype, big) = Dtype::parse(&dtype_name).ok_or_else(|| {
        format!("an array of dtype {dtype_name:?}; expected bool, (u)int8–64, float32 or float64")
    })?;
    let Some(Value::Array(dims)) = get(map, "shape") else {
        return Err("an __ndarray__ without a shape list".into());
    };
    let shape = dims
        .iter()
        .map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok()))
        .collect::<Option<Vec<usize>>>()
        .ok_or("an __ndarray__ whose shape is not a list of sizes")?;
    let Some(Value::Binary(data)) = get(map, "data") else {
        return Err("an __ndarray__ without its data bytes".into());
    };
    let elements = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or("an __ndarray__ shape too large")?;
    if elements.checked_mul(dtype.size()) != Some(data.len()) {
        return Err(format!(
            "a {dtype_name} array of shape {shape:?} with {} data bytes; expected {}",
            data.len(),
            elements.saturating_mul(dtype.size())
        ));
    }
    let mut data = data.clone();
    if big {
        for element in data.chunks_exact_mut(dtype.size()) {
            element.reverse();
        }
    }
    Ok(NdArray {
        dtype,
        dtype_name,
        shape,
        data,
    })
}

/// A float32 array as the client's unpacker rebuilds it into an `np.ndarray`.
pub fn f32_array(values: &[f32], shape: &[usize]) -> Value {
    let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    encoded("<f4", data, shape)
}

/// A uint8 array (an image, as clients send them) in `msgpack_numpy`'s encoding.
pub fn u8_array(data: Vec<u8>, shape: &[usize]) -> Value {
    encoded("|u1", data, shape)
}

/// `msgpack_numpy`'s encoding of an array: its raw bytes, numpy dtype string and shape.
fn encoded(dtype: &str, data: Vec<u8>, shape: &[usize]) -> Value {
    let key = |k: &str| Value::Binary(k.as_bytes().to_vec());
    Value::Map(vec![
        (key("__ndarray__"), Value::Boolean(true)),
        (key("data"), Value::Binary(data)),
        (key("dtype"), Value::from(dtype)),
        (
            key("shape"),
            Value::Array(shape.iter().map(|&d| Value::from(d as u64)).collect()),
        ),
    ])
}

/// A map with string keys.
pub fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(
        entries
            .into_iter()
            .map(|(k, v)| (Value::from(k), v))
            .collect(),
    )
}

/// The msgpack bytes of `value`.
pub fn pack(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, value).expect("writing to a Vec cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn array(dtype: &str, shape: &[u64], data: Vec<u8>) -> Vec<(Value, Value)> {
        let shape: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
        match encoded(dtype, data, &shape) {
            Value::Map(entries) => entries,
            _ => unreachable!("an encoded array is a map"),
        }
    }

    #[test]
    fn arrays_decode_in_both_byte_orders_and_round_trip() {
        let little = array(
            "<f4",
            &[2],
            [1.5f32, -2.0]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        );
        let big = array(
            ">f4",
            &[2],
            [1.5f32, -2.0]
                .iter()
                .flat_map(|v| v.to_be_bytes())
                .collect(),
        );
        for m in [little, big] {
            assert_eq!(ndarray(&m).unwrap().unwrap().to_f64(), vec![1.5, -2.0]);
        }
        let Value::Map(m) = f32_array(&[3.0, 4.0, 5.0, 6.0], &[2, 2]) else {
            unreachable!()
        };
        let a = ndarray(&m).unwrap().unwrap();
        assert_eq!((a.dtype, a.shape.clone()), (Dtype::F32, vec![2, 2]));
        assert_eq!(a.to_f64(), vec![3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn malformed_arrays_say_what_is_wrong() {
        let short = array("<f4", &[3], vec![0; 8]);
        let err = ndarray(&short).unwrap().unwrap_err();
        assert!(err.contains("8 data bytes; expected 12"), "{err}");
        let complex = array("<c8", &[1], vec![0; 8]);
        assert!(ndarray(&complex).unwrap().unwrap_err().contains("\"<c8\""));
        assert!(ndarray(&[]).is_none());
    }
}
