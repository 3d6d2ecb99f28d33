//! Which values of which features play the roles a sample needs (end-effector pose, gripper),
//! written in the loader config as a feature reference, and the guesses made where the config
//! leaves a role out.
//!
//! Most LeRobot datasets keep the gripper (often the pose too) inside a vector feature and name
//! its elements in `names`, so a reference may pick elements:
//!
//! | reference                    | values                                       |
//! |------------------------------|----------------------------------------------|
//! | `observation.ee_pose`        | the whole feature                            |
//! | `observation.state[6]`       | element 6                                    |
//! | `observation.state[gripper]` | the element `names` calls `gripper`          |
//! | `observation.state[0:6]`     | elements 0..6 (end exclusive, as in Python)  |

use std::path::Path;

use super::info::{Feature, Info};
use crate::error::{DataError, Location, Result};

/// LeRobot's DROID port (`lerobot/droid_1.0.1`): used first when a role is left out and the
/// dataset has them.
pub const DROID_EE_POSE: &str = "observation.state.cartesian_position";
pub const DROID_GRIPPER: &str = "action.gripper_position";
pub const DROID_VIEWS: [&str; 2] = [
    "observation.images.exterior_1_left",
    "observation.images.wrist_left",
];

/// LeRobot's DROID port: the measured joints and gripper, π0.5's DROID state.
pub const DROID_JOINTS: &str = "observation.state.joint_position";
pub const DROID_STATE_GRIPPER: &str = "observation.state.gripper_position";

/// Where a role's values are in a data row: `len` floats from `offset` of the `width`-float
/// column `key`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slot {
    pub key: String,
    pub offset: usize,
    pub len: usize,
    pub width: usize,
}

/// A role that the config leaves out and that no guess fills: what to set, and what the
/// dataset offers to set it to.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    pub role: &'static str,
    pub expected: String,
    pub found: String,
}

impl Gap {
    /// The error `open` gives when a gap must be filled (samples, training, `check --config`).
    pub fn into_error(self, info_path: &Path) -> DataError {
        DataError::invalid(
            Location::at(info_path).field(format!("[data.sources.features] {}", self.role)),
            self.expected,
            self.found,
        )
    }
}

/// The element names of a vector feature, where `names` gives one per value: a list, or a
/// one-key object such as `{"motors": [...]}` or `{"axes": [...]}`.
pub fn element_names(feature: &Feature) -> Option<Vec<String>> {
    let list = match &feature.names {
        serde_json::Value::Array(list) => list,
        serde_json::Value::Object(map) if map.len() == 1 => map.values().next()?.as_array()?,
        _ => return None,
    };
    let names: Vec<String> = list
        .iter()
        .map(|v| v.as_str().map(str::to_string))
        .collect::<Option<_>>()?;
    (names.len() == feature.len()).then_some(names)
}

/// `float32 of shape [7], names [x, y, …]`, for messages.
fn describe(feature: &Feature) -> String {
    match element_names(feature) {
        Some(names) => format!(
            "{} of shape {:?}, names [{}]",
            feature.dtype,
            feature.shape,
            names.join(", ")
        ),
        None => format!(
            "{} of shape {:?} without names",
            feature.dtype, feature.shape
        ),
    }
}

fn is_float(feature: &Feature) -> bool {
    matches!(feature.dtype.as_str(), "float32" | "float64")
}

/// Resolves `reference` for a role of any width (the state's values): as many floats as the
/// reference selects, the whole feature, one element or a range.
pub fn resolve_any(info: &Info, info_path: &Path, role: &str, reference: &str) -> Result<Slot> {
    let select = reference
        .strip_suffix(']')
        .and_then(|r| r.rsplit_once('['))
        .map(|(_, select)| select);
    let len = match select.map(|s| s.split_once(':')) {
        None => info.feature(info_path, reference)?.len(),
        Some(None) => 1,
        Some(Some((a, b))) => match (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
            (Ok(a), Ok(b)) => b.saturating_sub(a),
            // Not a range of integers: `resolve` says so.
            _ => 1,
        },
    };
    resolve(info, info_path, role, reference, len.max(1))
}

/// Resolves `reference` for `role`, which needs `len` floats per frame.
pub fn resolve(
    info: &Info,
    info_path: &Path,
    role: &str,
    reference: &str,
    len: usize,
) -> Result<Slot> {
    let (key, select) = match reference.strip_suffix(']').and_then(|r| r.rsplit_once('[')) {
        Some((key, select)) => (key, Some(select)),
        None => (reference, None),
    };
    let r = Resolving {
        info_path,
        role,
        reference,
        key,
        feature: info.feature(info_path, key)?,
        len,
    };
    if !is_float(r.feature) {
        return Err(r.error(&format!("{len} float value(s)"), describe(r.feature)));
    }
    let offset = match select {
        None => r.whole()?,
        Some(select) => match select.split_once(':') {
            Some((a, b)) => r.range(a, b, select)?,
            None => r.element(select)?,
        },
    };
    Ok(Slot {
        key: key.to_string(),
        offset,
        len,
        width: r.feature.len(),
    })
}

/// A reference being resolved: `key` (the feature) and what `role` needs of it.
struct Resolving<'a> {
    info_path: &'a Path,
    role: &'a str,
    reference: &'a str,
    key: &'a str,
    feature: &'a Feature,
    len: usize,
}

impl Resolving<'_> {
    fn error(&self, expected: &str, found: String) -> DataError {
        DataError::invalid(
            Location::at(self.info_path).field(format!("features.{}", self.key)),
            format!("{expected} for `{}` = {:?}", self.role, self.reference),
            found,
        )
    }

    fn of_feature(&self, select: &str) -> String {
        format!("[{select}] of {}", describe(self.feature))
    }

    /// The whole feature, which must be `len` wide.
    fn whole(&self) -> Result<usize> {
        let (key, len, width) = (self.key, self.len, self.feature.len());
        if width == len {
            return Ok(0);
        }
        let hint = match len {
            1 => format!(
                "pick one element, e.g. \"{key}[{}]\"",
                width.saturating_sub(1)
            ),
            _ => format!("pick elements, e.g. \"{key}[0:{len}]\""),
        };
        Err(self.error(
            &format!("float32/float64 of shape [{len}] ({hint})"),
            describe(self.feature),
        ))
    }

    /// `[a:b]`: exactly `len` elements within the feature.
    fn range(&self, a: &str, b: &str, select: &str) -> Result<usize> {
        let (len, width) = (self.len, self.feature.len());
        let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) else {
            return Err(self.error(
                "an index range `[start:end]` of integers",
                format!("[{select}]"),
            ));
        };
        if b <= a || b - a != len || b > width {
            return Err(self.error(
                &format!("a range of {len} element(s) within 0..{width}"),
                self.of_feature(select),
            ));
        }
        Ok(a)
    }

    /// `[i]` or `[name]`: one element, for a role that needs one value.
    fn element(&self, select: &str) -> Result<usize> {
        let (key, len, width) = (self.key, self.len, self.feature.len());
        let offset = match select.trim().parse::<usize>() {
            Ok(i) => i,
            Err(_) => element_names(self.feature)
                .and_then(|n| n.iter().position(|name| name == select))
                .ok_or_else(|| {
                    self.error(
                        "an element index or one of the feature's names",
                        self.of_feature(select),
                    )
                })?,
        };
        if len != 1 {
            return Err(self.error(
                &format!(
                    "{len} values: a range such as \"{key}[{offset}:{}]\"",
                    offset + len
                ),
                format!("one element, [{select}]"),
            ));
        }
        if offset >= width {
            return Err(self.error(
                &format!("an element index below {width}"),
                self.of_feature(select),
            ));
        }
        Ok(offset)
    }
}

/// Float features in the order guesses try them: `observation.*` first for a measured role,
/// `action.*` first for a commanded one, then the rest, each group in key order.
fn candidates<'a>(info: &'a Info, first: &str) -> Vec<(&'a str, &'a Feature)> {
    let mut floats: Vec<(&str, &Feature)> = info
        .features
        .iter()
        .filter(|(_, f)| is_float(f))
        .map(|(k, f)| (k.as_str(), f))
        .collect();
    floats.sort_by_key(|(k, _)| !k.starts_with(first));
    floats
}

/// Float features with their shapes and names, for a gap's message.
fn offered(info: &Info) -> String {
    let list: Vec<String> = candidates(info, "")
        .iter()
        .map(|(k, f)| format!("{k}: {}", describe(f)))
        .collect();
    match list.is_empty() {
        true => "no float features".into(),
        false => format!("float features: {}", list.join("; ")),
    }
}

/// A name that can stand in a `[name]` reference.
fn plain(name: &str) -> bool {
    !name.is_empty() && !name.contains([']', '[', ':']) && name.parse::<usize>().is_err()
}

/// The pose: DROID's key, a 6-float feature named like a pose, or six consecutive elements
/// named x, y, z, roll, pitch, yaw.
pub fn guess_ee_pose(info: &Info) -> std::result::Result<String, Gap> {
    if info.features.contains_key(DROID_EE_POSE) {
        return Ok(DROID_EE_POSE.into());
    }
    let floats = candidates(info, "observation");
    let named = floats.iter().find(|(k, f)| {
        f.len() == 6
            && ["ee_pose", "cartesian", "eef", "end_effector"]
                .iter()
                .any(|h| k.contains(h))
    });
    if let Some((k, _)) = named {
        return Ok(k.to_string());
    }
    const AXES: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];
    for (k, f) in &floats {
        let Some(names) = element_names(f) else {
            continue;
        };
        let lower: Vec<String> = names.iter().map(|n| n.to_lowercase()).collect();
        if let Some(start) = lower.windows(6).position(|w| w == AXES) {
            return Ok(match (start, f.len()) {
                (0, 6) => k.to_string(),
                _ => format!("{k}[{start}:{}]", start + 6),
            });
        }
    }
    Err(Gap {
        role: "ee_pose",
        expected: "a 6-float end-effector pose (x, y, z, roll, pitch, yaw): set `ee_pose` to a \
                   feature or a slice such as \"observation.state[0:6]\""
            .into(),
        found: format!(
            "no feature named like a pose and no elements named x, y, z, roll, pitch, yaw ({})",
            offered(info)
        ),
    })
}

/// The gripper, a command first (SPEC §3.9's g): DROID's key, a 1-float feature named like a
/// gripper, or the one element of a vector feature whose name says gripper.
pub fn guess_gripper(info: &Info) -> std::result::Result<String, Gap> {
    if info.features.contains_key(DROID_GRIPPER) {
        return Ok(DROID_GRIPPER.into());
    }
    let floats = candidates(info, "action");
    if let Some((k, _)) = floats
        .iter()
        .find(|(k, f)| f.len() == 1 && k.contains("gripper"))
    {
        return Ok(k.to_string());
    }
    let mut ambiguous = Vec::new();
    for (k, f) in &floats {
        let Some(names) = element_names(f) else {
            continue;
        };
        let hits: Vec<(usize, &String)> = names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.to_lowercase().contains("gripper"))
            .collect();
        match hits.as_slice() {
            [(i, name)] => {
                return Ok(match plain(name) {
                    true => format!("{k}[{name}]"),
                    false => format!("{k}[{i}]"),
                });
            }
            [] => {}
            many => ambiguous.extend(many.iter().map(|(i, n)| format!("{k}[{i}] ({n})"))),
        }
    }
    let found = match ambiguous.is_empty() {
        true => format!(
            "no feature or element named like a gripper ({})",
            offered(info)
        ),
        false => format!("several gripper elements: {}", ambiguous.join(", ")),
    };
    Err(Gap {
        role: "gripper",
        expected: "one float per frame for the gripper: set `gripper` to a 1-float feature or \
                   an element such as \"observation.state[7]\" or \"action[gripper]\""
            .into(),
        found,
    })
}

/// The joint positions of a `joints` state: DROID's key, or the consecutive elements of an
/// `observation.*` feature whose names start with `joint`.
pub fn guess_joints(info: &Info) -> std::result::Result<String, Gap> {
    if info.features.contains_key(DROID_JOINTS) {
        return Ok(DROID_JOINTS.into());
    }
    for (k, f) in candidates(info, "observation") {
        let Some(names) = element_names(f) else {
            continue;
        };
        let joint = |n: &String| n.to_lowercase().starts_with("joint");
        let Some(start) = names.iter().position(joint) else {
            continue;
        };
        let end = start + names[start..].iter().take_while(|n| joint(n)).count();
        return Ok(match (start, end == f.len()) {
            (0, true) => k.to_string(),
            _ => format!("{k}[{start}:{end}]"),
        });
    }
    Err(Gap {
        role: "state.values",
        expected: "the joint positions of a `joints` state: set `values` to a feature or a \
                   slice such as \"observation.state[0:7]\""
            .into(),
        found: format!("no elements named joint… ({})", offered(info)),
    })
}

/// The views: DROID's two cameras where the dataset has them, else every colour image or
/// video feature in key order.
pub fn guess_views(info: &Info) -> std::result::Result<Vec<String>, Gap> {
    if DROID_VIEWS.iter().all(|v| info.features.contains_key(*v)) {
        return Ok(DROID_VIEWS.map(String::from).to_vec());
    }
    let views: Vec<String> = info
        .features
        .iter()
        .filter(|(_, f)| f.is_visual() && !f.is_depth_map())
        .map(|(k, _)| k.clone())
        .collect();
    match views.is_empty() {
        false => Ok(views),
        true => Err(Gap {
            role: "views",
            expected: "at least one `image` or `video` feature for the camera views".into(),
            found: format!(
                "none (features: {})",
                info.features.keys().cloned().collect::<Vec<_>>().join(", ")
            ),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(features: serde_json::Value) -> Info {
        serde_json::from_value(serde_json::json!({
            "codebase_version": "v3.0", "fps": 10, "total_episodes": 1, "total_frames": 1,
            "data_path": "d", "features": features,
        }))
        .unwrap()
    }

    fn state_and_action() -> Info {
        info(serde_json::json!({
            "observation.state": {"dtype": "float32", "shape": [8],
                "names": {"motors": ["j0", "j1", "j2", "j3", "j4", "j5", "j6", "gripper"]}},
            "action": {"dtype": "float32", "shape": [7], "names": ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]},
            "observation.images.top": {"dtype": "video", "shape": [64, 64, 3], "names": null},
            "task_index": {"dtype": "int64", "shape": [1], "names": null},
        }))
    }

    fn slot(reference: &str, len: usize) -> Result<Slot> {
        resolve(
            &state_and_action(),
            Path::new("info.json"),
            "role",
            reference,
            len,
        )
    }

    #[test]
    fn elements_by_index_name_and_range() {
        let by_index = slot("observation.state[7]", 1).unwrap();
        assert_eq!(
            (by_index.key.as_str(), by_index.offset, by_index.width),
            ("observation.state", 7, 8)
        );
        assert_eq!(slot("observation.state[gripper]", 1).unwrap(), by_index);
        assert_eq!(slot("action[gripper]", 1).unwrap().offset, 6);
        let range = slot("action[0:6]", 6).unwrap();
        assert_eq!((range.offset, range.len, range.width), (0, 6, 7));
    }

    #[test]
    fn bad_references_name_the_feature_its_shape_and_names() {
        let msg = |r: &str, len: usize| slot(r, len).unwrap_err().to_string();
        let m = msg("observation.state", 1);
        assert!(m.contains("field `features.observation.state`"), "{m}");
        assert!(
            m.contains("pick one element, e.g. \"observation.state[7]\""),
            "{m}"
        );
        assert!(
            m.contains("float32 of shape [8], names [j0, j1, j2, j3, j4, j5, j6, gripper]"),
            "{m}"
        );
        let m = msg("observation.state[grip]", 1);
        assert!(m.contains("one of the feature's names"), "{m}");
        assert!(
            m.contains("found [grip] of float32 of shape [8], names [j0"),
            "{m}"
        );
        assert!(msg("observation.state[8]", 1).contains("an element index below 8"));
        assert!(msg("action[0:5]", 6).contains("a range of 6 element(s) within 0..7"));
        assert!(msg("action[2:9]", 6).contains("within 0..7"));
        assert!(msg("action[a:b]", 6).contains("`[start:end]` of integers"));
        assert!(msg("action[3]", 6).contains("a range such as \"action[3:9]\""));
        assert!(msg("task_index", 1).contains("int64 of shape [1]"));
        assert!(msg("observation.stat[7]", 1).contains("no such feature"));
    }

    #[test]
    fn names_come_as_a_list_or_a_one_key_object() {
        let i = state_and_action();
        let names = |k: &str| element_names(&i.features[k]);
        assert_eq!(names("action").unwrap()[6], "gripper");
        assert_eq!(names("observation.state").unwrap()[7], "gripper");
        // Image names describe axes, not values.
        assert_eq!(names("observation.images.top"), None);
    }

    #[test]
    fn guesses_prefer_a_command_for_the_gripper_and_named_axes_for_the_pose() {
        let i = state_and_action();
        assert_eq!(guess_gripper(&i).unwrap(), "action[gripper]");
        assert_eq!(guess_ee_pose(&i).unwrap(), "action[0:6]");
        assert_eq!(guess_views(&i).unwrap(), ["observation.images.top"]);
        let joints_only = info(serde_json::json!({
            "observation.state": {"dtype": "float32", "shape": [3],
                "names": ["left_gripper", "right_gripper", "elbow"]},
        }));
        let gap = guess_gripper(&joints_only).unwrap_err();
        assert!(
            gap.found.contains(
                "observation.state[0] (left_gripper), observation.state[1] (right_gripper)"
            ),
            "{gap:?}"
        );
        let gap = guess_ee_pose(&joints_only).unwrap_err();
        assert!(
            gap.found
                .contains("observation.state: float32 of shape [3], names [left_gripper"),
            "{gap:?}"
        );
        assert_eq!(guess_views(&joints_only).unwrap_err().role, "views");
        // j0 … j6 do not say joint.
        assert_eq!(guess_joints(&i).unwrap_err().role, "state.values");
        let named = info(serde_json::json!({
            "observation.state": {"dtype": "float32", "shape": [9],
                "names": ["gripper", "Joint_1", "joint_2", "joint_3", "gripper_2", "joint_5", "x", "y", "z"]},
        }));
        // The first run of joint names, however long.
        assert_eq!(guess_joints(&named).unwrap(), "observation.state[1:4]");
    }

    #[test]
    fn any_width_references_take_the_width_they_select() {
        let (i, p) = (state_and_action(), Path::new("info.json"));
        let len = |r: &str| resolve_any(&i, p, "state.values", r).map(|s| (s.offset, s.len));
        assert_eq!(len("observation.state").unwrap(), (0, 8));
        assert_eq!(len("observation.state[2:5]").unwrap(), (2, 3));
        assert_eq!(len("observation.state[gripper]").unwrap(), (7, 1));
        assert!(len("observation.state[5:2]").is_err());
        assert!(len("observation.stat").is_err());
    }
}
