//! `metrics.jsonl`: one JSON line per optimizer step with every loss component, the learning
//! rate, the gradient norm and the throughput. A resumed run first drops the lines of steps
//! after its checkpoint (written before the interruption, and about to be redone), so the file
//! always reads as one uninterrupted run.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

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
        let kept: Vec<String> = match File::open(path) {
            Ok(file) => BufReader::new(file)
                .lines()
                .map_while(Result::ok)
                .filter(|line| {
                    serde_json::from_str::<StepMetrics>(line).is_ok_and(|m| m.step <= keep_through)
                })
                .collect(),
            Err(_) => Vec::new(),
        };
        let mut file = File::create(path)?;
        for line in kept {
            writeln!(file, "{line}")?;
        }
        file.flush()?;
        let file = OpenOptions::new().append(true).open(path)?;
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
