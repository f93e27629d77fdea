//! Telemetry out of the loop: the loop thread copies each cycle's [`TelemetrySample`] (and
//! every `status_every` cycles a [`StatusSample`]) into preallocated wait-free rings; a
//! publisher thread takes them out and publishes them over iceoryx2 with loaned samples.
//!
//! Why not publish from the loop thread itself: iceoryx2 0.10 allocates on every loan (an
//! `Rc` per sample) and, when a subscriber connects, sets up the connection (maps its shared
//! memory, formats names) inside the next `send`. Neither belongs on the RT thread. Through
//! the ring the loop's cost is one copy, whatever the subscribers do; a full ring drops
//! the sample and counts it (never waits).
//!
//! The publisher thread also receives the supervisor's heartbeat and hands its arrival time
//! to the loop through an atomic.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rtrb::{Consumer, Producer, RingBuffer};

use super::LoopStats;
use crate::can::{FrameKind, Reject};
use crate::cycle::{controller_code, Cycle, FaultKind};
use crate::histogram::LogHistogram;
use crate::rt::{monotonic_now, RtReport, SchedPolicy};
use crate::telemetry::services::{self, port_err, IpcError, ServiceNames};
use crate::telemetry::status::{
    HistStats, StatusSample, NO_CYCLE, STATUS_SUPERVISOR_ALIVE, STATUS_VERSION,
};
use crate::telemetry::{TelemetryConfig, TelemetrySample};

/// Samples the ring holds: 4 s at 1 kHz, so a publisher thread held off by the scheduler for
/// seconds still loses nothing.
pub const SAMPLE_RING: usize = 4096;
/// Status samples the ring holds.
const STATUS_RING: usize = 8;
/// Publisher thread poll period.
const PUBLISH_POLL: Duration = Duration::from_micros(500);
/// A supervisor counts as alive while its last heartbeat is younger than this.
const SUPERVISOR_ALIVE_NS: u64 = 1_000_000_000;

/// Publishing counters (the status sample and the final JSON).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PublishCounters {
    /// Samples the loop put into the ring, and the ones it dropped because the ring was full.
    pub queued: u64,
    pub ring_full: u64,
    /// Samples sent over iceoryx2, and loans/sends that failed.
    pub published: u64,
    pub failed: u64,
    pub status_published: u64,
    pub heartbeats: u64,
}

/// Shared between the loop and the publisher thread (atomics only).
#[derive(Debug, Default)]
pub struct Shared {
    published: AtomicU64,
    failed: AtomicU64,
    status_published: AtomicU64,
    heartbeats: AtomicU64,
    /// CLOCK_MONOTONIC of the last supervisor heartbeat (0: none yet).
    last_heartbeat_ns: AtomicU64,
    /// The loop left: drain and stop.
    done: AtomicBool,
}

/// What stays fixed in every status sample.
#[derive(Debug, Clone, Copy)]
pub struct StatusStatics {
    pub config_hash: u64,
    pub bus_can: bool,
    pub rt_fifo: bool,
    pub rt_priority: i32,
    pub rt_memory_locked: bool,
    pub rt_dma_latency_held: bool,
}

impl StatusStatics {
    /// Before the loop thread's RT set-up.
    pub const UNKNOWN: Self = Self {
        config_hash: 0,
        bus_can: false,
        rt_fifo: false,
        rt_priority: 0,
        rt_memory_locked: false,
        rt_dma_latency_held: false,
    };

    pub fn new(config_hash: u64, bus_can: bool, rt: &RtReport) -> Self {
        Self {
            config_hash,
            bus_can,
            rt_fifo: rt.policy == SchedPolicy::Fifo,
            rt_priority: rt.priority,
            rt_memory_locked: rt.memory_locked,
            rt_dma_latency_held: rt.cpu_dma_latency_held,
        }
    }
}

/// The loop's end: rings, the supervisor watch and the status builder.
pub struct TelemetryTx {
    samples: Producer<TelemetrySample>,
    status: Producer<StatusSample>,
    shared: Arc<Shared>,
    /// Cycles between status samples.
    pub status_every: u64,
    supervisor_timeout_ns: Option<u64>,
    start_ns: u64,
    statics: StatusStatics,
    queued: u64,
    ring_full: u64,
    /// Preallocated status sample (built in place).
    status_buf: Box<StatusSample>,
}

/// The publisher thread's end.
pub struct TelemetryRx {
    samples: Consumer<TelemetrySample>,
    status: Consumer<StatusSample>,
    shared: Arc<Shared>,
}

/// The rings between loop and publisher (allocates; before the loop).
pub fn channel(
    cfg: &TelemetryConfig,
    rate_hz: f64,
    statics: StatusStatics,
) -> (TelemetryTx, TelemetryRx) {
    let (stx, srx) = RingBuffer::new(SAMPLE_RING);
    let (qtx, qrx) = RingBuffer::new(STATUS_RING);
    let shared = Arc::new(Shared::default());
    let tx = TelemetryTx {
        samples: stx,
        status: qtx,
        shared: shared.clone(),
        status_every: cfg.status_every_cycles(rate_hz),
        supervisor_timeout_ns: cfg.supervisor_timeout_ms.map(|ms| (ms * 1e6).round() as u64),
        start_ns: monotonic_now(),
        statics,
        queued: 0,
        ring_full: 0,
        status_buf: Box::default(),
    };
    (tx, TelemetryRx { samples: srx, status: qrx, shared })
}

impl TelemetryTx {
    /// Restarts the uptime and supervisor clocks (call as the loop starts).
    pub fn start(&mut self, now_ns: u64) {
        self.start_ns = now_ns;
    }

    /// Queues the cycle's sample: one copy into the ring; dropped and counted if full.
    /// `executed` is the number of cycles run before this one (the sample's `cycle`).
    #[inline]
    pub fn publish_cycle(
        &mut self,
        cycle: &Cycle,
        executed: u64,
        time_ns: u64,
        latency_ns: u64,
        work_ns: u64,
    ) {
        let mut v = TelemetrySample::default();
        cycle.fill_telemetry(&mut v);
        v.period = v.cycle;
        v.cycle = executed;
        v.time_ns = time_ns;
        v.latency_ns = latency_ns.min(u64::from(u32::MAX)) as u32;
        v.work_ns = work_ns.min(u64::from(u32::MAX)) as u32;
        match self.samples.push(v) {
            Ok(()) => self.queued += 1,
            Err(_) => self.ring_full += 1,
        }
    }

    /// Every `status_every` cycles: queue the status sample and check the supervisor.
    /// Returns the fault to latch if the supervisor's heartbeat is overdue.
    pub(super) fn every_status(
        &mut self,
        cycle: &Cycle,
        stats: &LoopStats,
        now_ns: u64,
    ) -> Option<FaultKind> {
        let last = self.shared.last_heartbeat_ns.load(Ordering::Acquire);
        // No heartbeat yet: the clock runs from the loop start.
        let age = now_ns.saturating_sub(last.max(self.start_ns));
        let alive = last != 0 && now_ns.saturating_sub(last) < SUPERVISOR_ALIVE_NS;
        self.fill_status(cycle, stats, now_ns, alive);
        if self.status.push(*self.status_buf).is_err() {
            self.ring_full += 1;
        }
        match self.supervisor_timeout_ns {
            Some(t) if age > t => Some(FaultKind::SupervisorLost),
            _ => None,
        }
    }

    /// Counters of both ends.
    pub fn counters(&self) -> PublishCounters {
        let s = &self.shared;
        PublishCounters {
            queued: self.queued,
            ring_full: self.ring_full,
            published: s.published.load(Ordering::Relaxed),
            failed: s.failed.load(Ordering::Relaxed),
            status_published: s.status_published.load(Ordering::Relaxed),
            heartbeats: s.heartbeats.load(Ordering::Relaxed),
        }
    }

    /// The call that tells the publisher thread to drain the rings and stop, for whoever
    /// outlives the loop thread.
    pub fn done_signal(&self) -> impl FnOnce() + Send + 'static {
        let shared = self.shared.clone();
        move || shared.done.store(true, Ordering::Release)
    }

    /// The RT facts of the status sample, known once the loop thread set itself up.
    pub fn set_statics(&mut self, statics: StatusStatics) {
        self.statics = statics;
    }

    fn fill_status(
        &mut self,
        cycle: &Cycle,
        stats: &LoopStats,
        now_ns: u64,
        supervisor_alive: bool,
    ) {
        let st = self.statics;
        let c = cycle.counters();
        let published = self.shared.published.load(Ordering::Relaxed);
        let failed = self.shared.failed.load(Ordering::Relaxed) + self.ring_full;
        let s = &mut *self.status_buf;
        s.version = STATUS_VERSION;
        s.cycle = c.cycles;
        s.time_ns = now_ns;
        s.uptime_ns = now_ns.saturating_sub(self.start_ns);
        s.config_hash = st.config_hash;
        s.overruns = stats.overruns;
        s.missed_cycles = stats.missed_cycles;
        s.long_cycles = stats.long_cycles;
        s.enabled_cycles = c.enabled_cycles;
        s.saturated_cycles = c.saturated_cycles;
        s.envelope_violations = c.envelope_violations;
        s.held_sample_cycles = c.held_sample_cycles;
        s.sensor_timeouts = c.sensor_timeouts;
        s.frames_accepted_position = cycle.accepted(FrameKind::Position);
        s.frames_accepted_pressure = cycle.accepted(FrameKind::Pressure);
        s.frames_lost = cycle.validator().lost();
        s.rx_budget_exhausted = stats.rx_budget_exhausted;
        s.tx_sent = stats.tx.sent;
        s.tx_dropped = stats.tx.dropped;
        s.tx_link_down = stats.tx.link_down;
        s.telemetry_published = published;
        s.telemetry_failed = failed;
        s.commands_applied = stats.commands.applied;
        s.commands_rejected = stats.commands.rejected;
        s.fault_cycle = cycle.fault_cycle().unwrap_or(NO_CYCLE);
        for r in Reject::ALL {
            s.rejects[r as usize] = cycle.rejects().get(r);
        }
        fill_hist(&mut s.latency, &stats.latency);
        fill_hist(&mut s.work, &stats.work);
        s.rt_priority = st.rt_priority;
        s.fault_bits = cycle.fault_bits();
        s.rt_fifo = u8::from(st.rt_fifo);
        s.rt_memory_locked = u8::from(st.rt_memory_locked);
        s.rt_dma_latency_held = u8::from(st.rt_dma_latency_held);
        s.bus = u8::from(st.bus_can);
        s.state = cycle.state() as u8;
        s.controller = controller_code(cycle.controller_kind());
        s.flags = cycle.status_flags() | (u8::from(supervisor_alive) * STATUS_SUPERVISOR_ALIVE);
    }
}

fn fill_hist(out: &mut HistStats, h: &LogHistogram) {
    out.count = h.count();
    out.p50_ns = h.quantile(0.5);
    out.p99_ns = h.quantile(0.99);
    out.p999_ns = h.quantile(0.999);
    out.max_ns = h.max();
    h.log2_buckets(&mut out.log2);
}

/// The iceoryx2 side: open the services of `cfg.instance`. Errors name the service.
pub struct Publisher {
    _node: iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
    telemetry:
        iceoryx2::port::publisher::Publisher<iceoryx2::service::ipc::Service, TelemetrySample, ()>,
    status: iceoryx2::port::publisher::Publisher<iceoryx2::service::ipc::Service, StatusSample, ()>,
    heartbeat: iceoryx2::port::subscriber::Subscriber<
        iceoryx2::service::ipc::Service,
        crate::telemetry::SupervisorHeartbeat,
        (),
    >,
}

impl Publisher {
    pub fn open(cfg: &TelemetryConfig) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&cfg.instance)?;
        let node = services::create_node(&format!("ehsd-{}", cfg.instance), &cfg.ipc_options())?;
        let telemetry = services::telemetry_service(&node, &names)?
            .publisher_builder()
            .max_loaned_samples(4)
            .create()
            .map_err(|e| port_err(&names.telemetry, e))?;
        let status = services::status_service(&node, &names)?
            .publisher_builder()
            .create()
            .map_err(|e| port_err(&names.status, e))?;
        let heartbeat = services::heartbeat_service(&node, &names)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(&names.supervisor, e))?;
        Ok(Self { _node: node, telemetry, status, heartbeat })
    }

    /// Publishes everything queued, then takes the supervisor's heartbeats.
    pub fn pump(&self, rx: &mut TelemetryRx) {
        let sh = &rx.shared;
        while let Ok(v) = rx.samples.pop() {
            count(send_loaned(&self.telemetry, v), &sh.published, &sh.failed);
        }
        while let Ok(v) = rx.status.pop() {
            count(send_loaned(&self.status, v), &sh.status_published, &sh.failed);
        }
        let mut beat = false;
        while let Ok(Some(_)) = self.heartbeat.receive() {
            beat = true;
            sh.heartbeats.fetch_add(1, Ordering::Relaxed);
        }
        if beat {
            sh.last_heartbeat_ns.store(monotonic_now(), Ordering::Release);
        }
    }

    /// Runs until told to stop ([`TelemetryTx::done_signal`]), then drains the rings.
    pub fn run(self, mut rx: TelemetryRx) {
        while !rx.shared.done.load(Ordering::Acquire) {
            self.pump(&mut rx);
            std::thread::sleep(PUBLISH_POLL);
        }
        self.pump(&mut rx);
    }
}

/// One sample through a loan from shared memory; false if the loan or the send failed.
fn send_loaned<T: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    port: &iceoryx2::port::publisher::Publisher<iceoryx2::service::ipc::Service, T, ()>,
    v: T,
) -> bool {
    match port.loan_uninit() {
        Ok(l) => l.write_payload(v).send().is_ok(),
        Err(_) => false,
    }
}

fn count(ok: bool, good: &AtomicU64, bad: &AtomicU64) {
    if ok {
        good.fetch_add(1, Ordering::Relaxed);
    } else {
        bad.fetch_add(1, Ordering::Relaxed);
    }
}
