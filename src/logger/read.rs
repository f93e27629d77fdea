//! Reading a log back (tests, tools, `ehs-logger --check`): every message of an MCAP file,
//! decoded, also from a file a killed logger left without its summary (up to its last
//! flushed chunk); and the check that a file is a whole, undamaged ehs-logger log.

use std::path::Path;

use mcap::records::op;

use serde_json::Value;

use super::events::EVENT_SCHEMA_NAME;
use super::json::{decode_sample, Decoded, TELEMETRY_SCHEMA_NAME};
use super::status_json::STATUS_SCHEMA_NAME;

/// The contents of one MCAP log.
#[derive(Debug, Default)]
pub struct LogContents {
    /// Telemetry messages in file order: (log_time, decoded sample).
    pub telemetry: Vec<(u64, Decoded)>,
    pub status: Vec<Value>,
    pub events: Vec<Value>,
    /// Commands the daemon acted on (`/commands`, [`super::command_json`]), in file order.
    pub commands: Vec<Value>,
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
    read_bytes(&buf).map_err(|e| format!("{}: {e}", path.display()))
}

/// [`read_mcap`] of a file's bytes: lenient, reads up to the first damaged record.
pub fn read_bytes(buf: &[u8]) -> Result<LogContents, String> {
    read_inner(buf).map(|(l, _)| l)
}

/// Largest record, and largest uncompressed chunk, accepted. ehs-logger's chunks hold at
/// most one flush interval or the writer's 768 KiB chunk size; a damaged length can claim
/// anything, and the mcap crate's `MessageStream` (no limit) reserves what it claims: a fuzzed
/// file asked for 8 EB and aborted the process.
const MAX_RECORD_BYTES: usize = 64 << 20;

/// Also returns the error reading stopped at, if any.
fn read_inner(buf: &[u8]) -> Result<(LogContents, Option<mcap::McapError>), String> {
    use mcap::records::Record;
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut out = LogContents::default();
    let mut stopped = None;
    if let Ok(Some(s)) = read_summary(buf) {
        out.indexed = s.stats.is_some() && !s.chunk_indexes.is_empty();
        out.summary_messages = s.stats.map(|st| st.message_count);
    }
    // An uncompressed chunk whose records overrun it is cut off before the crate reads it.
    let (buf, overrun) = match overrunning_chunk(buf) {
        Some((at, e)) => (&buf[..at], Some((at, e))),
        None => (buf, None),
    };
    // The linear reader's records, of which only schemas, channels and messages are parsed:
    // the mcap crate's MessageReader parses every record, and its attachment parser slices
    // out of range on a short attachment record (a panic, found by the fuzzer).
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(false)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut schemas = std::collections::HashSet::new();
    let mut topics = std::collections::HashMap::new();
    let mut at = 0;
    while let Some(event) = reader.next_event() {
        let record = match event {
            Ok(LinearReadEvent::ReadRequest(n)) => {
                let n = n.min(buf.len() - at);
                reader.insert(n).copy_from_slice(&buf[at..at + n]);
                reader.notify_read(n);
                at += n;
                continue;
            }
            // The end of the data section (the summary repeats schemas and channels).
            Ok(LinearReadEvent::Record { opcode: op::DATA_END, .. }) => break,
            Ok(LinearReadEvent::Record { opcode, data }) => match opcode {
                op::SCHEMA | op::CHANNEL | op::MESSAGE => mcap::parse_record(opcode, data),
                _ => continue,
            },
            Err(e) => Err(e),
        };
        let m = match record {
            Ok(Record::Schema { header, .. }) => {
                schemas.insert(header.id);
                continue;
            }
            Ok(Record::Channel(c)) if c.schema_id != 0 && !schemas.contains(&c.schema_id) => {
                Err(mcap::McapError::UnknownSchema(c.topic, c.schema_id))
            }
            Ok(Record::Channel(c)) => {
                topics.insert(c.id, c.topic);
                continue;
            }
            Ok(Record::Message { header, data }) => match topics.get(&header.channel_id) {
                Some(topic) => Ok((topic.as_str(), header.sequence, header.log_time, data)),
                None => Err(mcap::McapError::UnknownChannel(header.sequence, header.channel_id)),
            },
            Ok(_) => continue,
            Err(e) => Err(e),
        };
        let (topic, sequence, log_time, data) = match m {
            Ok(m) => m,
            Err(e) => {
                out.truncated = Some(e.to_string());
                stopped = Some(e);
                break;
            }
        };
        let bad = |e: String| format!("{topic} message {}: {e}", sequence);
        if topic.ends_with("/telemetry") {
            out.telemetry.push((log_time, decode_sample(&data).map_err(bad)?));
        } else {
            let v: Value = serde_json::from_slice(&data).map_err(|e| bad(e.to_string()))?;
            if topic.ends_with("/logger_events") {
                out.events.push(v);
            } else if topic.ends_with("/commands") {
                out.commands.push(v);
            } else {
                out.status.push(v);
            }
        }
    }
    if let Some((at, why)) = overrun {
        out.truncated = Some(format!("the chunk at byte {at} is damaged: {why}"));
        stopped = Some(mcap::McapError::UnexpectedEoc);
    }
    Ok((out, stopped))
}

/// The first chunk stored without compression in which a record claims more bytes than the
/// chunk has left, with its offset. The mcap crate subtracts such a record's length from the
/// chunk's remaining bytes unchecked: a fuzzed file overflowed it (a panic with overflow checks,
/// a reader running on past the chunk without). Compressed chunks are bounded by their
/// decompressor; a file that ends inside a chunk is left to the reader (a killed logger's).
fn overrunning_chunk(buf: &[u8]) -> Option<(usize, String)> {
    let mut pos = mcap::MAGIC.len();
    loop {
        let opcode = *buf.get(pos)?;
        let body = pos.checked_add(9)?;
        let next = record_end(buf, pos)?;
        if opcode == op::CHUNK {
            let chunk = &buf[body.min(buf.len())..next.min(buf.len())];
            // start, end time (u64), uncompressed size (u64), CRC (u32), compression (string).
            if le_u32(chunk, 28) == Some(0) {
                let mut left = le_u64(chunk, 32)?;
                let mut at = 40usize;
                while left > 0 {
                    let need = le_u64(chunk, at.saturating_add(1)).and_then(|n| n.checked_add(9));
                    match need {
                        Some(n) if n <= left => {
                            left -= n;
                            at = at.checked_add(usize::try_from(n).ok()?)?;
                        }
                        // Cut short: the file ends here, the reader says so.
                        None if chunk.len() < at.saturating_add(9) => break,
                        _ => {
                            let need = need.map_or("more than 2^64".into(), |n| n.to_string());
                            return Some((
                                pos,
                                format!(
                                    "a record of {need} bytes at byte {at} of the chunk, which has \
                                     {left} bytes of records left"
                                ),
                            ));
                        }
                    }
                }
            }
        }
        if next >= buf.len() {
            return None;
        }
        pos = next;
    }
}

/// Where the record at `pos` ends (opcode, length, body), if its length field is there.
fn record_end(buf: &[u8], pos: usize) -> Option<usize> {
    pos.checked_add(9)?.checked_add(usize::try_from(le_u64(buf, pos.checked_add(1)?)?).ok()?)
}

/// The records a summary section holds (spec, "Summary Section"), its offsets included.
const SUMMARY_RECORDS: [u8; 7] = [
    op::SCHEMA,
    op::CHANNEL,
    op::CHUNK_INDEX,
    op::ATTACHMENT_INDEX,
    op::METADATA_INDEX,
    op::STATISTICS,
    op::SUMMARY_OFFSET,
];

/// The footer record and the end magic: opcode, length, summary start, summary offset start,
/// summary CRC, magic.
const FOOTER_BYTES: usize = 1 + 8 + 8 + 8 + 4 + 8;

/// `mcap::Summary::read`, after the summary section's records are checked to be of the kinds a
/// summary holds (spec, "Summary Section") and to end where the footer begins. The crate parses
/// every record it meets there and slices out of range on a short attachment record (a panic
/// in mcap 0.26, found by the fuzzer in a summary, 2026-12-23), so nothing else reaches it.
fn read_summary(buf: &[u8]) -> Result<Option<mcap::Summary>, String> {
    let footer = buf.len().checked_sub(FOOTER_BYTES).ok_or("too short for a footer")?;
    if buf.get(footer) != Some(&op::FOOTER) {
        return mcap::Summary::read(buf).map_err(|e| e.to_string());
    }
    let start = le_u64(buf, footer + 9).and_then(|v| usize::try_from(v).ok()).unwrap_or(0);
    let mut pos = start;
    while start != 0 && pos < footer {
        let opcode = buf[pos];
        match record_end(buf, pos).filter(|&e| e <= footer) {
            Some(next) if SUMMARY_RECORDS.contains(&opcode) => pos = next,
            Some(_) => {
                return Err(format!("summary: a record of opcode {opcode:#04x} at byte {pos}"))
            }
            None => return Err(format!("summary: the record at byte {pos} overruns the footer")),
        }
    }
    mcap::Summary::read(buf).map_err(|e| e.to_string())
}

/// The standard CRC-32 (ISO-HDLC, as zlib), which MCAP uses for every CRC.
const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

fn le_u64(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

/// What is wrong with a file's container.
enum Container {
    /// It ends where a killed logger's file ends: after or inside its last record, before
    /// any data end record (and without the end magic).
    Unclosed(String),
    /// Anything else.
    Damaged(String),
}

/// The container of a closed log, checked byte for byte: both magics, a header first, the
/// records end to end, the data section CRC (every byte before the data end record), a
/// summary and its CRC (every byte from the summary to the footer's CRC field), chunk
/// indexes that point at chunks. With both CRCs, one flipped bit anywhere is found.
fn check_container(buf: &[u8]) -> Result<(), Container> {
    use Container::{Damaged, Unclosed};
    let magic = mcap::MAGIC;
    let (mut pos, mut data_end, mut footer) = (magic.len(), None, None);
    while footer.is_none() {
        let cut = |what: String| {
            let why =
                format!("{what}: truncated, or never closed (a killed logger's file: --partial)");
            if data_end.is_some() || buf.ends_with(magic) {
                Damaged(why)
            } else {
                Unclosed(why)
            }
        };
        if pos == buf.len() {
            return Err(cut(format!("ends after the record before byte {pos}, without a summary")));
        }
        let (Some(&opcode), Some(_)) = (buf.get(pos), le_u64(buf, pos + 1)) else {
            return Err(cut(format!("ends inside the record header at byte {pos}")));
        };
        let Some(next) = record_end(buf, pos).filter(|&n| n <= buf.len()) else {
            return Err(cut(format!(
                "ends inside the record at byte {pos} (opcode {opcode:#04x})"
            )));
        };
        if pos == magic.len() && opcode != op::HEADER {
            return Err(Damaged(format!("the first record is opcode {opcode:#04x}, not a header")));
        }
        match opcode {
            op::DATA_END if data_end.is_none() => data_end = Some(pos),
            op::FOOTER => footer = Some(pos),
            _ => {}
        }
        pos = next;
    }
    if &buf[pos..] != magic {
        return Err(Damaged(format!(
            "the footer is not followed by the end magic at byte {pos}: truncated or damaged"
        )));
    }
    let footer = footer.unwrap_or_default();
    let data_end = data_end.ok_or(Damaged("no data end record".into()))?;
    let damaged = |what: &str| Damaged(format!("{what}: the file is damaged"));
    let saved = le_u32(buf, data_end + 9).ok_or_else(|| damaged("data end record too short"))?;
    let calculated = CRC32.checksum(&buf[..data_end]);
    if saved != calculated || saved == 0 {
        return Err(damaged(&format!(
            "data section CRC mismatch (saved {saved:08x}, computed {calculated:08x})"
        )));
    }
    let summary_start = le_u64(buf, footer + 9).ok_or_else(|| damaged("footer too short"))?;
    let crc_at = footer + 9 + 16;
    let summary_start = usize::try_from(summary_start)
        .ok()
        .filter(|&s| s > data_end && s < footer)
        .ok_or_else(|| damaged("no summary section where the footer points"))?;
    let saved = le_u32(buf, crc_at).ok_or_else(|| damaged("footer too short"))?;
    let calculated = CRC32.checksum(&buf[summary_start..crc_at]);
    if saved != calculated || saved == 0 {
        return Err(damaged(&format!(
            "summary CRC mismatch (saved {saved:08x}, computed {calculated:08x})"
        )));
    }
    Ok(())
}

/// The summary's promises (statistics, channels and their schemas, chunk indexes) checked
/// against what the file holds.
fn check_summary(buf: &[u8], l: &LogContents) -> Result<(), String> {
    let s = read_summary(buf)
        .map_err(|e| format!("summary: {e}"))?
        .ok_or("no summary section (the file was not closed cleanly)")?;
    let stats = s.stats.as_ref().ok_or("the summary has no statistics")?;
    if s.chunk_indexes.is_empty() {
        return Err("the summary has no chunk index".into());
    }
    for ix in &s.chunk_indexes {
        let at = usize::try_from(ix.chunk_start_offset).unwrap_or(usize::MAX);
        let len = le_u64(buf, at.saturating_add(1));
        if buf.get(at) != Some(&op::CHUNK)
            || len.map(|n| n.saturating_add(9)) != Some(ix.chunk_length)
        {
            return Err(format!("chunk index entry for byte {at} does not point at a chunk"));
        }
    }
    let read = (l.telemetry.len() + l.status.len() + l.events.len() + l.commands.len()) as u64;
    if stats.message_count != read {
        return Err(format!(
            "the statistics count {} messages, the file holds {read}",
            stats.message_count
        ));
    }
    for (suffix, schema) in [
        ("/telemetry", TELEMETRY_SCHEMA_NAME),
        ("/status", STATUS_SCHEMA_NAME),
        ("/logger_events", EVENT_SCHEMA_NAME),
    ] {
        let found = s.channels.values().find(|c| c.topic.ends_with(suffix));
        let ok = found.is_some_and(|c| {
            c.message_encoding == "json"
                && c.schema
                    .as_ref()
                    .is_some_and(|sc| sc.name == schema && sc.encoding == "jsonschema")
        });
        if !ok {
            return Err(format!("no {suffix} channel with json messages and schema {schema}"));
        }
    }
    Ok(())
}

/// A file checked as an ehs-logger log. `partial`: also accept a file a killed logger left
/// (no summary; ends at or inside its last record), as long as what it holds is undamaged
/// (chunk CRCs) — `LogContents::truncated` says where it ends.
pub fn validate(buf: &[u8], partial: bool) -> Result<LogContents, String> {
    if buf.is_empty() {
        return Err("empty file".into());
    }
    if !buf.starts_with(mcap::MAGIC) {
        return Err("not an MCAP file (no magic at the start)".into());
    }
    let closed = match check_container(buf) {
        Ok(()) => true,
        Err(Container::Unclosed(_)) if partial => false,
        Err(Container::Unclosed(e) | Container::Damaged(e)) => return Err(e),
    };
    let (l, stopped) = read_inner(buf)?;
    match stopped {
        Some(e) if closed => return Err(format!("unreadable message: {e}")),
        // A killed logger leaves a short last record, never a damaged one.
        Some(e) if !matches!(e, mcap::McapError::UnexpectedEof) => {
            return Err(format!("damaged before its end: {e}"))
        }
        _ => {}
    }
    if closed {
        check_summary(buf, &l)?;
    }
    if l.events.is_empty() {
        return Err("no logger events: not an ehs-logger log".into());
    }
    Ok(l)
}

/// What `ehs-logger --check` reports of one file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FileCheck {
    pub file: String,
    /// Closed cleanly: summary, index and both CRCs checked.
    pub complete: bool,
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

/// Checks `path` ([`validate`]) and its cycle sequence; `Err` names the file and what is
/// wrong with it.
pub fn check(path: &Path, partial: bool) -> Result<FileCheck, String> {
    let buf = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let l = validate(&buf, partial).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(summarise(path, &l))
}

fn summarise(path: &Path, l: &LogContents) -> FileCheck {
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
    FileCheck {
        file: path.display().to_string(),
        complete: l.truncated.is_none() && l.indexed,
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
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logger::recorder::Recorder;
    use crate::logger::LoggerConfig;
    use crate::telemetry::{StatusSample, TelemetrySample};

    /// A closed log of `n` cycles (and a status sample), as bytes.
    /// One MCAP record: opcode, length, body.
    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn log(n: u64) -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let cfg = LoggerConfig { dir: dir.path().to_path_buf(), ..LoggerConfig::default() };
        let mut r = Recorder::open(&cfg, "chk", 1_000).unwrap();
        for c in 0..n {
            let s = TelemetrySample {
                cycle: c,
                time_ns: 1_000_000 * (c + 1),
                e_m: c as f64 * 1e-7,
                ..Default::default()
            };
            r.telemetry(&s, false).unwrap();
        }
        r.status(&StatusSample { cycle: n, time_ns: 1_000_000 * n, ..Default::default() }).unwrap();
        let st = r.close(1_000_000 * (n + 1), "test").unwrap();
        std::fs::read(&st.files[0]).unwrap()
    }

    #[test]
    fn a_closed_log_checks_out_and_every_flipped_bit_is_found() {
        let good = log(30);
        let l = validate(&good, false).unwrap();
        assert_eq!(l.telemetry.len(), 30);
        assert!(l.indexed && l.truncated.is_none());
        for i in 0..good.len() {
            let mut bad = good.clone();
            bad[i] ^= 1 << (i % 8);
            assert!(validate(&bad, false).is_err(), "bit {} of byte {i} flipped: accepted", i % 8);
            assert!(validate(&bad, true).is_err(), "--partial, byte {i} flipped: accepted");
        }
    }

    #[test]
    fn empty_random_and_truncated_files_are_refused() {
        let e = validate(&[], false).unwrap_err();
        assert!(e.contains("empty"), "{e}");
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let noise: Vec<u8> = (0..4096)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        assert!(validate(&noise, false).unwrap_err().contains("not an MCAP file"));
        let mut with_magic = mcap::MAGIC.to_vec();
        with_magic.extend(&noise);
        assert!(validate(&with_magic, false).is_err());
        assert!(validate(&with_magic, true).is_err());
        let good = log(30);
        for n in 0..good.len() {
            let e = validate(&good[..n], false).unwrap_err();
            if n >= mcap::MAGIC.len() {
                assert!(e.contains("truncated") || e.contains("damaged"), "{n} bytes: {e}");
            }
        }
    }

    #[test]
    fn a_chunk_claiming_a_huge_size_is_refused_not_allocated() {
        // Found by fuzz/fuzz_targets/mcap_reader.rs: the mcap crate reserved the claimed size.
        let mut bad = log(30);
        let mut pos = mcap::MAGIC.len();
        while bad[pos] != op::CHUNK {
            pos += 9 + le_u64(&bad, pos + 1).unwrap() as usize;
        }
        bad[pos + 9 + 16..pos + 9 + 24].copy_from_slice(&0x7575_7575_7575_7575u64.to_le_bytes());
        assert!(validate(&bad, false).unwrap_err().contains("CRC"));
        let cut = &bad[..pos + 200]; // inside the chunk: a killed logger's file, --partial
        assert!(validate(cut, true).is_err());
        let t = read_bytes(&bad).unwrap().truncated;
        assert!(t.is_some(), "reading stops at the damaged chunk, with the reason");
    }

    #[test]
    fn a_record_overrunning_an_uncompressed_chunk_is_damage_not_a_panic() {
        // Found by fuzz/fuzz_targets/mcap_reader.rs: the mcap crate's reader overflowed.
        // Inside the chunk: a message record claiming 100 bytes, of which 11 are there.
        let mut inner = vec![0x05];
        inner.extend_from_slice(&100u64.to_le_bytes());
        inner.extend_from_slice(&[0; 11]);
        let mut chunk = Vec::new();
        for v in [0u64, 0, inner.len() as u64] {
            chunk.extend_from_slice(&v.to_le_bytes());
        }
        chunk.extend_from_slice(&[0; 8]); // CRC 0 (none), compression "" (uncompressed)
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&inner);
        let mut file = mcap::MAGIC.to_vec();
        file.extend(record(op::HEADER, &[0; 8]));
        let at = file.len();
        file.extend(record(op::CHUNK, &chunk));
        // Unclosed (a killed logger's file) so that --partial reads into the chunk.
        let t = read_bytes(&file).unwrap().truncated.unwrap();
        assert_eq!(
            t,
            format!(
                "the chunk at byte {at} is damaged: a record of 109 bytes at byte 40 of the \
                 chunk, which has 20 bytes of records left"
            )
        );
        let e = validate(&file, true).unwrap_err();
        assert_eq!(e, "damaged before its end: Chunk ended in the middle of a record");
        // A chunk whose records fit is not touched.
        let mut fits = chunk.clone();
        fits[chunk.len() - inner.len() + 1..][..8].copy_from_slice(&11u64.to_le_bytes());
        let mut good = mcap::MAGIC.to_vec();
        good.extend(record(op::HEADER, &[0; 8]));
        good.extend(record(op::CHUNK, &fits));
        assert!(overrunning_chunk(&good).is_none());
    }

    #[test]
    fn a_short_attachment_record_is_not_parsed() {
        // Found by fuzz/fuzz_targets/mcap_reader.rs: the mcap crate's attachment parser slices
        // `body[32..28]` for a 32-byte attachment (times, two empty strings, data length).
        let mut file = mcap::MAGIC.to_vec();
        for (opcode, body) in [(op::HEADER, vec![0; 8]), (0x09, vec![0; 32])] {
            file.push(opcode);
            file.extend_from_slice(&(body.len() as u64).to_le_bytes());
            file.extend_from_slice(&body);
        }
        let l = read_bytes(&file).unwrap();
        assert!(l.telemetry.is_empty() && l.events.is_empty());
        assert_eq!(validate(&file, true).unwrap_err(), "no logger events: not an ehs-logger log");
        assert!(validate(&file, false).is_err());
    }

    #[test]
    fn a_short_attachment_record_in_the_summary_is_not_parsed() {
        // Found by the fuzzer again (2026-12-23), this time through mcap::Summary::read: the
        // same 32-byte attachment, in the summary section of an otherwise closed file.
        let mut file = mcap::MAGIC.to_vec();
        file.extend(record(op::HEADER, &[0; 8]));
        file.extend(record(op::DATA_END, &[0; 4]));
        let summary = file.len() as u64;
        file.extend(record(0x09, &[0; 32]));
        let mut footer = summary.to_le_bytes().to_vec();
        footer.extend_from_slice(&[0; 12]); // no summary offsets, CRC 0 (none)
        file.extend(record(op::FOOTER, &footer));
        file.extend_from_slice(mcap::MAGIC);
        assert_eq!(
            read_summary(&file).unwrap_err(),
            format!("summary: a record of opcode 0x09 at byte {summary}")
        );
        assert!(read_bytes(&file).is_ok_and(|l| l.telemetry.is_empty()));
        assert!(validate(&file, false).is_err() && validate(&file, true).is_err());
        // A summary of the kinds it may hold is read by the crate as before.
        let good = log(3);
        assert!(read_summary(&good).unwrap().is_some());
    }

    #[test]
    fn partial_takes_what_a_killed_logger_left_up_to_its_last_record() {
        let good = log(30);
        let mut accepted = 0;
        for n in 0..good.len() {
            // A file cut anywhere before its data end is a killed logger's file: refused
            // plainly, and with --partial either read up to its last complete record or
            // refused when too little is left to be a log.
            if let Ok(l) = validate(&good[..n], true) {
                accepted += 1;
                assert!(!l.indexed);
                let c: Vec<u64> = l.telemetry.iter().map(|t| t.1.cycle).collect();
                assert_eq!(c, (0..c.len() as u64).collect::<Vec<_>>(), "{n} bytes");
            }
        }
        assert!(accepted > 0, "no cut of the file was accepted with --partial");
    }
}
