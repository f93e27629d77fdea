//! `[telemetry]`: the iceoryx2 side of every process of one axis.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::services::{validate_instance, IpcOptions};

/// `[telemetry]` of the shared config file (ehsd, ehs-logger, ehs-supervisor, ehs-tap and
/// ehs-ctl read the same file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TelemetryConfig {
    /// Publish telemetry and serve commands (false: the loop runs alone).
    pub enabled: bool,
    /// Prefix of every service name, `ehsd/<instance>/...`: one per axis.
    pub instance: String,
    /// iceoryx2's root directory, replacing the `[global] root-path` of iceoryx2's own config
    /// (default `/tmp/iceoryx2/`). The env var `EHSD_IPC_ROOT` overrides it. The installed
    /// units set neither: they share the root of `/etc/iceoryx2/iceoryx2.toml`.
    pub root_path: Option<PathBuf>,
    /// Rate of the status service (Hz); the loop publishes it every `rate_hz/status_hz` cycles.
    pub status_hz: f64,
    /// The loop takes a command within this or never (ms); also the deadline of a request
    /// that carries none, from its receipt.
    pub command_timeout_ms: f64,
    /// Interlock when no supervisor heartbeat arrived for this long (ms); `None`: the daemon
    /// runs without a supervisor. The clock starts when the loop starts.
    pub supervisor_timeout_ms: Option<f64>,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            instance: "axis1".into(),
            root_path: None,
            status_hz: 10.0,
            command_timeout_ms: 200.0,
            supervisor_timeout_ms: None,
        }
    }
}

/// Environment variable that overrides `telemetry.root_path`.
pub const ROOT_ENV: &str = "EHSD_IPC_ROOT";

impl TelemetryConfig {
    /// Checks values; the message names the key.
    pub fn validate(&self, rate_hz: f64) -> Result<(), String> {
        validate_instance(&self.instance).map_err(|e| format!("telemetry.instance: {e}"))?;
        if !(self.status_hz > 0.0 && self.status_hz <= rate_hz) {
            return Err(format!(
                "telemetry.status_hz = {} must be in (0, loop.rate_hz = {rate_hz}]",
                self.status_hz
            ));
        }
        if !(self.command_timeout_ms > 0.0 && self.command_timeout_ms.is_finite()) {
            return Err("telemetry.command_timeout_ms must be a positive number".into());
        }
        if let Some(t) = self.supervisor_timeout_ms {
            if !(t > 0.0 && t.is_finite()) {
                return Err("telemetry.supervisor_timeout_ms must be a positive number".into());
            }
        }
        if let Some(p) = &self.root_path {
            if !p.is_absolute() {
                return Err(format!("telemetry.root_path {}: must be absolute", p.display()));
            }
            // It may not exist yet (systemd's RuntimeDirectory makes it); what exists of it
            // must be a directory, or iceoryx2 fails later naming no path.
            if let Some(f) = p.ancestors().find(|a| a.exists()).filter(|a| !a.is_dir()) {
                return Err(format!(
                    "telemetry.root_path {}: {} is not a directory",
                    p.display(),
                    f.display()
                ));
            }
        }
        Ok(())
    }

    /// iceoryx2 options: `root_path`, unless `EHSD_IPC_ROOT` is set.
    pub fn ipc_options(&self) -> IpcOptions {
        let env = std::env::var_os(ROOT_ENV).filter(|v| !v.is_empty());
        IpcOptions { root_path: env.map(PathBuf::from).or_else(|| self.root_path.clone()) }
    }

    /// Cycles between status samples at `rate_hz`.
    pub fn status_every_cycles(&self, rate_hz: f64) -> u64 {
        ((rate_hz / self.status_hz).round() as u64).max(1)
    }
}
