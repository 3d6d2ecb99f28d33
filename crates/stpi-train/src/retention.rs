//! When a run saves and which of its checkpoints survive (`[checkpoint]`): a save every `every`
//! steps and at the stage's last one; after each save the newest `keep_last` checkpoints stay,
//! with every one whose step is a multiple of `keep_every` and the one just saved. A run that
//! stops early (`--stop-after`, a signal) saves too; that is the loop's decision, not this one.

use crate::config::CheckpointConfig;

#[derive(Clone, Copy, Debug)]
pub struct Retention {
    /// Save every this many steps (0: only at the last step).
    pub every: u64,
    /// The stage's last step, which always saves.
    pub last_step: u64,
    pub keep_last: usize,
    pub keep_every: u64,
}

impl Retention {
    pub fn new(config: &CheckpointConfig, stage_steps: u64) -> Self {
        Retention {
            every: config.every,
            last_step: stage_steps,
            keep_last: config.keep_last,
            keep_every: config.keep_every,
        }
    }

    /// Whether the run saves once `step` (1-based) steps are done.
    pub fn due(&self, step: u64) -> bool {
        (self.every > 0 && step.is_multiple_of(self.every)) || step == self.last_step
    }

    /// Of the checkpoints at `steps`, those pruning removes once `latest` is saved.
    pub fn expired(&self, steps: &[u64], latest: u64) -> Vec<u64> {
        let mut newest = steps.to_vec();
        newest.sort_unstable();
        let newest = &newest[newest.len().saturating_sub(self.keep_last)..];
        steps
            .iter()
            .copied()
            .filter(|&step| {
                let milestone = self.keep_every > 0 && step.is_multiple_of(self.keep_every);
                !newest.contains(&step) && !milestone && step != latest
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn retention(every: u64, keep_last: usize, keep_every: u64) -> Retention {
        Retention {
            every,
            last_step: 10,
            keep_last,
            keep_every,
        }
    }

    #[test]
    fn saves_every_n_steps_and_at_the_last() {
        let due = |r: Retention| (1..=10).filter(|&s| r.due(s)).collect::<Vec<_>>();
        assert_eq!(due(retention(4, 3, 0)), [4, 8, 10]);
        assert_eq!(due(retention(0, 3, 0)), [10]);
        assert_eq!(due(retention(5, 3, 0)), [5, 10]);
    }

    #[test]
    fn keeps_the_newest_the_milestones_and_the_latest() {
        let steps = [1, 2, 3, 4, 5, 6, 8];
        assert_eq!(retention(0, 2, 4).expired(&steps, 8), [1, 2, 3, 5]);
        assert_eq!(retention(0, 0, 0).expired(&steps, 8), [1, 2, 3, 4, 5, 6]);
        // A re-saved older step (a resume from --resume <dir>) is never the one removed.
        assert_eq!(retention(0, 2, 0).expired(&steps, 2), [1, 3, 4, 5]);
    }
}
