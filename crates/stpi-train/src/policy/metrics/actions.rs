//! Actions (episode sources only): the flow-matching loss L_AE with flow times and noise drawn
//! as training draws them, and the MSE per action dim between chunks sampled with T Euler steps
//! and the recorded chunks, over the valid steps, both normalised (model units) and
//! denormalised (m, rad, gripper, s).

use serde::Serialize;
use stpi_data::actions::ACTION_REAL_DIM;

use super::Mean;

/// Names of the real action dims, in order (SPEC §3.9).
pub const ACTION_DIMS: [&str; ACTION_REAL_DIM] =
    ["dx", "dy", "dz", "drx", "dry", "drz", "gripper", "dt"];

#[derive(Clone, Debug, Serialize)]
pub struct ActionMetrics {
    /// Valid (step, dim) pairs of the recorded chunks.
    pub values: u64,
    /// L_AE as training computes it, normalised units.
    pub flow_loss: Option<f64>,
    /// The names of the per-dim vectors' entries.
    pub dims: Vec<String>,
    /// Sampled against recorded chunks, normalised units: mean and per dim.
    pub mse_normalized: Option<f64>,
    pub mse_normalized_per_dim: Vec<Option<f64>>,
    /// The same denormalised (m², rad², gripper², s²).
    pub mse_per_dim: Vec<Option<f64>>,
}

/// One valid step of a chunk, each row `action_dim` wide.
pub struct StepRows<'a> {
    /// The model's velocity at the noisy actions, and the flow-matching target velocity.
    pub velocity: &'a [f32],
    pub target_velocity: &'a [f32],
    /// The sampled and the recorded action, normalised.
    pub sampled: &'a [f32],
    pub recorded: &'a [f32],
    /// The same two in action units (the recorded one as the episode holds it).
    pub sampled_denormalized: &'a [f32],
    pub recorded_raw: &'a [f32],
}

/// Running means over every valid (step, dim) pair of the set.
#[derive(Default)]
pub struct ActionSums {
    flow_loss: Mean,
    mse_normalized: Mean,
    mse_normalized_per_dim: [Mean; ACTION_REAL_DIM],
    mse_per_dim: [Mean; ACTION_REAL_DIM],
}

impl ActionSums {
    /// One valid step, over the dims `dim_valid` marks (one flag per action dim); the padding
    /// dims beyond the real ones count in the normalised figures only.
    pub fn add_step(&mut self, rows: &StepRows<'_>, dim_valid: &[bool]) {
        let squared = |a: f32, b: f32| f64::from(a - b).powi(2);
        for d in (0..rows.sampled.len()).filter(|&d| dim_valid[d]) {
            self.flow_loss
                .add(squared(rows.velocity[d], rows.target_velocity[d]));
            let error = squared(rows.sampled[d], rows.recorded[d]);
            self.mse_normalized.add(error);
            if d < ACTION_REAL_DIM {
                self.mse_normalized_per_dim[d].add(error);
                self.mse_per_dim[d].add(
                    (f64::from(rows.sampled_denormalized[d]) - f64::from(rows.recorded_raw[d]))
                        .powi(2),
                );
            }
        }
    }

    pub fn finish(&self) -> ActionMetrics {
        ActionMetrics {
            values: self.mse_normalized.count,
            flow_loss: self.flow_loss.mean(),
            dims: ACTION_DIMS.iter().map(|s| s.to_string()).collect(),
            mse_normalized: self.mse_normalized.mean(),
            mse_normalized_per_dim: self.mse_normalized_per_dim.iter().map(Mean::mean).collect(),
            mse_per_dim: self.mse_per_dim.iter().map(Mean::mean).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps of a 10-wide action (8 real dims and 2 padding), with dims 0, 1 and 8 valid.
    /// Everything is zero except:
    /// step 1: velocity [1, 0, …, 0 | 2, 0] against target 0 → squared errors 1 (dim 0) and 4
    ///   (dim 8); sampled dim 0 = 1 against recorded 0 (normalised), denormalised 2 against 0.
    /// step 2: velocity dim 1 = 3 → 9; sampled dim 1 = 2 against recorded 1 → 1; denormalised
    ///   dim 1 = 0.5 against 0.
    ///
    /// flow loss = (1 + 0 + 4 + 0 + 9 + 0) / 6 = 14 / 6; normalised MSE = (1 + 0 + 0 + 0 + 1 +
    /// 0) / 6 = 1 / 3; per dim (normalised): dim 0 (1 + 0) / 2 = 0.5, dim 1 (0 + 1) / 2 = 0.5;
    /// denormalised: dim 0 (4 + 0) / 2 = 2, dim 1 (0 + 0.25) / 2 = 0.125; dims 2..8 none.
    #[test]
    fn flow_loss_and_mse_by_hand() {
        let mut valid = [false; 10];
        (valid[0], valid[1], valid[8]) = (true, true, true);
        let row = |pairs: &[(usize, f32)]| {
            let mut r = [0.0f32; 10];
            for &(d, v) in pairs {
                r[d] = v;
            }
            r
        };
        let zero = [0.0f32; 10];
        let mut sums = ActionSums::default();
        let (velocity, sampled, denormalized) = (
            row(&[(0, 1.0), (8, 2.0)]),
            row(&[(0, 1.0)]),
            row(&[(0, 2.0)]),
        );
        sums.add_step(
            &StepRows {
                velocity: &velocity,
                target_velocity: &zero,
                sampled: &sampled,
                recorded: &zero,
                sampled_denormalized: &denormalized,
                recorded_raw: &zero,
            },
            &valid,
        );
        let (velocity, sampled, recorded, denormalized) = (
            row(&[(1, 3.0)]),
            row(&[(1, 2.0)]),
            row(&[(1, 1.0)]),
            row(&[(1, 0.5)]),
        );
        sums.add_step(
            &StepRows {
                velocity: &velocity,
                target_velocity: &zero,
                sampled: &sampled,
                recorded: &recorded,
                sampled_denormalized: &denormalized,
                recorded_raw: &zero,
            },
            &valid,
        );
        let m = sums.finish();
        assert_eq!(m.values, 6);
        assert!((m.flow_loss.unwrap() - 14.0 / 6.0).abs() < 1e-12);
        assert!((m.mse_normalized.unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(m.mse_normalized_per_dim[..2], [Some(0.5), Some(0.5)]);
        assert_eq!(m.mse_per_dim[..2], [Some(2.0), Some(0.125)]);
        assert!(m.mse_per_dim[2..].iter().all(Option::is_none));
        assert_eq!(m.dims.len(), ACTION_REAL_DIM);
    }
}
