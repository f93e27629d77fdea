//! Reference (demand) generator: the rig's "function generator".
//!
//! A [`ReferenceSpec`] (TOML) describes a [`Waveform`] plus scale, offset and a bumpless-start blend
//! time. [`Reference::new`] validates it and loads any profile file (the only allocation);
//! [`Reference::sample`] is pure and allocation-free, safe for the 1 kHz loop, and returns the
//! position demand y_d with analytic first and second derivatives (the paper's β₁ in (13) needs
//! ẏ_d).
//!
//! Time base: waveform time τ = t − t0, with t0 set by [`Reference::start`] (0 until then).
//! For t < t0 the demand holds its τ = 0 position with zero velocity and acceleration.
//!
//! TOML layout (the waveform is flattened next to the common keys):
//! ```toml
//! [reference]
//! kind = "sine"          # paper_low | paper_high | multisine | constant | hold_present | step |
//! amplitude_m = 0.01     # ramp | sine | sweep_linear | sweep_log | profile
//! frequency_hz = 0.5
//! offset_m = 0.0         # default 0
//! amplitude_scale = 1.0  # default 1
//! blend_s = 1.0          # default 1; 0 = raw waveform from the first sample (paper Section 4)
//! ```

mod profile;
mod waveform;

pub use profile::{MAX_PROFILE_BYTES, MAX_PROFILE_ROWS};

/// Checks a profile CSV text as a `profile` reference's file is checked (header `t,position`,
/// at least two rows, finite values, increasing times, the size limits); returns its rows.
pub fn check_profile_csv(
    data: impl std::io::Read,
    interpolation: Interpolation,
) -> Result<usize, ReferenceError> {
    profile::Profile::read(data, interpolation).map(|p| p.len())
}

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use waveform::{finite, non_negative, smoothstep5, Extent, Shape};
pub use waveform::{Interpolation, SineComponent, Waveform};

/// Position demand and its time derivatives (m, m/s, m/s²).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Demand {
    pub yd_m: f64,
    pub yd_dot_mps: f64,
    pub yd_ddot_mps2: f64,
}

/// Why a spec was rejected. `Invalid::field` is the TOML key (e.g. `components[1].frequency_hz`).
#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    #[error("reference: invalid `{field}`: {reason}")]
    Invalid { field: String, reason: String },
    #[error("reference: cannot read profile {}: {source}", path.display())]
    ProfileRead {
        path: PathBuf,
        #[source]
        source: csv::Error,
    },
}

impl ReferenceError {
    /// The offending field, if the error is about one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ReferenceError::Invalid { field, .. } => Some(field),
            ReferenceError::ProfileRead { .. } => Some("path"),
        }
    }
}

/// Demand description: `offset_m + amplitude_scale · waveform(τ)`, blended in from the measured
/// position over `blend_s`.
///
/// Deserialisation is hand-written because serde cannot combine `flatten` with
/// `deny_unknown_fields`: the common keys are taken out first, the rest must be exactly one
/// waveform's fields (unknown keys are errors).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ReferenceSpec {
    #[serde(flatten)]
    pub waveform: Waveform,
    /// Multiplies the waveform (not the offset). Default 1.
    pub amplitude_scale: f64,
    /// Added to the scaled waveform, m. Default 0.
    pub offset_m: f64,
    /// Bumpless-start blend duration, s. Default 1; 0 disables the blend.
    pub blend_s: f64,
}

impl ReferenceSpec {
    pub const DEFAULT_BLEND_S: f64 = 1.0;

    /// A spec with default scale, offset and blend.
    pub fn new(waveform: Waveform) -> Self {
        ReferenceSpec {
            waveform,
            amplitude_scale: 1.0,
            offset_m: 0.0,
            blend_s: Self::DEFAULT_BLEND_S,
        }
    }

    /// Resolve a relative profile path against `dir` (the directory of the file the spec came
    /// from). Other waveforms are returned unchanged.
    pub fn with_base_dir(mut self, dir: &Path) -> Self {
        if let Waveform::Profile { path, .. } = &mut self.waveform {
            if path.is_relative() {
                *path = dir.join(&*path);
            }
        }
        self
    }
}

impl<'de> Deserialize<'de> for ReferenceSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let mut table = toml::Table::deserialize(d)?;
        let mut take = |key: &str, default: f64| match table.remove(key) {
            None => Ok(default),
            Some(v) => f64::deserialize(v).map_err(|e| D::Error::custom(format!("`{key}`: {e}"))),
        };
        let amplitude_scale = take("amplitude_scale", 1.0)?;
        let offset_m = take("offset_m", 0.0)?;
        let blend_s = take("blend_s", Self::DEFAULT_BLEND_S)?;
        let waveform = Waveform::deserialize(toml::Value::Table(table)).map_err(|e| {
            let msg = e.to_string();
            let hint = if msg.contains("unknown field") {
                " (keys for every kind: amplitude_scale, offset_m, blend_s)"
            } else if msg.contains("missing field `position_m`") {
                " (a constant needs its position, m; kind = \"hold_present\" holds the position \
                 measured at enable)"
            } else {
                ""
            };
            D::Error::custom(format!("{}{hint}", msg.trim_end()))
        })?;
        Ok(ReferenceSpec { waveform, amplitude_scale, offset_m, blend_s })
    }
}

/// Where the bumpless blend starts: the measured position at `start`.
#[derive(Clone, Copy, Debug)]
struct Blend {
    from_m: f64,
    duration_s: f64,
}

/// A validated, ready-to-sample demand generator.
#[derive(Clone, Debug)]
pub struct Reference {
    shape: Shape,
    scale: f64,
    offset_m: f64,
    blend_s: f64,
    t0_s: f64,
    blend: Option<Blend>,
    /// Position measured at `start`: the demand of `hold_present`, m.
    present_m: f64,
}

impl Reference {
    /// Validate `spec` and load any profile file. Errors name the bad field.
    pub fn new(spec: &ReferenceSpec) -> Result<Self, ReferenceError> {
        Ok(Reference {
            shape: spec.waveform.compile()?,
            scale: finite("amplitude_scale", spec.amplitude_scale)?,
            offset_m: finite("offset_m", spec.offset_m)?,
            blend_s: non_negative("blend_s", spec.blend_s)?,
            t0_s: 0.0,
            blend: None,
            present_m: 0.0,
        })
    }

    /// Start (or restart) at time `t0_s` from `measured_position_m`. With `blend_s > 0` the demand
    /// begins exactly at the measured position with zero velocity and acceleration and joins the
    /// waveform by `t0 + blend_s` (quintic weight, C2). A non-finite measurement disables the blend
    /// so the demand never turns NaN; catching the sensor fault is the caller's job.
    pub fn start(&mut self, measured_position_m: f64, t0_s: f64) {
        self.t0_s = t0_s;
        self.present_m = measured_position_m;
        self.blend = (self.blend_s > 0.0 && measured_position_m.is_finite())
            .then_some(Blend { from_m: measured_position_m, duration_s: self.blend_s });
    }

    /// Checks that every demand lies within `min_m..=max_m` (the daemon's `[limits]`): the
    /// blend runs from the measured position, which the limits already hold, to the waveform.
    /// `hold_present` passes (it demands where the piston is). Errors name the field and value.
    pub fn check_within(&self, min_m: f64, max_m: f64) -> Result<(), String> {
        let (lo, hi) = match self.shape.extent() {
            Extent::AtStart => return Ok(()),
            Extent::Unbounded => {
                return Err(format!(
                    "reference: a ramp without `duration_s` leaves limits.position_min_m..\
                     position_max_m ({min_m}..{max_m} m); give it a duration_s"
                ))
            }
            Extent::Bounded(lo, hi) => {
                let (a, b) = (self.offset_m + self.scale * lo, self.offset_m + self.scale * hi);
                (a.min(b), a.max(b))
            }
        };
        if hi > max_m {
            return Err(format!(
                "reference: demands up to {hi:.6} m, beyond limits.position_max_m = {max_m} m"
            ));
        }
        if lo < min_m {
            return Err(format!(
                "reference: demands down to {lo:.6} m, beyond limits.position_min_m = {min_m} m"
            ));
        }
        Ok(())
    }

    /// The demand is one the loop can sample and the cylinder can follow: every frequency
    /// below the loop's Nyquist rate (`rate_hz`/2), and no speed beyond `v_max_mps`, the
    /// model's no-load speed at full valve opening (`PlantParams::max_speed_mps`). A 10 mm
    /// sine at 1 MHz and a 50 mm one at 50 Hz were answered "ok" (issue 11).
    pub fn check_dynamics(&self, rate_hz: f64, v_max_mps: f64) -> Result<(), String> {
        if let Some(f) = self.shape.max_frequency_hz().filter(|&f| f >= rate_hz / 2.0) {
            return Err(format!(
                "reference: demands {f} Hz, at or beyond the loop's Nyquist rate of {} Hz \
                 (loop.rate_hz = {rate_hz})",
                rate_hz / 2.0
            ));
        }
        let v = self.shape.max_speed_mps() * self.scale.abs();
        if v > v_max_mps {
            return Err(format!(
                "reference: demands up to {v:.3} m/s, beyond the {v_max_mps:.3} m/s the model's \
                 cylinder reaches with the valve fully open and no load"
            ));
        }
        Ok(())
    }

    /// Time set by the last `start` (0 before any), s.
    pub fn t0_s(&self) -> f64 {
        self.t0_s
    }

    /// Demand at absolute time `t_s`. Pure, no allocation, no I/O.
    pub fn sample(&self, t_s: f64) -> Demand {
        let tau = t_s - self.t0_s;
        if tau < 0.0 {
            return Demand { yd_m: self.at_tau(0.0).yd_m, ..Demand::default() };
        }
        self.at_tau(tau)
    }

    /// Scaled, offset waveform at waveform time `tau_s` (s since start), without the blend.
    pub fn sample_raw(&self, tau_s: f64) -> Demand {
        let w = self.shape.eval(tau_s);
        let base_m = if matches!(self.shape, Shape::HoldPresent) { self.present_m } else { 0.0 };
        Demand {
            yd_m: self.offset_m + base_m + self.scale * w.yd_m,
            yd_dot_mps: self.scale * w.yd_dot_mps,
            yd_ddot_mps2: self.scale * w.yd_ddot_mps2,
        }
    }

    fn at_tau(&self, tau: f64) -> Demand {
        let r = self.sample_raw(tau);
        let Some(b) = self.blend else { return r };
        if tau >= b.duration_s {
            return r;
        }
        // y = p0 + w·(r − p0): product rule for the derivatives.
        let (w, dw, ddw) = smoothstep5(tau / b.duration_s);
        let (dw, ddw) = (dw / b.duration_s, ddw / (b.duration_s * b.duration_s));
        let e = r.yd_m - b.from_m;
        Demand {
            yd_m: b.from_m + w * e,
            yd_dot_mps: dw * e + w * r.yd_dot_mps,
            yd_ddot_mps2: ddw * e + 2.0 * dw * r.yd_dot_mps + w * r.yd_ddot_mps2,
        }
    }
}
