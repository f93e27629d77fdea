//! Telemetry and commands over iceoryx2 shared memory (docs/telemetry.md).
//!
//! - [`sample`]: the per-cycle [`TelemetrySample`] and its field table.
//! - [`status`]: the 10 Hz [`StatusSample`] and the supervisor's heartbeat.
//! - [`codes`]: the daemon's state, fault and controller codes, decoded by every process.
//! - [`command`]: operator/supervisor requests and responses.
//! - [`config`]: `[telemetry]` of the shared config file.
//! - [`layout`]: every payload's byte layout and codes, for docs and other languages.
//! - [`services`]: service names per instance, node creation, QoS; shared by every process.

pub mod client;
pub mod codes;
pub mod command;
pub mod config;
pub mod layout;
pub mod sample;
pub mod services;
pub mod status;

pub use codes::{DaemonState, FaultKind};
pub use command::{CommandKind, CommandRequest, CommandResponse, CommandResult};
pub use config::TelemetryConfig;
pub use sample::{TelemetrySample, FIELDS};
pub use services::{IpcError, IpcOptions, ServiceNames};
pub use status::{StatusSample, SupervisorHeartbeat};
