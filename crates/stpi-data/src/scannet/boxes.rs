//! Objects of a scan and their boxes, computed exactly as ScanRefer's
//! `load_scannet_data.py`/`batch_load_scannet_data.py` do: which vertices belong to which
//! object, each object's nyu40 class, and its box in the axis-aligned scene frame.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::files::{LabelMap, SegGroup};
use crate::error::{DataError, Location, Result};
use crate::geometry::{Mat4, Vec3, transform_point};

/// nyu40 classes ScanRefer drops: unannotated, wall, floor, ceiling. Descriptions of these
/// objects have no box.
const EXCLUDED_NYU40: [u32; 4] = [0, 1, 2, 22];

/// An annotated object: ScanRefer's box of it in the axis-aligned scene frame, and its mesh
/// vertices, from which its box in any camera frame is taken (SPEC §5.1).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObjectBox {
    pub label: String,
    pub nyu40: u32,
    pub center: Vec3,
    pub size: Vec3,
    /// The object's vertices as the PLY stores them, in the original ScanNet frame where the
    /// SensReader poses live: a camera-frame box needs no detour through the aligned frame.
    /// Kept at the file's f32 (a few hundred KB per scene).
    #[serde(skip)]
    pub vertices: Vec<[f32; 3]>,
}

/// Instance id (ScanRefer's `object_id` + 1), segments and label of each object, and for each
/// label the first group using it and all its segments, both in first-insertion order as
/// Python dicts keep it (a re-assigned key keeps its place).
type Objects<'a> = Vec<(u32, &'a [u64], &'a str)>;
type Labels<'a> = Vec<(&'a str, usize, Vec<u64>)>;

/// The object computation of ScanRefer's preprocessing, step for step (its numbering in
/// shared/reference/dataset-formats.md §1.4): later segment groups overwrite the semantic and
/// instance labels of segments they share with earlier ones, an object's class is the label of
/// the first vertex of its first segment, boxes are taken over the `alignment`-transformed
/// vertices, and excluded classes are dropped.
pub(super) fn compute_boxes(
    vertices: &[[f32; 3]],
    alignment: &Mat4,
    seg_indices: &[u64],
    groups: &[SegGroup],
    label_map: &LabelMap,
    aggregation_path: &Path,
) -> Result<BTreeMap<u32, ObjectBox>> {
    let mut seg_to_verts: HashMap<u64, Vec<usize>> = HashMap::new();
    for (v, seg) in seg_indices.iter().enumerate() {
        seg_to_verts.entry(*seg).or_default().push(v);
    }
    for (j, g) in groups.iter().enumerate() {
        if let Some(seg) = g.segments.iter().find(|s| !seg_to_verts.contains_key(s)) {
            return Err(DataError::invalid(
                Location::at(aggregation_path).field(format!("segGroups[{j}].segments")),
                "segment ids that occur in the segs.json",
                seg.to_string(),
            ));
        }
    }
    let (objects, labels) = objects_and_labels(groups);
    let verts_of = |seg: u64| {
        seg_to_verts
            .get(&seg)
            .map(Vec::as_slice)
            .unwrap_or_default()
    };
    let mut sem = vec![0u32; vertices.len()];
    for (label, group, segs) in &labels {
        let id = label_map.id(label, aggregation_path, *group)?;
        for &seg in segs {
            for &v in verts_of(seg) {
                sem[v] = id;
            }
        }
    }
    let mut ins = vec![0u32; vertices.len()];
    let mut class_of: HashMap<u32, u32> = HashMap::new();
    for (inst, segs, _) in &objects {
        for &seg in *segs {
            let verts = verts_of(seg);
            for &v in verts {
                ins[v] = *inst;
            }
            if let Some(&first) = verts.first() {
                class_of.entry(*inst).or_insert(sem[first]);
            }
        }
    }
    Ok(boxes(vertices, alignment, &objects, &ins, &class_of))
}

fn objects_and_labels(groups: &[SegGroup]) -> (Objects<'_>, Labels<'_>) {
    let mut objects: Objects = Vec::new();
    let mut labels: Labels = Vec::new();
    for (j, g) in groups.iter().enumerate() {
        let inst = g.object_id + 1;
        match objects.iter_mut().find(|(i, _, _)| *i == inst) {
            Some(entry) => *entry = (inst, &g.segments, &g.label),
            None => objects.push((inst, &g.segments, &g.label)),
        }
        match labels.iter_mut().find(|(l, _, _)| *l == g.label) {
            Some((_, _, segs)) => segs.extend(&g.segments),
            None => labels.push((&g.label, j, g.segments.clone())),
        }
    }
    (objects, labels)
}

/// The box of each kept object from its vertices' instance ids `ins` and classes `class_of`.
fn boxes(
    vertices: &[[f32; 3]],
    alignment: &Mat4,
    objects: &Objects,
    ins: &[u32],
    class_of: &HashMap<u32, u32>,
) -> BTreeMap<u32, ObjectBox> {
    let mut boxes = BTreeMap::new();
    for (inst, _, label) in objects {
        let nyu40 = class_of.get(inst).copied().unwrap_or(0);
        if EXCLUDED_NYU40.contains(&nyu40) {
            continue;
        }
        let mine: Vec<[f32; 3]> = vertices
            .iter()
            .zip(ins)
            .filter(|(_, i)| *i == inst)
            .map(|(v, _)| *v)
            .collect();
        let aligned = mine
            .iter()
            .map(|v| transform_point(alignment, v.map(f64::from)));
        let Some((center, size)) = bounding_box(aligned) else {
            continue; // every vertex went to a later object
        };
        boxes.insert(
            inst - 1,
            ObjectBox {
                label: label.to_string(),
                nyu40,
                center,
                size,
                vertices: mine,
            },
        );
    }
    boxes
}

/// Centre and size of the axis-aligned box of `points`; `None` when there are none.
pub(super) fn bounding_box(points: impl Iterator<Item = Vec3>) -> Option<(Vec3, Vec3)> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo[0] <= hi[0]).then(|| {
        (
            [0, 1, 2].map(|d| (lo[d] + hi[d]) / 2.0),
            [0, 1, 2].map(|d| hi[d] - lo[d]),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::IDENTITY4;

    fn group(object_id: u32, segments: &[u64], label: &str) -> SegGroup {
        SegGroup {
            object_id,
            segments: segments.to_vec(),
            label: label.into(),
        }
    }

    fn labels(rows: &[(&str, u32)]) -> LabelMap {
        LabelMap {
            path: "labels.tsv".into(),
            nyu40: rows.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        }
    }

    #[test]
    fn later_groups_win_shared_segments_and_walls_are_dropped() {
        // Vertices: 0–1 segment 7, 2–3 segment 42, 4 segment 99 (shared), 5 segment 13 (wall).
        let vertices = [
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            [3.0, 0.0, 0.0],
            [4.0, 2.0, 0.5],
            [2.0, 0.5, 0.5],
            [9.0, 9.0, 9.0],
        ];
        let segs = [7, 7, 42, 42, 99, 13];
        let groups = [
            group(0, &[7, 99], "chair"),
            group(1, &[42, 99], "table"),
            group(2, &[13], "wall"),
        ];
        let labels = labels(&[("chair", 5), ("table", 7), ("wall", 1)]);
        let boxes = compute_boxes(
            &vertices,
            &IDENTITY4,
            &segs,
            &groups,
            &labels,
            Path::new("a.json"),
        )
        .unwrap();
        assert_eq!(boxes.len(), 2);
        assert_eq!(boxes[&0].center, [0.5, 0.5, 0.5]);
        assert_eq!(boxes[&0].size, [1.0, 1.0, 1.0]);
        // The shared vertex (2, 0.5, 0.5) belongs to the table.
        assert_eq!(boxes[&1].center, [3.0, 1.0, 0.25]);
        assert_eq!(boxes[&1].size, [2.0, 2.0, 0.5]);
        assert_eq!(boxes[&1].nyu40, 7);
        assert_eq!(boxes[&1].vertices, [vertices[2], vertices[3], vertices[4]]);
    }

    #[test]
    fn boxes_are_taken_after_the_alignment_and_vertices_kept_before_it() {
        // A 90° turn about z: (x, y, z) → (−y, x, z), so the 2 × 1 × 1 box becomes 1 × 2 × 1.
        let mut quarter = IDENTITY4;
        quarter[0][..2].copy_from_slice(&[0.0, -1.0]);
        quarter[1][..2].copy_from_slice(&[1.0, 0.0]);
        let vertices = [[0.0, 0.0, 0.0], [2.0, 1.0, 1.0]];
        let boxes = compute_boxes(
            &vertices,
            &quarter,
            &[3, 3],
            &[group(0, &[3], "chair")],
            &labels(&[("chair", 5)]),
            Path::new("a.json"),
        )
        .unwrap();
        assert_eq!(boxes[&0].center, [-0.5, 1.0, 0.5]);
        assert_eq!(boxes[&0].size, [1.0, 2.0, 1.0]);
        assert_eq!(boxes[&0].vertices, vertices);
    }

    #[test]
    fn a_missing_label_row_names_the_tsv_and_a_bad_segment_the_aggregation() {
        let labels = labels(&[("chair", 5)]);
        let e = compute_boxes(
            &[[0.0; 3]],
            &IDENTITY4,
            &[1],
            &[group(0, &[1], "chair"), group(1, &[1], "sofa")],
            &labels,
            Path::new("a.json"),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "labels.tsv, field `raw_category`: expected a row for \"sofa\" (the label of \
             segGroups[1] in a.json), found no such row"
        );
        let e = compute_boxes(
            &[[0.0; 3]],
            &IDENTITY4,
            &[1],
            &[group(0, &[2], "chair")],
            &labels,
            Path::new("a.json"),
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("a.json, field `segGroups[0].segments`"),
            "{e}"
        );
    }
}
