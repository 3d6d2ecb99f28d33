//! Which keys of a client's observation dict are what the model observes (`--observation`):
//! the camera views in the model's view order, the proprioceptive state (its keys
//! concatenated), the instruction and, optionally, the frame's timestamp. Presets name the keys
//! of openpi's LIBERO and DROID examples; a TOML file names any others.

use std::path::Path;

use rmpv::Value;
use serde::Deserialize;
use stpi_data::error::Location;
use stpi_data::image_io::{RgbImage, decode_rgb};

use crate::error::{RequestError, ServeError};
use crate::numpy::{Dtype, NdArray, get, kind, ndarray};

/// A mapping as `--observation <file.toml>` spells it; unknown keys are errors.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// The image keys, in the model's view order; fewer than the model's V leave the rest
    /// black and masked, as training does for a source with fewer cameras; more are left out
    /// (and not required).
    pub views: Vec<String>,
    /// The state keys, concatenated in this order (none: the client sends no state).
    #[serde(default)]
    pub state: Vec<String>,
    /// The instruction's key.
    #[serde(default = "default_instruction")]
    pub instruction: String,
    /// The key of the frame's time in seconds (unset: the server's clock at arrival).
    #[serde(default)]
    pub timestamp: Option<String>,
    /// The preset's or the file's name, for the metadata frame and messages.
    #[serde(skip)]
    pub name: String,
}

fn default_instruction() -> String {
    "prompt".into()
}

impl Mapping {
    /// openpi's LIBERO example (`examples/libero/main.py`): agent-view and wrist images,
    /// the 8-dim end-effector state (position, axis-angle, gripper joints).
    pub fn libero() -> Self {
        Mapping {
            views: vec!["observation/image".into(), "observation/wrist_image".into()],
            state: vec!["observation/state".into()],
            instruction: default_instruction(),
            timestamp: None,
            name: "libero".into(),
        }
    }

    /// openpi's DROID example (`examples/droid/main.py`): the left exterior and wrist images,
    /// the 7 joint positions and the gripper position.
    pub fn droid() -> Self {
        Mapping {
            views: vec![
                "observation/exterior_image_1_left".into(),
                "observation/wrist_image_left".into(),
            ],
            state: vec![
                "observation/joint_position".into(),
                "observation/gripper_position".into(),
            ],
            instruction: default_instruction(),
            timestamp: None,
            name: "droid".into(),
        }
    }

    /// `libero`, `droid`, or a TOML mapping file.
    pub fn resolve(spec: &str) -> Result<Self, ServeError> {
        match spec {
            "libero" => Ok(Self::libero()),
            "droid" => Ok(Self::droid()),
            path => Self::read(Path::new(path)),
        }
    }

    fn read(path: &Path) -> Result<Self, ServeError> {
        let text = std::fs::read_to_string(path).map_err(|e| ServeError::Mapping {
            path: path.to_path_buf(),
            message: format!("{e}; expected libero, droid or a TOML mapping file"),
        })?;
        let mut mapping: Mapping = toml::from_str(&text).map_err(|e| ServeError::Mapping {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        mapping.name = path.display().to_string();
        if mapping.views.is_empty() {
            return Err(ServeError::Mapping {
                path: path.to_path_buf(),
                message: "`views` is empty; expected at least one image key".into(),
            });
        }
        Ok(mapping)
    }

    /// The mapping cut to the model's first `model_views` views (a LIBERO or DROID client
    /// sends two cameras; a one-view model observes the first), and the keys left out.
    pub fn fit_views(mut self, model_views: usize) -> (Self, Vec<String>) {
        let dropped = self.views.split_off(model_views.min(self.views.len()));
        (self, dropped)
    }
}

/// One request's observation, decoded and checked.
#[derive(Clone, Debug)]
pub struct Observed {
    pub instruction: String,
    /// In the mapping's view order.
    pub views: Vec<RgbImage>,
    /// The state keys concatenated (`None`: the mapping names none).
    pub state: Option<Vec<f32>>,
    /// Seconds, from the mapping's timestamp key.
    pub time_s: Option<f64>,
}

impl Mapping {
    /// The observation `map` holds, or the first key that cannot be used.
    pub fn decode(&self, map: &[(Value, Value)]) -> Result<Observed, RequestError> {
        let instruction = match required(map, &self.instruction)? {
            Value::String(s) if s.as_str().is_some() => s.as_str().unwrap_or_default().to_string(),
            other => return Err(RequestError::key(&self.instruction, "a str", kind(other))),
        };
        let views = self
            .views
            .iter()
            .map(|key| image(key, required(map, key)?))
            .collect::<Result<_, _>>()?;
        let state = if self.state.is_empty() {
            None
        } else {
            let mut values = Vec::new();
            for key in &self.state {
                values.extend(numbers(key, required(map, key)?)?);
            }
            Some(values)
        };
        let time_s = match &self.timestamp {
            None => None,
            Some(key) => Some(match numbers(key, required(map, key)?)?.as_slice() {
                [t] => f64::from(*t),
                other => {
                    return Err(RequestError::key(
                        key,
                        "one number (seconds)",
                        format!("{} numbers", other.len()),
                    ));
                }
            }),
        };
        Ok(Observed {
            instruction,
            views,
            state,
            time_s,
        })
    }
}

fn required<'a>(map: &'a [(Value, Value)], key: &str) -> Result<&'a Value, RequestError> {
    get(map, key).ok_or_else(|| RequestError::Missing { key: key.into() })
}

const IMAGE: &str = "a uint8 image [H, W, 3] or [3, H, W], a float image in [0, 1], or JPEG/PNG \
                     bytes";

/// A camera image: a NumPy array (HWC or CHW; float in [0, 1] as openpi's image parser takes
/// it) or encoded JPEG/PNG bytes.
fn image(key: &str, value: &Value) -> Result<RgbImage, RequestError> {
    let array = match value {
        Value::Binary(bytes) => {
            return decode_rgb(&Location::at(key), bytes)
                .map_err(|e| RequestError::key(key, "a JPEG or PNG image", e.to_string()));
        }
        Value::Map(m) => match ndarray(m) {
            Some(Ok(array)) => array,
            Some(Err(message)) => return Err(RequestError::key(key, IMAGE, message)),
            None => return Err(RequestError::key(key, IMAGE, "a dict".into())),
        },
        other => return Err(RequestError::key(key, IMAGE, kind(other))),
    };
    let (h, w, channels_last) = match array.shape[..] {
        [h, w, 3] if h > 0 && w > 0 => (h, w, true),
        [3, h, w] if h > 0 && w > 0 => (h, w, false),
        _ => return Err(RequestError::key(key, IMAGE, array.describe())),
    };
    let values = pixel_values(key, &array)?;
    let plane = h * w;
    let data = (0..plane * 3)
        .map(|i| {
            let (p, c) = (i / 3, i % 3);
            values[if channels_last { i } else { c * plane + p }]
        })
        .collect();
    Ok(RgbImage {
        width: w as u32,
        height: h as u32,
        data,
    })
}

/// 8-bit pixel values: uint8 as is, floats in [0, 1] scaled by 255 (NaN refused).
fn pixel_values(key: &str, array: &NdArray) -> Result<Vec<u8>, RequestError> {
    match array.dtype {
        Dtype::U8 => Ok(array.data.clone()),
        d if d.is_float() => array
            .to_f64()
            .iter()
            .map(|&v| {
                if (0.0..=1.0).contains(&v) {
                    Ok((v * 255.0).round() as u8)
                } else {
                    Err(RequestError::key(
                        key,
                        "float pixel values in [0, 1]",
                        format!("{v}"),
                    ))
                }
            })
            .collect(),
        _ => Err(RequestError::key(key, IMAGE, array.describe())),
    }
}

/// Finite numbers: a numeric array of any shape, a list of numbers, or one number.
fn numbers(key: &str, value: &Value) -> Result<Vec<f32>, RequestError> {
    const EXPECTED: &str = "a numeric array, a list of numbers or a number";
    let values: Vec<f64> = match value {
        Value::Map(m) => match ndarray(m) {
            Some(Ok(a)) if a.dtype != Dtype::Bool => a.to_f64(),
            Some(Ok(a)) => return Err(RequestError::key(key, EXPECTED, a.describe())),
            Some(Err(message)) => return Err(RequestError::key(key, EXPECTED, message)),
            None => match (get(m, "__npgeneric__"), get(m, "data")) {
                (Some(_), Some(v)) => {
                    vec![scalar(v).ok_or_else(|| RequestError::key(key, EXPECTED, kind(v)))?]
                }
                _ => return Err(RequestError::key(key, EXPECTED, "a dict".into())),
            },
        },
        Value::Array(items) => items
            .iter()
            .map(|v| scalar(v).ok_or_else(|| RequestError::key(key, EXPECTED, kind(v))))
            .collect::<Result<_, _>>()?,
        other => vec![scalar(other).ok_or_else(|| RequestError::key(key, EXPECTED, kind(other)))?],
    };
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(RequestError::key(
            key,
            "finite numbers",
            format!("{} at element {i}", values[i]),
        ));
    }
    Ok(values.iter().map(|&v| v as f32).collect())
}

fn scalar(value: &Value) -> Option<f64> {
    match value {
        Value::Integer(i) => i.as_f64(),
        Value::F32(v) => Some(f64::from(*v)),
        Value::F64(v) => Some(*v),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numpy::{f32_array, map, u8_array};

    fn decode(image: Value, state: Value) -> Result<Observed, RequestError> {
        let Value::Map(m) = map(vec![
            ("observation/image", image),
            ("observation/state", state),
            ("prompt", Value::from("go")),
        ]) else {
            unreachable!()
        };
        Mapping::libero().fit_views(1).0.decode(&m)
    }

    #[test]
    fn channels_first_last_and_float_images_decode_alike() {
        // 1×2 pixels: (10, 20, 30), (40, 50, 60).
        let hwc = u8_array(vec![10, 20, 30, 40, 50, 60], &[1, 2, 3]);
        let chw = u8_array(vec![10, 40, 20, 50, 30, 60], &[3, 1, 2]);
        let floats: Vec<f32> = [10, 20, 30, 40, 50, 60].map(|v| v as f32 / 255.0).to_vec();
        let float = f32_array(&floats, &[1, 2, 3]);
        let state = f32_array(&[1.0, 2.0], &[2]);
        let images: Vec<RgbImage> = [hwc, chw, float]
            .into_iter()
            .map(|i| decode(i, state.clone()).unwrap().views.remove(0))
            .collect();
        assert_eq!((images[0].width, images[0].height), (2, 1));
        assert_eq!(images[0].data, vec![10, 20, 30, 40, 50, 60]);
        assert!(images.iter().all(|i| *i == images[0]));
        let observed = decode(u8_array(vec![0; 3], &[1, 1, 3]), state).unwrap();
        assert_eq!(observed.state, Some(vec![1.0, 2.0]));
        let bright = f32_array(&[2.0, 0.0, 0.0], &[1, 1, 3]);
        let err = decode(bright, Value::from(1.0)).unwrap_err().to_string();
        assert!(
            err.contains("float pixel values in [0, 1], found 2"),
            "{err}"
        );
    }

    #[test]
    fn mapping_files_refuse_unknown_keys_and_empty_views() {
        let dir = std::env::temp_dir().join(format!("stpi-serve-mapping-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("m.toml");
        std::fs::write(
            &file,
            "views = [\"a\"]\nstate = [\"s\"]\ntimestamp = \"t\"\n",
        )
        .unwrap();
        let m = Mapping::resolve(file.to_str().unwrap()).unwrap();
        assert_eq!(
            (m.views, m.instruction, m.timestamp),
            (vec!["a".into()], "prompt".into(), Some("t".into()))
        );
        std::fs::write(&file, "views = [\"a\"]\nview = \"b\"\n").unwrap();
        let err = Mapping::resolve(file.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(err.contains("m.toml") && err.contains("view"), "{err}");
        std::fs::write(&file, "views = []\n").unwrap();
        let err = Mapping::resolve(file.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(err.contains("`views` is empty"), "{err}");
        assert_eq!(Mapping::resolve("droid").unwrap().state.len(), 2);
    }
}
