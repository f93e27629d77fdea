//! From trips to requests: asks the daemon to hold, release or interlock over the command
//! service and watches that it did; an interlock the daemon does not confirm in time (no
//! answer, a `Timeout` answer, a send that fails, stale telemetry) engages the CAN fallback,
//! which stays on until the daemon reports the interlock latched.
//!
//! Pure state machine: the command path is the [`CommandPort`] trait (iceoryx2 in the binary,
//! a fake in the tests), time is `now_ns`.

use super::config::Action;
use super::rules::{Limit, Transition};
use crate::telemetry::codes::DaemonState;
use crate::telemetry::command::SOURCE_SUPERVISOR;
use crate::telemetry::sample::{FLAG_HOLD, FLAG_INTERLOCK};
use crate::telemetry::status::{STATUS_HOLD, STATUS_INTERLOCK};
use crate::telemetry::{
    CommandKind, CommandRequest, CommandResponse, CommandResult, TelemetrySample,
};

const STATE_FAULT: u8 = DaemonState::Fault as u8;

/// One request at a time to the daemon.
pub trait CommandPort {
    /// Sends a request; `Err` if it could not be sent (no server, queue full, IPC error).
    fn send(&mut self, req: &CommandRequest) -> Result<(), String>;
    /// The answer to the request in flight, once it arrived.
    fn poll(&mut self) -> Option<CommandResponse>;
    /// Gives up on the request in flight.
    fn abandon(&mut self);
}

/// What happened, for the log.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionEvent {
    Sent {
        kind: CommandKind,
        reason: &'static str,
    },
    Answered {
        kind: CommandKind,
        result: CommandResult,
        message: String,
    },
    /// No answer within `command_timeout_ms` (or the daemon's own `Timeout` answer).
    TimedOut {
        kind: CommandKind,
    },
    SendFailed {
        kind: CommandKind,
        error: String,
    },
    /// The daemon reported the interlock (or its fault state) latched.
    InterlockConfirmed,
    FallbackOn {
        reason: &'static str,
    },
    FallbackOff,
}

/// Counters for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ActionCounts {
    pub hold_sent: u64,
    pub release_sent: u64,
    pub interlock_sent: u64,
    pub answered_ok: u64,
    pub answered_rejected: u64,
    pub timeouts: u64,
    pub send_failures: u64,
    pub fallback_engaged: u64,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    kind: CommandKind,
    sent_ns: u64,
}

/// The supervisor's side of the graded ladder.
#[derive(Debug, Clone)]
pub struct Actions {
    command_timeout_ns: u64,
    release_after_ns: Option<u64>,
    pending: Option<Pending>,
    /// An interlock is wanted and not yet confirmed by the daemon.
    need_interlock: bool,
    need_interlock_reason: &'static str,
    need_hold: bool,
    need_release: bool,
    /// The supervisor's hold is in force: cycle it was applied in.
    hold_cycle: Option<u64>,
    hold_clear_since: Option<u64>,
    fallback: bool,
    /// After a failed send: no new request before this.
    retry_at_ns: Option<u64>,
    counts: ActionCounts,
}

fn reason_of(limit: Limit) -> &'static str {
    limit.name()
}

impl Actions {
    pub fn new(command_timeout_ms: f64, release_after_ms: Option<f64>) -> Self {
        Self {
            command_timeout_ns: (command_timeout_ms * 1e6) as u64,
            release_after_ns: release_after_ms.map(|t| (t * 1e6) as u64),
            pending: None,
            need_interlock: false,
            need_interlock_reason: "",
            need_hold: false,
            need_release: false,
            hold_cycle: None,
            hold_clear_since: None,
            fallback: false,
            retry_at_ns: None,
            counts: ActionCounts::default(),
        }
    }

    /// The safe setpoint must go on CAN (the daemon did not confirm an interlock).
    pub fn fallback_active(&self) -> bool {
        self.fallback
    }

    /// An interlock is wanted and not confirmed yet.
    pub fn interlock_pending(&self) -> bool {
        self.need_interlock
    }

    pub fn counts(&self) -> ActionCounts {
        self.counts
    }

    /// A limit tripped or cleared.
    pub fn on_transition(&mut self, t: &Transition) {
        if !t.tripped {
            return;
        }
        match t.action {
            Action::Interlock => {
                self.need_interlock = true;
                self.need_interlock_reason = reason_of(t.limit);
                self.need_hold = false;
                self.need_release = false;
            }
            Action::Hold if !self.need_interlock => {
                self.need_hold = true;
                self.need_release = false;
                self.hold_clear_since = None;
            }
            _ => {}
        }
    }

    /// A new telemetry sample: the daemon's own report of hold and interlock.
    pub fn on_telemetry(&mut self, s: &TelemetrySample, ev: &mut Vec<ActionEvent>) {
        let safe = s.flags & FLAG_INTERLOCK != 0 || s.state == STATE_FAULT;
        if safe {
            self.confirm_interlock(ev);
        }
        if s.flags & FLAG_HOLD != 0 {
            self.need_hold = false;
        } else if let Some(c) = self.hold_cycle {
            if s.cycle > c && self.pending.is_none_or(|p| p.kind != CommandKind::Hold) {
                // Released by someone else (the operator) or lost with a daemon restart.
                self.hold_cycle = None;
                self.need_release = false;
            }
        }
    }

    fn confirm_interlock(&mut self, ev: &mut Vec<ActionEvent>) {
        if self.need_interlock {
            self.need_interlock = false;
            ev.push(ActionEvent::InterlockConfirmed);
        }
        if self.fallback {
            self.fallback = false;
            ev.push(ActionEvent::FallbackOff);
        }
    }

    fn engage_fallback(&mut self, reason: &'static str, ev: &mut Vec<ActionEvent>) {
        if !self.fallback {
            self.fallback = true;
            self.counts.fallback_engaged += 1;
            ev.push(ActionEvent::FallbackOn { reason });
        }
    }

    /// The daemon did not answer `kind`: an unanswered hold escalates to an interlock, an
    /// unanswered interlock engages the fallback.
    fn unanswered(&mut self, kind: CommandKind, ev: &mut Vec<ActionEvent>) {
        match kind {
            CommandKind::Interlock => self.engage_fallback("interlock not confirmed", ev),
            CommandKind::Hold => {
                self.need_hold = false;
                self.need_interlock = true;
                self.need_interlock_reason = "hold not answered";
            }
            _ => {}
        }
    }

    fn answered(&mut self, kind: CommandKind, r: &CommandResponse, ev: &mut Vec<ActionEvent>) {
        let result = r.command_result().unwrap_or(CommandResult::Rejected);
        ev.push(ActionEvent::Answered { kind, result, message: r.message().to_owned() });
        match result {
            CommandResult::Ok => self.counts.answered_ok += 1,
            CommandResult::Rejected => self.counts.answered_rejected += 1,
            CommandResult::Timeout => self.counts.timeouts += 1,
        }
        let safe = r.flags & STATUS_INTERLOCK != 0 || r.state == STATE_FAULT;
        match kind {
            CommandKind::Interlock if result == CommandResult::Ok || safe => {
                self.confirm_interlock(ev)
            }
            // Rejected or not taken by the loop: the valve is not known to be safe.
            CommandKind::Interlock => self.unanswered(kind, ev),
            CommandKind::Hold if result == CommandResult::Ok || r.flags & STATUS_HOLD != 0 => {
                self.need_hold = false;
                self.hold_cycle = Some(r.cycle);
            }
            CommandKind::Hold if result == CommandResult::Timeout => self.unanswered(kind, ev),
            // A rejected hold (e.g. the daemon is not enabled): nothing to freeze.
            CommandKind::Hold => self.need_hold = false,
            CommandKind::Release => {
                self.need_release = false;
                if result == CommandResult::Ok {
                    self.hold_cycle = None;
                }
            }
            _ => {}
        }
    }

    /// Runs the ladder: collects the answer in flight or times it out, then sends what is
    /// still needed. `hold_limits_tripped`: a hold-level limit is still tripped.
    pub fn tick(
        &mut self,
        now_ns: u64,
        hold_limits_tripped: bool,
        port: &mut dyn CommandPort,
        ev: &mut Vec<ActionEvent>,
    ) {
        if let Some(p) = self.pending {
            if let Some(r) = port.poll() {
                self.pending = None;
                self.answered(p.kind, &r, ev);
            } else if now_ns.saturating_sub(p.sent_ns) > self.command_timeout_ns {
                self.pending = None;
                port.abandon();
                self.counts.timeouts += 1;
                ev.push(ActionEvent::TimedOut { kind: p.kind });
                self.unanswered(p.kind, ev);
            }
        }

        // Automatic release of the supervisor's own hold.
        if let (Some(after), Some(_)) = (self.release_after_ns, self.hold_cycle) {
            if hold_limits_tripped || self.need_interlock {
                self.hold_clear_since = None;
            } else {
                let since = *self.hold_clear_since.get_or_insert(now_ns);
                if now_ns.saturating_sub(since) >= after && !self.need_release {
                    self.need_release = true;
                }
            }
        }

        if self.pending.is_some() || self.retry_at_ns.is_some_and(|t| now_ns < t) {
            return;
        }
        let (kind, reason) = if self.need_interlock {
            (CommandKind::Interlock, self.need_interlock_reason)
        } else if self.need_hold {
            (CommandKind::Hold, "hold-level limit")
        } else if self.need_release {
            (CommandKind::Release, "hold-level limits clear")
        } else {
            return;
        };
        // Applied within the answer's timeout or never: a late hold or interlock cannot
        // surprise the ladder after it moved on.
        let req = CommandRequest::new(kind, SOURCE_SUPERVISOR)
            .with_deadline_ns(now_ns.saturating_add(self.command_timeout_ns));
        match kind {
            CommandKind::Interlock => self.counts.interlock_sent += 1,
            CommandKind::Hold => self.counts.hold_sent += 1,
            _ => self.counts.release_sent += 1,
        }
        match port.send(&req) {
            Ok(()) => {
                self.pending = Some(Pending { kind, sent_ns: now_ns });
                ev.push(ActionEvent::Sent { kind, reason });
            }
            Err(error) => {
                self.counts.send_failures += 1;
                ev.push(ActionEvent::SendFailed { kind, error });
                if kind == CommandKind::Release {
                    self.need_release = false;
                }
                self.unanswered(kind, ev);
                // Try again after a timeout, not at every tick.
                self.retry_at_ns = Some(now_ns + self.command_timeout_ns);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// A daemon in the test: records requests and answers them (or not).
    #[derive(Default)]
    struct FakeDaemon {
        sent: Vec<CommandKind>,
        answer: Option<CommandResponse>,
        fail_send: bool,
        in_flight: bool,
    }

    impl CommandPort for FakeDaemon {
        fn send(&mut self, req: &CommandRequest) -> Result<(), String> {
            assert_eq!(req.source, SOURCE_SUPERVISOR);
            if self.fail_send {
                return Err("no server".into());
            }
            self.sent.push(req.command_kind().unwrap());
            self.in_flight = true;
            Ok(())
        }
        fn poll(&mut self) -> Option<CommandResponse> {
            if self.in_flight {
                let a = self.answer;
                if a.is_some() {
                    self.in_flight = false;
                }
                a
            } else {
                None
            }
        }
        fn abandon(&mut self) {
            self.in_flight = false;
        }
    }

    fn trip(limit: Limit, action: Action) -> Transition {
        Transition { limit, tripped: true, action, value: 1.0, threshold: 0.5 }
    }

    fn ok(flags: u8) -> CommandResponse {
        let mut r = CommandResponse::new(CommandResult::Ok, "done");
        r.flags = flags;
        r.cycle = 10;
        r
    }

    #[test]
    fn an_interlock_trip_sends_one_interlock_and_is_confirmed_by_the_answer() {
        let mut a = Actions::new(100.0, None);
        let mut d = FakeDaemon { answer: Some(ok(STATUS_INTERLOCK)), ..Default::default() };
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::Position, Action::Interlock));
        for k in 0..10 {
            a.tick(k * MS, false, &mut d, &mut ev);
        }
        assert_eq!(d.sent, [CommandKind::Interlock]);
        assert!(!a.interlock_pending() && !a.fallback_active());
        assert!(ev.contains(&ActionEvent::InterlockConfirmed), "{ev:?}");
        assert_eq!(a.counts().answered_ok, 1);
    }

    #[test]
    fn an_unanswered_interlock_engages_the_fallback_until_telemetry_shows_it() {
        let mut a = Actions::new(100.0, None);
        let mut d = FakeDaemon::default();
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::Stale, Action::Interlock));
        a.tick(0, false, &mut d, &mut ev);
        a.tick(100 * MS, false, &mut d, &mut ev);
        assert!(!a.fallback_active(), "not before the timeout");
        a.tick(101 * MS, false, &mut d, &mut ev);
        assert!(a.fallback_active());
        assert!(ev.contains(&ActionEvent::TimedOut { kind: CommandKind::Interlock }));
        // It keeps asking, once per timeout: at 0, 101, 202 and 303 ms.
        for k in 102..400 {
            a.tick(k * MS, false, &mut d, &mut ev);
        }
        assert_eq!(d.sent.len(), 4, "{:?}", d.sent);
        assert_eq!(a.counts().fallback_engaged, 1);
        // Telemetry without the interlock changes nothing; with it, the fallback ends.
        a.on_telemetry(&TelemetrySample { cycle: 5, ..Default::default() }, &mut ev);
        assert!(a.fallback_active());
        a.on_telemetry(
            &TelemetrySample { cycle: 6, flags: FLAG_INTERLOCK, ..Default::default() },
            &mut ev,
        );
        assert!(!a.fallback_active() && !a.interlock_pending());
        assert_eq!(ev.last(), Some(&ActionEvent::FallbackOff));
    }

    #[test]
    fn a_rejected_interlock_is_not_safe_but_a_fault_state_is() {
        let mut a = Actions::new(100.0, None);
        let mut d = FakeDaemon {
            answer: Some(CommandResponse::new(CommandResult::Rejected, "no")),
            ..Default::default()
        };
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::Pressure, Action::Interlock));
        a.tick(0, false, &mut d, &mut ev);
        a.tick(MS, false, &mut d, &mut ev);
        assert!(a.fallback_active() && a.interlock_pending());
        let mut fault = CommandResponse::new(CommandResult::Rejected, "already in fault");
        fault.state = STATE_FAULT;
        d.answer = Some(fault);
        a.tick(200 * MS, false, &mut d, &mut ev);
        a.tick(201 * MS, false, &mut d, &mut ev);
        assert!(!a.fallback_active() && !a.interlock_pending(), "{ev:?}");
    }

    #[test]
    fn a_failed_send_counts_as_unanswered_and_is_retried_after_the_timeout() {
        let mut a = Actions::new(50.0, None);
        let mut d = FakeDaemon { fail_send: true, ..Default::default() };
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::Position, Action::Interlock));
        for k in 0..=120 {
            a.tick(k * MS, false, &mut d, &mut ev);
        }
        assert!(a.fallback_active());
        assert_eq!(a.counts().send_failures, 3, "at 0, 50 and 100 ms");
    }

    #[test]
    fn hold_then_automatic_release_once_clear() {
        let mut a = Actions::new(100.0, Some(500.0));
        let mut d = FakeDaemon { answer: Some(ok(STATUS_HOLD)), ..Default::default() };
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::TrackingError, Action::Hold));
        a.tick(0, true, &mut d, &mut ev);
        a.tick(MS, true, &mut d, &mut ev);
        assert_eq!(d.sent, [CommandKind::Hold]);
        // Still tripped: no release however long.
        for k in 2..2000 {
            a.tick(k * MS, true, &mut d, &mut ev);
        }
        assert_eq!(d.sent.len(), 1);
        // Clear for 500 ms: one release.
        d.answer = Some(ok(0));
        for k in 2000..3000 {
            a.tick(k * MS, false, &mut d, &mut ev);
        }
        assert_eq!(d.sent, [CommandKind::Hold, CommandKind::Release]);
        assert_eq!(a.counts().release_sent, 1);
    }

    #[test]
    fn an_unanswered_hold_escalates_to_interlock() {
        let mut a = Actions::new(100.0, None);
        let mut d = FakeDaemon::default();
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::TrackingError, Action::Hold));
        for k in 0..150 {
            a.tick(k * MS, true, &mut d, &mut ev);
        }
        assert_eq!(d.sent, [CommandKind::Hold, CommandKind::Interlock]);
        assert!(!a.fallback_active());
        for k in 150..250 {
            a.tick(k * MS, true, &mut d, &mut ev);
        }
        assert!(a.fallback_active());
    }

    #[test]
    fn indicate_sends_nothing_and_a_hold_released_by_the_operator_is_forgotten() {
        let mut a = Actions::new(100.0, Some(0.0));
        let mut d = FakeDaemon { answer: Some(ok(STATUS_HOLD)), ..Default::default() };
        let mut ev = Vec::new();
        a.on_transition(&trip(Limit::OverrunRate, Action::Indicate));
        a.tick(0, false, &mut d, &mut ev);
        assert!(d.sent.is_empty());
        a.on_transition(&trip(Limit::TrackingError, Action::Hold));
        a.tick(MS, true, &mut d, &mut ev);
        a.tick(2 * MS, true, &mut d, &mut ev);
        // The operator released it: telemetry after the hold's cycle shows no hold.
        a.on_telemetry(&TelemetrySample { cycle: 11, ..Default::default() }, &mut ev);
        a.tick(3 * MS, false, &mut d, &mut ev);
        assert_eq!(d.sent, [CommandKind::Hold], "no release of a hold no longer in force");
    }
}
