//! The valve-controlled cylinder of eq. (1), integrated by fixed-step RK4.
//!
//! States x = [x1, x2, x3] = [position (m), velocity (m/s), load pressure p_L (Pa)].

use crate::load::Load;
use crate::params::PlantParams;
use nalgebra::Vector3;

/// Plant state [x1 (m), x2 (m/s), x3 = p_L (Pa)].
pub type State = Vector3<f64>;

/// Default RK4 sub-step: 25 µs, 40 per 1 ms sample. The stiffest eigenvalue of the linearised
/// model is about −6·10³ rad/s (uncertain β_e), so h·|λ| ≈ 0.15, far inside RK4's stability
/// region (2.78); `tests::rk4_converges_at_fourth_order` shows the error at 25 µs is below
/// 1 nm, three orders under the position quantisation (docs/control.md, "Plant integration").
pub const DEFAULT_SUBSTEP_S: f64 = 25e-6;

/// Pressure below which the orifice law turns laminar (Pa). The regularised root
/// Δp/(Δp² + δ²)^¼ equals sign(Δp)·√|Δp| for |Δp| ≫ δ and is smooth through zero,
/// so a reversal of the pressure drop (|p_L| ≥ p_s) gives reverse flow, never NaN.
pub const ORIFICE_LAMINAR_PA: f64 = 1.0e3;

/// Signed, regularised square root used by the orifice law.
#[inline]
pub fn signed_sqrt(dp_pa: f64) -> f64 {
    dp_pa / (dp_pa * dp_pa + ORIFICE_LAMINAR_PA * ORIFICE_LAMINAR_PA).sqrt().sqrt()
}

/// Valve load flow Q_L (m³/s) of eq. (1): C_d w K_sv u √((p_s − p_r − sgn(u) p_L)/ρ).
///
/// When the drop p_s − p_r − sgn(u)·p_L becomes negative (the load pushes harder than the
/// supply), the flow reverses through the open land instead of producing NaN.
#[inline]
pub fn valve_flow_m3ps(p: &PlantParams, u_v: f64, p_l_pa: f64) -> f64 {
    let xv = p.ksv_mpv * u_v;
    let dp = p.supply_drop_pa() - u_v.signum() * p_l_pa;
    p.cd * p.w_m * xv * signed_sqrt(dp) / p.oil_density_kgpm3.sqrt()
}

/// Right-hand side of eq. (1).
#[inline]
pub fn derivative(p: &PlantParams, x: &State, u_v: f64, f_l_n: f64) -> State {
    let c = 4.0 * p.beta_e_pa / p.vt_m3;
    Vector3::new(
        x[1],
        (p.ap_m2 * x[2] - p.k_npm * x[0] - p.b_nspm * x[1] - f_l_n) / p.m_kg,
        c * (valve_flow_m3ps(p, u_v, x[2]) - p.ap_m2 * x[1] - p.ctl_m3ps_pa * x[2]),
    )
}

/// The simulated cylinder: parameters, load, state and its own clock.
#[derive(Clone, Debug)]
pub struct Plant {
    pub params: PlantParams,
    pub load: Load,
    pub x: State,
    pub t_s: f64,
    substep_s: f64,
}

/// What the rig's sensors see: position and the two chamber pressures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorValues {
    pub position_m: f64,
    pub p_a_pa: f64,
    pub p_b_pa: f64,
    pub p_s_pa: f64,
}

impl Plant {
    pub fn new(params: PlantParams, load: Load, x0: State) -> Self {
        Self { params, load, x: x0, t_s: 0.0, substep_s: DEFAULT_SUBSTEP_S }
    }

    /// Use a different RK4 sub-step (s); it is shortened so that it divides each call's dt.
    pub fn with_substep(mut self, h_s: f64) -> Self {
        assert!(h_s > 0.0 && h_s.is_finite(), "RK4 sub-step must be positive");
        self.substep_s = h_s;
        self
    }

    /// Advance by dt (s) with the valve command u (V) held constant (zero-order hold).
    pub fn step(&mut self, u_v: f64, dt_s: f64) {
        let n = (dt_s / self.substep_s).ceil().max(1.0);
        let h = dt_s / n;
        for _ in 0..n as usize {
            self.rk4(u_v, h);
        }
    }

    fn rk4(&mut self, u: f64, h: f64) {
        let (p, t, x) = (&self.params, self.t_s, self.x);
        let k1 = derivative(p, &x, u, self.load.force_n(t));
        let f_mid = self.load.force_n(t + 0.5 * h);
        let k2 = derivative(p, &(x + k1 * (0.5 * h)), u, f_mid);
        let k3 = derivative(p, &(x + k2 * (0.5 * h)), u, f_mid);
        let k4 = derivative(p, &(x + k3 * h), u, self.load.force_n(t + h));
        self.x = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        self.t_s = t + h;
    }

    /// Chamber pressures of the symmetric cylinder: with a matched, critically centred valve
    /// p_A + p_B = p_s + p_r, and p_L = p_A − p_B (docs/control.md, "Chamber pressures").
    pub fn sensors(&self) -> SensorValues {
        let p = &self.params;
        let mean = 0.5 * (p.ps_pa + p.pr_pa);
        SensorValues {
            position_m: self.x[0],
            p_a_pa: mean + 0.5 * self.x[2],
            p_b_pa: mean - 0.5 * self.x[2],
            p_s_pa: p.ps_pa,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Uncertainty;

    fn plant(x0: State) -> Plant {
        Plant::new(PlantParams::nominal(), Load::None, x0)
    }

    #[test]
    fn at_rest_stays_at_rest() {
        let mut p = plant(State::zeros());
        for _ in 0..1000 {
            p.step(0.0, 1e-3);
        }
        assert_eq!(p.x, State::zeros());
    }

    #[test]
    fn constant_opening_gives_the_flow_equation_velocity() {
        // Steady state of eq. (1) with K = 0: v = Q(u, p_L)/A_p − C_tl p_L/A_p with A_p p_L = b v.
        let params = PlantParams { k_npm: 0.0, ..PlantParams::nominal() };
        let mut p = Plant::new(params, Load::None, State::zeros());
        let u = 2.0;
        for _ in 0..200 {
            p.step(u, 1e-3);
        }
        let (v, pl) = (p.x[1], p.x[2]);
        assert!((params.ap_m2 * pl - params.b_nspm * v).abs() < 1e-6 * params.b_nspm * v.abs());
        let predicted = (valve_flow_m3ps(&params, u, pl) - params.ctl_m3ps_pa * pl) / params.ap_m2;
        assert!((v - predicted).abs() < 1e-9, "v = {v}, predicted {predicted}");
        // …which is K_q·u reduced by the leakage that the damping pressure drives:
        // v = K_q u / (1 + C_tl b / A_p²), up to the small change of √(p_s − p_L).
        let kq = params.velocity_gain_mps_per_v() * u;
        let with_leak = kq / (1.0 + params.ctl_m3ps_pa * params.b_nspm / params.ap_m2.powi(2));
        assert!((v - with_leak).abs() < 0.005 * with_leak, "v = {v}, predicted {with_leak}");
    }

    #[test]
    fn reversed_pressure_drop_reverses_flow_without_nan() {
        let p = PlantParams::nominal();
        let q = valve_flow_m3ps(&p, 5.0, 2.0 * p.ps_pa);
        assert!(q.is_finite() && q < 0.0, "q = {q}");
        assert_eq!(valve_flow_m3ps(&p, 0.0, 1e9), 0.0);
        let d = derivative(&p, &State::new(0.0, 0.0, 10.0 * p.ps_pa), 10.0, 0.0);
        assert!(d.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn chamber_pressures_sum_and_difference() {
        let p = plant(State::new(0.0, 0.0, 12.0e5));
        let s = p.sensors();
        assert!((s.p_a_pa - s.p_b_pa - 12.0e5).abs() < 1e-6);
        assert!((s.p_a_pa + s.p_b_pa - p.params.ps_pa - p.params.pr_pa).abs() < 1e-6);
    }

    /// Run 50 ms of a bang-bang-free excitation from a non-trivial state on the uncertain plant.
    fn run_with_substep(h: f64) -> State {
        let params = PlantParams::nominal().with_uncertainty(&Uncertainty::paper());
        let load = Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 };
        let mut p = Plant::new(params, load, State::new(0.02, 0.0, 0.0)).with_substep(h);
        for k in 0..50 {
            let u = 3.0 * (k as f64 * 0.2).sin() + 1.0;
            p.step(u, 1e-3);
        }
        p.x
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let reference = run_with_substep(1e-6);
        let err = |h: f64| (run_with_substep(h)[0] - reference[0]).abs();
        let (e100, e50, e25) = (err(100e-6), err(50e-6), err(25e-6));
        // Halving h divides the error by about 2⁴ = 16 (allow 10..24 for round-off and the
        // piecewise command).
        for (coarse, fine) in [(e100, e50), (e50, e25)] {
            let ratio = coarse / fine;
            assert!((10.0..24.0).contains(&ratio), "ratio {ratio} (e100 {e100}, e50 {e50}, e25 {e25})");
        }
        assert!(err(DEFAULT_SUBSTEP_S) < 1e-9, "default sub-step error {} m", err(DEFAULT_SUBSTEP_S));
    }
}
