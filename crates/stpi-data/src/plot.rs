//! Loss curves as a PNG, written by the trainer at the end of a run so that a run can be judged
//! without a notebook: one panel, one colour per series, a legend, tick-labelled axes and an
//! optional log-y scale. [`plot_paths`] draws 3D paths (`stpi-infer`'s predicted and recorded
//! end-effector trajectories) as two such panels, top and side view. Drawn with the crate's
//! `canvas` module and written with [`write_png`].

use std::collections::BTreeMap;
use std::path::Path;

use crate::canvas::{ADVANCE, Canvas, GLYPH_H, LINE, text_width};
use crate::error::{DataError, Location, Result, read_text};
use crate::preview::write_png;

const WIDTH: usize = 800;
const HEIGHT: usize = 500;
/// Space around the text blocks and the panel.
const GAP: usize = 6;
/// Length of an axis tick mark.
const TICK: usize = 4;
const SWATCH_W: usize = 12;
/// Legend names are cut here so that a long key cannot squeeze the panel away.
const LEGEND_CHARS: usize = 28;
/// About this many ticks per axis; `nice_ticks` rounds the step to 1, 2 or 5 × 10ⁿ.
const TICKS: f64 = 6.0;
/// A log axis labels at most this many decades, so that their labels never overlap.
const MAX_DECADES: usize = 20;
const PAPER: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [0, 0, 0];
const GRID: [u8; 3] = [225, 225, 225];
/// Tableau 10: distinct from each other and from the grey grid; an 11th series reuses blue.
const PALETTE: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// Keys of a metrics line that are not losses: the x axis, and rates on other scales.
const NOT_LOSSES: [&str; 4] = ["step", "lr", "grad_norm", "samples_per_s"];

/// One curve: x is the step, y the value.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// A series as drawn: its plottable points (y already in axis units) and how many were not.
struct Kept<'a> {
    name: &'a str,
    points: Vec<(f64, f64)>,
    skipped: usize,
}

/// One axis: the value range it spans (in axis units, so log10 for a log axis) and its ticks.
struct Axis {
    lo: f64,
    hi: f64,
    ticks: Vec<(f64, String)>,
}

/// Plots `series` in one panel and writes it to `path` as an 800×500 PNG. Empty series
/// are left out; points with a non-finite coordinate, or y ≤ 0 when `log_y`, are skipped and
/// their count shown in the legend.
pub fn plot_curves(path: &Path, title: &str, series: &[Series], log_y: bool) -> Result<()> {
    let mut canvas = Canvas::new(WIDTH, HEIGHT, PAPER);
    let frame = Frame {
        x: 0,
        y: 0,
        width: WIDTH,
        height: HEIGHT,
    };
    draw_panel(&mut canvas, frame, title, "step", series, log_y, 0.0);
    write_png(path, &canvas.into_image())
}

/// One named 3D path (metres), e.g. an end-effector trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Path3 {
    pub name: String,
    pub points: Vec<[f64; 3]>,
}

/// 3D paths as two side-by-side projections, x–y (top view) and x–z (side view), each with
/// linear axes in metres (each spanning at least 2 cm), written to `path` as a 1600×516 PNG. Each path keeps its colour in
/// both panels; non-finite points are skipped as in [`plot_curves`].
pub fn plot_paths(path: &Path, title: &str, paths: &[Path3]) -> Result<()> {
    let band = GAP + LINE;
    let mut canvas = Canvas::new(2 * WIDTH, HEIGHT + band, PAPER);
    canvas.text(
        (2 * WIDTH).saturating_sub(text_width(title)) / 2,
        GAP,
        title,
        INK,
    );
    for (panel, (axis, name)) in [
        (1, "top view: y (m) against x (m)"),
        (2, "side view: z (m) against x (m)"),
    ]
    .into_iter()
    .enumerate()
    {
        let series: Vec<Series> = paths
            .iter()
            .map(|p| Series {
                name: p.name.clone(),
                points: p.points.iter().map(|q| (q[0], q[axis])).collect(),
            })
            .collect();
        let frame = Frame {
            x: panel * WIDTH,
            y: band,
            width: WIDTH,
            height: HEIGHT,
        };
        draw_panel(
            &mut canvas,
            frame,
            name,
            "x (m)",
            &series,
            false,
            MIN_PATH_SPAN,
        );
    }
    write_png(path, &canvas.into_image())
}

/// Path axes span at least this many metres, so that a path that barely moves is drawn as
/// barely moving rather than stretched across the panel.
const MIN_PATH_SPAN: f64 = 0.02;

/// Where a panel goes on the canvas: its top-left corner and size in pixels.
#[derive(Clone, Copy)]
struct Frame {
    x: usize,
    y: usize,
    width: usize,
    height: usize,
}

/// One panel in `frame`: title, grid, ticks, the curves and their legend on the right.
fn draw_panel(
    canvas: &mut Canvas,
    frame: Frame,
    title: &str,
    x_name: &str,
    series: &[Series],
    log_y: bool,
    min_span: f64,
) {
    let kept: Vec<Kept> = series
        .iter()
        .filter(|s| !s.points.is_empty())
        .map(|s| keep(s, log_y))
        .collect();
    let xs = || kept.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = || kept.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let x = at_least(linear_axis(xs(), 0.0), min_span);
    // Linear y gets a 5% margin so that a curve does not run along the frame; a log axis is
    // widened to whole decades anyway.
    let y = if log_y {
        log_axis(ys(), MAX_DECADES)
    } else {
        at_least(linear_axis(ys(), 0.05), min_span)
    };

    let legend: Vec<String> = kept.iter().map(legend_label).collect();
    let legend_chars = legend.iter().map(|l| l.chars().count()).max().unwrap_or(0);
    let y_label_chars = y
        .ticks
        .iter()
        .map(|t| t.1.chars().count())
        .max()
        .unwrap_or(0);
    let left = frame.x + GAP + y_label_chars * ADVANCE + GAP + TICK;
    let right = frame.x + frame.width - 1 - (GAP + SWATCH_W + GAP + legend_chars * ADVANCE + GAP);
    let top = frame.y + GAP + LINE + GAP;
    let bottom = frame.y + frame.height - 1 - (TICK + GAP + LINE + LINE + GAP);
    let px = |v: f64| left + scale(v, &x, right - left);
    let py = |v: f64| bottom - scale(v, &y, bottom - top);

    canvas.text(
        frame.x + (frame.width.saturating_sub(text_width(title))) / 2,
        frame.y + GAP,
        title,
        INK,
    );
    for (v, label) in &x.ticks {
        let at = px(*v);
        canvas.line((at, top), (at, bottom), GRID);
        canvas.line((at, bottom), (at, bottom + TICK), INK);
        let lx = at.saturating_sub(text_width(label) / 2);
        canvas.text(lx, bottom + TICK + GAP, label, INK);
    }
    for (v, label) in &y.ticks {
        let at = py(*v);
        canvas.line((left, at), (right, at), GRID);
        canvas.line((left - TICK, at), (left, at), INK);
        let lx = left - TICK - GAP - text_width(label);
        canvas.text(lx, at.saturating_sub(GLYPH_H / 2), label, INK);
    }
    let x_name_at = (left + right).saturating_sub(text_width(x_name)) / 2;
    canvas.text(x_name_at, bottom + TICK + GAP + LINE, x_name, INK);
    for (a, b) in [
        ((left, top), (right, top)),
        ((left, bottom), (right, bottom)),
        ((left, top), (left, bottom)),
        ((right, top), (right, bottom)),
    ] {
        canvas.line(a, b, INK);
    }

    for (i, (s, label)) in kept.iter().zip(&legend).enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let pixels: Vec<(usize, usize)> = s.points.iter().map(|&(a, b)| (px(a), py(b))).collect();
        for pair in pixels.windows(2) {
            canvas.line(pair[0], pair[1], colour);
        }
        // A lone point has no line to show it: mark it with a 3×3 dot.
        if let [(cx, cy)] = pixels[..] {
            canvas.fill(cx - 1, cy - 1, 3, 3, colour);
        }
        let row = top + GAP + i * LINE;
        canvas.fill(right + GAP, row, SWATCH_W, GLYPH_H, colour);
        canvas.text(right + GAP + SWATCH_W + GAP, row, label, INK);
    }
}

/// Reads a trainer `metrics.jsonl` (one JSON object per line, with a numeric `step`) and plots
/// every loss in it on a log-y axis: every numeric key but `step`, `lr`, `grad_norm`,
/// `samples_per_s` and the `time*` timings. Keys that are null on every line are left out;
/// series come in key order, so a loss keeps its colour from run to run.
pub fn plot_metrics(metrics_jsonl: &Path, out_png: &Path) -> Result<()> {
    let series = read_metrics(metrics_jsonl)?;
    let title = format!("losses: {}", metrics_jsonl.display());
    plot_curves(out_png, &title, &series, true)
}

fn read_metrics(path: &Path) -> Result<Vec<Series>> {
    let text = read_text(path)?;
    let mut curves: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (n, raw) in text.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        let at = || Location::at(path).line(n + 1);
        let serde_json::Value::Object(line) =
            serde_json::from_str(raw).map_err(|e| DataError::malformed(at(), "JSON", e))?
        else {
            return Err(DataError::invalid(at(), "a JSON object", raw));
        };
        let step = line.get("step").and_then(|v| v.as_f64()).ok_or_else(|| {
            let found = line.get("step").map_or("nothing".into(), |v| v.to_string());
            DataError::invalid(at().field("step"), "a number", found)
        })?;
        for (key, value) in &line {
            if NOT_LOSSES.contains(&key.as_str()) || key.starts_with("time") {
                continue;
            }
            // Null is how serde_json writes NaN, so it is a missing point, not a bad line.
            if let Some(v) = value.as_f64() {
                curves.entry(key.clone()).or_default().push((step, v));
            }
        }
    }
    Ok(curves
        .into_iter()
        .map(|(name, points)| Series { name, points })
        .collect())
}

fn keep(series: &Series, log_y: bool) -> Kept<'_> {
    let points: Vec<(f64, f64)> = series
        .points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
        .map(|&(x, y)| (x, if log_y { y.log10() } else { y }))
        .collect();
    Kept {
        name: &series.name,
        skipped: series.points.len() - points.len(),
        points,
    }
}

fn legend_label(s: &Kept) -> String {
    let name: String = s.name.chars().take(LEGEND_CHARS).collect();
    match s.skipped {
        0 => name,
        n => format!("{name} ({n} skipped)"),
    }
}

/// Pixels from the low end of an axis `span` pixels long to value `v`.
fn scale(v: f64, axis: &Axis, span: usize) -> usize {
    let t = ((v - axis.lo) / (axis.hi - axis.lo)).clamp(0.0, 1.0);
    (t * span as f64).round() as usize
}

/// The finite (min, max) of `values`, or `None` when there are none.
fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// A linear axis over `values` with `margin` × span added at each end. A constant series is
/// padded by 10% of its value (±1 around zero) so that it is drawn mid-panel, not collapsed.
fn linear_axis(values: impl Iterator<Item = f64>, margin: f64) -> Axis {
    let (mut lo, mut hi) = extent(values).unwrap_or((0.0, 1.0));
    if hi - lo <= f64::EPSILON * hi.abs().max(lo.abs()) {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        (lo, hi) = (lo - pad, hi + pad);
    }
    let pad = margin * (hi - lo);
    let (lo, hi) = (lo - pad, hi + pad);
    Axis {
        lo,
        hi,
        ticks: nice_ticks(lo, hi),
    }
}

/// `axis` widened about its centre to span at least `span`.
fn at_least(axis: Axis, span: f64) -> Axis {
    if axis.hi - axis.lo >= span {
        return axis;
    }
    let mid = (axis.lo + axis.hi) / 2.0;
    let (lo, hi) = (mid - span / 2.0, mid + span / 2.0);
    Axis {
        lo,
        hi,
        ticks: nice_ticks(lo, hi),
    }
}

/// A log axis over `values` (already log10), widened to whole decades so that it always shows
/// at least two power-of-ten ticks; at most `max_ticks` of them are labelled.
fn log_axis(values: impl Iterator<Item = f64>, max_ticks: usize) -> Axis {
    let (lo, hi) = extent(values).unwrap_or((0.0, 1.0));
    let (mut lo, mut hi) = (lo.floor(), hi.ceil());
    if lo == hi {
        (lo, hi) = (lo - 1.0, hi + 1.0);
    }
    let every = ((hi - lo) / max_ticks.max(1) as f64).ceil().max(1.0) as i64;
    let ticks = (lo as i64..=hi as i64)
        .filter(|e| e.rem_euclid(every) == 0)
        .map(|e| (e as f64, power_label(e)))
        .collect();
    Axis { lo, hi, ticks }
}

/// Ticks at the multiples of a 1, 2 or 5 × 10ⁿ step that lie in [lo, hi], about `TICKS` of them.
fn nice_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    let rough = (hi - lo) / TICKS;
    if !(rough.is_finite() && rough > 0.0) {
        return Vec::new();
    }
    let magnitude = 10f64.powf(rough.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= rough)
        .unwrap_or(10.0 * magnitude);
    // The slack keeps a tick that sits on an end (1e-5 / 5e-6 = 2.0000000000000004) in.
    let (first, last) = ((lo / step - 1e-9).ceil(), (hi / step + 1e-9).floor());
    // Values near f64's limits lose the step in rounding; a tick-less axis beats a long loop.
    if !(last - first).is_finite() || last - first > 4.0 * TICKS {
        return Vec::new();
    }
    (first as i64..=last as i64)
        .map(|k| {
            let v = k as f64 * step;
            (v, tick_label(v, step))
        })
        .collect()
}

/// `v` with as many digits as `step` needs, in e-notation when plain digits would be long.
fn tick_label(v: f64, step: f64) -> String {
    // The epsilon keeps log10(1e-5) = -5.000…01 from flooring to -6.
    let digit = |x: f64| (x.abs().log10() + 1e-9).floor() as i32;
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e6).contains(&step) {
        let precision = (digit(v) - digit(step)).max(0) as usize;
        format!("{v:.precision$e}")
    } else {
        let decimals = (-digit(step)).max(0) as usize;
        format!("{v:.decimals$}")
    }
}

/// 10^e as a label: plain digits from 0.01 to 1000, e-notation beyond.
fn power_label(e: i64) -> String {
    match e {
        -2..=3 => {
            let decimals = (-e).max(0) as usize;
            format!("{:.decimals$}", 10f64.powi(e as i32))
        }
        _ => format!("1e{e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// Decodes an 8-bit RGB PNG into (width, height, pixels).
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// Pixels of exactly `rgb`.
    fn count(pixels: &[u8], rgb: [u8; 3]) -> usize {
        pixels.chunks_exact(3).filter(|p| *p == rgb).count()
    }

    fn series(name: &str, points: &[(f64, f64)]) -> Series {
        Series {
            name: name.into(),
            points: points.to_vec(),
        }
    }

    #[test]
    fn curves_are_drawn_in_their_own_colours() {
        let path = scratch("curves.png");
        let falling: Vec<(f64, f64)> = (0..50)
            .map(|i| (i as f64, 2.0 / (1.0 + i as f64)))
            .collect();
        let curves = [
            series("empty", &[]),
            series("loss", &falling),
            series("flat", &[(0.0, 0.5), (49.0, 0.5)]),
            series("one", &[(10.0, 1.0)]),
        ];
        plot_curves(&path, "run 1", &curves, false).unwrap();
        let (w, h, pixels) = decode(&path);
        assert_eq!((w, h), (WIDTH as u32, HEIGHT as u32));
        // The empty series takes no colour: blue, orange and green go to the other three, and
        // each shows beyond its 12×7 legend swatch (the lone point as a 3×3 dot).
        let swatch = SWATCH_W * GLYPH_H;
        assert!(count(&pixels, PALETTE[0]) > swatch + 100);
        assert!(count(&pixels, PALETTE[1]) > swatch + 100);
        assert!(count(&pixels, PALETTE[2]) >= swatch + 9);
        assert_eq!(count(&pixels, PALETTE[3]), 0);
    }

    #[test]
    fn log_plot_skips_non_positive_and_non_finite_values() {
        let path = scratch("log.png");
        let points = [
            (0.0, 0.0),
            (1.0, -1.0),
            (2.0, f64::NAN),
            (3.0, f64::INFINITY),
            (f64::NAN, 1.0),
            (5.0, 1e-3),
            (6.0, 10.0),
        ];
        let curves = [series("loss", &points), series("dead", &[(0.0, 0.0)])];
        plot_curves(&path, "log", &curves, true).unwrap();
        let kept = keep(&curves[0], true);
        assert_eq!(kept.skipped, 5);
        assert_eq!(legend_label(&kept), "loss (5 skipped)");
        assert_eq!(decode(&path).0, WIDTH as u32);
    }

    #[test]
    fn ticks_are_round_numbers() {
        let labels = |t: Vec<(f64, String)>| t.into_iter().map(|t| t.1).collect::<Vec<_>>();
        assert_eq!(
            labels(nice_ticks(0.0, 1000.0)),
            ["0", "200", "400", "600", "800", "1000"]
        );
        assert_eq!(
            labels(nice_ticks(0.13, 0.61)),
            ["0.2", "0.3", "0.4", "0.5", "0.6"]
        );
        assert_eq!(
            labels(nice_ticks(1e-5, 3.1e-5)),
            ["1.0e-5", "1.5e-5", "2.0e-5", "2.5e-5", "3.0e-5"]
        );
        let log = log_axis([0.3f64.log10(), 40f64.log10()].into_iter(), 20);
        assert_eq!((log.lo, log.hi), (-1.0, 2.0));
        assert_eq!(labels(log.ticks), ["0.1", "1", "10", "100"]);
        // A constant series is padded, not a zero-height axis.
        let flat = linear_axis([2.0, 2.0].into_iter(), 0.0);
        assert!(flat.lo < 2.0 && flat.hi > 2.0);
        assert!(log_axis(std::iter::once(0.0), 20).lo < 0.0);
    }

    #[test]
    fn metrics_keep_losses_and_drop_rates_timings_and_all_null_keys() {
        let path = scratch("metrics.jsonl");
        std::fs::write(
            &path,
            concat!(
                r#"{"step": 1, "loss": 1.2, "lm": 0.9, "temporal": null, "lr": 1e-5, "grad_norm": 0.8, "samples_per_s": 12.0, "time_step_s": 0.3}"#,
                "\n\n",
                r#"{"step": 2, "loss": 1.0, "lm": null, "temporal": null, "stage": "pretrain"}"#,
                "\n",
            ),
        )
        .unwrap();
        let series = read_metrics(&path).unwrap();
        let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["lm", "loss"]);
        assert_eq!(series[1].points, [(1.0, 1.2), (2.0, 1.0)]);
        let png = scratch("metrics.png");
        plot_metrics(&path, &png).unwrap();
        assert_eq!(decode(&png).1, HEIGHT as u32);
    }

    #[test]
    fn a_malformed_metrics_line_names_file_and_line() {
        let path = scratch("bad.jsonl");
        std::fs::write(
            &path,
            "{\"step\": 1, \"loss\": 1.0}\n{\"step\": 2, \"loss\": \n",
        )
        .unwrap();
        let err = read_metrics(&path).unwrap_err().to_string();
        assert!(
            err.starts_with(&format!("{}, line 2: malformed JSON", path.display())),
            "{err}"
        );
        std::fs::write(&path, "{\"loss\": 1.0}\n").unwrap();
        let err = plot_metrics(&path, &scratch("bad.png"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 1, field `step`: expected a number"),
            "{err}"
        );
    }

    #[test]
    fn paths_are_drawn_in_both_projections_in_the_same_colour() {
        let path = scratch("paths.png");
        let line: Vec<[f64; 3]> = (0..20).map(|i| [0.01 * i as f64, 0.0, 0.5]).collect();
        let arc: Vec<[f64; 3]> = (0..20)
            .map(|i| {
                let a = i as f64 / 10.0;
                [0.1 * a.cos(), 0.1 * a.sin(), 0.5 + 0.02 * a]
            })
            .collect();
        let paths = [
            Path3 {
                name: "recorded".into(),
                points: line,
            },
            Path3 {
                name: "predicted".into(),
                points: arc,
            },
        ];
        plot_paths(&path, "episode 0", &paths).unwrap();
        let (w, h, pixels) = decode(&path);
        assert_eq!((w, h), (2 * WIDTH as u32, (HEIGHT + GAP + LINE) as u32));
        // Both colours show in each half, beyond their legend swatches.
        let half = |left: bool| -> Vec<u8> {
            pixels
                .chunks_exact(3 * w as usize)
                .flat_map(|row| {
                    let (a, b) = row.split_at(3 * WIDTH);
                    if left { a } else { b }.to_vec()
                })
                .collect()
        };
        for side in [true, false] {
            let part = half(side);
            assert!(count(&part, PALETTE[0]) > SWATCH_W * GLYPH_H + 50);
            assert!(count(&part, PALETTE[1]) > SWATCH_W * GLYPH_H + 50);
        }
    }

    #[test]
    fn an_unwritable_output_names_the_file() {
        let path = scratch("no-such-dir").join("x.png");
        let err = plot_curves(&path, "t", &[], false).unwrap_err().to_string();
        assert!(err.contains("no-such-dir"), "{err}");
    }
}
