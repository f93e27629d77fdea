//! Issue 4's whole picture on the host: the real ehsd (simulation bus) with ehs-logger,
//! ehs-supervisor and an ehs-tap beside it for 10 s. The log holds every cycle the daemon ran
//! without a gap and reopens with the MCAP reader, its values are the daemon's, the tap saw
//! consecutive cycles, and the supervisor (whose limits the run respects) tripped nothing but,
//! on a busy host, the overrun rate the daemon itself counted.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn bin(name: &str) -> Command {
    let path = match name {
        "ehsd" => env!("CARGO_BIN_EXE_ehsd"),
        "ehs-logger" => env!("CARGO_BIN_EXE_ehs-logger"),
        "ehs-supervisor" => env!("CARGO_BIN_EXE_ehs-supervisor"),
        "ehs-tap" => env!("CARGO_BIN_EXE_ehs-tap"),
        _ => unreachable!(),
    };
    Command::new(path)
}

fn spawn(mut c: Command) -> Child {
    c.stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap()
}

fn term(c: &Child) {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(c.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
}

/// The last JSON line of a process that exited 0 (or 3 with the daemon's `stall` fault: see
/// the daemon's checks below).
fn last_json(c: Child) -> Value {
    let out = c.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON line in {text}"));
    let v: Value = serde_json::from_str(line).unwrap();
    assert!(
        out.status.success() || (out.status.code() == Some(3) && v["fault"] == "stall"),
        "exit {:?}: {v}",
        out.status
    );
    v
}

#[test]
fn ehsd_logger_supervisor_and_tap_for_10_s() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("iox2");
    let cfg = dir.path().join("ehsd.toml");
    std::fs::write(
        &cfg,
        format!(
            "[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n[telemetry]\ninstance = \"rig{}\"\nroot_path = \"{}\"\n",
            std::process::id() % 100_000,
            root.display()
        ),
    )
    .unwrap();
    let c = cfg.to_str().unwrap();
    let logs = dir.path().join("logs");
    let logger = spawn({
        let mut b = bin("ehs-logger");
        b.args(["--config", c, "--dir", logs.to_str().unwrap()]);
        b
    });
    let supervisor = spawn({
        let mut b = bin("ehs-supervisor");
        b.args(["--config", c]);
        b
    });
    let mut tap = spawn({
        let mut b = bin("ehs-tap");
        b.args(["--config", c, "--csv", "--history", "0", "--fields", "cycle,state"]);
        b
    });
    // Read the tap's rows as they come (a full pipe would hold the tap back).
    let tap_out = BufReader::new(tap.stdout.take().unwrap());
    let reader = std::thread::spawn(move || {
        tap_out
            .lines()
            .map_while(Result::ok)
            .skip(1)
            .filter_map(|l| l.split(',').next().and_then(|v| v.parse::<u64>().ok()))
            .collect::<Vec<u64>>()
    });
    let daemon = spawn({
        let mut b = bin("ehsd");
        b.args(["--config", c, "--duration", "10"]);
        b
    });
    let t0 = Instant::now();
    let st = last_json(daemon);
    assert!(t0.elapsed() < Duration::from_secs(30));
    term(&supervisor);
    std::thread::sleep(Duration::from_millis(300));
    term(&logger);
    let sup = last_json(supervisor);
    let log = last_json(logger);
    term(&tap);
    let _ = tap.wait();
    let rows = reader.join().unwrap();

    // The daemon: a clean run, every period ran or was counted missed.
    let n = st["cycles"].as_u64().unwrap();
    assert_eq!(n + st["missed_cycles"].as_u64().unwrap(), 10_000, "{st}");
    // Clean, or stalled by the host beyond safety.max_missed_periods (the daemon's own `stall`
    // fault); the recording, the tap and the supervisor are checked the same either way.
    assert!(st["fault"].is_null() || st["fault"] == "stall", "{st}");
    assert_eq!(st["telemetry"]["ring_full"], 0);
    // The logger: every cycle, no gap.
    assert_eq!(
        (log["samples"].as_u64(), log["gaps"].as_u64(), log["lost_samples"].as_u64()),
        (Some(n), Some(0), Some(0)),
        "{log}"
    );
    // Reopened with the MCAP reader: indexed, cycles 0..n, and the daemon's tracking maximum.
    let files: Vec<_> = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let l = ehsd::logger::read::read_mcap(&files[0]).unwrap();
    assert!(l.indexed);
    let cycles: Vec<u64> = l.telemetry.iter().map(|(_, d)| d.cycle).collect();
    assert_eq!(cycles, (0..n).collect::<Vec<_>>());
    let (ei, si) = (
        ehsd::telemetry::sample::field_index("e_m").unwrap(),
        ehsd::telemetry::sample::field_index("state").unwrap(),
    );
    let max_e = l
        .telemetry
        .iter()
        .filter(|(_, d)| d.values[si] == 2.0)
        .map(|(_, d)| d.values[ei].abs())
        .fold(0.0, f64::max);
    assert_eq!(max_e, st["tracking"]["max_abs_m"].as_f64().unwrap());
    // The tap: consecutive cycles, ending at the daemon's last.
    assert!(rows.len() > 5000, "tap rows {}", rows.len());
    assert!(rows.windows(2).all(|w| w[1] == w[0] + 1), "tap cycles consecutive");
    assert_eq!(*rows.last().unwrap(), n - 1);
    // The supervisor watched and found nothing to act on, except overruns: this run is
    // best-effort on a shared host (SCHED_OTHER when not root, other jobs beside it), so a burst
    // of overruns is the host's, not the daemon's. An overrun-rate trip must then be one the
    // daemon's own count allows (more than the default 20 per 1 s window).
    let trips = sup["trips"].as_object().unwrap();
    let others: u64 =
        trips.iter().filter(|(k, _)| *k != "overrun_rate").map(|(_, v)| v.as_u64().unwrap()).sum();
    assert_eq!(others, 0, "{sup}");
    if trips["overrun_rate"].as_u64().unwrap() > 0 {
        assert!(
            st["overruns"].as_u64().unwrap() > 20,
            "overrun trip without the overruns: {sup} {st}"
        );
    }
}
