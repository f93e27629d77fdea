//! Logger events: what the recorder itself has to say, written to the log's events channel
//! (MCAP) or events CSV, in time order with the samples.

use serde::Serialize;
use serde_json::{json, Value};

/// Schema name of the events channel.
pub const EVENT_SCHEMA_NAME: &str = "ehsd.LoggerEvent.v1";

/// Kind of a logger event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Recording started (first file of the process) or continues (a rotated file).
    Start,
    /// The first sample received; `detail` says whether it came from the service history.
    FirstSample,
    /// Cycles missing between two samples.
    Gap,
    /// The daemon restarted (its cycle counter went back).
    Restart,
    /// Recording stops in this file: shutdown or rotation.
    Stop,
}

/// One event. `time_ns` is CLOCK_MONOTONIC (the samples' clock): for a gap, the time of the
/// sample after it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoggerEvent {
    pub kind: EventKind,
    pub time_ns: u64,
    /// The cycle the event concerns (the sample after a gap; the first one; the last one).
    pub cycle: Option<u64>,
    /// The last cycle before a gap or restart.
    pub after_cycle: Option<u64>,
    /// Samples lost (gaps; a restart whose first cycles were missed).
    pub lost: u64,
    /// Free text: why, where.
    pub detail: String,
}

impl LoggerEvent {
    pub fn new(kind: EventKind, time_ns: u64, detail: impl Into<String>) -> Self {
        Self { kind, time_ns, cycle: None, after_cycle: None, lost: 0, detail: detail.into() }
    }
    pub fn cycle(mut self, c: u64) -> Self {
        self.cycle = Some(c);
        self
    }
    pub fn after(mut self, c: u64) -> Self {
        self.after_cycle = Some(c);
        self
    }
    pub fn lost(mut self, n: u64) -> Self {
        self.lost = n;
        self
    }
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("an event serialises")
    }
}

/// JSON Schema of the events.
pub fn event_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": EVENT_SCHEMA_NAME,
        "description": "ehs-logger events: start, first_sample, gap, restart, stop (docs/telemetry.md)",
        "type": "object",
        "properties": {
            "kind": { "type": "string", "enum": ["start", "first_sample", "gap", "restart", "stop"] },
            "time_ns": { "type": "integer", "description": "CLOCK_MONOTONIC [ns]" },
            "cycle": { "type": ["integer", "null"] },
            "after_cycle": { "type": ["integer", "null"] },
            "lost": { "type": "integer", "description": "samples lost [-]" },
            "detail": { "type": "string" }
        },
        "required": ["kind", "time_ns", "cycle", "after_cycle", "lost", "detail"]
    })
}
