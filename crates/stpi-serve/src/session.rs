//! One connection's rolling horizon: the last W observed frames with their times, the
//! instruction they were observed under, and the plans made since the last reset. A new
//! instruction, a `reset` request or a clock that goes backwards starts a new episode.

use std::collections::VecDeque;
use std::time::Instant;

use stpi_train::policy::act::{LiveFrame, LiveWindow};

use crate::observation::Observed;

pub struct Session {
    /// W: the model's window.
    window: usize,
    /// V: the model's views; a mapping with fewer leaves the rest `None`.
    views: usize,
    instruction: Option<String>,
    frames: VecDeque<LiveFrame>,
    /// Where the server's clock starts for clients that send no timestamp.
    started: Instant,
    /// Plans made since the last reset: the sampler's seed offset, as the rollout's re-plans.
    pub plans: u64,
}

impl Session {
    pub fn new(window: usize, views: usize) -> Self {
        Session {
            window,
            views,
            instruction: None,
            frames: VecDeque::with_capacity(window),
            started: Instant::now(),
            plans: 0,
        }
    }

    pub fn reset(&mut self) {
        self.instruction = None;
        self.frames.clear();
        self.plans = 0;
    }

    /// Adds `observed` as the current frame and returns the window the model sees.
    pub fn observe(&mut self, observed: Observed) -> LiveWindow {
        let time_s = observed
            .time_s
            .unwrap_or_else(|| self.started.elapsed().as_secs_f64());
        let rewound = self.frames.back().is_some_and(|f| time_s < f.time_s);
        if rewound || self.instruction.as_deref() != Some(observed.instruction.as_str()) {
            self.reset();
        }
        if self.frames.len() == self.window {
            self.frames.pop_front();
        }
        let mut views: Vec<_> = observed.views.into_iter().map(Some).collect();
        views.resize(self.views, None);
        self.frames.push_back(LiveFrame { time_s, views });
        self.instruction = Some(observed.instruction.clone());
        LiveWindow {
            instruction: observed.instruction,
            frames: self.frames.iter().cloned().collect(),
            state: observed.state,
        }
    }
}

#[cfg(test)]
mod tests {
    use stpi_data::image_io::RgbImage;

    use super::*;

    fn frame(instruction: &str, time_s: f64) -> Observed {
        Observed {
            instruction: instruction.into(),
            views: vec![RgbImage {
                width: 1,
                height: 1,
                data: vec![0; 3],
            }],
            state: None,
            time_s: Some(time_s),
        }
    }

    #[test]
    fn the_window_rolls_and_restarts_on_a_new_instruction_or_an_earlier_time() {
        let mut s = Session::new(3, 2);
        for t in 0..5 {
            s.plans += 1;
            let w = s.observe(frame("a", f64::from(t)));
            assert_eq!(w.frames.len(), (t as usize + 1).min(3));
            assert_eq!(w.frames.last().unwrap().time_s, f64::from(t));
            assert_eq!(w.frames[0].views.len(), 2, "padded to the model's views");
            assert!(w.frames[0].views[1].is_none());
        }
        assert_eq!(s.observe(frame("b", 5.0)).frames.len(), 1);
        assert_eq!(s.plans, 0);
        s.observe(frame("b", 6.0));
        assert_eq!(
            s.observe(frame("b", 1.0)).frames.len(),
            1,
            "clock went back"
        );
        s.reset();
        assert_eq!(s.observe(frame("b", 2.0)).frames.len(), 1);
    }
}
