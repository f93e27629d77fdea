//! The wire protocol as data: frame ids, byte layout and scaling of every signal.
//!
//! `MESSAGES` is the single source of truth inside the code: the codec packs and unpacks
//! through these specs, `CanProtocol::default()` takes its values from them, and
//! `tests/dbc.rs` checks them against `config/ehsd.dbc` so the DBC and the codec cannot drift.

use serde::{Deserialize, Serialize};

/// Kinds of frame this protocol knows. The discriminant indexes per-kind arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum FrameKind {
    /// 0x080, DLC 0: CANopen-style SYNC sent by the controller at cycle start.
    Sync = 0,
    /// 0x181: cylinder position from the position sensor.
    Position = 1,
    /// 0x182: chamber and supply pressures from the pressure sensors.
    Pressure = 2,
    /// 0x201: valve command from the controller to the valve amplifier.
    Valve = 3,
    /// 0x701: controller state and fault bits (optional, e.g. 10 Hz).
    Status = 4,
}

impl FrameKind {
    pub const COUNT: usize = 5;
    pub const ALL: [FrameKind; FrameKind::COUNT] = [
        FrameKind::Sync,
        FrameKind::Position,
        FrameKind::Pressure,
        FrameKind::Valve,
        FrameKind::Status,
    ];

    /// The message's spec (name, default id, DLC, signals).
    pub const fn spec(self) -> &'static MessageSpec {
        &MESSAGES[self as usize]
    }

    /// Message name as in the DBC.
    pub const fn name(self) -> &'static str {
        self.spec().name
    }

    /// Data length this kind must have on the wire.
    pub const fn dlc(self) -> u8 {
        self.spec().dlc
    }

    /// Whether the frame carries an alive counter (byte 6 low nibble) and CRC (byte 7).
    pub const fn has_counter_and_crc(self) -> bool {
        !matches!(self, FrameKind::Sync)
    }
}

/// One signal of a message: Intel (little-endian) bit numbering, `physical = raw * factor + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSpec {
    /// Signal name as in the DBC.
    pub name: &'static str,
    /// Bit position of the least significant bit, counting bit 0 of byte 0 as 0.
    pub start_bit: u8,
    /// Length in bits.
    pub len: u8,
    /// Always true here: every signal is little-endian (`@1` in the DBC).
    pub little_endian: bool,
    /// Two's-complement signed raw value.
    pub signed: bool,
    /// Physical units per raw bit (SI unit given in `unit`).
    pub factor: f64,
    pub offset: f64,
    /// Physical range accepted by a receiver; beyond it the frame is `Reject::OutOfRange`.
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
}

/// One message: default id, DLC and its signals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageSpec {
    pub kind: FrameKind,
    /// Message name as in the DBC.
    pub name: &'static str,
    /// Default standard 11-bit id (overridable through `CanProtocol`).
    pub default_id: u32,
    pub dlc: u8,
    pub signals: &'static [SignalSpec],
}

#[allow(clippy::too_many_arguments)] // one table row per call; reads like the DBC line
const fn sig(
    name: &'static str,
    start_bit: u8,
    len: u8,
    signed: bool,
    factor: f64,
    min: f64,
    max: f64,
    unit: &'static str,
) -> SignalSpec {
    SignalSpec {
        name,
        start_bit,
        len,
        little_endian: true,
        signed,
        factor,
        offset: 0.0,
        min,
        max,
        unit,
    }
}

/// Bit of the 4-bit alive counter (low nibble of byte 6) in every frame with data.
pub const COUNTER_START_BIT: u8 = 48;
pub const COUNTER_LEN: u8 = 4;
/// Byte of the CRC-8 in every frame with data.
pub const CRC_BYTE: usize = 7;
/// Bytes covered by the CRC after the 2-byte data id.
pub const CRC_COVERED_BYTES: usize = 7;

/// Raw valve command that means 100 % of the spool stroke (0.0001 % per bit).
pub const VALVE_FULL_SCALE_RAW: i64 = 1_000_000;
/// The valve command on the bus is in % of full spool stroke: 100 % at raw ±1 000 000.
pub const VALVE_PCT_PER_BIT: f64 = 100.0 / VALVE_FULL_SCALE_RAW as f64;
/// Default volts at 100 % valve command: the paper's x_vmax/K_sv = 7.9 mm / 4.9 µm/V
/// (docs/control.md, "Valve range"). 32 bits keep the step at 1 ppm of the range.
pub const DEFAULT_VALVE_FULL_SCALE_V: f64 = 7.9e-3 / 4.9e-6;

pub const DEFAULT_SYNC_ID: u32 = 0x080;
pub const DEFAULT_POSITION_ID: u32 = 0x181;
pub const DEFAULT_PRESSURE_ID: u32 = 0x182;
pub const DEFAULT_VALVE_ID: u32 = 0x201;
pub const DEFAULT_STATUS_ID: u32 = 0x701;

/// Position: i32, 0.1 µm/bit, ±0.2 m.
pub const SIG_POSITION: SignalSpec = sig("Position", 0, 32, true, 1e-7, -0.2, 0.2, "m");
pub const SIG_POSITION_SENSOR_FAULT: SignalSpec =
    sig("PositionSensorFault", 32, 1, false, 1.0, 0.0, 1.0, "");
pub const SIG_POSITION_COUNTER: SignalSpec =
    sig("PositionCounter", COUNTER_START_BIT, COUNTER_LEN, false, 1.0, 0.0, 15.0, "");
pub const SIG_POSITION_CRC: SignalSpec = sig("PositionCrc", 56, 8, false, 1.0, 0.0, 255.0, "");

/// Pressures: u16, 0.01 bar = 1 kPa per bit, 0..400 bar.
pub const SIG_PRESSURE_A: SignalSpec = sig("PressureA", 0, 16, false, 1000.0, 0.0, 40.0e6, "Pa");
pub const SIG_PRESSURE_B: SignalSpec = sig("PressureB", 16, 16, false, 1000.0, 0.0, 40.0e6, "Pa");
pub const SIG_PRESSURE_S: SignalSpec = sig("PressureS", 32, 16, false, 1000.0, 0.0, 40.0e6, "Pa");
pub const SIG_PRESSURE_COUNTER: SignalSpec =
    sig("PressureCounter", COUNTER_START_BIT, COUNTER_LEN, false, 1.0, 0.0, 15.0, "");
pub const SIG_PRESSURE_CRC: SignalSpec = sig("PressureCrc", 56, 8, false, 1.0, 0.0, 255.0, "");

/// Valve command: i32 in % of full spool stroke, ±1 000 000 = ±100 % (0.0001 % per bit).
/// The controller's model volts map onto it through `valve_full_scale_v` (100 %).
pub const SIG_VALVE_COMMAND: SignalSpec =
    sig("ValveCommand", 0, 32, true, VALVE_PCT_PER_BIT, -100.0, 100.0, "%");
pub const SIG_VALVE_ENABLE: SignalSpec = sig("ValveEnable", 32, 1, false, 1.0, 0.0, 1.0, "");
/// 0 Off, 1 ClosedLoop, 2 Safe; 3 is not defined (a frame with it is `Reject::OutOfRange`).
pub const SIG_VALVE_MODE: SignalSpec = sig("ValveMode", 33, 2, false, 1.0, 0.0, 2.0, "");
pub const SIG_VALVE_COUNTER: SignalSpec =
    sig("ValveCounter", COUNTER_START_BIT, COUNTER_LEN, false, 1.0, 0.0, 15.0, "");
pub const SIG_VALVE_CRC: SignalSpec = sig("ValveCrc", 56, 8, false, 1.0, 0.0, 255.0, "");

/// Controller status: state code, fault bits.
pub const SIG_CTRL_STATE: SignalSpec = sig("CtrlState", 0, 8, false, 1.0, 0.0, 255.0, "");
pub const SIG_CTRL_FAULTS: SignalSpec = sig("CtrlFaults", 8, 16, false, 1.0, 0.0, 65535.0, "");
pub const SIG_CTRL_COUNTER: SignalSpec =
    sig("CtrlCounter", COUNTER_START_BIT, COUNTER_LEN, false, 1.0, 0.0, 15.0, "");
pub const SIG_CTRL_CRC: SignalSpec = sig("CtrlCrc", 56, 8, false, 1.0, 0.0, 255.0, "");

/// Every message of the protocol, indexed by `FrameKind as usize`.
pub const MESSAGES: [MessageSpec; FrameKind::COUNT] = [
    MessageSpec {
        kind: FrameKind::Sync,
        name: "Sync",
        default_id: DEFAULT_SYNC_ID,
        dlc: 0,
        signals: &[],
    },
    MessageSpec {
        kind: FrameKind::Position,
        name: "SensorPosition",
        default_id: DEFAULT_POSITION_ID,
        dlc: 8,
        signals: &[SIG_POSITION, SIG_POSITION_SENSOR_FAULT, SIG_POSITION_COUNTER, SIG_POSITION_CRC],
    },
    MessageSpec {
        kind: FrameKind::Pressure,
        name: "SensorPressure",
        default_id: DEFAULT_PRESSURE_ID,
        dlc: 8,
        signals: &[
            SIG_PRESSURE_A,
            SIG_PRESSURE_B,
            SIG_PRESSURE_S,
            SIG_PRESSURE_COUNTER,
            SIG_PRESSURE_CRC,
        ],
    },
    MessageSpec {
        kind: FrameKind::Valve,
        name: "ValveSetpoint",
        default_id: DEFAULT_VALVE_ID,
        dlc: 8,
        signals: &[
            SIG_VALVE_COMMAND,
            SIG_VALVE_ENABLE,
            SIG_VALVE_MODE,
            SIG_VALVE_COUNTER,
            SIG_VALVE_CRC,
        ],
    },
    MessageSpec {
        kind: FrameKind::Status,
        name: "ControllerStatus",
        default_id: DEFAULT_STATUS_ID,
        dlc: 8,
        signals: &[SIG_CTRL_STATE, SIG_CTRL_FAULTS, SIG_CTRL_COUNTER, SIG_CTRL_CRC],
    },
];

/// CAN ids and scaling, as read from the daemon's TOML config (`[can.protocol]` or similar).
/// Every field is optional in TOML; missing ones take the DBC values. Check with
/// [`CanProtocol::validate`] (done by `Codec::new`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanProtocol {
    /// SYNC id (standard 11-bit), default 0x080.
    pub sync_id: u32,
    /// `SensorPosition` id, default 0x181.
    pub position_id: u32,
    /// `SensorPressure` id, default 0x182.
    pub pressure_id: u32,
    /// `ValveSetpoint` id, default 0x201.
    pub valve_id: u32,
    /// `ControllerStatus` id, default 0x701.
    pub status_id: u32,
    /// Position resolution in m per raw bit, default 1e-7 (0.1 µm).
    pub position_m_per_bit: f64,
    /// Largest valid |position| in m, default 0.2.
    pub position_limit_m: f64,
    /// Pressure resolution in Pa per raw bit, default 1000 (0.01 bar).
    pub pressure_pa_per_bit: f64,
    /// Largest valid pressure in Pa, default 40e6 (400 bar).
    pub pressure_limit_pa: f64,
    /// The controller's model volts that 100 % spool stroke (raw ±1 000 000) means: the codec
    /// converts V ↔ % with it. Default x_vmax/K_sv = 1612.245 V (must equal the model's).
    pub valve_full_scale_v: f64,
}

impl Default for CanProtocol {
    fn default() -> Self {
        Self {
            sync_id: DEFAULT_SYNC_ID,
            position_id: DEFAULT_POSITION_ID,
            pressure_id: DEFAULT_PRESSURE_ID,
            valve_id: DEFAULT_VALVE_ID,
            status_id: DEFAULT_STATUS_ID,
            position_m_per_bit: SIG_POSITION.factor,
            position_limit_m: SIG_POSITION.max,
            pressure_pa_per_bit: SIG_PRESSURE_A.factor,
            pressure_limit_pa: SIG_PRESSURE_A.max,
            valve_full_scale_v: DEFAULT_VALVE_FULL_SCALE_V,
        }
    }
}

/// A `CanProtocol` that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error("CAN id {id:#x} of {frame} is not a standard 11-bit id (0..=0x7ff)")]
    IdOutOfRange { frame: &'static str, id: u32 },
    #[error("CAN id {id:#x} is used by more than one frame")]
    DuplicateId { id: u32 },
    #[error("{field} = {value} must be finite and > 0")]
    BadScale { field: &'static str, value: f64 },
    #[error("{field}: limit {limit} is smaller than one raw step {step}")]
    LimitBelowStep { field: &'static str, limit: f64, step: f64 },
}

impl CanProtocol {
    /// The configured id of a frame kind.
    pub const fn id(&self, kind: FrameKind) -> u32 {
        match kind {
            FrameKind::Sync => self.sync_id,
            FrameKind::Position => self.position_id,
            FrameKind::Pressure => self.pressure_id,
            FrameKind::Valve => self.valve_id,
            FrameKind::Status => self.status_id,
        }
    }

    /// Checks ids are distinct standard ids and scales are positive and finite.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        for (i, kind) in FrameKind::ALL.iter().enumerate() {
            let id = self.id(*kind);
            if id > 0x7FF {
                return Err(ProtocolError::IdOutOfRange { frame: kind.name(), id });
            }
            if FrameKind::ALL[..i].iter().any(|k| self.id(*k) == id) {
                return Err(ProtocolError::DuplicateId { id });
            }
        }
        let scales = [
            ("position_m_per_bit", self.position_m_per_bit),
            ("position_limit_m", self.position_limit_m),
            ("pressure_pa_per_bit", self.pressure_pa_per_bit),
            ("pressure_limit_pa", self.pressure_limit_pa),
            ("valve_full_scale_v", self.valve_full_scale_v),
        ];
        for (field, value) in scales {
            if !(value.is_finite() && value > 0.0) {
                return Err(ProtocolError::BadScale { field, value });
            }
        }
        if self.position_limit_m < self.position_m_per_bit {
            return Err(ProtocolError::LimitBelowStep {
                field: "position_limit_m",
                limit: self.position_limit_m,
                step: self.position_m_per_bit,
            });
        }
        if self.pressure_limit_pa < self.pressure_pa_per_bit {
            return Err(ProtocolError::LimitBelowStep {
                field: "pressure_limit_pa",
                limit: self.pressure_limit_pa,
                step: self.pressure_pa_per_bit,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_indexed_by_kind() {
        for kind in FrameKind::ALL {
            assert_eq!(kind.spec().kind, kind);
        }
    }

    #[test]
    fn signals_fit_and_do_not_overlap() {
        for m in &MESSAGES {
            let mut used = 0u64;
            for s in m.signals {
                let end = s.start_bit as u32 + s.len as u32;
                assert!(end <= 8 * m.dlc as u32, "{} overflows {}", s.name, m.name);
                let mask = ((1u128 << s.len) - 1) as u64;
                let bits = mask << s.start_bit;
                assert_eq!(used & bits, 0, "{} overlaps in {}", s.name, m.name);
                used |= bits;
            }
        }
    }

    #[test]
    fn counter_and_crc_share_one_layout() {
        for m in MESSAGES.iter().filter(|m| m.kind.has_counter_and_crc()) {
            let n = m.signals.len();
            let (ctr, crc) = (&m.signals[n - 2], &m.signals[n - 1]);
            assert!(ctr.name.ends_with("Counter") && crc.name.ends_with("Crc"), "{}", m.name);
            assert_eq!((ctr.start_bit, ctr.len), (COUNTER_START_BIT, COUNTER_LEN));
            assert_eq!((crc.start_bit as usize, crc.len), (8 * CRC_BYTE, 8));
        }
    }

    #[test]
    fn toml_overrides_only_what_it_names() {
        let p: CanProtocol =
            toml::from_str("position_id = 0x191\nvalve_full_scale_v = 24.0\n").unwrap();
        assert_eq!(p.position_id, 0x191);
        assert_eq!(p.valve_full_scale_v, 24.0);
        assert_eq!(p.pressure_id, DEFAULT_PRESSURE_ID);
        assert_eq!(p.position_m_per_bit, 1e-7);
        assert!(
            toml::from_str::<CanProtocol>("positon_id = 1\n").is_err(),
            "typos must not pass silently"
        );
    }

    #[test]
    fn validate_rejects_bad_configs() {
        assert_eq!(CanProtocol::default().validate(), Ok(()));
        let dup = CanProtocol { pressure_id: DEFAULT_POSITION_ID, ..Default::default() };
        assert_eq!(dup.validate(), Err(ProtocolError::DuplicateId { id: DEFAULT_POSITION_ID }));
        let ext = CanProtocol { valve_id: 0x800, ..Default::default() };
        assert!(matches!(ext.validate(), Err(ProtocolError::IdOutOfRange { id: 0x800, .. })));
        let nan = CanProtocol { valve_full_scale_v: f64::NAN, ..Default::default() };
        assert!(matches!(
            nan.validate(),
            Err(ProtocolError::BadScale { field: "valve_full_scale_v", .. })
        ));
        let tiny = CanProtocol { position_limit_m: 1e-9, ..Default::default() };
        assert!(matches!(tiny.validate(), Err(ProtocolError::LimitBelowStep { .. })));
    }
}
