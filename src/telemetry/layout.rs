//! The byte layout of every iceoryx2 payload (telemetry, status, heartbeat, command request
//! and response), read off the structs themselves (`offset_of!`, `size_of`, `align_of`), and
//! the codes their fields carry. For programs outside Rust: docs/telemetry.md's layout tables
//! and the Python client's ctypes module (`clients/python/ehsd_client/_layout.py`) are
//! generated from it, and `tests/telemetry_docs.rs` keeps both in step.

use core::mem::{align_of, offset_of, size_of};

use super::codes::{controller_name, DaemonState, FaultKind};
use super::command::{
    CommandKind, CommandRequest, CommandResponse, CommandResult, MESSAGE_LEN, SOURCE_OPERATOR,
    SOURCE_SUPERVISOR, TEXT_LEN,
};
use super::sample::{
    TelemetrySample, FIELDS, FLAG_ENVELOPE_VIOLATION, FLAG_HELD_SAMPLE, FLAG_HOLD, FLAG_INTERLOCK,
    FLAG_SATURATED, FLAG_VALVE_ENABLE,
};
use super::status::{
    ActionLevel, HistStats, StatusSample, SupervisorHeartbeat, LOG2_BUCKETS, STATUS_FLAGS,
};
use crate::can::Reject;

/// A scalar of a payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    U8,
    U16,
    U32,
    U64,
    I32,
    F64,
}

impl Scalar {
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

    fn of(t: super::sample::FieldType) -> Self {
        use super::sample::FieldType as F;
        match t {
            F::U8 => Self::U8,
            F::U16 => Self::U16,
            F::U32 => Self::U32,
            F::U64 => Self::U64,
            F::F64 => Self::F64,
        }
    }
}

/// What a member holds: a scalar or an embedded struct (by its [`Layout::rust`] name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    Scalar(Scalar),
    Struct(&'static str),
}

/// One member: a scalar, an array of `len` scalars, or an embedded struct.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    pub name: String,
    pub offset: usize,
    pub ty: Ty,
    /// 1 for a scalar or struct, N for an array `[T; N]`.
    pub len: usize,
    /// Bytes of the whole member.
    pub size: usize,
    pub unit: &'static str,
    pub doc: String,
}

impl Member {
    /// `u8`, `u8[11]`, `HistStats`.
    pub fn type_text(&self) -> String {
        let base = match self.ty {
            Ty::Scalar(s) => s.name(),
            Ty::Struct(n) => n,
        };
        if self.len == 1 {
            base.to_owned()
        } else {
            format!("{base}[{}]", self.len)
        }
    }
}

/// One `#[repr(C)]` payload as other languages must declare it.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The Rust struct's name (also the Python class name).
    pub rust: &'static str,
    /// iceoryx2 type name (`#[type_name(...)]`); empty for a struct only embedded in others.
    pub type_name: &'static str,
    pub size: usize,
    pub align: usize,
    pub members: Vec<Member>,
}

impl Layout {
    /// Members must follow each other without holes or overlaps and fill the size exactly.
    pub fn check(&self) -> Result<(), String> {
        let mut end = 0;
        for m in &self.members {
            if m.offset != end {
                return Err(format!(
                    "{}.{} at {} but the previous member ends at {end}",
                    self.rust, m.name, m.offset
                ));
            }
            end = m.offset + m.size;
        }
        if end != self.size {
            return Err(format!(
                "{}: members end at {end}, the struct has {} bytes",
                self.rust, self.size
            ));
        }
        Ok(())
    }

    /// The markdown table of docs/telemetry.md.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        if !self.type_name.is_empty() {
            s.push_str(&format!("Type name `{}`, ", self.type_name));
        }
        s.push_str(&format!(
            "{} bytes, alignment {}, little-endian, no implicit padding.\n\n",
            self.size, self.align
        ));
        s.push_str(
            "| Offset | Size | Field | Type | Unit | Meaning |\n|---:|---:|---|---|---|---|\n",
        );
        for m in &self.members {
            s.push_str(&format!(
                "| {} | {} | `{}` | {} | {} | {} |\n",
                m.offset,
                m.size,
                m.name,
                m.type_text(),
                m.unit,
                m.doc
            ));
        }
        s
    }
}

fn scalar(name: &str, offset: usize, s: Scalar, unit: &'static str, doc: &str) -> Member {
    array(name, offset, s, 1, unit, doc)
}

fn array(
    name: &str,
    offset: usize,
    s: Scalar,
    len: usize,
    unit: &'static str,
    doc: &str,
) -> Member {
    Member {
        name: name.into(),
        offset,
        ty: Ty::Scalar(s),
        len,
        size: len * s.size(),
        unit,
        doc: doc.into(),
    }
}

/// `rejects[i]` expanded into one member per `Reject` kind, `rejects_<kind>`.
fn rejects(offset: usize, s: Scalar, unit: &'static str) -> impl Iterator<Item = Member> {
    Reject::ALL.into_iter().enumerate().map(move |(i, r)| {
        scalar(
            &format!("rejects_{}", r.name()),
            offset + i * s.size(),
            s,
            unit,
            &format!("frames rejected so far: {r}"),
        )
    })
}

fn hist_stats() -> Layout {
    use Scalar::U64;
    Layout {
        rust: "HistStats",
        type_name: "",
        size: size_of::<HistStats>(),
        align: align_of::<HistStats>(),
        members: vec![
            scalar("count", offset_of!(HistStats, count), U64, "-", "values recorded"),
            scalar("p50_ns", offset_of!(HistStats, p50_ns), U64, "ns", "median"),
            scalar("p99_ns", offset_of!(HistStats, p99_ns), U64, "ns", "99th percentile"),
            scalar("p999_ns", offset_of!(HistStats, p999_ns), U64, "ns", "99.9th percentile"),
            scalar("max_ns", offset_of!(HistStats, max_ns), U64, "ns", "largest value"),
            array(
                "log2",
                offset_of!(HistStats, log2),
                U64,
                LOG2_BUCKETS,
                "-",
                "bucket i counts values in [2^i, 2^(i+1)) ns; bucket 0 also counts 0",
            ),
        ],
    }
}

fn telemetry_sample() -> Layout {
    let mut members: Vec<Member> =
        FIELDS.iter().map(|f| scalar(f.name, f.offset, Scalar::of(f.ty), f.unit, f.doc)).collect();
    let pad = offset_of!(TelemetrySample, _pad);
    members.push(array("_pad", pad, Scalar::U8, size_of::<TelemetrySample>() - pad, "-", "zero"));
    Layout {
        rust: "TelemetrySample",
        type_name: "ehsd.TelemetrySample.v2",
        size: size_of::<TelemetrySample>(),
        align: align_of::<TelemetrySample>(),
        members,
    }
}

fn status_sample() -> Layout {
    use Scalar::{I32, U16, U32, U64, U8};
    macro_rules! f {
        ($field:ident, $ty:expr, $unit:literal, $doc:literal) => {
            scalar(stringify!($field), offset_of!(StatusSample, $field), $ty, $unit, $doc)
        };
    }
    let mut m = vec![
        f!(cycle, U64, "-", "cycles executed when published"),
        f!(time_ns, U64, "ns", "CLOCK_MONOTONIC when published"),
        f!(uptime_ns, U64, "ns", "since the loop started"),
        f!(config_hash, U64, "-", "FNV-1a hash of the config file's bytes (which config runs)"),
        f!(overruns, U64, "-", "wake-ups that missed one or more periods"),
        f!(missed_cycles, U64, "periods", "periods missed in all"),
        f!(long_cycles, U64, "cycles", "cycles whose work took longer than the period"),
        f!(enabled_cycles, U64, "cycles", "cycles with the valve enabled"),
        f!(saturated_cycles, U64, "cycles", "cycles with a saturated command"),
        f!(envelope_violations, U64, "cycles", "cycles with e/rho outside its bounds"),
        f!(held_sample_cycles, U64, "cycles", "cycles that used a held (not fresh) sensor sample"),
        f!(sensor_timeouts, U64, "cycles", "sensor pacing: cycles without a complete sensor set in time"),
        f!(frames_accepted_position, U64, "frames", "position frames accepted"),
        f!(frames_accepted_pressure, U64, "frames", "pressure frames accepted"),
        f!(frames_lost, U64, "frames", "frames inferred lost from alive-counter gaps"),
        f!(rx_budget_exhausted, U64, "cycles", "cycles that left frames for the next one (64 per cycle)"),
        f!(tx_sent, U64, "frames", "frames sent"),
        f!(tx_dropped, U64, "frames", "frames the bus did not take (full queue)"),
        f!(tx_link_down, U64, "frames", "frames not sent: link down"),
        f!(telemetry_published, U64, "samples", "telemetry samples published"),
        f!(telemetry_failed, U64, "samples", "telemetry samples lost: ring full, loan or send failed"),
        f!(commands_applied, U64, "-", "commands the loop applied"),
        f!(commands_rejected, U64, "-", "commands the loop refused or took too late (the server's own refusals are not counted)"),
        f!(fault_cycle, U64, "-", "cycle the fault latched in; 2^64-1 if none"),
    ];
    m.extend(rejects(offset_of!(StatusSample, rejects), U64, "frames"));
    let hist = size_of::<HistStats>();
    for (name, offset, doc) in [
        (
            "latency",
            offset_of!(StatusSample, latency),
            "wake-up latency after the deadline since start",
        ),
        ("work", offset_of!(StatusSample, work), "work time of a cycle since start"),
    ] {
        m.push(Member {
            name: name.into(),
            offset,
            ty: Ty::Struct("HistStats"),
            len: 1,
            size: hist,
            unit: "ns",
            doc: doc.into(),
        });
    }
    m.extend([
        f!(rt_priority, I32, "-", "SCHED_FIFO priority of the loop thread (0: SCHED_OTHER)"),
        f!(version, U32, "-", "layout version (1)"),
        f!(fault_bits, U16, "-", "latched fault bits (1 << fault code)"),
        f!(rt_fifo, U8, "-", "1 if the loop runs SCHED_FIFO"),
        f!(rt_memory_locked, U8, "-", "1 if all memory is locked (mlockall)"),
        f!(rt_dma_latency_held, U8, "-", "1 if /dev/cpu_dma_latency is held at 0"),
        f!(bus, U8, "-", "0 simulation bus, 1 SocketCAN"),
        f!(state, U8, "-", "daemon state code"),
        f!(controller, U8, "-", "0 PPC, 1 PI"),
        f!(flags, U8, "-", "status flag bits"),
    ]);
    let pad = offset_of!(StatusSample, _pad);
    m.push(array("_pad", pad, U8, size_of::<StatusSample>() - pad, "-", "zero"));
    Layout {
        rust: "StatusSample",
        type_name: "ehsd.StatusSample.v1",
        size: size_of::<StatusSample>(),
        align: align_of::<StatusSample>(),
        members: m,
    }
}

fn supervisor_heartbeat() -> Layout {
    use Scalar::{U32, U64, U8};
    macro_rules! f {
        ($field:ident, $ty:expr, $unit:literal, $doc:literal) => {
            scalar(stringify!($field), offset_of!(SupervisorHeartbeat, $field), $ty, $unit, $doc)
        };
    }
    let pad = offset_of!(SupervisorHeartbeat, _pad);
    Layout {
        rust: "SupervisorHeartbeat",
        type_name: "ehsd.SupervisorHeartbeat.v1",
        size: size_of::<SupervisorHeartbeat>(),
        align: align_of::<SupervisorHeartbeat>(),
        members: vec![
            f!(seq, U64, "-", "increments every beat"),
            f!(time_ns, U64, "ns", "CLOCK_MONOTONIC when sent"),
            f!(last_cycle, U64, "-", "last telemetry cycle the supervisor saw"),
            f!(version, U32, "-", "layout version (1)"),
            f!(pid, U32, "-", "process id of the supervisor"),
            f!(active_limits, U32, "-", "bit per supervisor limit now exceeded"),
            f!(level, U8, "-", "highest action level in force"),
            array("_pad", pad, U8, size_of::<SupervisorHeartbeat>() - pad, "-", "zero"),
        ],
    }
}

fn command_request() -> Layout {
    use Scalar::{U32, U8};
    macro_rules! f {
        ($field:ident, $doc:literal) => {
            scalar(stringify!($field), offset_of!(CommandRequest, $field), U32, "-", $doc)
        };
    }
    Layout {
        rust: "CommandRequest",
        type_name: "ehsd.CommandRequest.v1",
        size: size_of::<CommandRequest>(),
        align: align_of::<CommandRequest>(),
        members: vec![
            f!(version, "layout version: must be 1, any other value is refused"),
            f!(kind, "command kind code"),
            f!(source, "0 operator, 1 supervisor"),
            f!(arg_u32, "argument: controller 0 PPC / 1 PI for select-controller and set-gains"),
            f!(text_len, "valid bytes of `text`"),
            f!(_pad, "zero"),
            array(
                "text",
                offset_of!(CommandRequest, text),
                U8,
                TEXT_LEN,
                "-",
                "UTF-8 TOML text: a [reference] or gains table",
            ),
        ],
    }
}

fn command_response() -> Layout {
    use Scalar::{U16, U32, U64, U8};
    macro_rules! f {
        ($field:ident, $ty:expr, $doc:literal) => {
            scalar(stringify!($field), offset_of!(CommandResponse, $field), $ty, "-", $doc)
        };
    }
    let pad = offset_of!(CommandResponse, _pad);
    Layout {
        rust: "CommandResponse",
        type_name: "ehsd.CommandResponse.v1",
        size: size_of::<CommandResponse>(),
        align: align_of::<CommandResponse>(),
        members: vec![
            f!(cycle, U64, "telemetry `cycle` of the first sample that ran with the command (not applied: of the next one)"),
            f!(version, U32, "layout version (1)"),
            f!(result, U32, "0 ok, 1 rejected, 2 timeout"),
            f!(message_len, U32, "valid bytes of `message`"),
            f!(fault_bits, U16, "latched fault bits after the command"),
            f!(state, U8, "daemon state code after the command"),
            f!(controller, U8, "0 PPC, 1 PI"),
            f!(flags, U8, "status flag bits after the command"),
            array("_pad", pad, U8, offset_of!(CommandResponse, message) - pad, "-", "zero"),
            array(
                "message",
                offset_of!(CommandResponse, message),
                U8,
                MESSAGE_LEN,
                "-",
                "UTF-8 text: what was done, or why not",
            ),
        ],
    }
}

/// Every payload layout; embedded structs come before the ones that embed them.
pub fn layouts() -> Vec<Layout> {
    vec![
        hist_stats(),
        telemetry_sample(),
        status_sample(),
        supervisor_heartbeat(),
        command_request(),
        command_response(),
    ]
}

/// A named table of codes (`value`, `name`) carried by payload fields.
#[derive(Debug, Clone, PartialEq)]
pub struct Codes {
    /// Python constant name and docs heading, e.g. `FAULT_BITS`.
    pub name: &'static str,
    /// What the value is: a code (`0`, `1`, …) or a bit number.
    pub bits: bool,
    pub doc: &'static str,
    pub entries: Vec<(u32, String)>,
}

fn bit_of(mask: u32) -> u32 {
    mask.trailing_zeros()
}

/// The codes of every field that carries one, named as every ehsd tool names them.
pub fn codes() -> Vec<Codes> {
    let states = DaemonState::ALL.iter().map(|s| (*s as u32, s.name().to_owned())).collect();
    let controllers = (0..2u8).map(|c| (u32::from(c), controller_name(c).to_owned())).collect();
    let flags = [
        (FLAG_HELD_SAMPLE, "held_sample"),
        (FLAG_SATURATED, "saturated"),
        (FLAG_ENVELOPE_VIOLATION, "envelope_violation"),
        (FLAG_HOLD, "hold"),
        (FLAG_VALVE_ENABLE, "valve_enable"),
        (FLAG_INTERLOCK, "interlock"),
    ];
    let results = [CommandResult::Ok, CommandResult::Rejected, CommandResult::Timeout];
    let levels =
        [ActionLevel::Ok, ActionLevel::Indicate, ActionLevel::Hold, ActionLevel::Interlock];
    vec![
        Codes {
            name: "STATES",
            bits: false,
            doc: "`state` of telemetry, status and response",
            entries: states,
        },
        Codes {
            name: "CONTROLLERS",
            bits: false,
            doc: "`controller` of telemetry, status and response; `arg_u32` of select-controller and set-gains",
            entries: controllers,
        },
        Codes {
            name: "FAULT_BITS",
            bits: true,
            doc: "`fault_bits` of telemetry, status and response (bit N set: fault N latched)",
            entries: FaultKind::ALL.iter().map(|k| (*k as u32, k.name().to_owned())).collect(),
        },
        Codes {
            name: "TELEMETRY_FLAGS",
            bits: true,
            doc: "`flags` of the telemetry sample",
            entries: flags.iter().map(|(b, n)| (bit_of(u32::from(*b)), (*n).to_owned())).collect(),
        },
        Codes {
            name: "STATUS_FLAGS",
            bits: true,
            doc: "`flags` of the status sample and the command response",
            entries: STATUS_FLAGS
                .iter()
                .map(|(b, n)| (bit_of(u32::from(*b)), (*n).to_owned()))
                .collect(),
        },
        Codes {
            name: "COMMAND_KINDS",
            bits: false,
            doc: "`kind` of the command request",
            entries: CommandKind::ALL.iter().map(|k| (*k as u32, k.name().to_owned())).collect(),
        },
        Codes {
            name: "COMMAND_RESULTS",
            bits: false,
            doc: "`result` of the command response",
            entries: results
                .iter()
                .map(|r| (*r as u32, crate::ctl::result_name(&CommandResponse::new(*r, "")).into()))
                .collect(),
        },
        Codes {
            name: "COMMAND_SOURCES",
            bits: false,
            doc: "`source` of the command request",
            entries: vec![
                (SOURCE_OPERATOR, "operator".into()),
                (SOURCE_SUPERVISOR, "supervisor".into()),
            ],
        },
        Codes {
            name: "SUPERVISOR_LEVELS",
            bits: false,
            doc: "`level` of the supervisor heartbeat",
            entries: levels
                .iter()
                .map(|l| (*l as u32, format!("{l:?}").to_ascii_lowercase()))
                .collect(),
        },
        Codes {
            name: "SUPERVISOR_LIMITS",
            bits: true,
            doc: "`active_limits` of the supervisor heartbeat",
            entries: crate::supervisor::rules::Limit::ALL
                .iter()
                .map(|l| (*l as u32, l.name().to_owned()))
                .collect(),
        },
    ]
}

impl Codes {
    /// One markdown line: `` `STATES` (`state` of …): 0 init, 1 … ``.
    pub fn markdown(&self) -> String {
        let what = if self.bits { "bit " } else { "" };
        let list: Vec<String> =
            self.entries.iter().map(|(v, n)| format!("{what}{v} `{n}`")).collect();
        format!("- {}: {}\n", self.doc, list.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_layout_is_hole_free_and_the_size_rust_has() {
        let all = layouts();
        for l in &all {
            l.check().unwrap();
            for m in &l.members {
                if let Ty::Struct(name) = m.ty {
                    let inner =
                        all.iter().find(|x| x.rust == name).expect("embedded layout listed");
                    assert_eq!(inner.size, m.size, "{}.{}", l.rust, m.name);
                }
            }
        }
        let sizes: Vec<(&str, usize, usize)> =
            all.iter().map(|l| (l.rust, l.size, l.align)).collect();
        assert_eq!(
            sizes,
            [
                ("HistStats", 296, 8),
                ("TelemetrySample", 240, 8),
                ("StatusSample", 864, 8),
                ("SupervisorHeartbeat", 40, 8),
                ("CommandRequest", 2072, 4),
                ("CommandResponse", 288, 8),
            ]
        );
    }

    #[test]
    fn a_hole_or_an_overlap_is_found() {
        let mut l = supervisor_heartbeat();
        l.members[1].offset += 1;
        assert!(l.check().unwrap_err().contains("time_ns at 9"), "{:?}", l.check());
        let mut l = supervisor_heartbeat();
        l.members.pop();
        assert!(l.check().unwrap_err().contains("members end at 37"), "{:?}", l.check());
    }

    #[test]
    fn codes_are_the_tools_names() {
        let c = codes();
        let get = |n: &str| c.iter().find(|x| x.name == n).unwrap().entries.clone();
        assert_eq!(get("STATES")[1], (1, "waiting_for_sensors".into()));
        assert_eq!(get("FAULT_BITS").last().unwrap(), &(9, "stall".into()));
        assert_eq!(get("TELEMETRY_FLAGS")[4], (4, "valve_enable".into()));
        assert_eq!(get("COMMAND_RESULTS")[2], (2, "timeout".into()));
        assert_eq!(get("SUPERVISOR_LEVELS")[3], (3, "interlock".into()));
        assert_eq!(get("SUPERVISOR_LIMITS")[5], (5, "stale_telemetry".into()));
    }
}
