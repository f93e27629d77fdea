use super::*;
use crate::can::{Reject, ValveMode};

/// Synthetic sensors: position/pressure frames with running counters.
struct Sensors {
    codec: Codec,
    pc: u8,
    qc: u8,
}

impl Sensors {
    fn new() -> Self {
        Self { codec: Codec::default(), pc: 0, qc: 0 }
    }
    fn position(&mut self, x: f64) -> RawFrame {
        let f = self
            .codec
            .encode_position(&PositionSample {
                position_m: x,
                sensor_fault: false,
                counter: self.pc,
            })
            .frame;
        self.pc = next_counter(self.pc);
        f
    }
    fn pressure(&mut self, pa: f64, pb: f64) -> RawFrame {
        let f = self
            .codec
            .encode_pressure(&PressureSample {
                p_a_pa: pa,
                p_b_pa: pb,
                p_s_pa: 10e6,
                counter: self.qc,
            })
            .frame;
        self.qc = next_counter(self.qc);
        f
    }
}

/// A cycle that enables by itself (`safety.start_enabled = true`, a test bench): these
/// tests are about the loop; the operator's enable has its own tests.
fn cycle(toml: &str) -> Cycle {
    let mut c = AxisConfig::from_toml(toml).unwrap();
    c.safety.start_enabled = true;
    Cycle::new(&c).unwrap()
}

/// A cycle as installed: the valve stays off until an `Enable`.
fn cycle_disabled(toml: &str) -> Cycle {
    Cycle::new(&AxisConfig::from_toml(toml).unwrap()).unwrap()
}

/// Runs cycle `k` with the given frames.
fn run(c: &mut Cycle, k: u64, frames: &[RawFrame]) -> CycleOutput {
    c.begin(k);
    for f in frames {
        c.on_frame(f);
    }
    c.finish()
}

fn decode_valve(c: &Cycle, f: &RawFrame) -> ValveSetpoint {
    match c.codec().decode(f) {
        Ok(Decoded::Valve(v)) => v,
        other => panic!("not a valve frame: {other:?}"),
    }
}

#[test]
fn waits_disabled_until_both_sensors_are_fresh() {
    let mut c = cycle("");
    let mut s = Sensors::new();
    let out = run(&mut c, 0, &[]);
    assert_eq!(out.state, DaemonState::WaitingForSensors);
    assert!(!decode_valve(&c, &out.valve).enable);
    // Position alone is not enough.
    let out = run(&mut c, 1, &[s.position(0.02)]);
    assert_eq!(out.state, DaemonState::WaitingForSensors);
    assert_eq!(decode_valve(&c, &out.valve).mode, ValveMode::Off);
    let out = run(&mut c, 2, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Enabled);
    let v = decode_valve(&c, &out.valve);
    assert!(v.enable && v.mode == ValveMode::ClosedLoop);
    assert_eq!(c.enabled_cycle(), Some(2));
}

#[test]
fn installed_default_stays_off_with_fresh_sensors_until_enable() {
    let mut c = cycle_disabled("");
    let mut s = Sensors::new();
    for k in 0..50 {
        let out = run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::WaitingForSensors, "cycle {k}");
        assert!(!decode_valve(&c, &out.valve).enable);
        assert!(c.ready_to_run(), "ready to enable (systemd READY=1), cycle {k}");
    }
    assert!(c.apply(LoopCommand::Enable).ok);
    let out = run(&mut c, 50, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Enabled);
    assert!(decode_valve(&c, &out.valve).enable);
}

#[test]
fn reset_clears_the_fault_but_does_not_enable() {
    let mut c = cycle("");
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    assert!(c.apply(LoopCommand::Interlock).ok);
    assert!(!c.apply(LoopCommand::Enable).ok, "enable refused while latched");
    let a = c.apply(LoopCommand::ResetFault);
    assert!(a.ok, "{}", a.message);
    assert!(a.message.contains("ehs-ctl enable"), "{}", a.message);
    for k in 1..30 {
        let out = run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::WaitingForSensors, "cycle {k}: no re-enable");
        assert!(!decode_valve(&c, &out.valve).enable);
    }
    assert!(c.apply(LoopCommand::Enable).ok);
    assert_eq!(
        run(&mut c, 30, &[s.position(0.02), s.pressure(5e6, 5e6)]).state,
        DaemonState::Enabled
    );
}

#[test]
fn reset_is_refused_while_a_daemon_or_supervisor_limit_is_violated() {
    // Issue 14: interlocked at 32.3 mm against supervisor max_m = 0.015, reset at 32.8 mm.
    let mut c = cycle(
        "[supervisor.position]\nmax_m = 0.015\nhysteresis_m = 0.002\n\
         [supervisor.pressure]\nmax_pa = 10e6\nhysteresis_pa = 1e6\n",
    );
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.0323), s.pressure(5e6, 5e6)]);
    assert!(c.apply(LoopCommand::Interlock).ok);
    run(&mut c, 1, &[s.position(0.0328), s.pressure(5e6, 5e6)]);
    let a = c.apply(LoopCommand::ResetFault);
    assert!(!a.ok);
    assert!(a.message.contains("supervisor.position.max_m"), "{}", a.message);
    let (x, at) = a.refusal.unwrap();
    assert!((x - 0.0328).abs() < 1e-6 && (at - 0.013).abs() < 1e-12, "{x} {at}");
    // Inside max_m but not yet re-armed (the hysteresis band): still refused.
    run(&mut c, 2, &[s.position(0.014), s.pressure(5e6, 5e6)]);
    assert!(!c.apply(LoopCommand::ResetFault).ok);
    // Position fine, pressure above the supervisor's re-arm level.
    run(&mut c, 3, &[s.position(0.01), s.pressure(9.5e6, 1e6)]);
    let a = c.apply(LoopCommand::ResetFault);
    assert!(!a.ok && a.message.contains("supervisor.pressure.max_pa"), "{}", a.message);
    assert_eq!(a.refusal, Some((9.5e6, 9e6)));
    run(&mut c, 4, &[s.position(0.01), s.pressure(5e6, 5e6)]);
    let a = c.apply(LoopCommand::ResetFault);
    assert!(a.ok, "{}", a.message);
    assert_eq!(a.refusal, None);
}

#[test]
fn supply_window_checks_both_bounds_and_nan_only_when_configured() {
    let mut l = LimitsConfig::default();
    assert_eq!(supply_violation(&l, 0.0), None, "off when absent");
    l.supply_min_pa = Some(8e6);
    l.supply_max_pa = Some(12e6);
    assert_eq!(supply_violation(&l, 10e6), None);
    assert_eq!(supply_violation(&l, 8e6), None, "the bound itself is inside");
    assert!(supply_violation(&l, 7.9e6).unwrap().0.contains("supply_min_pa"));
    assert_eq!(supply_violation(&l, 12.1e6).map(|v| v.1), Some(12e6));
    assert!(supply_violation(&l, f64::NAN).is_some(), "NaN is outside");
}

#[test]
fn a_supervisor_limit_that_does_not_interlock_does_not_block_reset() {
    let mut c = cycle("[supervisor.position]\nmax_m = 0.015\naction = \"hold\"\n");
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.03), s.pressure(5e6, 5e6)]);
    assert!(c.apply(LoopCommand::Interlock).ok);
    assert!(c.apply(LoopCommand::ResetFault).ok);
}

#[test]
fn a_codec_clamp_counts_as_saturation() {
    // Issue 14: full scale 10 V beside command_max_v 1612 V (validation now refuses it; the
    // cycle still counts a clamp as saturation, as the docs tell operators to watch).
    let mut cfg = AxisConfig::from_toml(
        "[reference]\nkind = \"constant\"\nposition_m = 0.024\nblend_s = 0\n",
    )
    .unwrap();
    cfg.can.valve_full_scale_v = 10.0;
    cfg.safety.start_enabled = true;
    let mut c = Cycle::new(&cfg).unwrap();
    let mut s = Sensors { codec: *c.codec(), pc: 0, qc: 0 };
    let mut u = 0.0f64;
    for k in 0..20 {
        let out = run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        u = u.max(c.codec().v_from_pct(out.setpoint.command_pct).abs());
    }
    let n = c.counters();
    assert!(u > 10.0 && u < cfg.command_max_v(), "controller not saturated: {u} V");
    assert!(n.valve_encode_clamped > 0, "{n:?}");
    assert!(n.saturated_cycles >= n.valve_encode_clamped, "{n:?}");
}

#[test]
fn bumpless_start_from_the_measured_position() {
    // The demand starts at the measured 30 mm, not at the waveform's 0: the first error is ~0.
    let mut c = cycle("");
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.03), s.pressure(5e6, 5e6)]);
    let e = c.tracking().summary().max_abs_m;
    assert!(e < 1e-4, "first tracking error {e} m (30 mm without the blend)");
    // Without the blend the same start is 30 mm off.
    let mut c = cycle("[reference]\nkind = \"paper_low\"\nblend_s = 0.0\n");
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.03), s.pressure(5e6, 5e6)]);
    assert!(c.tracking().summary().max_abs_m > 0.02);
}

#[test]
fn valve_counter_increments_every_cycle() {
    let mut c = cycle("");
    let codec = Codec::default();
    let counters: Vec<u8> = (0..20)
        .map(|k| match codec.decode(&run(&mut c, k, &[]).valve) {
            Ok(Decoded::Valve(v)) => v.counter,
            other => panic!("{other:?}"),
        })
        .collect();
    for w in counters.windows(2) {
        assert_eq!(w[1], next_counter(w[0]));
    }
}

#[test]
fn stale_sensor_faults_after_n_cycles_and_latches() {
    let mut c = cycle("[safety]\nstale_cycles = 3\n");
    let mut s = Sensors::new();
    for k in 0..10 {
        assert_eq!(
            run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]).state,
            DaemonState::Enabled
        );
    }
    // Last fresh position in cycle 9; pressure keeps coming.
    for k in 10..=12 {
        let out = run(&mut c, k, &[s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::Enabled, "age {} <= 3 is tolerated", k - 9);
    }
    let out = run(&mut c, 13, &[s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Fault);
    assert_eq!(c.fault(), Some(FaultKind::StalePosition));
    assert_eq!(c.fault_cycle(), Some(13));
    let v = decode_valve(&c, &out.valve);
    assert_eq!((v.enable, v.mode, v.command_pct), (false, ValveMode::Safe, 0.0));
    // Fresh sensors again do not clear the latch.
    let out = run(&mut c, 14, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Fault);
    assert_eq!(decode_valve(&c, &out.valve).mode, ValveMode::Safe);
}

#[test]
fn missed_cycles_age_the_samples() {
    let mut c = cycle("");
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    // The pacer skipped cycles 1..=4: the held samples are 5 periods old.
    assert_eq!(run(&mut c, 5, &[]).state, DaemonState::Fault);
}

#[test]
fn a_stall_of_more_than_max_missed_periods_latches_stall() {
    let on = || [DaemonState::Enabled, DaemonState::Fault];
    for (missed, toml, want) in [
        (40, "", on()[0]),
        (41, "", on()[1]),
        (16, "[safety]\nmax_missed_periods = 15\n", on()[1]),
        (100, "[safety]\nmax_missed_periods = 0\n", on()[0]),
    ] {
        let mut c = cycle(toml);
        let mut s = Sensors::new();
        for k in 0..3 {
            run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        }
        assert_eq!(c.state(), DaemonState::Enabled);
        // Fresh samples after the stall: only the missed periods can trip.
        let out = run(&mut c, 3 + missed, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, want, "{missed} missed periods, config {toml:?}");
        if want == DaemonState::Fault {
            assert_eq!(c.fault(), Some(FaultKind::Stall));
            assert!(!out.setpoint.enable, "the safe setpoint in the same cycle");
        }
    }
}

#[test]
fn limits_trip_in_any_state() {
    let mut c = cycle("[reference]\nkind = \"hold_present\"\n[limits]\nposition_max_m = 0.05\n");
    let mut s = Sensors::new();
    run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    assert_eq!(
        run(&mut c, 1, &[s.position(0.051), s.pressure(5e6, 5e6)]).state,
        DaemonState::Fault
    );
    assert_eq!(c.fault(), Some(FaultKind::PositionLimit));

    let mut c = cycle("[limits]\npressure_max_pa = 8e6\n");
    let mut s = Sensors::new();
    let out = run(&mut c, 0, &[s.position(0.02), s.pressure(9e6, 1e6)]);
    assert_eq!(out.state, DaemonState::Fault, "never enabled beyond a limit");
    assert_eq!(c.fault(), Some(FaultKind::PressureLimit));
    assert_eq!(c.fault_bits(), FaultKind::PressureLimit.bit());
}

#[test]
fn corrupt_frames_are_counted_and_tolerated() {
    let mut c = cycle("");
    let mut s = Sensors::new();
    for k in 0..30 {
        let mut p = s.position(0.02);
        if k % 3 == 2 {
            p.data[1] ^= 0x40;
        }
        let out = run(&mut c, k, &[p, s.pressure(5e6, 5e6), RawFrame::new(0x123, 2, [0; 8])]);
        assert_eq!(out.state, DaemonState::Enabled, "cycle {k}");
    }
    assert_eq!(c.rejects().get(Reject::BadCrc), 10);
    assert_eq!(c.rejects().get(Reject::UnknownId), 30);
    assert_eq!(c.rejects().get(Reject::SkippedCounter), 9, "each corrupted frame leaves a gap");
    assert_eq!(c.counters().held_sample_cycles, 10);
}

#[test]
fn envelope_violation_can_fault() {
    // A demand far from the measured position with no blend: e/rho is out of bounds at once.
    let toml = "[reference]\nkind = \"constant\"\nposition_m = 0.12\nblend_s = 0.0\n[limits]\nposition_max_m = 0.15\n[safety]\nenvelope_violation = \"fault\"\n";
    let mut c = cycle(toml);
    let mut s = Sensors::new();
    let out = run(&mut c, 0, &[s.position(0.0), s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Fault);
    assert_eq!(c.fault(), Some(FaultKind::Envelope));
    let mut c = cycle(&toml.replace("\"fault\"", "\"count\""));
    let mut s = Sensors::new();
    assert_eq!(
        run(&mut c, 0, &[s.position(0.0), s.pressure(5e6, 5e6)]).state,
        DaemonState::Enabled
    );
    assert_eq!(c.counters().envelope_violations, 1);
}

#[test]
fn a_runaway_latched_by_the_ppc_law_is_a_fault_with_the_safe_setpoint() {
    use crate::control::{PpcDsc, PpcGains, StateEstimate};
    use crate::params::PlantParams;
    let mut c = cycle("[reference]\nkind = \"constant\"\nposition_m = 0.0\nblend_s = 0.0\n");
    let mut s = Sensors::new();
    let out = run(&mut c, 0, &[s.position(0.0), s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Enabled);
    // A law whose ±3 V valve is at the rail away from the demand sample after sample (50 mm
    // above it, moving toward it with p_L at 90 % of the supply) until it latches its runaway.
    let model =
        PlantParams { xv_max_m: 3.0 * PlantParams::nominal().ksv_mpv, ..PlantParams::nominal() };
    let mut law = PpcDsc::new(PpcGains::default(), model);
    let braking = StateEstimate { x1_m: 0.05, x2_mps: -0.2, x3_pa: 9e6, ..Default::default() };
    for _ in 0..1000 {
        if law.runaway_latched() {
            break;
        }
        law.step(&braking, &Demand::default(), 1e-3);
    }
    assert!(law.runaway_latched());
    c.controller = AnyController::Ppc(law);
    let out = run(&mut c, 1, &[s.position(0.0), s.pressure(5e6, 5e6)]);
    assert_eq!(out.state, DaemonState::Fault);
    assert_eq!(c.fault(), Some(FaultKind::Runaway));
    let v = decode_valve(&c, &out.valve);
    assert!(!v.enable && v.mode == ValveMode::Safe, "{v:?}");
}

#[test]
fn sensor_timeout_faults_only_when_enabled() {
    let mut c = cycle("");
    let mut s = Sensors::new();
    c.begin(0);
    c.sensor_timeout();
    assert_eq!(c.finish().state, DaemonState::WaitingForSensors);
    run(&mut c, 1, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    c.begin(2);
    c.sensor_timeout();
    assert_eq!(c.finish().state, DaemonState::Fault);
    assert_eq!(c.fault(), Some(FaultKind::SensorTimeout));
}

#[test]
fn shutdown_sends_safe_setpoint_and_status_reports_state() {
    let mut c = cycle("[loop]\nstatus_every_cycles = 10\n");
    let mut s = Sensors::new();
    let out = run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
    let status = out.status.expect("first cycle sends a status frame");
    match c.codec().decode(&status) {
        Ok(Decoded::Status(st)) => assert_eq!(st.state, DaemonState::Enabled as u8),
        other => panic!("{other:?}"),
    }
    assert!(run(&mut c, 1, &[s.position(0.02), s.pressure(5e6, 5e6)]).status.is_none());
    let out = c.shutdown_output();
    let v = decode_valve(&c, &out.valve);
    assert_eq!((v.enable, v.mode), (false, ValveMode::Safe));
}
