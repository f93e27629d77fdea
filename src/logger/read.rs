//! Reading a log back (tests, tools): every message of an MCAP file, decoded, also from a
//! file a killed logger left without its summary (up to its last flushed chunk).

use std::path::Path;

use mcap::read::Options;
use serde_json::Value;

use super::json::{decode_sample, Decoded};

/// The contents of one MCAP log.
#[derive(Debug, Default)]
pub struct LogContents {
    /// Telemetry messages in file order: (log_time, decoded sample).
    pub telemetry: Vec<(u64, Decoded)>,
    pub status: Vec<Value>,
    pub events: Vec<Value>,
    /// The file ends with a summary section holding statistics and a chunk index (a clean close).
    pub indexed: bool,
    /// Message count in the summary's statistics (if indexed).
    pub summary_messages: Option<u64>,
    /// Why reading stopped early (a truncated file), if it did.
    pub truncated: Option<String>,
}

impl LogContents {
    /// Events of `kind` ("gap", "start", ...).
    pub fn events_of(&self, kind: &str) -> Vec<&Value> {
        self.events.iter().filter(|e| e["kind"] == kind).collect()
    }
}

/// Reads `path`; errors name the file and the message that failed to decode.
pub fn read_mcap(path: &Path) -> Result<LogContents, String> {
    let buf = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = LogContents::default();
    if let Ok(Some(s)) = mcap::Summary::read(&buf) {
        out.indexed = s.stats.is_some() && !s.chunk_indexes.is_empty();
        out.summary_messages = s.stats.map(|st| st.message_count);
    }
    let stream = mcap::MessageStream::new_with_options(&buf, Options::IgnoreEndMagic.into())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        };
        let topic = m.channel.topic.as_str();
        let bad = |e: String| format!("{}: {topic} message {}: {e}", path.display(), m.sequence);
        if topic.ends_with("/telemetry") {
            out.telemetry.push((m.log_time, decode_sample(&m.data).map_err(bad)?));
        } else {
            let v: Value = serde_json::from_slice(&m.data).map_err(|e| bad(e.to_string()))?;
            if topic.ends_with("/logger_events") {
                out.events.push(v);
            } else {
                out.status.push(v);
            }
        }
    }
    Ok(out)
}

/// What `ehs-logger --check` reports of one file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FileCheck {
    pub file: String,
    pub indexed: bool,
    pub truncated: Option<String>,
    pub samples: u64,
    pub first_cycle: Option<u64>,
    pub last_cycle: Option<u64>,
    /// Gaps and lost samples in the file's cycle sequence (recomputed, not the events).
    pub gaps: u64,
    pub lost_samples: u64,
    pub restarts: u64,
    pub status_samples: u64,
    /// Lost samples the file's gap events report (should equal `lost_samples`).
    pub gap_events_lost: u64,
    pub max_abs_e_m: f64,
}

/// Reads `path` back and checks its cycle sequence.
pub fn check(path: &Path) -> Result<FileCheck, String> {
    let l = read_mcap(path)?;
    let mut g = super::gaps::GapDetector::new();
    let mut max_e = 0.0f64;
    let e_i = crate::telemetry::sample::field_index("e_m").expect("e_m is a field");
    for (_, d) in &l.telemetry {
        g.observe(d.cycle, d.time_ns);
        max_e = max_e.max(d.values[e_i].abs());
    }
    let gap_events_lost = l
        .events
        .iter()
        .filter(|e| e["kind"] == "gap" || e["kind"] == "restart")
        .filter_map(|e| e["lost"].as_u64())
        .sum();
    Ok(FileCheck {
        file: path.display().to_string(),
        indexed: l.indexed,
        truncated: l.truncated.clone(),
        samples: l.telemetry.len() as u64,
        first_cycle: l.telemetry.first().map(|t| t.1.cycle),
        last_cycle: l.telemetry.last().map(|t| t.1.cycle),
        gaps: g.gaps,
        lost_samples: g.lost,
        restarts: g.restarts,
        status_samples: l.status.len() as u64,
        gap_events_lost,
        max_abs_e_m: max_e,
    })
}
