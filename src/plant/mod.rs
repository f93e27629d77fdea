//! The simulated cylinder every simulator uses (`ehs-sim`, the daemon's sim bus, `ehs-plant`):
//! two chambers with their own pressures, the four lands of the servo valve, an optional spool
//! lag, end stops, friction, relief valves and a cavitation floor, integrated by an L-stable
//! Rosenbrock method with error control (docs/control.md, "The two-chamber plant" and "Plant
//! integration"). For small strokes it is eq. (1); [`eq1`] keeps eq. (1) itself.

pub mod cylinder;
pub mod eq1;
mod explicit;
mod rosenbrock;
pub mod stepper;

pub use eq1::{signed_sqrt, valve_flow_m3ps, Eq1Plant, ORIFICE_LAMINAR_PA};

use crate::load::Load;
use crate::params::PlantParams;
use cylinder::{Cylinder, IdealValve, LaggingValve};
use nalgebra::Vector3;
use stepper::{integrate, Stats, StepMemory};

/// The state of eq. (1), [x1 (m), x2 (m/s), x3 = p_L (Pa)]: how initial states are given and
/// what the controller's model sees.
pub type State = Vector3<f64>;

/// What the rig's sensors see: position and the two chamber pressures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorValues {
    pub position_m: f64,
    pub p_a_pa: f64,
    pub p_b_pa: f64,
    pub p_s_pa: f64,
}

/// Local error tolerance of the integrator per state: x1 (m), x2 (m/s), p_A, p_B (Pa), x_v (m),
/// ẋ_v (m/s). Chosen by measurement: over 50 ms of the paper's uncertain plant against a 1 µs
/// reference it leaves 2·10⁻¹⁰ m and 12 Pa, the RK4 plant's order (10⁻¹⁰ m, 20 Pa) and well
/// inside the 10⁻⁹ m and 100 Pa (`tests::small_signals_are_as_accurate_as_the_rk4_plant`,
/// docs/control.md, "Plant integration").
pub const DEFAULT_ATOL: [f64; 6] = [3e-9, 3e-6, 300.0, 300.0, 1e-8, 1e-4];

/// The simulated cylinder: parameters, load, state and its own clock.
#[derive(Clone, Debug)]
pub struct Plant {
    params: PlantParams,
    cyl: Cylinder,
    pub load: Load,
    /// x1, x2, p_A, p_B, x_v, ẋ_v (the spool states are unused with the ideal valve).
    y: [f64; 6],
    pub t_s: f64,
    /// Step sizes the integrator carries from call to call.
    mem: StepMemory,
    max_step_s: f64,
    atol: [f64; 6],
    stats: Stats,
}

impl Plant {
    /// A plant at `x0` = [x1, x2, p_L], with p_A + p_B = p_s + p_r and the spool centred.
    pub fn new(params: PlantParams, load: Load, x0: State) -> Self {
        let cyl = Cylinder::of(&params);
        let (pa, pb) = cyl.chambers_for_load_pressure(x0[2]);
        Self {
            params,
            cyl,
            load,
            y: [x0[0], x0[1], pa, pb, 0.0, 0.0],
            t_s: 0.0,
            mem: StepMemory::new(2.5e-4),
            max_step_s: f64::INFINITY,
            atol: DEFAULT_ATOL,
            stats: Stats::default(),
        }
    }

    /// The true parameters this plant integrates.
    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// Cap the integrator's sub-step (s), e.g. 1 µs for a reference run.
    pub fn with_max_substep(mut self, h_s: f64) -> Self {
        assert!(h_s > 0.0, "sub-step must be positive");
        self.max_step_s = h_s;
        self
    }

    /// Use these absolute tolerances (see [`DEFAULT_ATOL`]).
    pub fn with_atol(mut self, atol: [f64; 6]) -> Self {
        self.atol = atol;
        self
    }

    /// Scale the error tolerance (below 1: more accurate and slower).
    pub fn with_tolerance_scale(mut self, scale: f64) -> Self {
        assert!(scale > 0.0, "tolerance scale must be positive");
        for a in &mut self.atol {
            *a *= scale;
        }
        self
    }

    /// Advance by dt (s) with the valve command u (V) held constant (zero-order hold).
    pub fn step(&mut self, u_v: f64, dt_s: f64) {
        let (t0, t1) = (self.t_s, self.t_s + dt_s);
        match self.load.break_s(t0, t1) {
            Some(tb) => {
                self.advance(u_v, t0, tb);
                self.advance(u_v, tb, t1);
            }
            None => self.advance(u_v, t0, t1),
        }
        self.t_s += dt_s;
    }

    fn advance(&mut self, u_v: f64, ta: f64, tb: f64) {
        let dt = tb - ta;
        let load = self.load.segment(ta, dt);
        let (mem, max, stats) = (&mut self.mem, self.max_step_s, &mut self.stats);
        if self.cyl.has_valve_dynamics() {
            let sys = LaggingValve { cyl: &self.cyl, load, xv_demand_m: self.params.ksv_mpv * u_v };
            integrate(&sys, &mut self.y, 0.0, dt, mem, max, &self.atol, stats);
        } else {
            let sys = IdealValve { cyl: &self.cyl, load, xv_m: self.cyl.spool_demand_m(u_v) };
            let mut y4 = [self.y[0], self.y[1], self.y[2], self.y[3]];
            let atol = [self.atol[0], self.atol[1], self.atol[2], self.atol[3]];
            integrate(&sys, &mut y4, 0.0, dt, mem, max, &atol, stats);
            self.y[..4].copy_from_slice(&y4);
            self.y[4] = sys.xv_m;
        }
    }

    /// The state in eq. (1)'s terms, [x1, x2, p_L = p_A − p_B].
    pub fn state(&self) -> State {
        State::new(self.y[0], self.y[1], self.y[2] - self.y[3])
    }

    pub fn position_m(&self) -> f64 {
        self.y[0]
    }

    pub fn velocity_mps(&self) -> f64 {
        self.y[1]
    }

    /// p_L = p_A − p_B (Pa).
    pub fn load_pressure_pa(&self) -> f64 {
        self.y[2] - self.y[3]
    }

    /// (p_A, p_B) in Pa.
    pub fn chamber_pressures_pa(&self) -> (f64, f64) {
        (self.y[2], self.y[3])
    }

    /// Spool position x_v (m): K_sv·u within its stroke for the ideal valve.
    pub fn spool_m(&self) -> f64 {
        self.y[4]
    }

    /// Whether the piston is at (or in) one of its end stops.
    pub fn at_end_stop(&self) -> bool {
        self.y[0] >= self.params.stroke_max_m || self.y[0] <= self.params.stroke_min_m
    }

    /// Whether every state is a finite number.
    pub fn is_finite(&self) -> bool {
        self.y.iter().all(|v| v.is_finite())
    }

    /// Integrator counters since the start.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// What the sensors see: the position and the two chamber pressures.
    pub fn sensors(&self) -> SensorValues {
        SensorValues {
            position_m: self.y[0],
            p_a_pa: self.y[2],
            p_b_pa: self.y[3],
            p_s_pa: self.cyl.supply_pa(),
        }
    }
}

#[cfg(test)]
mod tests;
