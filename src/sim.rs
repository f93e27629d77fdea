//! Lockstep offline co-simulation of controller and plant with the daemon's timing:
//! 1 kHz zero-order hold, measurements one sample late, sensor quantisation and optional noise.

use crate::can::{Codec, PositionSample, PressureSample, ValveMode};
use crate::control::{Command, Controller, Demand};
use crate::estimator::{Estimator, SensorSample};
use crate::plant::{Plant, SensorValues};
use rand::rngs::SmallRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Sensor noise added to the plant's outputs before they are encoded into CAN frames (the
/// `[sensors]` section of a scenario).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorNoise {
    /// Gaussian noise σ on position (m) and on each chamber pressure (Pa).
    pub position_noise_m: f64,
    pub pressure_noise_pa: f64,
    pub seed: u64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        Self { position_noise_m: 0.0, pressure_noise_pa: 0.0, seed: 1 }
    }
}

/// The signal path between plant and controller (not a bus: no frames, no timing): sensor
/// values (with their noise) and the valve command pass through the CAN codec, so their
/// quantisation and range limits are the real ones.
pub struct SignalPath {
    codec: Codec,
    noise: SensorNoise,
    rng: SmallRng,
    /// Sensor samples the codec refused (out of range): the last good one is reused.
    pub rejected: u64,
    last: SensorSample,
}

impl SignalPath {
    pub fn new(codec: Codec, noise: SensorNoise) -> Self {
        Self {
            codec,
            rng: SmallRng::seed_from_u64(noise.seed),
            noise,
            rejected: 0,
            last: SensorSample::default(),
        }
    }

    fn gauss(&mut self, sigma: f64) -> f64 {
        if sigma > 0.0 {
            Normal::new(0.0, sigma).map(|n| n.sample(&mut self.rng)).unwrap_or(0.0)
        } else {
            0.0
        }
    }

    /// What the controller receives for the plant's sensor values.
    pub fn read(&mut self, v: &SensorValues) -> SensorSample {
        let (nx, na, nb) = (
            self.gauss(self.noise.position_noise_m),
            self.gauss(self.noise.pressure_noise_pa),
            self.gauss(self.noise.pressure_noise_pa),
        );
        let pos = PositionSample { position_m: v.position_m + nx, sensor_fault: false, counter: 0 };
        let pre = PressureSample {
            p_a_pa: v.p_a_pa + na,
            p_b_pa: v.p_b_pa + nb,
            p_s_pa: v.p_s_pa,
            counter: 0,
        };
        match self.codec.quantise_position(&pos) {
            Ok(p) => {
                let q = self.codec.quantise_pressure(&pre);
                self.last =
                    SensorSample { position_m: p.position_m, p_a_pa: q.p_a_pa, p_b_pa: q.p_b_pa };
            }
            Err(_) => self.rejected += 1,
        }
        self.last
    }

    /// The command the valve receives for `u_v`.
    pub fn command(&self, u_v: f64) -> f64 {
        let s = self.codec.setpoint_v(u_v, true, ValveMode::ClosedLoop);
        self.codec.v_from_pct(self.codec.quantise_valve(&s).command_pct)
    }
}

/// Timing of the loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    pub dt_s: f64,
    /// StateEstimate age in samples (0 or 1); the daemon's is 1.
    pub delay_samples: u32,
}

impl Default for Timing {
    fn default() -> Self {
        Self { dt_s: 1e-3, delay_samples: 1 }
    }
}

/// One row of the trace (SI units): the CSV columns `t,yd,x1,x2,x3,u,e,rho` plus envelope.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TraceRow {
    pub t_s: f64,
    pub yd_m: f64,
    pub x1_m: f64,
    pub x2_mps: f64,
    pub x3_pa: f64,
    pub u_v: f64,
    pub e_m: f64,
    pub rho: f64,
    pub e_lo_m: f64,
    pub e_hi_m: f64,
}

/// Summary of a run. Errors are those of the true plant position, e = x1 − yd.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Metrics {
    /// max |e| over the last `steady_window_s` (5 s by default).
    pub steady_max_error_m: f64,
    pub rms_error_m: f64,
    pub max_abs_u_v: f64,
    pub saturated_fraction: f64,
    /// Samples where the true error was outside rho·[e_min, e_max] (PPC only; 0 for PI),
    /// plus samples where the controller had to clamp e/rho.
    pub envelope_violations: u64,
    pub duration_s: f64,
    /// The loop ran away: the piston reached an end stop (or, impossible with a physical plant,
    /// the state stopped being finite). The run stopped there.
    pub diverged: bool,
}

/// Steady-state window for `steady_max_error_m` (s).
pub const STEADY_WINDOW_S: f64 = 5.0;

/// Run controller + plant for `duration_s`. `demand(t)` gives the reference; `on_row` sees
/// every sample (for CSV/plots); pass `|_| {}` when not needed.
// The loop's parts, each owned by its caller (scenario, tests, benches); a bundle would only
// move the same eight names into a struct literal.
#[allow(clippy::too_many_arguments)]
pub fn run<C: Controller>(
    plant: &mut Plant,
    controller: &mut C,
    estimator: &mut Estimator,
    signals: &mut SignalPath,
    timing: Timing,
    duration_s: f64,
    mut demand: impl FnMut(f64) -> Demand,
    mut on_row: impl FnMut(&TraceRow),
) -> Metrics {
    let n = (duration_s / timing.dt_s).round() as u64;
    let steady_from = duration_s - STEADY_WINDOW_S.min(duration_s);
    let mut last = signals.read(&plant.sensors());
    let (mut sq, mut steady_max, mut umax, mut sat, mut viol) = (0.0, 0.0f64, 0.0f64, 0u64, 0u64);
    let mut done = 0u64;
    let mut diverged = false;
    let mut lead = controller.valve_lead(timing.dt_s);
    for k in 0..n {
        let t = k as f64 * timing.dt_s;
        let now = signals.read(&plant.sensors());
        let seen = if timing.delay_samples == 0 { now } else { last };
        let m = estimator.estimate(&seen);
        let d = demand(t);
        let Command { u_v, saturated, friction_n, .. } = controller.step(&m, &d, timing.dt_s);
        // With a valve lead the estimator is told the law's command, which the led valve
        // follows; without, the command as the valve gets it.
        let (u_v, told_v) = match &mut lead {
            Some(l) => (signals.command(l.step(u_v)), u_v),
            None => {
                let u = signals.command(u_v);
                (u, u)
            }
        };
        estimator.applied(told_v, friction_n);
        let sig = *controller.signals();
        let x = plant.state();
        let e = x[0] - d.yd_m;
        sq += e * e;
        if t >= steady_from - 1e-9 {
            steady_max = steady_max.max(e.abs());
        }
        umax = umax.max(u_v.abs());
        sat += saturated as u64;
        if sig.rho > 0.0 && (e <= sig.e_lo_m || e >= sig.e_hi_m || sig.envelope_violation) {
            viol += 1;
        }
        on_row(&TraceRow {
            t_s: t,
            yd_m: d.yd_m,
            x1_m: x[0],
            x2_mps: x[1],
            x3_pa: x[2],
            u_v,
            e_m: e,
            rho: sig.rho,
            e_lo_m: sig.e_lo_m,
            e_hi_m: sig.e_hi_m,
        });
        last = now;
        plant.step(u_v, timing.dt_s);
        done = k + 1;
        if !plant.is_finite() || plant.at_end_stop() {
            diverged = true;
            break;
        }
    }
    let nf = done.max(1) as f64;
    Metrics {
        steady_max_error_m: if diverged { f64::INFINITY } else { steady_max },
        rms_error_m: if diverged { f64::INFINITY } else { (sq / nf).sqrt() },
        max_abs_u_v: umax,
        saturated_fraction: sat as f64 / nf,
        envelope_violations: viol,
        duration_s: done as f64 * timing.dt_s,
        diverged,
    }
}
