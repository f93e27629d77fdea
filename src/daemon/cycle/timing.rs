//! Where the estimate and the newest position sample stand on the pacer's grid, and the
//! bridging of missed periods (docs/daemon.md, "Missed periods").

use crate::control::Measurement;
use crate::estimator::{Estimator, SensorSample};

/// Most missed periods the estimator is propagated through after a stall.
pub(super) const MAX_PROPAGATED_PERIODS: u64 = 50;

/// The estimator's timing state: which grid period its last output describes, and which grid
/// period the newest position sample was taken at (counted from the alive counters of every
/// accepted position frame).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct EstimateTiming {
    /// The estimator's last output: its prediction for the sample the next frame will carry.
    last: Option<Measurement>,
    /// Grid period at which `last` is the state.
    est_idx: u64,
    /// Grid period the newest position sample was taken at (while enabled).
    sample_idx: Option<u64>,
    last_counter: Option<u8>,
}

impl EstimateTiming {
    /// An accepted position frame with alive counter `counter`: each sample is one sensor period
    /// after the previous accepted one, plus the ones its counter says were lost.
    pub fn on_position(&mut self, counter: u8) {
        if let (Some(t), Some(c)) = (self.sample_idx, self.last_counter) {
            let step = (counter.wrapping_sub(c) & 0x0F).max(1);
            self.sample_idx = Some(t + u64::from(step));
        }
        self.last_counter = Some(counter);
    }

    /// The loop enables at grid period `cycle`: the first sample is one period old, and the
    /// estimator starts there.
    pub fn restart(&mut self, cycle: u64) {
        self.last = None;
        self.sample_idx = Some(cycle.saturating_sub(1));
        self.est_idx = cycle.saturating_sub(1);
    }

    /// The estimate for grid period `now`. With a fresh position sample (`fresh.0`; `fresh.1`
    /// for the pressures): propagate without correction up to the sample's time, correct with
    /// it (the estimator then predicts one period), and propagate on to now. Normally both
    /// loops run zero times; after a host stall the first covers free-running sensors (a
    /// sample per period was queued), the second a SYNC-driven plant (no samples while no SYNC
    /// went out). The valve held its command meanwhile, which is what the estimator assumes.
    /// Without a fresh position sample (age 1..=N): predict only; feeding a held sample again
    /// would pull the estimate back. Bounded work per loop.
    pub fn estimate(
        &mut self,
        est: &mut Estimator,
        now: u64,
        sample: SensorSample,
        fresh: (bool, bool),
    ) -> Measurement {
        let mut m = self.last.unwrap_or_default();
        if fresh.0 || self.last.is_none() {
            let sample_idx = self.sample_idx.unwrap_or(now.saturating_sub(1));
            let before = sample_idx.saturating_sub(self.est_idx).min(MAX_PROPAGATED_PERIODS);
            for _ in 0..before {
                self.propagate(est);
            }
            let mut sample = sample;
            if let Some(prev) = self.last.filter(|_| !fresh.1) {
                // Pressure frame missing: its channel gets the prediction (zero innovation).
                sample.p_a_pa = prev.x3_pa;
                sample.p_b_pa = 0.0;
            }
            m = est.estimate(&sample);
            self.last = Some(m);
            self.est_idx = sample_idx.max(self.est_idx) + 1;
        }
        let after = now.saturating_sub(self.est_idx).min(MAX_PROPAGATED_PERIODS);
        for _ in 0..after {
            m = self.propagate(est);
        }
        self.est_idx = self.est_idx.max(now);
        m
    }

    /// One period of prediction without correction; the new estimate.
    fn propagate(&mut self, est: &mut Estimator) -> Measurement {
        if self.last.is_none() {
            return Measurement::default();
        }
        let m = est.propagate();
        self.last = Some(m);
        self.est_idx += 1;
        m
    }
}
