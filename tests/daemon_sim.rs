//! The `ehsd` binary end to end on its built-in simulation bus (the host has no CAN), plus an
//! in-process check that one cycle over the sim bus does not allocate.
//!
//! No timing asserts: this host stalls for milliseconds now and then (platform notes). Cycle
//! counts are checked loosely and tracking errors with margins measured here (docs/daemon.md).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use ehsd::bus::{Bus, SimBus};
use ehsd::can::{Codec, FrameKind};
use ehsd::config::AxisConfig;
use ehsd::cycle::{Cycle, DaemonState};
use serde_json::Value;

#[global_allocator]
static ALLOC: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

const EHSD: &str = env!("CARGO_BIN_EXE_ehsd");

/// Writes `toml` into a fresh temp dir; returns the dir (keep it alive) and the file path.
/// Telemetry gets its own instance and iceoryx2 root in that dir (tests run in parallel).
fn config_file(toml: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ehsd.toml");
    let toml = if toml.contains("[telemetry]") {
        toml.to_owned()
    } else {
        let n = dir.path().file_name().unwrap().to_string_lossy().replace(['.', '/'], "");
        format!(
            "{toml}\n[telemetry]\ninstance = \"t{n}\"\nroot_path = \"{}/iox2\"\n",
            dir.path().display()
        )
    };
    std::fs::write(&path, toml).unwrap();
    (dir, path)
}

/// Auto-enable, as on an unattended test bench: these lockstep tests are about the loop.
fn bench(mut c: AxisConfig) -> AxisConfig {
    c.safety.start_enabled = true;
    c
}

fn run_ehsd(args: &[&str]) -> Output {
    Command::new(EHSD).args(args).output().expect("ehsd runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The JSON status: the last stdout line.
fn status_of(o: &Output) -> Value {
    let out = text(&o.stdout);
    let line =
        out.lines().last().unwrap_or_else(|| panic!("no stdout; stderr:\n{}", text(&o.stderr)));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("bad status JSON {e}: {line}"))
}

/// Runs a config for `secs` and returns (exit code, status).
fn run_for(toml: &str, secs: f64) -> (i32, Value) {
    let (_dir, path) = config_file(toml);
    let o = run_ehsd(&["--config", path.to_str().unwrap(), "--duration", &secs.to_string()]);
    let status = status_of(&o);
    (o.status.code().expect("exited, not killed"), status)
}

fn u(v: &Value, ptr: &str) -> u64 {
    v.pointer(ptr).and_then(Value::as_u64).unwrap_or_else(|| panic!("{ptr} missing in {v}"))
}

fn f(v: &Value, ptr: &str) -> f64 {
    v.pointer(ptr).and_then(Value::as_f64).unwrap_or_else(|| panic!("{ptr} missing in {v}"))
}

fn s<'a>(v: &'a Value, ptr: &str) -> &'a str {
    v.pointer(ptr).and_then(Value::as_str).unwrap_or_else(|| panic!("{ptr} missing in {v}"))
}

/// The last valve frame the simulated amplifier received was the safe setpoint.
fn assert_last_valve_safe(st: &Value) {
    assert_eq!(s(st, "/bus/sim/last_valve/mode"), "Safe", "{st}");
    assert_eq!(st.pointer("/bus/sim/last_valve/enable"), Some(&Value::Bool(false)));
    assert_eq!(f(st, "/bus/sim/last_valve/command_v"), 0.0);
}

/// Max |e| over the last second: under 0.1 mm when the host kept time (no wake-up later than
/// 1 ms); after a host stall of several ms the valve held one command that long, so only a
/// loose 1 mm (a broken loop is off by far more). The deterministic bound is the lockstep test.
fn assert_tracking(st: &Value) {
    let e1 = f(st, "/tracking/max_abs_last_1s_m");
    let stalled = f(st, "/latency/max_us") > 1000.0 || u(st, "/missed_cycles") > 0;
    let bound = if stalled { 1e-3 } else { 1e-4 };
    assert!(
        e1 < bound,
        "max |e| over the last second {e1} m (bound {bound}); latency {}",
        st["latency"]
    );
}

/// Best effort RT so the tests also run unprivileged; the paper's low demand, 1 s blend.
/// Auto-enable (as on a test bench): these tests are about the loop, not the operator.
const BASE: &str = "[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n";

#[test]
fn sim_run_tracks_the_paper_demand_without_fault() {
    let (code, st) = run_for(BASE, 3.0);
    assert_eq!(code, 0, "{st}");
    assert_eq!(s(&st, "/exit_reason"), "duration");
    assert_eq!(s(&st, "/state"), "enabled");
    assert!(st["fault"].is_null());
    // Cycles: 3000 grid periods, fewer by the ones a host stall skipped.
    let (cycles, missed) = (u(&st, "/cycles"), u(&st, "/missed_cycles"));
    assert_eq!(cycles + missed, 3000, "{st}");
    // Enabled from the first cycle after the first sensor sample, and the plant followed.
    assert_eq!(u(&st, "/enabled_cycle"), 0);
    // Free-running sensors: a frame per period, also for periods a stall skipped.
    assert_eq!(u(&st, "/frames_accepted_position"), u(&st, "/bus/sim/sensor_samples"));
    assert_eq!(u(&st, "/bus/sim/sensor_samples"), 3000);
    assert_eq!(u(&st, "/rejects/bad_crc"), 0);
    // Measured here: 5–10 µm in the last second without stalls.
    assert_tracking(&st);
    // The sim amplifier saw every setpoint and ended on the shutdown one.
    assert_eq!(u(&st, "/bus/sim/valve_frames"), cycles + 1);
    assert_last_valve_safe(&st);
    assert!(st["rt"]["policy"].is_string());
}

#[test]
fn sigterm_sends_the_safe_setpoint_and_exits_0() {
    let (_dir, path) = config_file(BASE);
    let status_path = path.with_file_name("status.json");
    let child = Command::new(EHSD)
        .args(["--config", path.to_str().unwrap(), "--status-json", status_path.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "stderr:\n{}", text(&o.stderr));
    let st = status_of(&o);
    assert_eq!(s(&st, "/exit_reason"), "signal");
    assert!(u(&st, "/cycles") > 500, "ran a while before the signal: {st}");
    // Enabled until the signal, then the safe setpoint was the last frame on the bus.
    assert_eq!(s(&st, "/state"), "enabled");
    assert_eq!(st.pointer("/bus/sim/last_valve/counter"), st.pointer("/last_setpoint/counter"));
    assert_last_valve_safe(&st);
    // --status-json holds the same report.
    let file: Value =
        serde_json::from_str(&std::fs::read_to_string(&status_path).unwrap()).unwrap();
    assert_eq!(file["cycles"], st["cycles"]);
}

#[test]
fn stopped_sensors_latch_a_stale_fault_within_n_plus_1_cycles() {
    let toml = format!("{BASE}stale_cycles = 3\n[sim]\nstop_sensors_after_s = 1.0\n");
    let (code, st) = run_for(&toml, 2.0);
    assert_eq!(code, 3, "a latched fault exits 3: {st}");
    assert_eq!(s(&st, "/state"), "fault");
    assert_eq!(s(&st, "/fault"), "stale_position");
    let (last, at) = (u(&st, "/last_position_cycle"), u(&st, "/fault_cycle"));
    let missed = u(&st, "/missed_cycles");
    // Age is counted on the pacer's grid: exactly N+1 periods after the last sample, later only
    // if a host stall skipped the cycle that would have seen it.
    assert!(at >= last + 4, "fault at {at}, last sample {last}: too early");
    assert!(at <= last + 4 + missed, "fault at {at}, last sample {last}, {missed} missed");
    assert!((900..=1100).contains(&last), "sensors stopped near 1 s: last sample in cycle {last}");
    assert!(st["bus"]["sim"]["sensors_stopped"].as_bool().unwrap());
    // Safe setpoints from the fault on, and the last one safe as well.
    assert_last_valve_safe(&st);
    assert_eq!(s(&st, "/exit_reason"), "duration", "on_fault = latch keeps running");
}

#[test]
fn with_the_default_config_stopped_sensors_give_the_safe_setpoint_in_the_third_cycle() {
    let toml = format!("{BASE}[sim]\nstop_sensors_after_s = 1.0\n");
    let (code, st) = run_for(&toml, 1.5);
    assert_eq!(code, 3, "{st}");
    let (last, at) = (u(&st, "/last_position_cycle"), u(&st, "/fault_cycle"));
    let missed = u(&st, "/missed_cycles");
    assert!(
        at >= last + 3 && at <= last + 3 + missed,
        "fault at {at}, last sample {last}, {missed} missed"
    );
    assert_last_valve_safe(&st);
}

#[test]
fn on_fault_exit_stops_at_once() {
    let toml = format!("{BASE}on_fault = \"exit\"\n[sim]\nstop_sensors_after_s = 0.5\n");
    let (code, st) = run_for(&toml, 5.0);
    assert_eq!(code, 3);
    assert_eq!(s(&st, "/exit_reason"), "fault");
    assert!(u(&st, "/cycles") < 1000, "{st}");
    assert_last_valve_safe(&st);
}

#[test]
fn corrupted_frames_are_rejected_by_kind_and_the_loop_keeps_running() {
    let toml = format!("{BASE}[sim]\ncorrupt_every = 7\n");
    let (code, st) = run_for(&toml, 2.0);
    assert_eq!(code, 0, "{st}");
    assert!(st["fault"].is_null(), "{st}");
    assert_eq!(s(&st, "/state"), "enabled");
    let corrupted = u(&st, "/bus/sim/corrupted_frames");
    assert!(corrupted > 200, "{corrupted}");
    assert_eq!(u(&st, "/rejects/bad_crc"), corrupted, "every corrupted frame rejected as bad_crc");
    // Each leaves a counter gap (exact unless a >32 ms stall overflowed the sim queue).
    let skipped = u(&st, "/rejects/skipped_counter");
    assert!(skipped.abs_diff(corrupted) <= 2, "{skipped} gaps for {corrupted} corrupted frames");
    assert!(u(&st, "/frames_lost") >= corrupted);
    assert_eq!(u(&st, "/rejects/unknown_id") + u(&st, "/rejects/wrong_dlc"), 0);
    // A cycle runs on a predicted position when its newest position frame was the bad one
    // (after a stall a newer good frame may be queued behind it).
    let held = u(&st, "/counters/held_sample_cycles");
    assert!(
        held <= corrupted && held + u(&st, "/missed_cycles") >= corrupted,
        "{held} held cycles"
    );
    // One predicted sample in seven barely matters.
    assert_tracking(&st);
}

#[test]
fn position_limit_trips_and_the_valve_goes_safe() {
    // Demand 10 mm above the 20 mm start, limit at 25 mm: the blend drives the piston through
    // it. (A constant 30 mm would be refused at start: it leaves [limits]. A hold_present offset
    // is relative to the start, so only the measured limit can catch it.)
    let toml = format!(
        "{BASE}[reference]\nkind = \"hold_present\"\noffset_m = 0.01\nblend_s = 1.0\n[limits]\nposition_max_m = 0.025\n"
    );
    let (code, st) = run_for(&toml, 2.0);
    assert_eq!(code, 3, "{st}");
    assert_eq!(s(&st, "/fault"), "position_limit");
    let at = u(&st, "/fault_cycle");
    assert!((200..1000).contains(&at), "tripped during the blend, cycle {at}");
    assert_last_valve_safe(&st);
    // The amplifier followed the controller only until the trip (plant steps with the valve
    // enabled = cycles before the fault), and the piston never got far past the limit: with
    // the valve centred, the load spring pushes it back through the leakage.
    let driven = u(&st, "/bus/sim/driven_steps");
    assert!(driven <= at + 1, "valve enabled for {driven} steps, fault in cycle {at}");
    let x = f(&st, "/bus/sim/plant_position_m");
    assert!(x < 0.026, "piston at {x} m");
}

#[test]
fn sensor_pacing_runs_and_times_out_into_a_fault() {
    let toml = format!("{BASE}[loop]\npacing = \"sensor\"\nsensor_timeout_ms = 5.0\n");
    let (code, st) = run_for(&toml, 2.0);
    assert_eq!(code, 0, "{st}");
    assert_eq!(s(&st, "/state"), "enabled");
    let cycles = u(&st, "/cycles");
    assert!(cycles > 100 && cycles <= 2001, "{cycles} cycles in 2 s: paced by the 1 kHz sensors");
    assert_tracking(&st);

    let toml = format!("{toml}[sim]\nstop_sensors_after_s = 1.0\n");
    let (code, st) = run_for(&toml, 2.0);
    assert_eq!(code, 3, "{st}");
    assert_eq!(s(&st, "/fault"), "sensor_timeout");
    assert_last_valve_safe(&st);
}

#[test]
fn sync_frames_are_sent_when_asked() {
    let toml = format!("{BASE}[loop]\nsend_sync = true\nstatus_every_cycles = 0\n");
    let (code, st) = run_for(&toml, 1.0);
    assert_eq!(code, 0);
    let cycles = u(&st, "/cycles");
    assert_eq!(u(&st, "/bus/sim/sync_frames"), cycles);
    assert_eq!(u(&st, "/bus/sim/status_frames"), 0);
    assert_eq!(
        u(&st, "/tx/sent"),
        2 * cycles + 1,
        "sync + setpoint per cycle, + the shutdown setpoint"
    );
}

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[test]
fn check_config_accepts_the_shipped_file_and_names_bad_fields() {
    let o = run_ehsd(&["--check-config", repo_file("config/ehsd.toml").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("bus: sim"), "{}", text(&o.stdout));

    for (toml, field) in [
        ("[loop]\nrate_hz = 0\n", "loop.rate_hz"),
        ("[loop]\nrate = 1000\n", "rate"),
        ("[bus]\nkind = \"serial\"\n", "serial"),
        ("[limits]\nposition_max_m = -0.5\n", "limits.position_min_m"),
        ("[safety]\nstale_cycles = 0\n", "safety.stale_cycles"),
        ("[sim]\ncorrupt_every = 0\n", "sim.corrupt_every"),
        ("[can]\nvalve_id = 0x900\n", "can:"),
        ("[reference]\nkind = \"sine\"\namplitude_m = 0.01\n", "frequency_hz"),
        ("[controller.ppc]\nk1 = -3\n", "controller.ppc.gains.k1"),
        ("[rt]\nfifo_priority = 120\n", "rt.fifo_priority"),
    ] {
        let (_dir, path) = config_file(toml);
        let o = run_ehsd(&["--check-config", path.to_str().unwrap()]);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{toml}: {err}");
        assert!(err.contains(field), "{toml}: error does not name {field}: {err}");
        assert!(err.contains("ehsd.toml"), "error names the file: {err}");
    }
    let o = run_ehsd(&["--check-config", "/nonexistent/ehsd.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("/nonexistent/ehsd.toml"));
}

#[test]
fn help_explains_the_modes() {
    let o = run_ehsd(&["--help"]);
    assert_eq!(o.status.code(), Some(0));
    let h = text(&o.stdout);
    for word in ["--config", "--check-config", "--duration", "--status-json", "Exit codes"] {
        assert!(h.contains(word), "--help lacks {word}:\n{h}");
    }
    assert_eq!(run_ehsd(&[]).status.code(), Some(2), "a mode is required");
}

/// One cycle over the sim bus, as the loop runs it, in lockstep (no clock).
fn one_cycle(cycle: &mut Cycle, bus: &mut SimBus, k: u64) -> DaemonState {
    bus.advance(1e-3);
    cycle.begin(k);
    while let Some(fr) = bus.recv() {
        cycle.on_frame(&fr);
    }
    let out = cycle.finish();
    bus.send(&out.valve);
    if let Some(st) = out.status {
        bus.send(&st);
    }
    out.state
}

#[test]
fn lockstep_cycles_over_the_sim_bus_track_and_do_not_allocate() {
    let cfg = bench(AxisConfig::from_toml("").unwrap());
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    for k in 0..100 {
        one_cycle(&mut cycle, &mut bus, k);
    }
    assert_no_alloc::reset_violation_count();
    let mut states = [0u64; 4];
    assert_no_alloc::assert_no_alloc(|| {
        for k in 100..3000 {
            states[one_cycle(&mut cycle, &mut bus, k) as usize] += 1;
        }
    });
    assert_eq!(assert_no_alloc::violation_count(), 0, "the cycle or the sim bus allocated");
    assert_eq!(states[DaemonState::Enabled as usize], 2900);
    // Without stalls the loop tracks to a few µm (the tighter bound the binary tests cannot use).
    let e = cycle.tracking().summary().max_abs_last_1s_m;
    assert!(e < 2e-5, "lockstep max |e| over the last second {e} m");
    // The amplifier got enabled closed-loop setpoints all along.
    let last = bus.record().last_valve.unwrap();
    assert!(last.enable && last.mode == "ClosedLoop");
    assert_eq!(cycle.accepted(FrameKind::Position), 3000);
}

#[test]
fn missing_can_interface_fails_start_up_with_exit_1() {
    let (_dir, path) = config_file(
        "[bus]\nkind = \"can\"\ninterface = \"ehsdnone0\"\n[rt]\npolicy = \"best_effort\"\n",
    );
    let o = run_ehsd(&["--config", path.to_str().unwrap(), "--duration", "0.5"]);
    assert_eq!(o.status.code(), Some(1), "stdout {}", text(&o.stdout));
    let err = text(&o.stderr);
    assert!(err.contains("ehsdnone0"), "names the interface: {err}");
    assert!(o.stdout.is_empty(), "no status line when the loop never ran");
}

#[test]
fn lockstep_with_skipped_periods_keeps_tracking() {
    // A stall every 500 cycles skips 3 periods: the sim plant runs them under the held command
    // with its sensors free-running, and the cycle index jumps, as in the real loop.
    let cfg = bench(AxisConfig::from_toml("").unwrap());
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    let mut k = 0u64;
    while k < 5000 {
        let periods = if k % 500 == 499 { 4 } else { 1 };
        k += periods;
        bus.advance(periods as f64 * 1e-3);
        cycle.begin(k);
        while let Some(fr) = bus.recv() {
            cycle.on_frame(&fr);
        }
        let out = cycle.finish();
        bus.send(&out.valve);
        assert_eq!(out.state, DaemonState::Enabled, "cycle {k}");
    }
    let e = cycle.tracking().summary();
    assert!(
        e.max_abs_last_5s_m < 4e-5,
        "max |e| over the last 5 s with stalls {} m",
        e.max_abs_last_5s_m
    );
}

#[test]
fn lockstep_on_the_uncertain_plant_matches_the_offline_simulator() {
    // Paper Section 4.2: deviations and F_L = 500 sin(2πt) N. ehs-sim gives a steady error
    // (max |e| over the last 5 s of 10 s) of 0.124 mm for PPC on the low demand.
    let toml = "[sim.uncertainty]\ncd = 0.1\nbeta_e = 0.5\nk = 0.5\nb = 0.5\noil_density = -0.1\nctl = 0.2\n\
                [sim.load]\nkind = \"sine\"\namplitude_n = 500.0\nfrequency_hz = 1.0\n";
    let cfg = bench(AxisConfig::from_toml(toml).unwrap());
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    for k in 0..10_000 {
        assert_eq!(one_cycle(&mut cycle, &mut bus, k), DaemonState::Enabled);
    }
    let e = cycle.tracking().summary().max_abs_last_5s_m;
    assert!((0.08e-3..0.17e-3).contains(&e), "steady error {e} m, offline simulator 0.124 mm");
}

#[test]
fn lockstep_behind_a_slow_valve_runs_the_designed_lead_and_tracks_as_offline() {
    // Campaign cylinder #41 (56 kg, a 92 Hz valve under a 54 Hz resonance, 31 % load): the
    // daemon's config with `design = "auto"` gets the lead the design proved, and its cycle
    // puts it between the law and the valve: over the sim bus it tracks the high demand to
    // 0.058 mm over the last 5 s of 10 (offline, 20 s: 0.044 mm; 0.194 mm designed without a
    // lead).
    let c = ehsd::campaign::cylinders(42, 1).swap_remove(41);
    let s = c.scenario(ehsd::scenario::PaperDemand::High, 10.0, 1000.0);
    let (model, truth) = (toml::to_string(&s.model).unwrap(), toml::to_string(&s.plant).unwrap());
    let ehsd::load::LoadSpec::Sine { amplitude_n, .. } = s.load else { panic!("{:?}", s.load) };
    let u = s.uncertainty;
    let toml = format!(
        "[model]\n{model}\n[sim.plant]\n{truth}\n[sim.uncertainty]\ncd = {}\nbeta_e = {}\n\
         k = {}\nb = {}\noil_density = {}\nctl = {}\n[sim.load]\nkind = \"sine\"\n\
         amplitude_n = {amplitude_n}\nfrequency_hz = 1.0\n[controller]\ndesign = \"auto\"\n\
         [reference]\nkind = \"paper_high\"\n",
        u.cd, u.beta_e, u.k, u.b, u.oil_density, u.ctl
    );
    let cfg = bench(AxisConfig::from_toml(&toml).unwrap());
    assert_eq!(cfg.controller.ppc.valve_lead, 3.0, "{:?}", cfg.controller.ppc);
    // The same gains without the lead are not proven: the daemon refuses them (margin 1.08).
    let without = AxisConfig::from_toml(&format!("{toml}[controller.ppc]\nvalve_lead = 1.0\n"));
    let e = without.expect_err("the designed gains without their lead");
    assert!(e.contains("gain margin"), "{e}");
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    for k in 0..10_000 {
        assert_eq!(one_cycle(&mut cycle, &mut bus, k), DaemonState::Enabled, "cycle {k}");
    }
    let e = cycle.tracking().summary().max_abs_last_5s_m;
    assert!(e < 0.07e-3, "steady error {e} m");
}

#[test]
fn lockstep_with_skipped_periods_and_sync_driven_sensors_keeps_tracking() {
    // Sensors answer SYNC only (like ehs-plant --sync): after a stall the newest sample is as
    // old as the stall, and the estimator must be propagated after the correction instead.
    let cfg = bench(
        AxisConfig::from_toml("[loop]\nsend_sync = true\n[sim]\nsensors = \"on_sync\"\n").unwrap(),
    );
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    let sync = cycle.sync_frame();
    let mut k = 0u64;
    while k < 5000 {
        let periods = if k % 500 == 499 { 4 } else { 1 };
        k += periods;
        bus.advance(periods as f64 * 1e-3);
        bus.send(&sync);
        cycle.begin(k);
        while let Some(fr) = bus.recv() {
            cycle.on_frame(&fr);
        }
        let out = cycle.finish();
        bus.send(&out.valve);
        if k > 2 {
            assert_eq!(out.state, DaemonState::Enabled, "cycle {k}");
        }
    }
    assert!(bus.record().sensor_samples < 4990, "samples only on SYNC");
    let e = cycle.tracking().summary();
    assert!(
        e.max_abs_last_5s_m < 4e-5,
        "max |e| over the last 5 s with stalls {} m",
        e.max_abs_last_5s_m
    );
}

#[test]
fn lockstep_tolerates_a_third_of_a_period_of_valve_latency() {
    // Bus and amplifier latency: each new command acts 0.3 ms into its period. Measured:
    // 5 µm over the last second, as without latency; 0.5 ms gives about 40 µm.
    let cfg = bench(AxisConfig::from_toml("[sim]\nvalve_latency_s = 0.3e-3\n").unwrap());
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    for k in 0..4000 {
        assert_eq!(one_cycle(&mut cycle, &mut bus, k), DaemonState::Enabled);
    }
    let e = cycle.tracking().summary().max_abs_last_1s_m;
    assert!(e < 2e-5, "max |e| over the last second {e} m with 0.3 ms valve latency");
}

#[test]
fn hpu_off_latches_supply_pressure_and_reset_waits_for_the_hpu_and_then_for_enable() {
    use ehsd::cycle::{FaultKind, LoopCommand};
    // The HPU is off from 0.2 s to 0.4 s of plant time: p_S reads the tank's 2 bar.
    let cfg = AxisConfig::from_toml(
        "[limits]\nsupply_min_pa = 8e6\nsupply_max_pa = 12e6\n\
         [sim]\nhpu_off_after_s = 0.2\nhpu_on_after_s = 0.4\n",
    )
    .unwrap();
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, *cycle.codec()).unwrap();
    let mut k = 0u64;
    let mut run_to = |cycle: &mut Cycle, bus: &mut SimBus, end: u64| {
        let mut last = DaemonState::Init;
        while k < end {
            last = one_cycle(cycle, bus, k);
            k += 1;
        }
        last
    };
    assert_eq!(run_to(&mut cycle, &mut bus, 50), DaemonState::WaitingForSensors);
    assert!(cycle.apply(LoopCommand::Enable).ok);
    assert_eq!(run_to(&mut cycle, &mut bus, 190), DaemonState::Enabled);
    let driven = bus.record().driven_steps;
    assert!(driven > 100, "the valve was driven while the HPU was on");

    // HPU off -> fault, valve safe (the amplifier centres the spool).
    assert_eq!(run_to(&mut cycle, &mut bus, 250), DaemonState::Fault);
    assert_eq!(cycle.fault(), Some(FaultKind::SupplyPressure));
    let v = bus.record().last_valve.unwrap();
    assert_eq!((v.enable, v.mode, v.command_pct), (false, "Safe", 0.0));
    assert_eq!(bus.applied_command_v(), 0.0);
    let driven_at_fault = bus.record().driven_steps;
    assert!(driven_at_fault < 205, "driven after the fault: {driven_at_fault}");

    // Reset while p_S is still low: refused with the reason and the numbers.
    let a = cycle.apply(LoopCommand::ResetFault);
    assert!(!a.ok, "reset accepted with the HPU off");
    assert!(a.message.contains("limits.supply_min_pa"), "{}", a.message);
    let (p_s, limit) = a.refusal.unwrap();
    assert!((p_s - cfg.sim.plant.pr_pa).abs() <= 500.0 && limit == 8e6, "{p_s} {limit}");

    // HPU on again: reset accepted, but the valve stays off until an explicit enable.
    assert_eq!(run_to(&mut cycle, &mut bus, 420), DaemonState::Fault);
    let a = cycle.apply(LoopCommand::ResetFault);
    assert!(a.ok, "{}", a.message);
    assert_eq!(run_to(&mut cycle, &mut bus, 600), DaemonState::WaitingForSensors);
    let v = bus.record().last_valve.unwrap();
    assert_eq!((v.enable, v.mode), (false, "Off"));
    assert_eq!(bus.record().driven_steps, driven_at_fault, "nothing moved before enable");
    assert!(cycle.apply(LoopCommand::Enable).ok);
    assert_eq!(run_to(&mut cycle, &mut bus, 650), DaemonState::Enabled);
    assert!(bus.record().driven_steps > driven_at_fault);
}
