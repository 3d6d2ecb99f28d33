//! The learning-rate schedule of SPEC §6: linear warmup, then cosine decay to a floor, over the
//! whole stage (every phase), as a pure function of the step so that a resumed run needs no
//! scheduler state.

use crate::config::ScheduleConfig;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    pub warmup_steps: u64,
    pub total_steps: u64,
    pub final_lr_ratio: f64,
}

impl Schedule {
    pub fn new(config: &ScheduleConfig, total_steps: u64) -> Self {
        Schedule {
            warmup_steps: config.warmup_steps.min(total_steps),
            total_steps,
            final_lr_ratio: config.final_lr_ratio,
        }
    }

    /// The factor on the peak rate for 0-based optimizer step `step`: (s + 1)/warmup during
    /// warmup (so the first step is not wasted at 0), then cosine from 1 to `final_lr_ratio`.
    pub fn factor(&self, step: u64) -> f64 {
        if step < self.warmup_steps {
            return (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1);
        let progress = ((step - self.warmup_steps) as f64 / span as f64).min(1.0);
        let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
        self.final_lr_ratio + (1.0 - self.final_lr_ratio) * cosine
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_then_cosine_to_the_floor() {
        let s = Schedule {
            warmup_steps: 4,
            total_steps: 14,
            final_lr_ratio: 0.1,
        };
        assert_eq!(s.factor(0), 0.25);
        assert_eq!(s.factor(3), 1.0);
        assert_eq!(s.factor(4), 1.0);
        // Halfway through the decay: the mean of 1 and the floor.
        assert!((s.factor(9) - 0.55).abs() < 1e-12);
        assert!((s.factor(14) - 0.1).abs() < 1e-12);
        assert!((s.factor(100) - 0.1).abs() < 1e-12);
        let rising = (0..4).map(|i| s.factor(i)).collect::<Vec<_>>();
        assert!(rising.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn no_warmup_starts_at_the_peak() {
        let s = Schedule::new(&ScheduleConfig::default(), 10);
        assert_eq!(s.factor(0), 1.0);
    }
}
