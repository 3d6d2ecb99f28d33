//! `loss.png`: a run's losses from its `metrics.jsonl` as curves on a log-y axis, drawn at the
//! end of a stage so that a run can be judged without a notebook. This module decides which
//! keys of a metrics line are losses; `stpi-plot` draws whatever series it is given.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use stpi_plot::{PlotError, Scale, Series, plot_curves, write_png};

/// Keys of a metrics line that are not losses: the x axis, and rates on other scales.
const NOT_LOSSES: [&str; 4] = ["step", "lr", "grad_norm", "samples_per_s"];

#[derive(Debug, thiserror::Error)]
pub enum LossPlotError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}, line {line}: malformed JSON: {source}", path.display())]
    Json {
        path: PathBuf,
        line: usize,
        #[source]
        source: serde_json::Error,
    },
    #[error("{}, line {line}: expected a JSON object, found {found}", path.display())]
    NotAnObject {
        path: PathBuf,
        line: usize,
        found: String,
    },
    #[error("{}, line {line}, field `step`: expected a number, found {found}", path.display())]
    Step {
        path: PathBuf,
        line: usize,
        found: String,
    },
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// Plots every loss in `metrics_jsonl` (one JSON object per line, with a numeric `step`) to
/// `out_png`: every numeric key but `step`, `lr`, `grad_norm`, `samples_per_s` and the `time*`
/// timings. Keys that are null on every line are left out; series come in key order, so a loss
/// keeps its colour from run to run. Returns false, drawing nothing, when no line has a loss
/// a log axis can show (every one non-finite, which JSON writes as null, or ≤ 0): such a run
/// has no curve, and that is no reason to fail it.
pub fn plot_losses(metrics_jsonl: &Path, out_png: &Path) -> Result<bool, LossPlotError> {
    let series = read_losses(metrics_jsonl)?;
    let title = format!("losses: {}", metrics_jsonl.display());
    match plot_curves(&title, "step", &series, Scale::Log) {
        Ok(image) => Ok(write_png(out_png, &image).map(|()| true)?),
        Err(PlotError::NothingToPlot { .. }) => Ok(false),
        Err(e) => Err(e.into()),
    }
}

fn read_losses(path: &Path) -> Result<Vec<Series>, LossPlotError> {
    let text = std::fs::read_to_string(path).map_err(|source| LossPlotError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut curves: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (n, raw) in text.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        let (path, line) = (path.to_path_buf(), n + 1);
        let value = serde_json::from_str(raw).map_err(|source| LossPlotError::Json {
            path: path.clone(),
            line,
            source,
        })?;
        let serde_json::Value::Object(fields) = value else {
            let found = raw.to_string();
            return Err(LossPlotError::NotAnObject { path, line, found });
        };
        let Some(step) = fields.get("step").and_then(|v| v.as_f64()) else {
            let found = fields
                .get("step")
                .map_or("nothing".into(), |v| v.to_string());
            return Err(LossPlotError::Step { path, line, found });
        };
        for (key, value) in &fields {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-loss-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    /// The (width, height) of a PNG.
    fn png_size(path: &Path) -> (u32, u32) {
        let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
        let info = png::Decoder::new(file).read_info().unwrap().info().clone();
        (info.width, info.height)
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
        let series = read_losses(&path).unwrap();
        let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["lm", "loss"]);
        assert_eq!(series[1].points, [(1.0, 1.2), (2.0, 1.0)]);
        let png = scratch("metrics.png");
        assert!(plot_losses(&path, &png).unwrap());
        assert_eq!(png_size(&png), (800, 500));
    }

    #[test]
    fn a_run_without_a_finite_loss_draws_nothing_and_does_not_fail() {
        let path = scratch("nan.jsonl");
        std::fs::write(&path, "{\"step\": 1, \"loss\": null, \"lr\": 1e-5}\n").unwrap();
        let png = scratch("nan.png");
        assert!(!plot_losses(&path, &png).unwrap());
        assert!(!png.exists());
    }

    #[test]
    fn a_malformed_metrics_line_names_file_and_line() {
        let path = scratch("bad.jsonl");
        std::fs::write(
            &path,
            "{\"step\": 1, \"loss\": 1.0}\n{\"step\": 2, \"loss\": \n",
        )
        .unwrap();
        let err = read_losses(&path).unwrap_err().to_string();
        assert!(
            err.starts_with(&format!("{}, line 2: malformed JSON", path.display())),
            "{err}"
        );
        std::fs::write(&path, "{\"loss\": 1.0}\n").unwrap();
        let err = plot_losses(&path, &scratch("bad.png"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("line 1, field `step`: expected a number"),
            "{err}"
        );
    }
}
