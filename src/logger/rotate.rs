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

/// Which old files of an instance to remove (`logger.keep_mb`, `logger.keep_days`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Retention {
    /// Most bytes the instance's files in the folder may take together.
    pub max_bytes: Option<u64>,
    /// Files last written longer ago than this go.
    pub max_age: Option<std::time::Duration>,
}

/// True for a file this logger writes for `instance`: `<instance>-<YYYYMMDDTHHMMSSZ>-<seq>`
/// with extension `.mcap`, `.csv` or `.events.csv` (another instance's, whose name only
/// starts the same, is not).
fn is_log_of(name: &str, instance: &str) -> bool {
    let Some(rest) = name.strip_prefix(instance).and_then(|r| r.strip_prefix('-')) else {
        return false;
    };
    let b = rest.as_bytes();
    let stamp_ok = b.len() > 21
        && b[..8].iter().all(u8::is_ascii_digit)
        && b[8] == b'T'
        && b[9..15].iter().all(u8::is_ascii_digit)
        && b[15] == b'Z'
        && b[16] == b'-'
        && b[17..21].iter().all(u8::is_ascii_digit);
    stamp_ok && [".mcap", ".csv", ".events.csv"].contains(&&rest[21..])
}

impl Retention {
    /// Removes the oldest files of `instance` in `dir` (by name, which sorts by start time)
    /// until what is left is within the limits; `keep` (the files being written) always stays.
    /// Returns the files removed; a file that cannot be removed is skipped, not an error.
    pub fn prune(
        &self,
        dir: &Path,
        instance: &str,
        keep: &[PathBuf],
        now: SystemTime,
    ) -> Vec<PathBuf> {
        if self.max_bytes.is_none() && self.max_age.is_none() {
            return Vec::new();
        }
        let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
        let mut files: Vec<(String, u64, SystemTime)> = entries
            .filter_map(Result::ok)
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                let m = e.metadata().ok()?;
                (m.is_file() && is_log_of(&name, instance))
                    .then(|| (name, m.len(), m.modified().unwrap_or(now)))
            })
            .filter(|(n, ..)| !keep.iter().any(|k| k.file_name().is_some_and(|f| f == n.as_str())))
            .collect();
        files.sort();
        let mut total: u64 = files.iter().map(|f| f.1).sum::<u64>()
            + keep.iter().filter_map(|k| std::fs::metadata(k).ok()).map(|m| m.len()).sum::<u64>();
        let mut removed = Vec::new();
        for (name, len, modified) in files {
            let too_old =
                self.max_age.is_some_and(|a| now.duration_since(modified).is_ok_and(|age| age > a));
            let too_big = self.max_bytes.is_some_and(|m| total > m);
            if !(too_old || too_big) {
                continue;
            }
            let p = dir.join(&name);
            if std::fs::remove_file(&p).is_ok() {
                total -= len;
                removed.push(p);
            }
        }
        removed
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
    fn log_names_of_one_instance_only() {
        assert!(is_log_of("axis1-20261217T053000Z-0003.mcap", "axis1"));
        assert!(is_log_of("axis1-20261217T053000Z-0003.events.csv", "axis1"));
        assert!(!is_log_of("axis10-20261217T053000Z-0003.mcap", "axis1"), "another instance");
        assert!(!is_log_of("axis1-20261217T053000Z-0003.mcap.tmp", "axis1"));
        assert!(!is_log_of("axis1.resume", "axis1"));
        assert!(!is_log_of("axis1-notes.txt", "axis1"));
    }

    /// Oldest first until the total fits; the open file, other instances and other files stay;
    /// by age, whatever was last written too long ago.
    #[test]
    fn retention_removes_the_oldest_files_of_the_instance() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let names = [
            "ax-20261201T000000Z-0000.mcap",
            "ax-20261202T000000Z-0000.mcap",
            "ax-20261203T000000Z-0000.csv",
            "ax-20261204T000000Z-0000.mcap",
        ];
        for n in names {
            std::fs::write(d.join(n), [0u8; 1000]).unwrap();
        }
        std::fs::write(d.join("ax1-20261130T000000Z-0000.mcap"), [0u8; 5000]).unwrap();
        std::fs::write(d.join("notes.txt"), [0u8; 5000]).unwrap();
        let open = d.join("ax-20261205T000000Z-0000.mcap");
        std::fs::write(&open, [0u8; 1000]).unwrap();
        let r = Retention { max_bytes: Some(3000), max_age: None };
        let gone = r.prune(d, "ax", std::slice::from_ref(&open), SystemTime::now());
        let gone: Vec<_> = gone.iter().map(|p| p.file_name().unwrap().to_str().unwrap()).collect();
        assert_eq!(gone, names[..2], "the two oldest: 5000 -> 3000 bytes");
        for keep in [names[2], names[3], "ax1-20261130T000000Z-0000.mcap", "notes.txt"] {
            assert!(d.join(keep).exists(), "{keep}");
        }
        assert!(open.exists());
        let later = SystemTime::now() + Duration::from_secs(3 * 86_400);
        let r = Retention { max_bytes: None, max_age: Some(Duration::from_secs(86_400)) };
        assert_eq!(r.prune(d, "ax", std::slice::from_ref(&open), later).len(), 2);
        assert!(open.exists() && d.join("notes.txt").exists());
        assert!(Retention::default().prune(d, "ax", &[], later).is_empty());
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
