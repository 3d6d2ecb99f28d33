//! Pictures for people: named curves in a panel ([`plot_curves`]), 3D paths as top and side
//! views ([`plot_paths`]), tiles in a labelled grid ([`contact_sheet`]), written as PNG
//! ([`write_png`]). It owns layout, axes, ticks, legends, a 5×7 bitmap font and the PNG
//! encoding; the caller owns the meaning: the trainer picks which `metrics.jsonl` keys are
//! losses, `stpi-infer` names its paths, `stpi-data preview` writes the sheet's text. It must
//! not depend on any other stpi crate, nor know what any of them plots; and the data library
//! must not need it (only the `stpi-data` binary draws).
//!
//! # Why a hand-written canvas and not `plotters`
//!
//! Measured on 2026-12-18 against `plotters` 0.3.7, the newest on crates.io and the most used
//! Rust crate for plots as bitmaps. Both sides drew the same 300-step, 5-loss log-y plot and
//! encoded it with the same `png` 0.18, so only the drawing differs (`cargo build -j1`, the
//! workspace's dev profile, on a 2-core machine that other builds kept at a load of about 9, so
//! the CPU seconds are the steadier numbers):
//!
//! - *build*: this crate compiles in 2.7 s CPU (6.6 s wall) and its two dependencies, `png` and
//!   `thiserror`, are in the workspace already: it adds no crate. `plotters` with
//!   `default-features = false` and only `bitmap_backend`, `line_series` and `ab_glyph` adds 7
//!   (plotters, plotters-backend, plotters-bitmap, ab_glyph, ab_glyph_rasterizer,
//!   owned_ttf_parser, ttf-parser); a clean build of the scratch crate took 28.2 s CPU (81 s
//!   wall) against 16.0 s (42 s) with this canvas, and rebuilding just ab_glyph's four crates,
//!   plotters and the scratch crate 12.7 s CPU (34 s). Its `ttf` feature instead: 46.1 s CPU
//!   (2 min 17 s), 46 crates, and C: freetype-sys and yeslogic-fontconfig-sys, so every binary
//!   would link `libfreetype.so.6` and `libfontconfig.so.1` and every build machine need their
//!   `-dev` packages.
//! - *text*: `plotters` has no font of its own. With neither font feature it panics ("The font
//!   implementation is unable to draw text") at the first caption or tick label; `ab_glyph`
//!   finds no system fonts, so a TTF must be registered at run time: DejaVuSans.ttf is 760 KB
//!   to commit, or a system path to depend on. The 5×7 bitmap font here needs neither.
//! - *picture* (`docs/plots/plot-canvas.png`, 11 KB, and `docs/plots/plot-plotters.png`, 36 KB,
//!   looked at side by side and at 4× zoom): plotters' text is antialiased and proportional,
//!   plainly the nicer of the two; its 1-pixel lines are Wu-antialiased but look much like
//!   Bresenham's at this size. Its defaults needed work that this crate already does: x ticks
//!   read "50.0", the lowest decade of a given log range went unlabelled, every log step drew
//!   a minor grid line, and the legend sat inside the panel over the curves. The canvas's text
//!   is coarse but legible at 1:1, and its picture has exactly 8 colours (plotters': 799), which
//!   is what lets tests find a series by counting its colour's pixels.
//!
//! For debugging pictures, nicer glyphs do not pay for seven more crates, a font file and a
//! panic path, so the canvas stays; a proportional font is the first thing to revisit if these
//! plots ever go into a paper.
//!
//! # Modules
//!
//! `axis` (ranges and round-number ticks), `curves` (the panels), `sheet` (contact sheets),
//! `canvas` and `font` (the pixels and the text they are drawn with), `image` ([`Image`] and
//! its PNG encoding).

mod axis;
mod canvas;
mod curves;
mod error;
mod font;
mod image;
mod sheet;

pub use curves::{Path3, Scale, Series, plot_curves, plot_paths};
pub use error::PlotError;
pub use image::{Image, write_png};
pub use sheet::contact_sheet;
