//! `stpi-data preview`: one sample as a PNG contact sheet, so a person can see what the model
//! is shown. Rows are the window frames oldest → current, columns the views; each tile is the
//! frame after the loader's letterbox resize (SPEC §3.2), and a text header names the sample,
//! its instruction and its current sub-task.
//!
//! Text is drawn with the built-in 5×7 font of the crate's `canvas` module.

use std::path::Path;

use crate::canvas::{ADVANCE, Canvas, GLYPH_H, LINE};
use crate::error::{DataError, Location, Result};
use crate::image_io::{RgbImage, frames_rgb};
use crate::preprocess::resize_with_pad;
use crate::sample::{Sample, SampleConfig};
use crate::source::SampleSource;

/// Space around and between tiles, and around the text.
const GAP: usize = 4;
const TEXT: [u8; 3] = [255, 255, 255];
const BACKGROUND: [u8; 3] = [32, 32, 32];

/// Splits `text` into lines of at most `width` characters, at spaces where it can.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let width = width.max(1);
    let mut lines = Vec::new();
    for paragraph in text.split('\n') {
        let mut line = String::new();
        for word in paragraph.split(' ') {
            let mut word: Vec<char> = word.chars().collect();
            // Words longer than a line are cut into line-sized pieces.
            while word.len() > width {
                if !line.is_empty() {
                    lines.push(std::mem::take(&mut line));
                }
                lines.push(word.drain(..width).collect());
            }
            let used = line.chars().count();
            if used > 0 && used + 1 + word.len() > width {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.extend(word);
        }
        lines.push(line);
    }
    lines
}

/// Draws a CHW [0, 1] image of `size`² at (x, y).
fn draw_tile(canvas: &mut Canvas, x: usize, y: usize, chw: &[f32], size: usize) {
    let plane = size * size;
    for ty in 0..size {
        for tx in 0..size {
            let p = ty * size + tx;
            let rgb = [0, 1, 2].map(|c| (chw[c * plane + p] * 255.0).round() as u8);
            canvas.put(x + tx, y + ty, rgb);
        }
    }
}

/// Lays out the sheet for a sample already decoded: `frames[v][i]` is window frame i of view v.
/// The sheet is `GAP + label + V·(tile + GAP)` wide and `header + W·(tile + GAP)` high, where
/// the label column holds "t-2" style offsets and the header the wrapped text lines.
pub fn contact_sheet(
    sample: &Sample,
    view_names: &[String],
    frames: &[Vec<RgbImage>],
    tile: u32,
) -> RgbImage {
    let size = tile as usize;
    let rows = sample.window_frames.len();
    let label_w = 4 * ADVANCE + GAP;
    let cols = frames.len().max(1);
    let width = GAP + label_w + cols * (size + GAP);
    let chars = (width - 2 * GAP) / ADVANCE;
    let current = sample
        .prompts
        .first()
        .filter(|p| p.valid)
        .map_or("(none)", |p| p.description.as_str());
    let mut lines = wrap(
        &format!(
            "episode {}  frame {}  window {:?}",
            sample.episode, sample.frame, sample.window_frames
        ),
        chars,
    );
    lines.extend(wrap(&format!("instruction: {}", sample.instruction), chars));
    lines.extend(wrap(&format!("sub-task: {current}"), chars));
    for (v, name) in view_names.iter().enumerate() {
        lines.extend(wrap(&format!("view {v}: {name}"), chars));
    }
    let header = GAP + lines.len() * LINE + GAP;
    let height = header + rows * (size + GAP);
    let mut canvas = Canvas::new(width, height, BACKGROUND);
    for (i, line) in lines.iter().enumerate() {
        canvas.text(GAP, GAP + i * LINE, line, TEXT);
    }
    for r in 0..rows {
        let y = header + r * (size + GAP);
        let offset = rows - 1 - r;
        let label = match offset {
            0 => "t".to_string(),
            o => format!("t-{o}"),
        };
        canvas.text(
            GAP,
            y + (size / 2).saturating_sub(GLYPH_H / 2),
            &label,
            TEXT,
        );
        for (v, view) in frames.iter().enumerate() {
            if let Some(img) = view.get(r) {
                let x = GAP + label_w + v * (size + GAP);
                draw_tile(&mut canvas, x, y, &resize_with_pad(img, tile), size);
            }
        }
    }
    canvas.into_image()
}

/// Sample `index` of `source` as a contact sheet with `views` views at most.
pub fn render(
    source: &dyn SampleSource,
    index: usize,
    config: &SampleConfig,
    views: usize,
    tile: u32,
) -> Result<RgbImage> {
    let (sample, episode) = source.sample(index, config)?;
    let at = Location::at(&episode.source).episode(episode.key.clone());
    let mut names = Vec::new();
    let mut frames = Vec::new();
    for view in episode.views.iter().take(views) {
        names.push(view.name.clone());
        frames.push(frames_rgb(
            &view.frames,
            &at.clone().field(view.name.clone()),
            &sample.window_frames,
        )?);
    }
    Ok(contact_sheet(&sample, &names, &frames, tile))
}

/// Writes an 8-bit RGB PNG.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    let at = || Location::at(path);
    let file = std::fs::File::create(path).map_err(|e| DataError::io(at(), e))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), img.width, img.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let encode = |e: png::EncodingError| DataError::malformed(at(), "PNG output", e);
    let mut writer = encoder.write_header().map_err(encode)?;
    writer.write_image_data(&img.data).map_err(encode)?;
    writer.finish().map_err(encode)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_breaks_at_spaces_and_cuts_long_words() {
        assert_eq!(wrap("pick up the cup", 7), ["pick up", "the cup"]);
        assert_eq!(wrap("abcdefghij k", 4), ["abcd", "efgh", "ij k"]);
        assert_eq!(wrap("a\nb", 10), ["a", "b"]);
    }
}
