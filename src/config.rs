//! The per-axis TOML configuration (`/etc/ehsd/AXIS.toml`), read by every process of one axis
//! (ehsd, ehs-logger, ehs-supervisor, ehs-tap, ehs-ctl): every section optional, unknown keys
//! rejected, defaults that run the whole loop on the built-in simulation bus (`config/ehsd.toml`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::can::CanProtocol;
use crate::control::design::DesignMode;
use crate::control::ControllerSpec;
use crate::estimator::EstimatorTuning;
use crate::load::{Load, LoadSpec};
use crate::logger::LoggerConfig;
use crate::params::{PlantParams, Uncertainty};
use crate::reference::{Reference, ReferenceSpec, Waveform};
use crate::rt::RtConfig;
use crate::supervisor::SupervisorConfig;
use crate::telemetry::TelemetryConfig;

/// Which bus the loop talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BusKind {
    /// In-process plant behind the same CAN codec (no kernel CAN needed).
    #[default]
    Sim,
    /// SocketCAN on `interface`.
    Can,
}

/// `[bus]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    pub kind: BusKind,
    /// SocketCAN interface for `kind = "can"`.
    pub interface: String,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self { kind: BusKind::Sim, interface: "vcan0".into() }
    }
}

/// What starts a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pacing {
    /// Absolute-deadline timer at `rate_hz` (rt::Periodic); sensors are read as they are.
    #[default]
    Timer,
    /// Each cycle waits for a complete fresh sensor set; `sensor_timeout_ms` without one is a fault.
    Sensor,
}

/// `[loop]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Cycle rate (Hz); the controller and estimator are discretised for 1/rate_hz.
    pub rate_hz: f64,
    pub pacing: Pacing,
    /// Send a SYNC frame (id `can.sync_id`, DLC 0) at the start of every cycle.
    pub send_sync: bool,
    /// Sensor pacing: longest wait for a complete sensor set (ms) before the fault.
    pub sensor_timeout_ms: f64,
    /// Send a ControllerStatus frame every N cycles (0 = never; 100 = 10 Hz at 1 kHz).
    pub status_every_cycles: u32,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            pacing: Pacing::Timer,
            send_sync: false,
            sensor_timeout_ms: 5.0,
            status_every_cycles: 100,
        }
    }
}

impl LoopConfig {
    /// Cycle period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
    /// Cycle period, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

/// `[limits]`: measured values beyond these latch a fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsConfig {
    /// Allowed measured piston position, m.
    pub position_min_m: f64,
    pub position_max_m: f64,
    /// Highest allowed chamber pressure p_A or p_B, Pa.
    pub pressure_max_pa: f64,
    /// Command saturation, V; `None` = the model's x_vmax/K_sv.
    pub command_max_v: Option<f64>,
    /// Lowest allowed supply pressure p_S (Pa, the sensor's scale): below it (an HPU that is
    /// off) the `supply_pressure` fault latches. `None` (absent) = not checked.
    pub supply_min_pa: Option<f64>,
    /// Highest allowed supply pressure p_S (Pa); `None` (absent) = not checked.
    pub supply_max_pa: Option<f64>,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            position_min_m: -0.1,
            position_max_m: 0.1,
            pressure_max_pa: 15.0e6,
            command_max_v: None,
            supply_min_pa: None,
            supply_max_pa: None,
        }
    }
}

/// What a latched fault does to the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnFault {
    /// Keep running, sending the safe setpoint every cycle, until stopped (exit code 3).
    #[default]
    Latch,
    /// Send the safe setpoint, then exit at once with code 3 (for a supervisor to restart).
    Exit,
}

/// What a controller envelope violation (PPC: e/rho left its bounds) does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvelopeAction {
    /// Count it only.
    #[default]
    Count,
    /// Latch a fault.
    Fault,
}

/// `[safety]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// A sensor without a fresh valid frame for more than this many cycles latches a fault.
    pub stale_cycles: u32,
    /// Command of the safe setpoint (mode Safe, enable false), V.
    pub safe_command_v: f64,
    pub on_fault: OnFault,
    pub envelope_violation: EnvelopeAction,
    /// Enable the valve by itself once sensors are fresh after a start. Default false: nothing
    /// moves until an operator sends `ehs-ctl enable` (after a restart or a `reset` too). True
    /// is for unattended test benches only and logs a warning at start.
    pub start_enabled: bool,
    /// Timer pacing: more periods than this missed in one stall while enabled latch `stall`
    /// (0 = never). 40: the loop was measured to bridge stalls of up to 43 periods and to run
    /// away after 70; the estimator propagates at most 50 (docs/daemon.md, "Why `stall`").
    pub max_missed_periods: u32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_cycles: 2,
            safe_command_v: 0.0,
            on_fault: OnFault::Latch,
            envelope_violation: EnvelopeAction::Count,
            start_enabled: false,
            max_missed_periods: 40,
        }
    }
}

/// When the simulated sensors sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimSensors {
    /// Every period, by themselves (like `ehs-plant` without options).
    #[default]
    FreeRunning,
    /// On each SYNC frame, readable from the next cycle (like `ehs-plant --sync`); needs
    /// `loop.send_sync = true` and timer pacing.
    OnSync,
}

/// Most stack the loop thread may prefault (`rt.prefault_stack_bytes`); its stack is sized for it.
pub const MAX_PREFAULT_STACK_BYTES: usize = 64 << 20;
/// Longest `loop.sensor_timeout_ms`.
pub const MAX_SENSOR_TIMEOUT_MS: f64 = 10_000.0;

/// `[sim]`: the in-process plant behind the simulation bus, and fault injection for tests.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The true plant before `uncertainty`.
    pub plant: PlantParams,
    pub uncertainty: Uncertainty,
    pub load: LoadSpec,
    /// Piston position at start, m.
    pub initial_position_m: f64,
    pub sensors: SimSensors,
    /// Delay from the start of a period until a new valve command acts (bus, amplifier), s.
    pub valve_latency_s: f64,
    /// Fault injection: no sensor frames once simulated time exceeds this (s).
    pub stop_sensors_after_s: Option<f64>,
    /// Fault injection: every N-th position frame gets a flipped data bit (bad CRC).
    pub corrupt_every: Option<u64>,
    /// Fault injection: the hydraulic power unit goes off at this plant time (s): p_S then
    /// reads the tank pressure p_r (as `ehs-plant --hpu-off-after`).
    pub hpu_off_after_s: Option<f64>,
    /// With `hpu_off_after_s`: the HPU comes on again at this plant time (s).
    pub hpu_on_after_s: Option<f64>,
}

impl SimConfig {
    /// The HPU-off window [off, on) in plant time, if any.
    pub fn hpu_off_window(&self) -> Option<(f64, Option<f64>)> {
        self.hpu_off_after_s.map(|t| (t, self.hpu_on_after_s))
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            plant: PlantParams::nominal(),
            uncertainty: Uncertainty::none(),
            load: LoadSpec::None,
            initial_position_m: 0.02,
            sensors: SimSensors::FreeRunning,
            valve_latency_s: 0.0,
            stop_sensors_after_s: None,
            corrupt_every: None,
            hpu_off_after_s: None,
            hpu_on_after_s: None,
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AxisConfig {
    pub bus: BusConfig,
    pub can: CanProtocol,
    pub rt: RtConfig,
    #[serde(rename = "loop")]
    pub loop_: LoopConfig,
    pub controller: ControllerSpec,
    /// Nominal model used by the controller and estimator.
    pub model: PlantParams,
    pub estimator: EstimatorTuning,
    #[serde(default = "default_reference")]
    pub reference: ReferenceSpec,
    pub limits: LimitsConfig,
    pub safety: SafetyConfig,
    pub sim: SimConfig,
    pub telemetry: TelemetryConfig,
    /// `[logger]`: read by ehs-logger only.
    pub logger: LoggerConfig,
    /// `[supervisor]`: read by ehs-supervisor only.
    pub supervisor: SupervisorConfig,
    pub log: LogConfig,
}

/// `[log]`: stderr logging (journald under systemd); `RUST_LOG` overrides `level`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// `error` | `warn` | `info` | `debug` | `trace`, or `tracing` filter directives.
    pub level: String,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self { level: "info".into() }
    }
}

/// The paper's low demand, blended in from the measured position over 1 s.
pub fn default_reference() -> ReferenceSpec {
    ReferenceSpec::new(Waveform::PaperLow {})
}

impl Default for AxisConfig {
    fn default() -> Self {
        Self {
            bus: BusConfig::default(),
            can: CanProtocol::default(),
            rt: RtConfig::default(),
            loop_: LoopConfig::default(),
            controller: ControllerSpec::default(),
            model: PlantParams::nominal(),
            estimator: EstimatorTuning::default(),
            reference: default_reference(),
            limits: LimitsConfig::default(),
            safety: SafetyConfig::default(),
            sim: SimConfig::default(),
            telemetry: TelemetryConfig::default(),
            logger: LoggerConfig::default(),
            supervisor: SupervisorConfig::default(),
            log: LogConfig::default(),
        }
    }
}

/// A config file that cannot be used; the message names the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
}

impl AxisConfig {
    /// The command's delay to the logged position (samples) where the bus fixes it: on the sim
    /// bus the loop reads the sensors sampled at the start of the last period and its command
    /// acts from the start of the next (`bus::SimBus::advance`), one period plus the simulated
    /// `valve_latency_s`. `None` on CAN, where the transport adds an unknown part.
    pub fn known_loop_delay_samples(&self) -> Option<f64> {
        (self.bus.kind == BusKind::Sim && self.sim.sensors == SimSensors::FreeRunning)
            .then(|| 1.0 + self.sim.valve_latency_s / self.loop_.dt_s())
    }

    /// Parses TOML text and validates it; `Err` is a message naming the field.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let c = Self::parse(text)?;
        c.validate()?;
        c.designed()
    }

    /// The typed parse (its errors name line and key), then what depends on other sections:
    /// the supervisor's limits that are not given follow `[limits]`.
    fn parse(text: &str) -> Result<Self, String> {
        let mut c: AxisConfig =
            toml::from_str(text).map_err(|e| e.to_string().trim_end().to_owned())?;
        let raw: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        let l = c.limits;
        c.supervisor.follow_limits(
            raw.get("supervisor").and_then(|v| v.as_table()),
            l.position_min_m,
            l.position_max_m,
            l.pressure_max_pa,
        );
        Ok(c)
    }

    /// `[controller] design = "auto"`: the PPC gains and the estimator's process noises
    /// designed for `[model]` at `loop.rate_hz` (src/control/design.rs); unchanged otherwise.
    /// Then both controllers' gains are checked against the sampled loop's margin, as
    /// `ehs-ctl gains --set` checks them: PPC gains written by hand (the design proves its own),
    /// and the PI gains, which `ehs-ctl controller pi` may switch to at any time.
    fn designed(mut self) -> Result<Self, String> {
        let dt_s = self.loop_.dt_s();
        let r = self.controller.resolve(&self.model, dt_s, &self.estimator)?;
        self.controller = r.spec;
        self.estimator = r.estimator;
        let c = &self.controller;
        if c.design == DesignMode::Fixed || !c.ppc_keys.is_empty() {
            c.check_ppc_margin(&self.model, &self.estimator, dt_s)?;
        }
        c.check_pi_margin(&self.model, dt_s)?;
        Ok(self)
    }

    /// Reads and validates a file; relative profile and load paths are taken from its folder.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: shown.clone(), source })?;
        let mut c = Self::parse(&text)
            .map_err(|message| ConfigError::Invalid { path: shown.clone(), message })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        c.reference = c.reference.with_base_dir(dir);
        if let LoadSpec::File { path: p } = &c.sim.load {
            if p.is_relative() {
                c.sim.load = LoadSpec::File { path: dir.join(p) };
            }
        }
        c.validate()
            .and_then(|()| c.designed())
            .map_err(|message| ConfigError::Invalid { path: shown, message })
    }

    /// Checks values serde cannot; every message starts with the field's dotted path.
    pub fn validate(&self) -> Result<(), String> {
        // First: other keys are checked against the rate.
        let l = &self.loop_;
        if !(l.rate_hz.is_finite() && (1.0..=10_000.0).contains(&l.rate_hz)) {
            return Err(format!("loop.rate_hz must be within 1..=10000 Hz, got {}", l.rate_hz));
        }
        self.telemetry.validate(self.loop_.rate_hz)?;
        // The other programs' sections of the shared file: --check-config checks them too.
        self.logger.validate()?;
        if self.bus.kind == BusKind::Can && self.bus.interface.is_empty() {
            return Err("bus.interface must name a CAN interface (e.g. \"vcan0\")".into());
        }
        self.can.validate().map_err(|e| format!("can: {e}"))?;
        crate::logging::validate_level(&self.log.level).map_err(|e| format!("log.level {e}"))?;
        if let Some(p) = self.rt.fifo_priority {
            if !(1..=99).contains(&p) {
                return Err(format!("rt.fifo_priority must be within 1..=99, got {p}"));
            }
        }
        if self.rt.prefault_stack_bytes > MAX_PREFAULT_STACK_BYTES {
            return Err(format!(
                "rt.prefault_stack_bytes = {} is more than {MAX_PREFAULT_STACK_BYTES} (64 MiB); \
                 the loop needs a few hundred KiB (default 262144)",
                self.rt.prefault_stack_bytes
            ));
        }
        // A wait of at least one period, at most 10 s: beyond, the sensor-paced loop would
        // sit blind for minutes, and the ns deadline arithmetic would overflow.
        let period_ms = 1e3 / l.rate_hz;
        if l.pacing == Pacing::Sensor
            && !(l.sensor_timeout_ms.is_finite()
                && (period_ms..=MAX_SENSOR_TIMEOUT_MS).contains(&l.sensor_timeout_ms))
        {
            return Err(format!(
                "loop.sensor_timeout_ms must be within one period ({period_ms} ms) ..= \
                 {MAX_SENSOR_TIMEOUT_MS} ms, got {}",
                l.sensor_timeout_ms
            ));
        }
        self.controller.ppc.validate().map_err(|e| format!("controller.ppc.{e}"))?;
        self.controller.pi.validate().map_err(|e| format!("controller.{e}"))?;
        self.model.validate().map_err(|e| format!("model.{e}"))?;
        if self.estimator.delay_samples > 1 {
            return Err(format!(
                "estimator.delay_samples must be 0 or 1, got {}",
                self.estimator.delay_samples
            ));
        }
        let reference = Reference::new(&self.reference).map_err(|e| e.to_string())?;
        let lim = &self.limits;
        if !(lim.position_min_m.is_finite()
            && lim.position_max_m.is_finite()
            && lim.position_min_m < lim.position_max_m)
        {
            return Err(format!(
                "limits.position_min_m ({}) must be finite and below limits.position_max_m ({})",
                lim.position_min_m, lim.position_max_m
            ));
        }
        reference.check_within(lim.position_min_m, lim.position_max_m)?;
        reference.check_dynamics(l.rate_hz, self.model.max_speed_mps())?;
        if !(lim.pressure_max_pa.is_finite() && lim.pressure_max_pa > 0.0) {
            return Err(format!(
                "limits.pressure_max_pa must be positive, got {}",
                lim.pressure_max_pa
            ));
        }
        if let Some(u) = lim.command_max_v {
            if !(u.is_finite() && u > 0.0) {
                return Err(format!("limits.command_max_v must be positive, got {u}"));
            }
        }
        self.check_limits_in_can_range()?;
        // After [limits]: the supervisor's band follows them (follow_limits).
        self.supervisor.validate()?;
        self.check_valve_scale()?;
        self.check_supply_window()?;
        let s = &self.safety;
        if s.stale_cycles == 0 {
            return Err("safety.stale_cycles must be at least 1".into());
        }
        if s.safe_command_v != 0.0 {
            return Err(format!(
                "safety.safe_command_v = {} V: a disabled or Safe valve frame's command is ignored by the amplifier, \
                 which centres the spool itself (docs/can-protocol.md, \"Valve amplifier\"); it must be 0 (or absent)",
                s.safe_command_v
            ));
        }
        if self.bus.kind == BusKind::Sim {
            let sim = &self.sim;
            sim.plant.validate().map_err(|e| format!("sim.plant.{e}"))?;
            sim.plant
                .with_uncertainty(&sim.uncertainty)
                .validate()
                .map_err(|e| format!("sim.uncertainty makes sim.plant.{e}"))?;
            Load::from_spec(&sim.load).map_err(|e| format!("sim.{e}"))?;
            if !sim.initial_position_m.is_finite() {
                return Err(format!(
                    "sim.initial_position_m must be finite, got {}",
                    sim.initial_position_m
                ));
            }
            if let Some(t) = sim.stop_sensors_after_s {
                if !(t.is_finite() && t >= 0.0) {
                    return Err(format!("sim.stop_sensors_after_s must be >= 0, got {t}"));
                }
            }
            if sim.sensors == SimSensors::OnSync && !(l.send_sync && l.pacing == Pacing::Timer) {
                return Err("sim.sensors = \"on_sync\" needs loop.send_sync = true and loop.pacing = \"timer\"".into());
            }
            if !(sim.valve_latency_s.is_finite() && sim.valve_latency_s >= 0.0) {
                return Err(format!(
                    "sim.valve_latency_s must be >= 0, got {}",
                    sim.valve_latency_s
                ));
            }
            if sim.corrupt_every == Some(0) {
                return Err("sim.corrupt_every must be at least 1".into());
            }
            let hpu =
                crate::rig::FaultConfig { hpu_off_s: sim.hpu_off_window(), ..Default::default() };
            hpu.validate().map_err(|e| format!("sim.hpu_off_after_s / sim.hpu_on_after_s: {e}"))?;
            if sim.hpu_on_after_s.is_some() && sim.hpu_off_after_s.is_none() {
                return Err("sim.hpu_on_after_s needs sim.hpu_off_after_s".into());
            }
        }
        Ok(())
    }

    /// One consistency check of the valve's scale (issue 14: `valve_full_scale_v = 10` beside
    /// `command_max_v` = 1612 V clamped silently, a 161x gain error). The frame's ±100 % is the
    /// full spool stroke ±`model.xv_max_m`, so `can.valve_full_scale_v` must be the model's
    /// u_max = xv_max_m / ksv_mpv (the model's "V" stays inside the control law), and
    /// `command_max_v` must not exceed it.
    fn check_valve_scale(&self) -> Result<(), String> {
        let fs = self.can.valve_full_scale_v;
        let u_max = self.model.u_max_v();
        if ((fs - u_max) / u_max).abs() > 1e-4 {
            return Err(format!(
                "can.valve_full_scale_v = {fs} V must equal model.xv_max_m / model.ksv_mpv = {} / {} = {u_max:.4} V \
                 (100 % of the valve frame is the full spool stroke); fix the model's K_sv or x_vmax, or remove the key",
                self.model.xv_max_m, self.model.ksv_mpv
            ));
        }
        let u = self.command_max_v();
        if u > fs * (1.0 + 1e-9) {
            return Err(format!(
                "limits.command_max_v = {u} V exceeds can.valve_full_scale_v = {fs} V (100 %): \
                 the codec would clamp what the controller believes it sends"
            ));
        }
        Ok(())
    }

    /// A limit the sensor frames cannot carry can never trip: a reading beyond the CAN range is
    /// refused as `out_of_range` (and ends as a stale fault), never compared with the limit.
    fn check_limits_in_can_range(&self) -> Result<(), String> {
        let (l, c) = (&self.limits, &self.can);
        for (key, v) in [("position_min_m", l.position_min_m), ("position_max_m", l.position_max_m)]
        {
            if v.abs() >= c.position_limit_m {
                return Err(format!(
                    "limits.{key} = {v} m is outside the position the sensor frame can carry \
                     (|x| < can.position_limit_m = {} m): it could never trip",
                    c.position_limit_m
                ));
            }
        }
        for (key, v) in [
            ("pressure_max_pa", Some(l.pressure_max_pa)),
            ("supply_min_pa", l.supply_min_pa),
            ("supply_max_pa", l.supply_max_pa),
        ] {
            if let Some(v) = v.filter(|&v| v >= c.pressure_limit_pa) {
                return Err(format!(
                    "limits.{key} = {v} Pa is beyond the pressure the sensor frame can carry \
                     (< can.pressure_limit_pa = {} Pa): it could never trip",
                    c.pressure_limit_pa
                ));
            }
        }
        Ok(())
    }

    /// `[limits] supply_min_pa` / `supply_max_pa` must be positive, ordered and hold the
    /// model's own p_s (a window without it would trip on a healthy supply at once).
    fn check_supply_window(&self) -> Result<(), String> {
        let l = &self.limits;
        let ps = self.model.ps_pa;
        for (key, v) in [("supply_min_pa", l.supply_min_pa), ("supply_max_pa", l.supply_max_pa)] {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    return Err(format!("limits.{key} must be a positive pressure in Pa, got {v}"));
                }
            }
        }
        if let Some(lo) = l.supply_min_pa.filter(|&lo| lo >= ps) {
            return Err(format!(
                "limits.supply_min_pa = {lo} Pa is not below model.ps_pa = {ps} Pa: a healthy supply would trip it"
            ));
        }
        if let Some(hi) = l.supply_max_pa.filter(|&hi| hi <= ps) {
            return Err(format!(
                "limits.supply_max_pa = {hi} Pa is not above model.ps_pa = {ps} Pa: a healthy supply would trip it"
            ));
        }
        Ok(())
    }

    /// The command saturation in force, V.
    pub fn command_max_v(&self) -> f64 {
        self.limits.command_max_v.unwrap_or_else(|| self.model.u_max_v())
    }

    /// A few lines for `--check-config`.
    pub fn summary(&self) -> String {
        let bus = match self.bus.kind {
            BusKind::Sim => "sim (in-process plant)".to_owned(),
            BusKind::Can => format!("can on {}", self.bus.interface),
        };
        format!(
            "bus: {bus}\nloop: {} Hz, {:?} pacing, sync {}\ncontroller: {}\nreference: {:?}, blend {} s\nlimits: position {}..{} m, pressure <= {} Pa, |u| <= {:.3} V\nsafety: stale after {} cycles, safe command {} V, on fault {:?}\nrt: {:?}, fifo priority {:?}, mlockall {}",
            self.loop_.rate_hz,
            self.loop_.pacing,
            self.loop_.send_sync,
            self.controller.kind.as_str(),
            self.reference.waveform,
            self.reference.blend_s,
            self.limits.position_min_m,
            self.limits.position_max_m,
            self.limits.pressure_max_pa,
            self.command_max_v(),
            self.safety.stale_cycles,
            self.safety.safe_command_v,
            self.safety.on_fault,
            self.rt.policy,
            self.rt.fifo_priority,
            self.rt.lock_memory,
        )
    }
}

/// FNV-1a 64 of the config file's bytes (`StatusSample::config_hash`): which config a
/// daemon runs, and whether a log's run had this one (`ehs-sim replay`).
pub fn config_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_sim_default() {
        let c = AxisConfig::from_toml("").unwrap();
        assert_eq!(c.bus.kind, BusKind::Sim);
        assert_eq!(c.loop_.rate_hz, 1000.0);
        assert_eq!(c.reference.waveform, Waveform::PaperLow {});
        assert_eq!(c.reference.blend_s, 1.0);
        assert_eq!(c.safety.stale_cycles, 2);
    }

    #[test]
    fn installed_defaults_do_not_move_the_cylinder() {
        let c = AxisConfig::from_toml("").unwrap();
        assert!(!c.safety.start_enabled, "nothing moves without an operator");
        let shipped = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/ehsd.toml"),
        )
        .unwrap();
        let c = AxisConfig::from_toml(&shipped).unwrap();
        assert!(!c.safety.start_enabled);
        assert_eq!(c.reference.waveform, Waveform::HoldPresent {});
    }

    #[test]
    fn the_sim_bus_knows_its_loop_delay_and_can_does_not() {
        let c = AxisConfig::from_toml("").unwrap();
        assert_eq!(c.known_loop_delay_samples(), Some(1.0));
        let c = AxisConfig::from_toml("[sim]\nvalve_latency_s = 0.0005\n").unwrap();
        assert_eq!(c.known_loop_delay_samples(), Some(1.5));
        let c = AxisConfig::from_toml("[bus]\nkind = \"can\"\n").unwrap();
        assert_eq!(c.known_loop_delay_samples(), None);
    }

    #[test]
    fn a_constant_needs_its_position() {
        let e = AxisConfig::from_toml("[reference]\nkind = \"constant\"\n").unwrap_err();
        assert!(e.contains("position_m") && e.contains("hold_present"), "{e}");
        let c = AxisConfig::from_toml("[reference]\nkind = \"hold_present\"\n").unwrap();
        assert_eq!(c.reference.waveform, Waveform::HoldPresent {});
    }

    #[test]
    fn a_reference_beyond_the_limits_is_refused_with_field_and_value() {
        // Issue 14: ±30 mm limits beside the paper's 55.8 mm demand.
        let e = AxisConfig::from_toml("[limits]\nposition_min_m = -0.03\nposition_max_m = 0.03\n")
            .unwrap_err();
        assert!(e.contains("limits.position_max_m = 0.03") && e.contains("0.0558"), "{e}");
        let e = AxisConfig::from_toml(
            "[reference]\nkind = \"sine\"\namplitude_m = 0.01\nfrequency_hz = 1\noffset_m = -0.05\n\
             [limits]\nposition_min_m = -0.055\n",
        )
        .unwrap_err();
        assert!(e.contains("limits.position_min_m = -0.055") && e.contains("-0.06"), "{e}");
        let e =
            AxisConfig::from_toml("[reference]\nkind = \"ramp\"\nrate_mps = 0.001\n").unwrap_err();
        assert!(e.contains("duration_s"), "{e}");
        // Inside: accepted, and negative scale flips the range.
        AxisConfig::from_toml(
            "[reference]\nkind = \"step\"\nheight_m = 0.04\namplitude_scale = -1\n\
             [limits]\nposition_min_m = -0.041\nposition_max_m = 0.001\n",
        )
        .unwrap();
        let e = AxisConfig::from_toml(
            "[reference]\nkind = \"step\"\nheight_m = 0.04\namplitude_scale = -1\n\
             [limits]\nposition_min_m = -0.039\nposition_max_m = 0.05\n",
        )
        .unwrap_err();
        assert!(e.contains("limits.position_min_m"), "{e}");
    }

    #[test]
    fn errors_name_the_field() {
        let e = AxisConfig::from_toml("[loop]\nrate_hz = 0\n").unwrap_err();
        assert!(e.contains("loop.rate_hz"), "{e}");
        let e = AxisConfig::from_toml("[loop]\nratehz = 1000\n").unwrap_err();
        assert!(e.contains("ratehz"), "{e}");
        let e = AxisConfig::from_toml("[bus]\nkind = \"usb\"\n").unwrap_err();
        assert!(e.contains("usb"), "{e}");
        let e = AxisConfig::from_toml("[limits]\nposition_min_m = 0.2\nposition_max_m = 0.1\n")
            .unwrap_err();
        assert!(e.contains("limits.position_min_m"), "{e}");
        let e = AxisConfig::from_toml("[safety]\nstale_cycles = 0\n").unwrap_err();
        assert!(e.contains("safety.stale_cycles"), "{e}");
        let e = AxisConfig::from_toml("[controller.ppc]\nk2 = -1\n").unwrap_err();
        assert!(e.contains("controller.ppc.gains.k2"), "{e}");
        let e = AxisConfig::from_toml("[can]\nvalve_full_scale_v = 10\n").unwrap_err();
        assert!(e.contains("can.valve_full_scale_v = 10") && e.contains("model.ksv_mpv"), "{e}");
        let e = AxisConfig::from_toml("[limits]\ncommand_max_v = 2000\n").unwrap_err();
        assert!(e.contains("limits.command_max_v = 2000"), "{e}");
        AxisConfig::from_toml("[limits]\ncommand_max_v = 800\n").unwrap();
        let e = AxisConfig::from_toml("[sim]\ncorrupt_every = 0\n").unwrap_err();
        assert!(e.contains("sim.corrupt_every"), "{e}");
    }

    /// Issue 14, point 8: a tightened `[limits]` moves the supervisor's band with it (still
    /// inside, so its interlock comes first); what `[supervisor]` sets is kept.
    #[test]
    fn supervisor_limits_follow_the_daemon_limits() {
        let d = AxisConfig::from_toml("").unwrap();
        assert_eq!(d.supervisor, SupervisorConfig::default(), "defaults are the derived values");
        let c = AxisConfig::from_toml(
            "[reference]\nkind = \"hold_present\"\n\
             [limits]\nposition_min_m = -0.03\nposition_max_m = 0.01\npressure_max_pa = 9e6\n",
        )
        .unwrap();
        let (p, q) = (c.supervisor.position, c.supervisor.pressure);
        assert!((p.min_m - (-0.029)).abs() < 1e-12 && (p.max_m - 0.009).abs() < 1e-12, "{p:?}");
        assert!((q.max_pa - 8.4e6).abs() < 1e-6, "{q:?}");
        let c = AxisConfig::from_toml(
            "[reference]\nkind = \"hold_present\"\n\
             [limits]\nposition_min_m = -0.03\nposition_max_m = 0.03\n\
             [supervisor.position]\nmax_m = 0.02\n[supervisor.pressure]\nmax_pa = 5e6\n",
        )
        .unwrap();
        let (p, q) = (c.supervisor.position, c.supervisor.pressure);
        assert_eq!((p.max_m, q.max_pa), (0.02, 5e6), "given keys are kept");
        assert!((p.min_m - (-0.0285)).abs() < 1e-12, "the key not given follows: {p:?}");
    }

    #[test]
    fn supply_window_and_safe_command_are_checked() {
        // The model's p_s (100 bar) must lie inside the window, or a healthy supply trips it.
        let ok =
            AxisConfig::from_toml("[limits]\nsupply_min_pa = 8e6\nsupply_max_pa = 12e6\n").unwrap();
        assert_eq!((ok.limits.supply_min_pa, ok.limits.supply_max_pa), (Some(8e6), Some(12e6)));
        assert_eq!(
            AxisConfig::from_toml("").unwrap().limits.supply_min_pa,
            None,
            "off when absent"
        );
        let e = AxisConfig::from_toml("[limits]\nsupply_min_pa = 11e6\n").unwrap_err();
        assert!(e.contains("limits.supply_min_pa = 11000000") && e.contains("model.ps_pa"), "{e}");
        let e = AxisConfig::from_toml("[limits]\nsupply_max_pa = 9e6\n").unwrap_err();
        assert!(e.contains("limits.supply_max_pa"), "{e}");
        let e = AxisConfig::from_toml("[limits]\nsupply_min_pa = -1.0\n").unwrap_err();
        assert!(e.contains("limits.supply_min_pa must be a positive"), "{e}");
        // The amplifier ignores a Safe frame's command: a non-zero one would only mislead.
        let e = AxisConfig::from_toml("[safety]\nsafe_command_v = 5.0\n").unwrap_err();
        assert!(e.contains("safety.safe_command_v = 5") && e.contains("centres the spool"), "{e}");
        assert!(
            AxisConfig::from_toml("[safety]\nsafe_command_v = 0.0\n").is_ok(),
            "old configs keep working"
        );
        let e = AxisConfig::from_toml("[sim]\nhpu_off_after_s = 2.0\nhpu_on_after_s = 1.0\n")
            .unwrap_err();
        assert!(e.contains("sim.hpu_off_after_s"), "{e}");
    }

    #[test]
    fn fnv1a_known_values() {
        assert_eq!(config_hash(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(config_hash(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
