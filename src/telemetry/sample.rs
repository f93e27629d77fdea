//! The per-cycle telemetry sample: one fixed `#[repr(C)]` layout, shared by every process
//! (and language) that subscribes. `docs/telemetry.md` lists every field, unit and offset
//! (generated from [`FIELDS`] through `super::layout`; a test keeps them in step).
//!
//! Layout rules: 8-byte fields first, then 4-, 2- and 1-byte ones, explicit padding, no
//! implicit holes; the size is a multiple of 8. A change of layout bumps [`SAMPLE_VERSION`]
//! (and the type name, so old subscribers refuse to connect instead of misreading).

use iceoryx2::prelude::ZeroCopySend;

/// Layout version carried in every sample.
pub const SAMPLE_VERSION: u32 = 2;

/// Number of frame-reject counters (one per `can::Reject` kind).
pub const REJECT_KINDS: usize = crate::can::Reject::COUNT;

/// `flags` bit: the position or pressure sample of this cycle was held, not fresh.
pub const FLAG_HELD_SAMPLE: u8 = 1 << 0;
/// `flags` bit: the command was saturated (controller or daemon limit).
pub const FLAG_SATURATED: u8 = 1 << 1;
/// `flags` bit: PPC e/rho left its bounds this cycle.
pub const FLAG_ENVELOPE_VIOLATION: u8 = 1 << 2;
/// `flags` bit: the reference is frozen (supervisor "hold" or operator).
pub const FLAG_HOLD: u8 = 1 << 3;
/// `flags` bit: the valve enable bit of the setpoint sent this cycle.
pub const FLAG_VALVE_ENABLE: u8 = 1 << 4;
/// `flags` bit: a supervisor interlock is latched.
pub const FLAG_INTERLOCK: u8 = 1 << 5;

/// One control cycle, as the loop saw it. SI units; `*_ns` are nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.TelemetrySample.v2")]
pub struct TelemetrySample {
    /// Cycles the loop executed before this one (0, 1, 2, … without holes: a jump is a
    /// sample lost between the loop and the reader).
    pub cycle: u64,
    /// The pacer's period index of this cycle (timer pacing: it jumps over periods the loop
    /// missed in a stall; sensor pacing: equal to `cycle`).
    pub period: u64,
    /// CLOCK_MONOTONIC at the cycle's wake-up (ns).
    pub time_ns: u64,
    /// Demand yd (m) and its derivative (m/s).
    pub yd_m: f64,
    pub yd_dot_mps: f64,
    /// Measured position from the sensor frame (m).
    pub x1_meas_m: f64,
    /// Estimated position, velocity and load pressure (m, m/s, Pa).
    pub x1_m: f64,
    pub x2_mps: f64,
    pub x3_pa: f64,
    /// Measured chamber pressures and p_L = p_A − p_B (Pa).
    pub p_a_pa: f64,
    pub p_b_pa: f64,
    pub p_l_pa: f64,
    /// Tracking error e = x1 − yd (m), eq. (4).
    pub e_m: f64,
    /// Performance function rho(t) (-), Definition 1.
    pub rho: f64,
    /// Envelope bounds rho·e_min, rho·e_max (m).
    pub e_lo_m: f64,
    pub e_hi_m: f64,
    /// Backstepping errors z1 (-), z2 (m/s), z3 (Pa).
    pub z1: f64,
    pub z2: f64,
    pub z3: f64,
    /// Dynamic-surface errors S1 (m/s), S2 (Pa).
    pub s1: f64,
    pub s2: f64,
    /// Valve command before and after saturation (V, the paper's u).
    pub u_raw_v: f64,
    pub u_v: f64,
    /// Frames rejected so far, per `can::Reject` kind (see docs/can-protocol.md).
    pub rejects: [u32; REJECT_KINDS],
    /// Wake-up latency after the deadline (ns; 0 with sensor pacing).
    pub latency_ns: u32,
    /// Work from wake-up to the setpoint sent (ns) of the previous cycle.
    pub work_ns: u32,
    /// Layout version, [`SAMPLE_VERSION`].
    pub version: u32,
    /// Latched fault bits (`1 << FaultKind`).
    pub fault_bits: u16,
    /// Daemon state (`DaemonState` code: 0 init, 1 waiting, 2 enabled, 3 fault).
    pub state: u8,
    /// Controller in use (0 PPC, 1 PI).
    pub controller: u8,
    /// `FLAG_*` bits.
    pub flags: u8,
    /// Explicit padding to a multiple of 8 bytes (always 0).
    pub _pad: [u8; 11],
}

/// Scalar type of a payload field, as docs and readers (CSV, MCAP JSON, other languages) need
/// it. The telemetry sample has no `I32`; the status sample has one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    U8,
    U16,
    U32,
    U64,
    I32,
    F64,
}

impl FieldType {
    pub const fn size(self) -> usize {
        match self {
            Self::U8 => 1,
            Self::U16 => 2,
            Self::U32 | Self::I32 => 4,
            Self::U64 | Self::F64 => 8,
        }
    }
    pub const fn name(self) -> &'static str {
        match self {
            Self::U8 => "u8",
            Self::U16 => "u16",
            Self::U32 => "u32",
            Self::U64 => "u64",
            Self::I32 => "i32",
            Self::F64 => "f64",
        }
    }
}

/// One scalar of the sample (arrays are expanded, `rejects[0]` …).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub offset: usize,
    pub ty: FieldType,
    pub unit: &'static str,
    pub doc: &'static str,
}

macro_rules! fields {
    ($( $name:literal => $field:ident $([$i:literal])? : $ty:ident, $unit:literal, $doc:literal; )*) => {
        /// Every scalar of [`TelemetrySample`] in layout order (generated docs, CSV header,
        /// MCAP schema).
        pub const FIELDS: &[Field] = &[ $( Field {
            name: $name,
            offset: core::mem::offset_of!(TelemetrySample, $field) $( + $i * FieldType::$ty.size() )?,
            ty: FieldType::$ty,
            unit: $unit,
            doc: $doc,
        }, )* ];

        impl TelemetrySample {
            /// Field `i` of [`FIELDS`] as f64 (integers converted exactly up to 2^53).
            pub fn value(&self, i: usize) -> f64 {
                let mut k = 0usize;
                $(
                    if k == i { return self.$field $([$i])? as f64; }
                    k += 1;
                )*
                let _ = k;
                f64::NAN
            }
        }
    };
}

fields! {
    "cycle" => cycle: U64, "-", "cycles executed before this one; consecutive (a jump is a lost sample)";
    "period" => period: U64, "-", "pacer period index (jumps over periods missed in a stall)";
    "time_ns" => time_ns: U64, "ns", "CLOCK_MONOTONIC at wake-up";
    "yd_m" => yd_m: F64, "m", "demand yd";
    "yd_dot_mps" => yd_dot_mps: F64, "m/s", "demand derivative";
    "x1_meas_m" => x1_meas_m: F64, "m", "measured position (sensor frame)";
    "x1_m" => x1_m: F64, "m", "estimated position";
    "x2_mps" => x2_mps: F64, "m/s", "estimated velocity";
    "x3_pa" => x3_pa: F64, "Pa", "estimated load pressure";
    "p_a_pa" => p_a_pa: F64, "Pa", "measured chamber A pressure";
    "p_b_pa" => p_b_pa: F64, "Pa", "measured chamber B pressure";
    "p_l_pa" => p_l_pa: F64, "Pa", "measured load pressure pA - pB";
    "e_m" => e_m: F64, "m", "tracking error e = x1_m - yd (estimated x1, not x1_meas_m), eq. (4)";
    "rho" => rho: F64, "-", "performance function rho(t)";
    "e_lo_m" => e_lo_m: F64, "m", "lower envelope rho*e_min";
    "e_hi_m" => e_hi_m: F64, "m", "upper envelope rho*e_max";
    "z1" => z1: F64, "-", "transformed error z1, eq. (6)";
    "z2" => z2: F64, "m/s", "z2 = x2 - alpha1";
    "z3" => z3: F64, "Pa", "z3 = x3 - alpha2";
    "s1" => s1: F64, "m/s", "surface error S1 = alpha1 - beta1";
    "s2" => s2: F64, "Pa", "surface error S2 = alpha2 - beta2";
    "u_raw_v" => u_raw_v: F64, "V", "command before saturation";
    "u_v" => u_v: F64, "V", "command sent (after saturation)";
    "rejects_unknown_id" => rejects[0]: U32, "frames", "rejected: unknown id";
    "rejects_wrong_dlc" => rejects[1]: U32, "frames", "rejected: wrong DLC";
    "rejects_bad_crc" => rejects[2]: U32, "frames", "rejected: bad CRC";
    "rejects_repeated_counter" => rejects[3]: U32, "frames", "rejected: repeated or older alive counter (stale, replay)";
    "rejects_skipped_counter" => rejects[4]: U32, "frames", "accepted after an alive-counter gap";
    "rejects_out_of_range" => rejects[5]: U32, "frames", "rejected: value out of range";
    "rejects_sensor_fault" => rejects[6]: U32, "frames", "rejected: sensor reports fault";
    "latency_ns" => latency_ns: U32, "ns", "wake-up latency after the deadline";
    "work_ns" => work_ns: U32, "ns", "work time of the previous cycle";
    "version" => version: U32, "-", "layout version";
    "fault_bits" => fault_bits: U16, "-", "latched fault bits (1 << FaultKind)";
    "state" => state: U8, "-", "0 init, 1 waiting for sensors, 2 enabled, 3 fault";
    "controller" => controller: U8, "-", "0 PPC, 1 PI";
    "flags" => flags: U8, "-", "bit0 held sample, bit1 saturated, bit2 envelope violation, bit3 hold, bit4 valve enable, bit5 interlock";
}

/// Index of the field called `name` in [`FIELDS`].
pub fn field_index(name: &str) -> Option<usize> {
    FIELDS.iter().position(|f| f.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_has_no_holes_and_fields_are_in_order() {
        let mut end = 0;
        for f in FIELDS {
            assert_eq!(f.offset, end, "field {} leaves a hole or overlaps", f.name);
            end = f.offset + f.ty.size();
        }
        assert_eq!(
            end + 11,
            core::mem::size_of::<TelemetrySample>(),
            "only _pad after the last field"
        );
        assert_eq!(core::mem::size_of::<TelemetrySample>(), 240);
        assert_eq!(REJECT_KINDS, 7, "the rejects_* names above list 7 kinds");
    }

    #[test]
    fn value_reads_each_field() {
        let mut s =
            TelemetrySample { cycle: 42, rho: 0.5, fault_bits: 9, flags: 3, ..Default::default() };
        s.rejects[2] = 17;
        assert_eq!(s.value(field_index("cycle").unwrap()), 42.0);
        assert_eq!(s.value(field_index("rho").unwrap()), 0.5);
        assert_eq!(s.value(field_index("rejects_bad_crc").unwrap()), 17.0);
        assert_eq!(s.value(field_index("fault_bits").unwrap()), 9.0);
        assert_eq!(s.value(field_index("flags").unwrap()), 3.0);
        assert!(s.value(FIELDS.len()).is_nan());
    }
}
