//! The loader on the fixtures: deterministic order, independence from thread count, exact
//! resume from a saved cursor, weighted mixing.

use std::path::PathBuf;
use std::sync::Arc;

use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};
use stpi_data::loader::{Cursor, Loader, LoaderConfig, Mixture};
use stpi_data::rlds::{RldsConfig, RldsDataset};
use stpi_data::sample::SampleConfig;
use stpi_data::scannet::{ScanNetConfig, ScanNetDataset};
use stpi_data::source::{EpisodeReader, EpisodeSource, SampleSource, ScanNetSource};
use stpi_data::subtasks::SubtaskMode;

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn rlds() -> Arc<dyn SampleSource> {
    let root = datasets().join("droid_rlds/droid/1.0.1");
    let ds = RldsDataset::open(&root, RldsConfig::default()).unwrap();
    let refs = ds.records().collect();
    Arc::new(
        EpisodeSource::open(EpisodeReader::Rlds(ds, refs), None, SubtaskMode::Sidecar).unwrap(),
    )
}

/// The STAR fixture through its PNG `image` feature: in the dev profile rav1d runs with debug
/// assertions and takes about half a second per 64×64 AV1 frame; lerobot_fixture.rs covers
/// video.
fn star() -> Arc<dyn SampleSource> {
    let config = LeRobotConfig {
        ee_pose: Some("observation.ee_pose".into()),
        gripper: Some("observation.gripper_position".into()),
        views: vec!["observation.images.top".into()],
        depth: Default::default(),
    };
    let ds = LeRobotDataset::open(&datasets().join("lerobot_v30_star"), config).unwrap();
    Arc::new(EpisodeSource::open(EpisodeReader::LeRobot(ds), None, SubtaskMode::Sidecar).unwrap())
}

fn scannet() -> Arc<dyn SampleSource> {
    let config = ScanNetConfig {
        descriptions: "ScanRefer_filtered_val.json".into(),
        ..ScanNetConfig::default()
    };
    let dataset = ScanNetDataset::open(&datasets().join("scannet"), config).unwrap();
    Arc::new(ScanNetSource::open(dataset))
}

fn sample_config() -> SampleConfig {
    SampleConfig {
        window: 2,
        stride: 1,
        prompts: 2,
        horizon: 4,
        action_dim: 32,
    }
}

fn loader_config(workers: usize) -> LoaderConfig {
    LoaderConfig {
        seed: 7,
        batch_size: 3,
        workers,
        prefetch: 2,
        views: 2,
        image_size: 16,
    }
}

/// (source, episode, frame) of each sample of `n` batches.
fn run(workers: usize, cursor: Cursor, n: usize) -> Vec<(Vec<String>, Cursor)> {
    let mixture = Mixture {
        sources: vec![(rlds(), 1.0), (star(), 2.0), (scannet(), 1.0)],
    };
    let mut loader =
        Loader::start(mixture, sample_config(), loader_config(workers), cursor).unwrap();
    (0..n)
        .map(|_| {
            let b = loader.next_batch().unwrap();
            let ids = b
                .samples
                .iter()
                .map(|s| format!("{}:{}:{}", s.source, s.sample.episode, s.sample.frame))
                .collect();
            (ids, b.cursor)
        })
        .collect()
}

#[test]
fn order_depends_on_the_seed_only_and_resumes_exactly() {
    // 13 RLDS + 14 STAR + 6 ScanNet samples = 33 per epoch = 11 batches of 3: 14 batches
    // cross into the second epoch.
    let one = run(1, Cursor::default(), 14);
    let three = run(3, Cursor::default(), 14);
    assert_eq!(one, three, "thread count must not change the order");
    assert_eq!(
        one[10].1,
        Cursor {
            epoch: 1,
            position: 0
        }
    );
    assert_eq!(
        one[11].1,
        Cursor {
            epoch: 1,
            position: 3
        }
    );
    assert_ne!(one[0].0, one[11].0, "epochs are shuffled differently");

    let resumed = run(2, one[4].1, 9);
    assert_eq!(
        resumed[..],
        one[5..],
        "a resumed run sees the batches it would have seen"
    );
}

#[test]
fn batches_hold_preprocessed_windows_and_view_masks() {
    let mixture = Mixture {
        sources: vec![(scannet(), 1.0), (star(), 0.0)],
    };
    let mut loader = Loader::start(
        mixture,
        sample_config(),
        loader_config(2),
        Cursor::default(),
    )
    .unwrap();
    let b = loader.next_batch().unwrap();
    for s in &b.samples {
        assert_eq!(s.source, 0, "a zero weight is never drawn");
        assert_eq!(s.images.len(), 2 * 2 * 3 * 16 * 16);
        // ScanNet has one camera: the second view is black and masked.
        assert_eq!(s.view_mask, [true, false]);
        let second_view = &s.images[3 * 256..2 * 3 * 256];
        assert!(second_view.iter().all(|v| *v == 0.0));
        assert!(s.images[..3 * 256].iter().any(|v| *v > 0.5));
    }
}

#[test]
fn bad_loader_settings_are_errors() {
    let mixture = || Mixture {
        sources: vec![(scannet(), 1.0)],
    };
    let mut c = loader_config(1);
    c.batch_size = 100;
    let e = Loader::start(mixture(), sample_config(), c, Cursor::default())
        .err()
        .unwrap();
    assert!(e.to_string().contains("batch_size"), "{e}");
    let e = Loader::start(
        mixture(),
        sample_config(),
        loader_config(1),
        Cursor {
            epoch: 0,
            position: 1,
        },
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("a multiple of batch_size"), "{e}");
}
