//! Receive-side checks that need history: alive-counter tracking and reject counting.
//!
//! Order of checks in `RxValidator::accept`: id -> DLC -> CRC -> counter -> range/sensor fault.
//! The counter is tracked for every authentic frame (valid CRC), also one later rejected for its
//! value, because it really was sent; a frame with a bad CRC leaves the history untouched.

use super::codec::{Codec, Decoded, RawFrame, Reject};
use super::protocol::FrameKind;

/// Result of comparing a frame's alive counter with the last one of its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CounterCheck {
    /// First frame of this kind since reset: any counter is accepted.
    First,
    /// Exactly one more than the last (mod 16).
    InOrder,
    /// Same as the last: a stale repeat, rejected.
    Repeated,
    /// 1..=7 behind the last (a jump of 9..=15): an older frame replayed, rejected. Unless
    /// the next frame follows it, which means the sender really moved on after a long gap.
    Backward,
    /// Jumped by 2..=8: `lost` frames (1..=7) went missing; the frame is accepted and counted.
    /// Also the first frame after a backward one that it follows (`lost` 0): resynchronised.
    Skipped { lost: u8 },
}

/// Last accepted alive counter per frame kind.
///
/// A 4-bit counter cannot tell "8 or more frames lost" from "an older frame replayed"; this
/// tracker reads a jump of 2..=8 as a loss (accepted) and one of 9..=15 as a replay
/// (rejected), because at the loop's rate a loss of 8 frames has already latched the stale
/// fault (`safety.stale_cycles`). A sender that really jumped that far is accepted again from
/// its second frame (two in a row are not a replay). A loss of 16 in a row aliases to
/// in-order: staleness by time is the daemon's deadline check, not this one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CounterTracker {
    last: [Option<u8>; FrameKind::COUNT],
    /// Counter of the last frame rejected as `Backward`, per kind.
    behind: [Option<u8>; FrameKind::COUNT],
}

impl CounterTracker {
    pub const fn new() -> Self {
        Self { last: [None; FrameKind::COUNT], behind: [None; FrameKind::COUNT] }
    }

    /// Forget all history (after a restart or a bus timeout).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Forget one kind's history, e.g. after that sensor's frames timed out.
    pub fn reset_kind(&mut self, kind: FrameKind) {
        self.last[kind as usize] = None;
        self.behind[kind as usize] = None;
    }

    /// Classifies `counter` (low 4 bits); remembers it unless it is rejected as backward.
    pub fn check(&mut self, kind: FrameKind, counter: u8) -> CounterCheck {
        let c = counter & 0x0F;
        let k = kind as usize;
        let follows_behind = self.behind[k].is_some_and(|b| c == (b + 1) & 0x0F);
        let result = match self.last[k] {
            None => CounterCheck::First,
            Some(_) if follows_behind => CounterCheck::Skipped { lost: 0 },
            Some(last) => match c.wrapping_sub(last) & 0x0F {
                0 => CounterCheck::Repeated,
                1 => CounterCheck::InOrder,
                d @ 2..=8 => CounterCheck::Skipped { lost: d - 1 },
                _ => CounterCheck::Backward,
            },
        };
        if result == CounterCheck::Backward {
            self.behind[k] = Some(c);
        } else {
            self.behind[k] = None;
            self.last[k] = Some(c);
        }
        result
    }
}

/// Count of each reject kind, indexed by `Reject as usize`. Fixed size, no allocation; this is
/// what the daemon publishes in telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RejectCounters {
    counts: [u64; Reject::COUNT],
}

impl RejectCounters {
    pub const fn new() -> Self {
        Self { counts: [0; Reject::COUNT] }
    }

    pub fn record(&mut self, r: Reject) {
        self.counts[r as usize] = self.counts[r as usize].wrapping_add(1);
    }

    pub const fn get(&self, r: Reject) -> u64 {
        self.counts[r as usize]
    }

    /// Raw array in `Reject::ALL` order (for a `#[repr(C)]` telemetry payload).
    pub const fn as_array(&self) -> &[u64; Reject::COUNT] {
        &self.counts
    }

    /// Frames dropped: every kind except `SkippedCounter`, which counts accepted frames.
    pub fn dropped(&self) -> u64 {
        Reject::ALL.iter().filter(|r| **r != Reject::SkippedCounter).map(|r| self.get(*r)).sum()
    }

    /// `(reject, count)` pairs in `Reject::ALL` order.
    pub fn iter(&self) -> impl Iterator<Item = (Reject, u64)> + '_ {
        Reject::ALL.into_iter().map(|r| (r, self.get(r)))
    }

    pub fn reset(&mut self) {
        *self = Self::new();
    }
}

/// The whole receive check for one bus: stateless `Codec::decode` plus alive-counter history,
/// with every reject (and every skip) recorded.
#[derive(Debug, Clone, Copy)]
pub struct RxValidator {
    codec: Codec,
    tracker: CounterTracker,
    rejects: RejectCounters,
    accepted: [u64; FrameKind::COUNT],
    lost: u64,
}

impl RxValidator {
    pub const fn new(codec: Codec) -> Self {
        Self {
            codec,
            tracker: CounterTracker::new(),
            rejects: RejectCounters::new(),
            accepted: [0; FrameKind::COUNT],
            lost: 0,
        }
    }

    pub const fn codec(&self) -> &Codec {
        &self.codec
    }

    /// Forget counter history (counts are kept: they are cumulative telemetry).
    pub fn reset(&mut self) {
        self.tracker.reset();
    }

    /// Forget one kind's counter history (e.g. after its deadline expired).
    pub fn reset_kind(&mut self, kind: FrameKind) {
        self.tracker.reset_kind(kind);
    }

    /// Checks and decodes one received frame. `Err` means: do not use it (already counted).
    /// A skipped counter is counted as `Reject::SkippedCounter` but the frame is returned `Ok`.
    pub fn accept(&mut self, f: &RawFrame) -> Result<Decoded, Reject> {
        let result = self.check(f);
        match result {
            Ok(d) => self.accepted[d.kind() as usize] += 1,
            Err(r) => self.rejects.record(r),
        }
        result
    }

    fn check(&mut self, f: &RawFrame) -> Result<Decoded, Reject> {
        let kind = self.codec.check_envelope(f)?;
        if let Some(counter) = Codec::counter_of(kind, f) {
            match self.tracker.check(kind, counter) {
                CounterCheck::Repeated | CounterCheck::Backward => {
                    return Err(Reject::RepeatedCounter)
                }
                CounterCheck::Skipped { lost } => {
                    self.rejects.record(Reject::SkippedCounter);
                    self.lost += u64::from(lost);
                }
                CounterCheck::First | CounterCheck::InOrder => {}
            }
        }
        self.codec.decode_payload(kind, f)
    }

    pub const fn rejects(&self) -> &RejectCounters {
        &self.rejects
    }

    /// Frames of `kind` accepted so far.
    pub const fn accepted(&self, kind: FrameKind) -> u64 {
        self.accepted[kind as usize]
    }

    /// Frames inferred lost from counter skips (sum of `CounterCheck::Skipped::lost`).
    pub const fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracker_classifies() {
        let mut t = CounterTracker::new();
        assert_eq!(t.check(FrameKind::Position, 14), CounterCheck::First);
        assert_eq!(t.check(FrameKind::Position, 15), CounterCheck::InOrder);
        assert_eq!(t.check(FrameKind::Position, 0), CounterCheck::InOrder, "wraps");
        assert_eq!(t.check(FrameKind::Position, 0), CounterCheck::Repeated);
        assert_eq!(t.check(FrameKind::Position, 3), CounterCheck::Skipped { lost: 2 });
        assert_eq!(
            t.check(FrameKind::Position, 2),
            CounterCheck::Backward,
            "an older frame: replay"
        );
        assert_eq!(
            t.check(FrameKind::Position, 4),
            CounterCheck::InOrder,
            "the replay did not move the history"
        );
        assert_eq!(
            t.check(FrameKind::Position, 12),
            CounterCheck::Skipped { lost: 7 },
            "8 ahead: 7 lost"
        );
        assert_eq!(
            t.check(FrameKind::Position, 5),
            CounterCheck::Backward,
            "9 ahead reads as 7 behind"
        );
        assert_eq!(
            t.check(FrameKind::Position, 6),
            CounterCheck::Skipped { lost: 0 },
            "two in a row: resynchronised"
        );
        assert_eq!(t.check(FrameKind::Position, 7), CounterCheck::InOrder);
        assert_eq!(t.check(FrameKind::Pressure, 2), CounterCheck::First, "kinds are separate");
        t.reset_kind(FrameKind::Position);
        assert_eq!(t.check(FrameKind::Position, 2), CounterCheck::First);
    }

    #[test]
    fn validator_counts_and_keeps_history_on_value_rejects() {
        use super::super::codec::PositionSample;
        let c = Codec::default();
        let mut v = RxValidator::new(c);
        let frame = |pos: f64, fault: bool, counter: u8| {
            c.encode_position(&PositionSample { position_m: pos, sensor_fault: fault, counter })
                .frame
        };
        assert!(v.accept(&frame(0.01, false, 5)).is_ok());
        assert_eq!(v.accept(&frame(0.01, false, 5)), Err(Reject::RepeatedCounter));
        assert_eq!(v.accept(&frame(0.01, true, 6)), Err(Reject::SensorFault));
        // Counter 6 was authentic, so 6 again is a repeat even though it was rejected for fault.
        assert_eq!(v.accept(&frame(0.01, false, 6)), Err(Reject::RepeatedCounter));
        let mut bad = frame(0.01, false, 7);
        bad.data[0] ^= 1;
        assert_eq!(v.accept(&bad), Err(Reject::BadCrc));
        // The corrupted 7 did not enter history: the real 7 is in order.
        assert!(v.accept(&frame(0.02, false, 7)).is_ok());
        assert!(v.accept(&frame(0.02, false, 10)).is_ok(), "skip is accepted");
        let r = v.rejects();
        assert_eq!(r.get(Reject::RepeatedCounter), 2);
        assert_eq!(r.get(Reject::SensorFault), 1);
        assert_eq!(r.get(Reject::BadCrc), 1);
        assert_eq!(r.get(Reject::SkippedCounter), 1);
        assert_eq!(r.dropped(), 4);
        assert_eq!(v.lost(), 2);
        assert_eq!(v.accepted(FrameKind::Position), 3);
        v.reset();
        assert!(v.accept(&frame(0.02, false, 10)).is_ok(), "after reset any counter is first");
    }
}
