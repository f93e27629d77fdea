//! One MCAP file: a channel per service, JSON messages with a JSON Schema each.
//!
//! Channels: `/ehsd/<instance>/telemetry` ([`TelemetrySample`], one per cycle),
//! `/ehsd/<instance>/status` ([`StatusSample`], 10 Hz) and `/ehsd/<instance>/logger_events`
//! ([`LoggerEvent`]). `log_time` = `publish_time` = the sample's `time_ns` (CLOCK_MONOTONIC);
//! metadata `ehsd.clock` gives the offset to UTC. Chunks are zstd-compressed and finished at
//! every [`McapLog::flush`], so a killed logger leaves a file readable up to its last flush;
//! [`McapLog::finish`] writes the summary and index.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use super::events::{event_schema, LoggerEvent, EVENT_SCHEMA_NAME};
use super::json::{encode_sample, telemetry_schema, TELEMETRY_SCHEMA_NAME};
use super::status_json::{encode_status, status_schema, STATUS_SCHEMA_NAME};
use crate::telemetry::{StatusSample, TelemetrySample};

/// Topic names of one instance.
pub fn topics(instance: &str) -> [String; 3] {
    ["telemetry", "status", "logger_events"].map(|t| format!("/ehsd/{instance}/{t}"))
}

/// A `Write + Seek` that counts the bytes in the file (its end); the writer owns it, so the
/// count is shared.
struct Counted<W> {
    inner: W,
    pos: u64,
    len: Arc<AtomicU64>,
}

impl<W: Write> Write for Counted<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.len.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counted<W> {
    fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        Ok(self.pos)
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
    writer: Writer<Counted<BufWriter<File>>>,
    channels: [u16; 3],
    seq: [u32; 3],
    buf: String,
    messages: u64,
    len: Arc<AtomicU64>,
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
        let len = Arc::new(AtomicU64::new(0));
        let sink =
            Counted { inner: BufWriter::with_capacity(1 << 20, file), pos: 0, len: len.clone() };
        let opts = WriteOptions::new()
            .compression(compress.then_some(Compression::Zstd))
            // One thread: the host has two cores and the daemon's loop needs one.
            .compression_threads(0)
            .profile("")
            .library(concat!("ehs-logger ", env!("CARGO_PKG_VERSION")));
        let mut writer = opts.create(sink).map_err(|e| err(&e))?;
        let schemas = [
            (TELEMETRY_SCHEMA_NAME, telemetry_schema()),
            (STATUS_SCHEMA_NAME, status_schema()),
            (EVENT_SCHEMA_NAME, event_schema()),
        ];
        let mut channels = [0u16; 3];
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
            seq: [0; 3],
            buf: String::with_capacity(2048),
            messages: 0,
            len,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes written so far: finished chunks (the open one counts after [`Self::flush`]).
    pub fn bytes(&self) -> u64 {
        self.len.load(Ordering::Relaxed)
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
        let r = self.write(0, s.time_ns, buf.as_bytes());
        self.buf = buf;
        r
    }

    pub fn status(&mut self, s: &StatusSample) -> Result<(), String> {
        let data = serde_json::to_vec(&encode_status(s)).expect("status serialises");
        self.write(1, s.time_ns, &data)
    }

    pub fn event(&mut self, e: &LoggerEvent) -> Result<(), String> {
        self.write(2, e.time_ns, &e.to_json())
    }

    /// Finishes the open chunk and hands everything to the kernel.
    pub fn flush(&mut self) -> Result<(), String> {
        self.writer.flush().map_err(|e| format!("{}: {e}", self.path.display()))
    }

    /// Writes the summary (statistics, chunk and message indexes) and closes the file.
    pub fn finish(mut self) -> Result<u64, String> {
        let err = |e: &dyn std::fmt::Display| format!("{}: {e}", self.path.display());
        self.writer.finish().map_err(|e| err(&e))?;
        let mut sink = self.writer.into_inner();
        sink.flush().map_err(|e| err(&e))?;
        let file = sink.inner.into_inner().map_err(|e| err(&e.error()))?;
        file.sync_all().map_err(|e| err(&e))?;
        Ok(self.messages)
    }
}
