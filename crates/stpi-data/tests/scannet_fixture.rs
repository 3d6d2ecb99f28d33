//! The ScanNet + ScanRefer fixture (`scripts/data/make_scannet.py`); every expected number is
//! worked out by hand in that script's docstring.

use std::path::PathBuf;

use stpi_data::depth::{DepthEncoding, frames_depth};
use stpi_data::episode::DepthSource;
use stpi_data::sample::{Sample, SampleConfig, assemble_scene};
use stpi_data::scannet::{ScanNetConfig, ScanNetDataset};
use stpi_data::source::{SampleSource, ScanNetSource};
use stpi_data::{EpisodeKey, Location};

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

fn sample(source: &ScanNetSource, i: usize, config: &SampleConfig) -> Sample {
    source.sample(i, config).unwrap().0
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
    // The unit cube turned by the 3-4-5 alignment: 0.8 + 0.6 = 1.4 wide in x and y.
    assert!(
        close(chair.center, [10.3, 22.1, 0.5]) && close(chair.size, [1.4, 1.4, 1.0]),
        "{chair:?}"
    );
    // The shared segment 99 goes to the later group (table): its vertex sets the low x'.
    let table = &scene.boxes[&1];
    assert!(
        close(table.center, [12.25, 23.6, 0.25]),
        "{:?}",
        table.center
    );
    assert!(close(table.size, [2.3, 2.0, 0.5]), "{:?}", table.size);
    assert_eq!(
        table.vertices.len(),
        9,
        "8 corners and the segment-99 vertex"
    );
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
    // The box of the vertices, not of ScanRefer's turned box (1.96 × 1 × 1.96 for the chair,
    // centred at (2.46, 0.25, 3.53) and 3.04 wide for the table).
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
    let ds = ScanNetSource::open(open());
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
    let s = sample(&ds, 1, &config);
    assert_eq!(s.episode, EpisodeKey::Name("scene0000_00".into()));
    assert_eq!(
        s.instruction,
        "this is a red chair. it is to the left of the table."
    );
    // Frame 1 has a non-finite pose: the sample at position 1 is export frame 2 (`color/2.jpg`),
    // while the window indexes the episode's finite-pose frames.
    assert_eq!(s.frame, 2);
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

#[test]
fn the_table_target_is_its_vertex_box_and_errors_name_frame_numbers() {
    let source = ScanNetSource::open(open());
    let ds = &source.dataset;
    let config = SampleConfig {
        window: 1,
        stride: 1,
        prompts: 1,
        horizon: 1,
        action_dim: 32,
    };
    // Samples 4 and 5: the table description from positions 0 and 1 (frames 0 and 2).
    let s = sample(&source, 4, &config);
    assert_eq!(s.prompts[0].description, ds.descriptions[2].description);
    let want = [2.25, 0.25, 3.5, 2.5, 0.5, 1.0];
    for (got, want) in s.prompts[0].spatial.iter().zip(want) {
        assert!((got - want).abs() < 1e-5, "{:?}", s.prompts[0].spatial);
    }
    let scene = &ds.scenes["scene0000_00"];
    let wall = &ds.descriptions[3];
    let e = assemble_scene(scene, wall, 1, ds.config.fps, &config)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("episode \"scene0000_00\", frame 2, field `object_id`"),
        "{e}"
    );
    let e = assemble_scene(scene, wall, 2, ds.config.fps, &config)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("expected a frame position below 2, found 2"),
        "{e}"
    );
}

#[test]
fn depth_frames_are_read_in_metres() {
    let ds = open();
    let scene = &ds.scenes["scene0000_00"];
    let episode = scene.episode(ds.config.fps, "");
    assert!(episode.validate().is_empty());
    let depth = episode.views[0]
        .depth
        .as_ref()
        .expect("ScanNet views carry depth");
    // The script writes 3500 mm for frame 0 and 4500 mm for frame 2 (position 1: frame 1 has a
    // non-finite pose and is dropped) at 32×24: the camera-to-chair distances of its docstring.
    let maps = frames_depth(depth, &Location::at(&scene.scan_dir), &[1, 0]).unwrap();
    assert_eq!(maps.len(), 2);
    for (map, metres) in maps.iter().zip([4.5f32, 3.5]) {
        assert_eq!((map.width, map.height), (32, 24));
        assert!(
            map.metres.iter().all(|&d| (d - metres).abs() < 1e-6),
            "{metres} m"
        );
    }
    let err = frames_depth(depth, &Location::at(&scene.scan_dir), &[2])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("frame 2: expected a depth frame below 2"),
        "{err}"
    );
}

#[test]
fn a_colour_image_as_depth_is_named() {
    let ds = open();
    let scene = &ds.scenes["scene0000_00"];
    let episode = scene.episode(ds.config.fps, "");
    // The colour frames given as depth: 8-bit JPEGs, so the error names the file.
    let wrong = DepthSource {
        frames: episode.views[0].frames.clone(),
        encoding: DepthEncoding::Units { per_metre: 1000.0 },
    };
    let err = frames_depth(&wrong, &Location::at(&scene.scan_dir), &[0])
        .unwrap_err()
        .to_string();
    assert!(err.contains("color/0.jpg"), "{err}");
    assert!(err.contains("16-bit single-channel depth"), "{err}");
}
