//! CLOCK_MONOTONIC time in nanoseconds, absolute sleeps, and the fixed-period pacer.
//!
//! Everything here is safe to call from the hot loop: no allocation, no locks, no logging.

use nix::errno::Errno;
use nix::sys::time::TimeSpec;
use nix::time::{clock_gettime, clock_nanosleep, ClockId, ClockNanosleepFlags};

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// Converts nanoseconds to a `timespec` (absolute or relative, as the caller means it).
pub(crate) fn ns_to_timespec(ns: u64) -> TimeSpec {
    TimeSpec::new((ns / NS_PER_S) as _, (ns % NS_PER_S) as _)
}

fn timespec_to_ns(ts: &TimeSpec) -> u64 {
    ts.tv_sec() as u64 * NS_PER_S + ts.tv_nsec() as u64
}

/// Now on CLOCK_MONOTONIC, in ns (the clock `clock_nanosleep` and `ppoll` deadlines use).
#[inline]
pub fn monotonic_now() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux; clock_gettime can only fail for a bad clock id.
    let ts = clock_gettime(ClockId::CLOCK_MONOTONIC).expect("CLOCK_MONOTONIC is always available");
    timespec_to_ns(&ts)
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, so no drift accumulates),
/// resuming after signals. Returns at once if the deadline has passed. Never returns early.
pub fn sleep_until(deadline_ns: u64) {
    let ts = ns_to_timespec(deadline_ns);
    loop {
        match clock_nanosleep(ClockId::CLOCK_MONOTONIC, ClockNanosleepFlags::TIMER_ABSTIME, &ts) {
            Ok(_) => return,
            Err(Errno::EINTR) => continue,
            // EINVAL/EFAULT cannot happen with a normalised timespec on the stack; should
            // it ever, keep the "never early" promise by spinning rather than returning.
            Err(_) => {
                while monotonic_now() < deadline_ns {
                    std::hint::spin_loop();
                }
                return;
            }
        }
    }
}

/// One wake-up of a [`Periodic`] pacer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Index of this deadline on the pacer's grid (first deadline = 0).
    pub cycle: u64,
    /// The absolute deadline that was waited for (CLOCK_MONOTONIC ns).
    pub deadline_ns: u64,
    /// When the thread was running again (CLOCK_MONOTONIC ns).
    pub woke_ns: u64,
    /// Wake-up latency `woke_ns - deadline_ns` (ns), what cyclictest calls latency.
    pub latency_ns: u64,
    /// Deadlines skipped just before this one because the previous cycle overran.
    pub missed: u64,
}

/// Fixed-period pacer on an absolute deadline grid `first + k·period`.
///
/// Overrun policy (skip, keep phase): a deadline counts as missed when [`Periodic::next`] is
/// called after it has passed. Missed deadlines are never run late and never bunched up;
/// the pacer skips to the first grid deadline still in the future, counts the skipped ones,
/// and the grid keeps its original phase (no re-phasing to "now").
#[derive(Debug, Clone)]
pub struct Periodic {
    period_ns: u64,
    next_deadline_ns: u64,
    next_cycle: u64,
    missed_total: u64,
    overruns: u64,
}

impl Periodic {
    /// Pacer whose first deadline is one period from now.
    pub fn new(period_ns: u64) -> Self {
        Self::starting_at(monotonic_now() + period_ns, period_ns)
    }

    /// Pacer whose first deadline is `first_deadline_ns` (CLOCK_MONOTONIC ns).
    ///
    /// # Panics
    /// If `period_ns` is 0.
    pub fn starting_at(first_deadline_ns: u64, period_ns: u64) -> Self {
        assert!(period_ns > 0, "Periodic period must be > 0 ns");
        Self {
            period_ns,
            next_deadline_ns: first_deadline_ns,
            next_cycle: 0,
            missed_total: 0,
            overruns: 0,
        }
    }

    /// The period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next call to [`Periodic::next`] waits for, if it is not already late.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_deadline_ns
    }

    /// Total deadlines skipped since start.
    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }

    /// Number of calls to `next`/`plan` that found their deadline already past.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// The scheduling decision alone, for a given `now_ns`: picks the deadline to wait for,
    /// skipping any already past, advances the grid, and returns `(cycle, deadline_ns, missed)`.
    /// [`Periodic::next`] is `plan(now)` + `sleep_until(deadline)`.
    pub fn plan(&mut self, now_ns: u64) -> (u64, u64, u64) {
        let mut deadline = self.next_deadline_ns;
        let mut missed = 0;
        if now_ns > deadline {
            // Smallest k >= 1 with deadline + k·period > now.
            missed = (now_ns - deadline) / self.period_ns + 1;
            deadline += missed * self.period_ns;
            self.overruns += 1;
            self.missed_total += missed;
        }
        let cycle = self.next_cycle + missed;
        self.next_cycle = cycle + 1;
        self.next_deadline_ns = deadline + self.period_ns;
        (cycle, deadline, missed)
    }

    /// Sleeps until the next deadline on the grid (skipping missed ones) and reports it.
    // Not an Iterator: it never ends, and `for` would hide the sleep.
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> Tick {
        let (cycle, deadline_ns, missed) = self.plan(monotonic_now());
        sleep_until(deadline_ns);
        let woke_ns = monotonic_now();
        Tick {
            cycle,
            deadline_ns,
            woke_ns,
            latency_ns: woke_ns.saturating_sub(deadline_ns),
            missed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timespec_round_trip() {
        for ns in [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012_345] {
            assert_eq!(timespec_to_ns(&ns_to_timespec(ns)), ns);
        }
    }

    #[test]
    fn plan_on_time_walks_the_grid() {
        let mut p = Periodic::starting_at(1_000, 100);
        assert_eq!(p.plan(0), (0, 1_000, 0));
        assert_eq!(p.plan(1_050), (1, 1_100, 0));
        // Exactly at the deadline is on time.
        assert_eq!(p.plan(1_200), (2, 1_200, 0));
        assert_eq!(p.overruns(), 0);
        assert_eq!(p.next_deadline_ns(), 1_300);
    }

    #[test]
    fn plan_skips_missed_deadlines_and_keeps_phase() {
        let mut p = Periodic::starting_at(1_000, 100);
        p.plan(900); // cycle 0 at 1000
                     // Called at 1_350: deadlines 1100, 1200, 1300 are past -> skip 3, wait for 1400.
        assert_eq!(p.plan(1_350), (4, 1_400, 3));
        assert_eq!(p.missed_total(), 3);
        assert_eq!(p.overruns(), 1);
        // 1 ns late for 1500 -> skip it, wait for 1600.
        assert_eq!(p.plan(1_501), (6, 1_600, 1));
        assert_eq!(p.missed_total(), 4);
        assert_eq!(p.overruns(), 2);
    }
}
