//! CSV log: one row per telemetry sample, the header from [`FIELDS`] (or the chosen
//! `csv_fields`), values as in the JSON (integers exact, f64 shortest round-trip, `NaN`/`inf`
//! where not finite); events go to `<stem>.events.csv` beside it. Rows are staged in memory
//! and reach the file at [`CsvLog::commit`] only, like the MCAP's chunks (see `resume`).

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::events::LoggerEvent;
use super::json::push_field;
use crate::telemetry::sample::FieldType;
use crate::telemetry::{TelemetrySample, FIELDS};

/// An open CSV log (telemetry file and events file).
pub struct CsvLog {
    path: PathBuf,
    columns: Vec<usize>,
    out: File,
    /// Rows not in the file yet, and the file's length.
    staged: Vec<u8>,
    committed: u64,
    events: csv::Writer<File>,
    row: String,
}

fn create(path: &Path) -> Result<File, String> {
    File::create_new(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// The events file of the CSV log `path`.
pub fn events_path(path: &Path) -> PathBuf {
    path.with_extension("events.csv")
}

impl CsvLog {
    /// Creates `path` and its events file (neither may exist) and writes the headers.
    pub fn create(path: &Path, columns: Vec<usize>) -> Result<Self, String> {
        let out = create(path)?;
        let header: Vec<&str> = columns.iter().map(|&i| FIELDS[i].name).collect();
        let line = header.join(",") + "\n";
        let ep = events_path(path);
        let mut events = csv::Writer::from_writer(create(&ep)?);
        events
            .write_record(["time_ns", "kind", "cycle", "after_cycle", "lost", "detail"])
            .map_err(|e| format!("{}: {e}", ep.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            columns,
            out,
            staged: line.into_bytes(),
            committed: 0,
            events,
            row: String::with_capacity(1024),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's length after the next [`Self::commit`].
    pub fn bytes(&self) -> u64 {
        self.committed + self.staged.len() as u64
    }

    pub fn telemetry(&mut self, s: &TelemetrySample) -> Result<(), String> {
        self.row.clear();
        for (k, &i) in self.columns.iter().enumerate() {
            if k > 0 {
                self.row.push(',');
            }
            let v = s.value(i);
            if FIELDS[i].ty == FieldType::F64 && !v.is_finite() {
                self.row.push_str(&format!("{v}"));
            } else {
                push_field(&mut self.row, s, i);
            }
        }
        self.row.push('\n');
        self.staged.extend_from_slice(self.row.as_bytes());
        Ok(())
    }

    pub fn event(&mut self, e: &LoggerEvent) -> Result<(), String> {
        let opt = |v: Option<u64>| v.map(|c| c.to_string()).unwrap_or_default();
        let kind = serde_json::to_value(e.kind)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default();
        self.events
            .write_record([
                e.time_ns.to_string(),
                kind,
                opt(e.cycle),
                opt(e.after_cycle),
                e.lost.to_string(),
                e.detail.clone(),
            ])
            .map_err(|err| format!("{}: {err}", events_path(&self.path).display()))
    }

    /// Appends the staged rows to the file (on a failure, cut back to its length before, so
    /// it never ends in half a row) and flushes the events file.
    pub fn commit(&mut self) -> Result<(), String> {
        let err = |e: std::io::Error| format!("{}: {e}", self.path.display());
        if let Err(e) = self.out.write_all(&self.staged) {
            let _ = self.out.set_len(self.committed);
            let _ = std::io::Seek::seek(&mut self.out, std::io::SeekFrom::Start(self.committed));
            return Err(err(e));
        }
        self.committed += self.staged.len() as u64;
        self.staged.clear();
        self.events.flush().map_err(|e| format!("{}: {e}", events_path(&self.path).display()))
    }

    /// Commits and syncs both files.
    pub fn finish(mut self) -> Result<(), String> {
        self.commit()?;
        self.out.sync_all().map_err(|e| format!("{}: {e}", self.path.display()))
    }
}
