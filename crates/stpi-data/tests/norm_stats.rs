//! `stpi-data stats`' gathering (issue 21 point 3): the vectors do not depend on the number of
//! threads, episodes sharing a row group come from one read, and a view's images and videos are
//! never read.

use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use stpi_data::config::DataFile;
use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};
use stpi_data::normalize::{DimStats, Gathered};
use stpi_data::rlds::{RldsConfig, RldsDataset};
use stpi_data::source::EpisodeReader;

fn datasets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("stpi-norm-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// Every episode fixture, each with a state, so actions and states are both gathered; the
/// LeRobot roots are `DATASETS`-relative so a test can point them at copies.
const SOURCES: &str = r#"
[model]
preset = "tiny"
[data]
batch_size = 1

[[data.sources]]
kind = "rlds"
path = "RLDS"
state = { kind = "joints" }

[[data.sources]]
kind = "lerobot"
path = "V30"
state = { kind = "joints" }
[data.sources.features]
ee_pose = "observation.ee_pose"
gripper = "observation.gripper_position"
views = ["observation.images.exterior", "observation.images.wrist", "observation.images.top"]

[[data.sources]]
kind = "lerobot"
path = "V21"
state = { kind = "joints" }
"#;

fn gathered(dir: &Path, v30: &Path, v21: &Path, workers: usize) -> Gathered {
    let text = SOURCES
        .replace(
            "RLDS",
            datasets().join("droid_rlds/droid/1.0.1").to_str().unwrap(),
        )
        .replace("V30", v30.to_str().unwrap())
        .replace("V21", v21.to_str().unwrap());
    let path = dir.join("sources.toml");
    std::fs::write(&path, text).unwrap();
    let file = DataFile::load(&path).unwrap();
    Gathered::of(&file.data, workers, &ProgressBar::hidden()).unwrap()
}

#[test]
fn statistics_are_bit_for_bit_the_same_on_any_number_of_threads() {
    let dir = temp("threads");
    let (v30, v21) = (
        datasets().join("lerobot_v30_star"),
        datasets().join("lerobot_v21_droid"),
    );
    let serial = gathered(&dir, &v30, &v21, 1);
    assert!(serial.actions.len() > 20 && serial.states.len() > 20);
    for workers in [2, 3, 8] {
        let parallel = gathered(&dir, &v30, &v21, workers);
        assert_eq!(parallel, serial, "{workers} workers");
        let (a, b) = (
            DimStats::compute(parallel.actions),
            DimStats::compute(serial.actions.clone()),
        );
        let bits = |s: &DimStats| -> Vec<u64> {
            [&s.mean, &s.std, &s.q01, &s.q99]
                .into_iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect()
        };
        assert_eq!(bits(&a), bits(&b), "{workers} workers");
    }
}

#[test]
fn statistics_never_read_videos_or_image_columns() {
    let dir = temp("no-videos");
    let (v30, v21) = (dir.join("v30"), dir.join("v21"));
    copy_dir(&datasets().join("lerobot_v30_star"), &v30);
    copy_dir(&datasets().join("lerobot_v21_droid"), &v21);
    let with = gathered(&dir, &v30, &v21, 2);
    // With the videos gone, reading a view would fail; the statistics do not notice.
    std::fs::remove_dir_all(v30.join("videos")).unwrap();
    std::fs::remove_dir_all(v21.join("videos")).unwrap();
    assert_eq!(gathered(&dir, &v30, &v21, 2), with);

    // The readers the statistics use hold no views, so no image bytes were loaded: the V30
    // fixture keeps `observation.images.top` as PNG bytes in its data parquet.
    let config = LeRobotConfig {
        views: vec!["observation.images.top".into()],
        ..LeRobotConfig {
            ee_pose: Some("observation.ee_pose".into()),
            gripper: Some("observation.gripper_position".into()),
            ..LeRobotConfig::default()
        }
    };
    let ds = LeRobotDataset::open(&v30, config).unwrap();
    assert!(!ds.read_episode(0).unwrap().views.is_empty());
    let tables = EpisodeReader::LeRobot(ds).without_views();
    let rlds = RldsDataset::open(
        &datasets().join("droid_rlds/droid/1.0.1"),
        RldsConfig::default(),
    )
    .unwrap();
    let refs = rlds.records().collect();
    let rlds = EpisodeReader::Rlds(rlds, refs).without_views();
    for reader in [tables, rlds] {
        let all: Vec<usize> = (0..reader.count()).collect();
        for episode in reader.read_group(&all).unwrap() {
            assert!(episode.views.is_empty(), "{}", episode.source.display());
        }
    }
}

#[test]
fn episodes_read_together_equal_episodes_read_alone() {
    let ds = LeRobotDataset::open(
        &datasets().join("lerobot_v30_star"),
        LeRobotConfig {
            ee_pose: Some("observation.ee_pose".into()),
            gripper: Some("observation.gripper_position".into()),
            ..LeRobotConfig::default()
        },
    )
    .unwrap();
    let together = ds.read_episodes_unvalidated(&[1, 0]).unwrap();
    for (episode, pos) in together.iter().zip([1, 0]) {
        let alone = ds.read_episode(pos).unwrap();
        assert_eq!(episode.key, alone.key);
        assert_eq!(episode.timestamps, alone.timestamps);
        assert_eq!(episode.gripper, alone.gripper);
        let poses = |e: &stpi_data::episode::Episode| {
            e.ee_poses
                .iter()
                .map(|p| (p.position, p.rotation))
                .collect::<Vec<_>>()
        };
        assert_eq!(poses(episode), poses(&alone));
    }
}
