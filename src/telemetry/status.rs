//! The 10 Hz status sample of the daemon and the supervisor's heartbeat: fixed `#[repr(C)]`
//! layouts with explicit type names (docs/telemetry.md).

use iceoryx2::prelude::ZeroCopySend;

use super::sample::REJECT_KINDS;

/// Layout version of [`StatusSample`].
pub const STATUS_VERSION: u32 = 1;
/// Layout version of [`SupervisorHeartbeat`].
pub const HEARTBEAT_VERSION: u32 = 1;
/// Buckets of the log2 histograms: bucket `i` counts values in `[2^i, 2^(i+1))` ns
/// (bucket 0 also counts 0).
pub const LOG2_BUCKETS: usize = 32;
/// `fault_cycle` when no fault is latched.
pub const NO_CYCLE: u64 = u64::MAX;

/// `StatusSample::flags` bit: the reference is held.
pub const STATUS_HOLD: u8 = 1 << 0;
/// `StatusSample::flags` bit: an interlock is latched.
pub const STATUS_INTERLOCK: u8 = 1 << 1;
/// `StatusSample::flags` bit: the operator disabled the valve (`ehs-ctl disable`).
pub const STATUS_OPERATOR_DISABLED: u8 = 1 << 2;
/// `StatusSample::flags` bit: a supervisor heartbeat is being received.
pub const STATUS_SUPERVISOR_ALIVE: u8 = 1 << 3;
/// Every `StatusSample::flags` bit with the name tools print for it.
pub const STATUS_FLAGS: [(u8, &str); 4] = [
    (STATUS_HOLD, "hold"),
    (STATUS_INTERLOCK, "interlock"),
    (STATUS_OPERATOR_DISABLED, "operator_disabled"),
    (STATUS_SUPERVISOR_ALIVE, "supervisor_alive"),
];

/// Percentiles of one loop histogram (ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.HistStats.v1")]
pub struct HistStats {
    pub count: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
    /// Log2 buckets, see [`LOG2_BUCKETS`].
    pub log2: [u64; LOG2_BUCKETS],
}

/// Loop statistics and state, published at 10 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.StatusSample.v1")]
pub struct StatusSample {
    /// Cycle of the loop when this was published.
    pub cycle: u64,
    /// CLOCK_MONOTONIC when published (ns) and since the loop started (ns).
    pub time_ns: u64,
    pub uptime_ns: u64,
    /// FNV-1a hash of the config file's bytes (which config is running).
    pub config_hash: u64,
    pub overruns: u64,
    pub missed_cycles: u64,
    pub long_cycles: u64,
    pub enabled_cycles: u64,
    pub saturated_cycles: u64,
    pub envelope_violations: u64,
    pub held_sample_cycles: u64,
    pub sensor_timeouts: u64,
    pub frames_accepted_position: u64,
    pub frames_accepted_pressure: u64,
    pub frames_lost: u64,
    pub rx_budget_exhausted: u64,
    pub tx_sent: u64,
    pub tx_dropped: u64,
    pub tx_link_down: u64,
    /// Telemetry samples published, and loans/sends that failed (counted, never waited on).
    pub telemetry_published: u64,
    pub telemetry_failed: u64,
    /// Commands the loop applied and rejected.
    pub commands_applied: u64,
    pub commands_rejected: u64,
    /// Cycle the fault latched in, [`NO_CYCLE`] if none.
    pub fault_cycle: u64,
    pub rejects: [u64; REJECT_KINDS],
    /// Wake-up latency and work time of the loop since start.
    pub latency: HistStats,
    pub work: HistStats,
    /// SCHED_FIFO priority of the loop thread (0 if SCHED_OTHER).
    pub rt_priority: i32,
    pub version: u32,
    /// Latched fault bits (`1 << FaultKind`).
    pub fault_bits: u16,
    /// 1 if the loop runs SCHED_FIFO.
    pub rt_fifo: u8,
    /// 1 if all memory is locked (mlockall).
    pub rt_memory_locked: u8,
    /// 1 if /dev/cpu_dma_latency is held at 0.
    pub rt_dma_latency_held: u8,
    /// 0 simulation bus, 1 SocketCAN.
    pub bus: u8,
    /// `DaemonState` code.
    pub state: u8,
    /// 0 PPC, 1 PI.
    pub controller: u8,
    /// `STATUS_*` bits.
    pub flags: u8,
    pub _pad: [u8; 7],
}

/// Graded action levels of the supervisor, lowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum ActionLevel {
    Ok = 0,
    Indicate = 1,
    Hold = 2,
    Interlock = 3,
}

/// The supervisor's liveness and verdict, published at 10 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.SupervisorHeartbeat.v1")]
pub struct SupervisorHeartbeat {
    /// Increments every beat.
    pub seq: u64,
    /// CLOCK_MONOTONIC when sent (ns).
    pub time_ns: u64,
    /// Last telemetry cycle the supervisor saw.
    pub last_cycle: u64,
    pub version: u32,
    pub pid: u32,
    /// Bit per limit currently exceeded (supervisor's own numbering, docs/telemetry.md).
    pub active_limits: u32,
    /// Highest [`ActionLevel`] in force.
    pub level: u8,
    pub _pad: [u8; 3],
}
