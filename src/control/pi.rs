//! The PI baseline of eq. (30), u = k_p (y_d − x1) + k_i ∫(y_d − x1) dt, with anti-windup.
//!
//! Units: the paper's k_p = 150 and k_i = 10 cannot be V/m or V/mm with its valve and any
//! sane supply pressure (docs/control.md, "PI units"). They are read as the position-loop
//! gains of a velocity-commanding loop, k_p in 1/s and k_i in 1/s², and turned into volts
//! through the nominal no-load velocity gain K_q (m/s per V): u = (k_p e + k_i ∫e)/K_q.

use super::{saturate, Command, Controller, Demand, Signals, StateEstimate};
use crate::params::PlantParams;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiGains {
    /// Proportional gain (1/s).
    pub kp_per_s: f64,
    /// Integral gain (1/s²).
    pub ki_per_s2: f64,
}

impl PiGains {
    /// The paper's k_p = 150, k_i = 10 (Section 4).
    pub const PAPER: Self = Self { kp_per_s: 150.0, ki_per_s2: 10.0 };

    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [("kp_per_s", self.kp_per_s), ("ki_per_s2", self.ki_per_s2)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("pi.{name} must be a non-negative finite number, got {v}"));
            }
        }
        Ok(())
    }
}

impl Default for PiGains {
    fn default() -> Self {
        Self::PAPER
    }
}

#[derive(Clone, Debug)]
pub struct Pi {
    pub gains: PiGains,
    /// Volts per (m/s) of commanded velocity: 1/K_q of the nominal model.
    v_per_mps: f64,
    u_max_v: f64,
    /// ∫(y_d − x1) dt (m·s).
    integral_ms: f64,
    t_s: f64,
    sig: Signals,
}

impl Pi {
    pub fn new(gains: PiGains, model: &PlantParams) -> Self {
        Self {
            gains,
            v_per_mps: 1.0 / model.velocity_gain_mps_per_v(),
            u_max_v: model.u_max_v(),
            integral_ms: 0.0,
            t_s: 0.0,
            sig: Signals::default(),
        }
    }

    /// The integrator state ∫(y_d − x1) dt (m·s).
    pub fn integral_ms(&self) -> f64 {
        self.integral_ms
    }

    /// Preset the integrator so that the output equals `u_v` for the error `e_m` (bumpless
    /// switch-over from another controller).
    pub fn preset_output(&mut self, u_v: f64, err_m: f64) {
        if self.gains.ki_per_s2 > 0.0 {
            self.integral_ms =
                (u_v / self.v_per_mps - self.gains.kp_per_s * err_m) / self.gains.ki_per_s2;
        }
    }
}

impl Controller for Pi {
    fn step(&mut self, m: &StateEstimate, d: &Demand, dt_s: f64) -> Command {
        let err = d.yd_m - m.x1_m; // eq. (30) uses y_d − x1
        let u_of = |integral: f64| {
            (self.gains.kp_per_s * err + self.gains.ki_per_s2 * integral) * self.v_per_mps
        };
        let candidate = self.integral_ms + err * dt_s;
        let cmd = saturate(u_of(candidate), self.u_max_v);
        // Anti-windup by conditional integration: keep the new integral unless the output is
        // saturated and integrating would drive it further into saturation.
        let winding_up = cmd.saturated && err.signum() == cmd.u_raw_v.signum();
        if !winding_up {
            self.integral_ms = candidate;
        }
        let cmd = saturate(u_of(self.integral_ms), self.u_max_v);
        self.sig = Signals { t_s: self.t_s, e_m: -err, ..Signals::default() };
        self.t_s += dt_s;
        cmd
    }

    fn signals(&self) -> &Signals {
        &self.sig
    }

    fn reset(&mut self) {
        self.integral_ms = 0.0;
        self.t_s = 0.0;
        self.sig = Signals::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pi() -> Pi {
        Pi::new(PiGains::PAPER, &PlantParams::nominal())
    }

    #[test]
    fn proportional_part_commands_kp_e_as_velocity() {
        let mut c = pi();
        let d = Demand { yd_m: 0.001, ..Demand::default() };
        let u = c.step(&StateEstimate::default(), &d, 1e-3).u_v;
        let model = PlantParams::nominal();
        let v = u * model.velocity_gain_mps_per_v();
        // k_p e + k_i e dt = 0.15 + 1e-5 m/s.
        assert!((v - (150.0 * 0.001 + 10.0 * 0.001 * 1e-3)).abs() < 1e-12, "v = {v}");
    }

    #[test]
    fn anti_windup_stops_integrating_into_saturation() {
        let mut c = pi();
        let d = Demand { yd_m: 1.0, ..Demand::default() }; // 1 m error: saturates
        for _ in 0..10_000 {
            assert!(c.step(&StateEstimate::default(), &d, 1e-3).saturated);
        }
        assert_eq!(c.integral_ms(), 0.0, "the integrator must not wind up while saturated");
        // Once the error reverses, the output leaves saturation at once.
        let back = Demand { yd_m: -0.0001, ..Demand::default() };
        let cmd = c.step(&StateEstimate::default(), &back, 1e-3);
        assert!(!cmd.saturated && cmd.u_v < 0.0);
    }

    #[test]
    fn integrates_when_not_saturated() {
        let mut c = pi();
        let d = Demand { yd_m: 1e-4, ..Demand::default() };
        for _ in 0..1000 {
            c.step(&StateEstimate::default(), &d, 1e-3);
        }
        assert!((c.integral_ms() - 1e-4).abs() < 1e-12);
    }

    #[test]
    fn preset_output_is_bumpless() {
        let mut c = pi();
        c.preset_output(2.5, 1e-4);
        let d = Demand { yd_m: 1e-4, ..Demand::default() };
        let u = c.step(&StateEstimate::default(), &d, 1e-9).u_v;
        assert!((u - 2.5).abs() < 1e-6, "u = {u}");
    }
}
