//! ehs-supervisor and ehs-ctl with the real ehsd on its simulation bus (unique instance,
//! temp root per test): a supervisor limit interlocks the daemon and `ehs-ctl reset` re-enables
//! it; kill -9 and restart of the supervisor leaves the loop undisturbed; with
//! `supervisor_timeout_ms` the daemon interlocks when the supervisor disappears.
//!
//! No timing asserts (the host stalls for milliseconds now and then): states, bits and counts.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{json_lines, opts, run_with_timeout, terminate, unique};
use ehsd::telemetry::sample::FLAG_INTERLOCK;
use ehsd::telemetry::services::{self, ServiceNames};
use ehsd::telemetry::TelemetrySample;

const STATE_ENABLED: u8 = 2;
const STATE_FAULT: u8 = 3;
/// `FaultKind::Interlock` and `FaultKind::SupervisorLost`.
const FAULT_INTERLOCK: u16 = 1 << 7;
const FAULT_SUPERVISOR_LOST: u16 = 1 << 8;

struct Axis {
    dir: tempfile::TempDir,
    inst: String,
    config: std::path::PathBuf,
}

impl Axis {
    /// A shared config file: sim bus, this test's instance and root, plus `extra`.
    fn new(tag: &str, extra: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let inst = unique(tag);
        let config = dir.path().join("ehsd.toml");
        let text = format!(
            "[safety]\nstart_enabled = true\n[telemetry]\ninstance = \"{inst}\"\nroot_path = \"{}\"\n{extra}",
            dir.path().display()
        );
        std::fs::write(&config, text).unwrap();
        Self { dir, inst, config }
    }

    fn ehsd(&self, secs: f64) -> Child {
        Command::new(env!("CARGO_BIN_EXE_ehsd"))
            .args(["--config", self.config.to_str().unwrap(), "--duration", &secs.to_string()])
            .env_remove("EHSD_IPC_ROOT")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    fn supervisor(&self) -> Child {
        Command::new(env!("CARGO_BIN_EXE_ehs-supervisor"))
            .args(["--config", self.config.to_str().unwrap()])
            .env_remove("EHSD_IPC_ROOT")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    fn ctl(&self, args: &[&str]) -> std::process::Output {
        let mut c = Command::new(env!("CARGO_BIN_EXE_ehs-ctl"));
        c.args(["--config", self.config.to_str().unwrap()]).args(args).env_remove("EHSD_IPC_ROOT");
        run_with_timeout(&mut c, Duration::from_secs(10))
    }

    fn names(&self) -> ServiceNames {
        ServiceNames::new(&self.inst).unwrap()
    }
}

/// Telemetry in the test process.
struct Watch {
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    sub: iceoryx2::port::subscriber::Subscriber<
        iceoryx2::prelude::ipc::Service,
        TelemetrySample,
        (),
    >,
    /// Every sample received, in order.
    seen: Vec<TelemetrySample>,
}

impl Watch {
    fn new(dir: &Path, names: &ServiceNames) -> Self {
        let node = services::create_node("e2e-watch", &opts(dir)).unwrap();
        let svc = services::telemetry_service(&node, names).unwrap();
        let sub = svc.subscriber_builder().create().unwrap();
        Self { _node: node, sub, seen: Vec::new() }
    }

    fn drain(&mut self) {
        while let Some(s) = self.sub.receive().unwrap() {
            self.seen.push(*s);
        }
    }

    /// Waits until a sample satisfies `f`; returns it.
    fn until(
        &mut self,
        what: &str,
        timeout: Duration,
        f: impl Fn(&TelemetrySample) -> bool,
    ) -> TelemetrySample {
        let t0 = Instant::now();
        let mut from = self.seen.len();
        loop {
            self.drain();
            if let Some(s) = self.seen[from..].iter().find(|s| f(s)) {
                return *s;
            }
            from = self.seen.len();
            assert!(
                t0.elapsed() < timeout,
                "{what}: not within {timeout:?} (last: {:?})",
                self.seen.last()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Keeps draining for `d`.
    fn for_(&mut self, d: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < d {
            self.drain();
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

fn enabled(s: &TelemetrySample) -> bool {
    s.state == STATE_ENABLED && s.flags & FLAG_INTERLOCK == 0
}

#[test]
fn a_supervisor_position_limit_interlocks_and_ehs_ctl_resets_it() {
    // The paper's low demand goes from 20 mm up past 50 mm within a few seconds.
    let axis = Axis::new(
        "trip",
        "[supervisor.position]\nmax_m = 0.035\nmin_m = -0.1\naction = \"interlock\"\ndebounce_samples = 3\nhysteresis_m = 0.01\n",
    );
    let mut watch = Watch::new(axis.dir.path(), &axis.names());
    let daemon = axis.ehsd(30.0);
    let sup = axis.supervisor();
    watch.until("enabled", Duration::from_secs(10), enabled);
    let t0 = Instant::now();
    let tripped = watch.until("interlock", Duration::from_secs(15), |s| {
        s.state == STATE_FAULT
            && s.flags & FLAG_INTERLOCK != 0
            && s.fault_bits & FAULT_INTERLOCK != 0
    });
    assert!(tripped.x1_meas_m > 0.034, "interlocked at {} m", tripped.x1_meas_m);
    eprintln!("interlocked {:?} after enable at x = {:.4} m", t0.elapsed(), tripped.x1_meas_m);
    // The valve is safe from then on.
    watch.for_(Duration::from_millis(200));
    let after: Vec<_> = watch.seen.iter().filter(|s| s.cycle > tripped.cycle).collect();
    assert!(
        !after.is_empty()
            && after.iter().all(|s| s.flags & ehsd::telemetry::sample::FLAG_VALVE_ENABLE == 0)
    );

    let status = axis.ctl(&["status", "--json"]);
    assert_eq!(status.status.code(), Some(0), "{}", String::from_utf8_lossy(&status.stderr));
    let v: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    assert_eq!(v["state"], "fault");
    assert!(v["faults"].as_array().unwrap().contains(&"interlock".into()), "{v}");

    // Right after the trip the piston is still beyond the supervisor's re-arm level (max_m less
    // the hysteresis, 25 mm): reset is refused
    // with the reason (issue 14: a reset at 32.8 mm against max_m = 0.015 re-enabled the axis).
    eprintln!("before reset x = {:.4} m", watch.seen.last().unwrap().x1_meas_m);
    let reset = axis.ctl(&["reset"]);
    let said = String::from_utf8_lossy(&reset.stdout).into_owned();
    assert_eq!(reset.status.code(), Some(1), "reset while violated: {said}");
    assert!(said.contains("supervisor.position.max_m"), "{said}");
    // The load spring brings the centred piston back inside by the hysteresis; then it is taken.
    let t_reset = Instant::now();
    loop {
        let reset = axis.ctl(&["reset"]);
        if reset.status.code() == Some(0) {
            break;
        }
        assert!(t_reset.elapsed() < Duration::from_secs(20), "reset never accepted");
        std::thread::sleep(Duration::from_millis(200));
    }
    // A reset is no enable: the valve stays off until `ehs-ctl enable`.
    watch.for_(Duration::from_millis(300));
    assert!(!enabled(watch.seen.last().unwrap()), "enabled without `enable`");
    let en = axis.ctl(&["enable"]);
    assert_eq!(en.status.code(), Some(0), "{}", String::from_utf8_lossy(&en.stdout));
    let back = watch.until("re-enabled after reset and enable", Duration::from_secs(5), enabled);
    assert!(back.cycle > tripped.cycle);

    let sup_out = terminate(sup);
    let _ = terminate(daemon);
    let summary = json_lines(&sup_out.stdout).pop().expect("supervisor summary");
    assert!(summary["trips"]["position"].as_u64().unwrap() >= 1, "{summary}");
    assert!(summary["actions"]["answered_ok"].as_u64().unwrap() >= 1, "{summary}");
    assert_eq!(summary["actions"]["fallback_engaged"], 0, "{summary}");
}

#[test]
fn kill_9_and_restart_of_the_supervisor_leaves_the_loop_undisturbed() {
    let axis = Axis::new("kill9", "");
    let mut watch = Watch::new(axis.dir.path(), &axis.names());
    let daemon = axis.ehsd(30.0);
    let mut sup = axis.supervisor();
    let first = watch.until("enabled", Duration::from_secs(10), enabled);
    watch.for_(Duration::from_millis(800));
    sup.kill().unwrap();
    let _ = sup.wait();
    watch.for_(Duration::from_millis(300));
    let sup2 = axis.supervisor();
    watch.for_(Duration::from_millis(1500));
    let sup2_out = terminate(sup2);
    let out = terminate(daemon);
    assert_eq!(out.status.code(), Some(0), "ehsd: {}", String::from_utf8_lossy(&out.stderr));

    let run: Vec<_> = watch.seen.iter().filter(|s| s.cycle >= first.cycle).collect();
    assert!(run.len() > 2000, "{} samples", run.len());
    let gaps = run.windows(2).filter(|w| w[1].cycle != w[0].cycle + 1).count();
    assert_eq!(gaps, 0, "cycles not consecutive");
    assert!(run.iter().all(|s| enabled(s) && s.fault_bits == 0), "the loop left the enabled state");
    let summary = json_lines(&sup2_out.stdout).pop().expect("summary of the restarted supervisor");
    // Every limit stays quiet across the kill and the restart. `overrun_rate` (an indicator
    // only) counts this host's own overruns: on a noisy host it trips with or without a kill.
    let trips = summary["trips"].as_object().unwrap();
    assert!(trips.iter().filter(|(k, _)| *k != "overrun_rate").all(|(_, v)| v == 0), "{summary}");
    assert!(
        summary["telemetry"]["history_skipped"].as_u64().unwrap() > 0,
        "history replayed and skipped"
    );
    assert!(summary["telemetry"]["samples"].as_u64().unwrap() > 500, "{summary}");
}

#[test]
fn with_a_supervisor_timeout_the_daemon_interlocks_when_the_supervisor_dies() {
    // Keys before any table header belong to [telemetry].
    let axis = Axis::new("lost", "supervisor_timeout_ms = 300.0\n");
    let mut watch = Watch::new(axis.dir.path(), &axis.names());
    let mut sup = axis.supervisor();
    std::thread::sleep(Duration::from_millis(300));
    let daemon = axis.ehsd(30.0);
    watch.until("enabled", Duration::from_secs(10), enabled);
    watch.for_(Duration::from_millis(1000));
    assert!(watch.seen.iter().all(|s| s.fault_bits == 0), "faulted while the supervisor was alive");
    sup.kill().unwrap();
    let _ = sup.wait();
    let killed = Instant::now();
    let lost = watch.until("supervisor lost", Duration::from_secs(5), |s| {
        s.state == STATE_FAULT && s.fault_bits & FAULT_SUPERVISOR_LOST != 0
    });
    let dt = killed.elapsed();
    let _ = terminate(daemon);
    assert_eq!(lost.flags & ehsd::telemetry::sample::FLAG_VALVE_ENABLE, 0);
    eprintln!("daemon faulted {dt:?} after the supervisor's kill -9 (supervisor_timeout_ms = 300)");
}
