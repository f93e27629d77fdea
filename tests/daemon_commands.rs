//! The real `ehsd` (simulation bus) with its iceoryx2 services: the test process subscribes
//! to the telemetry and sends commands the way ehs-ctl and ehs-supervisor do, and checks that
//! each one is answered and does what it says in the loop — and that a bad one changes nothing.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ehsd::telemetry::command::SOURCE_OPERATOR;
use ehsd::telemetry::sample::{FLAG_HOLD, FLAG_INTERLOCK, FLAG_VALVE_ENABLE};
use ehsd::telemetry::services::{self, IpcOptions, ServiceNames};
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
        let r = c.send(
            CommandRequest::new(CommandKind::SetGains, SOURCE_OPERATOR)
                .with_arg(0)
                .with_text(text)
                .unwrap(),
        );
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
