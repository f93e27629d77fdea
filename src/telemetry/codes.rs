//! The codes every process reads from telemetry, status and CAN: the daemon's state, its
//! fault kinds (bit numbers of `fault_bits` / `CtrlFaults`) and the controller code. One
//! definition here; ehsd writes them, ehs-ctl, ehs-tap, ehs-logger and ehs-supervisor decode them.

use serde::Serialize;

use crate::control::ControllerKind;

/// Daemon state; the discriminant is the `CtrlState` code of the ControllerStatus frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum DaemonState {
    Init = 0,
    WaitingForSensors = 1,
    Enabled = 2,
    Fault = 3,
}

impl DaemonState {
    /// Every state, in code order.
    pub const ALL: [DaemonState; 4] =
        [Self::Init, Self::WaitingForSensors, Self::Enabled, Self::Fault];

    /// The state of a `CtrlState` code (unknown codes read as `Fault`, the safe side).
    pub const fn from_code(c: u8) -> Self {
        match Self::from_known_code(c) {
            Some(s) => s,
            None => Self::Fault,
        }
    }

    /// The state of a known code; `None` for a code no daemon sends.
    pub const fn from_known_code(c: u8) -> Option<Self> {
        match c {
            0 => Some(Self::Init),
            1 => Some(Self::WaitingForSensors),
            2 => Some(Self::Enabled),
            3 => Some(Self::Fault),
            _ => None,
        }
    }

    /// The snake_case name, as in the status JSON and every tool.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Init => "init",
            Self::WaitingForSensors => "waiting_for_sensors",
            Self::Enabled => "enabled",
            Self::Fault => "fault",
        }
    }

    /// The name of a code, `unknown` for a code no daemon sends.
    pub const fn name_of_code(c: u8) -> &'static str {
        match Self::from_known_code(c) {
            Some(s) => s.name(),
            None => "unknown",
        }
    }
}

/// Why the daemon latched its fault; bit `1 << kind` in the status frame's `CtrlFaults`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum FaultKind {
    /// No valid position frame for more than `stale_cycles` cycles while enabled.
    StalePosition = 0,
    /// No valid pressure frame for more than `stale_cycles` cycles while enabled.
    StalePressure = 1,
    /// Measured position outside `limits.position_min_m..=position_max_m`.
    PositionLimit = 2,
    /// Measured p_A or p_B above `limits.pressure_max_pa`.
    PressureLimit = 3,
    /// PPC e/rho left its bounds (only with `safety.envelope_violation = "fault"`).
    Envelope = 4,
    /// Sensor pacing: no complete sensor set within `loop.sensor_timeout_ms` while enabled.
    SensorTimeout = 5,
    /// The state estimate or the demand became NaN/infinite.
    NonFinite = 6,
    /// A supervisor (or operator) interlock: safe setpoint until `reset-fault`.
    Interlock = 7,
    /// `telemetry.supervisor_timeout_ms` passed without a supervisor heartbeat.
    SupervisorLost = 8,
    /// The loop missed more than `safety.max_missed_periods` periods in a row while enabled.
    Stall = 9,
    /// Supply pressure p_S outside `limits.supply_min_pa..=supply_max_pa` (an HPU that is off
    /// or a failing pump / relief valve).
    SupplyPressure = 10,
    /// The PPC law latched a runaway: it kept asking for the valve rail away from the demand
    /// (docs/control.md, "Never away from the demand").
    Runaway = 11,
}

impl FaultKind {
    /// Every fault, in bit order.
    pub const ALL: [FaultKind; 12] = [
        Self::StalePosition,
        Self::StalePressure,
        Self::PositionLimit,
        Self::PressureLimit,
        Self::Envelope,
        Self::SensorTimeout,
        Self::NonFinite,
        Self::Interlock,
        Self::SupervisorLost,
        Self::Stall,
        Self::SupplyPressure,
        Self::Runaway,
    ];

    pub const fn bit(self) -> u16 {
        1 << self as u8
    }

    /// The snake_case name, as in the status JSON, the telemetry docs and every tool.
    pub const fn name(self) -> &'static str {
        match self {
            Self::StalePosition => "stale_position",
            Self::StalePressure => "stale_pressure",
            Self::PositionLimit => "position_limit",
            Self::PressureLimit => "pressure_limit",
            Self::Envelope => "envelope",
            Self::SensorTimeout => "sensor_timeout",
            Self::NonFinite => "non_finite",
            Self::Interlock => "interlock",
            Self::SupervisorLost => "supervisor_lost",
            Self::Stall => "stall",
            Self::SupplyPressure => "supply_pressure",
            Self::Runaway => "runaway",
        }
    }

    /// The latched fault of a `CtrlFaults` / `fault_bits` set (the lowest; only one latches).
    pub fn of_bits(bits: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|k| bits & k.bit() != 0)
    }

    /// Names of the set bits in bit order; bits without a fault read `bitN`.
    pub fn names_of_bits(bits: u16) -> Vec<String> {
        (0..16u8)
            .filter(|b| bits & (1 << b) != 0)
            .map(|b| {
                Self::ALL
                    .get(usize::from(b))
                    .map_or_else(|| format!("bit{b}"), |k| k.name().to_owned())
            })
            .collect()
    }
}

/// Telemetry code of a controller kind (0 PPC, 1 PI).
pub const fn controller_code(k: ControllerKind) -> u8 {
    match k {
        ControllerKind::Ppc => 0,
        ControllerKind::Pi => 1,
    }
}

/// The controller of a telemetry code; `None` for a code no daemon sends.
pub const fn controller_of_code(c: u8) -> Option<ControllerKind> {
    match c {
        0 => Some(ControllerKind::Ppc),
        1 => Some(ControllerKind::Pi),
        _ => None,
    }
}

/// The name (`ppc`, `pi`) of a controller code, `unknown` for a code no daemon sends.
pub fn controller_name(c: u8) -> &'static str {
    controller_of_code(c).map_or("unknown", ControllerKind::as_str)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for s in DaemonState::ALL {
            assert_eq!(DaemonState::from_known_code(s as u8), Some(s));
            assert_eq!(DaemonState::name_of_code(s as u8), s.name());
        }
        assert_eq!(DaemonState::from_code(200), DaemonState::Fault);
        assert_eq!(DaemonState::name_of_code(4), "unknown");
        for k in [ControllerKind::Ppc, ControllerKind::Pi] {
            assert_eq!(controller_of_code(controller_code(k)), Some(k));
        }
        assert_eq!(controller_name(7), "unknown");
        for (i, k) in FaultKind::ALL.iter().enumerate() {
            assert_eq!(*k as usize, i, "ALL is in bit order");
        }
    }

    #[test]
    fn serde_names_are_the_names() {
        for s in DaemonState::ALL {
            assert_eq!(serde_json::to_string(&s).unwrap(), format!("\"{}\"", s.name()));
        }
        for k in FaultKind::ALL {
            assert_eq!(serde_json::to_string(&k).unwrap(), format!("\"{}\"", k.name()));
        }
    }
}
