//! The windowed tracking-error record kept inside the loop (fixed-size arrays, no allocation;
//! read it after the loop). Times go into [`crate::histogram::LogHistogram`].

use serde::Serialize;

/// Slots of the tracking-error window ring.
const WINDOW_SLOTS: usize = 100;

/// Tracking error e = x1 − yd while enabled: overall max |e| and RMS, and max |e| over the
/// last 1 s and 5 s from a ring of per-slot maxima (slot = 50 ms at 1 kHz).
#[derive(Debug, Clone)]
pub struct TrackingStats {
    cycles_per_slot: u64,
    slots: [f64; WINDOW_SLOTS],
    /// Slot being filled, and how many cycles it holds.
    head: usize,
    in_head: u64,
    filled: usize,
    max_abs_m: f64,
    sum_sq: f64,
    n: u64,
}

/// Tracking-error summary (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingSummary {
    pub samples: u64,
    pub max_abs_m: f64,
    pub rms_m: f64,
    pub max_abs_last_1s_m: f64,
    pub max_abs_last_5s_m: f64,
}

impl TrackingStats {
    /// For a loop at `rate_hz`: the ring covers 5 s in 100 slots.
    pub fn new(rate_hz: f64) -> Self {
        let cycles_per_slot = ((rate_hz * 5.0 / WINDOW_SLOTS as f64).round() as u64).max(1);
        Self {
            cycles_per_slot,
            slots: [0.0; WINDOW_SLOTS],
            head: 0,
            in_head: 0,
            filled: 0,
            max_abs_m: 0.0,
            sum_sq: 0.0,
            n: 0,
        }
    }

    #[inline]
    pub fn record(&mut self, e_m: f64) {
        let a = e_m.abs();
        if self.in_head == self.cycles_per_slot {
            self.head = (self.head + 1) % WINDOW_SLOTS;
            self.slots[self.head] = 0.0;
            self.in_head = 0;
        }
        if self.in_head == 0 {
            self.filled = (self.filled + 1).min(WINDOW_SLOTS);
        }
        // NaN propagates as the maximum: a NaN error must not look like a good one.
        self.slots[self.head] = if a.is_nan() { f64::NAN } else { self.slots[self.head].max(a) };
        self.max_abs_m = if a.is_nan() { f64::NAN } else { self.max_abs_m.max(a) };
        self.in_head += 1;
        self.sum_sq += e_m * e_m;
        self.n += 1;
    }

    /// Max |e| over the newest `slots` slots (NaN if any was NaN).
    fn recent_max(&self, slots: usize) -> f64 {
        let mut m = 0.0f64;
        for k in 0..slots.min(self.filled) {
            let v = self.slots[(self.head + WINDOW_SLOTS - k) % WINDOW_SLOTS];
            if v.is_nan() {
                return f64::NAN;
            }
            m = m.max(v);
        }
        m
    }

    pub fn summary(&self) -> TrackingSummary {
        TrackingSummary {
            samples: self.n,
            max_abs_m: self.max_abs_m,
            rms_m: if self.n == 0 { 0.0 } else { (self.sum_sq / self.n as f64).sqrt() },
            max_abs_last_1s_m: self.recent_max(WINDOW_SLOTS / 5),
            max_abs_last_5s_m: self.recent_max(WINDOW_SLOTS),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracking_window_forgets_old_errors() {
        let mut t = TrackingStats::new(1000.0);
        t.record(0.01); // one big error at the start
        for _ in 0..6000 {
            t.record(1e-5);
        }
        let s = t.summary();
        assert_eq!(s.max_abs_m, 0.01);
        assert_eq!(s.max_abs_last_5s_m, 1e-5);
        assert_eq!(s.max_abs_last_1s_m, 1e-5);
        for _ in 0..2000 {
            t.record(2e-5);
        }
        t.record(3e-5);
        assert_eq!(t.summary().max_abs_last_1s_m, 3e-5);
        t.record(f64::NAN);
        assert!(t.summary().max_abs_last_1s_m.is_nan());
    }
}
