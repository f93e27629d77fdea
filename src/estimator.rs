//! State estimation from what the daemon really gets: position and the two chamber pressures,
//! quantised and one sample late.
//!
//! The controller needs x = [x1, x2, x3] at the time its command takes effect. The estimator
//! is a steady-state Kalman filter on the nominal model of eq. (1), linearised only in the
//! valve term (the flow Q̄(u, p_L) of the last command enters as a known input), augmented
//! with the lumped uncertainties Δ2 (load force and model error, m/s²) and Δ3 (Pa/s) of
//! eq. (2), and optionally Δ2's rate (a random ramp instead of a random step, which follows a
//! slowly varying load with a lag of second instead of first order). After periods without a
//! measurement (a host stall) it is the time-varying filter until its covariance is back at the
//! steady state (docs/daemon.md, "Missed periods"). Each sample it
//! corrects with the delayed measurement and predicts one period ahead with the command that
//! was applied meanwhile, which removes the one-sample delay from the loop as far as the model
//! is right. Why not a filtered difference: see docs/control.md, "Velocity estimation".

use crate::control::StateEstimate;
use crate::params::PlantParams;
use crate::plant::valve_flow_m3ps;
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// Number of estimator states: [x1, x2, x3, Δ2, Δ3, Δ̇2].
pub const STATES: usize = 6;
type Vector6 = SVector<f64, STATES>;
type Matrix6 = SMatrix<f64, STATES, STATES>;
type Matrix6x2 = SMatrix<f64, STATES, 2>;
use serde::{Deserialize, Serialize};

/// What the sensors delivered for one sample (SI units).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorSample {
    pub position_m: f64,
    pub p_a_pa: f64,
    pub p_b_pa: f64,
}

impl SensorSample {
    /// p_L = p_A − p_B.
    pub fn load_pressure_pa(&self) -> f64 {
        self.p_a_pa - self.p_b_pa
    }
}

/// Noise model of the Kalman filter (standard deviations per sample, SI).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorTuning {
    /// Position measurement noise (m); the 0.1 µm quantisation plus margin.
    pub position_noise_m: f64,
    /// Load-pressure measurement noise (Pa).
    pub pressure_noise_pa: f64,
    /// Velocity process noise per sample (m/s).
    pub velocity_process_mps: f64,
    /// Pressure process noise per sample (Pa): valve-model error.
    pub pressure_process_pa: f64,
    /// Random walk of the Δ2 estimate per sample (m/s²).
    pub delta2_process_mps2: f64,
    /// Random walk of the Δ3 estimate per sample (Pa/s).
    pub delta3_process_paps: f64,
    /// Random walk of Δ2's rate per sample (m/s³). 0 (the default): Δ2 is a random walk and
    /// the rate state stays at 0, exactly the five-state filter.
    pub delta2_rate_process_mps3: f64,
    /// StateEstimate age in samples: 1 = one sample late (the daemon), 0 = current.
    pub delay_samples: u32,
}

impl Default for EstimatorTuning {
    fn default() -> Self {
        Self {
            position_noise_m: 0.2e-6,
            pressure_noise_pa: 2.0e3,
            velocity_process_mps: 1.0e-4,
            pressure_process_pa: 2.0e4,
            delta2_process_mps2: 2.0,
            delta3_process_paps: 2.0e6,
            delta2_rate_process_mps3: 0.0,
            delay_samples: 1,
        }
    }
}

/// Steady-state Kalman filter with one-step prediction; after missed periods, the
/// time-varying filter until its covariance is back at the steady state.
#[derive(Clone, Debug)]
pub struct Estimator {
    model: PlantParams,
    delay_samples: u32,
    phi: Matrix6,
    gamma: Vector6,
    /// Response over one period to a unit force (N) held on the piston against +x2: how the
    /// law's fed-forward friction enters the prediction.
    gamma_force: Vector6,
    gain: Matrix6x2,
    /// The prior covariance `gain` is the gain of (the steady state).
    p_steady: Matrix6,
    /// The prior covariance while it is off the steady state: grown by [`Self::propagate`]
    /// (periods without a measurement), shrunk back by the corrections. `None`: the steady
    /// state, and `gain` is used as it is (the filter of every normal period, to the bit).
    p_off_steady: Option<Matrix6>,
    q: Matrix6,
    r: Matrix2<f64>,
    h: SMatrix<f64, 2, STATES>,
    /// Prior estimate for the next measurement's sample time.
    prior: Vector6,
    /// Command applied since the last measurement (V).
    u_applied_v: f64,
    /// Dry friction the law fed forward since the last measurement (N, against +x2).
    friction_applied_n: f64,
    initialised: bool,
}

impl Estimator {
    pub fn new(model: PlantParams, tuning: EstimatorTuning, dt_s: f64) -> Self {
        let p = &model;
        let c = 4.0 * p.beta_e_pa / p.vt_m3;
        // Continuous model ξ̇ = A ξ + B q with ξ = [x1, x2, x3, Δ2, Δ3, Δ̇2], q = valve flow
        // (m³/s).
        let mut m = SMatrix::<f64, 7, 7>::zeros();
        m[(0, 1)] = 1.0;
        m[(1, 0)] = -p.k_npm / p.m_kg;
        m[(1, 1)] = -p.b_nspm / p.m_kg;
        m[(1, 2)] = p.ap_m2 / p.m_kg;
        m[(1, 3)] = 1.0;
        m[(2, 1)] = -c * p.ap_m2;
        m[(2, 2)] = -c * p.ctl_m3ps_pa;
        m[(2, 4)] = 1.0;
        m[(3, 5)] = 1.0;
        m[(2, 6)] = c;
        // Exact ZOH discretisation through the augmented exponential.
        let e = (m * dt_s).exp();
        let phi: Matrix6 = e.fixed_view::<6, 6>(0, 0).into_owned();
        let gamma: Vector6 = e.fixed_view::<6, 1>(0, 6).into_owned();
        // A held force acts like a held Δ2 = −F/m: the response to Δ2 = 1 less Δ2 itself.
        let gamma_force = -(phi.column(3) - Vector6::new(0.0, 0.0, 0.0, 1.0, 0.0, 0.0)) / p.m_kg;
        let (gain, p_steady) = steady_state_gain(&phi, &tuning);
        let (q, r, h) = noise(&tuning);
        Self {
            model,
            delay_samples: tuning.delay_samples.min(1),
            phi,
            gamma,
            gamma_force,
            gain,
            p_steady,
            p_off_steady: None,
            q,
            r,
            h,
            prior: Vector6::zeros(),
            u_applied_v: 0.0,
            friction_applied_n: 0.0,
            initialised: false,
        }
    }

    /// Correct with a measurement, then return the state estimate for the current sample time
    /// (predicted one period ahead when the measurement is one sample late).
    pub fn estimate(&mut self, s: &SensorSample) -> StateEstimate {
        let y = Vector2::new(s.position_m, s.load_pressure_pa());
        if !self.initialised {
            // Start at rest at the measured point: the bumpless start of the loop.
            self.prior = Vector6::new(y[0], 0.0, y[1], 0.0, 0.0, 0.0);
            self.initialised = true;
        }
        let innovation = y - Vector2::new(self.prior[0], self.prior[2]);
        let gain = self.correct_covariance();
        let posterior = self.prior + gain * innovation;
        let out = if self.delay_samples == 1 {
            let predicted = self.predict(&posterior, self.u_applied_v, self.friction_applied_n);
            self.prior = predicted;
            self.predict_covariance();
            predicted
        } else {
            self.prior = posterior; // propagated in `applied`
            posterior
        };
        Self::measurement(&out)
    }

    /// Tell the estimator which command was really applied this sample (after saturation),
    /// and the dry friction (N) the law fed forward with it ([`Command::friction_n`]).
    ///
    /// [`Command::friction_n`]: crate::control::Command::friction_n
    pub fn applied(&mut self, u_v: f64, friction_n: f64) {
        self.u_applied_v = u_v;
        self.friction_applied_n = friction_n;
        if self.delay_samples == 0 && self.initialised {
            self.prior = self.predict(&self.prior, u_v, friction_n);
            self.predict_covariance();
        }
    }

    /// One period of prediction without a measurement (a missed period: the valve held its
    /// command): the prior advances with the applied command, and its covariance grows, so the
    /// next correction weighs the measurement as much as that uncertainty calls for. (With the
    /// steady-state gain, one correction after n ≥ 2 open-loop periods is an unstable error
    /// map for trains of stalls: docs/daemon.md, "Missed periods".) The new estimate.
    pub fn propagate(&mut self) -> StateEstimate {
        self.prior = self.predict(&self.prior, self.u_applied_v, self.friction_applied_n);
        let p = self.p_off_steady.unwrap_or(self.p_steady);
        self.p_off_steady = Some(self.covariance_after_one_period(&p));
        Self::measurement(&self.prior)
    }

    /// The gain of this correction: the steady one, or from the off-steady covariance, which
    /// it updates to the posterior's (Joseph form: stays symmetric positive definite).
    fn correct_covariance(&mut self) -> Matrix6x2 {
        let Some(p) = self.p_off_steady else {
            return self.gain;
        };
        let Some(k) = self.gain_of(&p) else {
            self.p_off_steady = None;
            return self.gain;
        };
        let i_kh = Matrix6::identity() - k * self.h;
        let post = i_kh * p * i_kh.transpose() + k * self.r * k.transpose();
        self.p_off_steady = Some((post + post.transpose()) * 0.5);
        k
    }

    /// The posterior covariance (off steady) on to the next prior; back to `None` once the
    /// gain it gives is the steady gain to 1e-9 in every element.
    fn predict_covariance(&mut self) {
        let Some(post) = self.p_off_steady else {
            return;
        };
        let p = self.covariance_after_one_period(&post);
        let back = self.gain_of(&p).is_none_or(|k| {
            k.iter().zip(self.gain.iter()).all(|(a, b)| (a - b).abs() <= 1e-9 * b.abs())
        });
        self.p_off_steady = (!back).then_some(p);
    }

    /// The Kalman gain of prior covariance `p`: P Hᵀ (H P Hᵀ + R)⁻¹ (`None`: not invertible).
    fn gain_of(&self, p: &Matrix6) -> Option<Matrix6x2> {
        let s = self.h * p * self.h.transpose() + self.r;
        s.try_inverse().map(|s_inv| p * self.h.transpose() * s_inv)
    }

    /// Φ P Φᵀ + Q, symmetrised.
    fn covariance_after_one_period(&self, p: &Matrix6) -> Matrix6 {
        let next = self.phi * p * self.phi.transpose() + self.q;
        (next + next.transpose()) * 0.5
    }

    fn measurement(x: &Vector6) -> StateEstimate {
        StateEstimate {
            x1_m: x[0],
            x2_mps: x[1],
            x3_pa: x[2],
            delta2_mps2: x[3],
            delta3_paps: x[4],
            delta2_rate_mps3: x[5],
        }
    }

    fn predict(&self, x: &Vector6, u_v: f64, friction_n: f64) -> Vector6 {
        self.phi * x
            + self.gamma * valve_flow_m3ps(&self.model, u_v, x[2])
            + self.gamma_force * friction_n
    }

    pub fn reset(&mut self) {
        self.initialised = false;
        self.u_applied_v = 0.0;
        self.friction_applied_n = 0.0;
        self.p_off_steady = None;
    }

    /// The filter's whole state: the prior [x1, x2, x3, Δ2, Δ3, Δ̇2] and the command applied
    /// since the last measurement (for the linearisation of the sampled loop in
    /// src/analysis.rs).
    pub fn state(&self) -> ([f64; STATES], f64) {
        (self.prior.into(), self.u_applied_v)
    }

    /// Set the whole state (the inverse of [`Estimator::state`]); marks the filter started.
    pub fn set_state(&mut self, prior: [f64; STATES], u_applied_v: f64) {
        self.prior = Vector6::from(prior);
        self.u_applied_v = u_applied_v;
        self.initialised = true;
        self.p_off_steady = None;
    }
}

/// The steady-state Kalman gain (construction time only). With Δ̇2 modelled, by the doubling
/// algorithm (about ten steps; the gain design tries hundreds of tunings); without it, by the
/// plain Riccati iteration this filter has always used, so today's tunings get today's gain
/// to the last bit.
/// Also the prior covariance the gain is that of.
fn steady_state_gain(phi: &Matrix6, t: &EstimatorTuning) -> (Matrix6x2, Matrix6) {
    if t.delta2_rate_process_mps3 != 0.0 {
        if let Some(kp) = doubling_gain(phi, t) {
            return kp;
        }
    }
    iterated_gain(phi, t)
}

/// Process and measurement covariances and the measurement matrix of the filter.
fn noise(t: &EstimatorTuning) -> (Matrix6, Matrix2<f64>, SMatrix<f64, 2, STATES>) {
    let q = Matrix6::from_diagonal(&Vector6::new(
        1e-18,
        t.velocity_process_mps.powi(2),
        t.pressure_process_pa.powi(2),
        t.delta2_process_mps2.powi(2),
        t.delta3_process_paps.powi(2),
        t.delta2_rate_process_mps3.powi(2),
    ));
    let r = Matrix2::from_diagonal(&Vector2::new(
        t.position_noise_m.powi(2),
        t.pressure_noise_pa.powi(2),
    ));
    let mut h = SMatrix::<f64, 2, STATES>::zeros();
    h[(0, 0)] = 1.0;
    h[(1, 2)] = 1.0;
    (q, r, h)
}

/// The prior covariance P = Φ P Φᵀ − Φ P Hᵀ (H P Hᵀ + R)⁻¹ H P Φᵀ + Q by the structured
/// doubling algorithm (the filter's DARE in control form, A = Φᵀ, G = Hᵀ R⁻¹ H), then
/// K = P Hᵀ (H P Hᵀ + R)⁻¹. None if it does not converge.
fn doubling_gain(phi: &Matrix6, t: &EstimatorTuning) -> Option<(Matrix6x2, Matrix6)> {
    let (q, r, h) = noise(t);
    let mut a = phi.transpose();
    let mut g = h.transpose() * r.try_inverse()? * h;
    let mut x = q;
    for _ in 0..60 {
        let w = (Matrix6::identity() + g * x).try_inverse()?;
        let a_next = a * w * a;
        let g_next = g + a * w * g * a.transpose();
        let x_next = x + a.transpose() * x * w * a;
        let done = (x_next - x).norm() <= 1e-14 * x_next.norm();
        (a, g, x) =
            (a_next, (g_next + g_next.transpose()) * 0.5, (x_next + x_next.transpose()) * 0.5);
        if done {
            let s = h * x * h.transpose() + r;
            let k = x * h.transpose() * s.try_inverse()?;
            return k.iter().all(|v| v.is_finite()).then_some((k, x));
        }
    }
    None
}

/// Iterate the discrete Riccati equation to its fixed point.
fn iterated_gain(phi: &Matrix6, t: &EstimatorTuning) -> (Matrix6x2, Matrix6) {
    let (q, r, h) = noise(t);
    // Without a rate noise the rate state's covariance starts and stays exactly 0, so its gain
    // row is 0 and the other gains are those of the five-state filter to the last bit.
    let mut start = Vector6::repeat(1e-12);
    if t.delta2_rate_process_mps3 == 0.0 {
        start[5] = 0.0;
    }
    let mut p = q * 1e3 + Matrix6::from_diagonal(&start);
    let mut k = Matrix6x2::zeros();
    let mut p_of_k = p;
    for _ in 0..20_000 {
        let s = h * p * h.transpose() + r;
        let s_inv = s.try_inverse().expect("innovation covariance is positive definite");
        let k_new = p * h.transpose() * s_inv;
        let p_post = (Matrix6::identity() - k_new * h) * p;
        p_of_k = p;
        p = phi * p_post * phi.transpose() + q;
        p = (p + p.transpose()) * 0.5;
        let done = (k_new - k).norm() <= 1e-12 * k_new.norm();
        k = k_new;
        if done {
            break;
        }
    }
    (k, p_of_k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::load::Load;
    use crate::plant::{Plant, State};

    /// Run the true plant under an open-loop command and compare the estimate with the truth.
    fn track(delay: u32, load: Load) -> (f64, f64) {
        let (v, vmax, _) = track_told(delay, load, 0.0);
        (v, vmax)
    }

    /// [`track`], the estimator told of a force `told_n` on the piston each sample; also the
    /// last Δ̂2 (m/s²).
    fn track_told(delay: u32, load: Load, told_n: f64) -> (f64, f64, f64) {
        let model = PlantParams::nominal();
        let tuning = EstimatorTuning { delay_samples: delay, ..Default::default() };
        let mut est = Estimator::new(model, tuning, 1e-3);
        let mut plant = Plant::new(model, load, State::zeros());
        let mut last = plant.sensors();
        let (mut max_v_err, mut max_v, mut delta2) = (0.0f64, 0.0f64, 0.0);
        for k in 0..3000 {
            let now = plant.sensors();
            let seen = if delay == 1 { last } else { now };
            let m = est.estimate(&SensorSample {
                position_m: (seen.position_m * 1e7).round() / 1e7,
                p_a_pa: seen.p_a_pa.round(),
                p_b_pa: seen.p_b_pa.round(),
            });
            if k > 500 {
                max_v_err = max_v_err.max((m.x2_mps - plant.velocity_mps()).abs());
                max_v = max_v.max(plant.velocity_mps().abs());
            }
            delta2 = m.delta2_mps2;
            let u = 2.0 * (k as f64 * 1e-3 * std::f64::consts::TAU * 2.0).sin();
            est.applied(u, told_n);
            last = now;
            plant.step(u, 1e-3);
        }
        (max_v_err, max_v, delta2)
    }

    #[test]
    fn velocity_estimate_tracks_truth_through_the_delay() {
        for delay in [0, 1] {
            let (err, vmax) = track(delay, Load::None);
            assert!(vmax > 0.02, "excitation too small: {vmax}");
            assert!(err < 0.01 * vmax, "delay {delay}: velocity error {err} of {vmax}");
        }
    }

    #[test]
    fn doubling_and_iteration_reach_the_same_gain() {
        let phi = Estimator::new(PlantParams::nominal(), EstimatorTuning::default(), 1e-3).phi;
        let t = EstimatorTuning { delta2_rate_process_mps3: 100.0, ..Default::default() };
        let (d, i) = (doubling_gain(&phi, &t).unwrap().0, iterated_gain(&phi, &t).0);
        assert!((d - i).norm() <= 1e-9 * i.norm(), "doubling {d} iteration {i}");
        assert!(d.row(5).norm() > 0.0, "the rate state is corrected");
        // Without the rate noise its gain row is exactly zero.
        let k = iterated_gain(&phi, &EstimatorTuning::default()).0;
        assert_eq!(k.row(5).norm(), 0.0);
    }

    #[test]
    fn a_force_the_law_fed_forward_is_not_estimated_again_as_a_disturbance() {
        // A held 100 N on the 1.7 kg piston (the plant's load stands in for its friction).
        let f = 100.0;
        let load = Load::Step { force_n: f, at_s: 0.0 };
        let m_kg = PlantParams::nominal().m_kg;
        let (_, _, unknown) = track_told(1, load.clone(), 0.0);
        let (err, vmax, known) = track_told(1, load, f);
        assert!((unknown + f / m_kg).abs() < 0.05 * f / m_kg, "untold: Δ̂2 {unknown}");
        assert!(known.abs() < 0.05 * f / m_kg, "told: Δ̂2 {known}, not ≈ 0");
        assert!(err < 0.01 * vmax, "told: velocity error {err} of {vmax}");
    }

    #[test]
    fn unknown_load_is_absorbed_by_the_disturbance_state() {
        let (err, vmax) = track(1, Load::Sine { amplitude_n: 200.0, frequency_hz: 1.0 });
        assert!(err < 0.03 * vmax, "velocity error {err} of {vmax} under an unmodelled load");
    }
}
