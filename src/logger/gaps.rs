//! Gap detection from the cycle counter: pure, no I/O.
//!
//! The daemon numbers its cycles 0, 1, 2, … and publishes one sample per cycle, so a jump in
//! `cycle` is a lost sample (subscriber overflow, a full hand-over queue, a logger that was
//! down). A cycle that goes *back* while the time goes forward is a restarted daemon: a new
//! run, not a gap (the samples before its first seen cycle are counted as lost when that is
//! not 0). A sample that is not newer than the last one in both cycle and time was recorded
//! already (a restarted logger handed history it wrote before) and is skipped.

/// What one sample means for the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// The first sample seen (a late start begins anywhere; nothing is lost).
    First { cycle: u64 },
    /// The next cycle.
    Next,
    /// `lost` cycles between `after` and this sample are missing.
    Gap { after: u64, cycle: u64, lost: u64 },
    /// The daemon restarted: the cycle went back from `last` to `cycle` with a later time;
    /// `lost` = `cycle` (samples 0..cycle of the new run that were never seen).
    Restart { last: u64, cycle: u64, lost: u64 },
    /// Not newer than the last sample (same or earlier cycle and time): already recorded.
    Stale,
}

impl Step {
    /// Samples this step reveals as lost.
    pub fn lost(&self) -> u64 {
        match *self {
            Self::Gap { lost, .. } | Self::Restart { lost, .. } => lost,
            _ => 0,
        }
    }
    /// Whether the sample is to be written.
    pub fn keep(&self) -> bool {
        !matches!(self, Self::Stale)
    }
}

/// Running state and counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GapDetector {
    last: Option<(u64, u64)>,
    /// Gaps seen (a restart with a lost start counts as one).
    pub gaps: u64,
    /// Samples missing in all gaps.
    pub lost: u64,
    /// Daemon restarts seen.
    pub restarts: u64,
    /// Samples skipped as already recorded.
    pub stale: u64,
}

impl GapDetector {
    pub fn new() -> Self {
        Self::default()
    }

    /// Continues after a previous recording whose last sample was `cycle` at `time_ns`
    /// (a logger restarted mid-run): the first sample is then checked against it.
    pub fn resume_after(cycle: u64, time_ns: u64) -> Self {
        Self { last: Some((cycle, time_ns)), ..Self::default() }
    }

    /// The last sample accepted (cycle, time_ns).
    pub fn last(&self) -> Option<(u64, u64)> {
        self.last
    }

    /// Classifies the next received sample and updates the counts.
    pub fn observe(&mut self, cycle: u64, time_ns: u64) -> Step {
        let step = match self.last {
            None => Step::First { cycle },
            Some((last, _)) if cycle == last.wrapping_add(1) => Step::Next,
            Some((last, _)) if cycle > last => {
                Step::Gap { after: last, cycle, lost: cycle - last - 1 }
            }
            Some((last, last_t)) if time_ns > last_t => Step::Restart { last, cycle, lost: cycle },
            Some(_) => Step::Stale,
        };
        match step {
            Step::Stale => self.stale += 1,
            Step::Gap { lost, .. } => {
                self.gaps += 1;
                self.lost += lost;
            }
            Step::Restart { lost, .. } => {
                self.restarts += 1;
                if lost > 0 {
                    self.gaps += 1;
                    self.lost += lost;
                }
            }
            _ => {}
        }
        if step.keep() {
            self.last = Some((cycle, time_ns));
        }
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const P: u64 = 1_000_000;

    #[test]
    fn first_consecutive_jump_and_restart() {
        let mut g = GapDetector::new();
        assert_eq!(g.observe(500, 500 * P), Step::First { cycle: 500 });
        assert_eq!(g.observe(501, 501 * P), Step::Next);
        assert_eq!(g.observe(550, 550 * P), Step::Gap { after: 501, cycle: 550, lost: 48 });
        assert_eq!(g.observe(551, 551 * P), Step::Next);
        // The daemon restarted: cycle 0 again, later time.
        assert_eq!(g.observe(0, 900 * P), Step::Restart { last: 551, cycle: 0, lost: 0 });
        assert_eq!(g.observe(1, 901 * P), Step::Next);
        assert_eq!((g.gaps, g.lost, g.restarts, g.stale), (1, 48, 1, 0));
        for c in 2..=10 {
            assert_eq!(g.observe(c, (900 + c) * P), Step::Next);
        }
        // A restart whose first cycles were missed (cycle went back from 10 to 3): 0..3 lost.
        assert_eq!(g.observe(3, 2000 * P), Step::Restart { last: 10, cycle: 3, lost: 3 });
        assert_eq!((g.gaps, g.lost, g.restarts), (2, 51, 2));
    }

    #[test]
    fn resumed_history_that_was_recorded_is_stale_and_the_rest_is_checked() {
        // The previous file ends at cycle 1000; the new logger is handed 900..1200.
        let mut g = GapDetector::resume_after(1000, 1000 * P);
        for c in 900..=1000 {
            assert_eq!(g.observe(c, c * P), Step::Stale);
        }
        assert_eq!(g.observe(1001, 1001 * P), Step::Next);
        assert_eq!(g.stale, 101);
        // Resumed after a longer outage: the first new sample is a gap.
        let mut g = GapDetector::resume_after(1000, 1000 * P);
        assert_eq!(g.observe(1500, 1500 * P), Step::Gap { after: 1000, cycle: 1500, lost: 499 });
        assert_eq!(g.lost, 499);
    }

    #[test]
    fn the_issue_example_is_one_gap_of_49() {
        // Cycles 0 to 100, then 150 to 199: 101..=149 are missing.
        let mut g = GapDetector::new();
        let steps: Vec<Step> = (0..=100).chain(150..200).map(|c| g.observe(c, c * P)).collect();
        let gaps: Vec<_> = steps.iter().filter(|s| s.lost() > 0).collect();
        assert_eq!(gaps, vec![&Step::Gap { after: 100, cycle: 150, lost: 49 }]);
        assert_eq!((g.gaps, g.lost), (1, 49));
    }

    proptest! {
        /// Any increasing sequence of cycles: lost = the missing cycles between first and last,
        /// gaps = the jumps, and every sample is kept.
        #[test]
        fn lost_counts_every_missing_cycle(start in 0u64..1_000_000, steps in prop::collection::vec(1u64..20, 1..300)) {
            let mut g = GapDetector::new();
            let mut c = start;
            let mut cycles = vec![c];
            for s in &steps {
                c += s;
                cycles.push(c);
            }
            let mut lost_by_step = 0;
            for &c in &cycles {
                let st = g.observe(c, c * P);
                prop_assert!(st.keep());
                lost_by_step += st.lost();
            }
            let expected_lost = cycles.last().unwrap() - cycles[0] + 1 - cycles.len() as u64;
            prop_assert_eq!(g.lost, expected_lost);
            prop_assert_eq!(lost_by_step, expected_lost);
            prop_assert_eq!(g.gaps, steps.iter().filter(|&&s| s > 1).count() as u64);
            prop_assert_eq!(g.restarts, 0);
        }

        /// Runs of a restarting daemon (each from 0, time always forward): restarts counted,
        /// nothing lost.
        #[test]
        fn restarts_from_zero_lose_nothing(runs in prop::collection::vec(1u64..50, 1..10)) {
            let mut g = GapDetector::new();
            let mut t = 0;
            for &n in &runs {
                for c in 0..n {
                    t += P;
                    prop_assert!(g.observe(c, t).keep());
                }
            }
            prop_assert_eq!((g.gaps, g.lost), (0, 0));
            prop_assert_eq!(g.restarts, runs.len() as u64 - 1);
        }
    }
}
