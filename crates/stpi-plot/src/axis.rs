//! Axis ranges and their ticks: linear axes with round 1, 2 or 5 × 10ⁿ steps, log axes in whole
//! decades, and the mapping from a value to a pixel.

/// About this many ticks per axis; `nice_ticks` rounds the step to 1, 2 or 5 × 10ⁿ.
const TICKS: f64 = 6.0;

/// One axis: the value range it spans (in axis units, so log10 for a log axis) and its ticks.
pub(crate) struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub ticks: Vec<(f64, String)>,
}

/// Pixels from the low end of an axis `span` pixels long to value `v`.
pub(crate) fn scale(v: f64, axis: &Axis, span: usize) -> usize {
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
pub(crate) fn linear_axis(values: impl Iterator<Item = f64>, margin: f64) -> Axis {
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
pub(crate) fn at_least(axis: Axis, span: f64) -> Axis {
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
pub(crate) fn log_axis(values: impl Iterator<Item = f64>, max_ticks: usize) -> Axis {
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
}
