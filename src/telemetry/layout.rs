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
    FieldType, TelemetrySample, FIELDS, FLAG_ENVELOPE_VIOLATION, FLAG_HELD_SAMPLE, FLAG_HOLD,
    FLAG_INTERLOCK, FLAG_SATURATED, FLAG_VALVE_ENABLE,
};
use super::status::{
    ActionLevel, HistStats, StatusSample, SupervisorHeartbeat, LOG2_BUCKETS, STATUS_FLAGS,
};
use crate::can::Reject;

/// What a member holds: a scalar or an embedded struct (by its [`Layout::rust`] name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    Scalar(FieldType),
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

/// A scalar member `$field` of `$t`, at its offset in the Rust struct.
macro_rules! field {
    ($t:ty, $field:ident, $ty:expr, $unit:literal, $doc:literal) => {
        scalar(stringify!($field), offset_of!($t, $field), $ty, $unit, $doc)
    };
}

fn scalar(name: &str, offset: usize, s: FieldType, unit: &'static str, doc: &str) -> Member {
    array(name, offset, s, 1, unit, doc)
}

fn array(
    name: &str,
    offset: usize,
    s: FieldType,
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
fn rejects(offset: usize, s: FieldType, unit: &'static str) -> impl Iterator<Item = Member> {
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
    use FieldType::U64;
    Layout {
        rust: "HistStats",
        type_name: "",
        size: size_of::<HistStats>(),
        align: align_of::<HistStats>(),
        members: vec![
            field!(HistStats, count, U64, "-", "values recorded"),
            field!(HistStats, p50_ns, U64, "ns", "median"),
            field!(HistStats, p99_ns, U64, "ns", "99th percentile"),
            field!(HistStats, p999_ns, U64, "ns", "99.9th percentile"),
            field!(HistStats, max_ns, U64, "ns", "largest value"),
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
        FIELDS.iter().map(|f| scalar(f.name, f.offset, f.ty, f.unit, f.doc)).collect();
    let pad = offset_of!(TelemetrySample, _pad);
    members.push(array(
        "_pad",
        pad,
        FieldType::U8,
        size_of::<TelemetrySample>() - pad,
        "-",
        "zero",
    ));
    Layout {
        rust: "TelemetrySample",
        type_name: "ehsd.TelemetrySample.v2",
        size: size_of::<TelemetrySample>(),
        align: align_of::<TelemetrySample>(),
        members,
    }
}

fn status_sample() -> Layout {
    use FieldType::{I32, U16, U32, U64, U8};
    let mut m = vec![
        field!(StatusSample, cycle, U64, "-", "cycles executed when published"),
        field!(StatusSample, time_ns, U64, "ns", "CLOCK_MONOTONIC when published"),
        field!(StatusSample, uptime_ns, U64, "ns", "since the loop started"),
        field!(StatusSample, config_hash, U64, "-", "FNV-1a hash of the config file's bytes (which config runs)"),
        field!(StatusSample, overruns, U64, "-", "wake-ups that missed one or more periods"),
        field!(StatusSample, missed_cycles, U64, "periods", "periods missed in all"),
        field!(StatusSample, long_cycles, U64, "cycles", "cycles whose work took longer than the period"),
        field!(StatusSample, enabled_cycles, U64, "cycles", "cycles with the valve enabled"),
        field!(StatusSample, saturated_cycles, U64, "cycles", "cycles with a saturated command"),
        field!(StatusSample, envelope_violations, U64, "cycles", "cycles with e/rho outside its bounds"),
        field!(StatusSample, held_sample_cycles, U64, "cycles", "cycles that used a held (not fresh) sensor sample"),
        field!(StatusSample, sensor_timeouts, U64, "cycles", "sensor pacing: cycles without a complete sensor set in time"),
        field!(StatusSample, frames_accepted_position, U64, "frames", "position frames accepted"),
        field!(StatusSample, frames_accepted_pressure, U64, "frames", "pressure frames accepted"),
        field!(StatusSample, frames_lost, U64, "frames", "frames inferred lost from alive-counter gaps"),
        field!(StatusSample, rx_budget_exhausted, U64, "cycles", "cycles that left frames for the next one (64 per cycle)"),
        field!(StatusSample, tx_sent, U64, "frames", "frames sent"),
        field!(StatusSample, tx_dropped, U64, "frames", "frames the bus did not take (full queue)"),
        field!(StatusSample, tx_link_down, U64, "frames", "frames not sent: link down"),
        field!(StatusSample, telemetry_published, U64, "samples", "telemetry samples published"),
        field!(StatusSample, telemetry_failed, U64, "samples", "telemetry samples lost: ring full, loan or send failed"),
        field!(StatusSample, commands_applied, U64, "-", "commands the loop applied"),
        field!(StatusSample, commands_rejected, U64, "-", "commands the loop refused or took too late (the server's own refusals are not counted)"),
        field!(StatusSample, fault_cycle, U64, "-", "period (the pacer's index, as telemetry `period`) the fault latched in; 2^64-1 if none"),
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
        field!(
            StatusSample,
            rt_priority,
            I32,
            "-",
            "SCHED_FIFO priority of the loop thread (0: SCHED_OTHER)"
        ),
        field!(StatusSample, version, U32, "-", "layout version (1)"),
        field!(StatusSample, fault_bits, U16, "-", "latched fault bits (1 << fault code)"),
        field!(StatusSample, rt_fifo, U8, "-", "1 if the loop runs SCHED_FIFO"),
        field!(StatusSample, rt_memory_locked, U8, "-", "1 if all memory is locked (mlockall)"),
        field!(
            StatusSample,
            rt_dma_latency_held,
            U8,
            "-",
            "1 if /dev/cpu_dma_latency is held at 0"
        ),
        field!(StatusSample, bus, U8, "-", "0 simulation bus, 1 SocketCAN"),
        field!(StatusSample, state, U8, "-", "daemon state code"),
        field!(StatusSample, controller, U8, "-", "0 PPC, 1 PI"),
        field!(StatusSample, flags, U8, "-", "status flag bits"),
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
    use FieldType::{U32, U64, U8};
    let pad = offset_of!(SupervisorHeartbeat, _pad);
    Layout {
        rust: "SupervisorHeartbeat",
        type_name: "ehsd.SupervisorHeartbeat.v1",
        size: size_of::<SupervisorHeartbeat>(),
        align: align_of::<SupervisorHeartbeat>(),
        members: vec![
            field!(SupervisorHeartbeat, seq, U64, "-", "increments every beat"),
            field!(SupervisorHeartbeat, time_ns, U64, "ns", "CLOCK_MONOTONIC when sent"),
            field!(
                SupervisorHeartbeat,
                last_cycle,
                U64,
                "-",
                "last telemetry cycle the supervisor saw"
            ),
            field!(SupervisorHeartbeat, version, U32, "-", "layout version (1)"),
            field!(SupervisorHeartbeat, pid, U32, "-", "process id of the supervisor"),
            field!(
                SupervisorHeartbeat,
                active_limits,
                U32,
                "-",
                "bit per supervisor limit now exceeded"
            ),
            field!(SupervisorHeartbeat, level, U8, "-", "highest action level in force"),
            array("_pad", pad, U8, size_of::<SupervisorHeartbeat>() - pad, "-", "zero"),
        ],
    }
}

fn command_request() -> Layout {
    use FieldType::{U32, U64, U8};
    Layout {
        rust: "CommandRequest",
        type_name: "ehsd.CommandRequest.v2",
        size: size_of::<CommandRequest>(),
        align: align_of::<CommandRequest>(),
        members: vec![
            field!(
                CommandRequest,
                version,
                U32,
                "-",
                "layout version: must be 2, any other value is refused"
            ),
            field!(CommandRequest, kind, U32, "-", "command kind code"),
            field!(CommandRequest, source, U32, "-", "0 operator, 1 supervisor"),
            field!(
                CommandRequest,
                arg_u32,
                U32,
                "-",
                "argument: controller 0 PPC / 1 PI for select-controller and set-gains"
            ),
            field!(CommandRequest, text_len, U32, "-", "valid bytes of `text`"),
            field!(CommandRequest, _pad, U32, "-", "zero"),
            field!(
                CommandRequest,
                deadline_ns,
                U64,
                "ns",
                "CLOCK_MONOTONIC time by which the command is applied, or it never is; 0: `command_timeout_ms` from receipt"
            ),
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
    use FieldType::{U16, U32, U64, U8};
    let pad = offset_of!(CommandResponse, _pad);
    Layout {
        rust: "CommandResponse",
        type_name: "ehsd.CommandResponse.v2",
        size: size_of::<CommandResponse>(),
        align: align_of::<CommandResponse>(),
        members: vec![
            field!(CommandResponse, cycle, U64, "-", "telemetry `cycle` of the first sample that ran with the command (not applied: of the next one)"),
            field!(CommandResponse, version, U32, "-", "layout version (2)"),
            field!(CommandResponse, result, U32, "-", "0 ok, 1 rejected, 2 timeout: not applied by its deadline, and never will be"),
            field!(CommandResponse, message_len, U32, "-", "valid bytes of `message`"),
            field!(CommandResponse, fault_bits, U16, "-", "latched fault bits after the command"),
            field!(CommandResponse, state, U8, "-", "daemon state code after the command"),
            field!(CommandResponse, controller, U8, "-", "0 PPC, 1 PI"),
            field!(CommandResponse, flags, U8, "-", "status flag bits after the command"),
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
                ("CommandRequest", 2080, 8),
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
        assert_eq!(get("FAULT_BITS")[9], (9, "stall".into()));
        assert_eq!(get("FAULT_BITS")[10], (10, "supply_pressure".into()));
        assert_eq!(get("FAULT_BITS").last().unwrap(), &(11, "runaway".into()));
        assert_eq!(get("TELEMETRY_FLAGS")[4], (4, "valve_enable".into()));
        assert_eq!(get("COMMAND_RESULTS")[2], (2, "timeout".into()));
        assert_eq!(get("SUPERVISOR_LEVELS")[3], (3, "interlock".into()));
        assert_eq!(get("SUPERVISOR_LIMITS")[5], (5, "stale_telemetry".into()));
    }
}
