//! Codecs other than AV1, through an `ffmpeg` executable: `STPI_FFMPEG` if set, else `ffmpeg`
//! on the `PATH`. A subprocess rather than linked libav* keeps the default build free of C
//! libraries and of bindgen, and works with whatever ffmpeg the system has (5.1 or newer).
//!
//! One call decodes the run of frames from the first to the last one wanted, in presentation
//! order: ffmpeg seeks to the keyframe before the run and drops the frames before its start
//! (`-ss` before `-i` is an accurate seek when decoding), and `-fps_mode passthrough` keeps it
//! from duplicating or dropping frames. The start is put halfway between two frames, so that
//! rounding in ffmpeg's time base cannot move it onto a neighbour.

use std::io::Read;
use std::process::{Child, Command, Stdio};

use super::VideoFile;
use crate::error::{DataError, Location, Result};

/// The pixel format ffmpeg is asked to write.
#[derive(Debug, Clone, Copy)]
pub(super) enum Output {
    Rgb24,
    /// 16-bit little-endian words holding 12-bit values: LeRobot's depth codes, unscaled.
    Gray12,
}

impl Output {
    fn pix_fmt(self) -> &'static str {
        match self {
            Output::Rgb24 => "rgb24",
            Output::Gray12 => "gray12le",
        }
    }

    fn bytes_per_pixel(self) -> usize {
        match self {
            Output::Rgb24 => 3,
            Output::Gray12 => 2,
        }
    }
}

/// The ffmpeg executable stpi runs: `STPI_FFMPEG`, or `ffmpeg` from the `PATH`.
pub fn ffmpeg_program() -> std::ffi::OsString {
    std::env::var_os("STPI_FFMPEG").unwrap_or_else(|| "ffmpeg".into())
}

/// Decodes the frames at presentation positions `shown`, in the order asked, as raw pixels.
pub(super) fn decode(video: &VideoFile, shown: &[usize], output: Output) -> Result<Vec<Vec<u8>>> {
    let (Some(&first), Some(&last)) = (shown.iter().min(), shown.iter().max()) else {
        return Ok(Vec::new());
    };
    let count = last - first + 1;
    let frame_bytes = video.width as usize * video.height as usize * output.bytes_per_pixel();
    let program = ffmpeg_program();
    let mut command = Command::new(&program);
    command.args(["-nostdin", "-hide_banner", "-loglevel", "error"]);
    if first > 0 {
        let start = (video.shown[first - 1] + video.shown[first]) / 2.0;
        command.args(["-ss", &format!("{start:.6}")]);
    }
    command
        .arg("-i")
        .arg(&video.path)
        .args(["-map", "0:v:0", "-frames:v", &count.to_string()])
        .args(["-fps_mode", "passthrough", "-f", "rawvideo"])
        .args(["-pix_fmt", output.pix_fmt(), "pipe:1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let at = video.at();
    let child = command
        .spawn()
        .map_err(|e| not_started(video, output, &program, &e))?;
    let (raw, stderr) = run(child, &at, frame_bytes * count)?;
    let message = stderr.trim();
    if raw.len() != frame_bytes * count {
        return Err(DataError::malformed(
            at,
            "video",
            format!(
                "ffmpeg gave {} bytes for frames {first}..={last} at {}×{}, expected {} \
                 ({count} frames){}",
                raw.len(),
                video.width,
                video.height,
                frame_bytes * count,
                if message.is_empty() {
                    String::new()
                } else {
                    format!(": {message}")
                }
            ),
        ));
    }
    Ok(shown
        .iter()
        .map(|&s| raw[(s - first) * frame_bytes..(s - first + 1) * frame_bytes].to_vec())
        .collect())
}

/// Why ffmpeg could not be started, and what to do instead.
fn not_started(
    video: &VideoFile,
    output: Output,
    program: &std::ffi::OsStr,
    e: &std::io::Error,
) -> DataError {
    let what = match output {
        Output::Rgb24 => format!("video codec {:?}", video.codec),
        Output::Gray12 => format!("depth video ({:?})", video.codec),
    };
    let found = if e.kind() == std::io::ErrorKind::NotFound {
        "was not found".to_string()
    } else {
        format!("could not be started ({e})")
    };
    DataError::Unsupported {
        at: Box::new(video.at().field("codec")),
        what,
        hint: format!(
            " without ffmpeg, and {program:?} {found}: install it (`apt install ffmpeg`) or \
             set STPI_FFMPEG to its path; or re-encode colour video to AV1, which stpi decodes \
             itself: `ffmpeg -i in.mp4 -c:v libsvtav1 -pix_fmt yuv420p -g 2 -crf 30 out.mp4`"
        ),
    }
}

/// Waits for ffmpeg: its stdout (about `expected` bytes) and its stderr, or its failure.
fn run(mut child: Child, at: &Location, expected: usize) -> Result<(Vec<u8>, String)> {
    // Both pipes are drained at once: a broken stream can make ffmpeg write an error per frame,
    // and a full stderr pipe would block it while we wait for stdout to end.
    let stderr_pipe = child.stderr.take();
    let errors = std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(mut s) = stderr_pipe {
            let _ = s.read_to_string(&mut text);
        }
        text
    });
    let mut raw = Vec::with_capacity(expected);
    let read = child.stdout.take().map(|mut s| s.read_to_end(&mut raw));
    let stderr = errors.join().unwrap_or_default();
    let status = child.wait().map_err(|e| DataError::io(at.clone(), e))?;
    if let Some(Err(e)) = read {
        return Err(DataError::io(at.clone(), e));
    }
    if !status.success() {
        return Err(DataError::malformed(
            at.clone(),
            "video",
            format!("ffmpeg failed ({status}): {}", stderr.trim()),
        ));
    }
    Ok((raw, stderr))
}
