//! Captions: token accuracy and exact match, teacher-forced (the argmax at each slot given the
//! true previous tokens, as training sees them) and greedy (decoded as at inference).

use serde::Serialize;

use super::Mean;

#[derive(Clone, Debug, Serialize)]
pub struct CaptionMetrics {
    /// Prompts with a caption target.
    pub prompts: u64,
    /// Valid caption tokens (EOS included).
    pub tokens: u64,
    pub token_accuracy_teacher_forced: Option<f64>,
    pub exact_match_teacher_forced: Option<f64>,
    /// `None` when greedy decoding was skipped.
    pub token_accuracy_greedy: Option<f64>,
    pub exact_match_greedy: Option<f64>,
}

/// A greedy decoding of one prompt's caption slots.
pub struct Greedy<'a> {
    pub ids: &'a [u32],
    /// True for the decoded slots (EOS included).
    pub decoded: &'a [bool],
}

/// Running means over every caption token and every caption of the set.
#[derive(Default)]
pub struct CaptionSums {
    teacher_forced_tokens: Mean,
    teacher_forced_exact: Mean,
    greedy_tokens: Mean,
    greedy_exact: Mean,
}

impl CaptionSums {
    /// One prompt's caption slots: the target ids and which slots hold a target token, the
    /// teacher-forced argmax, and the greedy decoding where it ran. A prompt without target
    /// tokens counts for nothing. A greedy caption matches exactly when it decoded the same
    /// slots as the target holds, with the same ids.
    pub fn add(
        &mut self,
        target: &[i64],
        valid: &[bool],
        teacher_forced: &[i64],
        greedy: Option<Greedy<'_>>,
    ) {
        if !valid.iter().any(|&v| v) {
            return;
        }
        let slots = || (0..target.len()).filter(|&i| valid[i]);
        let mut all_hit = true;
        for i in slots() {
            let hit = teacher_forced[i] == target[i];
            self.teacher_forced_tokens.add_hit(hit);
            all_hit &= hit;
        }
        self.teacher_forced_exact.add_hit(all_hit);
        let Some(greedy) = greedy else { return };
        let greedy_hit = |i: usize| greedy.decoded[i] && i64::from(greedy.ids[i]) == target[i];
        for i in slots() {
            self.greedy_tokens.add_hit(greedy_hit(i));
        }
        let same = (0..target.len())
            .all(|i| greedy.decoded[i] == valid[i] && (!valid[i] || greedy_hit(i)));
        self.greedy_exact.add_hit(same);
    }

    pub fn finish(&self) -> CaptionMetrics {
        CaptionMetrics {
            prompts: self.teacher_forced_exact.count,
            tokens: self.teacher_forced_tokens.count,
            token_accuracy_teacher_forced: self.teacher_forced_tokens.mean(),
            exact_match_teacher_forced: self.teacher_forced_exact.mean(),
            token_accuracy_greedy: self.greedy_tokens.mean(),
            exact_match_greedy: self.greedy_exact.mean(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two captions of four slots. Caption A has 3 target tokens (the 4th slot is padding);
    /// teacher-forced it gets slots 0 and 2 right, 1 wrong; greedy decodes all three right and
    /// stops, so it matches exactly. Caption B has 2 tokens; teacher-forced both right; greedy
    /// gets slot 0 right and keeps decoding past the target's end (slot 2 decoded), so it
    /// matches 2 of 2 tokens but not exactly. A third prompt has no target and counts nowhere.
    ///
    /// teacher-forced: tokens 2 + 2 = 4 of 5 → 0.8; exact 0 + 1 of 2 → 0.5;
    /// greedy: tokens 3 + 2 = 5 of 5 → 1.0; exact 1 + 0 of 2 → 0.5.
    #[test]
    fn accuracy_and_exact_match_by_hand() {
        let mut sums = CaptionSums::default();
        let valid_a = [true, true, true, false];
        sums.add(
            &[5, 6, 7, 0],
            &valid_a,
            &[5, 9, 7, 3],
            Some(Greedy {
                ids: &[5, 6, 7, 0],
                decoded: &valid_a,
            }),
        );
        sums.add(
            &[8, 1, 0, 0],
            &[true, true, false, false],
            &[8, 1, 4, 4],
            Some(Greedy {
                ids: &[8, 1, 9, 0],
                decoded: &[true, true, true, false],
            }),
        );
        sums.add(&[0; 4], &[false; 4], &[3; 4], None);
        let m = sums.finish();
        assert_eq!((m.prompts, m.tokens), (2, 5));
        assert_eq!(m.token_accuracy_teacher_forced, Some(0.8));
        assert_eq!(m.exact_match_teacher_forced, Some(0.5));
        assert_eq!(m.token_accuracy_greedy, Some(1.0));
        assert_eq!(m.exact_match_greedy, Some(0.5));
    }

    #[test]
    fn without_greedy_decoding_its_figures_are_absent() {
        let mut sums = CaptionSums::default();
        sums.add(&[5, 1], &[true, true], &[5, 2], None);
        let m = sums.finish();
        assert_eq!(m.token_accuracy_teacher_forced, Some(0.5));
        assert_eq!(m.exact_match_teacher_forced, Some(0.0));
        assert_eq!(
            (m.token_accuracy_greedy, m.exact_match_greedy),
            (None, None)
        );
        assert_eq!(
            CaptionSums::default()
                .finish()
                .token_accuracy_teacher_forced,
            None
        );
    }
}
