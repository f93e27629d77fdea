//! `[logger]` of the shared config file: where and how ehs-logger records.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::telemetry::sample::field_index;

/// What files the logger writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// MCAP with JSON messages: telemetry, status and logger events (Foxglove, PlotJuggler).
    #[default]
    Mcap,
    /// CSV of the telemetry samples, plus an events CSV beside it.
    Csv,
    /// Both, with the same file stem, rotated together.
    Both,
}

impl Format {
    pub fn mcap(self) -> bool {
        matches!(self, Self::Mcap | Self::Both)
    }
    pub fn csv(self) -> bool {
        matches!(self, Self::Csv | Self::Both)
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mcap" => Ok(Self::Mcap),
            "csv" => Ok(Self::Csv),
            "both" => Ok(Self::Both),
            _ => Err(format!("expected mcap, csv or both, got {s:?}")),
        }
    }
}

/// `[logger]`: read by ehs-logger only (the daemon ignores it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggerConfig {
    /// Folder of the log files (created if missing).
    pub dir: PathBuf,
    pub format: Format,
    /// Start a new file once the current one holds this many MiB (0 = no size limit).
    pub rotate_mb: f64,
    /// Start a new file after this many seconds (0 = no time limit).
    pub rotate_s: f64,
    /// Telemetry fields in the CSV, by name (see docs/telemetry.md); empty = all of them.
    pub csv_fields: Vec<String>,
    /// How often the receive loop drains the subscriber (ms). The subscriber buffer holds
    /// 2048 samples (2 s at 1 kHz), so anything well below 1000 ms loses nothing.
    pub poll_ms: f64,
    /// Samples the hand-over queue to the writer thread holds (disk stalls up to this long
    /// at 1 kHz lose nothing; beyond, samples are dropped, counted and show as gaps).
    pub queue_samples: usize,
    /// Finish the MCAP chunk and flush to the kernel this often (ms): the most a `kill -9`
    /// can lose from the file.
    pub flush_ms: f64,
    /// zstd-compress MCAP chunks.
    pub compress: bool,
    /// Record the history (up to 1000 samples) a late-starting logger is handed at connect.
    pub record_history: bool,
    /// Retention: the oldest files of this instance in `dir` are removed (at start and at each
    /// rotation) while all of them together exceed this many MiB (0 = keep everything). At
    /// ≈ 0.8 GB per hour of 1 kHz MCAP, the default 20 GiB keeps about a day.
    pub keep_mb: f64,
    /// Retention by age: files last written more than this many days ago are removed (0 = off).
    pub keep_days: f64,
}

impl Default for LoggerConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("log"),
            format: Format::Mcap,
            rotate_mb: 512.0,
            rotate_s: 3600.0,
            csv_fields: Vec::new(),
            poll_ms: 5.0,
            queue_samples: 60_000,
            flush_ms: 500.0,
            compress: true,
            record_history: true,
            keep_mb: 20_480.0,
            keep_days: 0.0,
        }
    }
}

impl LoggerConfig {
    /// Checks values; every message starts with the key's dotted path.
    pub fn validate(&self) -> Result<(), String> {
        if self.dir.as_os_str().is_empty() {
            return Err("logger.dir must name a folder".into());
        }
        for (key, v) in [
            ("rotate_mb", self.rotate_mb),
            ("rotate_s", self.rotate_s),
            ("keep_mb", self.keep_mb),
            ("keep_days", self.keep_days),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("logger.{key} must be >= 0 (0 = off), got {v}"));
            }
        }
        if !(self.poll_ms.is_finite() && self.poll_ms > 0.0 && self.poll_ms <= 500.0) {
            return Err(format!(
                "logger.poll_ms must be in (0, 500] (the subscriber buffer holds 2 s), got {}",
                self.poll_ms
            ));
        }
        if !(self.flush_ms.is_finite() && self.flush_ms >= 10.0) {
            return Err(format!("logger.flush_ms must be at least 10, got {}", self.flush_ms));
        }
        if self.queue_samples < 1000 {
            return Err(format!(
                "logger.queue_samples must be at least 1000 (1 s at 1 kHz), got {}",
                self.queue_samples
            ));
        }
        for name in &self.csv_fields {
            if field_index(name).is_none() {
                return Err(format!(
                    "logger.csv_fields: no telemetry field {name:?} (names: docs/telemetry.md)"
                ));
            }
        }
        Ok(())
    }

    /// Size limit in bytes, if any.
    pub fn rotate_bytes(&self) -> Option<u64> {
        (self.rotate_mb > 0.0).then_some((self.rotate_mb * 1024.0 * 1024.0) as u64)
    }

    /// What [`Retention`](super::rotate::Retention) keeps.
    pub fn retention(&self) -> super::rotate::Retention {
        super::rotate::Retention {
            max_bytes: (self.keep_mb > 0.0).then_some((self.keep_mb * 1024.0 * 1024.0) as u64),
            max_age: (self.keep_days > 0.0)
                .then(|| std::time::Duration::from_secs_f64(self.keep_days * 86_400.0)),
        }
    }

    /// Age limit in ns, if any.
    pub fn rotate_ns(&self) -> Option<u64> {
        (self.rotate_s > 0.0).then_some((self.rotate_s * 1e9) as u64)
    }

    /// Indexes into `FIELDS` of the CSV columns (validated names; all if empty).
    pub fn csv_columns(&self) -> Vec<usize> {
        if self.csv_fields.is_empty() {
            (0..crate::telemetry::FIELDS.len()).collect()
        } else {
            self.csv_fields.iter().filter_map(|n| field_index(n)).collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_the_key() {
        LoggerConfig::default().validate().unwrap();
        let bad = |f: fn(&mut LoggerConfig), key: &str| {
            let mut c = LoggerConfig::default();
            f(&mut c);
            let e = c.validate().unwrap_err();
            assert!(e.starts_with(&format!("logger.{key}")), "{e}");
        };
        bad(|c| c.rotate_mb = -1.0, "rotate_mb");
        bad(|c| c.rotate_s = f64::NAN, "rotate_s");
        bad(|c| c.poll_ms = 0.0, "poll_ms");
        bad(|c| c.poll_ms = 2000.0, "poll_ms");
        bad(|c| c.flush_ms = 1.0, "flush_ms");
        bad(|c| c.queue_samples = 10, "queue_samples");
        bad(|c| c.csv_fields = vec!["e_m".into(), "e_mm".into()], "csv_fields");
        bad(|c| c.dir = PathBuf::new(), "dir");
    }

    #[test]
    fn toml_keys_and_columns() {
        let c: LoggerConfig =
            toml::from_str("format = \"both\"\nrotate_mb = 0\ncsv_fields = [\"cycle\", \"e_m\"]")
                .unwrap();
        assert_eq!(c.format, Format::Both);
        assert_eq!(c.rotate_bytes(), None);
        assert_eq!(c.rotate_ns(), Some(3_600_000_000_000));
        assert_eq!(c.csv_columns(), vec![0, field_index("e_m").unwrap()]);
        let e = toml::from_str::<LoggerConfig>("formats = \"csv\"").unwrap_err().to_string();
        assert!(e.contains("unknown field `formats`"), "{e}");
    }
}
