//! Lost samples, counted from the cycle counter: the loop numbers its cycles consecutively,
//! so a jump is samples the tap did not get (its buffer overflowed, or the daemon failed to
//! publish), and a step back is a restarted daemon.

/// Running counts over the samples a tap received.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GapCounter {
    last: Option<u64>,
    /// Samples received.
    pub received: u64,
    /// Jumps of the cycle counter.
    pub gaps: u64,
    /// Cycles missing across all jumps.
    pub lost: u64,
    /// Times the counter went back (or repeated): a new daemon run.
    pub restarts: u64,
}

/// What one sample's cycle says about the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// The first sample, or the next cycle.
    InOrder,
    /// `n` cycles were skipped before this one.
    Gap(u64),
    /// The counter went back or repeated.
    Restart,
}

impl GapCounter {
    pub fn observe(&mut self, cycle: u64) -> Step {
        self.received += 1;
        let step = match self.last {
            None => Step::InOrder,
            Some(prev) if cycle == prev.wrapping_add(1) => Step::InOrder,
            Some(prev) if cycle > prev => Step::Gap(cycle - prev - 1),
            Some(_) => Step::Restart,
        };
        match step {
            Step::Gap(n) => {
                self.gaps += 1;
                self.lost += n;
            }
            Step::Restart => self.restarts += 1,
            Step::InOrder => {}
        }
        self.last = Some(cycle);
        step
    }

    /// The last cycle seen.
    pub fn last_cycle(&self) -> Option<u64> {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jumps_are_gaps_and_steps_back_are_restarts() {
        let mut g = GapCounter::default();
        let steps: Vec<Step> = [5, 6, 7, 10, 11, 20, 0, 1].iter().map(|&c| g.observe(c)).collect();
        assert_eq!(
            steps,
            [
                Step::InOrder,
                Step::InOrder,
                Step::InOrder,
                Step::Gap(2),
                Step::InOrder,
                Step::Gap(8),
                Step::Restart,
                Step::InOrder
            ]
        );
        assert_eq!((g.received, g.gaps, g.lost, g.restarts), (8, 2, 10, 1));
        assert_eq!(g.last_cycle(), Some(1));
    }
}
