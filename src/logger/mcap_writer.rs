//! One MCAP file: a channel per service, JSON messages with a JSON Schema each.
//!
//! Channels: `/ehsd/<instance>/telemetry` ([`TelemetrySample`], one per cycle),
//! `/ehsd/<instance>/status` ([`StatusSample`], 10 Hz) and `/ehsd/<instance>/logger_events`
//! ([`LoggerEvent`]), `/ehsd/<instance>/commands` (every [`CommandRecord`] the daemon acted on). `log_time` = `publish_time` = the sample's `time_ns` (CLOCK_MONOTONIC; an event never
//! earlier than the event before it);
//! metadata `ehsd.clock` gives the offset to UTC. Chunks are zstd-compressed and finished at
//! every [`McapLog::flush`] and reach the file at [`McapLog::commit`], so a killed logger leaves
//! a file readable up to its last commit; [`McapLog::finish`] writes the summary and index.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use super::command_json::{command_schema, encode_command, COMMAND_SCHEMA_NAME};
use super::events::{event_schema, LoggerEvent, EVENT_SCHEMA_NAME};
use super::json::{encode_sample, telemetry_schema, TELEMETRY_SCHEMA_NAME};
use super::status_json::{encode_status, status_schema, STATUS_SCHEMA_NAME};
use crate::telemetry::command::CommandRecord;
use crate::telemetry::{StatusSample, TelemetrySample};

/// Topic names of one instance.
pub fn topics(instance: &str) -> [String; 4] {
    ["telemetry", "status", "logger_events", "commands"].map(|t| format!("/ehsd/{instance}/{t}"))
}

/// The writer's sink: bytes for the file are held in memory until [`Staged::commit`], so the
/// file grows only at a commit, by a length known before it. The resume mark written just
/// before a commit can then name the file's length before and after it (see [`super::resume`]).
/// The writer seeks back only within the chunk it is finishing, which is never committed yet.
struct Staged {
    file: File,
    /// Bytes in the file.
    committed: u64,
    /// Bytes after them, not written yet.
    buf: Vec<u8>,
    pos: u64,
}

impl Staged {
    fn new(file: File) -> Self {
        Self { file, committed: 0, buf: Vec::with_capacity(1 << 20), pos: 0 }
    }

    /// The file's length once the staged bytes are committed.
    fn len(&self) -> u64 {
        self.committed + self.buf.len() as u64
    }

    /// Appends the staged bytes to the file. On a failure (a full disk) the file is cut back
    /// to its length before, so it never ends in half a record.
    fn commit(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        if let Err(e) = self.file.write_all(&self.buf) {
            let _ = self.file.set_len(self.committed);
            let _ = self.file.seek(std::io::SeekFrom::Start(self.committed));
            return Err(e);
        }
        self.committed += self.buf.len() as u64;
        self.buf.clear();
        Ok(())
    }

    fn file(&self) -> &File {
        &self.file
    }
}

/// The writer owns its sink; the log keeps a handle to the same [`Staged`] to commit it.
/// (Uncontended: both live on the writer thread.)
#[derive(Clone)]
struct Shared(Arc<Mutex<Staged>>);

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Staged> {
        self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl Write for Shared {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.lock().write(data)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Shared {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        self.lock().seek(to)
    }
}

impl Write for Staged {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        let at = usize::try_from(self.pos - self.committed).expect("staged bytes fit in memory");
        let end = at + data.len();
        if end > self.buf.len() {
            self.buf.resize(end, 0);
        }
        self.buf[at..end].copy_from_slice(data);
        self.pos += data.len() as u64;
        Ok(data.len())
    }
    /// Nothing: bytes reach the file at [`Staged::commit`] only.
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Staged {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        let target = match to {
            std::io::SeekFrom::Start(p) => Some(p),
            std::io::SeekFrom::End(d) => self.len().checked_add_signed(d),
            std::io::SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        match target {
            Some(p) if p >= self.committed && p <= self.len() => {
                self.pos = p;
                Ok(p)
            }
            _ => Err(std::io::Error::other("seek outside the staged bytes")),
        }
    }
}

/// What the file's clock metadata records.
#[derive(Debug, Clone, Copy)]
pub struct ClockInfo {
    /// CLOCK_REALTIME − CLOCK_MONOTONIC at the file's start (ns): add it to a `log_time` for UTC.
    pub realtime_minus_monotonic_ns: i128,
}

/// An open MCAP log file.
pub struct McapLog {
    path: PathBuf,
    writer: Writer<Shared>,
    sink: Shared,
    channels: [u16; 4],
    seq: [u32; 4],
    /// `time_ns` of the latest telemetry sample: a command's log time (it carries none).
    last_sample_ns: u64,
    buf: String,
    messages: u64,
    /// Log time of the last event: events go in log-time order (a reader's requirement) even
    /// when one names an older sample (the first sample of a late logger came from history).
    last_event_ns: u64,
}

impl McapLog {
    /// Creates `path` (must not exist) with its schemas, channels and metadata.
    pub fn create(
        path: &Path,
        instance: &str,
        compress: bool,
        clock: ClockInfo,
    ) -> Result<Self, String> {
        let err = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        let file = File::create_new(path).map_err(|e| err(&e))?;
        let sink = Shared(Arc::new(Mutex::new(Staged::new(file))));
        let opts = WriteOptions::new()
            .compression(compress.then_some(Compression::Zstd))
            // One thread: the host has two cores and the daemon's loop needs one.
            .compression_threads(0)
            .profile("")
            .library(concat!("ehs-logger ", env!("CARGO_PKG_VERSION")));
        let mut writer = opts.create(sink.clone()).map_err(|e| err(&e))?;
        let schemas = [
            (TELEMETRY_SCHEMA_NAME, telemetry_schema()),
            (STATUS_SCHEMA_NAME, status_schema()),
            (EVENT_SCHEMA_NAME, event_schema()),
            (COMMAND_SCHEMA_NAME, command_schema()),
        ];
        let mut channels = [0u16; 4];
        for (k, ((name, schema), topic)) in schemas.iter().zip(topics(instance)).enumerate() {
            let data = serde_json::to_vec(schema).expect("schema serialises");
            let sid = writer.add_schema(name, "jsonschema", &data).map_err(|e| err(&e))?;
            channels[k] =
                writer.add_channel(sid, &topic, "json", &BTreeMap::new()).map_err(|e| err(&e))?;
        }
        let meta = BTreeMap::from([
            ("instance".to_string(), instance.to_string()),
            ("log_time_clock".to_string(), "CLOCK_MONOTONIC".to_string()),
            (
                "realtime_minus_monotonic_ns".to_string(),
                clock.realtime_minus_monotonic_ns.to_string(),
            ),
        ]);
        writer
            .write_metadata(&Metadata { name: "ehsd.clock".into(), metadata: meta })
            .map_err(|e| err(&e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels,
            seq: [0; 4],
            last_sample_ns: 0,
            buf: String::with_capacity(2048),
            messages: 0,
            last_event_ns: 0,
            sink,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's length after the next [`Self::commit`]: finished chunks (the open one
    /// counts after [`Self::flush`]).
    pub fn bytes(&self) -> u64 {
        self.sink.lock().len()
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    fn write(&mut self, k: usize, time_ns: u64, data: &[u8]) -> Result<(), String> {
        let header = MessageHeader {
            channel_id: self.channels[k],
            sequence: self.seq[k],
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.seq[k] = self.seq[k].wrapping_add(1);
        self.messages += 1;
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| format!("{}: {e}", self.path.display()))
    }

    pub fn telemetry(&mut self, s: &TelemetrySample) -> Result<(), String> {
        let mut buf = std::mem::take(&mut self.buf);
        encode_sample(s, &mut buf);
        self.last_sample_ns = self.last_sample_ns.max(s.time_ns);
        let r = self.write(0, s.time_ns, buf.as_bytes());
        self.buf = buf;
        r
    }

    pub fn status(&mut self, s: &StatusSample) -> Result<(), String> {
        let data = serde_json::to_vec(&encode_status(s)).expect("status serialises");
        self.write(1, s.time_ns, &data)
    }

    /// A command the daemon acted on; its log time is the latest telemetry sample's (a
    /// record carries no time of its own).
    pub fn command(&mut self, c: &CommandRecord) -> Result<(), String> {
        let data = serde_json::to_vec(&encode_command(c)).expect("command serialises");
        self.write(3, self.last_sample_ns, &data)
    }

    pub fn event(&mut self, e: &LoggerEvent) -> Result<(), String> {
        self.last_event_ns = self.last_event_ns.max(e.time_ns);
        self.write(2, self.last_event_ns, &e.to_json())
    }

    /// Finishes the open chunk (into the staged bytes: see [`Self::commit`]).
    pub fn flush(&mut self) -> Result<(), String> {
        self.writer.flush().map_err(|e| format!("{}: {e}", self.path.display()))
    }

    /// Hands what is staged to the kernel; on a failure the file keeps its length before.
    pub fn commit(&mut self) -> Result<(), String> {
        self.sink.lock().commit().map_err(|e| format!("{}: {e}", self.path.display()))
    }

    /// Writes the summary (statistics, chunk and message indexes) and closes the file.
    pub fn finish(mut self) -> Result<u64, String> {
        let err = |e: &dyn std::fmt::Display| format!("{}: {e}", self.path.display());
        self.writer.finish().map_err(|e| err(&e))?;
        let mut sink = self.sink.lock();
        sink.commit().map_err(|e| err(&e))?;
        sink.file().sync_all().map_err(|e| err(&e))?;
        Ok(self.messages)
    }
}
