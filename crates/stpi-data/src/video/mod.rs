//! Frames of LeRobot MP4 videos. `re_mp4` demuxes the track from the file's `moov` box alone
//! (`mdat` is skipped, so a 500 MB v3.0 video file is not read to get one episode's frames);
//! each sample's bytes are read from disk when decoded.
//!
//! AV1, LeRobot's default, is decoded in process by `rav1d` ([`av1`]). Other codecs (H.264 and
//! HEVC colour, LeRobot's 12-bit HEVC depth) go through an `ffmpeg` executable ([`ffmpeg`]) when
//! one is installed; without it they are an error that says how to get one or how to re-encode.
//!
//! To get the frame at time t, the nearest sample must lie within LeRobot's tolerance of t.
//!
//! [`Decoders`] keeps demuxed files and their AV1 decoders open across requests, so that a
//! loader worker neither re-reads a file's `moov` for every window nor seeks back to a sync
//! sample when its next window starts at or just after where the last one ended.

mod av1;
mod ffmpeg;

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::ops::Range;
use std::path::{Path, PathBuf};

use crate::error::{DataError, Location, Result};
use crate::image_io::RgbImage;

pub use ffmpeg::ffmpeg_program;

/// Whether rav1d was built with its assembly (the `av1-asm` feature, which needs nasm).
pub const AV1_ASM: bool = cfg!(feature = "av1-asm");

/// LeRobot's `tolerance_s`: how far a frame's presentation time may be from the query.
pub const TOLERANCE_S: f64 = 1e-4;

/// How the in-process AV1 decoder uses threads: rav1d's `n_threads` (tile and post-filter
/// work inside a frame, and the frames in flight) and `max_frame_delay` (frames decoded in
/// parallel; 1 gives each sample's picture before the next is sent, 0 lets rav1d choose from
/// the threads, as ffmpeg's libdav1d wrapper does). Threading never changes the pictures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Av1Options {
    pub threads: usize,
    pub frame_delay: usize,
}

impl Default for Av1Options {
    /// One thread: a loader's workers are the parallelism (docs/performance.md, "AV1 decoding").
    fn default() -> Self {
        Av1Options {
            threads: 1,
            frame_delay: 1,
        }
    }
}

/// One single-channel frame of 16-bit samples, row-major (12-bit depth codes for LeRobot's
/// `gray12le` depth video).
#[derive(Debug, Clone, PartialEq)]
pub struct Gray16Image {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u16>,
}

struct Sample {
    bytes: Range<u64>,
    /// Presentation time in seconds, the first frame at 0.
    time: f64,
    sync: bool,
}

/// One MP4 file's video track, demuxed.
pub struct VideoFile {
    pub path: PathBuf,
    file: File,
    /// The track's codec string (`av01.0.00M.08`, `avc1.64000A`, `hvc1.4.10.L30.90`, …).
    pub codec: String,
    /// In decode order.
    samples: Vec<Sample>,
    /// Presentation times, sorted (decode and presentation order differ with B-frames).
    shown: Vec<f64>,
    pub width: u32,
    pub height: u32,
}

/// Runs a parser over untrusted bytes: a bug in it must not take the loader down with a panic.
fn catch<T>(at: &Location, what: &'static str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Err(DataError::malformed(
            at.clone(),
            what,
            "the parser panicked on this input",
        ))
    })
}

/// A reader that fails once it has passed `left` bytes up. re_mp4 loops forever on a child box
/// whose size is below its own 8-byte header: it seeks back to that header and reads it again.
/// Each turn of such a loop refills the `BufReader` above this one, while a real demux reads
/// `moov` once and seeks past `mdat`, so a budget of twice the file plus slack for those
/// refills turns the hang into an error and never stops a real file.
struct ReadBudget<R> {
    inner: R,
    left: u64,
}

impl<R> ReadBudget<R> {
    fn new(inner: R, file_size: u64) -> Self {
        let left = file_size.saturating_mul(2).saturating_add(64 << 20);
        ReadBudget { inner, left }
    }
}

impl<R: Read> Read for ReadBudget<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            return Err(std::io::Error::other(
                "the demuxer read far more than the file holds: a box smaller than its header loops it",
            ));
        }
        let n = self.inner.read(buf)?;
        self.left = self.left.saturating_sub(n as u64);
        Ok(n)
    }
}

impl<R: Seek> Seek for ReadBudget<R> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

/// The index in the sorted `times` nearest to `t`, if it lies within [`TOLERANCE_S`].
fn nearest(times: &[f64], t: f64) -> Option<usize> {
    let i = times.partition_point(|&s| s < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter(|&j| j < times.len())
        .min_by(|&a, &b| (times[a] - t).abs().total_cmp(&(times[b] - t).abs()))
        .filter(|&j| (times[j] - t).abs() <= TOLERANCE_S)
}

impl VideoFile {
    pub fn open(path: &Path) -> Result<Self> {
        let at = Location::at(path);
        let file = File::open(path).map_err(|e| DataError::io(at.clone(), e))?;
        let size = file
            .metadata()
            .map_err(|e| DataError::io(at.clone(), e))?
            .len();
        let (codec, samples, width, height) = catch(&at, "MP4", || {
            let mp4 = re_mp4::Mp4::read(BufReader::new(ReadBudget::new(&file, size)), size)
                .map_err(|e| DataError::malformed(at.clone(), "MP4", e))?;
            let track = mp4
                .tracks()
                .values()
                .find(|t| t.kind == Some(re_mp4::TrackKind::Video))
                .ok_or_else(|| DataError::invalid(at.clone(), "a video track", "none"))?;
            let codec = track.codec_string(&mp4).unwrap_or_else(|| "unknown".into());
            let samples = track
                .samples
                .iter()
                .map(|s| {
                    let range = s.byte_range();
                    let bytes = range.start as u64..range.end as u64;
                    if bytes.end > size {
                        return Err(DataError::malformed(
                            at.clone(),
                            "MP4",
                            format!("sample {} lies past the end of the file", s.id),
                        ));
                    }
                    let time = s.composition_timestamp as f64 / s.timescale.max(1) as f64;
                    Ok(Sample {
                        bytes,
                        time,
                        sync: s.is_sync,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            Ok((
                codec,
                samples,
                u32::from(track.width),
                u32::from(track.height),
            ))
        })?;
        let mut shown: Vec<f64> = samples.iter().map(|s| s.time).collect();
        shown.sort_by(f64::total_cmp);
        Ok(VideoFile {
            path: path.to_path_buf(),
            file,
            codec,
            samples,
            shown,
            width,
            height,
        })
    }

    pub fn is_av1(&self) -> bool {
        self.codec.starts_with("av01")
    }

    fn at(&self) -> Location {
        Location::at(&self.path)
    }

    /// Positions in presentation order of the frames shown at `times`.
    fn shown_at(&self, times: &[f64]) -> Result<Vec<usize>> {
        times
            .iter()
            .map(|&t| {
                nearest(&self.shown, t).ok_or_else(|| {
                    DataError::invalid(
                        self.at().field(format!("frame at {t:.4} s")),
                        format!("a frame within {TOLERANCE_S} s"),
                        format!(
                            "none ({} frames from {:.4} s to {:.4} s)",
                            self.shown.len(),
                            self.shown.first().copied().unwrap_or(0.0),
                            self.shown.last().copied().unwrap_or(0.0)
                        ),
                    )
                })
            })
            .collect()
    }

    /// The bytes of sample `i` (decode order), read from disk.
    fn sample_bytes(&self, i: usize) -> Result<Vec<u8>> {
        let range = &self.samples[i].bytes;
        let mut buf = vec![0; (range.end - range.start) as usize];
        let mut file = &self.file;
        file.seek(SeekFrom::Start(range.start))
            .and_then(|_| file.read_exact(&mut buf))
            .map_err(|e| DataError::io(self.at().frame(i), e))?;
        Ok(buf)
    }

    /// The presentation times of the track's frames, in seconds, sorted.
    pub fn frame_times(&self) -> &[f64] {
        &self.shown
    }

    /// Decodes the colour frames shown at `times` (seconds in this file), in the order asked.
    pub fn decode_at(&self, times: &[f64]) -> Result<Vec<RgbImage>> {
        self.decode_with(None, times)
    }

    /// [`VideoFile::decode_at`], through `stream` for AV1 when given one made for this file.
    fn decode_with(
        &self,
        stream: Option<&mut av1::Stream>,
        times: &[f64],
    ) -> Result<Vec<RgbImage>> {
        let shown = self.shown_at(times)?;
        if self.is_av1() {
            // AV1 streams as LeRobot writes them have no reordering: decode order is
            // presentation order, which `av1` checks.
            catch(&self.at(), "AV1 stream", || match stream {
                Some(stream) => stream.decode(self, &shown),
                None => av1::decode(self, &shown),
            })
        } else {
            let frames = ffmpeg::decode(self, &shown, ffmpeg::Output::Rgb24)?;
            Ok(frames
                .into_iter()
                .map(|data| RgbImage {
                    width: self.width,
                    height: self.height,
                    data,
                })
                .collect())
        }
    }

    /// Decodes the single-channel 16-bit frames shown at `times` (LeRobot's `gray12le` depth
    /// codes), in the order asked. Always through ffmpeg: the in-process AV1 decoder is 8-bit.
    pub fn decode_gray16_at(&self, times: &[f64]) -> Result<Vec<Gray16Image>> {
        let shown = self.shown_at(times)?;
        let frames = ffmpeg::decode(self, &shown, ffmpeg::Output::Gray12)?;
        Ok(frames
            .into_iter()
            .map(|bytes| Gray16Image {
                width: self.width,
                height: self.height,
                data: bytes
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect(),
            })
            .collect())
    }
}

/// Open video files, the most recently used first, each with its AV1 decoder once one has run.
pub struct Decoders {
    options: Av1Options,
    open: Vec<(VideoFile, Option<av1::Stream>)>,
}

/// Files kept open by [`Decoders`]: a sample's views, and a few episodes back.
const KEEP_OPEN: usize = 8;

impl Decoders {
    pub fn new(options: Av1Options) -> Self {
        Decoders {
            options,
            open: Vec::new(),
        }
    }

    /// Decodes the colour frames of `path` shown at `times`, continuing from the file's
    /// decoder where that is no more work than starting afresh. The frames are those
    /// [`VideoFile::decode_at`] gives.
    pub fn decode_at(&mut self, path: &Path, times: &[f64]) -> Result<Vec<RgbImage>> {
        let entry = match self.open.iter().position(|(v, _)| v.path == path) {
            Some(i) => self.open.remove(i),
            None => (VideoFile::open(path)?, None),
        };
        let (video, mut stream) = entry;
        if video.is_av1() && stream.is_none() {
            stream = Some(av1::Stream::new(&video, self.options)?);
        }
        let frames = video.decode_with(stream.as_mut(), times);
        // A stream that failed, or panicked, mid-way is not trusted with the next request.
        let stream = stream.filter(|_| frames.is_ok());
        self.open.insert(0, (video, stream));
        self.open.truncate(KEEP_OPEN);
        frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_frame_must_lie_within_the_tolerance() {
        let times = [0.0, 0.1, 0.2];
        assert_eq!(nearest(&times, 0.1 + 5e-5), Some(1));
        assert_eq!(nearest(&times, 0.2), Some(2));
        assert_eq!(nearest(&times, 0.15), None);
        assert_eq!(nearest(&times, 0.3), None);
        assert_eq!(nearest(&[], 0.0), None);
    }

    /// The committed AV1 fixtures (SVT-AV1 through lerobot, a keyframe every 2 frames).
    const AV1_FIXTURES: [&str; 4] = [
        "lerobot_v30_star/videos/observation.images.exterior/chunk-000/file-000.mp4",
        "lerobot_v30_generic/videos/observation.images.front/chunk-000/file-000.mp4",
        "lerobot_v30_depth/videos/observation.images.front/chunk-000/file-000.mp4",
        "lerobot_v21_droid/videos/chunk-000/observation.images.wrist_left/episode_000000.mp4",
    ];

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../datasets")
            .join(name)
    }

    /// Each frame alone, from a fresh file and decoder: the plain path.
    fn one_by_one(path: &Path) -> Vec<RgbImage> {
        let video = VideoFile::open(path).unwrap();
        video
            .frame_times()
            .iter()
            .map(|&t| video.decode_at(&[t]).unwrap().remove(0))
            .collect()
    }

    #[test]
    fn threaded_decoding_gives_the_plain_frames() {
        for name in AV1_FIXTURES {
            let path = fixture(name);
            let plain = one_by_one(&path);
            let times = VideoFile::open(&path).unwrap().frame_times().to_vec();
            for (threads, frame_delay) in [(2, 0), (3, 3), (4, 1)] {
                let options = Av1Options {
                    threads,
                    frame_delay,
                };
                let all = Decoders::new(options).decode_at(&path, &times).unwrap();
                assert!(
                    all == plain,
                    "{name}: {threads} threads, delay {frame_delay}"
                );
            }
        }
    }

    #[test]
    fn decoding_ahead_gives_the_plain_frames_and_saves_the_seek() {
        for name in AV1_FIXTURES {
            let path = fixture(name);
            let plain = one_by_one(&path);
            let n = plain.len();
            // Forward by a frame, back, repeated, out of order within one request, the last.
            let windows: [Vec<usize>; 6] = [
                vec![0, 1, 2],
                vec![3, 4],
                vec![1, 2, 3, 4],
                vec![4, 3, 5],
                vec![n - 1],
                vec![n - 2, 0],
            ];
            for options in [
                Av1Options::default(),
                Av1Options {
                    threads: 2,
                    frame_delay: 2,
                },
            ] {
                let mut decoders = Decoders::new(options);
                for w in &windows {
                    let times: Vec<f64> = w.iter().map(|&i| plain_time(&path, i)).collect();
                    let frames = decoders.decode_at(&path, &times).unwrap();
                    let expected: Vec<&RgbImage> = w.iter().map(|&i| &plain[i]).collect();
                    assert!(frames.iter().eq(expected), "{name}: window {w:?}");
                }
            }
        }
        // 0–2, then 3–4 from where it stopped (a fresh decoder would seek back to 2).
        let path = fixture(AV1_FIXTURES[0]);
        let mut decoders = Decoders::new(Av1Options::default());
        for w in [[0, 1, 2].as_slice(), &[3, 4]] {
            let times: Vec<f64> = w.iter().map(|&i| plain_time(&path, i)).collect();
            decoders.decode_at(&path, &times).unwrap();
        }
        let sent = decoders.open[0].1.as_ref().map(|s| s.sent);
        assert_eq!(sent, Some(5));
    }

    fn plain_time(path: &Path, i: usize) -> f64 {
        VideoFile::open(path).unwrap().frame_times()[i]
    }
}
