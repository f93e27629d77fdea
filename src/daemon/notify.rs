//! systemd integration of ehsd (`Type=notify`, `WatchdogSec=`), on a thread of its own that
//! only reads the loop's [`Heartbeat`]: the loop never waits for it.
//!
//! - `READY=1` once the loop thread finished its RT set-up, entered the loop and saw both
//!   sensors fresh in one cycle without a fault: "started" means "ready to enable", not
//!   "enabled". The valve stays off until `ehs-ctl enable` (`safety.start_enabled = false`, the
//!   default), so a start without an operator must not wait for the enable (`TimeoutStartSec=`).
//! - `WATCHDOG=1` only if the cycle count advanced since the previous check, so a hung or
//!   stopped loop (`kill -STOP`, a deadlock, a driver stuck in the kernel) lets the watchdog fire
//!   even though this thread is fine. Checks run every `WATCHDOG_USEC / 4`: three checks in a row
//!   may see no progress (a stall under emulation) before systemd's deadline.
//! - `STATUS=` says what the loop does ("enabled, cycle N, SCHED_FIFO 80, mlockall, can vcan0").
//! - `STOPPING=1` as soon as the loop left, and a last `STATUS=` with the exit reason.
//! - Optionally a live status file (`--status-file`, JSON, rewritten atomically each check): the
//!   same view plus the RT report, so a test or an operator can see that the unit's sandbox did
//!   not cost SCHED_FIFO, mlockall or the CAN socket.
//!
//! Without `NOTIFY_SOCKET` (not under systemd) the messages are no-ops (`sd_notify::notify`).
//! The decisions are the pure [`Decider::step`], unit-tested without a clock.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use sd_notify::NotifyState;
use serde::Serialize;

use super::heartbeat::{Heartbeat, HeartbeatView};
use super::Status;
use crate::config::{AxisConfig, BusKind};
use crate::cycle::{DaemonState, FaultKind};
use crate::rt::{RtReport, SchedPolicy};

/// What the bus side of the daemon is, for the status text and file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BusInfo {
    /// `"can"` or `"sim"`.
    pub kind: &'static str,
    /// SocketCAN interface (`kind = "can"` only).
    pub interface: Option<String>,
}

impl BusInfo {
    pub fn of(cfg: &AxisConfig) -> Self {
        match cfg.bus.kind {
            BusKind::Can => Self { kind: "can", interface: Some(cfg.bus.interface.clone()) },
            BusKind::Sim => Self { kind: "sim", interface: None },
        }
    }

    fn label(&self) -> String {
        match &self.interface {
            Some(i) => format!("{} {i}", self.kind),
            None => self.kind.to_owned(),
        }
    }
}

/// "SCHED_FIFO 80, mlockall" / "SCHED_OTHER, no mlockall".
pub fn rt_label(rt: &RtReport) -> String {
    let sched = match rt.policy {
        SchedPolicy::Fifo => format!("SCHED_FIFO {}", rt.priority),
        SchedPolicy::RoundRobin => format!("SCHED_RR {}", rt.priority),
        p => format!("SCHED_{}", format!("{p:?}").to_uppercase()),
    };
    let lock = if rt.memory_locked { "mlockall" } else { "no mlockall" };
    format!("{sched}, {lock}")
}

/// The `STATUS=` text for one view of the loop. `progressed`: the cycle count moved since the
/// previous check.
pub fn status_text(
    v: &HeartbeatView,
    progressed: bool,
    rt: Option<&RtReport>,
    bus: &BusInfo,
) -> String {
    let what = if v.stopped {
        match FaultKind::of_bits(v.fault_bits) {
            Some(f) => format!("stopped after {} cycles, fault {} latched", v.cycles, f.name()),
            None => format!("stopped after {} cycles", v.cycles),
        }
    } else if !v.running {
        "real-time set-up".to_owned()
    } else if !progressed && v.cycles > 0 {
        format!("loop not progressing, stuck at cycle {}", v.cycles)
    } else {
        match v.state() {
            DaemonState::Init | DaemonState::WaitingForSensors if v.ready_now => {
                format!("ready, valve off until `ehs-ctl enable`, cycle {}", v.cycles)
            }
            DaemonState::Init | DaemonState::WaitingForSensors => {
                format!("waiting for sensors, cycle {}", v.cycles)
            }
            DaemonState::Enabled => format!("enabled, cycle {}, no fault", v.cycles),
            DaemonState::Fault => match FaultKind::of_bits(v.fault_bits) {
                Some(f) => format!("fault {} latched, valve safe, cycle {}", f.name(), v.cycles),
                None => format!("fault latched, valve safe, cycle {}", v.cycles),
            },
        }
    };
    match rt {
        Some(r) => format!("{what}; {}, {}", rt_label(r), bus.label()),
        None => format!("{what}; {}", bus.label()),
    }
}

/// Messages to send after one check.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Messages {
    pub ready: bool,
    pub watchdog: bool,
    pub stopping: bool,
    /// Only when the text changed.
    pub status: Option<String>,
}

impl Messages {
    /// The sd_notify states, in the order systemd should see them.
    pub fn states(&self) -> Vec<NotifyState<'_>> {
        let mut s = Vec::with_capacity(4);
        if let Some(t) = &self.status {
            s.push(NotifyState::Status(t));
        }
        if self.ready {
            s.push(NotifyState::Ready);
        }
        if self.watchdog {
            s.push(NotifyState::Watchdog);
        }
        if self.stopping {
            s.push(NotifyState::Stopping);
        }
        s
    }

    pub fn is_empty(&self) -> bool {
        !self.ready && !self.watchdog && !self.stopping && self.status.is_none()
    }
}

/// The notifier's memory between checks; [`Decider::step`] is the whole decision logic.
#[derive(Debug, Clone, Default)]
pub struct Decider {
    last_cycles: u64,
    ready_sent: bool,
    stopping_sent: bool,
    last_status: Option<String>,
    last_progressed: bool,
}

impl Decider {
    pub fn new() -> Self {
        Self::default()
    }

    /// `READY=1` has been sent.
    pub fn ready_sent(&self) -> bool {
        self.ready_sent
    }

    /// The loop made progress between the previous check and this one.
    pub fn progressed(&self) -> bool {
        self.last_progressed
    }

    /// One check: given the current view, which messages go to systemd.
    pub fn step(&mut self, v: &HeartbeatView, rt: Option<&RtReport>, bus: &BusInfo) -> Messages {
        let live = v.running && !v.stopped;
        let progressed = v.cycles > self.last_cycles;
        self.last_cycles = self.last_cycles.max(v.cycles);
        self.last_progressed = live && progressed;
        let mut m = Messages {
            // Liveness of the loop, whatever its state (a latched fault still sends the safe
            // setpoint every cycle): only a loop that runs its cycles feeds the watchdog.
            watchdog: live && progressed,
            ..Messages::default()
        };
        if !self.ready_sent && live && v.was_ready {
            m.ready = true;
            self.ready_sent = true;
        }
        if v.stopped && !self.stopping_sent {
            m.stopping = true;
            self.stopping_sent = true;
        }
        let text = status_text(v, progressed, rt, bus);
        if self.last_status.as_deref() != Some(&text) {
            m.status = Some(text.clone());
            self.last_status = Some(text);
        }
        m
    }

    /// The messages after the loop returned: `STOPPING=1` (if not sent yet) and the exit status.
    pub fn finish(&mut self, status: Option<&Status>, error: Option<&str>) -> Messages {
        let text = match (status, error) {
            (_, Some(e)) => format!("start-up failed: {e}"),
            (Some(s), None) => match s.fault {
                Some(f) => format!(
                    "stopped ({:?}) after {} cycles, fault {} latched, exit {}",
                    s.exit_reason,
                    s.cycles,
                    f.name(),
                    s.exit_code
                )
                .to_lowercase(),
                None => format!(
                    "stopped ({:?}) after {} cycles, exit {}",
                    s.exit_reason, s.cycles, s.exit_code
                )
                .to_lowercase(),
            },
            (None, None) => "stopped".to_owned(),
        };
        let m = Messages {
            stopping: !self.stopping_sent,
            status: Some(text.clone()),
            ..Messages::default()
        };
        self.stopping_sent = true;
        self.last_status = Some(text);
        m
    }
}

/// The live status file (`--status-file`): what ehsd itself observed.
#[derive(Debug, Clone, Serialize)]
pub struct LiveStatus<'a> {
    pub pid: u32,
    /// `running` (loop entered), `ready` (READY=1 sent), `stopped` (loop left).
    pub running: bool,
    pub ready: bool,
    pub stopped: bool,
    pub state: DaemonState,
    pub fault: Option<FaultKind>,
    pub cycles: u64,
    /// The cycle count moved since the previous check.
    pub progressing: bool,
    pub status: &'a str,
    /// `WATCHDOG_USEC` systemd gave us (None: no watchdog).
    pub watchdog_usec: Option<u64>,
    pub bus: &'a BusInfo,
    /// The CAN socket is open: the bus is SocketCAN and the loop runs (ehsd opens the socket
    /// before it starts the loop thread and exits 1 if it cannot).
    pub can_socket_open: bool,
    pub rt: Option<&'a RtReport>,
    pub rt_is_realtime: bool,
    /// The final JSON status (after the loop returned).
    pub exit: Option<&'a Status>,
}

/// Writes `text` to `path` atomically (temp file in the same folder, then rename).
fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
    }
    std::fs::rename(&tmp, path)
}

/// Options of the notifier thread.
#[derive(Debug, Clone)]
pub struct NotifyOptions {
    pub status_file: Option<PathBuf>,
    pub bus: BusInfo,
}

struct Shared {
    hb: Arc<Heartbeat>,
    opts: NotifyOptions,
    watchdog: Option<Duration>,
    quit: AtomicBool,
}

impl Shared {
    fn check(&self, d: &mut Decider, exit: Option<&Status>, finish: Option<Messages>) {
        let v = self.hb.view();
        let rt = self.hb.rt_report();
        let m = match finish {
            Some(m) => m,
            None => d.step(&v, rt, &self.opts.bus),
        };
        if !m.is_empty() {
            // Best effort: systemd not listening (or no NOTIFY_SOCKET) must not stop the daemon.
            if let Err(e) = sd_notify::notify(&m.states()) {
                tracing::debug!("sd_notify: {e}");
            }
        }
        if let Some(p) = &self.opts.status_file {
            let status = d.last_status.clone().unwrap_or_default();
            let live = LiveStatus {
                pid: std::process::id(),
                running: v.running,
                ready: d.ready_sent(),
                stopped: v.stopped || exit.is_some(),
                state: v.state(),
                fault: FaultKind::of_bits(v.fault_bits),
                cycles: v.cycles,
                progressing: d.progressed(),
                status: &status,
                watchdog_usec: self.watchdog.map(|w| w.as_micros() as u64),
                bus: &self.opts.bus,
                can_socket_open: self.opts.bus.kind == "can" && v.running && !v.stopped,
                rt,
                rt_is_realtime: rt.is_some_and(RtReport::is_realtime),
                exit,
            };
            let json = serde_json::to_string(&live).expect("status serialises");
            if let Err(e) = write_atomic(p, &format!("{json}\n")) {
                tracing::warn!("--status-file {}: {e}", p.display());
            }
        }
    }
}

/// The running notifier; [`Notifier::finish`] ends it.
pub struct Notifier {
    shared: Arc<Shared>,
    decider: Arc<std::sync::Mutex<Decider>>,
    thread: Option<JoinHandle<()>>,
}

/// How often the thread looks at the heartbeat: a quarter of the watchdog period (at least
/// 10 ms), else once a second for the status text and file.
pub fn check_period(watchdog: Option<Duration>) -> Duration {
    match watchdog {
        Some(w) => (w / 4).clamp(Duration::from_millis(10), Duration::from_secs(1)),
        None => Duration::from_secs(1),
    }
}

impl Notifier {
    /// Starts the thread (`ehsd-notify`). Without NOTIFY_SOCKET and without a status file it
    /// starts nothing and `finish` is a no-op.
    pub fn spawn(hb: Arc<Heartbeat>, opts: NotifyOptions) -> std::io::Result<Self> {
        let watchdog = sd_notify::watchdog_enabled();
        let shared = Arc::new(Shared { hb, opts, watchdog, quit: AtomicBool::new(false) });
        let decider = Arc::new(std::sync::Mutex::new(Decider::new()));
        let active =
            std::env::var_os("NOTIFY_SOCKET").is_some() || shared.opts.status_file.is_some();
        let thread = if active {
            let (s, d) = (shared.clone(), decider.clone());
            let period = check_period(watchdog);
            Some(std::thread::Builder::new().name("ehsd-notify".into()).spawn(move || {
                while !s.quit.load(Ordering::Acquire) {
                    {
                        let mut d = d.lock().unwrap_or_else(|e| e.into_inner());
                        s.check(&mut d, None, None);
                    }
                    std::thread::park_timeout(period);
                }
            })?)
        } else {
            None
        };
        if let Some(w) = watchdog {
            tracing::info!(
                "systemd watchdog {} ms: WATCHDOG=1 every {} ms while the loop progresses",
                w.as_millis(),
                check_period(Some(w)).as_millis()
            );
        }
        Ok(Self { shared, decider, thread })
    }

    /// After `daemon::run` returned: stops the thread, sends `STOPPING=1` and the exit status,
    /// and writes the final status file (with the exit status in `exit`).
    pub fn finish(mut self, status: Option<&Status>, error: Option<&str>) {
        let Some(t) = self.thread.take() else {
            return;
        };
        self.shared.quit.store(true, Ordering::Release);
        t.thread().unpark();
        let _ = t.join();
        let mut d = self.decider.lock().unwrap_or_else(|e| e.into_inner());
        let m = d.finish(status, error);
        self.shared.check(&mut d, status, Some(m));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(
        cycles: u64,
        state: DaemonState,
        fault_bits: u16,
        running: bool,
        was_ready: bool,
        stopped: bool,
    ) -> HeartbeatView {
        let ready_now = was_ready && state != DaemonState::Fault;
        HeartbeatView {
            cycles,
            state: state as u8,
            fault_bits,
            running,
            was_ready,
            ready_now,
            stopped,
        }
    }

    fn can() -> BusInfo {
        BusInfo { kind: "can", interface: Some("vcan0".into()) }
    }

    fn fifo() -> RtReport {
        RtReport {
            policy: SchedPolicy::Fifo,
            priority: 80,
            memory_locked: true,
            stack_prefaulted_bytes: 0,
            cpu_dma_latency_held: false,
            affinity: vec![0],
            rt_runtime_us: None,
            rt_period_us: None,
            degraded: vec![],
        }
    }

    #[test]
    fn nothing_but_status_before_the_loop_runs() {
        let mut d = Decider::new();
        let m = d.step(&view(0, DaemonState::Init, 0, false, false, false), None, &can());
        assert!(!m.ready && !m.watchdog && !m.stopping);
        assert_eq!(m.status.as_deref(), Some("real-time set-up; can vcan0"));
    }

    #[test]
    fn watchdog_only_while_cycles_advance_even_before_ready() {
        let mut d = Decider::new();
        let rt = fifo();
        let m = d.step(
            &view(40, DaemonState::WaitingForSensors, 0, true, false, false),
            Some(&rt),
            &can(),
        );
        assert!(m.watchdog && !m.ready, "{m:?}");
        assert_eq!(
            m.status.as_deref(),
            Some("waiting for sensors, cycle 40; SCHED_FIFO 80, mlockall, can vcan0")
        );
        // Same count at the next check: the loop hangs -> no WATCHDOG=1, and the status says so.
        let m = d.step(
            &view(40, DaemonState::WaitingForSensors, 0, true, false, false),
            Some(&rt),
            &can(),
        );
        assert!(!m.watchdog);
        assert_eq!(
            m.status.as_deref(),
            Some("loop not progressing, stuck at cycle 40; SCHED_FIFO 80, mlockall, can vcan0")
        );
        assert!(!d.progressed());
        // It resumes.
        let m = d.step(
            &view(41, DaemonState::WaitingForSensors, 0, true, false, false),
            Some(&rt),
            &can(),
        );
        assert!(m.watchdog && d.progressed());
    }

    #[test]
    fn ready_once_after_enable_and_never_again() {
        let mut d = Decider::new();
        let m = d.step(&view(10, DaemonState::Enabled, 0, true, true, false), None, &can());
        assert!(m.ready && m.watchdog);
        assert_eq!(m.status.as_deref(), Some("enabled, cycle 10, no fault; can vcan0"));
        let m = d.step(&view(20, DaemonState::Enabled, 0, true, true, false), None, &can());
        assert!(!m.ready && m.watchdog);
        assert!(d.ready_sent());
    }

    #[test]
    fn ready_while_disabled_with_fresh_sensors_so_a_disabled_start_does_not_time_out() {
        let mut d = Decider::new();
        let m =
            d.step(&view(5, DaemonState::WaitingForSensors, 0, true, false, false), None, &can());
        assert!(!m.ready);
        let m =
            d.step(&view(10, DaemonState::WaitingForSensors, 0, true, true, false), None, &can());
        assert!(m.ready, "{m:?}");
        assert_eq!(
            m.status.as_deref(),
            Some("ready, valve off until `ehs-ctl enable`, cycle 10; can vcan0")
        );
    }

    #[test]
    fn a_latched_fault_keeps_feeding_the_watchdog_and_says_which() {
        let mut d = Decider::new();
        d.step(&view(10, DaemonState::Enabled, 0, true, true, false), None, &can());
        let bits = FaultKind::StalePosition.bit();
        let m = d.step(&view(30, DaemonState::Fault, bits, true, true, false), None, &can());
        assert!(m.watchdog && !m.ready);
        assert_eq!(
            m.status.as_deref(),
            Some("fault stale_position latched, valve safe, cycle 30; can vcan0")
        );
    }

    #[test]
    fn a_fault_before_enable_never_reports_ready() {
        let mut d = Decider::new();
        let bits = FaultKind::PositionLimit.bit();
        for c in [5, 10, 15] {
            let m = d.step(&view(c, DaemonState::Fault, bits, true, false, false), None, &can());
            assert!(!m.ready && m.watchdog);
        }
        assert!(!d.ready_sent());
    }

    #[test]
    fn stopping_once_when_the_loop_leaves_and_no_more_watchdog() {
        let mut d = Decider::new();
        d.step(&view(10, DaemonState::Enabled, 0, true, true, false), None, &can());
        let m = d.step(&view(12, DaemonState::Enabled, 0, true, true, true), None, &can());
        assert!(m.stopping && !m.watchdog && !m.ready);
        assert_eq!(m.status.as_deref(), Some("stopped after 12 cycles; can vcan0"));
        let m = d.step(&view(12, DaemonState::Enabled, 0, true, true, true), None, &can());
        assert!(m.is_empty(), "{m:?}");
        let f = d.finish(None, None);
        assert!(!f.stopping, "STOPPING=1 was already sent");
    }

    #[test]
    fn finish_sends_stopping_and_the_reason() {
        let mut d = Decider::new();
        let m = d.finish(None, Some("bus.interface = \"vcan0\": not found"));
        assert!(m.stopping);
        assert_eq!(
            m.status.as_deref(),
            Some("start-up failed: bus.interface = \"vcan0\": not found")
        );
        let states: Vec<String> = m.states().iter().map(ToString::to_string).collect();
        assert_eq!(states[1], "STOPPING=1");
    }

    #[test]
    fn status_only_when_its_text_changes() {
        let mut d = Decider::new();
        let v = view(0, DaemonState::Init, 0, false, false, false);
        assert!(d.step(&v, None, &can()).status.is_some());
        assert!(d.step(&v, None, &can()).status.is_none());
    }

    #[test]
    fn fault_bits_map_to_names_in_bit_order() {
        assert_eq!(FaultKind::of_bits(0), None);
        for (i, k) in FaultKind::ALL.iter().enumerate() {
            assert_eq!(k.bit(), 1 << i);
            assert_eq!(FaultKind::of_bits(k.bit()), Some(*k));
            assert_eq!(serde_json::to_value(k).unwrap(), k.name(), "serde and name() agree");
        }
        assert_eq!(FaultKind::NonFinite.name(), "non_finite");
        assert_eq!(FaultKind::SensorTimeout.name(), "sensor_timeout");
    }

    #[test]
    fn check_period_is_a_quarter_of_the_watchdog() {
        assert_eq!(check_period(Some(Duration::from_secs(2))), Duration::from_millis(500));
        assert_eq!(check_period(Some(Duration::from_secs(20))), Duration::from_secs(1));
        assert_eq!(check_period(Some(Duration::from_millis(20))), Duration::from_millis(10));
        assert_eq!(check_period(None), Duration::from_secs(1));
    }
}
