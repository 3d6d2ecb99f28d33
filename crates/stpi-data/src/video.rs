//! Frames of LeRobot MP4 videos, AV1 only, in pure Rust: `re_mp4` finds each sample's bytes and
//! time, `rav1d` (a Rust port of dav1d, used through its dav1d-style API) decodes them.
//!
//! To get the frame at time t, the nearest sample must lie within LeRobot's tolerance of t; it
//! is decoded starting from the sync sample before it (LeRobot encodes with a keyframe every
//! 2 frames, so seeking is cheap). Other codecs (H.264, HEVC) are reported as unsupported with
//! the way out: re-encode to AV1.

use std::path::{Path, PathBuf};
use std::ptr::NonNull;

use rav1d::include::dav1d::data::Dav1dData;
use rav1d::include::dav1d::dav1d::{Dav1dContext, Dav1dSettings};
use rav1d::include::dav1d::headers::DAV1D_PIXEL_LAYOUT_I420;
use rav1d::include::dav1d::picture::Dav1dPicture;
use rav1d::src::lib as dav1d;

use crate::error::{DataError, Location, Result, read_file};
use crate::image_io::RgbImage;

/// LeRobot's `tolerance_s`: how far a frame's presentation time may be from the query.
pub const TOLERANCE_S: f64 = 1e-4;

const EAGAIN: i32 = -11;

/// One MP4 file's video track, demuxed.
pub struct VideoFile {
    pub path: PathBuf,
    bytes: Vec<u8>,
    /// (byte range, presentation time in seconds, is sync) in decode order.
    samples: Vec<(std::ops::Range<usize>, f64, bool)>,
    pub width: u32,
    pub height: u32,
}

fn catch<T>(at: &Location, what: &'static str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    // The demuxer and decoder parse untrusted bytes; a bug in them must not take the loader
    // down with a panic.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Err(DataError::malformed(
            at.clone(),
            what,
            "the parser panicked on this input",
        ))
    })
}

impl VideoFile {
    pub fn open(path: &Path) -> Result<Self> {
        let at = Location::at(path);
        let bytes = read_file(path)?;
        let (samples, width, height) = catch(&at, "MP4", || {
            let mp4 = re_mp4::Mp4::read_bytes(&bytes)
                .map_err(|e| DataError::malformed(at.clone(), "MP4", e))?;
            let track = mp4
                .tracks()
                .values()
                .find(|t| t.kind == Some(re_mp4::TrackKind::Video))
                .ok_or_else(|| DataError::invalid(at.clone(), "a video track", "none"))?;
            let codec = track.codec_string(&mp4).unwrap_or_else(|| "unknown".into());
            if !codec.starts_with("av01") {
                return Err(DataError::Unsupported {
                    at: Box::new(at.clone().field("codec")),
                    what: format!("video codec {codec:?}"),
                    hint: " (only AV1, LeRobot's default, is decoded; re-encode with \
                           `ffmpeg -i in.mp4 -c:v libsvtav1 -pix_fmt yuv420p -g 2 -crf 30 out.mp4`)"
                        .into(),
                });
            }
            let samples = track
                .samples
                .iter()
                .map(|s| {
                    let range = s.byte_range();
                    if range.end > bytes.len() {
                        return Err(DataError::malformed(
                            at.clone(),
                            "MP4",
                            format!("sample {} lies past the end of the file", s.id),
                        ));
                    }
                    let t = s.composition_timestamp as f64 / s.timescale.max(1) as f64;
                    Ok((range, t, s.is_sync))
                })
                .collect::<Result<Vec<_>>>()?;
            Ok((samples, u32::from(track.width), u32::from(track.height)))
        })?;
        Ok(VideoFile {
            path: path.to_path_buf(),
            bytes,
            samples,
            width,
            height,
        })
    }

    /// The sample shown at time `t`, within [`TOLERANCE_S`].
    fn sample_at(&self, t: f64) -> Option<usize> {
        let i = self.samples.partition_point(|s| s.1 < t);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter(|&j| j < self.samples.len())
            .min_by(|&a, &b| {
                (self.samples[a].1 - t)
                    .abs()
                    .total_cmp(&(self.samples[b].1 - t).abs())
            })
            .filter(|&j| (self.samples[j].1 - t).abs() <= TOLERANCE_S)
    }

    /// Decodes the frames shown at `times` (seconds in this file), in the order asked.
    pub fn decode_at(&self, times: &[f64]) -> Result<Vec<RgbImage>> {
        let at = Location::at(&self.path);
        let mut wanted = Vec::with_capacity(times.len());
        for &t in times {
            let s = self.sample_at(t).ok_or_else(|| {
                DataError::invalid(
                    at.clone().field(format!("frame at {t:.4} s")),
                    format!("a frame within {TOLERANCE_S} s"),
                    format!(
                        "none ({} frames from {:.4} s to {:.4} s)",
                        self.samples.len(),
                        self.samples.first().map_or(0.0, |s| s.1),
                        self.samples.last().map_or(0.0, |s| s.1)
                    ),
                )
            })?;
            wanted.push(s);
        }
        let mut order: Vec<usize> = wanted.clone();
        order.sort_unstable();
        order.dedup();
        let decoded = catch(&at, "AV1 stream", || self.decode_samples(&order))?;
        Ok(wanted
            .iter()
            .map(|s| decoded[order.partition_point(|o| o < s)].clone())
            .collect())
    }

    /// Decodes the sorted, distinct sample indices `order`.
    fn decode_samples(&self, order: &[usize]) -> Result<Vec<RgbImage>> {
        let at = Location::at(&self.path);
        let mut decoder = Decoder::new(&at)?;
        let mut out = Vec::with_capacity(order.len());
        // `next`: the sample the decoder would take next, if it is mid-stream.
        let mut next: Option<usize> = None;
        for &target in order {
            let sync = (0..=target).rev().find(|&i| self.samples[i].2).unwrap_or(0);
            let start = match next {
                Some(n) if n <= target && sync <= n => n,
                _ => {
                    decoder.flush();
                    sync
                }
            };
            let mut picture = None;
            for i in start..=target {
                let frame_at = at.clone().frame(i);
                picture = decoder.decode(&frame_at, &self.bytes[self.samples[i].0.clone()])?;
            }
            next = Some(target + 1);
            out.push(picture.ok_or_else(|| {
                DataError::malformed(at.clone().frame(target), "AV1 stream", "no picture decoded")
            })?);
        }
        Ok(out)
    }
}

/// A rav1d context configured for one frame in, one frame out.
struct Decoder {
    ctx: Option<Dav1dContext>,
}

impl Decoder {
    fn new(at: &Location) -> Result<Self> {
        let mut settings = std::mem::MaybeUninit::<Dav1dSettings>::uninit();
        // SAFETY: dav1d_default_settings fully initialises the settings it is given.
        let mut settings = unsafe {
            dav1d::dav1d_default_settings(NonNull::new_unchecked(settings.as_mut_ptr()));
            settings.assume_init()
        };
        // Single-threaded without frame delay: each sample yields its picture at once, and the
        // loader's own threads give the parallelism.
        settings.n_threads = 1;
        settings.max_frame_delay = 1;
        let mut ctx: Option<Dav1dContext> = None;
        // SAFETY: both pointers come from live locals.
        let r = unsafe {
            dav1d::dav1d_open(
                Some(NonNull::from(&mut ctx)),
                Some(NonNull::from(&mut settings)),
            )
        };
        match (r.0, ctx) {
            (0, Some(_)) => Ok(Decoder { ctx }),
            (code, _) => Err(DataError::malformed(
                at.clone(),
                "AV1 decoder",
                format!("could not start (error {code})"),
            )),
        }
    }

    fn flush(&mut self) {
        if let Some(ctx) = self.ctx {
            // SAFETY: `ctx` came from dav1d_open and is closed only in Drop.
            unsafe { dav1d::dav1d_flush(ctx) };
        }
    }

    /// Feeds one sample and returns the picture it completes, if any.
    fn decode(&mut self, at: &Location, sample: &[u8]) -> Result<Option<RgbImage>> {
        let bad = |what: String| DataError::malformed(at.clone(), "AV1 stream", what);
        let mut data = Dav1dData::default();
        // SAFETY: dav1d_data_create allocates `sample.len()` bytes owned by `data`, which we
        // fill before handing it to the decoder; send_data consumes or keeps the reference.
        unsafe {
            let buf = dav1d::dav1d_data_create(Some(NonNull::from(&mut data)), sample.len());
            if buf.is_null() {
                return Err(bad("could not allocate the sample buffer".into()));
            }
            std::ptr::copy_nonoverlapping(sample.as_ptr(), buf, sample.len());
        }
        let mut picture = None;
        loop {
            // SAFETY: ctx is open; `data` is a valid Dav1dData.
            let r = unsafe { dav1d::dav1d_send_data(self.ctx, Some(NonNull::from(&mut data))) };
            match r.0 {
                // Success consumes the whole sample.
                0 => break,
                EAGAIN => {
                    // The decoder is full: take a picture out, then send the rest. No picture
                    // either would loop forever.
                    match self.picture(at)? {
                        Some(p) => picture = Some(p),
                        None => {
                            // SAFETY: `data` is ours to release.
                            unsafe { dav1d::dav1d_data_unref(Some(NonNull::from(&mut data))) };
                            return Err(
                                bad("decoder neither takes data nor gives pictures".into()),
                            );
                        }
                    }
                }
                code => {
                    // SAFETY: `data` is ours to release.
                    unsafe { dav1d::dav1d_data_unref(Some(NonNull::from(&mut data))) };
                    return Err(bad(format!("decoder error {code}")));
                }
            }
        }
        while let Some(p) = self.picture(at)? {
            picture = Some(p);
        }
        Ok(picture)
    }

    fn picture(&mut self, at: &Location) -> Result<Option<RgbImage>> {
        let mut pic = Dav1dPicture::default();
        // SAFETY: ctx is open; `pic` is a valid out-parameter.
        let r = unsafe { dav1d::dav1d_get_picture(self.ctx, Some(NonNull::from(&mut pic))) };
        match r.0 {
            0 => {
                let image = picture_to_rgb(at, &pic);
                // SAFETY: `pic` holds a reference from get_picture that we release once.
                unsafe { dav1d::dav1d_picture_unref(Some(NonNull::from(&mut pic))) };
                image.map(Some)
            }
            EAGAIN => Ok(None),
            code => Err(DataError::malformed(
                at.clone(),
                "AV1 stream",
                format!("decoder error {code}"),
            )),
        }
    }
}

impl Drop for Decoder {
    fn drop(&mut self) {
        // SAFETY: closes the context opened in `new`, once.
        unsafe { dav1d::dav1d_close(Some(NonNull::from(&mut self.ctx))) };
    }
}

/// 8-bit 4:2:0 YUV (LeRobot's `yuv420p`) to RGB with BT.601 limited-range coefficients, what
/// ffmpeg assumes for streams without colour metadata, as LeRobot's are.
fn picture_to_rgb(at: &Location, pic: &Dav1dPicture) -> Result<RgbImage> {
    let (w, h) = (pic.p.w, pic.p.h);
    if pic.p.bpc != 8 || pic.p.layout != DAV1D_PIXEL_LAYOUT_I420 {
        return Err(DataError::Unsupported {
            at: Box::new(at.clone()),
            what: format!(
                "AV1 pictures of {} bits in layout {}",
                pic.p.bpc, pic.p.layout
            ),
            hint: " (LeRobot writes 8-bit yuv420p)".into(),
        });
    }
    let [Some(y), Some(u), Some(v)] = pic.data else {
        return Err(DataError::malformed(
            at.clone(),
            "AV1 stream",
            "picture without planes",
        ));
    };
    let (w, h) = (
        usize::try_from(w).unwrap_or(0),
        usize::try_from(h).unwrap_or(0),
    );
    let (ys, cs) = (pic.stride[0].unsigned_abs(), pic.stride[1].unsigned_abs());
    let ch = h.div_ceil(2);
    // SAFETY: dav1d guarantees each plane holds `stride * rows` bytes for the picture's size.
    let (y, u, v) = unsafe {
        (
            std::slice::from_raw_parts(y.as_ptr() as *const u8, ys * h),
            std::slice::from_raw_parts(u.as_ptr() as *const u8, cs * ch),
            std::slice::from_raw_parts(v.as_ptr() as *const u8, cs * ch),
        )
    };
    let mut data = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        for col in 0..w {
            let yv = (i32::from(y[row * ys + col]) - 16) * 298;
            let c = (row / 2) * cs + col / 2;
            let (ud, vd) = (i32::from(u[c]) - 128, i32::from(v[c]) - 128);
            let px = |x: i32| ((x + 128) >> 8).clamp(0, 255) as u8;
            data.push(px(yv + 409 * vd));
            data.push(px(yv - 100 * ud - 208 * vd));
            data.push(px(yv + 516 * ud));
        }
    }
    Ok(RgbImage {
        width: w as u32,
        height: h as u32,
        data,
    })
}
