//! Depth as metres from the RGB-D fixture (`scripts/data/make_lerobot_depth.py`, every pixel
//! given by a formula there), and the codecs that go through ffmpeg: LeRobot's 12-bit HEVC
//! depth and H.264 colour.
//!
//! Tests that decode through ffmpeg skip with a note where it is not installed, unless
//! `STPI_REQUIRE_FFMPEG` is set, as `.ci/run` sets it after installing ffmpeg: there a missing
//! ffmpeg fails them.

use std::path::{Path, PathBuf};
use std::process::Command;

use indicatif::ProgressBar;
use stpi_data::Location;
use stpi_data::check::{Mapping, check, detect};
use stpi_data::depth::{DepthMap, frames_depth};
use stpi_data::episode::Episode;
use stpi_data::image_io::frames_rgb;
use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};
use stpi_data::video::ffmpeg_program;

const FRONT: &str = "observation.images.front";
const WRIST: &str = "observation.images.wrist";

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

fn ffmpeg_installed() -> bool {
    let found = Command::new(ffmpeg_program())
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            std::env::var_os("STPI_REQUIRE_FFMPEG").is_none(),
            "STPI_REQUIRE_FFMPEG is set but {:?} does not run",
            ffmpeg_program()
        );
        eprintln!("skipped: no ffmpeg to decode HEVC/H.264 with (install it to run this test)");
    }
    found
}

fn config() -> LeRobotConfig {
    LeRobotConfig {
        ee_pose: Some("observation.ee_pose".into()),
        gripper: Some("observation.gripper_position".into()),
        views: vec![FRONT.into(), WRIST.into()],
        depth: [
            (FRONT.into(), format!("{FRONT}_depth")),
            (WRIST.into(), format!("{WRIST}_depth")),
        ]
        .into(),
    }
}

fn episode(position: usize) -> Episode {
    let root = datasets().join("lerobot_v30_depth");
    LeRobotDataset::open(&root, config())
        .unwrap()
        .read_episode(position)
        .unwrap()
}

fn depth(ep: &Episode, view: usize, frames: &[usize]) -> Vec<DepthMap> {
    let source = ep.views[view].depth.as_ref().expect("a depth source");
    frames_depth(source, &Location::at(&ep.source), frames).unwrap()
}

#[test]
fn depth_png_features_are_millimetres() {
    for (e, n) in [(0usize, 6usize), (1, 4)] {
        let ep = episode(e);
        let frames: Vec<usize> = (0..n).rev().collect();
        for (map, &f) in depth(&ep, 1, &frames).iter().zip(&frames) {
            assert_eq!((map.width, map.height), (64, 64));
            for (i, &got) in map.metres.iter().enumerate() {
                let (x, y) = (i % 64, i / 64);
                let mm = if x == 0 && y == 0 {
                    0
                } else {
                    300 + 10 * f + 100 * e + y
                };
                assert_eq!(got, mm as f32 / 1000.0, "episode {e} frame {f} ({x}, {y})");
            }
        }
    }
}

#[test]
fn quantised_depth_video_is_metres_at_the_right_frame() {
    if !ffmpeg_installed() {
        return;
    }
    // Half a log-quantisation step at depth d is (d + 3.5)·ln(13.5 / 3.51) / 4095 / 2.
    let half_step = |d: f32| (d + 3.5) * (13.5f32 / 3.51).ln() / 4095.0 / 2.0;
    for (e, frames) in [(0usize, vec![5usize, 0, 3, 3]), (1, vec![2, 1, 3, 0])] {
        let ep = episode(e);
        for (map, &f) in depth(&ep, 0, &frames).iter().zip(&frames) {
            assert_eq!((map.width, map.height), (64, 64));
            for (i, &got) in map.metres.iter().enumerate() {
                let (x, y) = (i % 64, i / 64);
                if x == 0 && y == 0 {
                    assert_eq!(got, 0.0, "no reading stays 0");
                    continue;
                }
                let want = 0.5 + 0.25 * f as f32 + 0.5 * e as f32 + 0.01 * x as f32;
                assert!(
                    (got - want).abs() <= half_step(want) + 1e-5,
                    "episode {e} frame {f} ({x}, {y}): {got} m, want {want} m"
                );
            }
        }
    }
}

fn problems(path: &Path) -> Vec<String> {
    let report = check(
        &detect(path).unwrap(),
        Mapping::Guessed,
        &ProgressBar::hidden(),
    );
    report.problems.iter().map(|p| p.to_string()).collect()
}

#[test]
fn check_pairs_depth_with_its_view_and_decodes_it() {
    let root = datasets().join("lerobot_v30_depth");
    let stpi_data::config::SourceConfig::Lerobot { features, .. } = detect(&root).unwrap() else {
        panic!("not detected as LeRobot");
    };
    assert_eq!(features.views, [FRONT, WRIST]);
    assert_eq!(features.depth, config().depth);
    if ffmpeg_installed() {
        assert_eq!(problems(&root), Vec::<String>::new());
    }
}

#[test]
fn h264_colour_decodes_through_ffmpeg() {
    if !ffmpeg_installed() {
        return;
    }
    let root = datasets().join("bad/lerobot_h264");
    assert_eq!(problems(&root), Vec::<String>::new());
    let ds = LeRobotDataset::open(
        &root,
        LeRobotConfig {
            views: vec!["observation.images.exterior_1_left".into()],
            ..LeRobotConfig::default()
        },
    )
    .unwrap();
    let ep = ds.read_episode(0).unwrap();
    // The exterior camera draws a yellow bar 8 px wide at x = 4 + 6i on frame i.
    let frames = frames_rgb(&ep.views[0].frames, &Location::at(&ep.source), &[2, 0]).unwrap();
    for (img, i) in frames.iter().zip([2usize, 0]) {
        let o = (32 * img.width as usize + 8 + 6 * i) * 3;
        let bar = &img.data[o..o + 3];
        assert!(
            bar[0] > 180 && bar[1] > 150 && bar[2] < 110,
            "frame {i}: {bar:?}"
        );
    }
}

/// `stpi-data check` with `STPI_FFMPEG` pointing nowhere: what a user without ffmpeg sees.
fn check_without_ffmpeg(dataset: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .arg("check")
        .arg(dataset)
        .env("STPI_FFMPEG", "/nonexistent/ffmpeg")
        .output()
        .unwrap();
    assert!(!out.status.success(), "check passed without ffmpeg");
    String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr)
}

#[test]
fn without_ffmpeg_the_error_says_how_to_fix_it() {
    let text = check_without_ffmpeg(&datasets().join("bad/lerobot_h264"));
    for part in [
        "exterior_1_left/episode_000000.mp4, field `codec`",
        "video codec \"avc1",
        "not supported without ffmpeg, and \"/nonexistent/ffmpeg\" was not found",
        "apt install ffmpeg",
        "STPI_FFMPEG",
        "libsvtav1",
    ] {
        assert!(text.contains(part), "no {part:?} in {text}");
    }
    let text = check_without_ffmpeg(&datasets().join("lerobot_v30_depth"));
    for part in [
        "front_depth/chunk-000/file-000.mp4, field `codec`",
        "depth video (\"hev1",
        "not supported without ffmpeg",
    ] {
        assert!(text.contains(part), "no {part:?} in {text}");
    }
}

#[test]
fn a_depth_feature_must_be_marked_and_paired_with_a_view() {
    let root = datasets().join("lerobot_v30_depth");
    let mut bad = config();
    bad.depth = [("observation.images.top".into(), format!("{FRONT}_depth"))].into();
    let e = LeRobotDataset::open(&root, bad).unwrap_err().to_string();
    assert!(
        e.contains("field `depth.observation.images.top`: expected a view listed in `views`"),
        "{e}"
    );
    // A colour video named as depth: not marked `is_depth_map`.
    let mut bad = config();
    bad.depth = [(WRIST.into(), FRONT.into())].into();
    let e = LeRobotDataset::open(&root, bad).unwrap_err().to_string();
    assert!(
        e.contains("field `features.observation.images.front.info.is_depth_map`: expected true"),
        "{e}"
    );
}
