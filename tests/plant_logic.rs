//! The `ehs-plant` rig logic (`ehsd::rig`) driven with synthetic frames and a fake clock: no CAN,
//! no real time. Times are plain u64 nanoseconds.

use ehsd::can::{
    Codec, Decoded, FrameKind, RawFrame, Reject, RxValidator, ValveMode, ValveSetpoint,
};
use ehsd::control::Controller;
use ehsd::estimator::{Estimator, EstimatorTuning, SensorSample};
use ehsd::load::Load;
use ehsd::params::PlantParams;
use ehsd::plant::{Plant, State};
use ehsd::reference::Reference;
use ehsd::rig::{self, CommandSource, FaultConfig, Pacing, Rig, RigConfig};
use ehsd::scenario::Scenario;
use ehsd::sim::TraceRow;
use std::path::Path;

// Counts allocations made inside `assert_no_alloc` (warn mode), in debug and release builds.
#[global_allocator]
static ALLOC: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

const MS: u64 = 1_000_000;
/// Arbitrary fake-clock origin (not 0, so nothing depends on it).
const T0: u64 = 5_000 * MS;

fn plant() -> Plant {
    Plant::new(PlantParams::nominal(), Load::None, State::new(0.02, 0.0, 0.0))
}

fn cfg(pacing: Pacing) -> RigConfig {
    RigConfig { pacing, ..RigConfig::default() }
}

/// A setpoint frame for a command in the model's volts (sent as % of stroke).
fn setpoint(command_v: f64, enable: bool, mode: ValveMode, counter: u8) -> RawFrame {
    let c = Codec::default();
    c.encode_valve(&ValveSetpoint { counter, ..c.setpoint_v(command_v, enable, mode) }).frame
}

/// A fail-safe position in % of stroke and the plant input (V) it means.
fn fail_safe_at(pct: f64) -> (f64, f64) {
    (pct, Codec::default().v_from_pct(pct))
}

fn enabled(command_v: f64, counter: u8) -> RawFrame {
    setpoint(command_v, true, ValveMode::ClosedLoop, counter)
}

/// Every frame due at `now`.
fn drain(rig: &mut Rig, now: u64) -> Vec<RawFrame> {
    std::iter::from_fn(|| rig.pop_due(now)).collect()
}

/// Decoded (position, pressure) pairs from a list of frames, through a fresh validator.
fn pairs(frames: &[RawFrame]) -> Vec<(f64, f64, f64, u8)> {
    let mut v = RxValidator::new(Codec::default());
    let mut out = Vec::new();
    let mut pos = None;
    for f in frames {
        match v.accept(f).expect("every published frame is valid") {
            Decoded::Position(p) => pos = Some(p),
            Decoded::Pressure(q) => {
                let p = pos.take().expect("position comes before pressure");
                assert_eq!(p.counter, q.counter, "pair counters move together");
                out.push((p.position_m, q.p_a_pa, q.p_b_pa, p.counter));
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    out
}

#[test]
fn watchdog_trips_after_n_ms_and_only_an_enabled_setpoint_recovers() {
    let (fail_safe_pct, fail_safe) =
        fail_safe_at(-300.0 / ehsd::can::protocol::DEFAULT_VALVE_FULL_SCALE_V);
    let c = RigConfig { watchdog_ns: Some(20 * MS), fail_safe_pct, ..cfg(Pacing::FreeRunning) };
    let mut rig = Rig::new(c, plant(), T0).unwrap();
    // Not armed before the first setpoint: 100 ms of silence is no trip.
    for k in 1..=100 {
        rig.on_tick(T0 + k * MS);
    }
    assert!(!rig.watchdog_tripped());
    assert_eq!(rig.command_source(), CommandSource::Startup);
    assert_eq!(rig.applied_command_v(), fail_safe);

    let t_sp = T0 + 100 * MS + MS / 2;
    rig.on_frame(t_sp, &enabled(40.0, 0));
    assert!((rig.applied_command_v() - 40.0).abs() < 2e-3, "command applied (quantised)");
    let u = rig.applied_command_v();
    // Exactly 20 ms later it still holds; one tick after that it has tripped.
    rig.on_tick(t_sp + 20 * MS);
    assert!(!rig.watchdog_tripped());
    assert_eq!(rig.applied_command_v(), u);
    rig.on_tick(t_sp + 20 * MS + MS);
    assert!(rig.watchdog_tripped());
    assert_eq!(rig.watchdog_trips(), 1);
    assert_eq!(rig.applied_command_v(), fail_safe);
    assert_eq!(rig.command_source(), CommandSource::Watchdog);
    assert!(rig.status().watchdog_tripped);

    // The plant followed u until the trip moment and the fail-safe command after it.
    let mut reference = plant();
    reference.step(fail_safe, (t_sp - T0) as f64 * 1e-9);
    reference.step(u, 0.020);
    reference.step(fail_safe, 0.001);
    // Stepped in other pieces, the error-controlled integrator lands within its accuracy; a trip
    // one tick late would be 1.5 mm off. At this large signal (0.54 m/s, −62 bar) each of the two
    // is within 2.5e-8 m and 8e-5 m/s of a 1 µs reference (measured 2026-12-24: the rig 0.9e-8 m,
    // the reference 2.5e-8 m), so their difference within 5e-8 m; the velocity, right after the
    // spool-centre kink the steps end at, within 1.5e-4 m/s (the rig 3.3e-5, the reference
    // 7.6e-5 from the 1 µs run; between them 4.3e-5; the position is what shows the trip).
    let (x, r) = (rig.plant().state(), reference.state());
    assert!(
        (x[0] - r[0]).abs() < 5e-8 && (x[1] - r[1]).abs() < 1.5e-4 && (x[2] - r[2]).abs() < 200.0,
        "{x:?} vs {r:?}"
    );

    // A valid but disabled setpoint feeds the timer but does not recover.
    let t = t_sp + 30 * MS;
    rig.on_frame(t, &setpoint(40.0, false, ValveMode::ClosedLoop, 1));
    assert!(rig.watchdog_tripped());
    assert_eq!(rig.applied_command_v(), fail_safe);
    // An invalid one (bad CRC) changes nothing either.
    let mut bad = enabled(40.0, 2);
    bad.data[1] ^= 1;
    rig.on_frame(t + MS, &bad);
    assert!(rig.watchdog_tripped());
    assert_eq!(rig.validator().rejects().get(Reject::BadCrc), 1);
    // An enabled one does, and the next silence trips again (counted).
    rig.on_frame(t + 2 * MS, &enabled(40.0, 2));
    assert!(!rig.watchdog_tripped());
    assert_eq!(rig.applied_command_v(), u);
    assert_eq!(rig.command_source(), CommandSource::Setpoint);
    rig.on_tick(t + 40 * MS);
    assert_eq!(rig.watchdog_trips(), 2);
    assert_eq!(rig.applied_command_v(), fail_safe);
}

#[test]
fn disabled_off_and_safe_setpoints_apply_the_fail_safe_position() {
    let (fail_safe_pct, fail_safe) = fail_safe_at(0.465);
    let c = RigConfig { fail_safe_pct, ..cfg(Pacing::FreeRunning) };
    let mut rig = Rig::new(c, plant(), T0).unwrap();
    let cases = [
        (setpoint(100.0, false, ValveMode::ClosedLoop, 0), CommandSource::Disabled, fail_safe),
        (setpoint(100.0, true, ValveMode::Off, 1), CommandSource::Disabled, fail_safe),
        (setpoint(100.0, true, ValveMode::Safe, 2), CommandSource::SafeMode, fail_safe),
        (setpoint(-100.0, true, ValveMode::ClosedLoop, 3), CommandSource::Setpoint, -100.0),
        (setpoint(0.0, false, ValveMode::Safe, 4), CommandSource::Disabled, fail_safe),
    ];
    for (k, (frame, source, u)) in cases.iter().enumerate() {
        rig.on_frame(T0 + k as u64 * MS, frame);
        assert_eq!(rig.command_source(), *source, "case {k}");
        assert!(
            (rig.applied_command_v() - u).abs() < 2e-3,
            "case {k}: {} vs {u}",
            rig.applied_command_v()
        );
    }
    assert_eq!(rig.status().setpoints_accepted, cases.len() as u64);
    assert!(!rig.watchdog_tripped());
    // Mode 3 (no longer defined) is rejected as out of range: the last valid frame stays.
    let mut f = setpoint(60.0, true, ValveMode::ClosedLoop, 5);
    f.data[4] |= 0b110;
    f.data[7] = ehsd::can::frame_crc(f.id, &f.data);
    rig.on_frame(T0 + 10 * MS, &f);
    assert_eq!(rig.status().rejects.out_of_range, 1);
    assert_eq!(rig.command_source(), CommandSource::Disabled);
    assert!((rig.status().applied_command_pct - fail_safe_pct).abs() < 1e-12);
}

#[test]
fn lockstep_advances_one_ms_per_setpoint_and_answers_with_the_previous_state() {
    let c = RigConfig { watchdog_ns: Some(20 * MS), ..cfg(Pacing::Lockstep) };
    let mut rig = Rig::new(c, plant(), T0).unwrap();
    let codec = Codec::default();
    let mut frames = drain(&mut rig, T0);
    assert_eq!(frames.len(), 2, "y(t0) published at start");
    // Reference: the same plant stepped directly; states[k] = x(t_k).
    let mut direct = plant();
    let mut states = vec![direct.clone()];
    let n = 40u64;
    for k in 0..n {
        let u_v = 30.0 * ((k as f64) * 0.3).sin();
        let f = enabled(u_v, (k % 16) as u8);
        let q = codec.quantise_valve(&codec.setpoint_v(u_v, true, ValveMode::ClosedLoop));
        let u = codec.v_from_pct(q.command_pct);
        // Wall time means nothing in lockstep: long gaps neither move the plant nor trip.
        let now = T0 + k * 100 * MS;
        rig.on_tick(now);
        rig.on_frame(now, &f);
        frames.extend(drain(&mut rig, now));
        direct.step(u, 1e-3);
        states.push(direct.clone());
        assert_eq!(rig.plant().state(), direct.state(), "bit-identical after step {k}");
        assert!((rig.plant().t_s - (k + 1) as f64 * 1e-3).abs() < 1e-12);
    }
    assert!(!rig.watchdog_tripped());
    let got = pairs(&frames);
    assert_eq!(got.len() as u64, n + 1, "N setpoints give N + 1 sensor pairs");
    // Pair 0 = y(x0); pair k + 1 (the answer to u_k) = y(x_k).
    for (j, (pos, pa, pb, counter)) in got.iter().enumerate() {
        let x = &states[j.saturating_sub(1)];
        let s = x.sensors();
        assert!(
            (pos - s.position_m).abs() <= 0.5e-7 + 1e-12,
            "pair {j}: {pos} vs {}",
            s.position_m
        );
        assert!(
            (pa - s.p_a_pa).abs() <= 500.0 + 1e-6 && (pb - s.p_b_pa).abs() <= 500.0 + 1e-6,
            "pair {j}"
        );
        assert_eq!(*counter as usize, j % 16);
    }
    let st = rig.status();
    assert_eq!(st.lockstep_steps, n);
    assert_eq!(st.position_frames_sent, n + 1);
    // A rejected setpoint (stale counter) does not advance time.
    rig.on_frame(T0, &enabled(1.0, ((n - 1) % 16) as u8));
    assert_eq!(rig.status().lockstep_steps, n);
    assert_eq!(rig.validator().rejects().get(Reject::RepeatedCounter), 1);
}

/// The lockstep rig closed over its own frames with the scenario's controller reproduces
/// `sim::run` (delay_samples = 1) sample for sample, noise included: this is the contract a
/// sensor-paced daemon over vcan0 relies on to match `ehs-sim`.
#[test]
fn lockstep_closed_loop_reproduces_the_offline_simulation_exactly() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenarios/paper-ppc-high-uncertain.toml");
    let mut s = Scenario::from_file(&path).unwrap();
    s.duration_s = 0.6;
    s.sensors.position_noise_m = 0.5e-6;
    s.sensors.pressure_noise_pa = 2.0e3;
    s.sensors.seed = 7;
    let mut rows: Vec<TraceRow> = Vec::new();
    s.run(|r| rows.push(*r)).unwrap();
    assert_eq!(rows.len(), 600);

    // The plant side, as ehs-plant --scenario --lockstep builds it.
    let truth = s.plant.with_uncertainty(&s.uncertainty);
    let i = s.initial;
    let p =
        Plant::new(truth, Load::from_spec(&s.load).unwrap(), State::new(i.x1_m, i.x2_mps, i.x3_pa));
    let noise = s.sensors;
    let c = RigConfig { protocol: s.can, noise, ..cfg(Pacing::Lockstep) };
    let mut rig = Rig::new(c, p, T0).unwrap();

    // The controller side, as a sensor-paced daemon: one command per sensor pair received.
    let codec = Codec::new(s.can).unwrap();
    let mut rx = RxValidator::new(codec);
    let mut controller = s.build_controller();
    let tuning = EstimatorTuning { delay_samples: s.timing.delay_samples, ..s.estimator };
    let mut estimator = Estimator::new(s.model, tuning, s.timing.dt_s);
    let mut reference = Reference::new(&s.reference).unwrap();
    reference.start(i.x1_m, 0.0);
    let mut seen = SensorSample::default();
    for (k, row) in rows.iter().enumerate() {
        let mut got_pair = false;
        for f in drain(&mut rig, T0) {
            match rx.accept(&f).unwrap() {
                Decoded::Position(q) => seen.position_m = q.position_m,
                Decoded::Pressure(q) => {
                    (seen.p_a_pa, seen.p_b_pa) = (q.p_a_pa, q.p_b_pa);
                    got_pair = true;
                }
                other => panic!("{other:?}"),
            }
        }
        assert!(got_pair, "a sensor pair before step {k}");
        assert_eq!(rig.plant().position_m(), row.x1_m, "x1 at step {k}");
        assert_eq!(rig.plant().load_pressure_pa(), row.x3_pa, "x3 at step {k}");
        let m = estimator.estimate(&seen);
        let d = reference.sample(k as f64 * s.timing.dt_s);
        let cmd = controller.step(&m, &d, s.timing.dt_s);
        let sp = ValveSetpoint {
            counter: (k % 16) as u8,
            ..codec.setpoint_v(cmd.u_v, true, ValveMode::ClosedLoop)
        };
        let u = codec.v_from_pct(codec.quantise_valve(&sp).command_pct);
        estimator.applied(u, cmd.friction_n);
        assert_eq!(u, row.u_v, "u at step {k}");
        rig.on_frame(T0, &codec.encode_valve(&sp).frame);
    }
    let last = rows.last().unwrap();
    assert!((last.x1_m - last.yd_m).abs() < 5e-3, "the loop really tracks: e = {}", last.e_m);
}

#[test]
fn free_running_publishes_one_pair_per_tick_with_incrementing_counters() {
    let mut rig = Rig::new(cfg(Pacing::FreeRunning), plant(), T0).unwrap();
    assert!(drain(&mut rig, T0).is_empty(), "nothing before the first tick");
    let mut frames = Vec::new();
    for k in 1..=40 {
        rig.on_tick(T0 + k * MS);
        frames.extend(drain(&mut rig, T0 + k * MS));
    }
    let got = pairs(&frames);
    assert_eq!(got.len(), 40);
    for (j, p) in got.iter().enumerate() {
        assert_eq!(p.3 as usize, j % 16);
    }
    assert!((rig.plant().t_s - 0.040).abs() < 1e-12, "plant time is wall time");
}

#[test]
fn sync_pacing_publishes_only_on_sync() {
    let mut rig = Rig::new(cfg(Pacing::Sync), plant(), T0).unwrap();
    let codec = Codec::default();
    for k in 1..=10 {
        rig.on_tick(T0 + k * MS);
    }
    assert!(drain(&mut rig, T0 + 10 * MS).is_empty());
    rig.on_frame(T0 + 10 * MS + 300_000, &codec.encode_sync());
    rig.on_frame(T0 + 11 * MS + 300_000, &codec.encode_sync());
    assert_eq!(pairs(&drain(&mut rig, T0 + 12 * MS)).len(), 2);
    assert!((rig.plant().t_s - 0.0113).abs() < 1e-12, "integrated up to the SYNC");
    assert_eq!(rig.status().syncs_accepted, 2);
}

fn free_running_frames(faults: FaultConfig, ticks: u64) -> (Rig, Vec<(u64, RawFrame)>) {
    let c = RigConfig { faults, ..cfg(Pacing::FreeRunning) };
    let mut rig = Rig::new(c, plant(), T0).unwrap();
    rig.on_frame(T0, &enabled(20.0, 0)); // keep the piston moving
    let mut out = Vec::new();
    for k in 1..=ticks {
        let now = T0 + k * MS;
        rig.on_frame(now - MS / 2, &enabled(20.0, (k % 16) as u8));
        rig.on_tick(now);
        out.extend(drain(&mut rig, now).into_iter().map(|f| (now, f)));
    }
    (rig, out)
}

#[test]
fn corrupt_every_n_gives_bad_crc_at_the_receiver() {
    let (rig, frames) =
        free_running_frames(FaultConfig { corrupt_every: 3, ..Default::default() }, 30);
    assert_eq!(frames.len(), 60);
    let codec = Codec::default();
    for (j, (_, f)) in frames.iter().enumerate() {
        let r = codec.decode(f);
        if (j + 1) % 3 == 0 {
            assert_eq!(r, Err(Reject::BadCrc), "frame {}", j + 1);
        } else {
            assert!(r.is_ok(), "frame {}: {r:?}", j + 1);
        }
    }
    assert_eq!(rig.status().faults.corrupted_frames, 20);
}

#[test]
fn stale_counter_every_n_gives_repeated_counter_at_the_receiver() {
    let (rig, frames) =
        free_running_frames(FaultConfig { stale_counter_every: 4, ..Default::default() }, 30);
    let mut v = RxValidator::new(Codec::default());
    for (j, (_, f)) in frames.iter().enumerate() {
        let r = v.accept(f);
        if (j + 1) % 4 == 0 {
            assert_eq!(r, Err(Reject::RepeatedCounter), "frame {}", j + 1);
        } else {
            assert!(r.is_ok(), "frame {}: {r:?}", j + 1);
        }
    }
    assert_eq!(v.rejects().get(Reject::RepeatedCounter), 15);
    assert_eq!(v.rejects().get(Reject::SkippedCounter), 0, "the stream continues in order");
    assert_eq!(rig.status().faults.stale_frames, 15);
}

#[test]
fn drop_freeze_and_delay() {
    // Drop after 10 ms: ticks at 1..=9 ms publish, then nothing.
    let (rig, frames) = free_running_frames(
        FaultConfig { drop_sensors_after_s: Some(0.0095), ..Default::default() },
        30,
    );
    assert_eq!(frames.len(), 2 * 9);
    assert_eq!(rig.status().faults.dropped_samples, 21);

    // Freeze after 10 ms: values stop changing, counters keep going (valid frames).
    let (_, frames) =
        free_running_frames(FaultConfig { freeze_after_s: Some(0.0095), ..Default::default() }, 30);
    let fs: Vec<RawFrame> = frames.iter().map(|(_, f)| *f).collect();
    let got = pairs(&fs);
    assert_eq!(got.len(), 30);
    assert!(got[8].0 != got[9].0, "moving before the freeze");
    assert!(got[9..].iter().all(|p| p.0 == got[9].0 && p.1 == got[9].1), "frozen after it");

    // Delay 5 ms: a pair sampled at t is due at t + 5 ms, not before.
    let c = RigConfig {
        faults: FaultConfig { delay_ns: 5 * MS, ..Default::default() },
        ..cfg(Pacing::FreeRunning)
    };
    let mut rig = Rig::new(c, plant(), T0).unwrap();
    rig.on_tick(T0 + MS);
    assert_eq!(rig.next_release_ns(), Some(T0 + 6 * MS));
    assert!(rig.pop_due(T0 + 6 * MS - 1).is_none());
    assert_eq!(drain(&mut rig, T0 + 6 * MS).len(), 2);
}

#[test]
fn setpoint_text_round_trips_through_the_cansend_syntax() {
    let f = rig::encode_setpoint(
        &Default::default(),
        &ValveSetpoint { command_pct: 1.0, enable: true, mode: ValveMode::ClosedLoop, counter: 3 },
    )
    .unwrap();
    let text = rig::cansend_text(&f);
    assert!(text.starts_with("201#") && text.len() == 4 + 16, "{text}");
    assert_eq!(rig::parse_cansend_text(&text), Some(f));
    assert_eq!(rig::parse_cansend_text(&format!("(1734000000.000001) vcan0 {text}")), Some(f));
    assert_eq!(rig::parse_cansend_text("080#").map(|f| (f.id, f.len)), Some((0x080, 0)));
    assert!(rig::parse_cansend_text("181#0").is_none());
    assert!(rig::encode_setpoint(
        &Default::default(),
        &ValveSetpoint { command_pct: 100.01, ..Default::default() }
    )
    .is_err());
    assert_eq!(Codec::default().kind_of(f.id), Some(FrameKind::Valve));
}

#[test]
fn the_per_frame_and_per_tick_calls_do_not_allocate() {
    let faults = FaultConfig {
        corrupt_every: 7,
        stale_counter_every: 5,
        delay_ns: 3 * MS,
        ..Default::default()
    };
    let noise = ehsd::sim::SensorNoise { position_noise_m: 1e-6, pressure_noise_pa: 1e3, seed: 3 };
    let codec = Codec::default();
    let mut rigs: Vec<Rig> = [Pacing::FreeRunning, Pacing::Sync, Pacing::Lockstep]
        .into_iter()
        .map(|pacing| {
            Rig::new(
                RigConfig { pacing, faults, noise, watchdog_ns: Some(5 * MS), ..cfg(pacing) },
                plant(),
                T0,
            )
            .unwrap()
        })
        .collect();
    let mut sent = 0u64;
    assert_no_alloc::reset_violation_count();
    assert_no_alloc::assert_no_alloc(|| {
        for rig in rigs.iter_mut() {
            for k in 1..=200u64 {
                let now = T0 + k * MS;
                if k % 50 < 30 {
                    rig.on_frame(now - MS / 3, &enabled(10.0, (k % 16) as u8));
                }
                rig.on_frame(now - MS / 4, &codec.encode_sync());
                rig.on_tick(now);
                while let Some(f) = rig.pop_due(now) {
                    sent += u64::from(f.len);
                }
                std::hint::black_box(rig.next_release_ns());
            }
        }
    });
    assert_eq!(assert_no_alloc::violation_count(), 0, "the rig allocated on its hot path");
    assert!(sent > 0);
    assert!(rigs[0].watchdog_trips() > 0, "the run exercised the watchdog");
}

#[test]
fn cli_encode_setpoint_and_check_dump_agree_with_the_codec() {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let exe = env!("CARGO_BIN_EXE_ehs-plant");
    let out = Command::new(exe)
        .args(["encode-setpoint", "--command-v", "-12.5", "--counter", "9", "--mode", "safe"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let f = rig::parse_cansend_text(text.trim()).unwrap();
    match Codec::default().decode(&f).unwrap() {
        Decoded::Valve(sp) => {
            assert!((Codec::default().v_from_pct(sp.command_pct) + 12.5).abs() < 2e-3);
            assert_eq!((sp.enable, sp.mode, sp.counter), (true, ValveMode::Safe, 9));
        }
        other => panic!("{other:?}"),
    }
    // The frame carries % of spool stroke: --command-pct 25 is raw 250000.
    let out = Command::new(exe).args(["encode-setpoint", "--command-pct", "25"]).output().unwrap();
    assert!(out.status.success());
    let f = rig::parse_cansend_text(String::from_utf8(out.stdout).unwrap().trim()).unwrap();
    assert_eq!(i32::from_le_bytes([f.data[0], f.data[1], f.data[2], f.data[3]]), 250_000);
    let out = Command::new(exe).args(["encode-setpoint", "--mode", "test"]).output().unwrap();
    assert!(!out.status.success(), "mode test is not defined any more");

    // A dump with two good position frames, a repeat and a corrupted pressure frame.
    let c = Codec::default();
    let pos = |k: u8| {
        c.encode_position(&ehsd::can::PositionSample {
            position_m: 0.01 * f64::from(k),
            sensor_fault: false,
            counter: k,
        })
        .frame
    };
    let mut bad = c
        .encode_pressure(&ehsd::can::PressureSample {
            p_a_pa: 5e6,
            p_b_pa: 5e6,
            p_s_pa: 1e7,
            counter: 0,
        })
        .frame;
    bad.data[2] ^= 0x10;
    let dump: String = [pos(1), pos(2), pos(2), bad]
        .iter()
        .enumerate()
        .map(|(i, f)| format!("(1734000000.{i:06}) vcan0 {}\n", rig::cansend_text(f)))
        .collect::<String>()
        + "garbage\n";
    let mut child = Command::new(exe)
        .arg("check-dump")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(dump.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let report = String::from_utf8(out.stdout).unwrap();
    for line in [
        "frames 4",
        "unparsed 1",
        "accepted_SensorPosition 2",
        "reject_repeated_counter 1",
        "reject_bad_crc 1",
        "first_position_m 0.01",
        "last_position_m 0.02",
    ] {
        assert!(report.lines().any(|l| l == line), "missing `{line}` in:\n{report}");
    }
}

#[test]
fn cli_usage_errors_exit_2_and_a_missing_interface_exits_1() {
    use std::process::Command;
    let exe = env!("CARGO_BIN_EXE_ehs-plant");
    let out =
        Command::new(exe).args(["--scenario", "/nonexistent/scenario.toml"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/scenario.toml"));
    let out = Command::new(exe).args(["--noise-position-m=-1"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = Command::new(exe).args(["--plant-seconds=-1"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("plant-seconds"));
    // This host has no CAN at all (platform notes); a rig with vcan0 would have it, so use a name
    // no machine has.
    let out = Command::new(exe)
        .args(["--can", "nosuchcan9", "--no-rt", "--duration", "0.1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nosuchcan9") || err.contains("no CAN"), "{err}");
}

#[test]
fn lockstep_start_on_sync_waits_for_the_first_sync_and_then_ignores_sync() {
    let codec = Codec::default();
    let c = RigConfig { lockstep_start_on_sync: true, ..cfg(Pacing::Lockstep) };
    let mut rig = Rig::new(c, plant(), T0).unwrap();
    assert!(drain(&mut rig, T0).is_empty(), "no y(t0) before the SYNC");
    // The setpoint of a cycle that began before the plant listened: ignored, counted.
    rig.on_frame(T0, &enabled(10.0, 15));
    assert!(drain(&mut rig, T0).is_empty(), "no answer to a setpoint before the SYNC");
    assert_eq!((rig.status().lockstep_steps, rig.status().setpoints_before_start), (0, 1));
    assert_eq!(rig.plant().t_s, 0.0);
    rig.on_frame(T0 + MS, &codec.encode_sync());
    let mut frames = drain(&mut rig, T0 + MS);
    assert_eq!(frames.len(), 2, "y(t0) on the first SYNC");
    for k in 0..5u64 {
        let now = T0 + (2 + k) * MS;
        rig.on_frame(now, &codec.encode_sync()); // a controller's per-cycle SYNC: ignored
        rig.on_frame(now, &enabled(10.0, k as u8));
        frames.extend(drain(&mut rig, now));
    }
    assert_eq!(pairs(&frames).len(), 6, "still N + 1 pairs");
    assert_eq!(rig.status().lockstep_steps, 5);
    assert!((rig.plant().t_s - 0.005).abs() < 1e-12);
}

#[test]
fn hpu_off_drops_the_supply_pressure_to_tank_for_its_window() {
    let faults = FaultConfig { hpu_off_s: Some((0.005, Some(0.010))), ..Default::default() };
    let mut rig = Rig::new(RigConfig { faults, ..cfg(Pacing::FreeRunning) }, plant(), T0).unwrap();
    let mut v = RxValidator::new(Codec::default());
    let mut p_s = Vec::new();
    for k in 0..15u64 {
        rig.on_tick(T0 + k * MS);
        for f in drain(&mut rig, T0 + k * MS) {
            if let Ok(Decoded::Pressure(q)) = v.accept(&f) {
                p_s.push(q.p_s_pa);
            }
        }
        assert_eq!(rig.status().hpu_off, (5..10).contains(&k), "tick {k}");
    }
    let (ps, pr) = (plant().params().ps_pa, plant().params().pr_pa);
    for (k, p) in p_s.iter().enumerate() {
        let want = if (5..10).contains(&k) { pr } else { ps };
        assert!((p - want).abs() <= 500.0, "sample {k}: p_S {p} Pa, want {want}");
    }
    assert_eq!(rig.status().faults.hpu_off_samples, 5);
    let bad = FaultConfig { hpu_off_s: Some((1.0, Some(0.5))), ..Default::default() };
    assert!(Rig::new(RigConfig { faults: bad, ..cfg(Pacing::FreeRunning) }, plant(), T0).is_err());
}

/// The valve latency of the driven rig (the daemon's sim bus): a setpoint acts `L` after it
/// arrives, exactly as the same setpoint arriving `L` later with no latency.
#[test]
fn valve_latency_delays_a_setpoint_by_exactly_its_value() {
    const L: u64 = 300_000;
    let driven = |latency_ns| RigConfig {
        pacing: Pacing::Driven,
        watchdog_ns: None,
        valve_latency_ns: latency_ns,
        ..RigConfig::default()
    };
    let mut late = Rig::new(driven(L), plant(), 0).unwrap();
    let mut now = Rig::new(driven(0), plant(), 0).unwrap();
    for k in 0..20u64 {
        let t = k * MS;
        let f = enabled(if k % 2 == 0 { 2.0 } else { -1.5 }, k as u8 & 0x0F);
        late.on_frame(t, &f);
        now.advance_to(t + L);
        now.on_frame(t + L, &f);
        late.advance_to(t + MS);
        now.advance_to(t + MS);
        assert_eq!(late.plant().state(), now.plant().state(), "step {k}");
        assert_eq!(late.applied_command_v(), now.applied_command_v());
    }
    assert!(late.plant().position_m() != 0.02, "the commands moved the plant");
    // Without the latency the trajectories differ: the test can tell.
    let mut none = Rig::new(driven(0), plant(), 0).unwrap();
    none.on_frame(0, &enabled(2.0, 0));
    none.advance_to(MS);
    let mut one = Rig::new(driven(L), plant(), 0).unwrap();
    one.on_frame(0, &enabled(2.0, 0));
    one.advance_to(MS);
    assert_ne!(none.plant().state(), one.plant().state());
}

/// Driven pacing publishes only when asked, never on a tick.
#[test]
fn driven_rig_samples_only_when_asked() {
    let c = RigConfig { pacing: Pacing::Driven, watchdog_ns: None, ..RigConfig::default() };
    let mut rig = Rig::new(c, plant(), 0).unwrap();
    rig.on_tick(MS);
    assert!(drain(&mut rig, MS).is_empty());
    rig.sample(MS);
    assert_eq!(pairs(&drain(&mut rig, MS)).len(), 1);
    assert_eq!(rig.samples_published(), 1);
}
