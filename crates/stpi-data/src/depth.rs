//! Depth maps in metres from the two ways datasets store them: integer units in 16-bit PNGs
//! (ScanNet's SensReader export, LeRobot `image` features) and LeRobot's quantised depth video
//! (12-bit codes, HEVC `gray12le`, `lerobot.datasets.depth_utils.quantize_depth`).

use std::path::Path;

use crate::episode::{DepthSource, FrameSource};
use crate::error::{DataError, Location, Result, read_file};
use crate::image_io::decode_gray16;
use crate::video::{Gray16Image, VideoFile};

/// Depth in metres, row-major; 0 where the sensor had no reading.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

/// How stored depth values map to metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthEncoding {
    /// Integers counting `1 / per_metre` m (ScanNet and RealSense write millimetres: 1000).
    Units { per_metre: f32 },
    /// LeRobot's depth-video codes.
    Quantised(DepthQuantisation),
}

/// LeRobot's 12-bit depth quantiser, as its feature `info` records it (`video.depth_min`,
/// `video.depth_max`, `video.shift`, `video.use_log`; metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthQuantisation {
    pub min: f64,
    pub max: f64,
    pub shift: f64,
    pub log: bool,
}

impl DepthQuantisation {
    /// The largest code: 12 bits.
    pub const QMAX: u16 = 4095;

    /// LeRobot's defaults (`lerobot/configs/video.py`), used for keys the info lacks as
    /// LeRobot itself does.
    pub const LEROBOT_DEFAULT: DepthQuantisation = DepthQuantisation {
        min: 0.01,
        max: 10.0,
        shift: 3.5,
        log: true,
    };

    /// Reads the quantiser from a feature's `info` object; `at`'s field names that object.
    pub fn from_info(info: Option<&serde_json::Value>, at: &Location) -> Result<Self> {
        let d = Self::LEROBOT_DEFAULT;
        let key_at = |key: &str| {
            let field = match &at.field {
                Some(object) => format!("{object}.{key}"),
                None => key.to_string(),
            };
            at.clone().field(field)
        };
        let number = |key: &str, default: f64| -> Result<f64> {
            match info.and_then(|i| i.get(key)) {
                None | Some(serde_json::Value::Null) => Ok(default),
                Some(v) => v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                    DataError::invalid(key_at(key), "a finite number", v.to_string())
                }),
            }
        };
        let log = match info.and_then(|i| i.get("video.use_log")) {
            None | Some(serde_json::Value::Null) => d.log,
            Some(v) => v.as_bool().ok_or_else(|| {
                DataError::invalid(key_at("video.use_log"), "true or false", v.to_string())
            })?,
        };
        let q = DepthQuantisation {
            min: number("video.depth_min", d.min)?,
            max: number("video.depth_max", d.max)?,
            shift: number("video.shift", d.shift)?,
            log,
        };
        if q.min >= q.max {
            return Err(DataError::invalid(
                key_at("video.depth_max"),
                format!("a depth above video.depth_min = {}", q.min),
                q.max.to_string(),
            ));
        }
        if q.log && q.min + q.shift <= 0.0 {
            return Err(DataError::invalid(
                key_at("video.shift"),
                format!(
                    "video.depth_min + video.shift > 0 for log quantisation (depth_min = {})",
                    q.min
                ),
                q.shift.to_string(),
            ));
        }
        Ok(q)
    }

    /// The depth of `code`, as `lerobot.datasets.depth_utils.dequantize_depth` computes it
    /// (in f64 here, where LeRobot uses f32), except for code 0: the quantiser clips a sensor's
    /// "no reading" 0 to code 0, so 0 stays 0 (no reading) rather than becoming `min`.
    pub fn metres(&self, code: u16) -> f32 {
        if code == 0 {
            return 0.0;
        }
        let qmax = f64::from(Self::QMAX);
        let c = f64::from(code.min(Self::QMAX));
        let d = if self.log {
            let (lo, hi) = ((self.min + self.shift).ln(), (self.max + self.shift).ln());
            (c * (hi - lo) / qmax + lo).exp() - self.shift
        } else {
            self.min + c * (self.max - self.min) / qmax
        };
        d.clamp(self.min, self.max) as f32
    }

    /// `metres` for every code, so a frame converts by lookup.
    fn table(&self) -> Vec<f32> {
        (0..=Self::QMAX).map(|c| self.metres(c)).collect()
    }
}

/// Decodes a 16-bit PNG of integer depth units into metres.
pub fn decode_depth_png(at: &Location, bytes: &[u8], per_metre: f32) -> Result<DepthMap> {
    let g = decode_gray16(at, bytes)?;
    Ok(DepthMap {
        width: g.width,
        height: g.height,
        metres: g.data.iter().map(|&x| f32::from(x) / per_metre).collect(),
    })
}

fn dequantise(at: &Location, frame: Gray16Image, table: &[f32]) -> Result<DepthMap> {
    let metres = frame
        .data
        .iter()
        .map(|&c| table.get(usize::from(c)).copied())
        .collect::<Option<Vec<f32>>>()
        .ok_or_else(|| {
            DataError::invalid(
                at.clone(),
                format!("12-bit depth codes (at most {})", DepthQuantisation::QMAX),
                format!("{}", frame.data.iter().max().copied().unwrap_or_default()),
            )
        })?;
    Ok(DepthMap {
        width: frame.width,
        height: frame.height,
        metres,
    })
}

/// Decodes depth frames `indices` of a view into metres, in the order asked.
pub fn frames_depth(
    source: &DepthSource,
    at: &Location,
    indices: &[usize],
) -> Result<Vec<DepthMap>> {
    let frames = &source.frames;
    let missing = |i: usize| {
        DataError::invalid(
            at.clone().frame(i),
            format!("a depth frame below {}", frames.len()),
            i.to_string(),
        )
    };
    match (frames, source.encoding) {
        (FrameSource::Encoded(bytes), DepthEncoding::Units { per_metre }) => indices
            .iter()
            .map(|&i| {
                let at = at.clone().frame(i);
                decode_depth_png(&at, bytes.get(i).ok_or_else(|| missing(i))?, per_metre)
            })
            .collect(),
        (FrameSource::Files(files), DepthEncoding::Units { per_metre }) => indices
            .iter()
            .map(|&i| {
                let path: &Path = files.get(i).ok_or_else(|| missing(i))?;
                decode_depth_png(&Location::at(path), &read_file(path)?, per_metre)
            })
            .collect(),
        (FrameSource::Video { path, times }, DepthEncoding::Quantised(q)) => {
            let wanted = indices
                .iter()
                .map(|&i| times.get(i).copied().ok_or_else(|| missing(i)))
                .collect::<Result<Vec<f64>>>()?;
            let table = q.table();
            VideoFile::open(path)?
                .decode_gray16_at(&wanted)?
                .into_iter()
                .zip(indices)
                .map(|(frame, &i)| dequantise(&Location::at(path).frame(i), frame, &table))
                .collect()
        }
        (FrameSource::Video { path, .. }, DepthEncoding::Units { .. }) => {
            Err(DataError::Unsupported {
                at: Box::new(Location::at(path)),
                what: "depth video without LeRobot's quantiser".into(),
                hint: " (mark the feature `is_depth_map` with its video.depth_* info)".into(),
            })
        }
        (_, DepthEncoding::Quantised(_)) => Err(DataError::Unsupported {
            at: Box::new(at.clone()),
            what: "quantised depth in still images".into(),
            hint: " (LeRobot quantises depth video only; images hold integer units)".into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image_io::encode_png;

    #[test]
    fn depth_png_is_read_in_metres() {
        let bytes = encode_png(
            2,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &[0, 0, 255, 255],
        );
        let d = decode_depth_png(&Location::at("d.png"), &bytes, 1000.0).unwrap();
        assert_eq!(d.metres, [0.0, 65.535]);
    }

    #[test]
    fn dequantisation_matches_lerobot() {
        // Reference values: dequantize_depth's formula with LeRobot's defaults, in Python
        // float64 (`math.exp(q * (lmax - lmin) / 4095 + lmin) - 3.5`).
        let log = DepthQuantisation::LEROBOT_DEFAULT;
        for (code, want) in [
            (1, 0.011_154_824_488_042_17),
            (1000, 1.377_202_275_521_407),
            (2048, 3.384_808_648_799_802),
            (4095, 10.0),
        ] {
            let got = f64::from(log.metres(code));
            assert!((got - want).abs() <= 1e-6 * want, "{code}: {got} vs {want}");
        }
        let linear = DepthQuantisation { log: false, ..log };
        for (code, want) in [(1, 0.012_439_560_439_560_44), (3000, 7.328_681_318_681_318)] {
            let got = f64::from(linear.metres(code));
            assert!((got - want).abs() <= 1e-6 * want, "{code}: {got} vs {want}");
        }
        // No reading stays no reading.
        assert_eq!(log.metres(0), 0.0);
        assert_eq!(linear.metres(0), 0.0);
    }

    #[test]
    fn quantiser_info_is_read_and_checked() {
        let at = Location::at("meta/info.json").field("features.depth.info");
        let info = serde_json::json!({"video.depth_min": 0.1, "video.depth_max": 4.0,
                                      "video.use_log": false});
        let q = DepthQuantisation::from_info(Some(&info), &at).unwrap();
        assert_eq!((q.min, q.max, q.shift, q.log), (0.1, 4.0, 3.5, false));
        assert_eq!(
            DepthQuantisation::from_info(None, &at).unwrap(),
            DepthQuantisation::LEROBOT_DEFAULT
        );
        let bad = serde_json::json!({"video.depth_min": 5.0, "video.depth_max": 4.0});
        let e = DepthQuantisation::from_info(Some(&bad), &at).unwrap_err();
        assert!(
            e.to_string()
                .contains("field `features.depth.info.video.depth_max`: expected a depth above"),
            "{e}"
        );
        let bad = serde_json::json!({"video.use_log": "yes"});
        let e = DepthQuantisation::from_info(Some(&bad), &at).unwrap_err();
        assert!(
            e.to_string()
                .contains("info.video.use_log`: expected true or false"),
            "{e}"
        );
        let bad = serde_json::json!({"video.depth_min": 0.0, "video.shift": 0.0});
        let e = DepthQuantisation::from_info(Some(&bad), &at).unwrap_err();
        assert!(e.to_string().contains("info.video.shift`"), "{e}");
    }
}
