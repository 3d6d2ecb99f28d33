//! Decoding of still images (JPEG/PNG bytes or files) into plain pixel buffers.

use std::path::Path;

use crate::episode::FrameSource;
use crate::error::{DataError, Location, Result, read_file};
use crate::video::{Av1Options, Decoders, Gray16Image};

/// 8-bit RGB, row-major, `data.len() == width * height * 3`.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Decoded pixels before conversion: 8-bit interleaved with 1–4 channels, or 16-bit luma.
enum Pixels {
    U8 { channels: usize, data: Vec<u8> },
    Luma16(Vec<u16>),
}

struct Decoded {
    width: u32,
    height: u32,
    pixels: Pixels,
}

// `png` and `zune-jpeg` directly rather than the `image` crate: `image` 0.25 always builds a
// colour-management stack (moxcms) that these plain sRGB frames never use.
fn decode(at: &Location, bytes: &[u8]) -> Result<Decoded> {
    if bytes.starts_with(b"\x89PNG") {
        decode_png(bytes).map_err(|e| DataError::malformed(at.clone(), "PNG", e))
    } else if bytes.starts_with(&[0xff, 0xd8]) {
        decode_jpeg(bytes).map_err(|e| DataError::malformed(at.clone(), "JPEG", e))
    } else {
        Err(DataError::malformed(
            at.clone(),
            "image",
            format!(
                "neither PNG nor JPEG (starts with {:02x?})",
                &bytes[..bytes.len().min(4)]
            ),
        ))
    }
}

fn decode_png(bytes: &[u8]) -> std::result::Result<Decoded, String> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    // Palette → RGB, low bit depths → 8 bits, tRNS → alpha; 16 bits stay 16.
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
    let size = reader.output_buffer_size().ok_or("image too large")?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    buf.truncate(info.buffer_size());
    let channels = info.color_type.samples();
    let pixels = match (info.bit_depth, info.color_type) {
        (png::BitDepth::Sixteen, png::ColorType::Grayscale) => Pixels::Luma16(
            buf.chunks_exact(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]]))
                .collect(),
        ),
        // Other 16-bit images are colour: keep the high byte of each sample.
        (png::BitDepth::Sixteen, _) => Pixels::U8 {
            channels,
            data: buf.chunks_exact(2).map(|b| b[0]).collect(),
        },
        _ => Pixels::U8 {
            channels,
            data: buf,
        },
    };
    Ok(Decoded {
        width: info.width,
        height: info.height,
        pixels,
    })
}

fn decode_jpeg(bytes: &[u8]) -> std::result::Result<Decoded, String> {
    let options = zune_jpeg::zune_core::options::DecoderOptions::default()
        .jpeg_set_out_colorspace(zune_jpeg::zune_core::colorspace::ColorSpace::RGB);
    let mut decoder =
        zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(bytes), options);
    let data = decoder.decode().map_err(|e| e.to_string())?;
    let info = decoder.info().ok_or("no image header")?;
    Ok(Decoded {
        width: u32::from(info.width),
        height: u32::from(info.height),
        pixels: Pixels::U8 { channels: 3, data },
    })
}

pub fn decode_rgb(at: &Location, bytes: &[u8]) -> Result<RgbImage> {
    let d = decode(at, bytes)?;
    let data = match d.pixels {
        Pixels::U8 { channels: 3, data } => data,
        // Grey (+alpha) is replicated, alpha is dropped: the model sees RGB only.
        Pixels::U8 { channels, data } => data
            .chunks_exact(channels.max(1))
            .flat_map(|p| match channels {
                1 | 2 => [p[0], p[0], p[0]],
                _ => [p[0], p[1], p[2]],
            })
            .collect(),
        Pixels::Luma16(v) => v.iter().flat_map(|&l| [(l >> 8) as u8; 3]).collect(),
    };
    Ok(RgbImage {
        width: d.width,
        height: d.height,
        data,
    })
}

/// A single-channel 16-bit PNG (depth). An 8-bit image here is almost certainly a colour frame
/// given by mistake, so it is an error rather than a silently wrong depth.
pub fn decode_gray16(at: &Location, bytes: &[u8]) -> Result<Gray16Image> {
    let d = decode(at, bytes)?;
    match d.pixels {
        Pixels::Luma16(data) => Ok(Gray16Image {
            width: d.width,
            height: d.height,
            data,
        }),
        Pixels::U8 { channels, .. } => Err(DataError::invalid(
            at.clone(),
            "a 16-bit single-channel depth PNG",
            format!("8-bit image with {channels} channel(s)"),
        )),
    }
}

/// Decodes frames `indices` of a view, in the order asked. Video frames are decoded in one
/// pass over the file, which is why this takes all of a sample's frames at once.
pub fn frames_rgb(source: &FrameSource, at: &Location, indices: &[usize]) -> Result<Vec<RgbImage>> {
    frames_rgb_from(
        source,
        at,
        indices,
        &mut Decoders::new(Av1Options::default()),
    )
}

/// [`frames_rgb`], with video files decoded through `decoders`, which stay open for the next
/// call (the same frames, with less work when the next window follows this one).
pub fn frames_rgb_from(
    source: &FrameSource,
    at: &Location,
    indices: &[usize],
    decoders: &mut Decoders,
) -> Result<Vec<RgbImage>> {
    let missing = |i: usize| {
        DataError::invalid(
            at.clone().frame(i),
            format!("a frame below {}", source.len()),
            i.to_string(),
        )
    };
    match source {
        FrameSource::Encoded(frames) => indices
            .iter()
            .map(|&i| {
                decode_rgb(
                    &at.clone().frame(i),
                    frames.get(i).ok_or_else(|| missing(i))?,
                )
            })
            .collect(),
        FrameSource::Files(files) => indices
            .iter()
            .map(|&i| {
                let path: &Path = files.get(i).ok_or_else(|| missing(i))?;
                decode_rgb(&Location::at(path), &read_file(path)?)
            })
            .collect(),
        FrameSource::Video { path, times } => {
            let wanted = indices
                .iter()
                .map(|&i| times.get(i).copied().ok_or_else(|| missing(i)))
                .collect::<Result<Vec<f64>>>()?;
            decoders.decode_at(path, &wanted)
        }
    }
}

/// A PNG of `data` (big-endian samples for 16 bits), for tests here and in `depth`.
#[cfg(test)]
pub(crate) fn encode_png(
    w: u32,
    h: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Vec<u8> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, w, h);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let mut writer = encoder.write_header().expect("header");
    writer.write_image_data(data).expect("encode");
    writer.finish().expect("finish");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_png_is_not_depth_and_garbage_is_not_an_image() {
        let rgb = encode_png(1, 1, png::ColorType::Rgb, png::BitDepth::Eight, &[1, 2, 3]);
        let e = decode_gray16(&Location::at("c.png"), &rgb).unwrap_err();
        assert!(
            e.to_string()
                .contains("expected a 16-bit single-channel depth PNG"),
            "{e}"
        );
        assert_eq!(
            decode_rgb(&Location::at("c.png"), &rgb).unwrap().data,
            [1, 2, 3]
        );
        let grey = encode_png(
            2,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &[7, 9],
        );
        assert_eq!(
            decode_rgb(&Location::at("g.png"), &grey).unwrap().data,
            [7, 7, 7, 9, 9, 9]
        );
        let e = decode_rgb(&Location::at("x.jpg").frame(3), b"not an image").unwrap_err();
        assert!(
            e.to_string().starts_with("x.jpg, frame 3: malformed image"),
            "{e}"
        );
        let e = decode_rgb(&Location::at("x.jpg"), &[0xff, 0xd8, 0, 1]).unwrap_err();
        assert!(e.to_string().starts_with("x.jpg: malformed JPEG"), "{e}");
    }
}
