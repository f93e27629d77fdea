//! File naming and the rotation rule: `<instance>-<UTC timestamp>-<seq>.<ext>`, a new file
//! after `rotate_mb` or `rotate_s`, whichever comes first.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// `YYYYMMDDTHHMMSSZ` of `t` (UTC; ISO 8601 basic format, sorts by time).
pub fn utc_stamp(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z", rem / 3600, rem / 60 % 60, rem % 60)
}

/// Days since 1970-01-01 → (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// File stem (no extension) of file `seq` of a recording started at `t`.
pub fn stem(instance: &str, t: SystemTime, seq: u32) -> String {
    format!("{instance}-{}-{seq:04}", utc_stamp(t))
}

/// The first stem in `dir` from `seq` on whose files (`exts`) do not exist yet, and its seq.
pub fn free_stem(
    dir: &Path,
    instance: &str,
    t: SystemTime,
    mut seq: u32,
    exts: &[&str],
) -> (PathBuf, u32) {
    loop {
        let base = dir.join(stem(instance, t, seq));
        if exts.iter().all(|e| !base.with_extension(e).exists()) {
            return (base, seq);
        }
        seq += 1;
    }
}

/// When to start a new file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RotatePolicy {
    pub max_bytes: Option<u64>,
    pub max_age_ns: Option<u64>,
}

impl RotatePolicy {
    /// True once the current file (`bytes` long, opened at `opened_ns`) is due at `now_ns`.
    pub fn due(&self, bytes: u64, opened_ns: u64, now_ns: u64) -> bool {
        self.max_bytes.is_some_and(|m| bytes >= m)
            || self.max_age_ns.is_some_and(|m| now_ns.saturating_sub(opened_ns) >= m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(UNIX_EPOCH), "19700101T000000Z");
        // 2026-12-14 10:15:02 UTC, and a leap day.
        assert_eq!(utc_stamp(UNIX_EPOCH + Duration::from_secs(1_797_243_302)), "20261214T101502Z");
        assert_eq!(utc_stamp(UNIX_EPOCH + Duration::from_secs(951_782_400)), "20000229T000000Z");
        assert_eq!(stem("axis1", UNIX_EPOCH, 3), "axis1-19700101T000000Z-0003");
    }

    #[test]
    fn rotation_by_size_or_age() {
        let p = RotatePolicy { max_bytes: Some(1000), max_age_ns: Some(5_000) };
        assert!(!p.due(999, 100, 5_099));
        assert!(p.due(1000, 100, 200));
        assert!(p.due(0, 100, 5_100));
        assert!(!RotatePolicy::default().due(u64::MAX, 0, u64::MAX));
    }

    #[test]
    fn free_stem_skips_existing_files() {
        let dir = tempfile::tempdir().unwrap();
        let (a, s) = free_stem(dir.path(), "x", UNIX_EPOCH, 0, &["mcap", "csv"]);
        assert_eq!(s, 0);
        std::fs::write(a.with_extension("csv"), "").unwrap();
        let (b, s) = free_stem(dir.path(), "x", UNIX_EPOCH, 0, &["mcap", "csv"]);
        assert_eq!((s, b.file_name().unwrap().to_str().unwrap()), (1, "x-19700101T000000Z-0001"));
    }
}
