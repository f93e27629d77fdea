//! The real `ehsd` (simulation bus) with its iceoryx2 services: the test process subscribes
//! to the telemetry and sends commands the way ehs-ctl and ehs-supervisor do, and checks that
//! each one is answered and does what it says in the loop — and that a bad one changes nothing.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ehsd::telemetry::command::SOURCE_OPERATOR;
use ehsd::telemetry::sample::{FLAG_HOLD, FLAG_INTERLOCK, FLAG_VALVE_ENABLE};
use ehsd::telemetry::services::{self, IpcOptions, ServiceNames};
use ehsd::telemetry::status::STATUS_HOLD;
use ehsd::telemetry::{
    CommandKind, CommandRequest, CommandResponse, CommandResult, TelemetrySample,
};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

struct Daemon {
    child: Child,
    _dir: tempfile::TempDir,
    names: ServiceNames,
    opts: IpcOptions,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts ehsd for `secs` with `extra` sections and `telemetry` keys; `tag` makes the
/// instance unique among parallel tests.
fn start(tag: &str, extra: &str, telemetry: &str, secs: f64) -> Daemon {
    let dir = tempfile::tempdir().unwrap();
    let instance = format!("{tag}{}", std::process::id() % 100_000);
    let root: PathBuf = dir.path().join("iox2");
    let toml = format!(
        "[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n{extra}\n[telemetry]\ninstance = \"{instance}\"\nroot_path = \"{}\"\n{telemetry}\n",
        root.display()
    );
    let path = dir.path().join("ehsd.toml");
    std::fs::write(&path, toml).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_ehsd"))
        .args(["--config", path.to_str().unwrap(), "--duration", &secs.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Daemon {
        child,
        _dir: dir,
        names: ServiceNames::new(&instance).unwrap(),
        opts: IpcOptions { root_path: Some(root) },
    }
}

struct Client {
    _node: Node<ipc::Service>,
    sub: Subscriber<ipc::Service, TelemetrySample, ()>,
    client: iceoryx2::port::client::Client<ipc::Service, CommandRequest, (), CommandResponse, ()>,
    last: TelemetrySample,
}

impl Client {
    /// Connects once the daemon's services exist.
    fn connect(d: &Daemon) -> Self {
        let node = services::create_node("test-client", &d.opts).unwrap();
        let t0 = Instant::now();
        loop {
            // The services may exist before the daemon's server port does (whoever comes
            // first creates them): a request sent then reaches nobody.
            if let (Ok(t), Ok(c)) = (
                services::telemetry_service(&node, &d.names),
                services::command_service(&node, &d.names),
            ) {
                if c.dynamic_config().number_of_servers() == 0 {
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                let sub = t.subscriber_builder().create().unwrap();
                let client = c.client_builder().create().unwrap();
                return Self { _node: node, sub, client, last: TelemetrySample::default() };
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "daemon services did not appear");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Latest sample after draining everything received.
    fn latest(&mut self) -> TelemetrySample {
        while let Some(s) = self.sub.receive().unwrap() {
            assert!(s.cycle == 0 || s.cycle >= self.last.cycle, "cycles go forward");
            self.last = *s;
        }
        self.last
    }

    /// Waits until a sample satisfies `pred`.
    fn wait_for(&mut self, what: &str, pred: impl Fn(&TelemetrySample) -> bool) -> TelemetrySample {
        let t0 = Instant::now();
        loop {
            while let Some(s) = self.sub.receive().unwrap() {
                self.last = *s;
                if pred(&s) {
                    return *s;
                }
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "timed out waiting for: {what}; last {:?}",
                self.last
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn send(&mut self, req: CommandRequest) -> CommandResponse {
        let pending = self.client.send_copy(req).unwrap();
        let t0 = Instant::now();
        loop {
            if let Some(r) = pending.receive().unwrap() {
                return *r;
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "no response");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn cmd(&mut self, kind: CommandKind) -> CommandResponse {
        self.send(CommandRequest::new(kind, SOURCE_OPERATOR))
    }
}

const ENABLED: u8 = 2;
const FAULT: u8 = 3;

#[test]
fn operator_commands_act_in_the_loop_and_bad_ones_change_nothing() {
    let d = start("ops", "", "", 30.0);
    let mut c = Client::connect(&d);
    let s = c.wait_for("valve enabled", |s| s.state == ENABLED && s.flags & FLAG_VALVE_ENABLE != 0);
    assert_eq!(s.controller, 0, "starts on PPC");

    // Status changes nothing and reports the state.
    let r = c.cmd(CommandKind::Status);
    assert_eq!((r.command_result(), r.state), (Some(CommandResult::Ok), ENABLED));

    // Hold freezes the demand: yd constant, yd_dot 0.
    assert_eq!(c.cmd(CommandKind::Hold).command_result(), Some(CommandResult::Ok));
    let a = c.wait_for("hold flag", |s| s.flags & FLAG_HOLD != 0);
    std::thread::sleep(Duration::from_millis(300));
    let b = c.latest();
    assert!(b.cycle > a.cycle + 100);
    assert_eq!((a.yd_m, b.yd_dot_mps), (b.yd_m, 0.0), "demand frozen while held");
    assert_eq!(c.cmd(CommandKind::Release).command_result(), Some(CommandResult::Ok));
    c.wait_for("hold released", |s| s.flags & FLAG_HOLD == 0);

    // Bad gains (paper gains: unstable sampled loop; unknown key; not TOML) change nothing.
    for (text, expect) in [
        ("k1 = 100.0\nk2 = 1200.0\nk3 = 6000.0\ngamma = 1.0\ncompensation = 0.0", "gain margin"),
        ("kk = 1.0", "kk"),
        ("k1 = ", "TOML"),
    ] {
        let r = c.send(set_gains(0, text));
        assert_eq!(r.command_result(), Some(CommandResult::Rejected), "{text}");
        assert!(r.message().contains(expect), "{text}: {}", r.message());
    }
    let r = c.send(
        CommandRequest::new(CommandKind::LoadReference, SOURCE_OPERATOR)
            .with_text("kind = \"sine\"\namplitude_m = 0.01\nfrequency_hz = -1.0")
            .unwrap(),
    );
    assert_eq!(r.command_result(), Some(CommandResult::Rejected), "{}", r.message());
    assert!(r.message().contains("frequency_hz"), "{}", r.message());
    let s = c.latest();
    assert_eq!(s.state, ENABLED, "still enabled after the rejected commands: {s:?}");

    // PPC -> PI bumplessly, then back; the loop stays enabled and close to the demand.
    let r = c.send(CommandRequest::new(CommandKind::SelectController, SOURCE_OPERATOR).with_arg(1));
    assert_eq!((r.command_result(), r.controller), (Some(CommandResult::Ok), 1), "{}", r.message());
    let before = c.latest();
    let after = c.wait_for("PI running", |s| s.controller == 1 && s.cycle > before.cycle + 50);
    assert_eq!(after.state, ENABLED);
    assert!((after.u_v - before.u_v).abs() < 200.0, "no bump: {} -> {} V", before.u_v, after.u_v);
    let r = c.send(CommandRequest::new(CommandKind::SelectController, SOURCE_OPERATOR).with_arg(0));
    assert_eq!(r.command_result(), Some(CommandResult::Ok), "{}", r.message());

    // A new reference: a 5 mm constant, reached through the blend.
    let r = c.send(
        CommandRequest::new(CommandKind::LoadReference, SOURCE_OPERATOR)
            .with_text("[reference]\nkind = \"constant\"\nposition_m = 0.005\nblend_s = 0.5")
            .unwrap(),
    );
    assert_eq!(r.command_result(), Some(CommandResult::Ok), "{}", r.message());
    let s = c.wait_for("at the new constant", |s| {
        s.controller == 0 && (s.yd_m - 0.005).abs() < 1e-12 && (s.x1_meas_m - 0.005).abs() < 5e-5
    });
    assert_eq!(s.state, ENABLED);

    // Interlock: safe setpoint, latched; enable is refused; reset clears it but does not
    // enable (issue 14); enable then re-enables bumplessly.
    let r = c.cmd(CommandKind::Interlock);
    assert_eq!((r.command_result(), r.state), (Some(CommandResult::Ok), FAULT));
    let s = c.wait_for("interlocked", |s| s.state == FAULT && s.flags & FLAG_INTERLOCK != 0);
    assert_eq!(s.flags & FLAG_VALVE_ENABLE, 0, "valve disabled");
    assert_eq!(s.fault_bits, 1 << 7);
    assert_eq!(c.cmd(CommandKind::Enable).command_result(), Some(CommandResult::Rejected));
    let r = c.cmd(CommandKind::ResetFault);
    assert_eq!(r.command_result(), Some(CommandResult::Ok), "{}", r.message());
    c.wait_for("reset", |s| s.state != FAULT);
    std::thread::sleep(Duration::from_millis(200));
    let s = c.latest();
    assert!(s.state != ENABLED && s.flags & FLAG_VALVE_ENABLE == 0, "reset is no enable: {s:?}");
    assert_eq!(c.cmd(CommandKind::Enable).command_result(), Some(CommandResult::Ok));
    let s = c.wait_for("re-enabled", |s| s.state == ENABLED && s.flags & FLAG_VALVE_ENABLE != 0);
    assert_eq!(s.fault_bits, 0);
    assert_eq!(
        c.cmd(CommandKind::ResetFault).command_result(),
        Some(CommandResult::Rejected),
        "nothing to reset"
    );

    // Disable: valve off until enable.
    assert_eq!(c.cmd(CommandKind::Disable).command_result(), Some(CommandResult::Ok));
    let a = c.wait_for("disabled", |s| s.flags & FLAG_VALVE_ENABLE == 0);
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(c.latest().flags & FLAG_VALVE_ENABLE, 0, "stays off");
    assert_ne!(a.state, FAULT);
    assert_eq!(c.cmd(CommandKind::Enable).command_result(), Some(CommandResult::Ok));
    c.wait_for("enabled again", |s| s.state == ENABLED && s.flags & FLAG_VALVE_ENABLE != 0);
}

#[test]
fn a_daemon_that_requires_a_supervisor_interlocks_without_one() {
    let d = start("sup", "", "supervisor_timeout_ms = 300.0", 20.0);
    let mut c = Client::connect(&d);
    let s = c.wait_for("supervisor-lost fault", |s| s.state == FAULT);
    assert_eq!(s.fault_bits, 1 << 8, "SupervisorLost");
    assert_eq!(s.flags & FLAG_VALVE_ENABLE, 0);
    let r = c.cmd(CommandKind::Status);
    assert_eq!(r.state, FAULT);
}

const CTL: &str = env!("CARGO_BIN_EXE_ehs-ctl");

impl Daemon {
    /// ehs-ctl with this daemon's instance and root: (exit code, stdout, stderr).
    fn ctl(&self, args: &[&str]) -> (i32, String, String) {
        let root = self.opts.root_path.as_ref().unwrap();
        let o = Command::new(CTL)
            .args(["--instance", &self.names.instance, "--root", root.to_str().unwrap()])
            .args(args)
            .output()
            .unwrap();
        let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
        (o.status.code().unwrap_or(-1), text(&o.stdout), text(&o.stderr))
    }
}

/// A set-gains request for controller `arg` (0 PPC, 1 PI).
fn set_gains(arg: u32, text: &str) -> CommandRequest {
    CommandRequest::new(CommandKind::SetGains, SOURCE_OPERATOR)
        .with_arg(arg)
        .with_text(text)
        .unwrap()
}

/// A CSV profile of `rows` rows 1 ms apart, all at `position_m`.
fn profile(dir: &std::path::Path, name: &str, rows: usize, position_m: f64) -> PathBuf {
    let mut text = String::with_capacity(rows * 20 + 16);
    text.push_str("t,position\n");
    for k in 0..rows {
        text.push_str(&format!("{:.3},{position_m}\n", k as f64 * 1e-3));
    }
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The reference starts at 0 m; a profile at 4 mm, if ever applied, shows in yd.
const AT_ZERO: &str = "[reference]\nkind = \"constant\"\nposition_m = 0.0\nblend_s = 0.1";

#[test]
fn a_command_not_applied_by_its_deadline_is_never_applied() {
    let d = start("late", AT_ZERO, "", 30.0);
    let mut c = Client::connect(&d);
    c.wait_for("valve enabled", |s| s.state == ENABLED && s.flags & FLAG_VALVE_ENABLE != 0);
    // The 0.1 s blend from the start position (20 mm) to 0 is over: from here on yd is 0 unless
    // the late reference acts (the check below saw the blend's tail, yd 1.3 mm at cycle 79).
    c.wait_for("blend done", |s| s.yd_m == 0.0);
    let dir = tempfile::tempdir().unwrap();
    // 300 000 rows: tens of ms to read and check, far past a 1 ms deadline.
    let csv = profile(dir.path(), "long.csv", 300_000, 0.004);
    let (code, out, err) =
        d.ctl(&["reference", "--csv", csv.to_str().unwrap(), "--timeout-ms", "1"]);
    assert_eq!(code, 3, "stdout {out} stderr {err}");
    // Watch for 1.5 s: the demand never leaves 0 (applied, it would blend to 4 mm in 0.1 s).
    let t0 = Instant::now();
    let before = c.latest().cycle;
    while t0.elapsed() < Duration::from_millis(1500) {
        let s = c.latest();
        assert_eq!(s.yd_m, 0.0, "the timed-out reference was applied later, at cycle {}", s.cycle);
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(c.latest().cycle > before + 500, "the loop ran meanwhile");
    assert!(
        out.contains("timeout: not applied") || err.contains("will not act on this one"),
        "the answer says it was not applied: {out} {err}"
    );
    // With time enough, the same file is applied.
    let (code, out, err) =
        d.ctl(&["reference", "--csv", csv.to_str().unwrap(), "--timeout-ms", "5000"]);
    assert_eq!(code, 0, "stdout {out} stderr {err}");
    c.wait_for("the profile applied", |s| s.yd_m == 0.004);
}

#[test]
fn size_limits_refuse_a_long_profile_and_a_long_table_at_once() {
    let d = start("size", AT_ZERO, "", 30.0);
    let mut c = Client::connect(&d);
    c.wait_for("valve enabled", |s| s.state == ENABLED);
    let dir = tempfile::tempdir().unwrap();
    // 1.3 million rows, about 19 MiB: beyond the 8 MiB a profile may have.
    let csv = profile(dir.path(), "huge.csv", 1_300_000, 0.004);
    let (code, out, err) = d.ctl(&["reference", "--csv", csv.to_str().unwrap()]);
    assert_eq!(code, 1, "rejected: stdout {out} stderr {err}");
    assert!(out.contains("huge.csv is 1") && out.contains("at most 8 MiB"), "{out}");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(c.latest().yd_m, 0.0, "nothing changed");
    // A [reference] table longer than a request holds is refused by ehs-ctl, exit 2.
    let comps: Vec<String> = (0..60)
        .map(|k| {
            format!(
                "{{ amplitude_m = 0.000{k:02}1, frequency_hz = {}.25, phase_rad = 0.0 }}",
                k + 1
            )
        })
        .collect();
    let table = format!("[reference]\nkind = \"multisine\"\ncomponents = [{}]\n", comps.join(", "));
    let f = dir.path().join("long.toml");
    std::fs::write(&f, table).unwrap();
    let (code, _, err) = d.ctl(&["reference", "--file", f.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("a request carries at most 2048"), "{err}");
}

#[test]
fn rejects_are_counted_and_every_answer_carries_the_loops_state() {
    let d = start("fresh", "", "", 30.0);
    let mut c = Client::connect(&d);
    c.wait_for("valve enabled", |s| s.state == ENABLED && s.flags & FLAG_VALVE_ENABLE != 0);
    let status = |d: &Daemon| {
        let (code, out, err) = d.ctl(&["status", "--json"]);
        assert_eq!(code, 0, "{err}");
        serde_json::from_str::<serde_json::Value>(&out).unwrap()
    };
    let rejected = |v: &serde_json::Value| v["status"]["commands_rejected"].as_u64().unwrap();
    let r0 = rejected(&status(&d));
    // Two validation rejects (unknown key, not TOML) and one the loop refuses (nothing to reset).
    for text in ["kk = 1.0", "k1 = "] {
        let r = c.send(set_gains(0, text));
        assert_eq!(r.command_result(), Some(CommandResult::Rejected), "{text}");
        assert_eq!(r.state, ENABLED, "the loop's state, not a default");
    }
    assert_eq!(c.cmd(CommandKind::ResetFault).command_result(), Some(CommandResult::Rejected));
    let t0 = Instant::now();
    while rejected(&status(&d)) < r0 + 3 {
        assert!(t0.elapsed() < Duration::from_secs(5), "commands_rejected: {}", status(&d));
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(rejected(&status(&d)), r0 + 3);

    // Gains for the controller not running are stored; the answer is the loop's, now.
    assert_eq!(c.cmd(CommandKind::Hold).command_result(), Some(CommandResult::Ok));
    let seen = c.wait_for("held", |s| s.flags & FLAG_HOLD != 0).cycle;
    let r = c.send(set_gains(1, "kp_per_s = 5.0"));
    assert_eq!(r.command_result(), Some(CommandResult::Ok), "{}", r.message());
    assert!(r.message().contains("gains stored"), "{}", r.message());
    assert_eq!((r.state, r.controller), (ENABLED, 0));
    assert_ne!(r.flags & STATUS_HOLD, 0, "the hold flag of the loop: {:#x}", r.flags);
    assert!(r.cycle >= seen, "cycle {} is older than {seen}, seen before the request", r.cycle);
}
