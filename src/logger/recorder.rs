//! The writer side: gap detection, events, the open files and their rotation. Runs on the
//! writer thread; the receive loop hands it samples through a bounded queue.

use std::path::PathBuf;
use std::time::SystemTime;

use super::config::LoggerConfig;
use super::csv_writer::{events_path, CsvLog};
use super::events::{EventKind, LoggerEvent};
use super::gaps::{GapDetector, Step};
use super::mcap_writer::{ClockInfo, McapLog};
use super::resume::{self, Mark, Point};
use super::rotate::{free_stem, RotatePolicy};
use crate::telemetry::command::CommandRecord;
use crate::telemetry::{StatusSample, TelemetrySample};

/// Counts of what was written.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecorderStats {
    /// Telemetry samples written.
    pub samples: u64,
    /// Of those, from the history handed over at connect.
    pub history_samples: u64,
    pub status_samples: u64,
    /// Commands the daemon acted on (`/ehsd/<instance>/commands`).
    pub commands: u64,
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
    pending: Option<Point>,
    resumed: Option<Point>,
    /// The point of the mark last written (an idle flush does not rewrite it).
    marked: Option<Point>,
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
        // Retention, with the new files already there (they stay): the oldest files go.
        let open: Vec<PathBuf> = self.stats.files.iter().rev().take(3).cloned().collect();
        let removed =
            self.cfg.retention().prune(&self.cfg.dir, &self.instance, &open, SystemTime::now());
        let why = if removed.is_empty() {
            why
        } else {
            tracing::info!(files = removed.len(), "logger retention: removed the oldest files");
            format!("{why}; retention removed {} old file(s)", removed.len())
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
        if self.marked.is_none() {
            // The files this logger writes continue that recording: the mark's "before".
            self.marked = self.resumed.clone();
        }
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

    /// Records one command the daemon acted on (MCAP only).
    pub fn command(&mut self, c: &CommandRecord) -> Result<(), String> {
        self.stats.commands += 1;
        match &mut self.files().mcap {
            Some(m) => m.command(c),
            None => Ok(()),
        }
    }

    /// Flushes (a killed logger loses at most what came since): finishes the open chunk,
    /// marks where the recording will end, then commits it to the files (see [`resume`]);
    /// rotates when due.
    pub fn tick(&mut self, now_ns: u64) -> Result<(), String> {
        self.commit()?;
        let f = self.files();
        let mut bytes = 0;
        if let Some(m) = &f.mcap {
            bytes = m.bytes();
        }
        if let Some(c) = &f.csv {
            bytes = bytes.max(c.bytes());
        }
        let opened = f.opened_ns;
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

    /// Stages everything written so far, writes the mark for it, and commits it. A mark that
    /// cannot be written (a full disk) commits nothing, so the old mark still holds.
    fn commit(&mut self) -> Result<(), String> {
        let f = self.files();
        let mut bytes = None;
        if let Some(c) = &f.csv {
            bytes = Some(c.bytes());
        }
        if let Some(m) = &mut f.mcap {
            m.flush()?;
            bytes = Some(m.bytes());
        }
        if let Some(b) = bytes {
            self.mark(b)?;
        }
        let f = self.files();
        if let Some(m) = &mut f.mcap {
            m.commit()?;
        }
        if let Some(c) = &mut f.csv {
            c.commit()?;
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

    /// Writes the resume mark (see [`resume`]) for the current file at `bytes` long, once
    /// the files are to hold a cycle the last mark does not.
    fn mark(&mut self, bytes: u64) -> Result<(), String> {
        let (Some((cycle, time_ns)), Some(boot_id)) = (self.gaps.last(), &self.boot_id) else {
            return Ok(());
        };
        if self.marked.as_ref().is_some_and(|p| p.cycle == cycle) {
            return Ok(());
        }
        let last = Point { cycle, time_ns, file: self.current.clone(), bytes };
        let m = Mark { boot_id: boot_id.clone(), last: last.clone(), before: self.marked.take() };
        let r = resume::write(&self.cfg.dir, &self.instance, &m);
        self.marked = if r.is_ok() { Some(last) } else { m.before };
        r
    }

    /// Closes the files with a stop event naming `reason`, and returns the counts.
    pub fn close(mut self, now_ns: u64, reason: &str) -> Result<RecorderStats, String> {
        self.commit()?;
        self.close_files(now_ns, reason)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logger::read::{read_mcap, validate};
    use std::path::Path;

    fn sample(c: u64) -> TelemetrySample {
        TelemetrySample { cycle: c, time_ns: 1_000_000 * (c + 1), ..Default::default() }
    }

    #[test]
    fn a_mark_that_cannot_be_written_commits_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = LoggerConfig { dir: dir.path().to_path_buf(), ..LoggerConfig::default() };
        let mut r = Recorder::open(&cfg, "m", 0).unwrap();
        for c in 0..500 {
            r.telemetry(&sample(c), false).unwrap();
        }
        r.tick(1).unwrap();
        assert_eq!(resume::read(dir.path(), "m").map(|p| p.cycle), Some(499));
        for c in 500..1000 {
            r.telemetry(&sample(c), false).unwrap();
        }
        // The mark's temporary file cannot be created (as on a full disk).
        std::fs::create_dir(resume::path(dir.path(), "m").with_extension("json.tmp")).unwrap();
        let e = r.tick(2).unwrap_err();
        assert!(e.contains("resume mark"), "{e}");
        let file = r.stats.files[0].clone();
        drop(r); // the logger exits on the error
        let on_disk = read_mcap(&file).unwrap();
        let last = on_disk.telemetry.last().map(|t| t.1.cycle);
        assert_eq!(last, Some(499), "nothing past the mark reached the file");
        assert_eq!(resume::read(dir.path(), "m").map(|p| p.cycle), last);
        validate(&std::fs::read(&file).unwrap(), true).unwrap();
    }

    #[test]
    fn the_mark_follows_every_commit_and_rotation() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = LoggerConfig {
            dir: dir.path().to_path_buf(),
            format: crate::logger::Format::Both,
            rotate_mb: 0.02,
            ..LoggerConfig::default()
        };
        let mut r = Recorder::open(&cfg, "m", 0).unwrap();
        for c in 0..600 {
            r.telemetry(&sample(c), false).unwrap();
            if c % 50 == 49 {
                r.tick(c).unwrap();
                let p = resume::read(dir.path(), "m").unwrap();
                let l = read_mcap(&dir.path().join(Path::new(&p.file).file_name().unwrap()));
                assert_eq!(
                    (p.cycle, l.unwrap().telemetry.last().map(|t| t.1.cycle)),
                    (c, Some(c)),
                    "the mark names the file that holds its cycle, as its last"
                );
            }
        }
        let st = r.close(700, "test").unwrap();
        assert!(st.files.len() > 3, "rotated: {:?}", st.files);
    }

    /// Issue 14, point 8: with `keep_mb`, rotation removes the oldest files, so the folder
    /// stays bounded however long the logger runs; the files being written are never removed.
    #[test]
    fn retention_bounds_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = LoggerConfig {
            dir: dir.path().to_path_buf(),
            format: crate::logger::Format::Csv,
            rotate_mb: 0.02,
            keep_mb: 0.08,
            ..LoggerConfig::default()
        };
        let mut r = Recorder::open(&cfg, "m", 0).unwrap();
        let mut most = 0u64;
        for c in 0..3000 {
            r.telemetry(&sample(c), false).unwrap();
            if c % 50 == 49 {
                r.tick(c).unwrap();
                let total: u64 = std::fs::read_dir(dir.path())
                    .unwrap()
                    .filter_map(|e| e.ok()?.metadata().ok())
                    .map(|m| m.len())
                    .sum();
                most = most.max(total);
                let current = resume::read(dir.path(), "m").unwrap();
                assert!(dir.path().join(Path::new(&current.file).file_name().unwrap()).exists());
            }
        }
        let st = r.close(3000, "test").unwrap();
        let left = std::fs::read_dir(dir.path()).unwrap().count();
        assert!(st.files.len() > 20, "rotated often: {}", st.files.len());
        assert!(left < st.files.len() / 2, "old files removed: {left} of {}", st.files.len());
        // keep_mb plus the file being filled (rotate_mb) and the mark.
        assert!(most < ((0.08 + 0.03) * 1048576.0) as u64, "folder peaked at {most} bytes");
    }
}
