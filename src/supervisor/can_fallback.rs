//! The supervisor's own safe setpoint on CAN, for when the daemon does not answer: the valve
//! frame of the project's codec with enable = false, mode Safe and `safety.safe_command_v`,
//! repeated at `can_fallback.rate_hz`. The valve amplifier's watchdog stays the last line.
//!
//! Alive counter: receivers (ehs-plant's `RxValidator`, a real amplifier) reject a valve frame
//! whose counter repeats the previous one of that kind, whoever sent it. So the supervisor
//! listens to the valve id and continues the sequence from the last counter seen on the bus
//! ([`CounterFollower`]): its first frame is "in order" after the daemon's last one.

use crate::can::{next_counter, CanProtocol, Codec, FrameKind, RawFrame, ValveMode, ValveSetpoint};
use crate::can_socket::{CanBus, CanBusError, SendOutcome};

/// Alive counter of the valve frames on the bus, followed so our frames continue it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterFollower {
    last: Option<u8>,
}

impl CounterFollower {
    /// A valve frame someone else sent (our own frames do not loop back to our socket).
    pub fn observe(&mut self, counter: u8) {
        self.last = Some(counter & 0x0F);
    }

    /// The counter for our next frame (remembered as the last one).
    pub fn take_next(&mut self) -> u8 {
        let c = self.last.map_or(0, next_counter);
        self.last = Some(c);
        c
    }
}

/// Counters of the fallback.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FallbackCounts {
    pub frames_sent: u64,
    pub frames_dropped: u64,
    pub link_down: u64,
    pub send_errors: u64,
    /// Valve frames of others (the daemon) seen on the bus.
    pub valve_frames_seen: u64,
}

/// The safe setpoint for `counter` (`safe_command_v` in the model's volts, sent as %; the
/// amplifier ignores it in a Safe frame and centres the spool).
pub fn safe_setpoint(codec: &Codec, safe_command_v: f64, counter: u8) -> ValveSetpoint {
    ValveSetpoint { counter, ..codec.setpoint_v(safe_command_v, false, ValveMode::Safe) }
}

/// A SocketCAN writer of the safe setpoint.
pub struct CanFallback {
    bus: CanBus,
    codec: Codec,
    safe_command_v: f64,
    period_ns: u64,
    next_due_ns: u64,
    follower: CounterFollower,
    counts: FallbackCounts,
}

impl CanFallback {
    /// Opens `ifname`, receiving only the valve id (to follow its counter).
    pub fn open(
        ifname: &str,
        proto: CanProtocol,
        safe_command_v: f64,
        rate_hz: f64,
    ) -> Result<Self, String> {
        let codec = Codec::new(proto).map_err(|e| format!("can: {e}"))?;
        let bus = CanBus::open(ifname).map_err(|e: CanBusError| format!("can_fallback: {e}"))?;
        bus.set_filters(&[codec.id(FrameKind::Valve)]).map_err(|e| format!("can_fallback: {e}"))?;
        Ok(Self {
            bus,
            codec,
            safe_command_v,
            period_ns: (1e9 / rate_hz) as u64,
            next_due_ns: 0,
            follower: CounterFollower::default(),
            counts: FallbackCounts::default(),
        })
    }

    pub fn ifname(&self) -> &str {
        self.bus.ifname()
    }

    pub fn counts(&self) -> FallbackCounts {
        self.counts
    }

    /// Reads every queued valve frame and follows its counter (call every tick).
    pub fn observe_bus(&mut self) {
        while let Ok(Some(f)) = self.bus.recv_raw() {
            if self.codec.check_envelope(&f) == Ok(FrameKind::Valve) {
                if let Some(c) = Codec::counter_of(FrameKind::Valve, &f) {
                    self.follower.observe(c);
                    self.counts.valve_frames_seen += 1;
                }
            }
        }
    }

    /// The next safe frame.
    pub fn next_frame(&mut self) -> RawFrame {
        let sp = safe_setpoint(&self.codec, self.safe_command_v, self.follower.take_next());
        self.codec.encode_valve(&sp).frame
    }

    /// While `active`, sends the safe setpoint once per period (the first at once).
    pub fn tick(&mut self, now_ns: u64, active: bool) {
        if !active {
            self.next_due_ns = 0;
            return;
        }
        if now_ns < self.next_due_ns {
            return;
        }
        self.next_due_ns = now_ns + self.period_ns;
        let f = self.next_frame();
        match self.bus.send_raw(&f) {
            Ok(SendOutcome::Sent) => self.counts.frames_sent += 1,
            Ok(SendOutcome::Dropped) => self.counts.frames_dropped += 1,
            Ok(SendOutcome::LinkDown) => self.counts.link_down += 1,
            Err(_) => self.counts.send_errors += 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::{Decoded, Reject, RxValidator};

    /// The plant's receive check accepts the supervisor's frames after the daemon's, whatever
    /// counter the daemon stopped at, and decodes them as the safe setpoint.
    #[test]
    fn frames_continue_the_daemons_counter_and_decode_as_safe() {
        let codec = Codec::default();
        for stop_at in 0..40u8 {
            let mut plant = RxValidator::new(codec);
            let mut follower = CounterFollower::default();
            let mut c = 0u8;
            for _ in 0..=stop_at {
                let sp = ValveSetpoint {
                    command_pct: 0.3,
                    enable: true,
                    mode: ValveMode::ClosedLoop,
                    counter: c,
                };
                assert!(plant.accept(&codec.encode_valve(&sp).frame).is_ok());
                follower.observe(c);
                c = next_counter(c);
            }
            for _ in 0..20 {
                let f = codec.encode_valve(&safe_setpoint(&codec, 0.0, follower.take_next())).frame;
                match plant.accept(&f) {
                    Ok(Decoded::Valve(v)) => {
                        assert!(!v.enable);
                        assert_eq!((v.mode, v.command_pct), (ValveMode::Safe, 0.0));
                    }
                    other => panic!("stopped at {stop_at}: {other:?}"),
                }
            }
            assert_eq!(plant.rejects().get(Reject::SkippedCounter), 0, "in order, not skipped");
            assert_eq!(plant.rejects().dropped(), 0);
        }
    }

    #[test]
    fn a_counter_started_blind_is_accepted_as_first() {
        let codec = Codec::default();
        let mut plant = RxValidator::new(codec);
        let mut f = CounterFollower::default();
        for _ in 0..3 {
            assert!(plant
                .accept(&codec.encode_valve(&safe_setpoint(&codec, 0.1, f.take_next())).frame)
                .is_ok());
        }
    }
}
