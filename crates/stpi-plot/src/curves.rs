//! Curves in panels: [`plot_curves`] draws named series against one x axis, a colour each, with
//! a legend, tick-labelled axes and a linear or log y axis; [`plot_paths`] draws 3D paths as two
//! such panels, top and side view. The caller names the picture, the axes and the series;
//! nothing here knows what is plotted.

use crate::axis::{Axis, at_least, linear_axis, log_axis, scale};
use crate::canvas::Canvas;
use crate::font::{ADVANCE, GLYPH_H, LINE, text_width};
use crate::{Image, PlotError};

/// The size of one panel, and of a [`plot_curves`] picture.
const WIDTH: usize = 800;
const HEIGHT: usize = 500;
/// Space around the text blocks and the panel.
const GAP: usize = 6;
/// Length of an axis tick mark.
const TICK: usize = 4;
const SWATCH_W: usize = 12;
/// Legend names are cut here so that a long name cannot squeeze the panel away.
const LEGEND_CHARS: usize = 28;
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
/// Path axes span at least this many metres, so that a path that barely moves is drawn as
/// barely moving rather than stretched across the panel.
const MIN_PATH_SPAN: f64 = 0.02;

/// How the y axis maps values to height.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    Linear,
    /// Powers of ten; only y > 0 can be shown.
    Log,
}

/// One named curve of (x, y) points, drawn in the order given.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// One named 3D path in metres, e.g. an end-effector trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Path3 {
    pub name: String,
    pub points: Vec<[f64; 3]>,
}

/// `series` in one panel titled `title` over an x axis named `x_label`, as an 800×500 picture.
/// Empty series are left out (and take no colour); points with a non-finite coordinate, or
/// y ≤ 0 on a log axis, are skipped and their count shown in the legend. Refused when no point
/// at all is left.
pub fn plot_curves(
    title: &str,
    x_label: &str,
    series: &[Series],
    y_scale: Scale,
) -> Result<Image, PlotError> {
    let drawable = |&(x, y): &(f64, f64)| plottable(x, y, y_scale);
    if !series.iter().any(|s| s.points.iter().any(drawable)) {
        return Err(PlotError::NothingToPlot {
            title: title.into(),
            series: series.len(),
            log_y: y_scale == Scale::Log,
        });
    }
    let mut canvas = Canvas::new(WIDTH, HEIGHT, PAPER);
    let frame = Frame {
        x: 0,
        y: 0,
        width: WIDTH,
        height: HEIGHT,
    };
    let panel = Panel {
        title,
        x_label,
        series,
        y_scale,
        min_span: 0.0,
    };
    draw_panel(&mut canvas, frame, &panel);
    Ok(canvas.into_image())
}

/// 3D paths as two side-by-side projections, x–y (top view) and x–z (side view), each with
/// linear axes in metres spanning at least 2 cm, under `title`: a 1600×516 picture. Each path
/// keeps its colour in both panels; non-finite points are skipped as in [`plot_curves`].
/// Refused when no path has a finite point.
pub fn plot_paths(title: &str, paths: &[Path3]) -> Result<Image, PlotError> {
    if !paths
        .iter()
        .flat_map(|p| &p.points)
        .any(|q| q.iter().all(|v| v.is_finite()))
    {
        return Err(PlotError::NothingToPlot {
            title: title.into(),
            series: paths.len(),
            log_y: false,
        });
    }
    let band = GAP + LINE;
    let mut canvas = Canvas::new(2 * WIDTH, HEIGHT + band, PAPER);
    let title_at = (2 * WIDTH).saturating_sub(text_width(title)) / 2;
    canvas.text(title_at, GAP, title, INK);
    let views = [
        (1, "top view: y (m) against x (m)"),
        (2, "side view: z (m) against x (m)"),
    ];
    for (panel, (axis, name)) in views.into_iter().enumerate() {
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
        let panel = Panel {
            title: name,
            x_label: "x (m)",
            series: &series,
            y_scale: Scale::Linear,
            min_span: MIN_PATH_SPAN,
        };
        draw_panel(&mut canvas, frame, &panel);
    }
    Ok(canvas.into_image())
}

fn plottable(x: f64, y: f64, y_scale: Scale) -> bool {
    x.is_finite() && y.is_finite() && (y_scale == Scale::Linear || y > 0.0)
}

/// What one panel shows.
struct Panel<'a> {
    title: &'a str,
    x_label: &'a str,
    series: &'a [Series],
    y_scale: Scale,
    /// Both axes span at least this much.
    min_span: f64,
}

/// Where a panel goes on the canvas: its top-left corner and size in pixels.
#[derive(Clone, Copy)]
struct Frame {
    x: usize,
    y: usize,
    width: usize,
    height: usize,
}

/// A series as drawn: its plottable points (y already in axis units) and how many were not.
struct Kept<'a> {
    name: &'a str,
    points: Vec<(f64, f64)>,
    skipped: usize,
}

/// The axes of a panel and the pixel box (edges included) they span.
struct Plane {
    x: Axis,
    y: Axis,
    left: usize,
    right: usize,
    top: usize,
    bottom: usize,
}

impl Plane {
    fn px(&self, v: f64) -> usize {
        self.left + scale(v, &self.x, self.right - self.left)
    }

    fn py(&self, v: f64) -> usize {
        self.bottom - scale(v, &self.y, self.bottom - self.top)
    }
}

/// One panel in `frame`: title, grid, ticks, the curves and their legend on the right.
fn draw_panel(canvas: &mut Canvas, frame: Frame, panel: &Panel) {
    let kept: Vec<Kept> = panel
        .series
        .iter()
        .filter(|s| !s.points.is_empty())
        .map(|s| keep(s, panel.y_scale))
        .collect();
    let legend: Vec<String> = kept.iter().map(legend_label).collect();
    let plane = plane(frame, panel, &kept, &legend);
    let title_at = frame.x + (frame.width.saturating_sub(text_width(panel.title))) / 2;
    canvas.text(title_at, frame.y + GAP, panel.title, INK);
    draw_axes(canvas, &plane, panel.x_label);
    for (i, (s, label)) in kept.iter().zip(&legend).enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let pixels: Vec<(usize, usize)> = s
            .points
            .iter()
            .map(|&(a, b)| (plane.px(a), plane.py(b)))
            .collect();
        for pair in pixels.windows(2) {
            canvas.line(pair[0], pair[1], colour);
        }
        // A lone point has no line to show it: mark it with a 3×3 dot.
        if let [(cx, cy)] = pixels[..] {
            canvas.fill(cx - 1, cy - 1, 3, 3, colour);
        }
        let row = plane.top + GAP + i * LINE;
        canvas.fill(plane.right + GAP, row, SWATCH_W, GLYPH_H, colour);
        canvas.text(plane.right + GAP + SWATCH_W + GAP, row, label, INK);
    }
}

/// The axes over `kept`'s points, and the box left for them once the tick labels (left), the
/// legend (right), the title (top) and the x ticks and label (bottom) have their room.
fn plane(frame: Frame, panel: &Panel, kept: &[Kept], legend: &[String]) -> Plane {
    let xs = || kept.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = || kept.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let x = at_least(linear_axis(xs(), 0.0), panel.min_span);
    // Linear y gets a 5% margin so that a curve does not run along the frame; a log axis is
    // widened to whole decades anyway.
    let y = match panel.y_scale {
        Scale::Log => log_axis(ys(), MAX_DECADES),
        Scale::Linear => at_least(linear_axis(ys(), 0.05), panel.min_span),
    };
    let widest = |labels: &mut dyn Iterator<Item = &String>| {
        labels.map(|l| l.chars().count()).max().unwrap_or(0)
    };
    let legend_chars = widest(&mut legend.iter());
    let y_label_chars = widest(&mut y.ticks.iter().map(|t| &t.1));
    Plane {
        left: frame.x + GAP + y_label_chars * ADVANCE + GAP + TICK,
        right: frame.x + frame.width - 1 - (GAP + SWATCH_W + GAP + legend_chars * ADVANCE + GAP),
        top: frame.y + GAP + LINE + GAP,
        bottom: frame.y + frame.height - 1 - (TICK + GAP + LINE + LINE + GAP),
        x,
        y,
    }
}

/// Grid lines and labelled ticks on both axes, the x axis' name, and the frame.
fn draw_axes(canvas: &mut Canvas, plane: &Plane, x_label: &str) {
    let &Plane {
        left,
        right,
        top,
        bottom,
        ..
    } = plane;
    for (v, label) in &plane.x.ticks {
        let at = plane.px(*v);
        canvas.line((at, top), (at, bottom), GRID);
        canvas.line((at, bottom), (at, bottom + TICK), INK);
        let lx = at.saturating_sub(text_width(label) / 2);
        canvas.text(lx, bottom + TICK + GAP, label, INK);
    }
    for (v, label) in &plane.y.ticks {
        let at = plane.py(*v);
        canvas.line((left, at), (right, at), GRID);
        canvas.line((left - TICK, at), (left, at), INK);
        let lx = left - TICK - GAP - text_width(label);
        canvas.text(lx, at.saturating_sub(GLYPH_H / 2), label, INK);
    }
    let x_label_at = (left + right).saturating_sub(text_width(x_label)) / 2;
    canvas.text(x_label_at, bottom + TICK + GAP + LINE, x_label, INK);
    for (a, b) in [
        ((left, top), (right, top)),
        ((left, bottom), (right, bottom)),
        ((left, top), (left, bottom)),
        ((right, top), (right, bottom)),
    ] {
        canvas.line(a, b, INK);
    }
}

fn keep(series: &Series, y_scale: Scale) -> Kept<'_> {
    let log = y_scale == Scale::Log;
    let points: Vec<(f64, f64)> = series
        .points
        .iter()
        .filter(|&&(x, y)| plottable(x, y, y_scale))
        .map(|&(x, y)| (x, if log { y.log10() } else { y }))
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Pixels of exactly `rgb`.
    fn count(pixels: &[u8], rgb: [u8; 3]) -> usize {
        pixels.chunks_exact(3).filter(|p| *p == rgb).count()
    }

    fn px(image: &Image, (x, y): (usize, usize)) -> [u8; 3] {
        let o = (y * image.width as usize + x) * 3;
        [image.data[o], image.data[o + 1], image.data[o + 2]]
    }

    fn series(name: &str, points: &[(f64, f64)]) -> Series {
        Series {
            name: name.into(),
            points: points.to_vec(),
        }
    }

    #[test]
    fn curves_are_drawn_in_their_own_colours() {
        let falling: Vec<(f64, f64)> = (0..50)
            .map(|i| (i as f64, 2.0 / (1.0 + i as f64)))
            .collect();
        let curves = [
            series("empty", &[]),
            series("loss", &falling),
            series("flat", &[(0.0, 0.5), (49.0, 0.5)]),
            series("one", &[(10.0, 1.0)]),
        ];
        let image = plot_curves("run 1", "step", &curves, Scale::Linear).unwrap();
        assert_eq!((image.width, image.height), (WIDTH as u32, HEIGHT as u32));
        // The empty series takes no colour: blue, orange and green go to the other three, and
        // each shows beyond its 12×7 legend swatch (the lone point as a 3×3 dot).
        let swatch = SWATCH_W * GLYPH_H;
        assert!(count(&image.data, PALETTE[0]) > swatch + 100);
        assert!(count(&image.data, PALETTE[1]) > swatch + 100);
        assert!(count(&image.data, PALETTE[2]) >= swatch + 9);
        assert_eq!(count(&image.data, PALETTE[3]), 0);
    }

    #[test]
    fn a_line_passes_through_its_points() {
        let diagonal = [series("d", &[(0.0, 0.0), (10.0, 10.0)])];
        let image = plot_curves("t", "x", &diagonal, Scale::Linear).unwrap();
        let panel = Panel {
            title: "t",
            x_label: "x",
            series: &diagonal,
            y_scale: Scale::Linear,
            min_span: 0.0,
        };
        let kept = [keep(&diagonal[0], Scale::Linear)];
        let plane = plane(
            Frame {
                x: 0,
                y: 0,
                width: WIDTH,
                height: HEIGHT,
            },
            &panel,
            &kept,
            &["d".into()],
        );
        for v in [0.0, 2.5, 5.0, 10.0] {
            let at = (plane.px(v), plane.py(v));
            assert_eq!(px(&image, at), PALETTE[0], "{v} at {at:?}");
        }
        // The x axis has no margin: the ends sit on the frame's left and right edges.
        assert_eq!((plane.px(0.0), plane.px(10.0)), (plane.left, plane.right));
        // Off the line, inside the box, is paper or grid.
        let off = (plane.px(7.5), plane.py(2.5));
        assert!([PAPER, GRID].contains(&px(&image, off)), "{off:?}");
    }

    #[test]
    fn log_plot_skips_non_positive_and_non_finite_values() {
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
        let image = plot_curves("log", "step", &curves, Scale::Log).unwrap();
        let kept = keep(&curves[0], Scale::Log);
        assert_eq!(kept.skipped, 5);
        assert_eq!(legend_label(&kept), "loss (5 skipped)");
        assert_eq!(image.width, WIDTH as u32);
    }

    #[test]
    fn nothing_to_draw_is_refused_by_name() {
        let nothing = [series("empty", &[]), series("nan", &[(1.0, f64::NAN)])];
        let err = plot_curves("run 7", "step", &nothing, Scale::Linear).unwrap_err();
        assert_eq!(
            err.to_string(),
            "plot `run 7`: nothing to draw: none of its 2 series has a point with finite \
             coordinates"
        );
        let err = plot_curves("run 7", "step", &[], Scale::Linear).unwrap_err();
        assert!(matches!(err, PlotError::NothingToPlot { series: 0, .. }));
        let zero = [series("zero", &[(1.0, 0.0)])];
        let err = plot_curves("run 7", "step", &zero, Scale::Log).unwrap_err();
        assert!(
            err.to_string()
                .ends_with("and y > 0 (the y axis is logarithmic)"),
            "{err}"
        );
        let lost = Path3 {
            name: "lost".into(),
            points: vec![[f64::NAN, 0.0, 0.0]],
        };
        let err = plot_paths("episode 3", &[lost]).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("plot `episode 3`: nothing to draw"),
            "{err}"
        );
    }

    #[test]
    fn paths_are_drawn_in_both_projections_in_the_same_colour() {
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
        let image = plot_paths("episode 0", &paths).unwrap();
        let w = image.width;
        assert_eq!(
            (w, image.height),
            (2 * WIDTH as u32, (HEIGHT + GAP + LINE) as u32)
        );
        // Both colours show in each half, beyond their legend swatches.
        let half = |left: bool| -> Vec<u8> {
            image
                .data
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
}
