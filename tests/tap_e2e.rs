//! ehs-tap against the real ehsd on its simulation bus: a CSV tap attaches mid-run, is killed
//! with -9, and a second one attaches; the daemon runs every cycle undisturbed and each tap's
//! rows have consecutive cycles.
//!
//! No timing asserts (the host stalls now and then); the checks are counts.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

const EHSD: &str = env!("CARGO_BIN_EXE_ehsd");
const TAP: &str = env!("CARGO_BIN_EXE_ehs-tap");

/// Spawns with stdout lines on a channel.
fn spawn(cmd: &mut Command) -> (Child, mpsc::Receiver<String>) {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines() {
            let Ok(l) = l else { break };
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

fn cycles_of(lines: &[String]) -> Vec<u64> {
    assert_eq!(lines.first().map(String::as_str), Some("cycle,yd_m,x1_m,state"), "header");
    lines[1..]
        .iter()
        .map(|l| l.split(',').next().unwrap().parse().unwrap_or_else(|_| panic!("bad row {l:?}")))
        .collect()
}

fn stderr_of(child: &mut Child) -> String {
    let mut s = String::new();
    child.stderr.take().unwrap().read_to_string(&mut s).unwrap();
    s
}

#[test]
fn kill_9_and_restart_of_a_tap_leaves_the_daemon_undisturbed() {
    let dir = tempfile::tempdir().unwrap();
    let instance = format!("e2e{}", std::process::id());
    let cfg = dir.path().join("ehsd.toml");
    std::fs::write(
        &cfg,
        format!(
            "[bus]\nkind = \"sim\"\n[safety]\nstart_enabled = true\n[telemetry]\nenabled = true\ninstance = \"{instance}\"\nroot_path = \"{}\"\n",
            dir.path().display()
        ),
    )
    .unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let tap_args = ["--config", cfg_s, "--csv", "--fields", "cycle,yd_m,x1_m,state"];

    // The first tap starts before the daemon and waits for it.
    let (mut a, a_rx) = spawn(Command::new(TAP).args(tap_args).args(["--history", "0"]));
    let (mut daemon, d_rx) = spawn(Command::new(EHSD).args(["--config", cfg_s, "--duration", "5"]));
    let t0 = Instant::now();
    let mut a_lines = Vec::new();
    while a_lines.len() < 1000 {
        assert!(t0.elapsed() < Duration::from_secs(10), "first tap got {} lines", a_lines.len());
        match a_rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) => a_lines.push(l),
            Err(_) => {
                assert!(a.try_wait().unwrap().is_none(), "first tap exited: {}", stderr_of(&mut a))
            }
        }
    }
    a.kill().unwrap(); // SIGKILL mid-run
    a.wait().unwrap();
    while let Ok(l) = a_rx.try_recv() {
        a_lines.push(l);
    }
    let a_cycles = cycles_of(&a_lines);

    // A second tap attaches (with the daemon's 1 s of history) and stays to the end.
    std::thread::sleep(Duration::from_millis(300));
    let (mut b, b_rx) = spawn(Command::new(TAP).args(tap_args));
    let b_status = loop {
        if let Some(s) = b.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "second tap did not end with the daemon");
        std::thread::sleep(Duration::from_millis(20));
    };
    let b_err = stderr_of(&mut b);
    assert!(b_status.success(), "{b_status:?}: {b_err}");
    assert!(b_err.contains("(the daemon stopped publishing)"), "{b_err}");
    let b_cycles = cycles_of(&b_rx.iter().collect::<Vec<_>>());

    let d_status = daemon.wait().unwrap();
    let d_err = stderr_of(&mut daemon);
    assert!(d_status.success(), "{d_status:?}: {d_err}");
    let json = d_rx.iter().last().expect("status line");
    let v: Value = serde_json::from_str(&json).unwrap();
    let n = |k: &str| {
        v.pointer(k).and_then(Value::as_u64).unwrap_or_else(|| panic!("{k} missing in {json}"))
    };
    // Every period of the 5 s ran; a host stall (platform notes) shows as missed periods
    // (no cycle, so no sample), never as a lost telemetry sample.
    let (cycles, missed) = (n("/cycles"), n("/missed_cycles"));
    assert_eq!(cycles + missed, 5000, "{json}");
    assert_eq!((n("/telemetry/queued"), n("/telemetry/published")), (cycles, cycles), "{json}");
    assert_eq!((n("/telemetry/ring_full"), n("/telemetry/failed")), (0, 0), "{json}");

    // The taps got every published sample of their span: consecutive cycles.
    for (c, what) in [(&a_cycles, "killed tap"), (&b_cycles, "re-attached tap")] {
        assert_eq!(lost(c), 0, "{what} lost samples (the daemon missed {missed} periods)");
    }
    assert!(
        b_cycles[0] <= *a_cycles.last().unwrap(),
        "the history reaches back: first {} after the killed tap's last {}",
        b_cycles[0],
        a_cycles.last().unwrap()
    );
    assert_eq!(*b_cycles.last().unwrap(), cycles - 1, "the tap saw the daemon's last cycle");
    eprintln!(
        "killed tap: {} rows from cycle {}; second tap: {} rows from cycle {}; daemon cycles {cycles}, missed {missed}, work {} latency {}",
        a_cycles.len(),
        a_cycles[0],
        b_cycles.len(),
        b_cycles[0],
        v["work"],
        v["latency"]
    );
}

/// Cycles skipped within `c` (which must increase).
fn lost(c: &[u64]) -> u64 {
    c.windows(2)
        .map(|w| {
            assert!(w[1] > w[0], "cycles go back at {}", w[0]);
            w[1] - w[0] - 1
        })
        .sum()
}
