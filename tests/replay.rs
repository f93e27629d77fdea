//! `ehs-sim replay` (issue 11 item 1): the real ehsd on the sim bus, logged by the real
//! ehs-logger and stalled from outside (SIGSTOP/SIGCONT, as a host stall does), is replayed
//! offline through the daemon's own cycle, every logged valve command bit for bit; and a log
//! whose command was changed reports the first differing cycle with both values.

mod logger_common;

use std::process::{Command, Stdio};
use std::time::Duration;

use ehsd::config::AxisConfig;
use ehsd::replay::{logged_cycles, replay, Outcome};
use ehsd::telemetry::sample::field_index;
use logger_common::*;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

const EHSD: &str = env!("CARGO_BIN_EXE_ehsd");
const EHS_SIM: &str = env!("CARGO_BIN_EXE_ehs-sim");
const DAEMON: &str =
    "[bus]\nkind = \"sim\"\n[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n";

/// Runs ehsd for `secs` with the logger recording, SIGSTOPs the daemon for 2–9 ms in trains
/// of one to five stalls every 250 ms, and returns the setup (the log is in it) and the
/// daemon's exit code.
fn stalled_run(tag: &str, secs: f64) -> (Setup, i32) {
    let setup = Setup::with_daemon(tag, "flush_ms = 200", DAEMON);
    let logger = setup.start_logger(&[], 0, "mcap");
    let mut d = Command::new(EHSD)
        .arg("--config")
        .arg(&setup.config)
        .args(["--duration", &secs.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ehsd starts");
    let pid = Pid::from_raw(d.id() as i32);
    std::thread::sleep(Duration::from_millis(1500));
    let mut n = 0u64;
    while d.try_wait().unwrap().is_none() && n < (secs as u64 - 2) * 4 {
        for k in 0..1 + n % 5 {
            if kill(pid, Signal::SIGSTOP).is_err() {
                break;
            }
            std::thread::sleep(Duration::from_micros(2000 + 1700 * ((n + k) % 5)));
            let _ = kill(pid, Signal::SIGCONT);
            std::thread::sleep(Duration::from_micros(1500));
        }
        n += 1;
        std::thread::sleep(Duration::from_millis(250));
    }
    let o = d.wait_with_output().unwrap();
    stop(logger);
    let code = o.status.code().unwrap_or(-1);
    assert!(code == 0 || code == 3, "ehsd exit {code}: {}", String::from_utf8_lossy(&o.stderr));
    (setup, code)
}

#[test]
fn a_run_with_injected_stalls_replays_identically_and_a_changed_command_is_found() {
    let (setup, _) = stalled_run("replay", 6.0);
    let files = setup.files("mcap");
    assert_eq!(files.len(), 1);
    let log = read(&files[0]);
    let cycles = logged_cycles(&log).expect("a whole log from cycle 0");
    // The stalls happened: the pacer's periods jumped, some by several periods in a row.
    let jumps: Vec<u64> = cycles.windows(2).map(|w| w[1].period - w[0].period).collect();
    let missed: u64 = jumps.iter().map(|j| j - 1).sum();
    assert!(jumps.iter().filter(|&&j| j >= 3).count() >= 5, "too few stalls: {missed} missed");
    let enabled = cycles.iter().filter(|c| c.state == 2).count();
    assert!(enabled > 3000, "{enabled} enabled cycles");

    // The CLI: every logged command reproduced.
    let o = Command::new(EHS_SIM)
        .arg("replay")
        .arg(&files[0])
        .arg("--config")
        .arg(&setup.config)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{out}{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        out.trim(),
        format!("replay: {} cycles, identical", cycles.len()),
        "{missed} missed"
    );

    // One command changed in the last bit, in the middle of the run: that cycle is reported.
    let cfg = AxisConfig::from_file(&setup.config).unwrap();
    let mut tampered = log;
    let (u, at) = (field_index("u_v").unwrap(), cycles.len() / 2);
    let v = &mut tampered.telemetry[at].1.values[u];
    let logged = f64::from_bits(v.to_bits() ^ 1);
    *v = logged;
    let t = logged_cycles(&tampered).unwrap();
    match replay(&cfg, &t).unwrap() {
        Outcome::Differs { at: d, replayed, cycles_identical } => {
            assert_eq!((d.cycle, cycles_identical), (at as u64, at as u64));
            assert_eq!(d.u_v.to_bits(), logged.to_bits());
            assert_eq!(replayed.u_v.to_bits(), cycles[at].u_v.to_bits());
            let line = replay(&cfg, &t).unwrap().line();
            assert!(line.starts_with(&format!("replay: cycle {at} ")), "{line}");
        }
        other => panic!("tampered log replayed as {other:?}"),
    }
}

#[test]
fn replay_refuses_a_config_other_than_the_one_that_ran() {
    let (setup, _) = stalled_run("replaycfg", 3.0);
    let files = setup.files("mcap");
    let other = setup.dir.path().join("other.toml");
    let text = std::fs::read_to_string(&setup.config).unwrap();
    std::fs::write(&other, format!("{text}\n# edited\n")).unwrap();
    let o = Command::new(EHS_SIM)
        .arg("replay")
        .arg(&files[0])
        .arg("--config")
        .arg(&other)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("config_hash"), "{err}");
}
