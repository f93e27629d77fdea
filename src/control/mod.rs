//! Position controllers: the PPC backstepping controller with dynamic surfaces (eq. 11–13) and
//! the PI baseline (eq. 30), behind one small trait.
//!
//! A controller is a pure function of the measurement, the demand and its own state: no I/O,
//! no allocation, no clock reads. Its time is the sum of the `dt` it was stepped with, so the
//! same code runs in the 1 kHz loop, the offline simulator and the tests.

pub mod design;
pub mod dsc;
pub mod pi;
pub mod ppc_dsc;
pub mod spec;
pub mod valve_lead;

pub use pi::{Pi, PiGains};
pub use ppc_dsc::{PpcDsc, PpcGains};
pub use spec::ControllerSpec;

use serde::{Deserialize, Serialize};

pub use crate::reference::Demand;

/// What the controller is given each sample: the estimated state (see `estimator`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StateEstimate {
    /// Position x1 (m).
    pub x1_m: f64,
    /// Estimated velocity x2 (m/s).
    pub x2_mps: f64,
    /// Load pressure x3 = p_A − p_B (Pa).
    pub x3_pa: f64,
    /// Estimate of the lumped uncertainty Δ2 of eq. (2), m/s² (0 if none is available).
    pub delta2_mps2: f64,
    /// Estimate of the lumped uncertainty Δ3 of eq. (2), Pa/s (0 if none is available).
    pub delta3_paps: f64,
    /// Estimate of Δ2's rate of change, m/s³ (0 unless the estimator models it).
    pub delta2_rate_mps3: f64,
}

/// The valve command of one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// Command after saturation, |u| ≤ u_max (V).
    pub u_v: f64,
    /// Command before saturation (V).
    pub u_raw_v: f64,
    pub saturated: bool,
    /// Dry friction (N) the law fed forward this sample from the model and the demand's
    /// velocity: a known force for the estimator, so its Δ̂2 holds only the rest.
    pub friction_n: f64,
}

/// Internal signals of the last step, for telemetry and plots. Fields a controller does not
/// have (the PI has no z2, S1 …) stay 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Signals {
    /// Controller time since reset (s).
    pub t_s: f64,
    /// Tracking error e = x1 − yd (eq. 4), m.
    pub e_m: f64,
    /// Performance function rho(t) (Definition 1).
    pub rho: f64,
    /// Envelope bounds rho·e_min, rho·e_max (m).
    pub e_lo_m: f64,
    pub e_hi_m: f64,
    pub z1: f64,
    /// z2 = x2 − alpha1 (m/s).
    pub z2: f64,
    /// z3 = x3 − alpha2 (Pa).
    pub z3: f64,
    /// Dynamic-surface errors S_i = alpha_i − beta_i.
    pub s1: f64,
    pub s2: f64,
    pub alpha1: f64,
    pub alpha2: f64,
    pub beta1: f64,
    pub beta2: f64,
    /// Attenuation r (eq. 14), 1/m.
    pub r_per_m: f64,
    /// e/rho left the bounds this sample (clamped, counted).
    pub envelope_violation: bool,
    /// The PPC law latched a runaway (it kept asking for the rail away from the demand) and
    /// commands the centred valve until reset: a fault for the loop around it.
    pub runaway: bool,
}

/// The one interface the loop, the simulator and the tests use.
pub trait Controller {
    /// One sample: measurement, demand, sample period (s) → command.
    fn step(&mut self, m: &StateEstimate, d: &Demand, dt_s: f64) -> Command;
    /// Signals of the last step.
    fn signals(&self) -> &Signals;
    /// Back to t = 0 with empty filter and integrator states.
    fn reset(&mut self);
    /// The filter the loop puts between this law's command and the valve, for period `dt_s`
    /// (`None`: the command goes to the valve as it is). The estimator is told the law's
    /// command, which the led valve follows (docs/control.md, "Valve lead").
    fn valve_lead(&self, _dt_s: f64) -> Option<valve_lead::ValveLead> {
        None
    }
}

/// Which controller a scenario or the daemon runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    Ppc,
    Pi,
}

impl ControllerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::Ppc => "ppc",
            ControllerKind::Pi => "pi",
        }
    }
}

/// Clamp a command to ±u_max; NaN becomes 0 (valve centred) and counts as saturated.
#[inline]
pub fn saturate(u_raw_v: f64, u_max_v: f64) -> Command {
    if u_raw_v.is_nan() {
        return Command { u_v: 0.0, u_raw_v, saturated: true, friction_n: 0.0 };
    }
    let u_v = u_raw_v.clamp(-u_max_v, u_max_v);
    Command { u_v, u_raw_v, saturated: u_v != u_raw_v, friction_n: 0.0 }
}

/// Either controller, without dynamic dispatch (the loop holds one of these).
// By value on purpose: the loop holds exactly one, and a Box would be a heap object per switch.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum AnyController {
    Ppc(PpcDsc),
    Pi(Pi),
}

impl AnyController {
    pub fn kind(&self) -> ControllerKind {
        match self {
            AnyController::Ppc(_) => ControllerKind::Ppc,
            AnyController::Pi(_) => ControllerKind::Pi,
        }
    }
}

impl Controller for AnyController {
    fn step(&mut self, m: &StateEstimate, d: &Demand, dt_s: f64) -> Command {
        match self {
            AnyController::Ppc(c) => c.step(m, d, dt_s),
            AnyController::Pi(c) => c.step(m, d, dt_s),
        }
    }
    fn signals(&self) -> &Signals {
        match self {
            AnyController::Ppc(c) => c.signals(),
            AnyController::Pi(c) => c.signals(),
        }
    }
    fn reset(&mut self) {
        match self {
            AnyController::Ppc(c) => c.reset(),
            AnyController::Pi(c) => c.reset(),
        }
    }
    fn valve_lead(&self, dt_s: f64) -> Option<valve_lead::ValveLead> {
        match self {
            AnyController::Ppc(c) => c.valve_lead(dt_s),
            AnyController::Pi(c) => c.valve_lead(dt_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturate_clamps_and_flags() {
        assert_eq!(
            saturate(3.0, 10.0),
            Command { u_v: 3.0, u_raw_v: 3.0, saturated: false, friction_n: 0.0 }
        );
        let c = saturate(-30.0, 10.0);
        assert_eq!((c.u_v, c.saturated), (-10.0, true));
        let c = saturate(f64::NAN, 10.0);
        assert_eq!((c.u_v, c.saturated), (0.0, true));
    }
}
