//! `[supervisor]` of the shared config file: the limits ehs-supervisor watches, the graded
//! action of each, its timeouts and the CAN fallback (docs/telemetry.md, "ehs-supervisor").

use serde::{Deserialize, Serialize};

use crate::telemetry::status::ActionLevel;

/// What a tripped limit does, lowest first (the config's spelling of [`ActionLevel`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Not watched.
    Off,
    /// Reported (heartbeat bit, log line, summary); nothing else.
    #[default]
    Indicate,
    /// Freeze the reference at its present value (`CommandKind::Hold`).
    Hold,
    /// Safe valve command, latched in the daemon until `ehs-ctl reset` (`CommandKind::Interlock`).
    Interlock,
}

impl Action {
    /// The heartbeat's level for this action (`Off` never trips, so it maps to `Ok`).
    pub const fn level(self) -> ActionLevel {
        match self {
            Action::Off => ActionLevel::Ok,
            Action::Indicate => ActionLevel::Indicate,
            Action::Hold => ActionLevel::Hold,
            Action::Interlock => ActionLevel::Interlock,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Action::Off => "off",
            Action::Indicate => "indicate",
            Action::Hold => "hold",
            Action::Interlock => "interlock",
        }
    }
}

/// `[supervisor.position]`: measured piston position `x1_meas_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PositionLimit {
    pub action: Action,
    pub min_m: f64,
    pub max_m: f64,
    /// The limit re-arms once the position is this far back inside (m).
    pub hysteresis_m: f64,
    /// Consecutive fresh samples beyond the limit before it trips (1 = the first one).
    pub debounce_samples: u32,
}

impl Default for PositionLimit {
    /// Inside the daemon's own default `[limits]` of ±0.1 m, so the graded action comes first.
    fn default() -> Self {
        Self {
            action: Action::Interlock,
            min_m: -0.095,
            max_m: 0.095,
            hysteresis_m: 0.002,
            debounce_samples: 3,
        }
    }
}

/// `[supervisor.pressure]`: the higher chamber pressure, max(p_A, p_B).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PressureLimit {
    pub action: Action,
    pub max_pa: f64,
    pub hysteresis_pa: f64,
    pub debounce_samples: u32,
}

impl Default for PressureLimit {
    /// Below the daemon's default `limits.pressure_max_pa` of 15 MPa.
    fn default() -> Self {
        Self {
            action: Action::Interlock,
            max_pa: 14.0e6,
            hysteresis_pa: 0.5e6,
            debounce_samples: 3,
        }
    }
}

/// `[supervisor.tracking_error]`: |e| = |x1 − yd|, watched only while the daemon is enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingErrorLimit {
    pub action: Action,
    pub max_m: f64,
    pub hysteresis_m: f64,
    pub debounce_samples: u32,
}

impl Default for TrackingErrorLimit {
    /// 5 mm: far beyond PPC's micrometres and PI's millimetre (docs/control.md).
    fn default() -> Self {
        Self { action: Action::Hold, max_m: 0.005, hysteresis_m: 0.001, debounce_samples: 10 }
    }
}

/// `[supervisor.envelope_rate]` and `[supervisor.overrun_rate]`: a counter of the daemon's
/// status (envelope violations, overruns) rising faster than `max_per_s` over `window_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RateLimit {
    pub action: Action,
    pub max_per_s: f64,
    /// Averaging window (s); the status service publishes at 10 Hz.
    pub window_s: f64,
    /// Consecutive status samples above the rate before it trips.
    pub debounce_samples: u32,
}

impl Default for RateLimit {
    /// Indicate above 20 per second over 1 s.
    fn default() -> Self {
        Self { action: Action::Indicate, max_per_s: 20.0, window_s: 1.0, debounce_samples: 1 }
    }
}

/// `[supervisor.can_fallback]`: what the supervisor does itself when the daemon does not answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanFallbackConfig {
    /// Write the safe setpoint on CAN when an interlock is not confirmed in time. Takes effect
    /// only with `[bus] kind = "can"` (a simulated bus has nothing to write to).
    pub enabled: bool,
    /// SocketCAN interface; default `[bus] interface`.
    pub interface: Option<String>,
    /// Rate of the safe setpoint frames while the daemon is unresponsive (Hz).
    pub rate_hz: f64,
}

impl Default for CanFallbackConfig {
    fn default() -> Self {
        Self { enabled: true, interface: None, rate_hz: 100.0 }
    }
}

/// `[supervisor]` of the shared config file (read by ehs-supervisor only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// No new telemetry sample for this long (once samples flowed) means the daemon is hung or
    /// dead (ms).
    pub telemetry_timeout_ms: f64,
    /// What stale telemetry does: `interlock` (default) or `indicate`.
    pub stale_action: Action,
    /// Longest wait for the daemon's answer to a Hold/Release/Interlock request (ms); no answer
    /// is an unresponsive daemon: the supervisor escalates to the CAN fallback.
    pub command_timeout_ms: f64,
    /// Heartbeat rate (Hz).
    pub heartbeat_hz: f64,
    /// Send `Release` once every hold-level limit has been clear this long (ms); unset: a hold
    /// stays until the operator releases it (`ehs-ctl release`).
    pub release_after_ms: Option<f64>,
    pub position: PositionLimit,
    pub pressure: PressureLimit,
    pub tracking_error: TrackingErrorLimit,
    pub envelope_rate: RateLimit,
    pub overrun_rate: RateLimit,
    pub can_fallback: CanFallbackConfig,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            telemetry_timeout_ms: 100.0,
            stale_action: Action::Interlock,
            command_timeout_ms: 100.0,
            heartbeat_hz: 10.0,
            release_after_ms: None,
            position: PositionLimit::default(),
            pressure: PressureLimit::default(),
            tracking_error: TrackingErrorLimit::default(),
            envelope_rate: RateLimit::default(),
            overrun_rate: RateLimit::default(),
            can_fallback: CanFallbackConfig::default(),
        }
    }
}

fn positive(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("supervisor.{key} must be a positive number, got {v}"))
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(format!("supervisor.{key} must be a non-negative number, got {v}"))
    }
}

fn debounce(key: &str, n: u32) -> Result<(), String> {
    if n == 0 {
        return Err(format!("supervisor.{key}.debounce_samples must be at least 1"));
    }
    Ok(())
}

impl SupervisorConfig {
    /// Checks values serde cannot; every message starts with the key's dotted path.
    pub fn validate(&self) -> Result<(), String> {
        positive("telemetry_timeout_ms", self.telemetry_timeout_ms)?;
        positive("command_timeout_ms", self.command_timeout_ms)?;
        if !(self.heartbeat_hz.is_finite() && (0.5..=1000.0).contains(&self.heartbeat_hz)) {
            return Err(format!(
                "supervisor.heartbeat_hz must be within 0.5..=1000, got {}",
                self.heartbeat_hz
            ));
        }
        if !matches!(self.stale_action, Action::Indicate | Action::Interlock) {
            return Err(format!(
                "supervisor.stale_action must be \"indicate\" or \"interlock\", got {:?} (a hung daemon cannot hold)",
                self.stale_action.name()
            ));
        }
        if let Some(t) = self.release_after_ms {
            non_negative("release_after_ms", t)?;
        }
        let p = &self.position;
        if !(p.min_m.is_finite() && p.max_m.is_finite() && p.min_m < p.max_m) {
            return Err(format!(
                "supervisor.position.min_m ({}) must be finite and below supervisor.position.max_m ({})",
                p.min_m, p.max_m
            ));
        }
        non_negative("position.hysteresis_m", p.hysteresis_m)?;
        if 2.0 * p.hysteresis_m >= p.max_m - p.min_m {
            return Err(format!(
                "supervisor.position.hysteresis_m ({}) must be less than half the band {}..{}",
                p.hysteresis_m, p.min_m, p.max_m
            ));
        }
        debounce("position", p.debounce_samples)?;
        positive("pressure.max_pa", self.pressure.max_pa)?;
        non_negative("pressure.hysteresis_pa", self.pressure.hysteresis_pa)?;
        if self.pressure.hysteresis_pa >= self.pressure.max_pa {
            return Err(
                "supervisor.pressure.hysteresis_pa must be below supervisor.pressure.max_pa".into(),
            );
        }
        debounce("pressure", self.pressure.debounce_samples)?;
        let t = &self.tracking_error;
        positive("tracking_error.max_m", t.max_m)?;
        non_negative("tracking_error.hysteresis_m", t.hysteresis_m)?;
        if t.hysteresis_m >= t.max_m {
            return Err("supervisor.tracking_error.hysteresis_m must be below supervisor.tracking_error.max_m".into());
        }
        debounce("tracking_error", t.debounce_samples)?;
        for (key, r) in
            [("envelope_rate", &self.envelope_rate), ("overrun_rate", &self.overrun_rate)]
        {
            non_negative(&format!("{key}.max_per_s"), r.max_per_s)?;
            if !(r.window_s.is_finite() && (0.1..=60.0).contains(&r.window_s)) {
                return Err(format!(
                    "supervisor.{key}.window_s must be within 0.1..=60 s, got {}",
                    r.window_s
                ));
            }
            debounce(key, r.debounce_samples)?;
        }
        let f = &self.can_fallback;
        if !(f.rate_hz.is_finite() && (1.0..=1000.0).contains(&f.rate_hz)) {
            return Err(format!(
                "supervisor.can_fallback.rate_hz must be within 1..=1000 Hz, got {}",
                f.rate_hz
            ));
        }
        if f.interface.as_deref() == Some("") {
            return Err(
                "supervisor.can_fallback.interface must name a CAN interface (or be left out)"
                    .into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SupervisorConfig, String> {
        let c: SupervisorConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate()?;
        Ok(c)
    }

    #[test]
    fn defaults_are_valid_and_graded() {
        let c = parse("").unwrap();
        assert_eq!(c, SupervisorConfig::default());
        assert_eq!(c.position.action, Action::Interlock);
        assert_eq!(c.tracking_error.action, Action::Hold);
        assert_eq!(c.envelope_rate.action, Action::Indicate);
        assert!(c.position.max_m < crate::config::LimitsConfig::default().position_max_m);
        assert!(c.pressure.max_pa < crate::config::LimitsConfig::default().pressure_max_pa);
    }

    #[test]
    fn errors_name_the_key() {
        for (text, key) in [
            ("telemetry_timeout_ms = 0", "supervisor.telemetry_timeout_ms"),
            ("command_timeout_ms = -1", "supervisor.command_timeout_ms"),
            ("stale_action = \"hold\"", "supervisor.stale_action"),
            ("[position]\nmin_m = 0.1\nmax_m = 0.05", "supervisor.position.min_m"),
            ("[position]\ndebounce_samples = 0", "supervisor.position.debounce_samples"),
            ("[position]\nhysteresis_m = 0.2", "supervisor.position.hysteresis_m"),
            ("[pressure]\nmax_pa = 0", "supervisor.pressure.max_pa"),
            ("[tracking_error]\nhysteresis_m = 0.01", "supervisor.tracking_error.hysteresis_m"),
            ("[overrun_rate]\nwindow_s = 0", "supervisor.overrun_rate.window_s"),
            ("[envelope_rate]\nmax_per_s = -3", "supervisor.envelope_rate.max_per_s"),
            ("[can_fallback]\nrate_hz = 0", "supervisor.can_fallback.rate_hz"),
            ("[can_fallback]\ninterface = \"\"", "supervisor.can_fallback.interface"),
            ("heartbeat_hz = 0", "supervisor.heartbeat_hz"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.contains(key), "{text:?}: {e}");
        }
        let e = parse("[position]\naction = \"explode\"").unwrap_err();
        assert!(e.contains("explode"), "{e}");
        let e = parse("[position]\nmax = 0.1").unwrap_err();
        assert!(e.contains("max"), "{e}");
    }

    #[test]
    fn the_shared_file_carries_the_section() {
        let c = crate::config::AxisConfig::from_toml(
            "[supervisor]\ntelemetry_timeout_ms = 50\n[supervisor.position]\nmax_m = 0.03\naction = \"hold\"\n",
        )
        .unwrap();
        assert_eq!(c.supervisor.telemetry_timeout_ms, 50.0);
        assert_eq!(
            (c.supervisor.position.max_m, c.supervisor.position.action),
            (0.03, Action::Hold)
        );
    }
}
