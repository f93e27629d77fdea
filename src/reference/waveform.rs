//! Waveform descriptions (serde) and their compiled, allocation-free evaluators.

use std::f64::consts::TAU;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::profile::Profile;
use super::{Demand, ReferenceError};

/// One sine of a multisine: `amplitude_m · sin(2π·frequency_hz·t + phase_rad)`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SineComponent {
    pub amplitude_m: f64,
    pub frequency_hz: f64,
    #[serde(default)]
    pub phase_rad: f64,
}

/// How a position profile is interpolated between its samples.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Piecewise linear: velocity is piecewise constant, acceleration 0.
    #[default]
    Linear,
    /// Cubic spline with zero slope at both ends (C2 inside; the profile starts and ends at rest,
    /// so holding the end values is C1). May overshoot between samples near sharp corners.
    Cubic,
}

/// The shape of the demand, tagged by `kind` in TOML. Times are measured from `Reference::start`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Waveform {
    /// Paper Section 4 "low" demand: 25 mm·(sin 0.8πt + sin 0.4πt + sin 0.2πt). Peak ≈ 55.8 mm.
    PaperLow {},
    /// Paper Section 4 "high" demand: 25 mm·(sin 1.6πt + sin 0.8πt + sin 0.4πt). Peak ≈ 55.8 mm.
    PaperHigh {},
    /// Sum of sines.
    Multisine { components: Vec<SineComponent> },
    /// Fixed position (before `offset_m`/`amplitude_scale`). `position_m` is required: a
    /// silent default of 0 m drove a rig from 60 mm to 0 in 3 s (issue 14).
    Constant { position_m: f64 },
    /// Hold the position measured when the valve enables (plus `offset_m`): the commissioning
    /// reference, which moves nothing whatever the cylinder's start position.
    HoldPresent {},
    /// 0 before `at_s`, `height_m` after. `rise_s = 0` is a true step (yd_dot = 0 everywhere);
    /// `rise_s > 0` replaces the jump by a quintic smoothstep of that duration (C2, peak
    /// velocity 1.875·height/rise).
    Step {
        height_m: f64,
        #[serde(default)]
        at_s: f64,
        #[serde(default)]
        rise_s: f64,
    },
    /// 0 until `start_s`, then `rate_mps·(t − start_s)`; held after `duration_s` if given.
    Ramp {
        rate_mps: f64,
        #[serde(default)]
        start_s: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        duration_s: Option<f64>,
    },
    /// `amplitude_m · sin(2π·frequency_hz·t + phase_rad)`.
    Sine {
        amplitude_m: f64,
        frequency_hz: f64,
        #[serde(default)]
        phase_rad: f64,
    },
    /// Linear chirp f0→f1 over `duration_s`: φ = 2π(f0·t + (f1−f0)·t²/(2T)). Past the end it
    /// keeps running at f1, phase-continuous (so position and velocity stay continuous).
    SweepLinear { amplitude_m: f64, f0_hz: f64, f1_hz: f64, duration_s: f64 },
    /// Exponential chirp: f(t) = f0·(f1/f0)^(t/T), φ = 2π·f0·T/ln(f1/f0)·((f1/f0)^(t/T) − 1).
    /// Up or down sweeps; past the end it keeps running at f1, phase-continuous.
    SweepLog { amplitude_m: f64, f0_hz: f64, f1_hz: f64, duration_s: f64 },
    /// CSV file with header `t,position` (s, m), strictly increasing times. Loaded once by
    /// `Reference::new`. Holds the first value before the first time and the last after the end.
    Profile {
        path: PathBuf,
        #[serde(default)]
        interpolation: Interpolation,
    },
}

/// A waveform compiled for evaluation: validated, profile loaded, no allocation when sampled.
#[derive(Clone, Debug)]
pub(crate) enum Shape {
    /// (amplitude m, angular frequency rad/s, phase rad)
    Multisine(Vec<(f64, f64, f64)>),
    Constant(f64),
    /// 0 here; `Reference` adds the position measured at `start`.
    HoldPresent,
    Step {
        height: f64,
        at: f64,
        rise: f64,
    },
    Ramp {
        rate: f64,
        start: f64,
        duration: f64,
    },
    SweepLinear {
        amplitude: f64,
        f0: f64,
        f1: f64,
        duration: f64,
    },
    SweepLog {
        amplitude: f64,
        f0: f64,
        f1: f64,
        duration: f64,
    },
    Profile(Profile),
}

pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ReferenceError {
    ReferenceError::Invalid { field: field.into(), reason: reason.into() }
}

pub(crate) fn finite(field: &str, v: f64) -> Result<f64, ReferenceError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(invalid(field, format!("must be finite, got {v}")))
    }
}

fn positive(field: &str, v: f64) -> Result<f64, ReferenceError> {
    if finite(field, v)? > 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, format!("must be > 0, got {v}")))
    }
}

pub(crate) fn non_negative(field: &str, v: f64) -> Result<f64, ReferenceError> {
    if finite(field, v)? >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, format!("must be >= 0, got {v}")))
    }
}

/// The paper's three-sine demands (Section 4): 25 mm each, ω in rad/s.
fn paper(omegas: [f64; 3]) -> Shape {
    Shape::Multisine(omegas.iter().map(|&w| (0.025, w, 0.0)).collect())
}

impl Waveform {
    /// Validate and compile. Error fields are named as in the TOML (`components[1].frequency_hz`).
    pub(crate) fn compile(&self) -> Result<Shape, ReferenceError> {
        use std::f64::consts::PI;
        Ok(match self {
            Waveform::PaperLow {} => paper([0.8 * PI, 0.4 * PI, 0.2 * PI]),
            Waveform::PaperHigh {} => paper([1.6 * PI, 0.8 * PI, 0.4 * PI]),
            Waveform::Multisine { components } => {
                if components.is_empty() {
                    return Err(invalid("components", "needs at least one component"));
                }
                let mut out = Vec::with_capacity(components.len());
                for (i, c) in components.iter().enumerate() {
                    let a = finite(&format!("components[{i}].amplitude_m"), c.amplitude_m)?;
                    let f = positive(&format!("components[{i}].frequency_hz"), c.frequency_hz)?;
                    let p = finite(&format!("components[{i}].phase_rad"), c.phase_rad)?;
                    out.push((a, TAU * f, p));
                }
                Shape::Multisine(out)
            }
            Waveform::Constant { position_m } => {
                Shape::Constant(finite("position_m", *position_m)?)
            }
            Waveform::HoldPresent {} => Shape::HoldPresent,
            Waveform::Step { height_m, at_s, rise_s } => Shape::Step {
                height: finite("height_m", *height_m)?,
                at: finite("at_s", *at_s)?,
                rise: non_negative("rise_s", *rise_s)?,
            },
            Waveform::Ramp { rate_mps, start_s, duration_s } => Shape::Ramp {
                rate: finite("rate_mps", *rate_mps)?,
                start: finite("start_s", *start_s)?,
                duration: match duration_s {
                    Some(d) => positive("duration_s", *d)?,
                    None => f64::INFINITY,
                },
            },
            Waveform::Sine { amplitude_m, frequency_hz, phase_rad } => Shape::Multisine(vec![(
                finite("amplitude_m", *amplitude_m)?,
                TAU * positive("frequency_hz", *frequency_hz)?,
                finite("phase_rad", *phase_rad)?,
            )]),
            Waveform::SweepLinear { amplitude_m, f0_hz, f1_hz, duration_s } => Shape::SweepLinear {
                amplitude: finite("amplitude_m", *amplitude_m)?,
                f0: positive("f0_hz", *f0_hz)?,
                f1: positive("f1_hz", *f1_hz)?,
                duration: positive("duration_s", *duration_s)?,
            },
            Waveform::SweepLog { amplitude_m, f0_hz, f1_hz, duration_s } => {
                let f0 = positive("f0_hz", *f0_hz)?;
                let f1 = positive("f1_hz", *f1_hz)?;
                if f1 == f0 {
                    return Err(invalid(
                        "f1_hz",
                        "must differ from f0_hz for a log sweep (use sine)",
                    ));
                }
                Shape::SweepLog {
                    amplitude: finite("amplitude_m", *amplitude_m)?,
                    f0,
                    f1,
                    duration: positive("duration_s", *duration_s)?,
                }
            }
            Waveform::Profile { path, interpolation } => {
                Shape::Profile(Profile::load(path, *interpolation)?)
            }
        })
    }
}

/// Quintic smoothstep w(s) = 6s⁵ − 15s⁴ + 10s³ on [0, 1] with dw/ds and d²w/ds²; w' = w'' = 0 at
/// both ends, so blending with it is C2. Clamped outside [0, 1].
pub(crate) fn smoothstep5(s: f64) -> (f64, f64, f64) {
    if s <= 0.0 {
        (0.0, 0.0, 0.0)
    } else if s >= 1.0 {
        (1.0, 0.0, 0.0)
    } else {
        let s2 = s * s;
        let w = s2 * s * (10.0 + s * (-15.0 + 6.0 * s));
        let dw = 30.0 * s2 * (1.0 - s) * (1.0 - s);
        let ddw = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s);
        (w, dw, ddw)
    }
}

/// `amplitude·sin φ` with derivatives from the phase and its two derivatives.
fn sine_of_phase(amplitude: f64, phi: f64, dphi: f64, ddphi: f64) -> Demand {
    let (s, c) = phi.sin_cos();
    Demand {
        yd_m: amplitude * s,
        yd_dot_mps: amplitude * c * dphi,
        yd_ddot_mps2: amplitude * (c * ddphi - s * dphi * dphi),
    }
}

/// Which positions a shape can demand (before scale and offset).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Extent {
    /// Lowest and highest demand, m.
    Bounded(f64, f64),
    /// Grows without end (a ramp without `duration_s`).
    Unbounded,
    /// Only known at start (`hold_present`).
    AtStart,
}

impl Shape {
    /// The demand's extremes: analytic where simple, else sampled finely over a horizon that
    /// covers a shape's end or many periods (at most 2e6 samples; checked off the loop).
    pub(crate) fn extent(&self) -> Extent {
        let sampled = |end_s: f64, dt_s: f64| {
            let n = ((end_s / dt_s).ceil() as u64).clamp(2, 2_000_000);
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for i in 0..=n {
                let y = self.eval(end_s * i as f64 / n as f64).yd_m;
                (lo, hi) = (lo.min(y), hi.max(y));
            }
            Extent::Bounded(lo, hi)
        };
        match self {
            Shape::Multisine(c) => {
                let w_min = c.iter().map(|&(_, w, _)| w).fold(f64::INFINITY, f64::min);
                let w_max = c.iter().map(|&(_, w, _)| w).fold(0.0, f64::max);
                // 20 slowest periods (at least 60 s), 200 samples per fastest period.
                sampled((20.0 * TAU / w_min).max(60.0), TAU / w_max / 200.0)
            }
            Shape::Constant(p) => Extent::Bounded(*p, *p),
            Shape::HoldPresent => Extent::AtStart,
            Shape::Step { height, .. } => Extent::Bounded(height.min(0.0), height.max(0.0)),
            Shape::Ramp { rate, duration, .. } => {
                if duration.is_finite() || *rate == 0.0 {
                    let end = if *rate == 0.0 { 0.0 } else { rate * duration };
                    Extent::Bounded(end.min(0.0), end.max(0.0))
                } else {
                    Extent::Unbounded
                }
            }
            Shape::SweepLinear { amplitude, .. } | Shape::SweepLog { amplitude, .. } => {
                Extent::Bounded(-amplitude.abs(), amplitude.abs())
            }
            Shape::Profile(p) => sampled(p.end_s().max(1e-3), p.end_s().max(1e-3) / 1e5),
        }
    }

    /// The highest frequency the shape demands (Hz), if it is made of sines.
    pub(crate) fn max_frequency_hz(&self) -> Option<f64> {
        match self {
            Shape::Multisine(c) => Some(c.iter().map(|&(_, w, _)| w / TAU).fold(0.0, f64::max)),
            Shape::SweepLinear { f0, f1, .. } | Shape::SweepLog { f0, f1, .. } => Some(f0.max(*f1)),
            _ => None,
        }
    }

    /// An upper bound of |ẏ_d| (m/s): analytic for sines, sweeps, ramps and smoothed steps
    /// (a true step demands no speed: its derivative is 0), sampled for profiles.
    pub(crate) fn max_speed_mps(&self) -> f64 {
        match self {
            Shape::Multisine(c) => c.iter().map(|&(a, w, _)| a.abs() * w).sum(),
            Shape::Constant(_) | Shape::HoldPresent => 0.0,
            Shape::Step { height, rise, .. } => {
                if *rise > 0.0 {
                    1.875 * height.abs() / rise
                } else {
                    0.0
                }
            }
            Shape::Ramp { rate, .. } => rate.abs(),
            Shape::SweepLinear { amplitude, f0, f1, .. }
            | Shape::SweepLog { amplitude, f0, f1, .. } => amplitude.abs() * TAU * f0.max(*f1),
            Shape::Profile(p) => {
                let end = p.end_s().max(1e-3);
                let n = 100_000;
                (0..=n)
                    .map(|i| self.eval(end * i as f64 / n as f64).yd_dot_mps.abs())
                    .fold(0.0, f64::max)
            }
        }
    }

    /// Demand at waveform time `tau` (s since start). Pure; analytic derivatives.
    pub(crate) fn eval(&self, tau: f64) -> Demand {
        match self {
            Shape::Multisine(c) => c.iter().fold(Demand::default(), |acc, &(a, w, p)| {
                let d = sine_of_phase(a, w * tau + p, w, 0.0);
                Demand {
                    yd_m: acc.yd_m + d.yd_m,
                    yd_dot_mps: acc.yd_dot_mps + d.yd_dot_mps,
                    yd_ddot_mps2: acc.yd_ddot_mps2 + d.yd_ddot_mps2,
                }
            }),
            Shape::Constant(p) => Demand { yd_m: *p, ..Demand::default() },
            Shape::HoldPresent => Demand::default(),
            Shape::Step { height, at, rise } => {
                if *rise > 0.0 {
                    let (w, dw, ddw) = smoothstep5((tau - at) / rise);
                    Demand {
                        yd_m: height * w,
                        yd_dot_mps: height * dw / rise,
                        yd_ddot_mps2: height * ddw / (rise * rise),
                    }
                } else {
                    let y = if tau >= *at { *height } else { 0.0 };
                    Demand { yd_m: y, ..Demand::default() }
                }
            }
            Shape::Ramp { rate, start, duration } => {
                let run = tau - start;
                if run <= 0.0 {
                    Demand::default()
                } else if run >= *duration {
                    Demand { yd_m: rate * duration, ..Demand::default() }
                } else {
                    Demand { yd_m: rate * run, yd_dot_mps: *rate, yd_ddot_mps2: 0.0 }
                }
            }
            Shape::SweepLinear { amplitude, f0, f1, duration } => {
                let k = (f1 - f0) / duration; // Hz/s
                if tau <= *duration {
                    let phi = TAU * (f0 * tau + 0.5 * k * tau * tau);
                    sine_of_phase(*amplitude, phi, TAU * (f0 + k * tau), TAU * k)
                } else {
                    let phi_end = TAU * (f0 * duration + 0.5 * k * duration * duration);
                    sine_of_phase(*amplitude, phi_end + TAU * f1 * (tau - duration), TAU * f1, 0.0)
                }
            }
            Shape::SweepLog { amplitude, f0, f1, duration } => {
                let l = (f1 / f0).ln();
                let scale = TAU * f0 * duration / l; // φ = scale·(e^(l·t/T) − 1)
                if tau <= *duration {
                    let e = (l * tau / duration).exp();
                    let dphi = TAU * f0 * e;
                    sine_of_phase(*amplitude, scale * (e - 1.0), dphi, dphi * l / duration)
                } else {
                    let phi_end = scale * (f1 / f0 - 1.0);
                    sine_of_phase(*amplitude, phi_end + TAU * f1 * (tau - duration), TAU * f1, 0.0)
                }
            }
            Shape::Profile(p) => p.eval(tau),
        }
    }
}
