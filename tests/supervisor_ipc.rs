//! ehs-supervisor against synthetic telemetry published by the test process and a fake
//! daemon's command server: a position limit with action interlock sends Interlock; stale
//! telemetry trips, its unanswered interlock is reported; the heartbeat runs at 10 Hz.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{json_lines, opts, terminate, unique, Answer, FakeDaemon};
use ehsd::rt::monotonic_now;
use ehsd::supervisor::rules::Limit;
use ehsd::telemetry::command::SOURCE_SUPERVISOR;
use ehsd::telemetry::sample::FLAG_INTERLOCK;
use ehsd::telemetry::services::{self, ServiceNames};
use ehsd::telemetry::status::{ActionLevel, STATUS_INTERLOCK};
use ehsd::telemetry::{
    CommandKind, CommandResponse, CommandResult, SupervisorHeartbeat, TelemetrySample,
};

struct Rig {
    dir: tempfile::TempDir,
    inst: String,
}

impl Rig {
    fn new(tag: &str) -> Self {
        Self { dir: tempfile::tempdir().unwrap(), inst: unique(tag) }
    }

    fn names(&self) -> ServiceNames {
        ServiceNames::new(&self.inst).unwrap()
    }

    fn spawn(&self, config: &str) -> Child {
        let f = self.dir.path().join("sup.toml");
        std::fs::write(&f, config).unwrap();
        Command::new(env!("CARGO_BIN_EXE_ehs-supervisor"))
            .args([
                "--config",
                f.to_str().unwrap(),
                "--instance",
                &self.inst,
                "--root",
                self.dir.path().to_str().unwrap(),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }
}

fn sample(cycle: u64, x: f64, flags: u8) -> TelemetrySample {
    TelemetrySample {
        cycle,
        time_ns: monotonic_now(),
        x1_meas_m: x,
        p_a_pa: 5e6,
        p_b_pa: 4e6,
        state: 2,
        flags,
        version: 1,
        ..Default::default()
    }
}

/// Waits for the supervisor's first heartbeat (it is up and watching).
fn wait_for_heartbeat(dir: &Path, names: &ServiceNames) -> SupervisorHeartbeat {
    let node = services::create_node("hb-wait", &opts(dir)).unwrap();
    let svc = services::heartbeat_service(&node, names).unwrap();
    let sub = svc.subscriber_builder().create().unwrap();
    let t0 = Instant::now();
    loop {
        if let Some(h) = sub.receive().unwrap() {
            return *h;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no heartbeat");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn interlocked() -> Answer {
    let mut r = CommandResponse::new(CommandResult::Ok, "interlock latched");
    r.flags = STATUS_INTERLOCK;
    r.state = 3;
    Answer::With(r)
}

#[test]
fn a_position_limit_with_action_interlock_sends_interlock_once() {
    let rig = Rig::new("pos");
    let daemon = FakeDaemon::start(rig.dir.path(), &rig.inst, interlocked());
    let node = services::create_node("fake-telemetry", &opts(rig.dir.path())).unwrap();
    let tel = services::telemetry_service(&node, &rig.names()).unwrap();
    let publisher = tel.publisher_builder().create().unwrap();
    // History the supervisor must not act on: far beyond the limit, published before it started.
    for k in 0..50 {
        publisher.send_copy(sample(k, 0.5, 0)).unwrap();
    }
    let child = rig.spawn(
        "[supervisor.position]\nmax_m = 0.05\naction = \"interlock\"\ndebounce_samples = 3\n",
    );
    wait_for_heartbeat(rig.dir.path(), &rig.names());
    // A ramp through the limit at 1 kHz; from the interlock on, the daemon reports it.
    let mut interlock = 0;
    let mut first_req = None;
    for k in 0..400u64 {
        let x = 0.03 + 0.0001 * k as f64; // crosses 0.05 m at k = 200
        publisher.send_copy(sample(100 + k, x, interlock)).unwrap();
        if let Ok(r) = daemon.requests.try_recv() {
            first_req.get_or_insert((k, r));
            interlock = FLAG_INTERLOCK;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let (k, req) = first_req.expect("no request reached the daemon");
    assert_eq!((req.command_kind(), req.source), (Some(CommandKind::Interlock), SOURCE_SUPERVISOR));
    assert!((202..260).contains(&k), "requested at sample {k}: the third beyond 0.05 m is 202");
    assert!(daemon.requests.try_recv().is_err(), "one interlock per trip");
    let out = terminate(child);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let summary = json_lines(&out.stdout).pop().expect("summary line");
    assert_eq!(summary["trips"]["position"], 1, "{summary}");
    assert_eq!(summary["actions"]["interlock_sent"], 1);
    assert_eq!(summary["actions"]["answered_ok"], 1);
    assert_eq!(summary["actions"]["fallback_engaged"], 0);
    assert_eq!(summary["telemetry"]["history_skipped"], 50, "{summary}");
    assert_eq!(summary["active_limits"], serde_json::json!(["position"]));
    let events = json_lines(&out.stderr);
    let trip = events.iter().find(|e| e["event"] == "trip").expect("trip event");
    assert_eq!(
        (trip["limit"].as_str(), trip["action"].as_str()),
        (Some("position"), Some("interlock"))
    );
    assert!(trip["value"].as_f64().unwrap() > 0.05);
    assert!(events.iter().any(|e| e["event"] == "interlock_confirmed"));
}

#[test]
fn stale_telemetry_trips_and_an_unanswered_interlock_is_reported() {
    let rig = Rig::new("stale");
    let daemon = FakeDaemon::start(rig.dir.path(), &rig.inst, Answer::Never);
    let node = services::create_node("fake-telemetry", &opts(rig.dir.path())).unwrap();
    let tel = services::telemetry_service(&node, &rig.names()).unwrap();
    let publisher = tel.publisher_builder().create().unwrap();
    let hb_svc = services::heartbeat_service(&node, &rig.names()).unwrap();
    let hb = hb_svc.subscriber_builder().create().unwrap();
    let child = rig.spawn("[supervisor]\ntelemetry_timeout_ms = 50\ncommand_timeout_ms = 80\n");
    wait_for_heartbeat(rig.dir.path(), &rig.names());
    let mut hung = Instant::now();
    for k in 0..200 {
        publisher.send_copy(sample(k, 0.0, 0)).unwrap();
        hung = Instant::now();
        std::thread::sleep(Duration::from_millis(1));
    }
    // The daemon hangs from here: no more telemetry, no answers.
    assert!(
        daemon.next_request(Duration::from_millis(20)).is_none(),
        "nothing wrong while it flows"
    );
    let req = daemon
        .next_request(Duration::from_secs(2))
        .expect("no interlock after the telemetry stopped");
    let detect = hung.elapsed();
    assert_eq!(req.command_kind(), Some(CommandKind::Interlock));
    assert!(detect >= Duration::from_millis(50), "before the timeout: {detect:?}");
    std::thread::sleep(Duration::from_millis(300));
    let mut last = None;
    while let Some(h) = hb.receive().unwrap() {
        last = Some(*h);
    }
    let h = last.expect("heartbeats");
    assert_ne!(h.active_limits & Limit::Stale.bit(), 0, "stale bit in the heartbeat");
    assert_eq!(h.level, ActionLevel::Interlock as u8);
    assert_eq!(h.last_cycle, 199);
    let out = terminate(child);
    let summary = json_lines(&out.stdout).pop().expect("summary");
    assert_eq!(summary["trips"]["stale_telemetry"], 1, "{summary}");
    assert!(summary["actions"]["timeouts"].as_u64().unwrap() >= 2, "retried: {summary}");
    assert_eq!(summary["fallback_available"], false);
    let events = json_lines(&out.stderr);
    assert!(events.iter().any(|e| e["event"] == "timeout" && e["command"] == "interlock"));
    assert!(events.iter().any(|e| e["event"] == "fallback_unavailable"), "{events:?}");
    eprintln!("stale detected and interlock requested {detect:?} after the last sample");
}

#[test]
fn heartbeat_runs_at_10_hz() {
    let rig = Rig::new("hb");
    let child = rig.spawn("");
    let first = wait_for_heartbeat(rig.dir.path(), &rig.names());
    let node = services::create_node("hb", &opts(rig.dir.path())).unwrap();
    let svc = services::heartbeat_service(&node, &rig.names()).unwrap();
    let sub = svc.subscriber_builder().create().unwrap();
    let mut beats = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        while let Some(h) = sub.receive().unwrap() {
            beats.push(*h);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid = child.id();
    let _ = terminate(child);
    assert_eq!(first.pid, pid);
    assert!((16..=24).contains(&beats.len()), "{} beats in 2 s", beats.len());
    assert!(beats.windows(2).all(|w| w[1].seq == w[0].seq + 1), "consecutive seq");
    let span_s = (beats.last().unwrap().time_ns - beats[0].time_ns) as f64 * 1e-9;
    let rate = (beats.len() - 1) as f64 / span_s;
    assert!((9.0..=11.0).contains(&rate), "{rate} Hz");
    assert!(beats
        .iter()
        .all(|h| h.level == ActionLevel::Ok as u8 && h.active_limits == 0 && h.version == 1));
    eprintln!("heartbeat {rate:.2} Hz");
}

#[test]
fn a_bad_config_exits_2_naming_the_key() {
    let rig = Rig::new("bad");
    let child = rig.spawn("[supervisor.pressure]\nmax_pa = -1\n");
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("supervisor.pressure.max_pa"));
}
