//! The DROID RLDS fixture (`scripts/data/make_droid_rlds.py`) read end to end.

use std::path::PathBuf;

use indicatif::ProgressBar;
use stpi_data::check::{Mapping, check};
use stpi_data::config::SourceConfig;
use stpi_data::episode::FrameSource;
use stpi_data::image_io::frames_rgb;
use stpi_data::rlds::{RldsConfig, RldsDataset};
use stpi_data::sample::{SampleConfig, assemble};
use stpi_data::sidecar::SubtaskSidecar;
use stpi_data::subtasks::SubtaskMode;
use stpi_data::{EpisodeKey, Location};

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn droid() -> PathBuf {
    datasets().join("droid_rlds/droid/1.0.1")
}

#[test]
fn reads_both_episodes_with_their_metadata() {
    let ds = RldsDataset::open(&droid(), RldsConfig::default()).unwrap();
    let refs: Vec<_> = ds.records().collect();
    assert_eq!(refs.len(), 2);
    let ep = ds.read_episode(refs[0]).unwrap();
    assert_eq!(ep.len(), 8);
    assert_eq!(ep.instruction, "put the marker in the cup");
    assert!(matches!(&ep.key, EpisodeKey::Name(p) if p.contains("/success/")));
    assert_eq!(ep.views.len(), 3);
    let img = frames_rgb(&ep.views[2].frames, &Location::at(&ep.source), &[7])
        .unwrap()
        .remove(0);
    assert_eq!((img.width, img.height), (64, 36));
    assert!(matches!(&ep.views[0].frames, FrameSource::Encoded(f) if f.len() == 8));

    let failure = ds.read_episode(refs[1]).unwrap();
    assert_eq!(failure.len(), 5);
    assert_eq!(
        failure.instruction, "",
        "unannotated DROID episodes have no instruction"
    );
}

#[test]
fn sidecar_keyed_by_file_path_drives_the_sample() {
    let ds = RldsDataset::open(&droid(), RldsConfig::default()).unwrap();
    let sidecar = SubtaskSidecar::read(&droid().join("meta/subtasks.jsonl")).unwrap();
    let ep = ds.read_episode(ds.records().next().unwrap()).unwrap();
    assert!(sidecar.check_episode(&ep.key, ep.len()).is_empty());
    let subtasks = sidecar.get(&ep.key).unwrap();
    let config = SampleConfig {
        window: 4,
        stride: 1,
        prompts: 3,
        horizon: 4,
        action_dim: 32,
    };
    let s = assemble(&ep, subtasks, 2, &config).unwrap();
    assert_eq!(s.window_frames, [0, 0, 1, 2]);
    assert_eq!(s.prompts[0].description, "reach the marker");
    // (4 − 0) frames / 15 fps − 2/15 s elapsed.
    assert!((s.prompts[0].duration_s - 2.0 / 15.0).abs() < 1e-6);
    assert_eq!(s.prompts[1].description, "drop the marker into the cup");
    assert!((s.prompts[1].duration_s - 0.3).abs() < 1e-6);
    assert!(!s.prompts[2].valid);
    // Steps 2 and 3 are in "reach the marker" (frames 0..4); the chunk stops at its end.
    assert_eq!(s.actions.step_mask, [true, true, false, false]);
    // Step 2 → 3 of episode 0 (s = 1) in scripts/data/motion.py, yaw rate 0.05: Δx = 0.01 +
    // 0.001·5, Δy = 0.02 (sin 1.5 − sin 1), Δz = 0.004 − 0.0005·5; roll π and pitch 0 stay, so
    // R_{i+1} R_iᵀ = Rz(0.05 + 0.01·5); g = sin²(3π/8). The gripper is fully closed at frame 4
    // (sin²(π/2)), which step 1 reaches.
    let row = |h: usize| &s.actions.values[h * 32..h * 32 + 8];
    let want = [
        0.015,
        0.02 * (1.5f32.sin() - 1f32.sin()),
        0.0015,
        0.0,
        0.0,
        0.1,
        (3.0 * std::f32::consts::PI / 8.0).sin().powi(2),
        1.0 / 15.0,
    ];
    for (got, want) in row(0).iter().zip(want) {
        assert!((got - want).abs() < 1e-5, "{:?}", row(0));
    }
    assert_eq!(row(1)[6], 1.0);
}

#[test]
fn bad_crc_shard_is_reported_with_file_and_record() {
    let path = datasets().join("bad/droid_rlds_bad_crc");
    let ds = RldsDataset::open(&path, RldsConfig::default()).unwrap();
    let e = ds
        .read_episode(ds.records().next().unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("droid-train.tfrecord-00000-of-00001, field `record 0 at byte 0`"),
        "{e}"
    );
    assert!(e.contains("CRC mismatch in record data"), "{e}");
}

fn shard() -> PathBuf {
    droid().join("droid-train.tfrecord-00000-of-00001")
}

#[test]
fn a_single_shard_finds_the_sidecar_of_its_folder_in_sample_as_in_check() {
    let source = |path: PathBuf| SourceConfig::Rlds {
        path,
        weight: 1.0,
        sidecar: None,
        subtasks: SubtaskMode::Sidecar,
        features: RldsConfig::default(),
        state: None,
    };
    let folder = source(droid()).open().unwrap();
    let single = source(shard()).open().unwrap();
    assert_eq!(single.root(), droid());
    assert_eq!(single.len(), folder.len());
    assert_eq!(single.len(), 13, "8 + 5 frames, all covered by sub-tasks");
    let report = check(&source(shard()), Mapping::Config, &ProgressBar::hidden());
    assert!(report.problems.is_empty(), "{:#?}", report.problems);
    assert_eq!(report.samples, single.len());
}

/// A copy of the fixture's folder in which `edit` changes a metadata file.
fn edited_copy(name: &str, file: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-rlds-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("meta")).unwrap();
    for f in [
        "droid-train.tfrecord-00000-of-00001",
        "features.json",
        "dataset_info.json",
        "meta/subtasks.jsonl",
    ] {
        std::fs::copy(droid().join(f), dir.join(f)).unwrap();
    }
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(file)).unwrap()).unwrap();
    edit(&mut json);
    std::fs::write(dir.join(file), json.to_string()).unwrap();
    dir
}

fn problems(path: PathBuf) -> Vec<String> {
    let source = SourceConfig::Rlds {
        path,
        weight: 1.0,
        sidecar: None,
        subtasks: SubtaskMode::Sidecar,
        features: RldsConfig::default(),
        state: None,
    };
    let report = check(&source, Mapping::Config, &ProgressBar::hidden());
    report.problems.iter().map(ToString::to_string).collect()
}

#[test]
fn check_holds_jpeg_sizes_to_features_json() {
    let dir = edited_copy("features", "features.json", |f| {
        let observation = &mut f["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]
            ["features"]["observation"]["featuresDict"]["features"];
        observation["wrist_image_left"]["image"]["shape"]["dimensions"] =
            serde_json::json!(["180", "320", "3"]);
    });
    let p = problems(dir.clone());
    assert_eq!(p.len(), 2, "one per episode: {p:#?}");
    assert!(
        p[0].contains(
            "droid-train.tfrecord-00000-of-00001, episode \"/droid_raw/1.0.1/IRIS/success/"
        ) && p[0].contains(
            "frame 0, field `steps/observation/wrist_image_left`: expected 320×180 pixels \
             (the feature's shape), found 64×36"
        ),
        "{p:#?}"
    );
}

#[test]
fn check_holds_episode_counts_to_dataset_info_json() {
    let dir = edited_copy("info", "dataset_info.json", |i| {
        i["splits"][0]["shardLengths"] = serde_json::json!(["3"]);
    });
    let p = problems(dir.clone());
    assert_eq!(
        p,
        [format!(
            "{}: expected 3 episodes ({}, field `splits[0].shardLengths[0]`), found 2",
            dir.join("droid-train.tfrecord-00000-of-00001").display(),
            dir.join("dataset_info.json").display()
        )]
    );
    let dir = edited_copy("info-count", "dataset_info.json", |i| {
        i["splits"][0]["shardLengths"] = serde_json::json!(["2", "7"]);
    });
    let p = problems(dir);
    assert!(
        p.len() == 1 && p[0].contains("field `splits[0].shardLengths`: expected 1 entries"),
        "{p:#?}"
    );
}
