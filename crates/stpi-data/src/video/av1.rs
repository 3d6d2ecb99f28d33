//! AV1 in process: `rav1d` (a Rust port of dav1d, used through its dav1d-style API) decodes
//! the samples that [`VideoFile`] demuxed. A frame is decoded starting from the sync sample
//! before it; LeRobot encodes with a keyframe every 2 frames, so seeking is cheap.
//!
//! rav1d prints its diagnostics ("Error parsing frame header", …) to stderr unless it is given
//! a logger. Each decoder here gets one that keeps them, and they become part of the error of
//! the sample that caused them instead of stray lines beside the loader's output.

use std::ffi::{c_char, c_uint, c_void};
use std::ptr::NonNull;
use std::sync::Mutex;

use rav1d::include::dav1d::data::Dav1dData;
use rav1d::include::dav1d::dav1d::{Dav1dContext, Dav1dLogger, Dav1dSettings};
use rav1d::include::dav1d::headers::DAV1D_PIXEL_LAYOUT_I420;
use rav1d::include::dav1d::picture::Dav1dPicture;
use rav1d::src::lib as dav1d;
use rav1d::src::send_sync_non_null::SendSyncNonNull;

use super::{Av1Options, VideoFile};
use crate::error::{DataError, Location, Result};
use crate::image_io::RgbImage;

const EAGAIN: i32 = -11;

/// Decodes the frames at presentation positions `shown`, in the order asked.
pub(super) fn decode(video: &VideoFile, shown: &[usize]) -> Result<Vec<RgbImage>> {
    Stream::new(video, Av1Options::default())?.decode(video, shown)
}

/// A decoder kept positioned in one file's stream, so that a later request for a frame after
/// the one it stopped at continues from there instead of seeking back to a sync sample.
pub(super) struct Stream {
    decoder: Decoder,
    /// The sample the decoder would take next, if it is mid-stream.
    next: Option<usize>,
    /// The sample whose picture the decoder gives out next: one sample, one shown frame.
    shown: usize,
    /// Samples sent to the decoder so far: the work that continuing saves shows here.
    pub(super) sent: usize,
}

impl Stream {
    pub(super) fn new(video: &VideoFile, options: Av1Options) -> Result<Self> {
        let at = video.at();
        // One sample, one shown frame, in presentation order: what SVT-AV1 writes into MP4.
        // A stream that reorders would need its pictures matched to samples by timestamp.
        if video.samples.windows(2).any(|w| w[1].time < w[0].time) {
            return Err(DataError::Unsupported {
                at: Box::new(at.field("codec")),
                what: "an AV1 track whose samples are not in presentation order".into(),
                hint: String::new(),
            });
        }
        Ok(Stream {
            decoder: Decoder::new(&at, options)?,
            next: None,
            shown: 0,
            sent: 0,
        })
    }

    /// Decodes the frames at presentation positions `shown` of `video` (the file this stream
    /// was made for), in the order asked.
    pub(super) fn decode(&mut self, video: &VideoFile, shown: &[usize]) -> Result<Vec<RgbImage>> {
        let mut order: Vec<usize> = shown.to_vec();
        order.sort_unstable();
        order.dedup();
        let decoded = self.decode_samples(video, &order)?;
        Ok(shown
            .iter()
            .map(|s| decoded[order.partition_point(|o| o < s)].clone())
            .collect())
    }

    /// Decodes the sorted, distinct sample indices `order`. A target is reached from the
    /// decoder's position when that is no further back than the target's sync sample, else
    /// from the sync sample: never more samples than a fresh decoder would take.
    fn decode_samples(&mut self, video: &VideoFile, order: &[usize]) -> Result<Vec<RgbImage>> {
        let at = video.at();
        let mut out: Vec<Option<RgbImage>> = vec![None; order.len()];
        for &target in order {
            let sync = (0..=target)
                .rev()
                .find(|&i| video.samples[i].sync)
                .unwrap_or(0);
            let start = match self.next {
                Some(n) if sync <= n && n <= target => n,
                _ => {
                    // Pictures still in flight may be earlier targets.
                    self.drain(&at, order, &mut out)?;
                    self.decoder.flush();
                    self.shown = sync;
                    sync
                }
            };
            // A failure leaves the decoder mid-way: the next request starts afresh.
            self.next = None;
            for i in start..=target {
                let bytes = video.sample_bytes(i)?;
                let frame_at = at.clone().frame(i);
                let shown = &mut self.shown;
                self.decoder.send(&frame_at, &bytes, &mut |pic| {
                    keep(&at, order, &mut out, shown, pic)
                })?;
                self.sent += 1;
            }
            self.next = Some(target + 1);
        }
        self.drain(&at, order, &mut out)?;
        out.into_iter()
            .zip(order)
            .map(|(picture, &i)| {
                picture.ok_or_else(|| {
                    DataError::malformed(at.clone().frame(i), "AV1 stream", "no picture decoded")
                })
            })
            .collect()
    }

    /// Takes out every picture still in flight (frame threading holds some back).
    fn drain(
        &mut self,
        at: &Location,
        order: &[usize],
        out: &mut [Option<RgbImage>],
    ) -> Result<()> {
        let shown = &mut self.shown;
        while self
            .decoder
            .receive(at, true, &mut |pic| keep(at, order, out, shown, pic))?
        {}
        Ok(())
    }
}

/// Picture `shown` has come out: converted if it is one of `order`, else only counted.
fn keep(
    at: &Location,
    order: &[usize],
    out: &mut [Option<RgbImage>],
    shown: &mut usize,
    pic: &Dav1dPicture,
) -> Result<()> {
    if let Ok(k) = order.binary_search(shown) {
        out[k] = Some(picture_to_rgb(&at.clone().frame(*shown), pic)?);
    }
    *shown += 1;
    Ok(())
}

/// The bytes a decoder has logged since it last took a sample.
type Log = Mutex<Vec<u8>>;

/// rav1d's logger is a printf-style C callback, but rav1d calls it only from its own
/// `fmt::Write` for `Dav1dLogger`: format "%c" and one byte, so a single fixed `c_uint` after
/// the format is all there is to read. Stable Rust cannot define a variadic function, so this
/// fixed-argument one is called through rav1d's variadic pointer type. That does what it says
/// only where the C ABI passes a variadic integer exactly like a fixed one, which
/// [`LOG_READABLE`] names; elsewhere the log is switched off instead of read.
unsafe extern "C" fn log_byte(
    cookie: Option<SendSyncNonNull<c_void>>,
    _format: *const c_char,
    byte: c_uint,
) {
    if let Some(cookie) = cookie {
        let cookie = cookie.cast::<Log>();
        // SAFETY: the cookie is the `Log` boxed in the `Decoder` whose context calls this, and
        // the box is dropped only after the context is closed.
        let log = unsafe { cookie.as_ref() };
        // A poisoned lock only means a panic elsewhere mid-push; a byte more or less of a
        // message is no reason to abort inside a C callback.
        log.lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(byte as u8);
    }
}

/// x86-64 (System V and Windows) and AArch64 outside Apple's platforms pass variadic integer
/// arguments in the registers fixed ones use; Apple's AArch64 puts them on the stack.
const LOG_READABLE: bool = cfg!(any(
    target_arch = "x86_64",
    all(target_arch = "aarch64", not(target_vendor = "apple"))
));

type LoggerCallback = unsafe extern "C" fn(Option<SendSyncNonNull<c_void>>, *const c_char, ...);
type FixedCallback = unsafe extern "C" fn(Option<SendSyncNonNull<c_void>>, *const c_char, c_uint);

fn logger(log: &Log) -> Dav1dLogger {
    let fixed: FixedCallback = log_byte;
    // SAFETY: see `log_byte`: only the cookie, the format and one integer are ever passed, and
    // only on targets where that call reaches `log_byte`'s parameters. Elsewhere `None` turns
    // logging off, which rav1d supports.
    unsafe {
        let callback = std::mem::transmute::<FixedCallback, LoggerCallback>(fixed);
        match LOG_READABLE {
            true => Dav1dLogger::new(Some(SendSyncNonNull::from_ref(log).cast()), Some(callback)),
            false => Dav1dLogger::new(None, None),
        }
    }
}

/// What is done with each picture the decoder gives out, in presentation order.
type Take<'a> = dyn FnMut(&Dav1dPicture) -> Result<()> + 'a;

/// A rav1d context.
struct Decoder {
    ctx: Option<Dav1dContext>,
    /// Declared after `ctx`, and boxed so that its address, the logger's cookie, stays put.
    log: Box<Log>,
}

impl Decoder {
    fn new(at: &Location, options: Av1Options) -> Result<Self> {
        let log = Box::new(Log::default());
        let mut settings = std::mem::MaybeUninit::<Dav1dSettings>::uninit();
        // SAFETY: dav1d_default_settings fully initialises the settings it is given.
        let mut settings = unsafe {
            dav1d::dav1d_default_settings(NonNull::new_unchecked(settings.as_mut_ptr()));
            settings.assume_init()
        };
        // rav1d reads 0 threads as one per core: the caller always decides here.
        settings.n_threads = options.threads.clamp(1, 256) as _;
        settings.max_frame_delay = options.frame_delay.min(256) as _;
        settings.logger = logger(&log);
        let mut ctx: Option<Dav1dContext> = None;
        // SAFETY: both pointers come from live locals.
        let r = unsafe {
            dav1d::dav1d_open(
                Some(NonNull::from(&mut ctx)),
                Some(NonNull::from(&mut settings)),
            )
        };
        match (r.0, ctx) {
            (0, Some(_)) => Ok(Decoder { ctx, log }),
            (code, _) => Err(DataError::malformed(
                at.clone(),
                "AV1 decoder",
                format!("could not start (error {code})"),
            )),
        }
    }

    /// What the decoder logged since the last call, as "; "-joined lines after a ": ", or
    /// nothing.
    fn take_log(&self) -> String {
        let bytes = std::mem::take(&mut *self.log.lock().unwrap_or_else(|p| p.into_inner()));
        let text = String::from_utf8_lossy(&bytes);
        let lines: Vec<&str> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        match lines.is_empty() {
            true => String::new(),
            false => format!(": {}", lines.join("; ")),
        }
    }

    /// Forgets the stream: in-flight pictures are dropped, the next sample must be a sync one.
    fn flush(&mut self) {
        if let Some(ctx) = self.ctx {
            // SAFETY: `ctx` came from dav1d_open and is closed only in Drop.
            unsafe { dav1d::dav1d_flush(ctx) };
        }
    }

    /// Feeds one sample; each picture that comes out meanwhile goes to `take`.
    fn send(&mut self, at: &Location, sample: &[u8], take: &mut Take<'_>) -> Result<()> {
        // Lines logged for earlier samples that decoded belong to none of this one's errors.
        self.take_log();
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
        let release = |data: &mut Dav1dData| {
            // SAFETY: `data` is ours to release; unref of an emptied `data` does nothing.
            unsafe { dav1d::dav1d_data_unref(Some(NonNull::from(data))) };
        };
        loop {
            // SAFETY: ctx is open; `data` is a valid Dav1dData.
            let r = unsafe { dav1d::dav1d_send_data(self.ctx, Some(NonNull::from(&mut data))) };
            match r.0 {
                // Success consumes the whole sample.
                0 => break,
                // The decoder is full: take a picture out, then send the rest. No picture
                // either would loop forever.
                EAGAIN => match self.receive(at, true, take) {
                    Ok(true) => {}
                    Ok(false) => {
                        release(&mut data);
                        return Err(bad("decoder neither takes data nor gives pictures".into()));
                    }
                    Err(e) => {
                        release(&mut data);
                        return Err(e);
                    }
                },
                code => {
                    release(&mut data);
                    return Err(bad(format!("decoder error {code}{}", self.take_log())));
                }
            }
        }
        // Without frame threading the picture is ready now; with it, this does not wait.
        self.receive(at, false, take).map(|_| ())
    }

    /// Takes out one picture if one is ready, or with `wait` the oldest one in flight (rav1d
    /// drains on a second call with no data sent in between). False when none came.
    fn receive(&mut self, at: &Location, wait: bool, take: &mut Take<'_>) -> Result<bool> {
        for _ in 0..=usize::from(wait) {
            let mut pic = Dav1dPicture::default();
            // SAFETY: ctx is open; `pic` is a valid out-parameter.
            let r = unsafe { dav1d::dav1d_get_picture(self.ctx, Some(NonNull::from(&mut pic))) };
            match r.0 {
                0 => {
                    let taken = take(&pic);
                    // SAFETY: `pic` holds a reference from get_picture that we release once.
                    unsafe { dav1d::dav1d_picture_unref(Some(NonNull::from(&mut pic))) };
                    return taken.map(|()| true);
                }
                EAGAIN => {}
                code => {
                    return Err(DataError::malformed(
                        at.clone(),
                        "AV1 stream",
                        format!("decoder error {code}{}", self.take_log()),
                    ));
                }
            }
        }
        Ok(false)
    }
}

impl Drop for Decoder {
    fn drop(&mut self) {
        // SAFETY: closes the context opened in `new`, once, before `log` is dropped.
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
    Ok(RgbImage {
        width: w as u32,
        height: h as u32,
        data: yuv420_to_rgb([y, u, v], (ys, cs), w, h),
    })
}

/// The conversion of [`picture_to_rgb`], on planes of `strides` (luma, chroma) bytes a row.
fn yuv420_to_rgb([y, u, v]: [&[u8]; 3], (ys, cs): (usize, usize), w: usize, h: usize) -> Vec<u8> {
    let mut data = vec![0u8; w * h * 3];
    let cw = w.div_ceil(2);
    // Row by row and two pixels per chroma sample, without indexing: the dev profile builds
    // this crate at opt-level 1, where bounds checks per pixel cost more than the decoding.
    for (row, out) in data.chunks_exact_mut((w * 3).max(1)).enumerate() {
        let luma = &y[row * ys..][..w];
        let c = (row / 2) * cs;
        let chroma = u[c..c + cw].iter().zip(&v[c..c + cw]);
        for ((px, luma), (&u, &v)) in out.chunks_mut(6).zip(luma.chunks(2)).zip(chroma) {
            let (ud, vd) = (i32::from(u) - 128, i32::from(v) - 128);
            let (r, g, b) = (409 * vd, -100 * ud - 208 * vd, 516 * ud);
            for (px, &l) in px.chunks_exact_mut(3).zip(luma) {
                let yv = (i32::from(l) - 16) * 298;
                px[0] = clip(yv + r);
                px[1] = clip(yv + g);
                px[2] = clip(yv + b);
            }
        }
    }
    data
}

/// A fixed-point (8 fractional bits) colour value, rounded and clipped to a byte.
#[inline(always)]
fn clip(x: i32) -> u8 {
    ((x + 128) >> 8).clamp(0, 255) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_is_bt601_limited_range_per_pixel() {
        // Odd sizes (a last column and row with chroma of their own) and strides past the width.
        let (w, h, ys, cs) = (7, 5, 9, 6);
        let mut seed = 7u32;
        let mut plane = |len: usize| -> Vec<u8> {
            (0..len)
                .map(|_| {
                    seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                    (seed >> 16) as u8
                })
                .collect()
        };
        let (y, u, v) = (plane(ys * h), plane(cs * 3), plane(cs * 3));
        let px = |x: i32| ((x + 128) >> 8).clamp(0, 255) as u8;
        let mut expected = Vec::new();
        for row in 0..h {
            for col in 0..w {
                let yv = (i32::from(y[row * ys + col]) - 16) * 298;
                let c = (row / 2) * cs + col / 2;
                let (ud, vd) = (i32::from(u[c]) - 128, i32::from(v[c]) - 128);
                expected.extend([
                    px(yv + 409 * vd),
                    px(yv - 100 * ud - 208 * vd),
                    px(yv + 516 * ud),
                ]);
            }
        }
        assert_eq!(yuv420_to_rgb([&y, &u, &v], (ys, cs), w, h), expected);
    }

    #[test]
    fn the_decoders_own_diagnostics_are_part_of_the_error() {
        let at = Location::at("v.mp4").frame(3);
        let mut decoder = Decoder::new(&at, Av1Options::default()).unwrap();
        // A sequence-header OBU (type 1, with a size field) of 2 bytes whose profile reads 7;
        // AV1 has profiles 0–2.
        let e = decoder
            .send(&at, &[0b0000_1010, 2, 0xff, 0xff], &mut |_| Ok(()))
            .unwrap_err()
            .to_string();
        let expected = match LOG_READABLE {
            true => {
                "v.mp4, frame 3: malformed AV1 stream: decoder error -22: Error parsing sequence \
                 header; Error parsing OBU data"
            }
            false => "v.mp4, frame 3: malformed AV1 stream: decoder error -22",
        };
        assert_eq!(e, expected);
    }
}
