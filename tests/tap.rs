//! ehs-tap, the real binary, against synthetic telemetry this test publishes through real
//! iceoryx2 shared memory (unique instance and root per test): CSV rows carry exactly the
//! published values, a trigger saves pre + post samples with the crossing at the right row,
//! a bad field name is refused with the valid names, a late tap gets the history, and
//! killing a tap with -9 never disturbs the publisher.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ehsd::telemetry::services::{self, IpcOptions, ServiceNames, TelemetryService};
use ehsd::telemetry::{TelemetrySample, FIELDS};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

const TAP: &str = env!("CARGO_BIN_EXE_ehs-tap");
const LIMIT: Duration = Duration::from_secs(20);

/// A stand-in for the daemon: the telemetry service and its one publisher.
struct Daemon {
    dir: tempfile::TempDir,
    names: ServiceNames,
    svc: TelemetryService,
    publisher: Publisher<ipc::Service, TelemetrySample, ()>,
    _node: Node<ipc::Service>,
    next: u64,
    send_errors: u64,
}

fn instance(tag: &str) -> String {
    format!("tap{}-{tag}", std::process::id())
}

impl Daemon {
    fn start(dir: tempfile::TempDir, instance: &str) -> Self {
        let opts = IpcOptions { root_path: Some(dir.path().to_path_buf()) };
        let names = ServiceNames::new(instance).unwrap();
        let node = services::create_node("fake-ehsd", &opts).unwrap();
        let svc = services::telemetry_service(&node, &names).unwrap();
        let publisher = svc.publisher_builder().create().unwrap();
        Self { dir, names, svc, publisher, _node: node, next: 0, send_errors: 0 }
    }

    fn new(tag: &str) -> Self {
        Self::start(tempfile::tempdir().unwrap(), &instance(tag))
    }

    /// Publishes the next cycle with `f(cycle)` filled in (errors are counted, not fatal).
    fn send(&mut self, f: impl Fn(u64, &mut TelemetrySample)) {
        let mut s = sample(self.next);
        f(self.next, &mut s);
        if self.publisher.send_copy(s).is_err() {
            self.send_errors += 1;
        }
        self.next += 1;
    }

    fn subscribers(&self) -> usize {
        self.svc.dynamic_config().number_of_subscribers()
    }

    /// Waits until `n` subscribers are registered and the publisher has connected to them: a
    /// subscriber counts in the service before its receive queue can be opened, and a sample
    /// sent in between reaches nobody (tools/test once lost all 500 of a test that way).
    fn wait_subscribers(&self, n: usize) {
        let t0 = Instant::now();
        while self.subscribers() < n || self.publisher.update_connections().is_err() {
            assert!(t0.elapsed() < LIMIT, "tap did not subscribe");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn tap(&self, args: &[&str]) -> Tap {
        tap_cmd(&self.names.instance, self.dir.path(), args)
    }
}

/// Values every test can check: exact binary fractions of the cycle.
fn sample(k: u64) -> TelemetrySample {
    let mut s = TelemetrySample {
        cycle: k,
        time_ns: 1_000_000_000 + k * 1_000_000,
        yd_m: k as f64 * 0.25e-3,
        x1_m: k as f64 * 0.25e-3 - 1.0 / 1024.0,
        e_m: -(k as f64) / 65536.0,
        u_v: (k % 7) as f64 - 3.0,
        state: 2,
        ..Default::default()
    };
    s.rejects[2] = (k / 10) as u32;
    s
}

/// A running ehs-tap with its stdout lines arriving on a channel.
struct Tap {
    child: Child,
    lines: mpsc::Receiver<String>,
    got: Vec<String>,
}

fn tap_cmd(instance: &str, root: &std::path::Path, args: &[&str]) -> Tap {
    let mut child = Command::new(TAP)
        .args(["--instance", instance, "--root", root.to_str().unwrap()])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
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
    Tap { child, lines: rx, got: Vec::new() }
}

impl Tap {
    /// Collects the lines printed so far.
    fn poll(&mut self) -> usize {
        while let Ok(l) = self.lines.try_recv() {
            self.got.push(l);
        }
        self.got.len()
    }

    /// Exit code and stderr once the tap has exited (publishing with `tick` meanwhile).
    fn finish(&mut self, mut tick: impl FnMut()) -> (i32, String) {
        let t0 = Instant::now();
        let status = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if t0.elapsed() > LIMIT {
                let _ = self.child.kill();
                panic!("ehs-tap did not exit; stdout so far: {:?}", self.got);
            }
            tick();
            std::thread::sleep(Duration::from_micros(200));
        };
        let mut err = String::new();
        self.child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
        // The reader thread ends at EOF: drain it completely.
        for l in self.lines.iter() {
            self.got.push(l);
        }
        (status.code().unwrap_or(-1), err)
    }
}

/// Rows of a CSV text as numbers (skipping the header).
fn rows(lines: &[String]) -> Vec<Vec<f64>> {
    lines[1..]
        .iter()
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or_else(|_| panic!("bad number in {l:?}")))
                .collect()
        })
        .collect()
}

fn assert_consecutive(cycles: &[u64], what: &str) {
    for w in cycles.windows(2) {
        assert_eq!(w[1], w[0] + 1, "{what}: cycles not consecutive around {}", w[0]);
    }
}

#[test]
fn csv_rows_carry_the_published_values_and_every_decimates() {
    let mut d = Daemon::new("csv");
    let fields = "cycle,yd_m,x1_m,e_m,u_v,state,rejects_bad_crc";
    let mut all = d.tap(&["--csv", "--fields", fields, "--count", "300", "--history", "0"]);
    let mut tenth = d.tap(&[
        "--csv",
        "--fields",
        "cycle,e_m",
        "--every",
        "10",
        "--count",
        "20",
        "--history",
        "0",
    ]);
    // Both taps: with --history 0 a tap that subscribes after the first send misses it.
    d.wait_subscribers(2);
    let (code, err) = all.finish(|| d.send(|_, _| {}));
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("300 rows (count reached); 0 gaps"), "{err}");
    let (code2, err2) = tenth.finish(|| d.send(|_, _| {}));
    assert_eq!(code2, 0, "{err2}");

    assert_eq!(all.got[0], fields);
    let r = rows(&all.got);
    assert_eq!(r.len(), 300);
    for (k, row) in r.iter().enumerate() {
        let s = sample(k as u64);
        let want = [k as f64, s.yd_m, s.x1_m, s.e_m, s.u_v, 2.0, s.rejects[2] as f64];
        assert_eq!(row.as_slice(), want.as_slice(), "row {k}: {}", all.got[k + 1]);
    }
    assert_eq!(tenth.got[0], "cycle,e_m");
    let cycles: Vec<f64> = rows(&tenth.got).iter().map(|r| r[0]).collect();
    assert_eq!(cycles, (0..20).map(|k| 10.0 * k as f64).collect::<Vec<_>>());
    assert_eq!(d.send_errors, 0);
}

/// Runs `ehs-tap --trigger yd_m --level 0.5 ARGS` against yd_m = `yd(cycle)` from cycle 0;
/// returns the capture file's lines and the tap's stderr (after checking it exited 0).
fn capture(tag: &str, args: &[&str], yd: impl Fn(u64) -> f64) -> (Vec<String>, String) {
    let mut d = Daemon::new(tag);
    let out = d.dir.path().join(format!("{tag}.csv"));
    let mut t = d.tap(
        &[
            &[
                "--trigger",
                "yd_m",
                "--level",
                "0.5",
                "--history",
                "0",
                "--out",
                out.to_str().unwrap(),
            ],
            args,
        ]
        .concat(),
    );
    d.wait_subscribers(1);
    let (code, err) = t.finish(|| d.send(|k, s| s.yd_m = yd(k)));
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    (text.lines().map(String::from).collect(), err)
}

#[test]
fn a_trigger_saves_pre_and_post_samples_around_the_crossing() {
    // A ramp of 0.01 per cycle: 0.49 at cycle 49, 0.5 at cycle 50.
    let (lines, err) = capture(
        "rise",
        &["--edge", "rising", "--pre", "20", "--post", "30", "--fields", "cycle,yd_m"],
        |k| k as f64 * 0.01,
    );
    assert!(
        err.contains("triggered at cycle 50 (yd_m = 0.5): saved 20 pre + 30 post samples"),
        "{err}"
    );
    assert_eq!(lines[0], "rel,cycle,yd_m");
    let r = rows(&lines);
    assert_eq!(r.len(), 50);
    let cycles: Vec<u64> = r.iter().map(|r| r[1] as u64).collect();
    assert_eq!((cycles[0], cycles[20], cycles[49]), (30, 50, 79));
    assert_consecutive(&cycles, "capture");
    assert_eq!(r[20][0], 0.0, "rel is 0 at the crossing row");
    assert!(r[19][2] < 0.5 && r[20][2] >= 0.5);
}

#[test]
fn a_trigger_with_fewer_samples_before_it_keeps_them_all() {
    let (lines, _) = capture(
        "fall",
        &["--edge", "falling", "--pre", "100", "--post", "5", "--fields", "cycle"],
        |k| 1.0 - k as f64 * 0.01,
    );
    let r = rows(&lines);
    assert_eq!(r.len(), 55, "50 samples preceded the crossing at cycle 50, then 5 post");
    assert_eq!((r[0][0], r[0][1], r[50][0], r[50][1]), (-50.0, 0.0, 0.0, 50.0));
}

#[test]
fn a_bad_field_name_exits_2_and_lists_the_valid_names() {
    let out = Command::new(TAP).args(["--csv", "--fields", "yd_m,position,e_m"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown field \"position\""), "{err}");
    for f in FIELDS {
        assert!(err.contains(f.name), "{} not listed in: {err}", f.name);
    }
    let out = Command::new(TAP)
        .args(["--trigger", "pos", "--level", "1", "--out", "/tmp/x.csv"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown field \"pos\""));
    // A bad trigger setting, named, before any wait for a daemon.
    let out = Command::new(TAP)
        .args([
            "--instance",
            "nobody",
            "--trigger",
            "yd_m",
            "--level",
            "1",
            "--hysteresis",
            "-0.1",
            "--out",
            "/tmp/x.csv",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("--hysteresis -0.1: must be a finite number >= 0"),
        "{out:?}"
    );
    // The view on a pipe is refused at once (not after waiting for a daemon).
    let out = Command::new(TAP).args(["--instance", "nobody"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("use --csv"), "{out:?}");
}

#[test]
fn a_late_tap_gets_history_and_kill_9_never_disturbs_the_publisher() {
    let mut d = Daemon::new("kill");
    for _ in 0..300 {
        d.send(|_, _| {});
    }
    let mut a = d.tap(&["--csv", "--fields", "cycle"]);
    let t0 = Instant::now();
    while a.poll() < 800 {
        assert!(t0.elapsed() < LIMIT, "late tap got {} lines", a.got.len());
        d.send(|_, _| {});
        std::thread::sleep(Duration::from_micros(200));
    }
    a.child.kill().unwrap(); // SIGKILL
    a.child.wait().unwrap();
    assert_eq!(d.subscribers(), 1, "a killed tap's port stays until a node is created");
    a.poll();
    let cycles: Vec<u64> = rows(&a.got).iter().map(|r| r[0] as u64).collect();
    assert_eq!(cycles[0], 0, "the late tap starts with the history from cycle 0");
    assert_consecutive(&cycles, "late tap");

    // The publisher goes on as if nothing happened, past the dead tap's buffer size.
    for _ in 0..(2 * services::TELEMETRY_BUFFER) {
        d.send(|_, _| {});
    }
    assert_eq!(d.send_errors, 0, "sends failed after the tap was killed");

    // A new tap attaches (its node creation removes the dead one) and gets new samples.
    let mut b = d.tap(&["--csv", "--fields", "cycle", "--history", "0", "--count", "100"]);
    let first_new = d.next;
    d.wait_subscribers(1);
    let (code, err) = b.finish(|| d.send(|_, _| {}));
    assert_eq!(code, 0, "{err}");
    let cycles: Vec<u64> = rows(&b.got).iter().map(|r| r[0] as u64).collect();
    assert_eq!(cycles.len(), 100);
    assert!(cycles[0] >= first_new);
    assert_consecutive(&cycles, "re-attached tap");
    assert_eq!(d.send_errors, 0);
    assert_eq!(
        d.subscribers(),
        0,
        "the killed tap's port was cleaned up, the exited one's removed"
    );
}

#[test]
fn the_tap_waits_for_the_daemon_and_ends_when_it_stops() {
    let dir = tempfile::tempdir().unwrap();
    let inst = instance("wait");
    let mut t = tap_cmd(&inst, dir.path(), &["--csv", "--fields", "cycle,u_v"]);
    // It says it waits (stderr), and waits.
    std::thread::sleep(Duration::from_millis(500));
    assert!(t.child.try_wait().unwrap().is_none(), "the tap must wait for the service");
    let mut d = Daemon::start(dir, &inst);
    d.wait_subscribers(1);
    for _ in 0..500 {
        d.send(|_, _| {});
    }
    assert_eq!(d.send_errors, 0);
    drop(d.publisher); // the daemon stops
    let (code, err) = t.finish(|| {});
    assert_eq!(code, 0, "{err}");
    assert!(err.contains(&format!("waiting for ehsd/{inst}/telemetry")), "{err}");
    assert!(err.contains("500 rows (the daemon stopped publishing)"), "{err}");
    let r = rows(&t.got);
    assert_eq!(r.len(), 500, "every sample sent before the stop arrives");
    assert_eq!((r[0][0], r[499][0], r[499][1]), (0.0, 499.0, sample(499).u_v));
}

/// The last 3000 bytes of `s` (at a character boundary).
fn tail(s: &str) -> &str {
    let start =
        (s.len().saturating_sub(3000)..s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(0);
    &s[start..]
}

#[test]
fn the_terminal_view_draws_on_a_terminal_and_quits_on_q() {
    use std::io::Write;
    if Command::new("script").arg("--version").output().is_err() {
        eprintln!("skipped: util-linux `script` (a pseudo-terminal) is not installed");
        return;
    }
    let mut d = Daemon::new("tui");
    let cmd = format!(
        "stty cols 160 rows 48; exec {TAP} --instance {} --root {}",
        d.names.instance,
        d.dir.path().display()
    );
    let mut child = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel::<Vec<u8>>();
    std::thread::spawn(move || {
        let mut out = out;
        let mut buf = [0u8; 65536];
        while let Ok(n) = out.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    d.wait_subscribers(1);
    let mut screen = Vec::new();
    let t0 = Instant::now();
    // The terminal gets cursor moves between words, so look for single words: chart titles,
    // and values that appear only once samples were received and drawn.
    let want = ["position", "envelope", "command", "controller", "PPC", "enabled", "bad_crc"];
    while !want.iter().all(|w| String::from_utf8_lossy(&screen).contains(w)) {
        let text = String::from_utf8_lossy(&screen);
        assert!(t0.elapsed() < LIMIT, "not drawn: …{}", tail(&text));
        for _ in 0..5 {
            d.send(|_, _| {});
        }
        std::thread::sleep(Duration::from_millis(5));
        while let Ok(b) = rx.try_recv() {
            screen.extend(b);
        }
    }
    child.stdin.as_mut().unwrap().write_all(b"q").unwrap();
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t1.elapsed() < LIMIT, "q did not quit the view");
        d.send(|_, _| {});
        std::thread::sleep(Duration::from_millis(2));
    };
    assert!(status.success(), "{status:?}");
    while let Ok(b) = rx.recv_timeout(Duration::from_millis(200)) {
        screen.extend(b);
    }
    let text = String::from_utf8_lossy(&screen);
    let end = tail(&text);
    assert!(
        end.contains("ehs-tap: received") && end.contains("0 gaps (0 lost)"),
        "summary after quitting: …{end}"
    );
    assert_eq!(d.send_errors, 0);
}

#[test]
fn a_stalled_tap_loses_its_oldest_samples_and_counts_the_gap() {
    let mut d = Daemon::new("stall");
    let mut t = d.tap(&["--csv", "--fields", "cycle", "--history", "0"]);
    d.wait_subscribers(1);
    let t0 = Instant::now();
    while t.poll() < 101 {
        assert!(t0.elapsed() < LIMIT, "tap got {} lines", t.got.len());
        if d.next < 100 {
            d.send(|_, _| {});
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let pid = Pid::from_raw(t.child.id() as i32);
    kill(pid, Signal::SIGSTOP).unwrap();
    let burst = 3 * services::TELEMETRY_BUFFER as u64;
    for _ in 0..burst {
        d.send(|_, _| {});
    }
    assert_eq!(d.send_errors, 0, "a stalled subscriber never fails or blocks the publisher");
    kill(pid, Signal::SIGCONT).unwrap();
    let last = d.next - 1;
    let t1 = Instant::now();
    while t.poll() < 1 + 100 + services::TELEMETRY_BUFFER {
        assert!(t1.elapsed() < LIMIT, "tap got {} lines after resuming", t.got.len());
        std::thread::sleep(Duration::from_millis(1));
    }
    kill(pid, Signal::SIGTERM).unwrap(); // asks the tap to detach
    let (code, err) = t.finish(|| {});
    assert_eq!(code, 0, "{err}");
    let cycles: Vec<u64> = rows(&t.got).iter().map(|r| r[0] as u64).collect();
    let lost = burst - services::TELEMETRY_BUFFER as u64;
    assert_eq!(cycles.len(), 100 + services::TELEMETRY_BUFFER, "the buffer's newest samples");
    assert_eq!((cycles[99], cycles[100], *cycles.last().unwrap()), (99, 100 + lost, last));
    assert!(err.contains(&format!("(signal); 1 gaps ({lost} samples lost)")), "{err}");
}

/// ehs-tap's terminal view on a pseudo-terminal this test owns: the tap's stdin, stdout and
/// stderr are the pty's slave; a thread drains the master (else the tap blocks writing).
struct PtyTap {
    child: Child,
    master_open: std::sync::Arc<std::sync::atomic::AtomicBool>,
    reader: Option<std::thread::JoinHandle<()>>,
    screen: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
}

impl PtyTap {
    /// `setsid`: start it in its own session with the pty as controlling terminal (as a
    /// terminal emulator or tmux does), so that closing the master sends it SIGHUP.
    fn spawn(d: &Daemon, setsid: bool, extra: &[&str]) -> Self {
        use std::os::fd::AsFd;
        use std::sync::atomic::{AtomicBool, Ordering};
        let ws = nix::pty::Winsize { ws_row: 48, ws_col: 160, ws_xpixel: 0, ws_ypixel: 0 };
        let pty = nix::pty::openpty(&ws, None).unwrap();
        // openpty's descriptors are inherited by children: keep close-on-exec copies only,
        // or the tap would hold the master open itself.
        let master = std::fs::File::from(pty.master.try_clone().unwrap());
        let slaves: Vec<_> = (0..3).map(|_| pty.slave.try_clone().unwrap()).collect();
        drop(pty);
        let mut slaves = slaves.into_iter().map(Stdio::from);
        let mut cmd = if setsid {
            let mut c = Command::new("setsid");
            c.args(["--ctty", TAP]);
            c
        } else {
            Command::new(TAP)
        };
        let root = d.dir.path().to_str().unwrap().to_owned();
        let child = cmd
            .args(["--instance", &d.names.instance, "--root", &root])
            .args(extra)
            .stdin(slaves.next().unwrap())
            .stdout(slaves.next().unwrap())
            .stderr(slaves.next().unwrap())
            .spawn()
            .unwrap();
        drop(cmd); // the slave's last copies in this process
        let master_open = std::sync::Arc::new(AtomicBool::new(true));
        let screen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let (open, out) = (master_open.clone(), screen.clone());
        let reader = std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            while open.load(Ordering::Relaxed) {
                let mut fds =
                    [nix::poll::PollFd::new(master.as_fd(), nix::poll::PollFlags::POLLIN)];
                if nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(20u16)).unwrap_or(0) == 0
                {
                    continue;
                }
                match nix::unistd::read(master.as_fd(), &mut buf) {
                    Ok(n) if n > 0 => out.lock().unwrap().extend_from_slice(&buf[..n]),
                    _ => std::thread::sleep(Duration::from_millis(5)),
                }
            }
            drop(master); // the terminal goes away
        });
        Self { child, master_open, reader: Some(reader), screen }
    }

    fn text(&self) -> String {
        String::from_utf8_lossy(&self.screen.lock().unwrap()).into_owned()
    }

    /// Publishes until the view has drawn samples.
    fn wait_drawn(&self, d: &mut Daemon) {
        let t0 = Instant::now();
        while !self.text().contains("enabled") {
            assert!(t0.elapsed() < LIMIT, "not drawn: …{}", tail(&self.text()));
            for _ in 0..5 {
                d.send(|_, _| {});
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Closes the pty's master, as a terminal emulator, ssh or `tmux kill-session` does.
    fn close_terminal(&mut self) {
        self.master_open.store(false, std::sync::atomic::Ordering::Relaxed);
        self.reader.take().unwrap().join().unwrap();
    }

    /// The exit status, publishing meanwhile (kills it and fails after LIMIT).
    fn exit(&mut self, d: &mut Daemon, what: &str) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return st;
            }
            if t0.elapsed() > LIMIT {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("ehs-tap did not exit {what}");
            }
            d.send(|_, _| {});
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for PtyTap {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(r) = self.reader.take() {
            self.master_open.store(false, std::sync::atomic::Ordering::Relaxed);
            let _ = r.join();
        }
    }
}

#[test]
fn the_view_leaves_a_terminal_that_returns_eio() {
    // No controlling terminal: no SIGHUP comes, reads return EIO once the master is closed.
    let mut d = Daemon::new("eio");
    let mut t = PtyTap::spawn(&d, false, &[]);
    t.wait_drawn(&mut d);
    t.close_terminal();
    let st = t.exit(&mut d, "when its terminal returned EIO");
    assert!(st.success(), "{st:?}");
}

#[test]
fn the_view_leaves_when_its_session_hangs_up() {
    if Command::new("setsid").arg("--version").output().is_err() {
        eprintln!("skipped: util-linux `setsid` is not installed");
        return;
    }
    // Controlling terminal: closing the master sends SIGHUP, and reads return EIO.
    let mut d = Daemon::new("hup");
    let mut t = PtyTap::spawn(&d, true, &[]);
    t.wait_drawn(&mut d);
    t.close_terminal();
    let st = t.exit(&mut d, "when its session hung up");
    assert!(st.success(), "{st:?}");
}

#[test]
fn sighup_ends_the_view_and_the_csv_stream() {
    let mut d = Daemon::new("sighup");
    let mut t = PtyTap::spawn(&d, false, &[]);
    t.wait_drawn(&mut d);
    kill(Pid::from_raw(t.child.id() as i32), Signal::SIGHUP).unwrap();
    let st = t.exit(&mut d, "on SIGHUP");
    assert!(st.success(), "{st:?}");
    let t0 = Instant::now();
    while !t.text().contains("ehs-tap: received") {
        assert!(t0.elapsed() < LIMIT, "summary: …{}", tail(&t.text()));
        std::thread::sleep(Duration::from_millis(10));
    }

    let mut c = d.tap(&["--csv", "--fields", "cycle"]);
    d.wait_subscribers(1);
    kill(Pid::from_raw(c.child.id() as i32), Signal::SIGHUP).unwrap();
    let (code, err) = c.finish(|| d.send(|_, _| {}));
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("(signal)"), "{err}");
}

#[test]
fn duration_ends_every_mode_also_without_a_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let inst = instance("nodaemon");
    let mut csv =
        tap_cmd(&inst, dir.path(), &["--csv", "--fields", "cycle,e_m", "--duration", "1"]);
    let (code, err) = csv.finish(|| {});
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("0 rows: no daemon published"), "{err}");
    assert_eq!(csv.got, ["cycle,e_m"], "the header, no rows");
    let mut trig = tap_cmd(
        &inst,
        dir.path(),
        &["--trigger", "e_m", "--level", "0", "--out", "/nonexistent/x.csv", "--duration", "1"],
    );
    let (code, err) = trig.finish(|| {});
    assert_eq!(code, 1, "no capture: {err}");
    assert!(err.contains("no capture") && err.contains("within --duration"), "{err}");
    // The view, with a daemon, ends at its --duration too.
    let mut d = Daemon::new("viewdur");
    let mut v = PtyTap::spawn(&d, false, &["--duration", "1"]);
    let st = v.exit(&mut d, "at --duration");
    assert!(st.success(), "{st:?}");
}
