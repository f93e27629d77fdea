//! Issue 11 item 2: the sim-bus runaway. Trains of host stalls back to back (the 560 s run's
//! +4, +5, +3, +8, +4 periods, and random bursts of 2–8 ms) drive the pure cycle over the sim
//! bus with free-running sensors, exactly as the run loop does after a stall: the plant runs the
//! missed periods under the held command, a sample per period is queued, the cycle index jumps.
//! No clock: the stall pattern is the input, so every number here is deterministic.
//!
//! Before the fix (the bridge corrected with the newest queued sample only, after propagating
//! the estimator open-loop through the others) the 5-stall train moved the estimate about 1 mm
//! off the plant; docs/daemon.md, "Missed periods", has the numbers and the reason. Sensors
//! that sample on SYNC give one sample per stall whatever the bridge does: the estimator's
//! covariance grows over the open-loop periods and the correction uses its gain (before that,
//! 5 mm off after the train, 22 mm under the bursts).

use ehsd::bus::{Bus, SimBus};
use ehsd::can::Codec;
use ehsd::config::{AxisConfig, SimSensors};
use ehsd::cycle::{Cycle, DaemonState};
use ehsd::estimator::{Estimator, SensorSample};
use nalgebra::SMatrix;

/// What a run measured after the first stall of the pattern.
#[derive(Debug, Default, Clone, Copy)]
struct Excursion {
    /// max |e| = |x̂1 − yd| (the controller's tracking error, what the status reports).
    e_m: f64,
    /// max |x̂1 − x1| against the plant's true position.
    est_m: f64,
    /// max |x̂2 − x2| against the plant's true velocity.
    vel_mps: f64,
}

/// Runs `total` periods of the paper's low demand over the sim bus, the valve enabled from the
/// start; `stall(k)` gives the periods the cycle after index `k` covers (1 = no stall).
/// Measures from `from` on.
/// `sensors` says when the plant's sensors sample: every period, or on each SYNC the loop
/// sends at the start of a cycle (none goes out during a stall).
fn run(total: u64, from: u64, sensors: SimSensors, mut stall: impl FnMut(u64) -> u64) -> Excursion {
    let mut cfg = AxisConfig::from_toml("").unwrap();
    cfg.safety.start_enabled = true;
    cfg.sim.sensors = sensors;
    cfg.loop_.send_sync = sensors == SimSensors::OnSync;
    let mut cycle = Cycle::new(&cfg).unwrap();
    let mut bus = SimBus::new(&cfg.sim, Codec::default()).unwrap();
    let sync = cycle.sync_frame();
    let mut x = Excursion::default();
    let mut k = 0u64;
    while k < total {
        let periods = stall(k).max(1);
        k += periods;
        bus.advance(periods as f64 * 1e-3);
        if cfg.loop_.send_sync {
            bus.send(&sync);
        }
        cycle.begin(k);
        while let Some(f) = bus.recv() {
            cycle.on_frame(&f);
        }
        let out = cycle.finish();
        bus.send(&out.valve);
        // On SYNC the first answer arrives in the cycle after the first SYNC.
        if k > 2 {
            assert_eq!(out.state, DaemonState::Enabled, "cycle {k}: {:?}", cycle.fault());
        }
        if k >= from {
            let t = cycle.trace();
            x.e_m = x.e_m.max(t.signals.e_m.abs());
            x.est_m = x.est_m.max((t.estimate.x1_m - bus.plant().position_m()).abs());
            x.vel_mps = x.vel_mps.max((t.estimate.x2_mps - bus.plant().velocity_mps()).abs());
        }
    }
    x
}

/// The train: five stalls back to back, of +4, +5, +3, +8 and +4 missed periods.
const TRAIN: [u64; 5] = [5, 6, 4, 9, 5];

/// The train starting after cycle `at`, once.
fn train_at(at: u64) -> impl FnMut(u64) -> u64 {
    let mut i = None::<usize>;
    move |k| {
        if i.is_none() && k >= at {
            i = Some(0);
        }
        match i {
            Some(n) if n < TRAIN.len() => {
                i = Some(n + 1);
                TRAIN[n]
            }
            _ => 1,
        }
    }
}

/// The worst excursion of the train started at several phases of the demand (moving fast,
/// slow, turning).
fn worst_train(sensors: SimSensors) -> Excursion {
    let mut worst = Excursion::default();
    for at in (2000..5000).step_by(250) {
        let x = run(at + 600, at, sensors, train_at(at));
        eprintln!("{sensors:?}, train at cycle {at}: {x:?}");
        worst.e_m = worst.e_m.max(x.e_m);
        worst.est_m = worst.est_m.max(x.est_m);
        worst.vel_mps = worst.vel_mps.max(x.vel_mps);
    }
    worst
}

#[test]
fn the_five_stall_train_keeps_the_tracking_excursion_below_a_tenth_of_a_millimetre() {
    // Without stalls: the steady error this excursion is compared with.
    let calm = run(6000, 2000, SimSensors::FreeRunning, |_| 1);
    let worst = worst_train(SimSensors::FreeRunning);
    eprintln!("no stall: {calm:?}\nworst train: {worst:?}");
    assert!(worst.e_m <= 1e-4, "tracking excursion {} m after the train", worst.e_m);
    assert!(worst.est_m <= 1e-4, "estimate {} m off the plant after the train", worst.est_m);
}

#[test]
fn the_train_with_sensors_sampling_on_sync_keeps_the_excursion_below_a_tenth_of_a_millimetre() {
    // One sample per SYNC, none during a stall: the alive counter of the answer to the first
    // SYNC after a stall says "one period after the last", the stall says more. Taken at the
    // counter's word (before the fix) the estimate ran 5 mm off and the velocity 5 m/s.
    let worst = worst_train(SimSensors::OnSync);
    eprintln!("on SYNC, worst train: {worst:?}");
    assert!(worst.e_m <= 1e-4, "tracking excursion {} m after the train", worst.e_m);
    assert!(worst.est_m <= 1e-4, "estimate {} m off the plant after the train", worst.est_m);
}

/// A tiny deterministic generator (no crate needed for a test pattern).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self, n: u64) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 33) % n
    }
}

/// Every 150–400 periods a burst of 1–6 stalls back to back, each of 2–8 ms (2–8 periods
/// covered by one cycle), over 12 s: the platform notes' trains of short stalls.
fn bursts(sensors: SimSensors) -> Excursion {
    let mut rng = Lcg(11);
    let mut next_burst = 1500u64;
    let mut left = 0u64;
    let x = run(12_000, 1500, sensors, |k| {
        if left == 0 && k >= next_burst {
            left = 1 + rng.next(6);
            next_burst = k + 150 + rng.next(250);
        }
        if left > 0 {
            left -= 1;
            2 + rng.next(7)
        } else {
            1
        }
    });
    eprintln!("{sensors:?}, bursts: {x:?}");
    x
}

#[test]
fn bursts_of_2_to_8_ms_stalls_keep_the_loop_tracking() {
    let x = bursts(SimSensors::FreeRunning);
    assert!(x.e_m <= 1e-4, "tracking excursion {} m under stall bursts", x.e_m);
    assert!(x.est_m <= 1e-4, "estimate {} m off the plant under stall bursts", x.est_m);
}

#[test]
fn bursts_of_stalls_with_sensors_sampling_on_sync_keep_the_loop_tracking() {
    // Before the fix: 22 mm off, the velocity estimate 24 m/s off.
    let x = bursts(SimSensors::OnSync);
    assert!(x.e_m <= 1e-4, "tracking excursion {} m under stall bursts", x.e_m);
    assert!(x.est_m <= 1e-4, "estimate {} m off the plant under stall bursts", x.est_m);
}

/// The prior's error map over one cycle that covers `periods` grid periods when the estimator
/// propagates open loop through all but the last and then corrects once (what sensors that
/// sample on SYNC allow: no SYNC went out during the stall): e ← Φ (I − K_n H) Φ^(periods−1) e,
/// with K_n the gain of the covariance grown over those periods. Probed through the public API,
/// column by column, in units of each state's noise (the states span 13 decades; unscaled
/// eigenvalues are not accurate). With `every` the bridge corrects in every period instead
/// (free-running sensors queue a sample per period): (Φ (I − K H))^periods. Linear (at u = 0
/// the valve term is 0), the Δ̇2 rate state left out (no noise, no gain, fed by nothing: its own
/// eigenvalue 1). Returns the spectral radius.
fn bridge_radius(periods: u32, every: bool) -> f64 {
    let cfg = AxisConfig::from_toml("").unwrap();
    let t = cfg.estimator;
    let scale = [
        t.position_noise_m,
        t.velocity_process_mps,
        t.pressure_noise_pa,
        1.0,
        t.delta3_process_paps,
    ];
    let zero = SensorSample::default();
    let mut m = SMatrix::<f64, 5, 5>::zeros();
    for j in 0..5 {
        let mut est = Estimator::new(cfg.model, t, cfg.loop_.dt_s());
        let mut v = [0.0; 6];
        v[j] = scale[j];
        est.set_state(v, 0.0);
        for _ in 1..periods {
            if every {
                est.estimate(&zero);
            } else {
                est.propagate();
            }
        }
        est.estimate(&zero);
        let (out, _) = est.state();
        for i in 0..5 {
            m[(i, j)] = out[i] / scale[i];
        }
    }
    m.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max)
}

#[test]
fn one_correction_after_an_open_loop_bridge_is_a_stable_map_with_the_grown_covariance() {
    // docs/daemon.md, "Missed periods". With the steady-state gain K (before the fix) the map
    // of one correction after n periods had a spectral radius of 2.0 (n = 2) to 14.7 (n = 10):
    // trains of stalls with sensors on SYNC ran the estimate millimetres off. With the gain of
    // the covariance the open-loop periods grew it is the filter's own, about 0.98.
    let once: Vec<f64> = (1..=10).map(|p| bridge_radius(p, false)).collect();
    let every: Vec<f64> = (1..=10).map(|p| bridge_radius(p, true)).collect();
    eprintln!("spectral radius, one correction per stall {once:?}\nevery period {every:?}");
    assert!(once[0] < 1.0 && once[0] == every[0], "the filter itself is stable: {once:?}");
    assert!(every.iter().all(|&r| r < 1.0), "{every:?}");
    assert!(once.iter().all(|&r| r < 0.99), "one correction per stall: {once:?}");
}
