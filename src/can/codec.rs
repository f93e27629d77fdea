//! Encode SI samples into CAN frames and decode frames back, allocation-free.
//!
//! Packing goes through the `SignalSpec`s of `protocol::MESSAGES`, so the layout checked
//! against the DBC is the layout used. Encoding rounds to the nearest raw step and saturates at
//! the valid range (reporting it); decoding rejects anything a receiver must not act on.

use crc::{Crc, CRC_8_SAE_J1850};

use super::protocol::*;

/// Linux `can_id` flag bits; a `RawFrame` id with any of them set is never one of ours.
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (AUTOSAR E2E profile 1 style).
const CRC8: Crc<u8> = Crc::<u8>::new(&CRC_8_SAE_J1850);

/// A classic CAN frame as plain data. `id` follows Linux `can_id`: the 11/29-bit id plus the
/// `CAN_EFF_FLAG`/`CAN_RTR_FLAG`/`CAN_ERR_FLAG` bits; only plain standard data frames are ours.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawFrame {
    pub id: u32,
    /// Data length code, 0..=8 (a larger value is `Reject::WrongDlc`).
    pub len: u8,
    /// Payload; bytes at and beyond `len` are ignored and zero on encode.
    pub data: [u8; 8],
}

impl RawFrame {
    pub const fn new(id: u32, len: u8, data: [u8; 8]) -> Self {
        Self { id, len, data }
    }

    /// Copies up to 8 bytes; `None` if `bytes` is longer than 8.
    pub fn from_slice(id: u32, bytes: &[u8]) -> Option<Self> {
        if bytes.len() > 8 {
            return None;
        }
        let mut data = [0u8; 8];
        data[..bytes.len()].copy_from_slice(bytes);
        Some(Self { id, len: bytes.len() as u8, data })
    }

    /// The valid part of `data` (at most 8 bytes).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// Valve amplifier mode (2 bits). Value 3 (formerly "Test") is not defined: a frame carrying it
/// is rejected as `Reject::OutOfRange`, so the amplifier keeps its last valid frame (and its
/// watchdog runs on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum ValveMode {
    /// Amplifier output off: fail-safe spool position.
    #[default]
    Off = 0,
    /// Follow `command_pct` (with `enable` set).
    ClosedLoop = 1,
    /// Fail-safe spool position, ignoring `command_pct`.
    Safe = 2,
}

impl ValveMode {
    pub const ALL: [ValveMode; 3] = [ValveMode::Off, ValveMode::ClosedLoop, ValveMode::Safe];

    /// Mode from the low 2 bits of `bits`; `None` for the undefined value 3.
    pub const fn from_bits(bits: u8) -> Option<Self> {
        match bits & 0b11 {
            0 => Some(ValveMode::Off),
            1 => Some(ValveMode::ClosedLoop),
            2 => Some(ValveMode::Safe),
            _ => None,
        }
    }

    /// Name as in the DBC's value table.
    pub const fn name(self) -> &'static str {
        match self {
            ValveMode::Off => "Off",
            ValveMode::ClosedLoop => "ClosedLoop",
            ValveMode::Safe => "Safe",
        }
    }
}

/// `SensorPosition` in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionSample {
    /// Piston position, m.
    pub position_m: f64,
    /// Sensor reports its own fault; a receiver rejects such a frame (`Reject::SensorFault`).
    pub sensor_fault: bool,
    /// Alive counter, 0..=15 (higher bits are dropped on encode).
    pub counter: u8,
}

/// `SensorPressure` in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PressureSample {
    /// Chamber A pressure, Pa.
    pub p_a_pa: f64,
    /// Chamber B pressure, Pa.
    pub p_b_pa: f64,
    /// Supply pressure, Pa.
    pub p_s_pa: f64,
    /// Alive counter, 0..=15.
    pub counter: u8,
}

/// `ValveSetpoint` as the amplifier reads it: the command in % of full spool stroke (what
/// the frame carries; `Codec::pct_from_v` and `Codec::v_from_pct` convert from and to the
/// controller's model volts).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ValveSetpoint {
    /// Spool position demand, % of full stroke (±100 %; + extends the piston).
    pub command_pct: f64,
    /// Amplifier enable; with `false` the amplifier must not drive the valve.
    pub enable: bool,
    pub mode: ValveMode,
    /// Alive counter, 0..=15.
    pub counter: u8,
}

impl ValveSetpoint {
    /// The command the controller sends when it gives up control: 0 %, disabled, safe mode.
    pub const fn fail_safe(counter: u8) -> Self {
        Self { command_pct: 0.0, enable: false, mode: ValveMode::Safe, counter }
    }

    /// The one amplifier rule (docs/can-protocol.md "Valve amplifier"), shared by the sim
    /// bus, ehs-plant and the spec: only `enable = 1` with mode ClosedLoop drives the spool to
    /// `command_pct`; anything else (enable = 0, Off, Safe) ignores the command and puts the
    /// spool at the amplifier's own fail-safe position (`None` here; centre, 0 %).
    pub fn drive_pct(&self) -> Option<f64> {
        (self.enable && self.mode == ValveMode::ClosedLoop).then_some(self.command_pct)
    }
}

/// `ControllerStatus`: daemon state code and fault bits (their meaning belongs to the daemon).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerStatus {
    pub state: u8,
    pub faults: u16,
    /// Alive counter, 0..=15.
    pub counter: u8,
}

/// One decoded, valid frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decoded {
    Sync,
    Position(PositionSample),
    Pressure(PressureSample),
    Valve(ValveSetpoint),
    Status(ControllerStatus),
}

impl Decoded {
    pub const fn kind(&self) -> FrameKind {
        match self {
            Decoded::Sync => FrameKind::Sync,
            Decoded::Position(_) => FrameKind::Position,
            Decoded::Pressure(_) => FrameKind::Pressure,
            Decoded::Valve(_) => FrameKind::Valve,
            Decoded::Status(_) => FrameKind::Status,
        }
    }

    /// The alive counter, if the kind has one.
    pub const fn counter(&self) -> Option<u8> {
        match self {
            Decoded::Sync => None,
            Decoded::Position(s) => Some(s.counter),
            Decoded::Pressure(s) => Some(s.counter),
            Decoded::Valve(s) => Some(s.counter),
            Decoded::Status(s) => Some(s.counter),
        }
    }
}

/// Why a received frame is not used. The discriminant indexes `RejectCounters`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
#[repr(u8)]
pub enum Reject {
    /// Not one of the configured ids (or an extended/RTR/error frame).
    #[error("unknown CAN id")]
    UnknownId = 0,
    /// Known id with a data length other than the protocol's.
    #[error("wrong DLC")]
    WrongDlc = 1,
    /// CRC-8 over data id + bytes 0..6 does not match byte 7.
    #[error("bad CRC")]
    BadCrc = 2,
    /// Same alive counter as the last accepted frame of this kind, or 1..=7 behind it: a
    /// stale frame (repeat or replay; see `rx::CounterTracker`).
    #[error("repeated or older alive counter")]
    RepeatedCounter = 3,
    /// Counter jumped by more than one: frames were lost. Counted by `RxValidator`, but the
    /// frame itself is accepted (it is the freshest data); never returned as an error.
    #[error("skipped alive counter")]
    SkippedCounter = 4,
    /// A value outside its physical range (position beyond the limit, pressure above the
    /// limit, valve command beyond ±100 %, the undefined valve mode 3).
    #[error("value out of range")]
    OutOfRange = 5,
    /// The position sensor flags itself faulty; its value must not be used.
    #[error("sensor reports fault")]
    SensorFault = 6,
}

impl Reject {
    pub const COUNT: usize = 7;
    pub const ALL: [Reject; Reject::COUNT] = [
        Reject::UnknownId,
        Reject::WrongDlc,
        Reject::BadCrc,
        Reject::RepeatedCounter,
        Reject::SkippedCounter,
        Reject::OutOfRange,
        Reject::SensorFault,
    ];

    /// Stable snake_case name for telemetry and logs.
    pub const fn name(self) -> &'static str {
        match self {
            Reject::UnknownId => "unknown_id",
            Reject::WrongDlc => "wrong_dlc",
            Reject::BadCrc => "bad_crc",
            Reject::RepeatedCounter => "repeated_counter",
            Reject::SkippedCounter => "skipped_counter",
            Reject::OutOfRange => "out_of_range",
            Reject::SensorFault => "sensor_fault",
        }
    }
}

/// An encoded frame and whether a value had to be saturated (or was NaN) to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub struct Encoded {
    pub frame: RawFrame,
    /// True if some value's nearest raw step lay outside the valid range, or it was NaN
    /// (encoded as 0). The frame still carries a valid, in-range value.
    pub clamped: bool,
}

/// CRC-8 of a frame: over the data id (the 11-bit CAN id as 2 bytes, little-endian) followed by
/// bytes 0..=6, so a frame copied onto another id fails its check.
pub fn frame_crc(id: u32, data: &[u8; 8]) -> u8 {
    let mut d = CRC8.digest();
    d.update(&(id as u16).to_le_bytes());
    d.update(&data[..CRC_COVERED_BYTES]);
    d.finalize()
}

/// The next alive counter after `c` (4 bits, wraps 15 -> 0).
pub const fn next_counter(c: u8) -> u8 {
    c.wrapping_add(1) & 0x0F
}

/// Every frame's counter has this layout (checked in `protocol` tests and against the DBC).
const COUNTER_SIG: SignalSpec = SIG_POSITION_COUNTER;

const fn mask(len: u8) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1u64 << len) - 1
    }
}

/// Writes the low `s.len` bits of `raw` at `s.start_bit` (Intel bit order).
fn put(data: &mut [u8; 8], s: &SignalSpec, raw: u64) {
    let mut word = u64::from_le_bytes(*data);
    let m = mask(s.len) << s.start_bit;
    word = (word & !m) | ((raw << s.start_bit) & m);
    *data = word.to_le_bytes();
}

/// Reads an unsigned raw signal.
fn get_u(data: &[u8; 8], s: &SignalSpec) -> u64 {
    (u64::from_le_bytes(*data) >> s.start_bit) & mask(s.len)
}

/// Reads a two's-complement raw signal, sign-extended.
fn get_i(data: &[u8; 8], s: &SignalSpec) -> i64 {
    let shift = 64 - u32::from(s.len);
    ((get_u(data, s) << shift) as i64) >> shift
}

/// Nearest raw step to `x / step`, saturated to `[lo, hi]`; NaN gives 0. Returns (raw, clamped).
fn quantise(x: f64, step: f64, lo: i64, hi: i64) -> (i64, bool) {
    if x.is_nan() {
        return (0, true);
    }
    let r = (x / step).round();
    if r > hi as f64 {
        (hi, true)
    } else if r < lo as f64 {
        (lo, true)
    } else {
        (r as i64, false)
    }
}

/// Largest raw value whose physical value is within `limit` (small tolerance for `limit` being
/// an exact multiple of `step` that floating point misses by an ulp), capped at the field type.
fn raw_limit(limit: f64, step: f64, type_max: i64) -> i64 {
    let r = (limit / step * (1.0 + 1e-12)).floor();
    if r >= type_max as f64 {
        type_max
    } else {
        r as i64
    }
}

/// Encoder/decoder for one validated `CanProtocol`. Cheap to copy; all hot-path work is integer
/// arithmetic and one CRC over 9 bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Codec {
    proto: CanProtocol,
    position_raw_limit: i64,
    pressure_raw_limit: i64,
    valve_v_per_bit: f64,
}

impl Default for Codec {
    fn default() -> Self {
        Self::new(CanProtocol::default()).expect("default protocol is valid")
    }
}

impl Codec {
    /// Validates `proto` and precomputes raw limits.
    pub fn new(proto: CanProtocol) -> Result<Self, ProtocolError> {
        proto.validate()?;
        Ok(Self {
            proto,
            position_raw_limit: raw_limit(
                proto.position_limit_m,
                proto.position_m_per_bit,
                i32::MAX as i64,
            ),
            pressure_raw_limit: raw_limit(
                proto.pressure_limit_pa,
                proto.pressure_pa_per_bit,
                u16::MAX as i64,
            ),
            valve_v_per_bit: proto.valve_full_scale_v / VALVE_FULL_SCALE_RAW as f64,
        })
    }

    pub const fn protocol(&self) -> &CanProtocol {
        &self.proto
    }

    /// Configured id of `kind`.
    pub const fn id(&self, kind: FrameKind) -> u32 {
        self.proto.id(kind)
    }

    /// Which kind a received `can_id` is; `None` for foreign, extended, RTR or error frames.
    pub fn kind_of(&self, id: u32) -> Option<FrameKind> {
        if id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG) != 0 {
            return None;
        }
        FrameKind::ALL.into_iter().find(|k| self.proto.id(*k) == id)
    }

    /// Physical step sizes in force (m, Pa, V per raw bit).
    pub const fn position_m_per_bit(&self) -> f64 {
        self.proto.position_m_per_bit
    }
    pub const fn pressure_pa_per_bit(&self) -> f64 {
        self.proto.pressure_pa_per_bit
    }
    pub const fn valve_v_per_bit(&self) -> f64 {
        self.valve_v_per_bit
    }

    /// Controller volts (the paper's model "V") as % of full spool stroke:
    /// 100 % = `valve_full_scale_v`.
    pub fn pct_from_v(&self, u_v: f64) -> f64 {
        u_v * (100.0 / self.proto.valve_full_scale_v)
    }

    /// % of full spool stroke as the controller's model volts.
    pub fn v_from_pct(&self, pct: f64) -> f64 {
        pct * (self.proto.valve_full_scale_v / 100.0)
    }

    /// A setpoint for a command in model volts (converted to % of stroke).
    pub fn setpoint_v(&self, u_v: f64, enable: bool, mode: ValveMode) -> ValveSetpoint {
        ValveSetpoint { command_pct: self.pct_from_v(u_v), enable, mode, counter: 0 }
    }

    /// Adds counter (byte 6 low nibble) and CRC (byte 7).
    fn seal(&self, kind: FrameKind, mut data: [u8; 8], counter: u8) -> RawFrame {
        let id = self.id(kind);
        put(&mut data, &COUNTER_SIG, u64::from(counter & 0x0F));
        data[CRC_BYTE] = frame_crc(id, &data);
        RawFrame { id, len: kind.dlc(), data }
    }

    pub fn encode_sync(&self) -> RawFrame {
        RawFrame { id: self.proto.sync_id, len: 0, data: [0; 8] }
    }

    pub fn encode_position(&self, s: &PositionSample) -> Encoded {
        let lim = self.position_raw_limit;
        let (raw, clamped) = quantise(s.position_m, self.proto.position_m_per_bit, -lim, lim);
        let mut data = [0u8; 8];
        put(&mut data, &SIG_POSITION, raw as u64);
        put(&mut data, &SIG_POSITION_SENSOR_FAULT, u64::from(s.sensor_fault));
        Encoded { frame: self.seal(FrameKind::Position, data, s.counter), clamped }
    }

    pub fn encode_pressure(&self, s: &PressureSample) -> Encoded {
        let (lim, step) = (self.pressure_raw_limit, self.proto.pressure_pa_per_bit);
        let mut data = [0u8; 8];
        let mut clamped = false;
        for (p, sig) in
            [(s.p_a_pa, &SIG_PRESSURE_A), (s.p_b_pa, &SIG_PRESSURE_B), (s.p_s_pa, &SIG_PRESSURE_S)]
        {
            let (raw, c) = quantise(p, step, 0, lim);
            clamped |= c;
            put(&mut data, sig, raw as u64);
        }
        Encoded { frame: self.seal(FrameKind::Pressure, data, s.counter), clamped }
    }

    pub fn encode_valve(&self, s: &ValveSetpoint) -> Encoded {
        let lim = VALVE_FULL_SCALE_RAW;
        let (raw, clamped) = quantise(s.command_pct, VALVE_PCT_PER_BIT, -lim, lim);
        let mut data = [0u8; 8];
        put(&mut data, &SIG_VALVE_COMMAND, raw as u64);
        put(&mut data, &SIG_VALVE_ENABLE, u64::from(s.enable));
        put(&mut data, &SIG_VALVE_MODE, s.mode as u64);
        Encoded { frame: self.seal(FrameKind::Valve, data, s.counter), clamped }
    }

    pub fn encode_status(&self, s: &ControllerStatus) -> RawFrame {
        let mut data = [0u8; 8];
        put(&mut data, &SIG_CTRL_STATE, u64::from(s.state));
        put(&mut data, &SIG_CTRL_FAULTS, u64::from(s.faults));
        self.seal(FrameKind::Status, data, s.counter)
    }

    /// Id, DLC and CRC checks; returns the kind of an authentic frame.
    pub fn check_envelope(&self, f: &RawFrame) -> Result<FrameKind, Reject> {
        let kind = self.kind_of(f.id).ok_or(Reject::UnknownId)?;
        if f.len != kind.dlc() {
            return Err(Reject::WrongDlc);
        }
        if kind.has_counter_and_crc() && frame_crc(f.id, &f.data) != f.data[CRC_BYTE] {
            return Err(Reject::BadCrc);
        }
        Ok(kind)
    }

    /// The alive counter of an authentic frame of `kind` (None for SYNC).
    pub fn counter_of(kind: FrameKind, f: &RawFrame) -> Option<u8> {
        kind.has_counter_and_crc().then(|| get_u(&f.data, &COUNTER_SIG) as u8)
    }

    /// Stateless decode: envelope checks, then range and sensor-fault checks. No counter check
    /// (that needs history: use `RxValidator`). Reserved bits are ignored.
    pub fn decode(&self, f: &RawFrame) -> Result<Decoded, Reject> {
        let kind = self.check_envelope(f)?;
        self.decode_payload(kind, f)
    }

    /// Payload decode of a frame that passed `check_envelope` as `kind`.
    pub fn decode_payload(&self, kind: FrameKind, f: &RawFrame) -> Result<Decoded, Reject> {
        let d = &f.data;
        let counter = Self::counter_of(kind, f).unwrap_or(0);
        match kind {
            FrameKind::Sync => Ok(Decoded::Sync),
            FrameKind::Position => {
                let raw = get_i(d, &SIG_POSITION);
                if get_u(d, &SIG_POSITION_SENSOR_FAULT) != 0 {
                    return Err(Reject::SensorFault);
                }
                if raw.abs() > self.position_raw_limit {
                    return Err(Reject::OutOfRange);
                }
                Ok(Decoded::Position(PositionSample {
                    position_m: raw as f64 * self.proto.position_m_per_bit,
                    sensor_fault: false,
                    counter,
                }))
            }
            FrameKind::Pressure => {
                let step = self.proto.pressure_pa_per_bit;
                let mut p = [0.0; 3];
                for (out, sig) in
                    p.iter_mut().zip([&SIG_PRESSURE_A, &SIG_PRESSURE_B, &SIG_PRESSURE_S])
                {
                    let raw = get_u(d, sig) as i64;
                    if raw > self.pressure_raw_limit {
                        return Err(Reject::OutOfRange);
                    }
                    *out = raw as f64 * step;
                }
                Ok(Decoded::Pressure(PressureSample {
                    p_a_pa: p[0],
                    p_b_pa: p[1],
                    p_s_pa: p[2],
                    counter,
                }))
            }
            FrameKind::Valve => {
                let raw = get_i(d, &SIG_VALVE_COMMAND);
                let mode = ValveMode::from_bits(get_u(d, &SIG_VALVE_MODE) as u8);
                let (Some(mode), true) = (mode, raw.abs() <= VALVE_FULL_SCALE_RAW) else {
                    return Err(Reject::OutOfRange);
                };
                Ok(Decoded::Valve(ValveSetpoint {
                    command_pct: raw as f64 * VALVE_PCT_PER_BIT,
                    enable: get_u(d, &SIG_VALVE_ENABLE) != 0,
                    mode,
                    counter,
                }))
            }
            FrameKind::Status => Ok(Decoded::Status(ControllerStatus {
                state: get_u(d, &SIG_CTRL_STATE) as u8,
                faults: get_u(d, &SIG_CTRL_FAULTS) as u16,
                counter,
            })),
        }
    }

    /// Position as the controller would see it after the bus: encode then decode (the offline
    /// simulator uses this so its sensor values carry the real quantisation and saturation).
    /// `Err` if the frame would be rejected (sensor fault).
    pub fn quantise_position(&self, s: &PositionSample) -> Result<PositionSample, Reject> {
        match self.decode(&self.encode_position(s).frame)? {
            Decoded::Position(q) => Ok(q),
            _ => unreachable!("a position frame decodes as a position"),
        }
    }

    /// Pressures as the controller would see them after the bus.
    pub fn quantise_pressure(&self, s: &PressureSample) -> PressureSample {
        match self.decode(&self.encode_pressure(s).frame) {
            Ok(Decoded::Pressure(q)) => q,
            other => unreachable!("an encoded pressure frame always decodes: {other:?}"),
        }
    }

    /// Valve setpoint as the amplifier would see it after the bus.
    pub fn quantise_valve(&self, s: &ValveSetpoint) -> ValveSetpoint {
        match self.decode(&self.encode_valve(s).frame) {
            Ok(Decoded::Valve(q)) => q,
            other => unreachable!("an encoded valve frame always decodes: {other:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_is_sae_j1850() {
        // Catalogue check value of CRC-8/SAE-J1850.
        assert_eq!(CRC8.checksum(b"123456789"), 0x4B);
    }

    #[test]
    fn crc_covers_id_then_bytes_0_to_6() {
        let data = [1, 2, 3, 4, 5, 6, 7, 0xEE];
        let expect = CRC8.checksum(&[0x81, 0x01, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(frame_crc(0x181, &data), expect);
    }

    #[test]
    fn known_position_frame_bytes() {
        let c = Codec::default();
        let f = c
            .encode_position(&PositionSample {
                position_m: -0.1,
                sensor_fault: true,
                counter: 0x1A,
            })
            .frame;
        // -1_000_000 = 0xFFF0BDC0 little-endian; fault bit; counter 0xA in byte 6.
        assert_eq!(f.id, 0x181);
        assert_eq!(f.len, 8);
        assert_eq!(&f.data[..7], &[0xC0, 0xBD, 0xF0, 0xFF, 0x01, 0x00, 0x0A]);
        assert_eq!(f.data[7], frame_crc(0x181, &f.data));
    }

    #[test]
    fn known_valve_frame_bytes() {
        let c = Codec::default();
        let fs = DEFAULT_VALVE_FULL_SCALE_V;
        let e = c.encode_valve(&c.setpoint_v(0.25 * fs, true, ValveMode::Safe));
        assert!(!e.clamped);
        // 25 % = 250000 = 0x0003D090; enable bit 32, mode 2 in bits 33..34 -> byte 4 = 0b101.
        assert_eq!(&e.frame.data[..7], &[0x90, 0xD0, 0x03, 0x00, 0x05, 0, 0]);
        let e =
            c.encode_valve(&ValveSetpoint { command_pct: -12.5, counter: 3, ..Default::default() });
        // -12.5 % = -125000 = 0xFFFE17B8.
        assert_eq!(&e.frame.data[..7], &[0xB8, 0x17, 0xFE, 0xFF, 0x00, 0, 3]);
    }

    #[test]
    fn volts_and_percent_convert_with_the_full_scale() {
        let c = Codec::new(CanProtocol { valve_full_scale_v: 10.0, ..Default::default() }).unwrap();
        assert_eq!(c.pct_from_v(2.5), 25.0);
        assert_eq!(c.v_from_pct(-40.0), -4.0);
        let d = Codec::default();
        assert!((d.pct_from_v(DEFAULT_VALVE_FULL_SCALE_V) - 100.0).abs() < 1e-12);
    }

    #[test]
    fn mode_3_is_rejected_and_only_enabled_closed_loop_drives() {
        let c = Codec::default();
        let mut f = c
            .encode_valve(&ValveSetpoint { command_pct: 10.0, enable: true, ..Default::default() })
            .frame;
        f.data[4] |= 0b110; // mode bits 1-2 = 3
        f.data[7] = frame_crc(f.id, &f.data);
        assert_eq!(c.decode(&f), Err(Reject::OutOfRange));
        let sp = |enable, mode| ValveSetpoint { command_pct: 10.0, enable, mode, counter: 0 };
        assert_eq!(sp(true, ValveMode::ClosedLoop).drive_pct(), Some(10.0));
        for (en, m) in [
            (false, ValveMode::ClosedLoop),
            (true, ValveMode::Off),
            (true, ValveMode::Safe),
            (false, ValveMode::Safe),
        ] {
            assert_eq!(sp(en, m).drive_pct(), None, "{en} {m:?}");
        }
    }

    #[test]
    fn encoding_saturates_and_reports() {
        let c = Codec::default();
        let fs = DEFAULT_VALVE_FULL_SCALE_V;
        let e = c.encode_valve(&c.setpoint_v(1.2 * fs, false, ValveMode::Off));
        assert!(e.clamped);
        let q = c.quantise_valve(&c.setpoint_v(1.2 * fs, false, ValveMode::Off));
        assert!((q.command_pct - 100.0).abs() < 1e-9);
        let e = c.encode_position(&PositionSample { position_m: f64::NAN, ..Default::default() });
        assert!(e.clamped);
        assert_eq!(c.decode(&e.frame).unwrap(), Decoded::Position(PositionSample::default()));
        let q = c.quantise_pressure(&PressureSample {
            p_a_pa: -5.0e5,
            p_b_pa: 1.0e9,
            p_s_pa: 21.0e6,
            counter: 0,
        });
        assert_eq!((q.p_a_pa, q.p_b_pa, q.p_s_pa), (0.0, 40.0e6, 21.0e6));
        assert!(
            c.encode_pressure(&PressureSample { p_a_pa: -5.0e5, ..Default::default() }).clamped
        );
    }

    #[test]
    fn exact_limits_are_in_range() {
        let c = Codec::default();
        let q = c
            .quantise_position(&PositionSample { position_m: -0.2, ..Default::default() })
            .unwrap();
        assert!((q.position_m + 0.2).abs() < 1e-12);
        assert!(
            !c.encode_position(&PositionSample { position_m: 0.2, ..Default::default() }).clamped
        );
        assert!(
            !c.encode_pressure(&PressureSample { p_s_pa: 40.0e6, ..Default::default() }).clamped
        );
    }

    #[test]
    fn configured_ids_and_scale_are_used() {
        let p = CanProtocol { valve_id: 0x211, valve_full_scale_v: 24.0, ..Default::default() };
        let c = Codec::new(p).unwrap();
        let f = c.encode_valve(&c.setpoint_v(12.0, false, ValveMode::Off)).frame;
        assert_eq!(f.id, 0x211);
        assert_eq!(i32::from_le_bytes([f.data[0], f.data[1], f.data[2], f.data[3]]), 500_000);
        assert_eq!(Codec::default().decode(&f), Err(Reject::UnknownId));
    }

    #[test]
    fn foreign_flags_are_unknown() {
        let c = Codec::default();
        let mut f = c.encode_position(&PositionSample::default()).frame;
        f.id |= CAN_EFF_FLAG;
        assert_eq!(c.decode(&f), Err(Reject::UnknownId));
        let mut f = c.encode_sync();
        f.id |= CAN_RTR_FLAG;
        assert_eq!(c.decode(&f), Err(Reject::UnknownId));
    }

    #[test]
    fn sync_roundtrip_and_dlc() {
        let c = Codec::default();
        assert_eq!(c.decode(&c.encode_sync()), Ok(Decoded::Sync));
        let f = RawFrame::from_slice(0x080, &[0]).unwrap();
        assert_eq!(c.decode(&f), Err(Reject::WrongDlc));
    }
}
