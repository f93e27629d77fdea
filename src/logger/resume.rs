//! Where the previous recording of an instance ended, so that a logger restarted after more
//! than the service history (1 s) counts the outage as a gap instead of leaving a silent hole
//! between two files.
//!
//! After every flush the recorder replaces `<dir>/.<instance>.last.json` (write, then rename)
//! with the last cycle it handed to the kernel. A logger killed with -9 leaves the file at its
//! last flush, which is also where its MCAP file ends. The next logger reads it and, if its
//! first sample comes from the same daemon run, continues the cycle sequence from there: the
//! history it was handed that the previous logger already wrote is skipped, and the cycles no
//! logger saw are a gap event.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The end of a recording.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mark {
    /// `/proc/sys/kernel/random/boot_id`: CLOCK_MONOTONIC starts again at every boot.
    pub boot_id: String,
    /// The last cycle recorded, and its `time_ns` (CLOCK_MONOTONIC).
    pub cycle: u64,
    pub time_ns: u64,
    /// The file it was recorded in (for the event's text).
    pub file: String,
}

impl Mark {
    /// Whether a sample (`cycle`, `time_ns`) belongs to the daemon run this mark ended in: both
    /// later (the run went on), or both not later (history the mark already covers). A cycle
    /// that went back while the time went on is a restarted daemon: a new run, not resumed.
    /// (The sample has no run id: a daemon that restarted while no logger ran, and got further
    /// than the old run's last recorded cycle, reads as one gap.)
    pub fn same_run(&self, cycle: u64, time_ns: u64) -> bool {
        (cycle > self.cycle && time_ns > self.time_ns)
            || (cycle <= self.cycle && time_ns <= self.time_ns)
    }
}

/// This boot's id, if the kernel tells it.
pub fn boot_id() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id").ok().map(|s| s.trim().to_string())
}

/// `<dir>/.<instance>.last.json`.
pub fn path(dir: &Path, instance: &str) -> PathBuf {
    dir.join(format!(".{instance}.last.json"))
}

/// The mark a previous logger of `instance` left in `dir`, if it is from this boot.
/// A missing or unreadable mark means a fresh start.
pub fn read(dir: &Path, instance: &str) -> Option<Mark> {
    let text = std::fs::read_to_string(path(dir, instance)).ok()?;
    let m: Mark = serde_json::from_str(&text).ok()?;
    (Some(&m.boot_id) == boot_id().as_ref()).then_some(m)
}

/// Replaces the mark (a new file renamed over the old one: never half written).
pub fn write(dir: &Path, instance: &str, m: &Mark) -> Result<(), String> {
    let p = path(dir, instance);
    let tmp = p.with_extension("json.tmp");
    let text = serde_json::to_string(m).expect("a mark serialises");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, &p))
        .map_err(|e| format!("{}: {e}", p.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mark() -> Mark {
        Mark {
            boot_id: boot_id().unwrap(),
            cycle: 1000,
            time_ns: 2_000_000_000,
            file: "a.mcap".into(),
        }
    }

    #[test]
    fn same_run_is_forward_in_both_or_in_neither() {
        let m = mark();
        assert!(m.same_run(3000, 4_000_000_000), "the run went on");
        assert!(m.same_run(1000, 2_000_000_000), "the last recorded sample itself");
        assert!(m.same_run(400, 1_400_000_000), "history already recorded");
        assert!(!m.same_run(400, 5_000_000_000), "cycle back, time on: a restarted daemon");
        assert!(!m.same_run(1001, 1_000_000_000), "cycle on, time back: another boot's clock");
    }

    #[test]
    fn round_trip_and_only_from_this_boot() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read(dir.path(), "x"), None, "no mark: fresh start");
        write(dir.path(), "x", &mark()).unwrap();
        assert_eq!(read(dir.path(), "x"), Some(mark()));
        assert_eq!(read(dir.path(), "y"), None, "per instance");
        let other = Mark { boot_id: "another-boot".into(), ..mark() };
        write(dir.path(), "x", &other).unwrap();
        assert_eq!(read(dir.path(), "x"), None, "a mark from before a reboot is not resumed");
        std::fs::write(path(dir.path(), "x"), "{garbled").unwrap();
        assert_eq!(read(dir.path(), "x"), None);
    }
}
