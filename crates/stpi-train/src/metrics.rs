//! What a run reports as it goes ([`Logger`]): `metrics.jsonl`, one JSON line per optimizer
//! step with every loss component, the learning rate, the gradient norm and the throughput; and
//! the progress bar. A resumed run first drops the lines of steps after its checkpoint (written
//! before the interruption, and about to be redone), so the file always reads as one
//! uninterrupted run. The shortened file is written aside and renamed over the old one, so a
//! kill during a resume never loses the lines that were kept.
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    /// 1-based: the number of optimizer steps completed after this one.
    pub step: u64,
    pub phase: String,
    /// JSON has no NaN: a non-finite value is written as null and read back as NaN.
    #[serde(deserialize_with = "null_as_nan")]
    pub loss: f32,
    pub lm: Option<f32>,
    pub spatial: Option<f32>,
    pub temporal: Option<f32>,
    pub flow: Option<f32>,
    pub lr: f64,
    /// Before clipping.
    #[serde(deserialize_with = "null_as_nan")]
    pub grad_norm: f64,
    pub samples_per_s: f64,
    /// True when `--skip-nonfinite` dropped this step's update.
    pub skipped: bool,
}

fn null_as_nan<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de> + From<f32>,
{
    Ok(Option::<T>::deserialize(deserializer)?.unwrap_or_else(|| T::from(f32::NAN)))
}

pub struct MetricsLog {
    path: PathBuf,
    file: File,
}

impl MetricsLog {
    /// Opens `path` for appending, keeping only lines with `step <= keep_through`.
    pub fn open(path: &Path, keep_through: u64) -> std::io::Result<Self> {
        let (mut kept, mut dropped) = (Vec::new(), false);
        match File::open(path) {
            Ok(file) => {
                // A line cut short by a kill does not parse, and is dropped like the lines of
                // later steps; so is everything after bytes that are not text.
                for line in BufReader::new(file).lines() {
                    let Ok(line) = line else {
                        dropped = true;
                        break;
                    };
                    match serde_json::from_str::<StepMetrics>(&line) {
                        Ok(m) if m.step <= keep_through => kept.push(line),
                        _ => dropped = true,
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        if dropped {
            let tmp = path.with_extension("jsonl.tmp");
            let mut file = File::create(&tmp)?;
            for line in kept {
                writeln!(file, "{line}")?;
            }
            file.sync_all()?;
            std::fs::rename(&tmp, path)?;
        }
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            file,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn write(&mut self, metrics: &StepMetrics) -> std::io::Result<()> {
        let line = serde_json::to_string(metrics).expect("plain data serialises");
        writeln!(self.file, "{line}")?;
        self.file.flush()
    }
}

/// A stage's `metrics.jsonl` and its progress bar (rate and ETA) on stderr; when that is not a
/// terminal, a plain line every tenth of the stage instead.
pub struct Logger {
    log: MetricsLog,
    bar: ProgressBar,
    total: u64,
    quiet_every: u64,
}

impl Logger {
    /// For a stage of `total` steps of which `done` are done: `metrics.jsonl` in `run_dir` keeps
    /// the lines of those.
    pub fn open(run_dir: &Path, done: u64, total: u64) -> Result<Self, TrainError> {
        let path = run_dir.join("metrics.jsonl");
        let log = MetricsLog::open(&path, done).map_err(|e| TrainError::Io {
            path,
            message: e.to_string(),
        })?;
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps  {msg}  ETA {eta}",
            )
            .expect("the template is valid"),
        );
        bar.set_position(done);
        Ok(Logger {
            log,
            bar,
            total,
            quiet_every: (total / 10).max(1),
        })
    }

    pub fn path(&self) -> &Path {
        self.log.path()
    }

    /// Prints `text` to stdout without tearing the bar.
    pub fn print(&self, text: &str) {
        self.bar.suspend(|| print!("{text}"));
    }

    /// Writes the line of a step and shows it.
    pub fn step(&mut self, m: &StepMetrics) -> Result<(), TrainError> {
        self.log.write(m).map_err(|e| TrainError::Io {
            path: self.log.path().to_path_buf(),
            message: e.to_string(),
        })?;
        self.bar.set_position(m.step);
        let line = format!(
            "loss {:.4}  lr {:.2e}  {:.1} samples/s",
            m.loss, m.lr, m.samples_per_s
        );
        let (step, total) = (m.step, self.total);
        if self.bar.is_hidden() && (step.is_multiple_of(self.quiet_every) || step == total) {
            println!("step {step}/{total}  {line}");
        }
        self.bar.set_message(line);
        Ok(())
    }

    /// The stage is complete.
    pub fn finish(&self) {
        self.bar.finish();
    }

    /// The run stops before the stage is complete: the bar stays where it is.
    pub fn abandon(&self) {
        self.bar.abandon();
    }
}

/// Loss values summed over the micro-batches of a step.
#[derive(Default)]
pub struct LossSums {
    n: usize,
    total: f32,
    parts: [Option<f32>; 4],
}

impl LossSums {
    pub fn add(&mut self, log: &stpi_losses::LossLog) {
        self.n += 1;
        self.total += log.total;
        for (sum, value) in self
            .parts
            .iter_mut()
            .zip([log.lm, log.spatial, log.temporal, log.flow])
        {
            if let Some(v) = value {
                *sum = Some(sum.unwrap_or(0.0) + v);
            }
        }
    }

    /// The step's line: each term the mean over the micro-batches.
    pub fn metrics(
        &self,
        step: u64,
        phase: &str,
        lr: f64,
        grad_norm: f64,
        samples_per_s: f64,
        skipped: bool,
    ) -> StepMetrics {
        let n = self.n.max(1) as f32;
        let [lm, spatial, temporal, flow] = self.parts.map(|p| p.map(|v| v / n));
        StepMetrics {
            step,
            phase: phase.into(),
            loss: self.total / n,
            lm,
            spatial,
            temporal,
            flow,
            lr,
            grad_norm,
            samples_per_s,
            skipped,
        }
    }
}

/// Every line of a metrics file, for tests and tools.
pub fn read(path: &Path) -> std::io::Result<Vec<StepMetrics>> {
    let file = File::open(path)?;
    BufReader::new(file)
        .lines()
        .map(|line| {
            let line = line?;
            serde_json::from_str(&line)
                .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    fn line(step: u64) -> String {
        let m = LossSums::default().metrics(step, "1", 1e-3, 0.5, 10.0, false);
        serde_json::to_string(&m).unwrap()
    }

    #[test]
    fn a_resume_rewrites_the_file_aside_never_in_place() {
        let dir = std::env::temp_dir().join(format!("stpi-metrics-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.jsonl");
        let original = format!("{}\n{}\n{}\n{{\"step\": 4, \"lo", line(1), line(2), line(3));
        std::fs::write(&path, &original).unwrap();
        // Whoever still has the old file open (a kill mid-rewrite, a `tail -f`) keeps every line.
        let mut before = File::open(&path).unwrap();

        let mut log = MetricsLog::open(&path, 2).unwrap();
        let mut seen = String::new();
        before.read_to_string(&mut seen).unwrap();
        assert_eq!(seen, original);
        log.write(&LossSums::default().metrics(3, "1", 1e-3, 0.5, 10.0, false))
            .unwrap();
        let steps: Vec<u64> = read(&path).unwrap().iter().map(|m| m.step).collect();
        assert_eq!(steps, [1, 2, 3]);
        assert!(!dir.join("metrics.jsonl.tmp").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
