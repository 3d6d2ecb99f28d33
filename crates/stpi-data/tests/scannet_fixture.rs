//! The ScanNet + ScanRefer fixture (`scripts/data/make_scannet.py`); every expected number is
//! worked out by hand in that script's docstring.

use std::path::PathBuf;

use stpi_data::EpisodeKey;
use stpi_data::sample::SampleConfig;
use stpi_data::scannet::{ScanNetConfig, ScanNetDataset};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets/scannet")
}

fn open() -> ScanNetDataset {
    let config = ScanNetConfig {
        descriptions: "ScanRefer_filtered_val.json".into(),
        ..ScanNetConfig::default()
    };
    ScanNetDataset::open(&root(), config).unwrap()
}

fn close(a: [f64; 3], b: [f64; 3]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5)
}

#[test]
fn boxes_match_scanrefer_preprocessing() {
    let ds = open();
    let scene = &ds.scenes["scene0000_00"];
    assert_eq!(scene.boxes.len(), 2, "the wall is dropped");
    let chair = &scene.boxes[&0];
    assert_eq!((chair.label.as_str(), chair.nyu40), ("chair", 5));
    assert!(close(chair.center, [8.5, 21.5, 0.5]) && close(chair.size, [1.0, 1.0, 1.0]));
    // The shared segment 99 goes to the later group (table), widening it to x >= 2.5.
    let table = &scene.boxes[&1];
    assert!(
        close(table.center, [8.5, 23.75, 0.25]),
        "{:?}",
        table.center
    );
    assert!(close(table.size, [1.0, 2.5, 0.5]), "{:?}", table.size);
}

#[test]
fn non_finite_poses_are_skipped_and_boxes_go_to_camera_frame() {
    let ds = open();
    let scene = &ds.scenes["scene0000_00"];
    assert_eq!(
        scene.frames.iter().map(|f| f.number).collect::<Vec<_>>(),
        [0, 2]
    );
    assert_eq!(scene.skipped_frames, [1]);
    let (c, s) = scene.box_in_camera(0, 0).unwrap();
    assert!(
        close(c, [0.0, 0.0, 3.5]) && close(s, [1.0, 1.0, 1.0]),
        "{c:?} {s:?}"
    );
    let (c, s) = scene.box_in_camera(1, 0).unwrap();
    assert!(
        close(c, [2.25, 0.25, 3.5]) && close(s, [2.5, 0.5, 1.0]),
        "{c:?} {s:?}"
    );
    let (c, _) = scene.box_in_camera(0, 1).unwrap();
    assert!(close(c, [0.0, 0.0, 4.5]), "{c:?}");
}

#[test]
fn samples_cover_visible_described_objects() {
    let ds = open();
    // chair ×2 descriptions and table ×1, each seen from both valid frames; the wall has none.
    assert_eq!(ds.samples.len(), 6);
    assert_eq!(ds.unused_descriptions, [3]);
    let config = SampleConfig {
        window: 2,
        stride: 1,
        prompts: 3,
        horizon: 4,
        action_dim: 32,
    };
    let s = ds.sample(1, &config).unwrap();
    assert_eq!(s.episode, EpisodeKey::Name("scene0000_00".into()));
    assert_eq!(
        s.instruction,
        "this is a red chair. it is to the left of the table."
    );
    assert_eq!(s.window_frames, [0, 1]);
    assert!(
        (s.timestamps[0] + 2.0 / 30.0).abs() < 1e-6,
        "frame numbers 0 and 2 at 30 Hz"
    );
    let p = &s.prompts[0];
    assert_eq!(p.description, s.instruction);
    assert_eq!(p.spatial, [0.0, 0.0, 4.5, 1.0, 1.0, 1.0]);
    assert_eq!(p.spatial_mask, [true; 6]);
    assert!(!p.duration_mask);
    assert!(!s.prompts[1].valid && !s.prompts[2].valid);
    assert_eq!(s.actions.step_mask, [false; 4]);
}
