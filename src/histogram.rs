//! An allocation-free log-bucket histogram of times (ns) recorded inside the 1 kHz loop, and its
//! summary in µs. Used by the daemon's loop and status, the logger's receipt latency and the
//! benchmarks.

use serde::Serialize;

/// Sub-buckets per power of two: relative bucket width 1/16 (≤ 6.25 % quantile error).
const SUB_BITS: u32 = 4;
const SUB: usize = 1 << SUB_BITS;
/// Values below `SUB` get exact buckets; above, 16 per octave up to 2^64.
const BUCKETS: usize = SUB + (64 - SUB_BITS as usize) * SUB;

/// Histogram of u64 values (ns) in logarithmic buckets, HDR-style: exact below 16, then 16
/// linear sub-buckets per power of two. `record` is a few integer ops, no allocation.
#[derive(Clone)]
pub struct LogHistogram {
    counts: [u64; BUCKETS],
    count: u64,
    sum: u128,
    min: u64,
    max: u64,
}

impl Default for LogHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for LogHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LogHistogram {{ count: {}, min: {}, max: {} }}", self.count, self.min, self.max)
    }
}

/// Bucket index of `v`.
#[inline]
fn bucket_of(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let msb = 63 - v.leading_zeros(); // >= SUB_BITS
    let shift = msb - SUB_BITS;
    let sub = ((v >> shift) as usize) & (SUB - 1);
    SUB + (shift as usize) * SUB + sub
}

/// Largest value that falls in bucket `i` (quantiles report this upper edge: never optimistic).
fn bucket_high(i: usize) -> u64 {
    if i < SUB {
        return i as u64;
    }
    let shift = ((i - SUB) / SUB) as u32;
    let sub = ((i - SUB) % SUB) as u64;
    let low = (SUB as u64 + sub) << shift;
    low.saturating_add((1u64 << shift) - 1)
}

impl LogHistogram {
    pub const fn new() -> Self {
        Self { counts: [0; BUCKETS], count: 0, sum: 0, min: u64::MAX, max: 0 }
    }

    #[inline]
    pub fn record(&mut self, v: u64) {
        self.counts[bucket_of(v)] += 1;
        self.count += 1;
        self.sum += u128::from(v);
        self.min = self.min.min(v);
        self.max = self.max.max(v);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Exact largest value (0 when empty).
    pub fn max(&self) -> u64 {
        self.max
    }

    /// Exact smallest value (0 when empty).
    pub fn min(&self) -> u64 {
        if self.count == 0 {
            0
        } else {
            self.min
        }
    }

    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum as f64 / self.count as f64
        }
    }

    /// Value at quantile `q` (0..=1): the upper edge of the bucket holding it, capped at the
    /// exact max. 0 when empty.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return bucket_high(i).min(self.max);
            }
        }
        self.max
    }

    /// Folds the buckets into powers of two: `out[i]` counts values in `[2^i, 2^(i+1))`
    /// (`out[0]` also 0; the last bucket everything above). No allocation.
    pub fn log2_buckets(&self, out: &mut [u64]) {
        out.fill(0);
        let Some(last) = out.len().checked_sub(1) else {
            return;
        };
        for (i, &c) in self.counts.iter().enumerate() {
            if c > 0 {
                let v = bucket_high(i);
                let octave = (63 - v.max(1).leading_zeros()) as usize;
                out[octave.min(last)] += c;
            }
        }
    }

    /// Summary for the status JSON, in µs.
    pub fn summary_us(&self) -> HistSummary {
        let us = |ns: u64| ns as f64 / 1e3;
        HistSummary {
            count: self.count,
            min_us: us(self.min()),
            mean_us: self.mean() / 1e3,
            p50_us: us(self.quantile(0.5)),
            p99_us: us(self.quantile(0.99)),
            p999_us: us(self.quantile(0.999)),
            max_us: us(self.max),
        }
    }
}

/// Quantiles of a [`LogHistogram`] in µs (upper bucket edges, ≤ 6.25 % high).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HistSummary {
    pub count: u64,
    pub min_us: f64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log2_buckets_count_octaves() {
        let mut h = LogHistogram::new();
        for v in [0, 1, 2, 3, 1000, 1023, 1024, 5_000_000_000] {
            h.record(v);
        }
        let mut out = [0u64; 32];
        h.log2_buckets(&mut out);
        assert_eq!(out[0], 2, "0 and 1");
        assert_eq!(out[1], 2, "2 and 3");
        assert_eq!(out[9], 2, "1000 and 1023");
        assert_eq!(out[10], 1, "1024");
        assert_eq!(out[31], 1, "5e9 ns lands in the last bucket");
        assert_eq!(out.iter().sum::<u64>(), 8);
    }

    #[test]
    fn buckets_are_monotonic_and_contain_their_values() {
        let mut last = 0;
        for v in (0..5000u64).chain([1 << 20, (1 << 20) + 12345, u64::MAX / 3, u64::MAX]) {
            let b = bucket_of(v);
            assert!(b < BUCKETS);
            assert!(b >= last, "bucket order at {v}");
            assert!(bucket_high(b) >= v, "v {v} above its bucket's high edge {}", bucket_high(b));
            if b > 0 {
                assert!(bucket_high(b - 1) < v, "v {v} also fits bucket {}", b - 1);
            }
            last = b;
        }
    }

    #[test]
    fn quantiles_within_bucket_resolution() {
        let mut h = LogHistogram::new();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        let p50 = h.quantile(0.5) as f64;
        assert!((5.0e6..=5.0e6 * 1.0625).contains(&p50), "p50 {p50}");
        let p99 = h.quantile(0.99) as f64;
        assert!((9.9e6..=9.9e6 * 1.0625).contains(&p99), "p99 {p99}");
        assert_eq!(h.quantile(1.0), 10_000_000);
        assert_eq!(h.max(), 10_000_000);
        assert_eq!(h.min(), 1000);
        assert_eq!(LogHistogram::new().quantile(0.5), 0);
    }
}
