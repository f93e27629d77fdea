//! `ehs-sim replay` (issue 11 item 1): the real ehsd on the sim bus, logged by the real
//! ehs-logger and stalled from outside (SIGSTOP/SIGCONT, as a host stall does), is replayed
//! offline through the daemon's own cycle, every logged valve command bit for bit; and a log
//! whose command was changed reports the first differing cycle with both values.

mod logger_common;

use std::process::Command;
use std::time::Duration;

use ehsd::config::AxisConfig;
use ehsd::replay::{logged_commands, logged_cycles, replay, Outcome};
use ehsd::telemetry::sample::field_index;
use logger_common::*;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

const EHS_SIM: &str = env!("CARGO_BIN_EXE_ehs-sim");
const EHS_CTL: &str = env!("CARGO_BIN_EXE_ehs-ctl");

/// Operator commands sent during the run, one per stall train (from the 3rd on): stored PI
/// gains, a switch to PI and back, PPC gains, a new reference, hold and release.
const COMMANDS: &[&[&str]] = &[
    &["gains", "pi", "--set", "kp_per_s=120"],
    &["controller", "pi"],
    &["controller", "ppc"],
    &["gains", "ppc", "--set", "k1=90"],
    &["reference", "--kind", "sine", "--amplitude-m", "0.004", "--frequency-hz", "0.5"],
    &["hold"],
    &["release"],
];
const DAEMON: &str =
    "[bus]\nkind = \"sim\"\n[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n";

/// Runs ehsd for `secs` with the logger recording, SIGSTOPs the daemon for 2–9 ms in trains
/// of one to five stalls every 250 ms, with `commands` sent between the trains, and returns
/// the setup (the log is in it) and the daemon's exit code.
fn stalled_run(tag: &str, secs: f64, commands: &[&[&str]]) -> (Setup, i32) {
    let setup = Setup::with_daemon(tag, "flush_ms = 200", DAEMON);
    let logger = setup.start_logger(&[], 0, "mcap");
    let mut d = setup.start_ehsd(secs);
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
        if let Some(args) = n.checked_sub(2).and_then(|i| commands.get(i as usize)) {
            let o = Command::new(EHS_CTL).arg("--config").arg(&setup.config).args(*args).output();
            let o = o.unwrap();
            let text = String::from_utf8_lossy(&o.stdout).into_owned();
            assert_eq!(o.status.code(), Some(0), "ehs-ctl {args:?}: {text}");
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
    let (setup, _) = stalled_run("replay", 6.0, COMMANDS);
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
    // Every command is in the log with the cycle it acted from.
    let commands = logged_commands(&log).unwrap();
    assert_eq!(commands.len(), COMMANDS.len(), "{:?}", log.commands);
    assert!(commands.windows(2).all(|w| w[0].cycle < w[1].cycle));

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
    // Without the commands the replay parts at the first one.
    match replay(&cfg, &cycles, &[]).unwrap() {
        Outcome::Differs { at, .. } => assert!(at.cycle >= commands[0].cycle, "{at:?}"),
        other => panic!("replayed without its commands as {other:?}"),
    }

    let mut tampered = log;
    let (u, at) = (field_index("u_v").unwrap(), cycles.len() / 2);
    let v = &mut tampered.telemetry[at].1.values[u];
    let logged = f64::from_bits(v.to_bits() ^ 1);
    *v = logged;
    let t = logged_cycles(&tampered).unwrap();
    match replay(&cfg, &t, &commands).unwrap() {
        Outcome::Differs { at: d, replayed, cycles_identical } => {
            assert_eq!((d.cycle, cycles_identical), (at as u64, at as u64));
            assert_eq!(d.u_v.to_bits(), logged.to_bits());
            assert_eq!(replayed.u_v.to_bits(), cycles[at].u_v.to_bits());
            let line = replay(&cfg, &t, &commands).unwrap().line();
            assert!(line.starts_with(&format!("replay: cycle {at} ")), "{line}");
        }
        other => panic!("tampered log replayed as {other:?}"),
    }
}

#[test]
fn replay_refuses_a_config_other_than_the_one_that_ran() {
    let (setup, _) = stalled_run("replaycfg", 3.0, &[]);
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
