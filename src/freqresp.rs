//! Frequency and time responses for judging an identification (issue 10, the report's plots):
//! the measured response of command → position at the experiment's frequencies, the
//! identified model's linearised response (eq. 1 at mid-stroke, p_L ≈ 0), and the identified
//! plant driven by the logged command. Pure computation (the simulation allocates its output).

use nalgebra::Complex;

use crate::ident::{Identified, Record};
use crate::load::Load;
use crate::params::PlantParams;
use crate::plant::{Plant, State};

/// One point of a frequency response: position per command (m/V) at `f_hz`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResponsePoint {
    pub f_hz: f64,
    pub h: Complex<f64>,
}

impl ResponsePoint {
    pub fn magnitude_db(&self) -> f64 {
        20.0 * self.h.norm().log10()
    }
    /// Phase in degrees, unwrapped by the caller if needed.
    pub fn phase_deg(&self) -> f64 {
        self.h.arg().to_degrees()
    }
}

/// The measured command → position response at each of `freqs_hz`: the cross spectrum over
/// the auto spectrum of the command, summed over the record's stretches (each Hann-windowed,
/// means removed), `Σ X·U* / Σ |U|²`. Under the closed loop this is unbiased only where the
/// command's excitation dominates the noise fed back: the experiment's own frequencies.
/// Frequencies no stretch of at least four periods resolves are left out.
pub fn measured_response(r: &Record, freqs_hz: &[f64]) -> Vec<ResponsePoint> {
    response_to_command(r, &r.x_m, freqs_hz)
}

/// [`measured_response`] of any signal `y` sampled with the record (`y[k]` beside `r.u_v[k]`).
pub fn response_to_command(r: &Record, y: &[f64], freqs_hz: &[f64]) -> Vec<ResponsePoint> {
    let stretches = r.stretches();
    freqs_hz
        .iter()
        .filter_map(|&f| {
            let (mut cross, mut auto) = (Complex::new(0.0, 0.0), 0.0);
            for g in &stretches {
                let n = g.len();
                if (n as f64) * r.dt_s * f < 4.0 {
                    continue;
                }
                let dft = |v: &[f64]| {
                    let mean = v.iter().sum::<f64>() / n as f64;
                    v.iter().enumerate().fold(Complex::new(0.0, 0.0), |acc, (k, &s)| {
                        let w =
                            0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / (n - 1) as f64).cos();
                        let ph = -std::f64::consts::TAU * f * k as f64 * r.dt_s;
                        acc + Complex::from_polar(w * (s - mean), ph)
                    })
                };
                let x = dft(&y[g.clone()]);
                let u = dft(&r.u_v[g.clone()]);
                cross += x * u.conj();
                auto += u.norm_sqr();
            }
            (auto > 0.0).then(|| ResponsePoint { f_hz: f, h: cross / auto })
        })
        .collect()
}

/// The identified model's command → position response at `f_hz`: [`linear_response`] with
/// the fitted flow gain at p_L = 0 and the β_e fit's delay.
pub fn model_response(id: &Identified, dt_s: f64, f_hz: f64) -> Complex<f64> {
    let kqv = id.flow_gain.0 * id.model.supply_drop_pa().sqrt();
    linear_response(&id.model, kqv, id.high_band.delay_samples, dt_s, f_hz)
}

/// Eq. (1) linearised at mid-stroke, command → *sampled* position at `f_hz`: the continuous
/// response `x/u = k_qv V(s) Z(s) / (A_p s + (C_tl + s V_t/4β_e)(m s² + b s + K)/A_p)` (k_qv
/// the flow per volt at the run's pressure drop, V the valve's lag (`p.valve_natural_hz`),
/// Z the held command `(1 − e^{−sT})/(sT)` delayed by `delay_samples`·T) summed over its
/// images `s + i k ω_s`, which sampling folds onto `f_hz`.
pub fn linear_response(
    p: &PlantParams,
    kqv: f64,
    delay_samples: f64,
    dt_s: f64,
    f_hz: f64,
) -> Complex<f64> {
    sampled(dt_s, f_hz, POSITION_IMAGES, |s| held_position(p, kqv, delay_samples, dt_s, s))
}

/// The same linearised eq. (1), command → *sampled* load pressure at `f_hz` (Pa/V): the force
/// balance `A_p p_L = (m s² + b s + K) x` of [`linear_response`]'s position, summed over more
/// images and their tail (the pressure falls only as 1/ω² above its pole: with an ideal valve
/// and the paper's leakage it settles within each held sample, and the images carry it).
pub fn pressure_response(
    p: &PlantParams,
    kqv: f64,
    delay_samples: f64,
    dt_s: f64,
    f_hz: f64,
) -> Complex<f64> {
    pressure_images(p, kqv, delay_samples, dt_s, f_hz, PRESSURE_IMAGES, true)
}

fn pressure_images(
    p: &PlantParams,
    kqv: f64,
    delay_samples: f64,
    dt_s: f64,
    f_hz: f64,
    images: i32,
    tail: bool,
) -> Complex<f64> {
    let h = |s: Complex<f64>| {
        (s * s * p.m_kg + s * p.b_nspm + p.k_npm) * held_position(p, kqv, delay_samples, dt_s, s)
            / p.ap_m2
    };
    let sum = sampled(dt_s, f_hz, images, h);
    // A fractional delay d turns each image by e^{−i2πkd}: that tail cancels itself and the
    // sum converges fast (measured 2e-4 in ln H at ±20, 0.3 delay; the correction below
    // would make it 1e-2).
    if !tail || (delay_samples - delay_samples.round()).abs() > 1e-9 {
        return sum;
    }
    // Beyond ±K the terms go as C/(k + a)², a = f·T: Σ_{k>K} ≈ C/(K + ½ + a), from the last
    // term on each side (measured 2e-5 in ln H at ±20 for the ideal valve, 2e-2 without).
    let (a, k) = (f_hz * dt_s, images as f64);
    let at = |k: f64| h(image(dt_s, f_hz, k));
    sum + at(k) * ((k + a).powi(2) / (k + 0.5 + a)) + at(-k) * ((k - a).powi(2) / (k + 0.5 - a))
}

/// Images of the sampling rate summed on each side for the position: the held,
/// mass-filtered response falls as 1/ω⁴ above the hydraulic resonance.
const POSITION_IMAGES: i32 = 3;
/// ... and for the pressure, with the tail beyond them estimated.
const PRESSURE_IMAGES: i32 = 20;

/// Σ_k h(i(ω + k ω_s)) over `images` on each side: what sampling folds onto ω.
fn sampled(
    dt_s: f64,
    f_hz: f64,
    images: i32,
    h: impl Fn(Complex<f64>) -> Complex<f64>,
) -> Complex<f64> {
    (-images..=images).map(|k| h(image(dt_s, f_hz, k as f64))).sum()
}

/// The k-th image of `f_hz` as a point of the imaginary axis: s = i(ω + k ω_s).
fn image(dt_s: f64, f_hz: f64, k: f64) -> Complex<f64> {
    Complex::new(0.0, std::f64::consts::TAU * f_hz + k * (std::f64::consts::TAU / dt_s))
}

/// The continuous response of the position to the held, delayed command at `s`.
fn held_position(
    p: &PlantParams,
    kqv: f64,
    delay_samples: f64,
    dt_s: f64,
    s: Complex<f64>,
) -> Complex<f64> {
    let one = Complex::new(1.0, 0.0);
    let valve = valve_lag(p, s);
    let hold = (one - (-s * dt_s).exp()) / (s * dt_s);
    let delay = (-s * (delay_samples * dt_s)).exp();
    let c = p.vt_m3 / (4.0 * p.beta_e_pa);
    let force = s * s * p.m_kg + s * p.b_nspm + p.k_npm;
    valve * hold * delay * kqv / (s * p.ap_m2 + (s * c + p.ctl_m3ps_pa) * force / p.ap_m2)
}

/// The same linearised eq. (1), force on the piston → position at `f_hz` (m/N): how a force
/// that is not the load pressure's (friction) moves it, `−(C_tl + s V_t/4β_e)/(A_p² s + (C_tl +
/// s V_t/4β_e)(m s² + b s + K))`.
pub fn force_response(p: &PlantParams, f_hz: f64) -> Complex<f64> {
    let (s, c, force) = chamber_and_piston(p, f_hz);
    -c / (s * p.ap_m2 * p.ap_m2 + c * force)
}

/// At s = i2πf: s, the chambers' admittance `C_tl + s V_t/4β_e` and the piston's impedance
/// `m s² + b s + K`, as the force responses use them.
fn chamber_and_piston(p: &PlantParams, f_hz: f64) -> (Complex<f64>, Complex<f64>, Complex<f64>) {
    let s = Complex::new(0.0, std::f64::consts::TAU * f_hz);
    let c = s * (p.vt_m3 / (4.0 * p.beta_e_pa)) + p.ctl_m3ps_pa;
    (s, c, s * s * p.m_kg + s * p.b_nspm + p.k_npm)
}

/// ... and force on the piston → load pressure (Pa/N): `s A_p/(A_p² s + (C_tl + s V_t/4β_e)(m s² +
/// b s + K))`, the chambers' share of a friction force.
pub fn force_pressure_response(p: &PlantParams, f_hz: f64) -> Complex<f64> {
    let (s, c, force) = chamber_and_piston(p, f_hz);
    s * p.ap_m2 / (s * p.ap_m2 * p.ap_m2 + c * force)
}

/// The spool's second-order lag at s (`p.valve_natural_hz`; 1 for the ideal valve).
fn valve_lag(p: &PlantParams, s: Complex<f64>) -> Complex<f64> {
    match p.valve_natural_hz {
        Some(fv) => {
            let w = std::f64::consts::TAU * fv;
            Complex::new(w * w, 0.0) / (s * s + s * (2.0 * p.valve_damping * w) + w * w)
        }
        None => Complex::new(1.0, 0.0),
    }
}

/// Harmonics of the sampling rate summed in [`intersample_mass_kg`] (the terms fall as 1/n²).
const INTERSAMPLE_HARMONICS: u32 = 2000;

/// The mass (kg) a force balance on *sampled* pressures misses, to add to its estimate.
///
/// The valve holds each command for a sample, so the flow is a staircase around the smooth
/// flow A_p ẋ that moves the piston, and the pressure carries a ripple of one sample's period,
/// its integral through the chamber (`(V_t/4β_e) ṗ_L + C_tl p_L = ripple flow`). The ripple
/// is zero on average, but not where it is sampled: a command ramping at u̇ leaves
/// the sampled p_L short of the one the piston feels by
/// `A_p·Δp_L = k_h ẍ Σ_{n≠0} V(iω_n) / (ω_n² − iω_n ω_p)`, with ω_n = 2πn/T, V the valve's lag,
/// ω_p = 4β_e C_tl/V_t and k_h = 4β_e A_p²/V_t: a mass. For the ideal valve and tight seals
/// it is k_h T²/12 (0.8 kg for a 3.6 kg cylinder at 1 kHz, measured −22 % without it); a real
/// valve's lag removes most of it (about −6 % of that for 300 Hz at 1 kHz). The command is
/// taken to change at the sampling instants, as the daemon's does within a few µs.
pub fn intersample_mass_kg(p: &PlantParams, dt_s: f64) -> f64 {
    let k_h = 4.0 * p.beta_e_pa * p.ap_m2 * p.ap_m2 / p.vt_m3;
    let w_p = 4.0 * p.beta_e_pa * p.ctl_m3ps_pa / p.vt_m3;
    let sum: f64 = (1..=INTERSAMPLE_HARMONICS)
        .map(|n| {
            let w = std::f64::consts::TAU * n as f64 / dt_s;
            let s = Complex::new(0.0, w);
            // n and −n are conjugates: twice the real part.
            2.0 * (valve_lag(p, s) / Complex::new(w * w, -w * w_p)).re
        })
        .sum();
    k_h * sum
}

/// (t_s, x_m, p_l_pa).
pub type TimeRow = (f64, f64, f64);

/// The time-domain check: the identified plant (the two-chamber model with `model`) started
/// at rest at the measured position and load pressure of sample `start` of the record, driven
/// for `len` samples by the logged command (delayed by the fitted whole samples), with the
/// fitted constant force as load. Returns (measured, simulated) as (t_s, x_m, p_l_pa) rows;
/// `start..start + len` must lie inside one stretch.
pub fn simulate_logged(
    r: &Record,
    id: &Identified,
    start: usize,
    len: usize,
) -> (Vec<TimeRow>, Vec<TimeRow>) {
    let model: PlantParams = id.model;
    let end = (start + len).min(r.x_m.len());
    let load = Load::Step { force_n: -id.offset_n, at_s: 0.0 };
    let mut plant = Plant::new(model, load, State::new(r.x_m[start], 0.0, r.p_l_pa[start]));
    let mut measured = Vec::with_capacity(end - start);
    let mut simulated = Vec::with_capacity(end - start);
    for k in start..end {
        let t = (k - start) as f64 * r.dt_s;
        measured.push((t, r.x_m[k], r.p_l_pa[k]));
        simulated.push((t, plant.position_m(), plant.load_pressure_pa()));
        let u = r.u_v[k.saturating_sub(id.delay_samples).max(start)];
        plant.step(u, r.dt_s);
    }
    (measured, simulated)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sampled_pressure_with_its_tail_matches_the_long_sum() {
        // The paper's leaky cylinder (its pressure settles within a sample with an ideal
        // valve: the images matter most), and a 150 Hz valve; whole and fractional delays.
        let dt = 1e-3;
        let ideal = PlantParams::nominal();
        let valve = PlantParams { valve_natural_hz: Some(150.0), ..ideal };
        for p in [ideal, valve] {
            for delay in [1.0, 1.3] {
                for f in [80.0, 195.0, 305.0, 440.0] {
                    let long = pressure_images(&p, 1e-6, delay, dt, f, 20_000, false);
                    let short = pressure_response(&p, 1e-6, delay, dt, f);
                    let plain = pressure_images(&p, 1e-6, delay, dt, f, PRESSURE_IMAGES, false);
                    let err = (short / long).ln().norm();
                    assert!(err < 1e-3, "{f} Hz delay {delay}: {err}");
                    // The tail matters: without it the ideal valve's is 1–2 % off.
                    if delay == 1.0 && p.valve_natural_hz.is_none() {
                        assert!((plain / long).ln().norm() > 5e-3, "{f} Hz");
                    }
                }
            }
        }
    }

    #[test]
    fn the_intersample_mass_is_k_h_t2_over_12_for_an_ideal_valve_and_tight_seals() {
        let dt = 1e-3;
        let tight = PlantParams { ctl_m3ps_pa: 0.0, ..PlantParams::nominal() };
        let k_h = 4.0 * tight.beta_e_pa * tight.ap_m2 * tight.ap_m2 / tight.vt_m3;
        let m = intersample_mass_kg(&tight, dt);
        assert!((m / (k_h * dt * dt / 12.0) - 1.0).abs() < 1e-3, "{m} kg");
        // Leakage damps the ripple (the paper's: its pole 4β_e C_tl/V_t ≈ 4000 rad/s).
        let leaky = intersample_mass_kg(&PlantParams::nominal(), dt);
        assert!(leaky > 0.5 * m && leaky < 0.95 * m, "{leaky} of {m} kg");
        // A 300 Hz valve smooths the staircase: a small share, of the other sign.
        let valve = PlantParams { valve_natural_hz: Some(300.0), valve_damping: 0.7, ..tight };
        let v = intersample_mass_kg(&valve, dt);
        assert!(v < 0.0 && v > -0.15 * m, "{v} of {m} kg");
        // At 4 kHz a sixteenth.
        let fast = intersample_mass_kg(&tight, dt / 4.0);
        assert!((fast * 16.0 / m - 1.0).abs() < 1e-3, "{fast} of {m} kg");
    }
}
