//! The LeRobot fixtures read end to end: v3.0 written by `lerobot==0.4.4`
//! (`scripts/data/make_lerobot_v30.py`), v2.1 (`scripts/data/make_lerobot_v21.py`) and a v3.0
//! dataset shaped like most published ones (`scripts/data/make_lerobot_v30_generic.py`); and
//! the varied motion every robot fixture records (`scripts/data/motion.py`), RLDS's included.

use std::path::PathBuf;

use indicatif::ProgressBar;
use stpi_data::actions::action_at;
use stpi_data::episode::Episode;
use stpi_data::image_io::{RgbImage, frames_rgb};
use stpi_data::lerobot::info::Version;
use stpi_data::lerobot::table::{Table, as_i64};
use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};
use stpi_data::normalize::{DimStats, Gathered};
use stpi_data::rlds::{RldsConfig, RldsDataset};
use stpi_data::sample::{SampleConfig, assemble};
use stpi_data::sidecar::SubtaskSidecar;
use stpi_data::source::{EpisodeReader, EpisodeSource, SampleSource, SubtaskSource};
use stpi_data::subtasks::SubtaskMode;
use stpi_data::{EpisodeKey, Location};

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn star_config() -> LeRobotConfig {
    LeRobotConfig {
        ee_pose: Some("observation.ee_pose".into()),
        gripper: Some("observation.gripper_position".into()),
        views: vec![
            "observation.images.exterior".into(),
            "observation.images.wrist".into(),
            "observation.images.top".into(),
        ],
        depth: Default::default(),
    }
}

fn open_v30() -> LeRobotDataset {
    LeRobotDataset::open(&datasets().join("lerobot_v30_star"), star_config()).unwrap()
}

/// The fixture draws a yellow bar 8 px wide at x = (4 + 6i)·scale on a bluish frame i.
fn assert_bar_at(img: &RgbImage, i: usize, scale: usize) {
    let px = |x: usize, y: usize| {
        let o = (y * img.width as usize + x) * 3;
        [img.data[o], img.data[o + 1], img.data[o + 2]]
    };
    let bar = px((4 + 6 * i) * scale + 4 * scale / 2, img.height as usize / 2);
    assert!(
        bar[0] > 180 && bar[1] > 150 && bar[2] < 110,
        "frame {i}: bar pixel {bar:?}"
    );
    let background = px(img.width as usize - 2, 2);
    assert!(
        background[2] > 90 && background[0] < 80,
        "frame {i}: background {background:?}"
    );
}

fn decode(ep: &Episode, view: usize, frames: &[usize]) -> Vec<RgbImage> {
    frames_rgb(&ep.views[view].frames, &Location::at(&ep.source), frames).unwrap()
}

#[test]
fn v30_metadata_written_by_lerobot() {
    let ds = open_v30();
    assert_eq!(ds.version, Version::V30);
    assert_eq!(ds.info.fps, 10.0);
    assert_eq!(ds.episodes.len(), 2);
    assert_eq!(
        ds.tasks.values().collect::<Vec<_>>(),
        [
            "pick up the red block and place it in the bowl fast",
            "pick up the red block and place it in the bowl slowly"
        ]
    );
    // The largest x is episode 0's last frame: 0.4 + 0.01·7 + 0.001·7² (scripts/data/motion.py).
    let stats = ds.stats().unwrap().unwrap();
    assert_eq!(
        stats["observation.ee_pose"]["max"][0]
            .as_f64()
            .map(|v| v as f32),
        Some(0.519)
    );
}

#[test]
fn v30_episode_reads_only_its_row_groups() {
    // lerobot writes one row group per episode: rows 0..8 and 8..14.
    let file = datasets().join("lerobot_v30_star/data/chunk-000/file-000.parquet");
    let columns = ["episode_index", "frame_index"];
    for (rows, want) in [
        (8..14, vec![1; 6]),
        (0..8, vec![0; 8]),
        (7..9, [vec![0; 8], vec![1; 6]].concat()),
    ] {
        let t = Table::read_rows(&file, Some(&columns), Some(rows.clone())).unwrap();
        let episodes: Vec<i64> = t.rows.iter().map(|r| as_i64(&r[0]).unwrap()).collect();
        assert_eq!(episodes, want, "rows {rows:?}");
    }
    assert_eq!(Table::read(&file, Some(&columns)).unwrap().rows.len(), 14);
}

#[test]
fn v30_episode_rows_videos_and_images() {
    let ds = open_v30();
    let ep = ds.read_episode(1).unwrap();
    assert_eq!(ep.key, EpisodeKey::Index(1));
    assert_eq!(ep.len(), 6);
    assert!(
        ep.instruction.ends_with("slowly"),
        "speed descriptor kept: {}",
        ep.instruction
    );
    assert!((ep.timestamps[5] - 0.5).abs() < 1e-6);
    // scripts/data/motion.py for episode 1 (s = 2): x = 0.4 + 0.01·5 + 0.001·2·5² = 0.5 and
    // g = sin²(πi/6), which f32 stores exactly.
    assert!((ep.ee_poses[5].position[0] - 0.5).abs() < 1e-6);
    assert_eq!(ep.gripper, [0.0, 0.25, 0.75, 1.0, 0.75, 0.25]);
    // Both cameras share one MP4 per key with episode 0 before it: frames 0, 3, 5 of this
    // episode are at 0.8 s, 1.1 s and 1.3 s of the file.
    for view in 0..2 {
        let frames = decode(&ep, view, &[5, 0, 3]);
        for (img, i) in frames.iter().zip([5, 0, 3]) {
            assert_eq!((img.width, img.height), (64, 64));
            assert_bar_at(img, i, 1);
        }
    }
    let top = decode(&ep, 2, &[2]);
    assert_eq!((top[0].width, top[0].height), (32, 32));
}

#[test]
fn v30_star_sample_from_the_sidecar() {
    let ds = open_v30();
    let sidecar = SubtaskSidecar::read(&ds.root.join("meta/subtasks.jsonl")).unwrap();
    let ep = ds.read_episode(0).unwrap();
    assert!(sidecar.check_episode(&ep.key, ep.len()).is_empty());
    let config = SampleConfig {
        window: 4,
        stride: 2,
        prompts: 3,
        horizon: 3,
        action_dim: 32,
    };
    let s = assemble(&ep, sidecar.get(&ep.key).unwrap(), 4, &config).unwrap();
    assert_eq!(s.window_frames, [0, 0, 2, 4]);
    assert!(s.instruction.ends_with("fast"));
    let names: Vec<&str> = s.prompts.iter().map(|p| p.description.as_str()).collect();
    assert_eq!(names, ["grasp the red block", "place it in the bowl", ""]);
    // "grasp" spans frames 3..5 = 0.2 s, 0.1 s of it gone at frame 4.
    assert!((s.prompts[0].duration_s - 0.1).abs() < 1e-6);
    assert_eq!(
        s.prompts[0].spatial_mask,
        [true, true, true, false, false, false]
    );
    assert!((s.prompts[1].duration_s - 0.4).abs() < 1e-6);
    assert_eq!(s.actions.step_mask, [true, false, false]);
    // Frame 4 → 5 of episode 0 (s = 1) in scripts/data/motion.py: Δx = 0.01 + 0.001·9,
    // Δy = 0.02 (sin 2.5 − sin 2), Δz = 0.004 − 0.0005·9, Δθ = Rz(0.1 + 0.01·9) as roll π and
    // pitch 0 stay, g = sin²(5π/8), Δt = 0.1 s.
    let want = [
        0.019,
        0.02 * (2.5f32.sin() - 2f32.sin()),
        -0.0005,
        0.0,
        0.0,
        0.19,
        (5.0 * std::f32::consts::PI / 8.0).sin().powi(2),
        0.1,
    ];
    for (got, want) in s.actions.values[..8].iter().zip(want) {
        assert!((got - want).abs() < 1e-5, "{:?}", &s.actions.values[..8]);
    }
}

fn v21_config() -> LeRobotConfig {
    LeRobotConfig {
        views: vec![
            "observation.images.exterior_1_left".into(),
            "observation.images.wrist_left".into(),
        ],
        ..LeRobotConfig::default()
    }
}

#[test]
fn v21_droid_layout() {
    let root = datasets().join("lerobot_v21_droid");
    let ds = LeRobotDataset::open(&root, v21_config()).unwrap();
    assert_eq!(ds.version, Version::V21);
    assert_eq!(ds.episodes.len(), 2);
    let ep = ds.read_episode(1).unwrap();
    assert_eq!(ep.len(), 5);
    assert_eq!(ep.instruction, "wipe the table");
    let frames = decode(&ep, 0, &[4, 1]);
    assert_bar_at(&frames[0], 4, 1);
    assert_bar_at(&frames[1], 1, 1);
    let wrist = decode(&ep, 1, &[0]);
    assert_eq!((wrist[0].width, wrist[0].height), (64, 64));
    let sidecar = SubtaskSidecar::read(&root.join("meta/subtasks.jsonl")).unwrap();
    for meta in &ds.episodes {
        let key = EpisodeKey::Index(meta.index);
        assert!(sidecar.check_episode(&key, meta.length).is_empty());
    }
}

#[test]
fn unknown_feature_names_list_what_the_dataset_has() {
    let config = LeRobotConfig {
        ee_pose: Some("observation.cartesian".into()),
        ..star_config()
    };
    let e = LeRobotDataset::open(&datasets().join("lerobot_v30_star"), config).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("info.json, field `features.observation.cartesian`"),
        "{msg}"
    );
    assert!(msg.contains("observation.ee_pose"), "{msg}");
}

/// `lerobot_v30_generic`: pose and gripper inside `observation.state`, names as
/// `{"motors": [...]}` there and as a list in `action` (`scripts/data/make_lerobot_v30_generic.py`).
#[test]
fn generic_roles_are_guessed_from_names() {
    let root = datasets().join("lerobot_v30_generic");
    let ds = LeRobotDataset::open(&root, LeRobotConfig::default()).unwrap();
    assert_eq!(ds.config.ee_pose.as_deref(), Some("observation.state[0:6]"));
    assert_eq!(ds.config.gripper.as_deref(), Some("action[gripper]"));
    assert_eq!(
        ds.config.views,
        ["observation.images.front", "observation.images.wrist"]
    );
    let ep = ds.read_episode(1).unwrap();
    assert!((ep.ee_poses[5].position[0] - 0.5).abs() < 1e-6);
    // The command (action[6]) leads the measurement (observation.state[6], STAR's
    // sin²(πi/6)) by a frame; the last frame repeats its own.
    assert_eq!(ep.gripper, [0.25, 0.75, 1.0, 0.75, 0.25, 0.25]);
    let measured = LeRobotConfig {
        gripper: Some("observation.state[gripper]".into()),
        ..LeRobotConfig::default()
    };
    let ep = LeRobotDataset::open(&root, measured)
        .unwrap()
        .read_episode(1)
        .unwrap();
    assert_eq!(ep.gripper, [0.0, 0.25, 0.75, 1.0, 0.75, 0.25]);
}

#[test]
fn generic_episodes_are_whole_sub_tasks_without_a_sidecar() {
    let root = datasets().join("lerobot_v30_generic");
    let ds = LeRobotDataset::open(&root, LeRobotConfig::default()).unwrap();
    let source =
        EpisodeSource::open(EpisodeReader::LeRobot(ds), None, SubtaskMode::Episode).unwrap();
    assert_eq!(source.len(), 14);
    let whole = source.subtasks(0);
    assert_eq!(whole.len(), 1);
    assert_eq!((whole[0].start_frame, whole[0].end_frame), (0, 8));
    assert!(whole[0].description.ends_with("fast"));

    let ds = LeRobotDataset::open(&root, LeRobotConfig::default()).unwrap();
    let Err(e) = EpisodeSource::open(EpisodeReader::LeRobot(ds), None, SubtaskMode::Sidecar) else {
        panic!("opened without the sidecar it requires");
    };
    assert!(
        e.to_string()
            .contains("meta/subtasks.jsonl: expected the sub-task sidecar"),
        "{e}"
    );
}

/// Quantile normalisation over a fixture's actions must not map an episode's actions to one
/// value: if it did, the denormalised prediction would equal the recording whatever a model
/// outputs, and `stpi-infer`'s path error could not tell a trained model from noise.
#[test]
fn normalised_fixture_actions_vary_within_an_episode() {
    let rlds = RldsDataset::open(
        &datasets().join("droid_rlds/droid/1.0.1"),
        RldsConfig::default(),
    )
    .unwrap();
    let refs = rlds.records().collect();
    let v21 = LeRobotDataset::open(&datasets().join("lerobot_v21_droid"), v21_config()).unwrap();
    let readers = [
        ("lerobot_v30_star", EpisodeReader::LeRobot(open_v30())),
        ("lerobot_v21_droid", EpisodeReader::LeRobot(v21)),
        ("droid_rlds", EpisodeReader::Rlds(rlds, refs)),
    ];
    for (name, reader) in readers {
        let subtasks = SubtaskSource::read(&reader, None, SubtaskMode::Sidecar).unwrap();
        let mut gathered = Gathered::default();
        gathered
            .add_source(&reader, &subtasks, 1, &ProgressBar::hidden())
            .unwrap();
        let stats = DimStats::compute(gathered.actions);
        let source = EpisodeSource::open(reader, None, SubtaskMode::Sidecar).unwrap();
        // Only Δθx, Δθy (roll π and pitch 0 throughout) and Δt (a fixed frame rate) are
        // constant; Δx, Δy, Δz, Δθz and the gripper move.
        assert_eq!(stats.near_constant(), [3, 4, 7], "{name}: {stats:?}");
        let episode = source.episode(0).unwrap();
        let normalised: Vec<[f32; 8]> = (0..episode.len())
            .filter_map(|i| action_at(&episode, i))
            .map(|a| {
                let mut x = a.map(|v| v as f32);
                stats.quantile_normalize(&mut x);
                x
            })
            .collect();
        for d in [0, 1, 2, 5, 6] {
            let values = normalised.iter().map(|x| x[d]);
            let lo = values.clone().fold(f32::INFINITY, f32::min);
            let hi = values.fold(f32::NEG_INFINITY, f32::max);
            assert!(hi - lo > 0.5, "{name}: dim {d} spans only {lo}..{hi}");
        }
    }
}
