//! stpi-data's readers: TFRecord framing and tf.train.Example (DROID RLDS), PLY meshes
//! (ScanNet), MP4 demux and AV1 decoding, LeRobot's parquet tables and `meta/info.json`, and
//! the sub-task sidecar.

use std::path::Path;

use stpi_data::lerobot::info::{Info, TemplateValue, fill_template};
use stpi_data::lerobot::table::{self, Table};
use stpi_data::lerobot::{LeRobotConfig, LeRobotDataset};
use stpi_data::ply;
use stpi_data::rlds::{RldsConfig, RldsDataset, episode_from_example};
use stpi_data::sidecar::SubtaskSidecar;
use stpi_data::video::VideoFile;
use stpi_data::{DataError, Location};

use crate::scratch;

type Result = std::result::Result<(), DataError>;

/// The first error of `results`, after running them all (the readers report per record or per
/// frame; a fuzzer should reach the later ones too).
fn first_error(results: impl Iterator<Item = Result>) -> Result {
    let mut first = Ok(());
    for result in results {
        if first.is_ok() {
            first = result;
        }
    }
    first
}

/// A DROID RLDS shard: every record indexed, read and turned into an episode, as
/// `stpi-data check` does.
pub fn tfrecord(bytes: &[u8]) -> Result {
    let path = scratch::write("droid-train.tfrecord-00000-of-00001", bytes);
    let dataset = RldsDataset::open(&path, RldsConfig::default())?;
    first_error(dataset.records().map(|r| {
        let episode = dataset.read_episode_unvalidated(r)?;
        let _problems = episode.validate();
        Ok(())
    }))
}

/// One record's payload, past the CRCs that stop most mutations of a whole shard.
pub fn tf_example(bytes: &[u8]) -> Result {
    let episode =
        episode_from_example(Path::new("fuzz.tfrecord"), 0, bytes, &RldsConfig::default())?;
    let _problems = episode.validate();
    Ok(())
}

pub fn ply(bytes: &[u8]) -> Result {
    ply::parse_vertices(Path::new("fuzz.ply"), bytes).map(drop)
}

/// Presentation times the fixtures have frames at (15 and 10 fps), and one past a keyframe.
const FRAME_TIMES: [f64; 5] = [0.0, 1.0 / 15.0, 0.1, 0.2, 0.3];

/// A LeRobot video: demuxed, then (for AV1) a few frames decoded, one at a time and together.
pub fn mp4_av1(bytes: &[u8]) -> Result {
    let path = scratch::write("episode_000000.mp4", bytes);
    let video = VideoFile::open(&path)?;
    // Other codecs go to an ffmpeg process, which is not ours to fuzz.
    if !video.is_av1() {
        return Ok(());
    }
    first_error(
        FRAME_TIMES
            .iter()
            .map(|&t| video.decode_at(&[t]).map(drop))
            .chain([video.decode_at(&[0.2, 0.0, 0.2]).map(drop)]),
    )
}

/// A parquet table read whole and by row range, every cell through each typed accessor.
pub fn parquet(bytes: &[u8]) -> Result {
    let path = scratch::write("episode_000000.parquet", bytes);
    Table::column_names(&path)?;
    let table = Table::read(&path, None)?;
    for cell in table.rows.iter().flatten() {
        let _ = (table::floats(cell, 6), table::strings(cell));
        let _ = (table::image_bytes(cell), table::as_i64(cell));
    }
    Table::read_rows(&path, None, Some(1..2)).map(drop)
}

/// `meta/info.json`: parsed, its path templates filled, then a dataset opened on it, which
/// checks the features before it fails, by construction, on the missing episode metadata.
pub fn lerobot_info(bytes: &[u8]) -> Result {
    let path = scratch::write("lerobot/meta/info.json", bytes);
    let (info, _) = Info::read(&path)?;
    let values = [
        ("episode_chunk", TemplateValue::Int(0)),
        ("episode_index", TemplateValue::Int(1042)),
        ("chunk_index", TemplateValue::Int(0)),
        ("file_index", TemplateValue::Int(3)),
        (
            "video_key",
            TemplateValue::Str("observation.images.wrist_left"),
        ),
    ];
    let at = Location::at(&path);
    let templates = [Some(&info.data_path), info.video_path.as_ref()];
    first_error(
        templates
            .into_iter()
            .flatten()
            .map(|t| fill_template(t, &values, &at).map(drop)),
    )?;
    let root = path.parent().and_then(Path::parent).expect("lerobot/meta/");
    let _missing_metadata = LeRobotDataset::open(root, LeRobotConfig::default());
    Ok(())
}

/// `meta/subtasks.jsonl`, as `check` reads it (every line) and the sampler uses it.
pub fn sidecar(bytes: &[u8]) -> Result {
    let path = scratch::write("subtasks.jsonl", bytes);
    let (sidecar, _problems) = SubtaskSidecar::read_all(&path)?;
    for (key, subtasks) in sidecar.episodes() {
        for s in subtasks {
            let _ = (s.duration(15.0), s.contains(s.start_frame));
        }
        let _problems = sidecar.check_episode(key, 10);
    }
    Ok(())
}
