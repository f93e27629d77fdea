//! Lockstep offline co-simulation of controller and plant with the daemon's timing:
//! 1 kHz zero-order hold, measurements one sample late, sensor quantisation and optional noise.

use crate::control::{Command, Controller, Demand};
use crate::estimator::{Estimator, SensorSample};
use crate::plant::{Plant, SensorValues};
use rand::rngs::SmallRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Sensor model applied to the plant's outputs before the controller sees them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorModel {
    /// Position quantisation step (m); 0 = none.
    pub position_step_m: f64,
    /// Pressure quantisation step (Pa); 0 = none.
    pub pressure_step_pa: f64,
    /// Gaussian noise σ on position (m) and each chamber pressure (Pa).
    pub position_noise_m: f64,
    pub pressure_noise_pa: f64,
    pub seed: u64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            position_step_m: 1e-7,
            pressure_step_pa: 1e3,
            position_noise_m: 0.0,
            pressure_noise_pa: 0.0,
            seed: 1,
        }
    }
}

fn quantise(v: f64, step: f64) -> f64 {
    if step > 0.0 { (v / step).round() * step } else { v }
}

/// Applies quantisation and noise; owns its RNG so runs are reproducible from the seed.
pub struct Sensors {
    model: SensorModel,
    rng: SmallRng,
}

impl Sensors {
    pub fn new(model: SensorModel) -> Self {
        Self { rng: SmallRng::seed_from_u64(model.seed), model }
    }

    pub fn read(&mut self, v: &SensorValues) -> SensorSample {
        let m = self.model;
        let mut noise = |sigma: f64| {
            if sigma > 0.0 { Normal::new(0.0, sigma).map(|n| n.sample(&mut self.rng)).unwrap_or(0.0) } else { 0.0 }
        };
        let (nx, na, nb) = (noise(m.position_noise_m), noise(m.pressure_noise_pa), noise(m.pressure_noise_pa));
        SensorSample {
            position_m: quantise(v.position_m + nx, m.position_step_m),
            p_a_pa: quantise(v.p_a_pa + na, m.pressure_step_pa),
            p_b_pa: quantise(v.p_b_pa + nb, m.pressure_step_pa),
        }
    }
}

/// Timing of the loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    pub dt_s: f64,
    /// Measurement age in samples (0 or 1); the daemon's is 1.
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
    /// Non-finite plant state (a diverged loop): the run stopped there.
    pub diverged: bool,
}

/// Steady-state window for `steady_max_error_m` (s).
pub const STEADY_WINDOW_S: f64 = 5.0;

/// Run controller + plant for `duration_s`. `demand(t)` gives the reference; `on_row` sees
/// every sample (for CSV/plots); pass `|_| {}` when not needed.
pub fn run<C: Controller>(
    plant: &mut Plant,
    controller: &mut C,
    estimator: &mut Estimator,
    sensors: &mut Sensors,
    timing: Timing,
    duration_s: f64,
    mut demand: impl FnMut(f64) -> Demand,
    mut on_row: impl FnMut(&TraceRow),
) -> Metrics {
    let n = (duration_s / timing.dt_s).round() as u64;
    let steady_from = duration_s - STEADY_WINDOW_S.min(duration_s);
    let mut last = sensors.read(&plant.sensors());
    let (mut sq, mut steady_max, mut umax, mut sat, mut viol) = (0.0, 0.0f64, 0.0f64, 0u64, 0u64);
    let mut done = 0u64;
    let mut diverged = false;
    for k in 0..n {
        let t = k as f64 * timing.dt_s;
        let now = sensors.read(&plant.sensors());
        let seen = if timing.delay_samples == 0 { now } else { last };
        let m = estimator.estimate(&seen);
        let d = demand(t);
        let Command { u_v, saturated, .. } = controller.step(&m, &d, timing.dt_s);
        estimator.applied(u_v);
        let sig = *controller.signals();
        let e = plant.x[0] - d.yd_m;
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
            x1_m: plant.x[0],
            x2_mps: plant.x[1],
            x3_pa: plant.x[2],
            u_v,
            e_m: e,
            rho: sig.rho,
            e_lo_m: sig.e_lo_m,
            e_hi_m: sig.e_hi_m,
        });
        last = now;
        plant.step(u_v, timing.dt_s);
        done = k + 1;
        if !plant.x.iter().all(|v| v.is_finite()) || plant.x[0].abs() > 10.0 {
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
