//! Where the estimate and the newest position sample stand on the pacer's grid, and the
//! bridging of missed periods (docs/daemon.md, "Missed periods").

use crate::control::StateEstimate;
use crate::estimator::{Estimator, SensorSample};

/// Most missed periods the estimator is propagated through after a stall.
pub(super) const MAX_PROPAGATED_PERIODS: u64 = 50;

/// Most samples of one sensor kept for the bridge between two estimates: more than the
/// 41 periods a stall may cover before `stall` latches, and the 64 frames a cycle drains.
const QUEUED: usize = 64;

/// Samples of one sensor received since the last estimate, in arrival order, each with the
/// grid period it was taken at (a ring: the oldest is overwritten when full). No allocation.
#[derive(Debug, Clone, Copy)]
struct Queue<T: Copy> {
    items: [(u64, T); QUEUED],
    head: usize,
    len: usize,
}

impl<T: Copy + Default> Default for Queue<T> {
    fn default() -> Self {
        Self { items: [(0, T::default()); QUEUED], head: 0, len: 0 }
    }
}

impl<T: Copy> Queue<T> {
    fn push(&mut self, idx: u64, v: T) {
        let at = (self.head + self.len) % QUEUED;
        self.items[at] = (idx, v);
        if self.len == QUEUED {
            self.head = (self.head + 1) % QUEUED;
        } else {
            self.len += 1;
        }
    }

    fn pop(&mut self) -> Option<(u64, T)> {
        (self.len > 0).then(|| {
            let v = self.items[self.head];
            self.head = (self.head + 1) % QUEUED;
            self.len -= 1;
            v
        })
    }

    /// The entry taken at period `idx`, dropping the older ones (entries are in period order).
    fn take_at(&mut self, idx: u64) -> Option<T> {
        while self.len > 0 {
            let (i, v) = self.items[self.head];
            if i > idx {
                return None;
            }
            self.pop();
            if i == idx {
                return Some(v);
            }
        }
        None
    }

    fn clear(&mut self) {
        self.len = 0;
    }
}

/// The grid period of each accepted sample of one sensor, from its alive counters.
#[derive(Debug, Clone, Copy, Default)]
struct SampleClock {
    /// Grid period the newest sample was taken at (while enabled).
    idx: Option<u64>,
    last_counter: Option<u8>,
}

impl SampleClock {
    /// One sensor period after the previous accepted sample, plus the ones its counter says
    /// were lost; `None` before the first (re)start.
    fn on_sample(&mut self, counter: u8) -> Option<u64> {
        if let (Some(t), Some(c)) = (self.idx, self.last_counter) {
            let step = (counter.wrapping_sub(c) & 0x0F).max(1);
            self.idx = Some(t + u64::from(step));
        }
        self.last_counter = Some(counter);
        self.idx
    }
}

/// The estimator's timing state: which grid period its last output describes, which grid
/// period each position and pressure sample was taken at (counted from the alive counters of
/// every accepted frame), and the samples that arrived since the last estimate.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct EstimateTiming {
    /// The estimator's last output: its prediction for the sample the next frame will carry.
    last: Option<StateEstimate>,
    /// Grid period at which `last` is the state.
    est_idx: u64,
    position: SampleClock,
    pressure: SampleClock,
    /// Positions (m) since the last estimate, with their grid periods.
    positions: Queue<f64>,
    /// Chamber pressures (p_A, p_B in Pa) since the last estimate, with their grid periods.
    pressures: Queue<(f64, f64)>,
}

impl EstimateTiming {
    /// An accepted position frame with alive counter `counter`.
    pub fn on_position(&mut self, counter: u8, position_m: f64) {
        if let Some(idx) = self.position.on_sample(counter) {
            self.positions.push(idx, position_m);
        }
    }

    /// An accepted pressure frame with alive counter `counter`.
    pub fn on_pressure(&mut self, counter: u8, p_a_pa: f64, p_b_pa: f64) {
        if let Some(idx) = self.pressure.on_sample(counter) {
            self.pressures.push(idx, (p_a_pa, p_b_pa));
        }
    }

    /// The loop enables at grid period `cycle`: the first samples are one period old, and the
    /// estimator starts there.
    pub fn restart(&mut self, cycle: u64) {
        self.last = None;
        self.position.idx = Some(cycle.saturating_sub(1));
        self.pressure.idx = Some(cycle.saturating_sub(1));
        self.est_idx = cycle.saturating_sub(1);
        self.positions.clear();
        self.pressures.clear();
    }

    /// The estimate for grid period `now`. With a fresh position sample (`fresh.0`; `fresh.1`
    /// for the pressures): every position sample queued since the last estimate, in order,
    /// each at its own grid period — propagate without correction up to the sample's period
    /// (normally zero periods), correct with it and the pressures of the same period (the
    /// estimator then predicts one period) — then propagate on to now. After a host stall
    /// free-running sensors queued a sample per missed period, and the filter gets one
    /// correction per period as its steady-state gain assumes; a SYNC-driven plant (no
    /// samples while no SYNC went out) is bridged by the propagation to now. Correcting only
    /// with the newest sample after an open-loop bridge is not a stable error map for trains
    /// of stalls (docs/daemon.md, "Missed periods"). The valve held its command meanwhile,
    /// which is what the estimator assumes. Without a fresh position sample (age 1..=N):
    /// predict only; feeding a held sample again would pull the estimate back. Bounded work.
    pub fn estimate(
        &mut self,
        est: &mut Estimator,
        now: u64,
        sample: SensorSample,
        fresh: (bool, bool),
    ) -> StateEstimate {
        let mut m = self.last.unwrap_or_default();
        if self.last.is_none() {
            // The first estimate after a (re)start: the newest sample of both sensors.
            let idx = self.position.idx.unwrap_or(now.saturating_sub(1));
            m = self.correct(est, idx, sample);
            self.positions.clear();
            self.pressures.clear();
        } else if fresh.0 {
            let mut any = false;
            while let Some((idx, x)) = self.positions.pop() {
                let mut s = sample;
                s.position_m = x;
                match self.pressures.take_at(idx) {
                    Some((p_a, p_b)) => (s.p_a_pa, s.p_b_pa) = (p_a, p_b),
                    None => {
                        // No pressure of that period: its channel gets the prediction (zero
                        // innovation).
                        s.p_a_pa = self.last.map_or(s.p_a_pa, |prev| prev.x3_pa);
                        s.p_b_pa = 0.0;
                    }
                }
                m = self.correct(est, idx, s);
                any = true;
            }
            if !any {
                let idx = self.position.idx.unwrap_or(now.saturating_sub(1));
                let mut s = sample;
                if let Some(prev) = self.last.filter(|_| !fresh.1) {
                    s.p_a_pa = prev.x3_pa;
                    s.p_b_pa = 0.0;
                }
                m = self.correct(est, idx, s);
            }
        }
        let after = now.saturating_sub(self.est_idx).min(MAX_PROPAGATED_PERIODS);
        for _ in 0..after {
            m = self.propagate(est);
        }
        self.est_idx = self.est_idx.max(now);
        m
    }

    /// Propagates without correction up to the sample's grid period `idx` (at most
    /// `MAX_PROPAGATED_PERIODS`), corrects with it; the estimate for the period after.
    fn correct(&mut self, est: &mut Estimator, idx: u64, sample: SensorSample) -> StateEstimate {
        let before = idx.saturating_sub(self.est_idx).min(MAX_PROPAGATED_PERIODS);
        for _ in 0..before {
            self.propagate(est);
        }
        let m = est.estimate(&sample);
        self.last = Some(m);
        self.est_idx = idx.max(self.est_idx) + 1;
        m
    }

    /// One period of prediction without correction; the new estimate.
    fn propagate(&mut self, est: &mut Estimator) -> StateEstimate {
        if self.last.is_none() {
            return StateEstimate::default();
        }
        let m = est.propagate();
        self.last = Some(m);
        self.est_idx += 1;
        m
    }
}
