//! Where the previous recording of an instance ended, so that a logger restarted after more
//! than the service history (1 s) counts the outage as a gap instead of leaving a silent hole
//! between two files.
//!
//! The files only grow at a commit (`mcap_writer`, `csv_writer`: bytes are staged in memory
//! until then). Just before each commit the recorder replaces `<dir>/.<instance>.last.json`
//! (write, then rename) with two points: the last cycle the commit puts on disk and the file's
//! length after it, and the point of the commit before. A reader compares the file's length
//! on disk: at least the new length, the new point; else at least the old one, the old point;
//! else (the file was cut or removed) no resume. So the mark resolves to what the file holds
//! whether a `kill -9` or a full disk comes before, during or after a commit: if the mark
//! cannot be written nothing is committed, and a commit that fails halfway is cut back to
//! the length before it.
//!
//! The next logger reads it and, if its first sample comes from the same daemon run,
//! continues the cycle sequence from there: the history it was handed that the previous
//! logger already wrote is skipped, and the cycles no logger saw are a gap event.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The end of a recording: the last cycle in `file` once that file is `bytes` long.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Point {
    /// The last cycle recorded, and its `time_ns` (CLOCK_MONOTONIC).
    pub cycle: u64,
    pub time_ns: u64,
    /// The file it was recorded in (for the event's text; its name is looked up in `dir`).
    pub file: String,
    /// The file's length with that cycle in it.
    pub bytes: u64,
}

impl Point {
    /// Whether a sample (`cycle`, `time_ns`) belongs to the daemon run this point ended in:
    /// both later (the run went on), or both not later (history the point already covers). A
    /// cycle that went back while the time went on is a restarted daemon: a new run, not
    /// resumed. (The sample has no run id: a daemon that restarted while no logger ran, and
    /// got further than the old run's last recorded cycle, reads as one gap.)
    pub fn same_run(&self, cycle: u64, time_ns: u64) -> bool {
        (cycle > self.cycle && time_ns > self.time_ns)
            || (cycle <= self.cycle && time_ns <= self.time_ns)
    }

    /// The point holds if its file in `dir` is at least `bytes` long.
    fn on_disk(&self, dir: &Path) -> bool {
        let Some(name) = Path::new(&self.file).file_name() else { return false };
        std::fs::metadata(dir.join(name)).is_ok_and(|m| m.len() >= self.bytes)
    }
}

/// The mark file: the point of the commit under way (or done) and of the one before.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mark {
    /// `/proc/sys/kernel/random/boot_id`: CLOCK_MONOTONIC starts again at every boot.
    pub boot_id: String,
    pub last: Point,
    /// What the files held before that commit (none: nothing recorded before it).
    pub before: Option<Point>,
}

impl Mark {
    /// The point the files in `dir` hold (see the module doc).
    pub fn resolve(&self, dir: &Path) -> Option<Point> {
        [Some(&self.last), self.before.as_ref()]
            .into_iter()
            .flatten()
            .find(|p| p.on_disk(dir))
            .cloned()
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

/// Where the previous logger of `instance` in `dir` ended, if its mark is from this boot and
/// its files hold it. A missing or unreadable mark means a fresh start.
pub fn read(dir: &Path, instance: &str) -> Option<Point> {
    let text = std::fs::read_to_string(path(dir, instance)).ok()?;
    let m: Mark = serde_json::from_str(&text).ok()?;
    if Some(&m.boot_id) != boot_id().as_ref() {
        return None;
    }
    m.resolve(dir)
}

/// Replaces the mark (a new file renamed over the old one: never half written).
pub fn write(dir: &Path, instance: &str, m: &Mark) -> Result<(), String> {
    let p = path(dir, instance);
    let tmp = p.with_extension("json.tmp");
    let text = serde_json::to_string(m).expect("a mark serialises");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, &p))
        .map_err(|e| format!("resume mark {}: {e}", p.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(cycle: u64, file: &str, bytes: u64) -> Point {
        Point { cycle, time_ns: 2_000_000 * cycle, file: file.into(), bytes }
    }

    fn mark() -> Mark {
        Mark { boot_id: boot_id().unwrap(), last: point(1000, "a.mcap", 0), before: None }
    }

    #[test]
    fn same_run_is_forward_in_both_or_in_neither() {
        let m = Point { time_ns: 2_000_000_000, ..point(1000, "a.mcap", 0) };
        assert!(m.same_run(3000, 4_000_000_000), "the run went on");
        assert!(m.same_run(1000, 2_000_000_000), "the last recorded sample itself");
        assert!(m.same_run(400, 1_400_000_000), "history already recorded");
        assert!(!m.same_run(400, 5_000_000_000), "cycle back, time on: a restarted daemon");
        assert!(!m.same_run(1001, 1_000_000_000), "cycle on, time back: another boot's clock");
    }

    #[test]
    fn round_trip_and_only_from_this_boot() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.mcap"), "").unwrap();
        assert_eq!(read(dir.path(), "x"), None, "no mark: fresh start");
        write(dir.path(), "x", &mark()).unwrap();
        assert_eq!(read(dir.path(), "x"), Some(mark().last));
        assert_eq!(read(dir.path(), "y"), None, "per instance");
        let other = Mark { boot_id: "another-boot".into(), ..mark() };
        write(dir.path(), "x", &other).unwrap();
        assert_eq!(read(dir.path(), "x"), None, "a mark from before a reboot is not resumed");
        std::fs::write(path(dir.path(), "x"), "{garbled").unwrap();
        assert_eq!(read(dir.path(), "x"), None);
    }

    #[test]
    fn the_mark_resolves_to_what_the_file_holds() {
        let dir = tempfile::tempdir().unwrap();
        let m = Mark {
            boot_id: boot_id().unwrap(),
            last: point(1500, "/elsewhere/a.mcap", 3000),
            before: Some(point(1000, "a.mcap", 2000)),
        };
        let at = |len: usize| {
            std::fs::write(dir.path().join("a.mcap"), vec![0u8; len]).unwrap();
            m.resolve(dir.path()).map(|p| p.cycle)
        };
        assert_eq!(at(3000), Some(1500), "committed");
        assert_eq!(at(3100), Some(1500), "and more that holds no telemetry (stop, summary)");
        assert_eq!(at(2000), Some(1000), "killed before the commit");
        assert_eq!(at(2500), Some(1000), "a commit cut short");
        assert_eq!(at(100), None, "the file was cut: not resumed");
        std::fs::remove_file(dir.path().join("a.mcap")).unwrap();
        assert_eq!(m.resolve(dir.path()), None, "the file is gone");
        let rotated = Mark { before: Some(point(1000, "old.mcap", 2000)), ..m };
        std::fs::write(dir.path().join("old.mcap"), vec![0u8; 2500]).unwrap();
        std::fs::write(dir.path().join("a.mcap"), "").unwrap();
        assert_eq!(
            rotated.resolve(dir.path()).map(|p| p.cycle),
            Some(1000),
            "the new file's first commit did not happen: the old file's end"
        );
    }
}
