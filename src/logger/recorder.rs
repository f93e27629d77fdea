//! The writer side: gap detection, events, the open files and their rotation. Runs on the
//! writer thread; the receive loop hands it samples through a bounded queue.

use std::path::PathBuf;
use std::time::SystemTime;

use super::config::LoggerConfig;
use super::csv_writer::{events_path, CsvLog};
use super::events::{EventKind, LoggerEvent};
use super::gaps::{GapDetector, Step};
use super::mcap_writer::{ClockInfo, McapLog};
use super::resume::{self, Mark};
use super::rotate::{free_stem, RotatePolicy};
use crate::telemetry::{StatusSample, TelemetrySample};

/// Counts of what was written.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecorderStats {
    /// Telemetry samples written.
    pub samples: u64,
    /// Of those, from the history handed over at connect.
    pub history_samples: u64,
    pub status_samples: u64,
    pub gaps: u64,
    pub lost_samples: u64,
    pub restarts: u64,
    /// Samples not written because they were recorded already (see `gaps`).
    pub stale_samples: u64,
    pub first_cycle: Option<u64>,
    pub last_cycle: Option<u64>,
    /// Every file written, in order (MCAP and CSV, events CSVs included).
    pub files: Vec<PathBuf>,
}

struct Files {
    mcap: Option<McapLog>,
    csv: Option<CsvLog>,
    opened_ns: u64,
}

/// The recorder of one logger process.
pub struct Recorder {
    cfg: LoggerConfig,
    instance: String,
    started: SystemTime,
    seq: u32,
    policy: RotatePolicy,
    files: Option<Files>,
    gaps: GapDetector,
    stats: RecorderStats,
    realtime_minus_monotonic_ns: i128,
    /// Where the previous recording of this instance ended (see [`resume`]); decided on the
    /// first sample: `pending` until then, `resumed` if it continues that recording.
    pending: Option<Mark>,
    resumed: Option<Mark>,
    /// The cycle of the mark last written, so that an idle flush does not rewrite it.
    marked: Option<u64>,
    boot_id: Option<String>,
    /// The MCAP (else CSV) file being written, for the mark.
    current: String,
}

fn realtime_minus_monotonic(now_mono_ns: u64) -> i128 {
    let rt = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i128)
        .unwrap_or(0);
    rt - now_mono_ns as i128
}

impl Recorder {
    /// Creates the folder and the first file(s), and writes the start event.
    pub fn open(cfg: &LoggerConfig, instance: &str, now_ns: u64) -> Result<Self, String> {
        std::fs::create_dir_all(&cfg.dir)
            .map_err(|e| format!("logger.dir {}: {e}", cfg.dir.display()))?;
        let mut r = Self {
            cfg: cfg.clone(),
            instance: instance.into(),
            started: SystemTime::now(),
            seq: 0,
            policy: RotatePolicy { max_bytes: cfg.rotate_bytes(), max_age_ns: cfg.rotate_ns() },
            files: None,
            gaps: GapDetector::new(),
            stats: RecorderStats::default(),
            realtime_minus_monotonic_ns: realtime_minus_monotonic(now_ns),
            pending: resume::read(&cfg.dir, instance),
            resumed: None,
            marked: None,
            boot_id: resume::boot_id(),
            current: String::new(),
        };
        r.open_files(now_ns, "logger started".into())?;
        Ok(r)
    }

    fn open_files(&mut self, now_ns: u64, why: String) -> Result<(), String> {
        let mut exts = Vec::new();
        if self.cfg.format.mcap() {
            exts.push("mcap");
        }
        if self.cfg.format.csv() {
            exts.extend(["csv", "events.csv"]);
        }
        let (base, seq) = free_stem(&self.cfg.dir, &self.instance, self.started, self.seq, &exts);
        self.seq = seq + 1;
        let clock = ClockInfo { realtime_minus_monotonic_ns: self.realtime_minus_monotonic_ns };
        let mcap = if self.cfg.format.mcap() {
            let p = base.with_extension("mcap");
            let m = McapLog::create(&p, &self.instance, self.cfg.compress, clock)?;
            self.stats.files.push(p);
            Some(m)
        } else {
            None
        };
        let csv = if self.cfg.format.csv() {
            let p = base.with_extension("csv");
            let c = CsvLog::create(&p, self.cfg.csv_columns())?;
            self.stats.files.push(p.clone());
            self.stats.files.push(events_path(&p));
            Some(c)
        } else {
            None
        };
        self.current = match (&mcap, &csv) {
            (Some(m), _) => m.path().display().to_string(),
            (None, Some(c)) => c.path().display().to_string(),
            (None, None) => String::new(),
        };
        self.files = Some(Files { mcap, csv, opened_ns: now_ns });
        self.event(LoggerEvent::new(EventKind::Start, now_ns, why))
    }

    fn files(&mut self) -> &mut Files {
        self.files.as_mut().expect("files are open between open() and close()")
    }

    fn event(&mut self, e: LoggerEvent) -> Result<(), String> {
        let f = self.files();
        if let Some(m) = &mut f.mcap {
            m.event(&e)?;
        }
        if let Some(c) = &mut f.csv {
            c.event(&e)?;
        }
        Ok(())
    }

    /// Records one telemetry sample (`history`: handed over at connect, not live).
    pub fn telemetry(&mut self, s: &TelemetrySample, history: bool) -> Result<(), String> {
        if let Some(m) = self.pending.take() {
            if m.same_run(s.cycle, s.time_ns) {
                self.gaps = GapDetector::resume_after(m.cycle, m.time_ns);
                self.resumed = Some(m);
            }
        }
        let step = self.gaps.observe(s.cycle, s.time_ns);
        let t = s.time_ns;
        if !step.keep() {
            return Ok(());
        }
        if self.stats.first_cycle.is_none() {
            let from = if history {
                "from the service history (recorded before the logger connected)"
            } else {
                "live"
            };
            let cont = match &self.resumed {
                Some(m) => format!("; continues {} (last recorded cycle {})", m.file, m.cycle),
                None => String::new(),
            };
            self.stats.first_cycle = Some(s.cycle);
            self.event(
                LoggerEvent::new(EventKind::FirstSample, t, format!("first sample {from}{cont}"))
                    .cycle(s.cycle),
            )?;
        }
        match step {
            Step::Stale | Step::Next | Step::First { .. } => {}
            Step::Gap { after, cycle, lost } => {
                let why = match &self.resumed {
                    Some(m) if m.cycle == after && self.stats.samples == 0 => {
                        "no logger was recording"
                    }
                    _ => "samples lost, or periods the daemon missed: status missed_cycles",
                };
                self.event(
                    LoggerEvent::new(
                        EventKind::Gap,
                        t,
                        format!("cycles {} to {} missing ({why})", after + 1, cycle - 1),
                    )
                    .cycle(cycle)
                    .after(after)
                    .lost(lost),
                )?;
            }
            Step::Restart { last, cycle, lost } => {
                let detail = if lost > 0 {
                    format!("daemon restarted; cycles 0 to {} of the new run missing", cycle - 1)
                } else {
                    "daemon restarted".to_string()
                };
                self.event(
                    LoggerEvent::new(EventKind::Restart, t, detail)
                        .cycle(cycle)
                        .after(last)
                        .lost(lost),
                )?;
            }
        }
        self.stats.samples += 1;
        self.stats.history_samples += u64::from(history);
        self.stats.last_cycle = Some(s.cycle);
        let f = self.files();
        if let Some(m) = &mut f.mcap {
            m.telemetry(s)?;
        }
        if let Some(c) = &mut f.csv {
            c.telemetry(s)?;
        }
        Ok(())
    }

    /// Records one status sample (MCAP only).
    pub fn status(&mut self, s: &StatusSample) -> Result<(), String> {
        self.stats.status_samples += 1;
        match &mut self.files().mcap {
            Some(m) => m.status(s),
            None => Ok(()),
        }
    }

    /// Flushes (a killed logger loses at most what came since), marks where the flushed
    /// recording ends, and rotates when due.
    pub fn tick(&mut self, now_ns: u64) -> Result<(), String> {
        let f = self.files();
        let mut bytes = 0;
        if let Some(m) = &mut f.mcap {
            m.flush()?;
            bytes = m.bytes();
        }
        if let Some(c) = &mut f.csv {
            c.flush()?;
            bytes = bytes.max(c.bytes());
        }
        let opened = f.opened_ns;
        self.mark()?;
        if self.policy.due(bytes, opened, now_ns) {
            let why = if self.policy.max_bytes.is_some_and(|m| bytes >= m) {
                format!("rotated: {bytes} bytes >= rotate_mb")
            } else {
                "rotated: rotate_s reached".to_string()
            };
            let next = self.close_files(now_ns, &why)?;
            self.open_files(now_ns, format!("continues {next}"))?;
        }
        Ok(())
    }

    /// Writes the stop event and closes the files (summary and index); returns the name of
    /// the MCAP or CSV file closed.
    fn close_files(&mut self, now_ns: u64, why: &str) -> Result<String, String> {
        let mut e = LoggerEvent::new(EventKind::Stop, now_ns, why);
        e.cycle = self.stats.last_cycle;
        self.event(e)?;
        let f = self.files.take().expect("files are open");
        let mut name = String::new();
        if let Some(m) = f.mcap {
            name = m.path().file_name().unwrap_or_default().to_string_lossy().into_owned();
            m.finish()?;
        }
        if let Some(c) = f.csv {
            if name.is_empty() {
                name = c.path().file_name().unwrap_or_default().to_string_lossy().into_owned();
            }
            c.finish()?;
        }
        Ok(format!("from {name}"))
    }

    /// Writes the resume mark (see [`resume`]) once the files hold a cycle it does not.
    fn mark(&mut self) -> Result<(), String> {
        let (Some((cycle, time_ns)), Some(boot_id)) = (self.gaps.last(), &self.boot_id) else {
            return Ok(());
        };
        if self.marked == Some(cycle) {
            return Ok(());
        }
        let file = self.current.clone();
        resume::write(
            &self.cfg.dir,
            &self.instance,
            &Mark { boot_id: boot_id.clone(), cycle, time_ns, file },
        )?;
        self.marked = Some(cycle);
        Ok(())
    }

    /// Closes the files with a stop event naming `reason`, and returns the counts.
    pub fn close(mut self, now_ns: u64, reason: &str) -> Result<RecorderStats, String> {
        self.close_files(now_ns, reason)?;
        self.mark()?;
        let g = &self.gaps;
        self.stats.gaps = g.gaps;
        self.stats.lost_samples = g.lost;
        self.stats.restarts = g.restarts;
        self.stats.stale_samples = g.stale;
        Ok(self.stats)
    }

    /// Counts so far (gaps included).
    pub fn gaps(&self) -> &GapDetector {
        &self.gaps
    }
}
