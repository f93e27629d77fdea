//! ehsd, the real-time daemon: a fixed-rate loop that reads position and pressure frames, runs
//! the estimator and controller, and writes the valve setpoint, over SocketCAN or the built-in
//! simulation bus. See docs/daemon.md.
//!
//! The per-axis TOML file every process reads is [`crate::config`].
//!
//! It stands on two modules outside it, which `ehs-sim replay` runs as well:
//! - [`crate::bus`]: the [`Bus`] trait, the SocketCAN adapter and the simulation bus;
//! - [`crate::cycle`]: one cycle and the safety state machine, pure (tested without time).
//!
//! Its own: [`command`] (the command server), [`publish`] (the telemetry thread), [`notify`]
//! (systemd), [`heartbeat`], [`affinity`], and this module: the run loop (RT set-up, pacing,
//! shutdown, the final report).
//!
//! The loop thread allocates nothing, takes no locks and logs nothing between its first and
//! last cycle; everything it learns goes into counters read after the loop.

pub mod affinity;
pub mod command;
pub mod heartbeat;
pub mod notify;
pub mod publish;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use serde::Serialize;

use crate::can::{Codec, FrameKind, Reject};
use crate::can_socket::SendOutcome;
use crate::rt::{self, monotonic_now, Periodic, RtReport};

use crate::bus::{self, Bus, CanBusAdapter, SimBus};
use crate::config::{AxisConfig, BusKind, OnFault, Pacing};
use crate::cycle::stats::TrackingSummary;
use crate::cycle::{self, Cycle, CycleCounters, DaemonState, FaultKind};
use crate::histogram::{HistSummary, LogHistogram};
use command::{LoopMailbox, MailboxCounts};
use publish::{PublishCounters, StatusStatics, TelemetryTx};

/// Exit code when the run ended with a latched fault.
pub const EXIT_FAULT: u8 = 3;

/// Command-line choices that are not in the file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this many seconds (timer pacing: this many cycles at rate_hz).
    pub duration_s: Option<f64>,
    /// Loop progress for other threads (systemd notifier, command server).
    pub heartbeat: Arc<heartbeat::Heartbeat>,
    /// Hash of the config file (`StatusSample::config_hash`); see `config::config_hash`.
    pub config_hash: u64,
}

/// Why the loop stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitReason {
    Duration,
    Signal,
    Fault,
}

/// Transmit outcomes of every frame the loop sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TxCounters {
    pub sent: u64,
    pub dropped: u64,
    pub link_down: u64,
}

impl TxCounters {
    #[inline]
    fn count(&mut self, o: SendOutcome) {
        match o {
            SendOutcome::Sent => self.sent += 1,
            SendOutcome::Dropped => self.dropped += 1,
            SendOutcome::LinkDown => self.link_down += 1,
        }
    }
}

/// Loop timing and I/O counters, filled inside the loop without allocation.
struct LoopStats {
    /// Timer pacing: wake-up latency after each deadline (ns).
    latency: LogHistogram,
    /// Work from wake-up to the last send of a cycle (ns).
    work: LogHistogram,
    /// Time between consecutive cycle starts (ns).
    interval: LogHistogram,
    overruns: u64,
    missed_cycles: u64,
    /// Cycles whose work took longer than the period.
    long_cycles: u64,
    rx_budget_exhausted: u64,
    tx: TxCounters,
    cycles: u64,
    commands: MailboxCounts,
}

impl LoopStats {
    fn new() -> Box<Self> {
        Box::new(Self {
            latency: LogHistogram::new(),
            work: LogHistogram::new(),
            interval: LogHistogram::new(),
            overruns: 0,
            missed_cycles: 0,
            long_cycles: 0,
            rx_budget_exhausted: 0,
            tx: TxCounters::default(),
            cycles: 0,
            commands: MailboxCounts::default(),
        })
    }
}

/// The final report: printed as one JSON line on stdout (and to `--status-json`).
#[derive(Debug, Clone, Serialize)]
pub struct Status {
    pub exit_reason: ExitReason,
    pub exit_code: u8,
    pub state: DaemonState,
    pub fault: Option<FaultKind>,
    pub fault_cycle: Option<u64>,
    pub enabled_cycle: Option<u64>,
    pub last_position_cycle: Option<u64>,
    pub last_pressure_cycle: Option<u64>,
    pub cycles: u64,
    pub overruns: u64,
    pub missed_cycles: u64,
    pub long_cycles: u64,
    pub latency: HistSummary,
    pub work: HistSummary,
    pub interval: HistSummary,
    /// Rejected received frames per kind (`skipped_counter` counts accepted frames after a gap).
    pub rejects: serde_json::Map<String, serde_json::Value>,
    pub frames_accepted_position: u64,
    pub frames_accepted_pressure: u64,
    pub frames_lost: u64,
    pub rx_budget_exhausted: u64,
    pub tx: TxCounters,
    pub counters: CycleCounters,
    /// Tracking error e = x̂1 − yd of the controller (estimated position) while enabled.
    pub tracking: TrackingSummary,
    /// The last valve setpoint the loop sent (the shutdown one after a stop).
    pub last_setpoint: serde_json::Value,
    pub rt: RtReport,
    pub rt_is_realtime: bool,
    pub bus: serde_json::Value,
    /// Telemetry publishing (`None` with `telemetry.enabled = false`).
    pub telemetry: Option<PublishCounters>,
    pub commands_applied: u64,
    pub commands_rejected: u64,
}

/// Why `run` could not run the loop at all.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Setup(String),
    #[error("real-time set-up (rt.policy = \"require\"): {0}")]
    Rt(String),
}

/// Runs the daemon until the duration ends, SIGTERM/SIGINT, or (with `on_fault = "exit"`) a
/// fault. Installs the signal handlers; blocks the calling thread.
pub fn run(cfg: &AxisConfig, opts: &RunOptions) -> Result<Status, RunError> {
    let stop = rt::install_shutdown_handler()
        .map_err(|e| RunError::Setup(format!("signal handlers: {e}")))?;
    let cycle = Cycle::new(cfg).map_err(RunError::Setup)?;
    if cfg.safety.start_enabled {
        tracing::warn!(
            "safety.start_enabled = true: the valve ENABLES BY ITSELF once the sensors are fresh \
             and the reference ({:?}) starts moving the cylinder without an operator; use this \
             on unattended test benches only",
            cfg.reference.waveform
        );
    } else {
        tracing::info!("the valve stays off until `ehs-ctl enable` (safety.start_enabled = false)");
    }
    let codec = *cycle.codec();
    let (chan, mailbox) = command::mailbox();
    let server = cfg.telemetry.enabled.then(|| {
        let server = command::Server::new(cfg, chan, opts.heartbeat.clone());
        let c = cfg.clone();
        std::thread::Builder::new().name("ehsd-cmd".into()).spawn(move || {
            affinity::pin_helper_thread(&c.rt, "ehsd-cmd");
            if let Err(e) = command::serve(&c, server, stop) {
                tracing::error!("command server: {e}");
            }
        })
    });
    let server =
        server.transpose().map_err(|e| RunError::Setup(format!("spawn command thread: {e}")))?;
    let (telemetry, publisher) = match start_publisher(cfg) {
        Ok(x) => x,
        Err(e) => {
            opts.heartbeat.set_stopped();
            return Err(e);
        }
    };
    let result = run_bus(cfg, opts, cycle, codec, mailbox, telemetry, stop);
    // Also when the loop never started (bus or RT set-up failed): the server must leave.
    opts.heartbeat.set_stopped();
    if let Some((h, shared_tx)) = publisher {
        shared_tx();
        let _ = h.join();
    }
    if let Some(h) = server {
        // The server leaves once the loop reports it stopped.
        let _ = h.join();
    }
    result
}

/// The publisher thread and the call that tells it to drain and stop.
type PublisherHandle = (std::thread::JoinHandle<()>, Box<dyn FnOnce() + Send>);

/// Opens the iceoryx2 services on a publisher thread of its own (SCHED_OTHER: spawned from
/// here, not from the RT thread) and returns the loop's end of the rings.
fn start_publisher(
    cfg: &AxisConfig,
) -> Result<(Option<TelemetryTx>, Option<PublisherHandle>), RunError> {
    if !cfg.telemetry.enabled {
        return Ok((None, None));
    }
    let (tx, rx) = publish::channel(&cfg.telemetry, cfg.loop_.rate_hz, StatusStatics::UNKNOWN);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let tcfg = cfg.telemetry.clone();
    let rtcfg = cfg.rt.clone();
    let h = std::thread::Builder::new()
        .name("ehsd-pub".into())
        .spawn(move || {
            affinity::pin_helper_thread(&rtcfg, "ehsd-pub");
            match publish::Publisher::open(&tcfg) {
                Ok(p) => {
                    let _ = ready_tx.send(Ok(()));
                    p.run(rx);
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                }
            }
        })
        .map_err(|e| RunError::Setup(format!("spawn telemetry thread: {e}")))?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            let _ = h.join();
            return Err(RunError::Setup(format!("telemetry: {e}")));
        }
        Err(_) => return Err(RunError::Setup("telemetry thread died".into())),
    }
    tracing::info!(
        "telemetry: iceoryx2 services ehsd/{}/{{telemetry,status,command,supervisor}}",
        cfg.telemetry.instance
    );
    let done = tx.done_signal();
    Ok((Some(tx), Some((h, Box::new(done)))))
}

fn run_bus(
    cfg: &AxisConfig,
    opts: &RunOptions,
    cycle: Cycle,
    codec: Codec,
    mailbox: LoopMailbox,
    telemetry: Option<TelemetryTx>,
    stop: &'static AtomicBool,
) -> Result<Status, RunError> {
    match cfg.bus.kind {
        BusKind::Sim => {
            let mut sim = SimBus::new(&cfg.sim, codec)
                .map_err(RunError::Setup)?
                .with_sensor_period(cfg.loop_.dt_s());
            if cfg.loop_.pacing == Pacing::Sensor {
                sim = sim.self_clocked(cfg.loop_.period_ns());
            }
            spawn_loop(cfg, opts, cycle, sim, mailbox, telemetry, stop)
        }
        BusKind::Can => {
            let can = open_can(&cfg.bus.interface, &codec)?;
            spawn_loop(cfg, opts, cycle, can, mailbox, telemetry, stop)
        }
    }
}

fn open_can(ifname: &str, codec: &Codec) -> Result<CanBusAdapter, RunError> {
    CanBusAdapter::open(ifname, codec)
        .map_err(|e| RunError::Setup(format!("bus.interface = \"{ifname}\": {e}")))
}

/// Runs the loop on its own thread (RT set-up applies to that thread) and waits for it.
fn spawn_loop<B: Bus + Send + 'static>(
    cfg: &AxisConfig,
    opts: &RunOptions,
    cycle: Cycle,
    bus: B,
    mailbox: LoopMailbox,
    telemetry: Option<TelemetryTx>,
    stop: &'static AtomicBool,
) -> Result<Status, RunError> {
    let cfg = cfg.clone();
    let opts = opts.clone();
    // The stack holds what the loop prefaults (rt.prefault_stack_bytes) and 1 MiB more for
    // the loop itself; a prefault beyond the default 2 MiB stack overflowed it (exit 134).
    let stack_bytes = (cfg.rt.prefault_stack_bytes + (1 << 20)).max(2 << 20);
    let handle = std::thread::Builder::new()
        .name("ehsd-rt".into())
        .stack_size(stack_bytes)
        .spawn(move || {
            let r = run_loop(&cfg, &opts, cycle, bus, mailbox, telemetry, stop);
            // Whatever happened, the command server and notifier must see the loop is gone.
            opts.heartbeat.set_stopped();
            r
        })
        .map_err(|e| RunError::Setup(format!("spawn loop thread: {e}")))?;
    handle.join().map_err(|_| RunError::Setup("loop thread panicked".into()))?
}

/// Ends the cycle: sends its frames, counting outcomes.
#[inline]
fn send_output<B: Bus>(bus: &mut B, out: &cycle::CycleOutput, tx: &mut TxCounters) {
    tx.count(bus.send(&out.valve));
    if let Some(s) = &out.status {
        tx.count(bus.send(s));
    }
}

/// Drains the cycle's frames ([`bus::drain`]), counting a flood that exhausted the budget.
#[inline]
fn drain<B: Bus>(bus: &mut B, cycle: &mut Cycle, stats: &mut LoopStats) {
    if bus::drain(bus, cycle) {
        stats.rx_budget_exhausted += 1;
    }
}

/// Per-cycle telemetry and commands, after the cycle's frames went out: publish the sample,
/// every `status_every` cycles the status (and the supervisor watch), then apply at most one
/// waiting command. `work_ns` is the previous cycle's work time.
#[inline]
fn after_cycle(
    ports: &mut Option<TelemetryTx>,
    mailbox: &mut LoopMailbox,
    cycle: &mut Cycle,
    stats: &mut LoopStats,
    woke_ns: u64,
    latency_ns: u64,
    work_ns: u64,
) {
    if let Some(p) = ports {
        p.publish_cycle(cycle, stats.cycles.saturating_sub(1), woke_ns, latency_ns, work_ns);
        if stats.cycles % p.status_every == 0 {
            if let Some(f) = p.every_status(cycle, stats, woke_ns) {
                if cycle.fault().is_none() {
                    cycle.latch_external(f);
                }
            }
        }
    }
    mailbox.serve(cycle, woke_ns, stats.cycles, &mut stats.commands);
}

/// The end of every cycle, the same whatever paced it.
struct CycleEnd<'a> {
    ports: Option<TelemetryTx>,
    mailbox: LoopMailbox,
    hb: &'a heartbeat::Heartbeat,
    period_ns: u64,
    exit_on_fault: bool,
    /// The previous cycle's work time, published with this cycle's sample.
    last_work_ns: u64,
}

impl CycleEnd<'_> {
    /// Computes the cycle's output and sends it, counts the cycle, beats the heartbeat,
    /// publishes and serves at most one command ([`after_cycle`]), and times the work since
    /// `woke_ns`. `true`: the loop must stop on its fault (`safety.on_fault = "exit"`).
    #[inline]
    fn finish<B: Bus>(
        &mut self,
        bus: &mut B,
        cycle: &mut Cycle,
        stats: &mut LoopStats,
        woke_ns: u64,
        latency_ns: u64,
    ) -> bool {
        let out = cycle.finish();
        send_output(bus, &out, &mut stats.tx);
        stats.cycles += 1;
        self.hb.beat(stats.cycles, out.state, cycle.fault_bits(), cycle.ready_to_run());
        let (ports, mailbox) = (&mut self.ports, &mut self.mailbox);
        after_cycle(ports, mailbox, cycle, stats, woke_ns, latency_ns, self.last_work_ns);
        let work = monotonic_now().saturating_sub(woke_ns);
        self.last_work_ns = work;
        stats.work.record(work);
        stats.long_cycles += u64::from(work > self.period_ns);
        self.exit_on_fault && out.state == DaemonState::Fault
    }
}

fn run_loop<B: Bus>(
    cfg: &AxisConfig,
    opts: &RunOptions,
    mut cycle: Cycle,
    mut bus: B,
    mailbox: LoopMailbox,
    mut ports: Option<TelemetryTx>,
    stop: &'static AtomicBool,
) -> Result<Status, RunError> {
    let session = rt::setup_current_thread(&cfg.rt).map_err(|e| RunError::Rt(e.to_string()))?;
    let rt_report = session.report().clone();
    if let Some(p) = &mut ports {
        p.set_statics(StatusStatics::new(
            opts.config_hash,
            cfg.bus.kind == BusKind::Can,
            &rt_report,
        ));
    }
    for d in &rt_report.degraded {
        tracing::warn!("running degraded: {d}");
    }
    tracing::info!(
        "loop: {} Hz, {:?} pacing, bus {:?}, SCHED {:?} prio {}, mlockall {}",
        cfg.loop_.rate_hz,
        cfg.loop_.pacing,
        cfg.bus.kind,
        rt_report.policy,
        rt_report.priority,
        rt_report.memory_locked
    );
    let mut stats = LoopStats::new();
    let period_ns = cfg.loop_.period_ns();
    let dt_s = cfg.loop_.dt_s();
    let exit_on_fault = cfg.safety.on_fault == OnFault::Exit;
    let sync = cycle.sync_frame();
    let send_sync = cfg.loop_.send_sync;

    let hb = &*opts.heartbeat;
    if let Some(p) = &mut ports {
        p.start(monotonic_now());
    }
    let mut end = CycleEnd { ports, mailbox, hb, period_ns, exit_on_fault, last_work_ns: 0 };
    hb.set_rt_report(rt_report.clone()); // for the systemd notifier's status (daemon/notify.rs)
    hb.set_running();
    // ---- hot loop: no allocation, no locks, no logging below this line ----
    let reason = match cfg.loop_.pacing {
        Pacing::Timer => {
            let n_cycles = opts.duration_s.map(|d| (d * cfg.loop_.rate_hz).round() as u64);
            let mut pacer = Periodic::new(period_ns);
            let mut last: Option<(u64, u64)> = None;
            loop {
                if stop.load(Ordering::Relaxed) {
                    break ExitReason::Signal;
                }
                let tick = pacer.next();
                if n_cycles.is_some_and(|n| tick.cycle >= n) {
                    break ExitReason::Duration;
                }
                stats.latency.record(tick.latency_ns);
                stats.missed_cycles += tick.missed;
                stats.overruns += u64::from(tick.missed > 0);
                let periods = match last {
                    Some((c, woke)) => {
                        stats.interval.record(tick.woke_ns.saturating_sub(woke));
                        tick.cycle - c
                    }
                    None => 1,
                };
                last = Some((tick.cycle, tick.woke_ns));
                bus.advance(periods as f64 * dt_s);
                if send_sync {
                    stats.tx.count(bus.send(&sync));
                }
                cycle.begin(tick.cycle);
                drain(&mut bus, &mut cycle, &mut stats);
                if end.finish(&mut bus, &mut cycle, &mut stats, tick.woke_ns, tick.latency_ns) {
                    break ExitReason::Fault;
                }
            }
        }
        Pacing::Sensor => {
            let timeout_ns = (cfg.loop_.sensor_timeout_ms * 1e6).round() as u64;
            let start = monotonic_now();
            let end_ns = opts.duration_s.map(|d| start + (d * 1e9).round() as u64);
            // A SYNC producer is periodic (CANopen's communication cycle): with `send_sync`
            // each cycle starts on the rate_hz grid (skip, keep phase), then waits for the
            // sensors. Otherwise a plant that answers at once (ehs-plant --lockstep, a sensor
            // triggered by SYNC) would run the loop flat out, faster than the controller's
            // discretisation, and keep its CPU 100 % busy at FIFO priority (in the VM that
            // starved the CPU's timer threads: SCHED_OTHER sleeps there never ended). The
            // cycle index still counts sensor sets, not grid periods: a lockstep plant
            // advances one period per setpoint whatever the wall clock did.
            let mut pacer = send_sync.then(|| Periodic::new(period_ns));
            let mut k = 0u64;
            let mut last_start: Option<u64> = None;
            loop {
                if stop.load(Ordering::Relaxed) {
                    break ExitReason::Signal;
                }
                if let Some(p) = &mut pacer {
                    let tick = p.next();
                    stats.latency.record(tick.latency_ns);
                    stats.overruns += u64::from(tick.missed > 0);
                }
                let t0 = monotonic_now();
                if end_ns.is_some_and(|e| t0 >= e) {
                    break ExitReason::Duration;
                }
                if send_sync {
                    stats.tx.count(bus.send(&sync));
                }
                cycle.begin(k);
                let deadline = t0 + timeout_ns;
                loop {
                    drain(&mut bus, &mut cycle, &mut stats);
                    if cycle.has_fresh_set() {
                        break;
                    }
                    if !bus.wait_readable_until(deadline) {
                        // One last look: the frame may have arrived with the deadline.
                        drain(&mut bus, &mut cycle, &mut stats);
                        if !cycle.has_fresh_set() {
                            cycle.sensor_timeout();
                        }
                        break;
                    }
                }
                let woke = monotonic_now();
                if let Some(p) = last_start {
                    stats.interval.record(woke.saturating_sub(p));
                }
                last_start = Some(woke);
                let exit = end.finish(&mut bus, &mut cycle, &mut stats, woke, 0);
                k += 1;
                if exit {
                    break ExitReason::Fault;
                }
            }
        }
    };
    // On the way out, whatever the reason: the valve disabled at the safe command.
    let out = cycle.shutdown_output();
    send_output(&mut bus, &out, &mut stats.tx);
    // One last status sample with the final counts, the ones of the JSON summary, so that a
    // subscriber (logger, script) ends with them. Its supervisor verdict no longer matters.
    if let Some(p) = &mut end.ports {
        let _ = p.every_status(&cycle, &stats, monotonic_now());
    }
    hb.set_stopped();
    // ---- end of hot loop ----

    drop(session);
    // `run` tells the publisher thread to drain and stop once this thread has returned.
    let telemetry = end.ports.as_ref().map(TelemetryTx::counters);
    let mut status = build_status(reason, &cycle, &stats, &bus, rt_report);
    status.telemetry = telemetry;
    Ok(status)
}

fn build_status<B: Bus>(
    reason: ExitReason,
    cycle: &Cycle,
    stats: &LoopStats,
    bus: &B,
    rt: RtReport,
) -> Status {
    let mut rejects = serde_json::Map::new();
    for r in Reject::ALL {
        rejects.insert(r.name().to_owned(), cycle.rejects().get(r).into());
    }
    let sp = cycle.last_setpoint();
    let exit_code = if cycle.fault().is_some() { EXIT_FAULT } else { 0 };
    Status {
        exit_reason: reason,
        exit_code,
        state: cycle.state(),
        fault: cycle.fault(),
        fault_cycle: cycle.fault_cycle(),
        enabled_cycle: cycle.enabled_cycle(),
        last_position_cycle: cycle.last_position_cycle(),
        last_pressure_cycle: cycle.last_pressure_cycle(),
        cycles: stats.cycles,
        overruns: stats.overruns,
        missed_cycles: stats.missed_cycles,
        long_cycles: stats.long_cycles,
        latency: stats.latency.summary_us(),
        work: stats.work.summary_us(),
        interval: stats.interval.summary_us(),
        rejects,
        frames_accepted_position: cycle.accepted(FrameKind::Position),
        frames_accepted_pressure: cycle.accepted(FrameKind::Pressure),
        frames_lost: cycle.validator().lost(),
        rx_budget_exhausted: stats.rx_budget_exhausted,
        tx: stats.tx,
        counters: *cycle.counters(),
        tracking: cycle.tracking().summary(),
        last_setpoint: serde_json::json!({
            "command_pct": sp.command_pct, "command_v": cycle.codec().v_from_pct(sp.command_pct),
            "enable": sp.enable, "mode": sp.mode.name(), "counter": sp.counter,
        }),
        rt_is_realtime: rt.is_realtime(),
        rt,
        bus: bus.report(),
        telemetry: None,
        commands_applied: stats.commands.applied,
        commands_rejected: stats.commands.rejected,
    }
}

/// Logs the human summary (tracing, stderr), outside the loop.
pub fn log_summary(s: &Status) {
    tracing::info!(
        "stopped ({:?}): {} cycles, {} overruns ({} missed), {} long cycles",
        s.exit_reason,
        s.cycles,
        s.overruns,
        s.missed_cycles,
        s.long_cycles
    );
    tracing::info!(
        "wake-up latency p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; work p50 {:.1} µs, max {:.1} µs",
        s.latency.p50_us,
        s.latency.p99_us,
        s.latency.max_us,
        s.work.p50_us,
        s.work.max_us
    );
    tracing::info!(
        "tracking error (enabled, {} samples): max {:.2} µm, last 5 s {:.2} µm, last 1 s {:.2} µm, rms {:.2} µm",
        s.tracking.samples,
        s.tracking.max_abs_m * 1e6,
        s.tracking.max_abs_last_5s_m * 1e6,
        s.tracking.max_abs_last_1s_m * 1e6,
        s.tracking.rms_m * 1e6
    );
    let rejected: Vec<String> = s
        .rejects
        .iter()
        .filter(|(_, v)| v.as_u64().unwrap_or(0) > 0)
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    if !rejected.is_empty() {
        tracing::info!("rx rejects: {}", rejected.join(", "));
    }
    // The names of docs/daemon.md and the status JSON (`stale_position`), not Rust's.
    match s.fault {
        Some(f) => tracing::warn!(
            "state {}: fault {} latched in cycle {}",
            s.state.name(),
            f.name(),
            s.fault_cycle.map_or("?".to_owned(), |c| c.to_string())
        ),
        None => tracing::info!("state {}, no fault", s.state.name()),
    }
    tracing::info!(
        "rt: {:?} prio {}, mlockall {}, cpu_dma_latency {}",
        s.rt.policy,
        s.rt.priority,
        s.rt.memory_locked,
        s.rt.cpu_dma_latency_held
    );
}

#[cfg(test)]
mod tests {
    use super::command::{mailbox, Envelope};
    use super::publish::{self, StatusStatics};
    use super::{after_cycle, LoopStats};
    use crate::bus::{Bus, SimBus};
    use crate::config::AxisConfig;
    use crate::cycle::{Cycle, DaemonState, LoopCommand};
    use crate::rt::monotonic_now;
    use crate::telemetry::services::{self, ServiceNames};

    /// The loop's telemetry path (sample every cycle, status every 100, one command) runs
    /// without allocating, and what it publishes is what the cycle computed.
    #[test]
    fn telemetry_and_commands_in_the_loop_do_not_allocate() {
        let dir = tempfile::tempdir().unwrap();
        let toml = format!(
            "[telemetry]\ninstance = \"unit{}\"\nroot_path = \"{}\"\n",
            std::process::id(),
            dir.path().display()
        );
        let mut cfg = AxisConfig::from_toml(&toml).unwrap();
        cfg.safety.start_enabled = true;
        let mut cycle = Cycle::new(&cfg).unwrap();
        let mut bus = SimBus::new(&cfg.sim, *cycle.codec()).unwrap();
        let statics = StatusStatics { config_hash: 7, ..StatusStatics::UNKNOWN };
        let (tx, mut rx) = publish::channel(&cfg.telemetry, 1000.0, statics);
        let mut ports = Some(tx);
        let publisher = publish::Publisher::open(&cfg.telemetry).unwrap();
        let names = ServiceNames::new(&cfg.telemetry.instance).unwrap();
        let node = services::create_node("unit-sub", &cfg.telemetry.ipc_options()).unwrap();
        let sub = services::telemetry_service(&node, &names)
            .unwrap()
            .subscriber_builder()
            .create()
            .unwrap();
        let status_sub =
            services::status_service(&node, &names).unwrap().subscriber_builder().create().unwrap();
        let (mut chan, mut mb) = mailbox();
        let mut stats = LoopStats::new();
        let hold = Envelope { seq: 1, deadline_ns: u64::MAX, cmd: LoopCommand::Hold };
        chan.try_send(hold).unwrap();
        let mut run = |k: u64, cycle: &mut Cycle, stats: &mut LoopStats| {
            bus.advance(1e-3);
            cycle.begin(k);
            while let Some(f) = bus.recv() {
                cycle.on_frame(&f);
            }
            let out = cycle.finish();
            bus.send(&out.valve);
            stats.cycles += 1;
            after_cycle(&mut ports, &mut mb, cycle, stats, k * 1_000_000, 1000, 2000);
        };
        for k in 0..100 {
            run(k, &mut cycle, &mut stats);
        }
        // The Hold was applied in cycle 0 (before the valve enabled): take its reply.
        let reply = chan.try_recv().expect("the loop answered");
        assert!(reply.applied.as_ref().unwrap().ok);
        chan.try_send(Envelope { seq: 2, deadline_ns: u64::MAX, cmd: LoopCommand::Release })
            .unwrap();
        let mut received = Vec::with_capacity(4000);
        assert_no_alloc::reset_violation_count();
        for chunk in 1..11 {
            assert_no_alloc::assert_no_alloc(|| {
                for k in chunk * 100..(chunk + 1) * 100 {
                    run(k, &mut cycle, &mut stats);
                }
            });
            // The publisher thread's part, here on the test thread (it allocates).
            publisher.pump(&mut rx);
        }
        assert_eq!(assert_no_alloc::violation_count(), 0, "the loop's telemetry path allocated");
        while let Some(s) = sub.receive().unwrap() {
            received.push(*s);
        }
        assert_eq!(received.len(), 1100, "one sample per cycle");
        assert!(received.windows(2).all(|w| w[1].cycle == w[0].cycle + 1));
        let last = received.last().unwrap();
        assert_eq!((last.cycle, last.state), (1099, DaemonState::Enabled as u8));
        assert_eq!((last.latency_ns, last.work_ns), (1000, 2000));
        assert!((last.x1_meas_m - cycle.trace().x1_meas_m).abs() < 1e-12);
        assert!((last.e_m - cycle.trace().signals.e_m).abs() < 1e-15);
        assert!(last.rho > 0.0 && last.e_lo_m < last.e_m && last.e_m < last.e_hi_m);
        let mut statuses = 0;
        while let Some(s) = status_sub.receive().unwrap() {
            statuses += 1;
            assert_eq!(s.config_hash, 7);
        }
        assert_eq!(statuses, 11, "status every 100 cycles");
        let r = chan.try_recv().unwrap();
        assert_eq!(r.seq, 2);
        assert!(r.applied.unwrap().ok);
        assert_eq!(stats.commands.applied, 2);
        let c = ports.as_ref().unwrap().counters();
        assert_eq!((c.queued, c.ring_full, c.published, c.status_published), (1100, 0, 1100, 11));
        let _ = monotonic_now();
    }

    /// A plant that answers every SYNC at once, as `ehs-plant --lockstep` does: one period of
    /// plant time per SYNC, the sensor set readable immediately.
    struct Lockstep {
        sim: SimBus,
        sync_id: u32,
    }

    impl Bus for Lockstep {
        fn recv(&mut self) -> Option<crate::can::RawFrame> {
            self.sim.recv()
        }
        fn send(&mut self, f: &crate::can::RawFrame) -> crate::can_socket::SendOutcome {
            let r = self.sim.send(f);
            if f.id == self.sync_id {
                self.sim.advance(1e-3);
            }
            r
        }
        fn wait_readable_until(&mut self, deadline_ns: u64) -> bool {
            self.sim.wait_readable_until(deadline_ns)
        }
        fn report(&self) -> serde_json::Value {
            self.sim.report()
        }
    }

    /// Sensor pacing with SYNC against a plant that answers at once: the SYNCs go out on the
    /// 1 kHz grid, not as fast as the plant answers (which ran the loop flat out and starved
    /// the timer threads of its CPU in the VM), and the loop still tracks, one period per set.
    #[test]
    fn sensor_pacing_with_sync_never_runs_faster_than_the_rate() {
        let mut cfg = AxisConfig::from_toml(
            "[loop]\npacing = \"sensor\"\nsend_sync = true\n[telemetry]\nenabled = false\n",
        )
        .unwrap();
        cfg.safety.start_enabled = true;
        cfg.rt = crate::rt::RtConfig {
            fifo_priority: None,
            lock_memory: false,
            prefault_stack_bytes: 0,
            cpu_dma_latency: false,
            ..crate::rt::RtConfig::default()
        };
        let cycle = Cycle::new(&cfg).unwrap();
        let sim = SimBus::new(&cfg.sim, *cycle.codec()).unwrap();
        let bus = Lockstep { sim, sync_id: cycle.sync_frame().id };
        let opts = super::RunOptions { duration_s: Some(0.5), ..Default::default() };
        let (_chan, mb) = mailbox();
        let stop: &'static std::sync::atomic::AtomicBool = Box::leak(Box::default());
        let st = super::run_loop(&cfg, &opts, cycle, bus, mb, None, stop).unwrap();
        // 0.5 s on a 1 ms grid whose first deadline is one period after the start.
        assert!(st.cycles <= 500, "{} cycles in 0.5 s: faster than 1 kHz", st.cycles);
        assert!(st.cycles >= 100, "only {} cycles in 0.5 s", st.cycles);
        assert!(st.fault.is_none(), "{:?}", st.fault);
        assert_eq!(st.state, DaemonState::Enabled);
        // Lockstep: every cycle is one period of plant time, so it tracks as in the sim.
        assert!(st.tracking.max_abs_m < 1e-4, "max |e| {} m", st.tracking.max_abs_m);
    }
}
