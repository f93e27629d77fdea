//! The real ehsd (sim bus) with the real ehs-logger: the log holds every cycle the daemon ran,
//! its values are the daemon's, and a logger killed with -9 and restarted mid-run disturbs
//! nothing (docs/telemetry.md, "ehs-logger").

mod logger_common;

use std::collections::BTreeSet;
use std::time::Duration;

use ehsd::telemetry::sample::field_index;
use logger_common::*;
use serde_json::Value;

/// One end-to-end run at a time: each is a daemon and one or two loggers at 1 kHz, and two of
/// them side by side on a 2-core host starve a freshly started logger for half a second (seen:
/// 641 samples lost beyond its 1 s of history, receipt latency 0.55 s) — the host's load, not
/// what the test asks about.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

const DAEMON: &str =
    "[bus]\nkind = \"sim\"\n[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n";

/// The daemon's final status: a clean run, or one the host stalled for more than
/// `safety.max_missed_periods` (exit 3, fault `stall`: the host's doing, not the logger's; the
/// log must hold every cycle either way). Any other fault fails.
fn daemon_status(child: std::process::Child) -> Value {
    let o = child.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let st: Value =
        out.lines().last().and_then(|l| serde_json::from_str(l).ok()).unwrap_or(Value::Null);
    let host_stall = o.status.code() == Some(3) && st["fault"] == "stall";
    assert!(
        o.status.code() == Some(0) || host_stall,
        "ehsd: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    st
}

/// max |e_m| over the enabled cycles of a log (what the daemon's `tracking.max_abs_m` covers).
fn max_abs_e_enabled(l: &ehsd::logger::read::LogContents) -> f64 {
    let (e, st) = (field_index("e_m").unwrap(), field_index("state").unwrap());
    l.telemetry
        .iter()
        .filter(|(_, d)| d.values[st] == 2.0)
        .map(|(_, d)| d.values[e].abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_10_s_run_is_logged_cycle_for_cycle_with_the_daemons_values() {
    let _serial = one_at_a_time();
    let setup = Setup::with_daemon("e2e", "flush_ms = 200", DAEMON);
    let logger = setup.start_logger(&[], 0, "mcap");
    let st = daemon_status(setup.start_ehsd(10.0));
    let sum = stop(logger);
    // The log holds every cycle the daemon ran (periods it missed in a host stall are
    // no cycles: `cycle` counts executed cycles, `period` shows the stall).
    let (n, missed) = (st["cycles"].as_u64().unwrap(), st["missed_cycles"].as_u64().unwrap());
    assert_eq!(n + missed, 10_000, "{st}");
    assert_eq!(
        (sum["samples"].as_u64(), sum["queue_dropped"].as_u64()),
        (Some(n), Some(0)),
        "{sum}"
    );
    assert_eq!(sum["lost_samples"].as_u64(), Some(0), "no sample lost: {sum}");
    let files = setup.files("mcap");
    assert_eq!(files.len(), 1);
    let l = read(&files[0]);
    assert!(l.indexed);
    let c = cycles(&l);
    assert_eq!(c.len() as u64, n, "every cycle the daemon ran");
    assert!(c.windows(2).all(|w| w[1] == w[0] + 1) && c[0] == 0 && *c.last().unwrap() == n - 1);
    let pi = ehsd::telemetry::sample::field_index("period").unwrap();
    let periods: Vec<u64> = l.telemetry.iter().map(|(_, d)| d.values[pi] as u64).collect();
    assert_eq!(
        periods.last().unwrap() - periods[0] + 1,
        n + missed,
        "periods span the run, stalls included"
    );
    // The values are the daemon's: its tracking maximum (e while enabled) is the log's.
    let max_e = max_abs_e_enabled(&l);
    let daemon_max = st["tracking"]["max_abs_m"].as_f64().unwrap();
    assert_eq!(max_e, daemon_max, "max |e| while enabled: log {max_e}, daemon {daemon_max}");
    assert!(l.status.len() >= 90, "10 Hz status: {}", l.status.len());
    assert!(l.events_of("gap").is_empty());
}

#[test]
fn kill_9_and_restart_of_the_logger_mid_run_leaves_the_daemon_undisturbed() {
    let _serial = one_at_a_time();
    let setup = Setup::with_daemon("e2ekill", "flush_ms = 100", DAEMON);
    let mut a = setup.start_logger(&[], 0, "mcap");
    let daemon = setup.start_ehsd(6.0);
    std::thread::sleep(Duration::from_secs(2));
    a.kill().unwrap();
    a.wait().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let b = setup.start_logger(&[], 1, "mcap");
    let st = daemon_status(daemon);
    let sum = stop(b);
    let (n, missed) = (st["cycles"].as_u64().unwrap(), st["missed_cycles"].as_u64().unwrap());
    // The daemon ran all its cycles (timer pacing: periods executed + periods missed).
    assert_eq!(n + missed, 6000, "{st}");

    let files = setup.files("mcap");
    assert_eq!(files.len(), 2);
    let (la, lb) = (read(&files[0]), read(&files[1]));
    assert!(!la.indexed && lb.indexed);
    let (ca, cb) = (cycles(&la), cycles(&lb));
    let increasing = |c: &[u64]| c.windows(2).all(|w| w[0] < w[1]);
    assert!(increasing(&ca) && ca[0] == 0, "the killed file is clean up to its last flush");
    let first_b = cb[0];
    assert!(
        increasing(&cb) && *cb.last().unwrap() == n - 1,
        "the new file: every cycle from its first on"
    );
    assert_eq!(sum["first_cycle"].as_u64(), Some(first_b), "{sum}");
    assert_eq!(sum["lost_samples"].as_u64(), Some(0), "{sum} (daemon missed {missed} periods)");
    assert!(first_b > 0, "the second logger started mid-run");
    let fs = lb.events_of("first_sample");
    assert!(fs[0]["detail"].as_str().unwrap().contains("history"), "{fs:?}");
    // Down for about 0.3 s (its last flush, the pause, the start): the 1 s of history the
    // new logger was handed covers it, so the two files hold every cycle.
    let all: BTreeSet<u64> = ca.iter().chain(&cb).copied().collect();
    assert_eq!(
        all.len() as u64,
        n,
        "cycles up to {} and from {first_b}: some recorded by neither logger",
        ca.last().unwrap()
    );
    // And none by both: the new logger continued where the killed one's last flush ended
    // (its resume mark), skipping the history that was recorded already.
    assert_eq!(first_b, ca.last().unwrap() + 1, "the new file starts right after the killed one");
    assert!(sum["stale_samples"].as_u64().unwrap() > 0, "{sum}");
}
