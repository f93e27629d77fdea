//! The receive loop: a telemetry and a status subscriber polled every `poll_ms`, samples
//! handed to the writer thread through a bounded queue (a disk stall fills the queue, never
//! the iceoryx2 buffer), stop on the shutdown flag or after the duration.
//!
//! The daemon never notifies per cycle (a `notify()` costs more than the whole publish), so
//! the logger polls: at 5 ms a poll drains about 5 samples; the subscriber buffer holds 2 s.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, TrySendError};
use std::time::Duration;

use serde::Serialize;

use super::config::LoggerConfig;
use super::recorder::{Recorder, RecorderStats};
use crate::histogram::{HistSummary, LogHistogram};
use crate::rt::monotonic_now;
use crate::telemetry::command::CommandRecord;
use crate::telemetry::services::{self, port_err, IpcOptions, ServiceNames, TELEMETRY_BUFFER};
use crate::telemetry::{StatusSample, TelemetrySample};

/// What to record from where, for how long.
#[derive(Debug, Clone)]
pub struct RunSettings {
    pub instance: String,
    pub ipc: IpcOptions,
    pub logger: LoggerConfig,
    /// Stop after this long (None: until the stop flag).
    pub duration: Option<Duration>,
    /// The daemon's loop rate (`loop.rate_hz`): how many samples a flush period holds.
    pub rate_hz: f64,
}

/// The final one-line summary.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub instance: String,
    /// `signal` or `duration`.
    pub exit_reason: &'static str,
    /// Telemetry samples received from iceoryx2.
    pub received: u64,
    /// Samples dropped because the writer's queue was full (they also show as gaps).
    pub queue_dropped: u64,
    #[serde(flatten)]
    pub recorder: RecorderStats,
    /// CLOCK_MONOTONIC at receipt − the sample's `time_ns` (its cycle's wake-up), live
    /// samples only (not the history handed over at connect).
    pub receipt_latency: HistSummary,
    pub elapsed_s: f64,
}

// Telemetry by value: no allocation per sample at 1 kHz.
#[allow(clippy::large_enum_variant)]
enum Msg {
    Telemetry(TelemetrySample, bool),
    /// Boxed: 10 Hz, and it keeps the queue's slots at the telemetry sample's size.
    Status(Box<StatusSample>),
    /// A command the daemon acted on (rare).
    Command(Box<CommandRecord>),
}

/// The samples after which the writer flushes whatever the time: a quarter more than a flush
/// period holds at the loop's rate. Catching up after the logger was held off (a backlog of
/// seconds drained within one flush period) would otherwise put the whole backlog into one
/// chunk, and the buffers that hold a chunk keep the largest size they ever had (measured:
/// +0.3 to +1.3 MB of RSS for every new longest hold-off, up to the 60 s queue's worth).
fn flush_every_samples(rate_hz: f64, flush_ms: f64) -> usize {
    (rate_hz * flush_ms / 1e3 * 1.25).ceil().clamp(100.0, 1e6) as usize
}

fn writer_thread(
    mut rec: Recorder,
    rx: mpsc::Receiver<Msg>,
    flush_ns: u64,
    flush_samples: usize,
) -> Result<(Recorder, u64), String> {
    let mut next_flush = monotonic_now() + flush_ns;
    let mut since_flush = 0usize;
    loop {
        let now = monotonic_now();
        let wait = Duration::from_nanos(next_flush.saturating_sub(now));
        match rx.recv_timeout(wait) {
            Ok(Msg::Telemetry(s, history)) => {
                rec.telemetry(&s, history)?;
                since_flush += 1;
            }
            Ok(Msg::Status(s)) => rec.status(&s)?,
            Ok(Msg::Command(c)) => rec.command(&c)?,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok((rec, monotonic_now())),
        }
        let now = monotonic_now();
        if now >= next_flush || since_flush >= flush_samples {
            rec.tick(now)?;
            next_flush = now + flush_ns;
            since_flush = 0;
        }
    }
}

/// Records until `stop` is set or the duration has passed; drains what is buffered, closes
/// the files (summary and index) and returns the summary.
pub fn run(settings: &RunSettings, stop: &AtomicBool) -> Result<RunSummary, String> {
    let cfg = &settings.logger;
    cfg.validate()?;
    let names = ServiceNames::new(&settings.instance).map_err(|e| e.to_string())?;
    // Node creation also removes what dead nodes (a kill -9ed logger) left behind.
    let node = services::create_node("ehs-logger", &settings.ipc).map_err(|e| e.to_string())?;
    let tel = services::telemetry_service(&node, &names).map_err(|e| e.to_string())?;
    let sta = services::status_service(&node, &names).map_err(|e| e.to_string())?;
    let connect_ns = monotonic_now();
    let sub = tel
        .subscriber_builder()
        .buffer_size(TELEMETRY_BUFFER)
        .create()
        .map_err(|e| port_err(&names.telemetry, e).to_string())?;
    let status_sub =
        sta.subscriber_builder().create().map_err(|e| port_err(&names.status, e).to_string())?;
    let command_sub = services::command_log_service(&node, &names)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err(&names.command_log, e).to_string())?;

    let rec = Recorder::open(cfg, &settings.instance, connect_ns)?;
    let (tx, rx) = mpsc::sync_channel::<Msg>(cfg.queue_samples);
    let flush_ns = (cfg.flush_ms * 1e6) as u64;
    let flush_samples = flush_every_samples(settings.rate_hz, cfg.flush_ms);
    let writer = std::thread::Builder::new()
        .name("ehs-logger-wr".into())
        .spawn(move || writer_thread(rec, rx, flush_ns, flush_samples))
        .map_err(|e| format!("writer thread: {e}"))?;

    let poll = Duration::from_secs_f64(cfg.poll_ms / 1e3);
    let end_ns = settings.duration.map(|d| connect_ns + d.as_nanos() as u64);
    let mut latency = LogHistogram::new();
    let (mut received, mut dropped) = (0u64, 0u64);
    let mut exit_reason = "signal";
    let mut receive_error = None;
    loop {
        let done = stop.load(Ordering::Relaxed);
        let timed_out = end_ns.is_some_and(|e| monotonic_now() >= e);
        // Drain after the stop request too: what arrived until now is recorded.
        loop {
            match sub.receive() {
                Ok(Some(s)) => {
                    let now = monotonic_now();
                    let s: TelemetrySample = *s;
                    received += 1;
                    let history = s.time_ns < connect_ns;
                    if !history {
                        latency.record(now.saturating_sub(s.time_ns));
                    }
                    if history && !cfg.record_history {
                        continue;
                    }
                    match tx.try_send(Msg::Telemetry(s, history)) {
                        Ok(()) => {}
                        Err(TrySendError::Full(_)) => dropped += 1,
                        Err(TrySendError::Disconnected(_)) => break,
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    receive_error = Some(format!("{}: receive: {e:?}", names.telemetry));
                    break;
                }
            }
        }
        while let Ok(Some(s)) = status_sub.receive() {
            let _ = tx.try_send(Msg::Status(Box::new(*s)));
        }
        while let Ok(Some(c)) = command_sub.receive() {
            // Blocking: a command must not be lost to a full queue (the replay needs it).
            let _ = tx.send(Msg::Command(Box::new(*c)));
        }
        if done || timed_out || receive_error.is_some() || writer.is_finished() {
            if timed_out && !done {
                exit_reason = "duration";
            }
            break;
        }
        // Interrupted by a signal: the flag says what to do.
        let _ = node.wait(poll);
    }
    drop(tx);
    let (rec, now) = writer.join().map_err(|_| "writer thread panicked".to_string())??;
    if let Some(e) = receive_error {
        return Err(e);
    }
    let recorder = rec.close(now, &format!("logger stopped ({exit_reason})"))?;
    Ok(RunSummary {
        instance: settings.instance.clone(),
        exit_reason,
        received,
        queue_dropped: dropped,
        recorder,
        receipt_latency: latency.summary_us(),
        elapsed_s: (now - connect_ns) as f64 / 1e9,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logger::resume;

    #[test]
    fn a_backlog_is_flushed_every_flush_period_of_samples_not_in_one_chunk() {
        // 5 s of samples at 1 kHz queued before the writer runs (a logger held off), and a
        // flush period that never comes: every 625 samples a flush all the same, so no chunk
        // holds the whole backlog. Before, nothing was flushed until the period came.
        let dir = tempfile::tempdir().unwrap();
        let cfg = LoggerConfig { dir: dir.path().to_path_buf(), ..LoggerConfig::default() };
        let rec = Recorder::open(&cfg, "b", 0).unwrap();
        let (tx, rx) = mpsc::sync_channel::<Msg>(10_000);
        for c in 0..5000 {
            let s =
                TelemetrySample { cycle: c, time_ns: 1_000_000 * (c + 1), ..Default::default() };
            tx.send(Msg::Telemetry(s, false)).unwrap();
        }
        let every = flush_every_samples(1000.0, 500.0);
        assert_eq!(every, 625);
        let writer = std::thread::spawn(move || writer_thread(rec, rx, 3_600_000_000_000, every));
        let mut mark = None;
        for _ in 0..500 {
            mark = resume::read(dir.path(), "b").map(|p| p.cycle);
            if mark == Some(4999) {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        assert_eq!(mark, Some(4999), "the last flush, 8 x 625 samples");
        drop(tx);
        writer.join().unwrap().unwrap();
    }
}
