//! What the loop thread tells the daemon's other threads (systemd notifier, command server)
//! each cycle: relaxed atomic stores only, so the loop never waits on them.
//!
//! A hung loop stops advancing `cycles`; a watcher that feeds a watchdog only while `cycles`
//! moves lets that watchdog fire (systemd `WatchdogSec=`, docs/daemon.md).

use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU64, AtomicU8, Ordering};
use std::sync::OnceLock;

use crate::rt::RtReport;

use crate::cycle::DaemonState;

/// Loop progress, written by the loop thread, read by anyone.
#[derive(Debug, Default)]
pub struct Heartbeat {
    cycles: AtomicU64,
    state: AtomicU8,
    fault_bits: AtomicU16,
    /// The loop thread finished its real-time set-up and entered the loop.
    running: AtomicBool,
    /// The loop was ready at least once: sensors fresh and no fault (enabled, or ready to be).
    was_ready: AtomicBool,
    /// Ready in the latest cycle.
    ready_now: AtomicBool,
    /// The loop left (stop, fault exit, or error).
    stopped: AtomicBool,
    /// What the loop thread's RT set-up obtained (set once, before `running`).
    rt: OnceLock<RtReport>,
}

/// One consistent-enough reading of the heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeartbeatView {
    pub cycles: u64,
    pub state: u8,
    pub fault_bits: u16,
    pub running: bool,
    /// Ready at least once (systemd's READY=1: the loop runs and the valve can be enabled).
    pub was_ready: bool,
    /// Ready in the latest cycle (sensors fresh, no fault).
    pub ready_now: bool,
    pub stopped: bool,
}

impl HeartbeatView {
    pub fn state(&self) -> DaemonState {
        DaemonState::from_code(self.state)
    }
}

impl Heartbeat {
    pub const fn new() -> Self {
        Self {
            cycles: AtomicU64::new(0),
            state: AtomicU8::new(DaemonState::Init as u8),
            fault_bits: AtomicU16::new(0),
            running: AtomicBool::new(false),
            was_ready: AtomicBool::new(false),
            ready_now: AtomicBool::new(false),
            stopped: AtomicBool::new(false),
            rt: OnceLock::new(),
        }
    }

    /// Loop thread, once, after its RT set-up and before the loop (allocates: not in the loop).
    pub fn set_rt_report(&self, report: RtReport) {
        let _ = self.rt.set(report);
    }

    /// What the RT set-up obtained, once the loop thread has done it.
    pub fn rt_report(&self) -> Option<&RtReport> {
        self.rt.get()
    }

    /// Loop thread: entered the loop after its RT set-up.
    pub fn set_running(&self) {
        self.running.store(true, Ordering::Release);
    }

    /// Loop thread, once per cycle (a few relaxed stores). `ready`: sensors fresh and no fault
    /// (`Cycle::ready_to_run`), whether or not an operator enabled the valve.
    #[inline]
    pub fn beat(&self, cycles: u64, state: DaemonState, fault_bits: u16, ready: bool) {
        self.state.store(state as u8, Ordering::Relaxed);
        self.fault_bits.store(fault_bits, Ordering::Relaxed);
        self.ready_now.store(ready, Ordering::Relaxed);
        if ready {
            self.was_ready.store(true, Ordering::Relaxed);
        }
        self.cycles.store(cycles, Ordering::Release);
    }

    /// Loop thread: left the loop.
    pub fn set_stopped(&self) {
        self.stopped.store(true, Ordering::Release);
    }

    pub fn view(&self) -> HeartbeatView {
        HeartbeatView {
            cycles: self.cycles.load(Ordering::Acquire),
            state: self.state.load(Ordering::Relaxed),
            fault_bits: self.fault_bits.load(Ordering::Relaxed),
            running: self.running.load(Ordering::Acquire),
            was_ready: self.was_ready.load(Ordering::Relaxed),
            ready_now: self.ready_now.load(Ordering::Relaxed),
            stopped: self.stopped.load(Ordering::Acquire),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cycle::FaultKind;

    #[test]
    fn view_follows_beats() {
        let h = Heartbeat::new();
        assert!(!h.view().running);
        h.set_running();
        h.beat(5, DaemonState::WaitingForSensors, 0, false);
        let v = h.view();
        assert_eq!((v.cycles, v.state(), v.was_ready), (5, DaemonState::WaitingForSensors, false));
        // Disabled by the operator with fresh sensors: ready, not enabled.
        h.beat(6, DaemonState::WaitingForSensors, 0, true);
        assert!(h.view().was_ready && h.view().ready_now);
        h.beat(7, DaemonState::Fault, FaultKind::StalePosition.bit(), false);
        let v = h.view();
        assert_eq!(
            (v.cycles, v.state(), v.fault_bits, v.was_ready, v.ready_now),
            (7, DaemonState::Fault, 1, true, false)
        );
    }
}
