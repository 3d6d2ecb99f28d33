//! Trajectory quality of the sampled chunks (denormalised, all H steps, in the per-step units
//! of the recording): mean jerk ‖Δ³p‖ = ‖Δx_{h+2} − 2Δx_{h+1} + Δx_h‖ and the spread (std) of
//! the per-step displacement ‖Δx_h‖ within a chunk, with the same figures of the recorded
//! chunks (their valid steps) as the reference.

use serde::Serialize;

use super::Mean;

#[derive(Clone, Debug, Serialize)]
pub struct TrajectoryMetrics {
    /// Sampled chunks of samples with actions.
    pub chunks: u64,
    /// Mean ‖Δ³p‖ per step of the sampled chunks (m); needs H ≥ 3.
    pub mean_jerk_m: Option<f64>,
    /// Mean over chunks of the std of ‖Δx_h‖ (m).
    pub step_spread_m: Option<f64>,
    /// Mean ‖Δx_h‖ (m), for scale.
    pub mean_step_m: Option<f64>,
    /// The same three figures of the recorded chunks, over their valid steps.
    pub recorded_mean_jerk_m: Option<f64>,
    pub recorded_step_spread_m: Option<f64>,
    pub recorded_mean_step_m: Option<f64>,
}

/// Means over chunks of one path's per-chunk figures.
#[derive(Default)]
struct PathSums {
    jerk: Mean,
    spread: Mean,
    step: Mean,
}

impl PathSums {
    /// One chunk's per-step displacements `dx`; a figure needs 3 (jerk), 2 (spread) and 1
    /// (mean step) steps.
    fn add(&mut self, dx: &[[f64; 3]]) {
        let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let steps: Vec<f64> = dx.iter().map(|&v| norm(v)).collect();
        if !steps.is_empty() {
            self.step
                .add(steps.iter().sum::<f64>() / steps.len() as f64);
        }
        if steps.len() >= 2 {
            let mean = steps.iter().sum::<f64>() / steps.len() as f64;
            let var = steps.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / steps.len() as f64;
            self.spread.add(var.sqrt());
        }
        if dx.len() >= 3 {
            let jerks: Vec<f64> = dx
                .windows(3)
                .map(|w| norm([0, 1, 2].map(|d| w[2][d] - 2.0 * w[1][d] + w[0][d])))
                .collect();
            self.jerk
                .add(jerks.iter().sum::<f64>() / jerks.len() as f64);
        }
    }
}

/// The sampled and the recorded paths' figures over every chunk of the set.
#[derive(Default)]
pub struct SmoothnessSums {
    chunks: u64,
    sampled: PathSums,
    recorded: PathSums,
}

impl SmoothnessSums {
    /// One chunk: the sampled per-step displacements (all H steps) and the recorded ones (the
    /// valid prefix).
    pub fn add_chunk(&mut self, sampled_dx: &[[f64; 3]], recorded_dx: &[[f64; 3]]) {
        self.chunks += 1;
        self.sampled.add(sampled_dx);
        self.recorded.add(recorded_dx);
    }

    pub fn finish(&self) -> TrajectoryMetrics {
        TrajectoryMetrics {
            chunks: self.chunks,
            mean_jerk_m: self.sampled.jerk.mean(),
            step_spread_m: self.sampled.spread.mean(),
            mean_step_m: self.sampled.step.mean(),
            recorded_mean_jerk_m: self.recorded.jerk.mean(),
            recorded_step_spread_m: self.recorded.spread.mean(),
            recorded_mean_step_m: self.recorded.step.mean(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothness_of_a_constant_and_an_accelerating_path() {
        let mut constant = PathSums::default();
        constant.add(&[[0.01, 0.0, 0.0]; 4]);
        assert_eq!(
            (constant.jerk.mean(), constant.spread.mean()),
            (Some(0.0), Some(0.0))
        );
        assert!((constant.step.mean().unwrap() - 0.01).abs() < 1e-12);
        // Steps 0, 1, 4 (x = h²): the third difference of the positions is 2 each time.
        let mut accelerating = PathSums::default();
        accelerating.add(&[[0.0; 3], [1.0, 0.0, 0.0], [4.0, 0.0, 0.0]]);
        assert_eq!(accelerating.jerk.mean(), Some(2.0));
        assert!(accelerating.spread.mean().unwrap() > 0.0);
    }

    /// Two chunks. Sampled chunk 1: x-steps of 1, 3 and 5 m: mean 3, std
    /// √(((1 − 3)² + 0 + (5 − 3)²) / 3) = √(8/3), jerk ‖5 − 2·3 + 1‖ = 0. Sampled chunk 2: one
    /// step [0, 3, 4] of length 5: mean 5, too short for spread and jerk. Recorded chunk 1: two
    /// steps of length 2 (mean 2, spread 0, too short for jerk); recorded chunk 2: no valid step.
    ///
    /// sampled: mean step (3 + 5) / 2 = 4, spread √(8/3) and jerk 0 (one chunk each);
    /// recorded: mean step 2, spread 0, no jerk; 2 chunks.
    #[test]
    fn means_over_chunks_by_hand() {
        let mut sums = SmoothnessSums::default();
        sums.add_chunk(
            &[[1.0, 0.0, 0.0], [3.0, 0.0, 0.0], [5.0, 0.0, 0.0]],
            &[[2.0, 0.0, 0.0], [0.0, 0.0, 2.0]],
        );
        sums.add_chunk(&[[0.0, 3.0, 4.0]], &[]);
        let m = sums.finish();
        assert_eq!(m.chunks, 2);
        assert_eq!(m.mean_step_m, Some(4.0));
        assert!((m.step_spread_m.unwrap() - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(m.mean_jerk_m, Some(0.0));
        assert_eq!(m.recorded_mean_step_m, Some(2.0));
        assert_eq!(m.recorded_step_spread_m, Some(0.0));
        assert_eq!(m.recorded_mean_jerk_m, None);
    }
}
