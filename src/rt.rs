//! Real-time and OS services for the 1 kHz loop: scheduling, memory locking, CPU idle
//! latency, monotonic pacing, sub-millisecond fd waits, shutdown signals.
//!
//! This is the crate's only OS-facing module and the only place for `unsafe`, each block with a
//! `// SAFETY:` comment. Nearly all system calls go through `nix`, `thread-priority` and
//! `signal-hook`; the one raw call is in `sched::set_normal`.
//!
//! Typical loop thread:
//! ```no_run
//! use ehsd::rt::{self, RtConfig, Periodic};
//! let session = rt::setup_current_thread(&RtConfig::default()).expect("RT setup");
//! let stop = rt::install_shutdown_handler().expect("signals");
//! let mut pacer = Periodic::new(1_000_000); // 1 kHz
//! while !stop.load(std::sync::atomic::Ordering::Relaxed) {
//!     let tick = pacer.next();
//!     // ... one control cycle; count tick.missed / tick.latency_ns, never log here ...
//! #   break;
//! }
//! println!("{:?}", session.report());
//! ```

mod clock;
mod diag;
mod dma;
mod mem;
mod poll;
mod sched;
mod signal;

pub use clock::{monotonic_now, sleep_until, Periodic, Tick, NS_PER_S};
pub use diag::{
    cgroup_rt_files, diagnose_mlock, diagnose_sched, parse_cap_eff, CgroupRt, RtEnv, RtError,
};
pub use dma::{current_cpu_dma_latency_us, CpuDmaLatency, CPU_DMA_LATENCY_PATH};
pub use mem::{lock_memory, locked_memory_kib, prefault_stack, unlock_memory};
pub use poll::poll_readable_until;
pub use sched::{
    current_affinity, current_sched, set_affinity, set_fifo, set_normal, SchedPolicy, SchedState,
};
pub use signal::{install_shutdown_handler, request_shutdown, shutdown_flag, shutdown_requested};

use serde::{Deserialize, Serialize};

/// What to do when a real-time setting cannot be had.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RtPolicy {
    /// Fail start-up with the reason (production rig).
    Require,
    /// Run degraded, warn once at start-up, and say so in the report (development, CI).
    #[default]
    BestEffort,
}

/// Real-time set-up of the loop thread.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtConfig {
    pub policy: RtPolicy,
    /// SCHED_FIFO priority 1..=99; `None` leaves the thread SCHED_OTHER.
    pub fifo_priority: Option<u8>,
    /// CPUs to pin the loop thread to; empty = leave affinity alone.
    pub cpus: Vec<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Stack bytes to touch in advance on the loop thread (0 = none).
    pub prefault_stack_bytes: usize,
    /// Hold /dev/cpu_dma_latency at 0 µs. Always best effort: its absence only warns.
    pub cpu_dma_latency: bool,
    /// With `cpus` set: keep the daemon's helper threads (telemetry publisher, command server)
    /// off those CPUs, on the rest of the process's CPUs (if any remain).
    pub helpers_off_rt_cpus: bool,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            policy: RtPolicy::BestEffort,
            fifo_priority: Some(80),
            cpus: Vec::new(),
            lock_memory: true,
            prefault_stack_bytes: 256 * 1024,
            cpu_dma_latency: true,
            helpers_off_rt_cpus: true,
        }
    }
}

/// What real-time set-up achieved; goes into the daemon's status and telemetry.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RtReport {
    /// Policy of the loop thread as read back from the kernel.
    pub policy: SchedPolicy,
    /// Its static priority (0 for SCHED_OTHER).
    pub priority: i32,
    pub memory_locked: bool,
    pub stack_prefaulted_bytes: usize,
    /// /dev/cpu_dma_latency held (at 0 µs).
    pub cpu_dma_latency_held: bool,
    /// CPUs the loop thread may run on, read back.
    pub affinity: Vec<usize>,
    /// Kernel RT throttling budget per period (µs; -1 = unthrottled), for the record.
    pub rt_runtime_us: Option<i64>,
    pub rt_period_us: Option<i64>,
    /// One line per setting that could not be had (BestEffort only).
    pub degraded: Vec<String>,
}

impl RtReport {
    /// SCHED_FIFO with memory locked: the loop can be trusted to keep its period.
    pub fn is_realtime(&self) -> bool {
        self.policy == SchedPolicy::Fifo && self.memory_locked
    }
}

/// Keeps process-wide RT resources (the PM QoS request) alive; drop it after the loop.
#[derive(Debug)]
pub struct RtSession {
    report: RtReport,
    _dma: Option<CpuDmaLatency>,
}

impl RtSession {
    pub fn report(&self) -> &RtReport {
        &self.report
    }
}

/// Applies `cfg` to the calling thread (call it on the loop thread, before the loop).
///
/// Order: lock memory (so what follows is locked), pin CPUs, hold the idle-latency request,
/// prefault the stack, then SCHED_FIFO. With [`RtPolicy::Require`] the first failure is
/// returned; with [`RtPolicy::BestEffort`] each failure is logged once with `tracing::warn!`
/// and recorded in [`RtReport::degraded`].
pub fn setup_current_thread(cfg: &RtConfig) -> Result<RtSession, RtError> {
    let env = RtEnv::probe();
    let mut degraded = Vec::new();
    let policy = cfg.policy;
    let soft = |degraded: &mut Vec<String>, what: &str, e: RtError| -> Result<(), RtError> {
        match policy {
            RtPolicy::Require => Err(e),
            RtPolicy::BestEffort => {
                tracing::warn!("real-time: {what} not available, running degraded: {e}");
                degraded.push(format!("{what}: {e}"));
                Ok(())
            }
        }
    };

    let mut memory_locked = false;
    if cfg.lock_memory {
        match lock_memory() {
            Ok(()) => memory_locked = true,
            Err(e) => soft(&mut degraded, "memory locking", e)?,
        }
    }
    if !cfg.cpus.is_empty() {
        if let Err(e) = set_affinity(&cfg.cpus) {
            soft(&mut degraded, "CPU affinity", e)?;
        }
    }
    let mut dma = None;
    if cfg.cpu_dma_latency {
        match CpuDmaLatency::request(0) {
            Ok(Some(g)) => dma = Some(g),
            Ok(None) => {
                tracing::warn!(
                    "real-time: {CPU_DMA_LATENCY_PATH} absent, CPU idle states not limited"
                );
                degraded.push(format!("cpu_dma_latency: {CPU_DMA_LATENCY_PATH} absent"));
            }
            Err(e) => {
                tracing::warn!("real-time: cannot hold {CPU_DMA_LATENCY_PATH}: {e}");
                degraded.push(format!("cpu_dma_latency: {e}"));
            }
        }
    }
    if cfg.prefault_stack_bytes > 0 {
        prefault_stack(cfg.prefault_stack_bytes);
    }
    if let Some(prio) = cfg.fifo_priority {
        if let Err(e) = set_fifo(prio) {
            soft(&mut degraded, "SCHED_FIFO", e)?;
        }
    }

    let sched = current_sched()?;
    let report = RtReport {
        policy: sched.policy,
        priority: sched.priority,
        memory_locked,
        stack_prefaulted_bytes: cfg.prefault_stack_bytes,
        cpu_dma_latency_held: dma.is_some(),
        affinity: current_affinity().unwrap_or_default(),
        rt_runtime_us: env.rt_runtime_us,
        rt_period_us: env.rt_period_us,
        degraded,
    };
    Ok(RtSession { report, _dma: dma })
}
