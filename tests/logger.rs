//! ehs-logger end to end against synthetic publishers in this process: every sample arrives
//! bit for bit in an indexed MCAP, gaps become events, a killed logger restarts cleanly,
//! CSV mode, rotation, and bad input is named.

mod logger_common;

use std::process::Command;
use std::time::Duration;

use ehsd::rt::monotonic_now;
use ehsd::telemetry::services::{self, IpcOptions, ServiceNames};
use ehsd::telemetry::{StatusSample, TelemetrySample, FIELDS};
use iceoryx2::port::update_connections::UpdateConnections;
use logger_common::*;

type Publisher =
    iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, TelemetrySample, ()>;

struct Daemonish {
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    publisher: Publisher,
    _svc: services::TelemetryService,
    sent: Vec<TelemetrySample>,
}

impl Daemonish {
    fn new(setup: &Setup) -> Self {
        let o = IpcOptions { root_path: Some(setup.root()) };
        let names = ServiceNames::new(&setup.instance).unwrap();
        let node = services::create_node("fake-ehsd", &o).unwrap();
        let svc = services::telemetry_service(&node, &names).unwrap();
        let publisher = svc.publisher_builder().create().unwrap();
        Self { _node: node, publisher, _svc: svc, sent: Vec::new() }
    }

    /// Publishes `cycles` at about 10 kHz (bursts of 10 per ms: the logger polls every 5 ms
    /// and its buffer holds 2048). Every send must succeed.
    fn publish(&mut self, cycles: impl IntoIterator<Item = u64>) {
        self.publisher.update_connections().unwrap();
        for (k, c) in cycles.into_iter().enumerate() {
            let s = synth(c, monotonic_now());
            self.publisher
                .send_copy(s)
                .expect("the publisher never fails, whatever the logger does");
            self.sent.push(s);
            if k % 10 == 9 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
}

#[test]
fn every_sample_arrives_bit_for_bit_in_an_indexed_mcap() {
    let setup = Setup::new("all", "flush_ms = 100");
    let mut d = Daemonish::new(&setup);
    // 500 before the logger runs: handed over as history at connect.
    d.publish(0..500);
    let status_node =
        services::create_node("fake-status", &IpcOptions { root_path: Some(setup.root()) })
            .unwrap();
    let st_svc =
        services::status_service(&status_node, &ServiceNames::new(&setup.instance).unwrap())
            .unwrap();
    let st_pub = st_svc.publisher_builder().create().unwrap();

    let logger = setup.start_logger(&[], 0, "mcap");
    d.publish(500..3000);
    st_pub.update_connections().unwrap();
    for k in 0..3u64 {
        st_pub
            .send_copy(StatusSample {
                cycle: 1000 * k,
                overruns: k,
                time_ns: monotonic_now(),
                ..Default::default()
            })
            .unwrap();
    }
    let sum = stop(logger);
    assert_eq!(
        (sum["samples"].as_u64(), sum["history_samples"].as_u64()),
        (Some(3000), Some(500)),
        "{sum}"
    );
    assert_eq!(
        (sum["gaps"].as_u64(), sum["lost_samples"].as_u64(), sum["queue_dropped"].as_u64()),
        (Some(0), Some(0), Some(0))
    );
    assert_eq!(sum["exit_reason"], "signal");
    assert!(sum["receipt_latency"]["count"].as_u64().unwrap() >= 2500, "live samples timed: {sum}");

    let files = setup.files("mcap");
    assert_eq!(files.len(), 1);
    let name = files[0].file_name().unwrap().to_str().unwrap().to_owned();
    assert!(
        name.starts_with(&format!("{}-", setup.instance)) && name.ends_with("-0000.mcap"),
        "{name}"
    );
    assert_eq!(sum["files"][0].as_str(), files[0].to_str());
    let log = read(&files[0]);
    assert!(log.indexed, "summary and chunk index written on SIGTERM");
    assert!(log.truncated.is_none());
    assert_eq!(cycles(&log), (0..3000).collect::<Vec<_>>());
    for ((t, dec), s) in log.telemetry.iter().zip(&d.sent) {
        assert!(dec.matches(s), "cycle {} differs", s.cycle);
        assert_eq!(*t, s.time_ns, "log_time is the sample's time_ns");
    }
    assert_eq!(log.status.len(), 3);
    assert_eq!(log.status[2]["overruns"], 2);
    let kinds: Vec<&str> = log.events.iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["start", "first_sample", "stop"]);
    assert_eq!(log.events[1]["cycle"], 0);
    assert!(log.events[1]["detail"].as_str().unwrap().contains("history"));
    let total = (log.telemetry.len() + log.status.len() + log.events.len()) as u64;
    assert_eq!(log.summary_messages, Some(total), "statistics count every message");
}

#[test]
fn a_jump_in_the_cycle_counter_is_one_gap_event_with_the_lost_count() {
    let setup = Setup::new("gap", "");
    let mut d = Daemonish::new(&setup);
    let logger = setup.start_logger(&[], 0, "mcap");
    // Cycles 0 to 100, then 150 to 199: 101..=149 (49 samples) never published.
    d.publish((0..=100).chain(150..200));
    let sum = stop(logger);
    assert_eq!(
        (sum["samples"].as_u64(), sum["gaps"].as_u64(), sum["lost_samples"].as_u64()),
        (Some(151), Some(1), Some(49)),
        "{sum}"
    );
    let log = read(&setup.files("mcap")[0]);
    let gaps = log.events_of("gap");
    assert_eq!(gaps.len(), 1);
    assert_eq!(
        (gaps[0]["after_cycle"].as_u64(), gaps[0]["cycle"].as_u64(), gaps[0]["lost"].as_u64()),
        (Some(100), Some(150), Some(49))
    );
    // The event sits in time order: at the sample after the gap.
    let t150 = log.telemetry.iter().find(|(_, s)| s.cycle == 150).unwrap().0;
    assert_eq!(gaps[0]["time_ns"].as_u64(), Some(t150));
    // --check recomputes the same from the cycle sequence.
    let o = Command::new(LOGGER).arg("--check").arg(&setup.files("mcap")[0]).output().unwrap();
    assert_eq!(o.status.code(), Some(0));
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (
            c["samples"].as_u64(),
            c["gaps"].as_u64(),
            c["lost_samples"].as_u64(),
            c["gap_events_lost"].as_u64()
        ),
        (Some(151), Some(1), Some(49), Some(49)),
        "{c}"
    );
    assert_eq!(
        (c["first_cycle"].as_u64(), c["last_cycle"].as_u64(), c["indexed"].as_bool()),
        (Some(0), Some(199), Some(true))
    );
    let o = Command::new(LOGGER).args(["--check", "/nonexistent.mcap"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.mcap"));

    // Anything that is not a whole, undamaged log fails with the file and the reason.
    let good = std::fs::read(&setup.files("mcap")[0]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x10;
    let noise: Vec<u8> =
        (0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    for (name, bytes, why) in [
        ("empty.mcap", &[][..], "empty file"),
        ("noise.mcap", &noise[..], "not an MCAP file"),
        ("flipped.mcap", &flipped[..], "damaged"),
        ("cut.mcap", &good[..good.len() - 100], "truncated"),
    ] {
        let f = dir.path().join(name);
        std::fs::write(&f, bytes).unwrap();
        let o = Command::new(LOGGER).arg("--check").arg(&f).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{name}: {err}");
        assert!(err.contains(name) && err.contains(why), "{name}: {err}");
        assert!(o.stdout.is_empty(), "{name}: no JSON line for an invalid file");
    }
}

#[test]
fn a_restarted_daemon_is_a_new_run_not_a_gap() {
    let setup = Setup::new("rerun", "");
    let mut d = Daemonish::new(&setup);
    let logger = setup.start_logger(&[], 0, "mcap");
    d.publish(0..300);
    d.publish(0..200);
    let sum = stop(logger);
    assert_eq!(
        (sum["samples"].as_u64(), sum["gaps"].as_u64(), sum["restarts"].as_u64()),
        (Some(500), Some(0), Some(1)),
        "{sum}"
    );
    let log = read(&setup.files("mcap")[0]);
    let r = log.events_of("restart");
    assert_eq!(
        (r.len(), r[0]["after_cycle"].as_u64(), r[0]["cycle"].as_u64(), r[0]["lost"].as_u64()),
        (1, Some(299), Some(0), Some(0))
    );
}

#[test]
fn kill_9_and_restart_of_the_logger_never_disturbs_the_publisher() {
    let setup = Setup::new("kill", "flush_ms = 50");
    let mut d = Daemonish::new(&setup);
    let mut a = setup.start_logger(&[], 0, "mcap");
    d.publish(0..2000);
    std::thread::sleep(Duration::from_millis(200)); // flushed at least twice since
    a.kill().unwrap();
    a.wait().unwrap();
    // Down for 1500 cycles: more than the 1000 the history hands the next logger.
    d.publish(2000..3500);
    let b = setup.start_logger(&[], 1, "mcap");
    d.publish(3500..5000);
    let sum = stop(b);

    let files = setup.files("mcap");
    assert_eq!(files.len(), 2, "{files:?}");
    // The killed logger's file has no index but reads up to its last flush.
    let la = read(&files[0]);
    assert!(!la.indexed);
    let ca = cycles(&la);
    assert!(ca.len() >= 1000, "a killed logger keeps what it flushed: {} samples", ca.len());
    assert_eq!(ca, (0..ca.len() as u64).collect::<Vec<_>>());
    // --check refuses it (not closed); --partial takes it, as not complete.
    let o = Command::new(LOGGER).arg("--check").arg(&files[0]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--partial"));
    let o = Command::new(LOGGER).args(["--partial", "--check"]).arg(&files[0]).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (c["complete"].as_bool(), c["samples"].as_u64()),
        (Some(false), Some(ca.len() as u64))
    );
    // The new one starts with the oldest sample of the history (3500 - 1000) and has every
    // cycle from there on.
    let lb = read(&files[1]);
    assert!(lb.indexed);
    assert_eq!(cycles(&lb), (2500..5000).collect::<Vec<_>>());
    let first = &lb.events_of("first_sample")[0];
    assert_eq!(first["cycle"], 2500);
    assert!(first["detail"].as_str().unwrap().contains("continues"), "{first}");
    // Where no recorder was up (and the history could not cover it): what neither file has,
    // and the new file says so, from where the killed logger's last flush ended.
    let missing = 2500 - ca.len() as u64;
    assert!(missing > 0 && missing <= 1500, "{missing}");
    let gaps = lb.events_of("gap");
    assert_eq!(gaps.len(), 1, "{gaps:?}");
    assert_eq!(
        (gaps[0]["after_cycle"].as_u64(), gaps[0]["lost"].as_u64()),
        (ca.last().copied(), Some(missing))
    );
    assert!(gaps[0]["detail"].as_str().unwrap().contains("no logger was recording"), "{}", gaps[0]);
    assert_eq!(
        (sum["first_cycle"].as_u64(), sum["gaps"].as_u64(), sum["lost_samples"].as_u64()),
        (Some(2500), Some(1), Some(missing)),
        "{sum}"
    );
    for (dec, s) in lb.telemetry.iter().map(|(_, x)| x).zip(&d.sent[2500..]) {
        assert!(dec.matches(s));
    }
}

#[test]
fn csv_mode_writes_the_header_and_a_row_per_sample() {
    let setup = Setup::new("csv", "csv_fields = [\"cycle\", \"e_m\", \"u_raw_v\", \"flags\"]");
    let mut d = Daemonish::new(&setup);
    let logger = setup.start_logger(&["--format", "csv"], 0, "csv");
    d.publish(0..700);
    let sum = stop(logger);
    assert_eq!(sum["samples"], 700);
    assert!(setup.files("mcap").is_empty());
    let csvs = setup.files("csv");
    let (data, events): (Vec<_>, Vec<_>) =
        csvs.iter().partition(|p| !p.to_str().unwrap().ends_with(".events.csv"));
    let text = std::fs::read_to_string(data[0]).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("cycle,e_m,u_raw_v,flags"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 700);
    for (r, s) in rows.iter().zip(&d.sent) {
        assert_eq!(r[0].parse::<u64>().unwrap(), s.cycle);
        assert_eq!(r[1].parse::<f64>().unwrap().to_bits(), s.e_m.to_bits());
        assert_eq!(r[2].parse::<f64>().unwrap().to_bits(), s.u_raw_v.to_bits());
        assert_eq!(r[3].parse::<u8>().unwrap(), s.flags);
    }
    let ev = std::fs::read_to_string(events[0]).unwrap();
    let kinds: Vec<&str> = ev.lines().skip(1).map(|l| l.split(',').nth(1).unwrap()).collect();
    assert_eq!(kinds, ["start", "first_sample", "stop"], "{ev}");
    // All fields by default: the header is FIELDS.
    let setup2 = Setup::new("csvall", "");
    let l2 = setup2.start_logger(&["--format", "both"], 0, "mcap");
    sigterm(&l2);
    assert_eq!(finish(l2).0, 0);
    let p = setup2
        .files("csv")
        .into_iter()
        .find(|p| !p.to_str().unwrap().ends_with(".events.csv"))
        .unwrap();
    let header = std::fs::read_to_string(&p).unwrap().lines().next().unwrap().to_owned();
    assert_eq!(header, FIELDS.iter().map(|f| f.name).collect::<Vec<_>>().join(","));
    assert_eq!(p.file_stem(), setup2.files("mcap")[0].file_stem(), "both formats share the stem");
}

#[test]
fn rotation_by_time_closes_each_file_with_its_index_and_loses_nothing() {
    let setup = Setup::new("rot", "rotate_s = 0.4\nflush_ms = 50");
    let mut d = Daemonish::new(&setup);
    let logger = setup.start_logger(&[], 0, "mcap");
    for k in 0..12 {
        d.publish(k * 100..(k + 1) * 100);
        std::thread::sleep(Duration::from_millis(90));
    }
    sigterm(&logger);
    let (code, sum, _) = finish(logger);
    assert_eq!(code, 0);
    let files = setup.files("mcap");
    assert!(files.len() >= 2, "{files:?}");
    assert_eq!(sum["files"].as_array().unwrap().len(), files.len());
    let mut all = Vec::new();
    for (k, f) in files.iter().enumerate() {
        let l = read(f);
        assert!(l.indexed, "{} closed with its index", f.display());
        assert!(f.to_str().unwrap().ends_with(&format!("-{k:04}.mcap")));
        let starts = l.events_of("start");
        if k > 0 {
            assert!(
                starts[0]["detail"].as_str().unwrap().contains("continues from"),
                "{:?}",
                starts
            );
        }
        assert_eq!(l.events.last().unwrap()["kind"], "stop");
        all.extend(cycles(&l));
    }
    assert_eq!(all, (0..1200).collect::<Vec<_>>());
}

#[test]
fn bad_input_is_named() {
    let setup = Setup::new("bad", "csv_fields = [\"e_mm\"]");
    let o = Command::new(LOGGER).arg("--config").arg(&setup.config).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("logger.csv_fields") && e.contains("e_mm"), "{e}");

    let o = Command::new(LOGGER).args(["--format", "xml"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected mcap, csv or both"));

    let o = Command::new(LOGGER).args(["--instance", "a/b", "--duration", "1"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--instance \"a/b\""));

    let setup = Setup::new("bad2", "poll_ms = 5000");
    let o = Command::new(LOGGER).arg("--config").arg(&setup.config).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(2) && e.contains("logger.poll_ms") && e.contains("ehsd.toml"),
        "{e}"
    );
}

#[test]
fn duration_stops_the_logger_by_itself() {
    let setup = Setup::new("dur", "");
    let logger = setup.start_logger(&["--duration", "0.3"], 0, "mcap");
    let (code, sum, _) = finish(logger);
    assert_eq!((code, sum["exit_reason"].as_str()), (0, Some("duration")));
    assert!(read(&setup.files("mcap")[0]).indexed);
}

/// A tmpfs of `kib` KiB at a fresh folder, unmounted when dropped (needs root).
struct SmallDisk(tempfile::TempDir);

impl SmallDisk {
    fn mount(kib: u64) -> Option<Self> {
        let d = tempfile::tempdir().unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(d.path())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self(d))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.0.path()).status();
    }
}

#[test]
fn on_a_full_disk_the_resume_mark_is_what_the_file_holds() {
    use ehsd::logger::recorder::Recorder;
    use ehsd::logger::{resume, LoggerConfig};
    let mut failures = Vec::new();
    // Several sizes, so that the disk fills during a commit and while writing the mark.
    for kib in [64, 80, 96, 112, 128, 144, 160, 176] {
        let Some(disk) = SmallDisk::mount(kib) else {
            eprintln!("skipped: cannot mount a tmpfs (needs root)");
            return;
        };
        let cfg = LoggerConfig {
            dir: disk.0.path().to_path_buf(),
            compress: false,
            ..LoggerConfig::default()
        };
        let mut r = Recorder::open(&cfg, "full", 0).unwrap();
        let mut err = None;
        for c in 0..100_000u64 {
            let s = synth(c, 1_000_000 * (c + 1));
            if let Err(e) =
                r.telemetry(&s, false).and_then(|()| if c % 25 == 24 { r.tick(c) } else { Ok(()) })
            {
                err = Some(e);
                break;
            }
        }
        let e = err.expect("the disk fills");
        drop(r); // the logger exits on the error
        let files = std::fs::read_dir(disk.0.path())
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect::<Vec<_>>();
        assert_eq!(files.len(), 1, "{files:?}");
        let bytes = std::fs::read(&files[0]).unwrap();
        let held = ehsd::logger::read::validate(&bytes, true)
            .unwrap_or_else(|v| panic!("{kib} KiB: the file ends in half a record: {v} ({e})"));
        let last = held.telemetry.last().map(|t| t.1.cycle);
        let mark = resume::read(disk.0.path(), "full").map(|p| p.cycle);
        eprintln!("{kib} KiB: {e}; mark {mark:?}, file {last:?}");
        if mark != last {
            failures.push(format!("{kib} KiB ({e}): mark {mark:?}, file {last:?}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
