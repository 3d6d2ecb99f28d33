//! Durations: L1 in seconds between the predicted and the target remaining duration.

use serde::Serialize;

use super::Mean;

#[derive(Clone, Debug, Serialize)]
pub struct TemporalMetrics {
    pub prompts: u64,
    pub duration_l1_s: Option<f64>,
}

/// A running mean over every prompt of the set with a duration target.
#[derive(Default)]
pub struct DurationSums {
    l1: Mean,
}

impl DurationSums {
    /// One prompt with a duration target, both in seconds.
    pub fn add(&mut self, predicted: f32, target: f32) {
        self.l1.add(f64::from((predicted - target).abs()));
    }

    pub fn finish(&self) -> TemporalMetrics {
        TemporalMetrics {
            prompts: self.l1.count,
            duration_l1_s: self.l1.mean(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// |2.5 − 2| = 0.5, |1 − 3| = 2, |0 − 0.5| = 0.5: mean 3 / 3 = 1 s over 3 prompts.
    #[test]
    fn l1_by_hand() {
        let mut sums = DurationSums::default();
        sums.add(2.5, 2.0);
        sums.add(1.0, 3.0);
        sums.add(0.0, 0.5);
        let m = sums.finish();
        assert_eq!((m.prompts, m.duration_l1_s), (3, Some(1.0)));
        assert_eq!(DurationSums::default().finish().duration_l1_s, None);
    }
}
