//! `stpi-data preview`: one sample as a person should see it, gathered for a contact sheet. Rows
//! are the window frames oldest → current, columns the views; each tile is the frame after the
//! loader's letterbox resize (SPEC §3.2), and the text names the sample, its instruction and its
//! current sub-task. The `stpi-data` binary lays it out and writes the PNG with `stpi-plot`;
//! this library only decides what the sheet shows.

use crate::error::{Location, Result};
use crate::image_io::{RgbImage, frames_rgb};
use crate::preprocess::resize_with_pad;
use crate::sample::{Sample, SampleConfig};
use crate::source::SampleSource;

/// What a contact sheet of one sample shows.
#[derive(Debug, Clone, PartialEq)]
pub struct Preview {
    /// Paragraphs for the header: episode, frame and window; instruction; current sub-task;
    /// one per view naming it.
    pub text: Vec<String>,
    /// A label per window frame, oldest first: its offset from the current frame ("t-3" … "t").
    pub rows: Vec<String>,
    /// `tiles[v][i]`: window frame i of view v, letterboxed to `tile`² pixels.
    pub tiles: Vec<Vec<RgbImage>>,
}

impl Preview {
    /// Sample `index` of `source`, with `views` views at most and `tile`² tiles.
    pub fn load(
        source: &dyn SampleSource,
        index: usize,
        config: &SampleConfig,
        views: usize,
        tile: u32,
    ) -> Result<Self> {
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
        Ok(Preview::new(&sample, &names, &frames, tile))
    }

    /// A sample already decoded: `frames[v][i]` is window frame i of view v.
    pub fn new(
        sample: &Sample,
        view_names: &[String],
        frames: &[Vec<RgbImage>],
        tile: u32,
    ) -> Self {
        let current = sample
            .prompts
            .first()
            .filter(|p| p.valid)
            .map_or("(none)", |p| p.description.as_str());
        let mut text = vec![
            format!(
                "episode {}  frame {}  window {:?}",
                sample.episode, sample.frame, sample.window_frames
            ),
            format!("instruction: {}", sample.instruction),
            format!("sub-task: {current}"),
        ];
        for (v, name) in view_names.iter().enumerate() {
            text.push(format!("view {v}: {name}"));
        }
        let count = sample.window_frames.len();
        let rows = (0..count)
            .map(|r| match count - 1 - r {
                0 => "t".to_string(),
                o => format!("t-{o}"),
            })
            .collect();
        let tiles = frames
            .iter()
            .map(|view| view.iter().map(|img| letterboxed(img, tile)).collect())
            .collect();
        Preview { text, rows, tiles }
    }
}

/// `img` as the loader resizes it, back in 8-bit RGB.
fn letterboxed(img: &RgbImage, size: u32) -> RgbImage {
    let chw = resize_with_pad(img, size);
    let plane = (size * size) as usize;
    let data = (0..plane)
        .flat_map(|p| [0, 1, 2].map(|c| (chw[c * plane + p] * 255.0).round() as u8))
        .collect();
    RgbImage {
        width: size,
        height: size,
        data,
    }
}
