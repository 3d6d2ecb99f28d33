//! What the run does after a step whose update was not applied or not finite: `--skip-nonfinite`
//! and its limits (`[skip_nonfinite]`, [`SkipConfig`]). One batch with a non-finite loss or
//! gradient is a data problem worth skipping; steps that keep failing mean the run has diverged.
//! An update that left a parameter non-finite always stops the run, before anything is saved.

use crate::config::SkipConfig;
use crate::step::Update;

#[derive(Debug)]
pub struct SkipPolicy {
    /// `--skip-nonfinite`.
    enabled: bool,
    max_consecutive: u64,
    max_total: u64,
    consecutive: u64,
    /// Steps of the stage skipped, counting those before a resume.
    skipped: u64,
}

/// Why the run stops after a step.
#[derive(Debug)]
pub enum Halt {
    /// The applied update left the parameter at `path` non-finite.
    Diverged { path: String },
    /// A non-finite value, and skipping is off.
    NonFinite { what: String },
    /// A non-finite value past one of the limits.
    PastLimit { what: String, limit: Limit },
}

#[derive(Debug)]
pub enum Limit {
    Consecutive { count: u64, max: u64 },
    Total { count: u64, max: u64 },
}

impl SkipPolicy {
    /// `skipped`: what the run skipped before it was resumed.
    pub fn new(config: &SkipConfig, enabled: bool, stage_steps: u64, skipped: u64) -> Self {
        SkipPolicy {
            enabled,
            max_consecutive: config.max_consecutive,
            max_total: config.max_total_for(stage_steps),
            consecutive: 0,
            skipped,
        }
    }

    /// Whether the run may go on after a step that did `update`; a skipped step is counted.
    pub fn after(&mut self, update: &Update) -> Result<(), Halt> {
        let what = match update {
            Update::Applied => {
                self.consecutive = 0;
                return Ok(());
            }
            Update::Diverged(path) => return Err(Halt::Diverged { path: path.clone() }),
            Update::Skipped(what) => what.to_string(),
        };
        if !self.enabled {
            return Err(Halt::NonFinite { what });
        }
        self.consecutive += 1;
        self.skipped += 1;
        let limit = if self.consecutive > self.max_consecutive {
            Limit::Consecutive {
                count: self.consecutive,
                max: self.max_consecutive,
            }
        } else if self.skipped > self.max_total {
            Limit::Total {
                count: self.skipped,
                max: self.max_total,
            }
        } else {
            return Ok(());
        };
        Err(Halt::PastLimit { what, limit })
    }

    /// Steps of the stage skipped so far, counting those before a resume.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

impl std::fmt::Display for Limit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Limit::Consecutive { count, max } => write!(
                f,
                "{count} steps in a row were non-finite (skip_nonfinite.max_consecutive = {max})"
            ),
            Limit::Total { count, max } => write!(
                f,
                "{count} steps of the stage were non-finite (skip_nonfinite.max_total = {max})"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::step::NonFinite;

    fn skipped() -> Update {
        Update::Skipped(NonFinite::GradNorm(f64::INFINITY))
    }

    fn policy(max_consecutive: u64, max_total: Option<u64>, skipped: u64) -> SkipPolicy {
        let config = SkipConfig {
            max_consecutive,
            max_total,
        };
        SkipPolicy::new(&config, true, 1000, skipped)
    }

    #[test]
    fn an_applied_update_ends_a_run_of_skips_but_not_the_total() {
        let mut p = policy(2, Some(3), 0);
        for update in [skipped(), skipped(), Update::Applied, skipped()] {
            p.after(&update).unwrap();
        }
        assert_eq!(p.skipped(), 3);
        let e = p.after(&skipped()).unwrap_err();
        assert!(matches!(
            e,
            Halt::PastLimit {
                limit: Limit::Total { count: 4, max: 3 },
                ..
            }
        ));
    }

    #[test]
    fn skips_before_a_resume_count_and_the_default_total_is_one_percent() {
        let mut p = policy(5, None, 10);
        let e = p.after(&skipped()).unwrap_err();
        assert!(matches!(
            e,
            Halt::PastLimit {
                limit: Limit::Total { count: 11, max: 10 },
                ..
            }
        ));
        let mut p = policy(1, Some(100), 0);
        p.after(&skipped()).unwrap();
        let Err(Halt::PastLimit { what, limit }) = p.after(&skipped()) else {
            panic!("the second skip in a row is past max_consecutive = 1");
        };
        assert_eq!(what, "gradient norm inf");
        assert_eq!(
            limit.to_string(),
            "2 steps in a row were non-finite (skip_nonfinite.max_consecutive = 1)"
        );
    }

    #[test]
    fn without_skipping_or_after_a_diverged_update_the_run_stops() {
        let config = SkipConfig::default();
        let mut off = SkipPolicy::new(&config, false, 100, 0);
        assert!(matches!(off.after(&skipped()), Err(Halt::NonFinite { .. })));
        let mut on = SkipPolicy::new(&config, true, 100, 0);
        let e = on.after(&Update::Diverged("llm.norm.weight".into()));
        assert!(matches!(e, Err(Halt::Diverged { path }) if path == "llm.norm.weight"));
        assert_eq!(on.skipped(), 0);
    }
}
