//! The valve-controlled cylinder of eq. (1) as the paper writes it, integrated by fixed-step RK4:
//! the plant before the two-chamber model, kept as the reference that model reduces to for small
//! strokes, for the benchmark beside it, and for its orifice law, which the estimator's model
//! uses.
//!
//! States x = [x1, x2, x3] = [position (m), velocity (m/s), load pressure p_L (Pa)].

use super::{SensorValues, State};
use crate::load::Load;
use crate::params::PlantParams;
use nalgebra::Vector3;

/// Default RK4 sub-step: 125 µs, 8 per 1 ms sample. The stiffest eigenvalue of the
/// linearised model is about −4.5·10³ rad/s (uncertain β_e and C_tl), so h·|λ| ≈ 0.56, well
/// inside RK4's stability region (2.78; 500 µs diverges). Against a 1 µs reference over 50 ms
/// of the uncertain plant, 125 µs is off by about 10⁻¹⁰ m and 20 Pa: orders under the sensor
/// quanta (0.1 µm, 1 kPa). `tests::rk4_converges_at_fourth_order` keeps this true
/// (docs/control.md, "Plant integration").
pub const DEFAULT_SUBSTEP_S: f64 = 125e-6;

/// Pressure below which the orifice law turns laminar (Pa). The regularised root
/// Δp/√(|Δp| + δ) is sign(Δp)·√|Δp| to within δ/(2|Δp|) (5·10⁻⁵ at the 98 bar drop, 0.05 % at
/// 1 bar), linear through zero with a continuous slope, so a reversal of the pressure drop
/// (|p_L| ≥ p_s) gives reverse flow and never NaN — at the cost of one square root.
pub const ORIFICE_LAMINAR_PA: f64 = 1.0e3;

/// Signed, regularised square root used by the orifice law.
#[inline]
pub fn signed_sqrt(dp_pa: f64) -> f64 {
    dp_pa / (dp_pa.abs() + ORIFICE_LAMINAR_PA).sqrt()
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
    Coefficients::of(p).derivative(x, u_v, f_l_n)
}

/// The constant groups of eq. (1), computed once per parameter set so that the RK4 inner
/// loop does no divisions or square roots of parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Coefficients {
    inv_m: f64,
    ap: f64,
    k: f64,
    b: f64,
    /// 4 β_e / V_t (Pa/m³).
    c: f64,
    ctl: f64,
    /// C_d w K_sv / √ρ: flow per volt per √Pa.
    flow: f64,
    drop: f64,
}

impl Coefficients {
    fn of(p: &PlantParams) -> Self {
        Self {
            inv_m: 1.0 / p.m_kg,
            ap: p.ap_m2,
            k: p.k_npm,
            b: p.b_nspm,
            c: 4.0 * p.beta_e_pa / p.vt_m3,
            ctl: p.ctl_m3ps_pa,
            flow: p.cd * p.w_m * p.ksv_mpv / p.oil_density_kgpm3.sqrt(),
            drop: p.supply_drop_pa(),
        }
    }

    #[inline]
    fn derivative(&self, x: &State, u_v: f64, f_l_n: f64) -> State {
        let q = self.flow * u_v * signed_sqrt(self.drop - u_v.signum() * x[2]);
        Vector3::new(
            x[1],
            (self.ap * x[2] - self.k * x[0] - self.b * x[1] - f_l_n) * self.inv_m,
            self.c * (q - self.ap * x[1] - self.ctl * x[2]),
        )
    }
}

/// Eq. (1) simulated: parameters, load, state and its own clock.
#[derive(Clone, Debug)]
pub struct Eq1Plant {
    params: PlantParams,
    coeff: Coefficients,
    pub load: Load,
    pub x: State,
    pub t_s: f64,
    substep_s: f64,
}

impl Eq1Plant {
    pub fn new(params: PlantParams, load: Load, x0: State) -> Self {
        Self {
            coeff: Coefficients::of(&params),
            params,
            load,
            x: x0,
            t_s: 0.0,
            substep_s: DEFAULT_SUBSTEP_S,
        }
    }

    /// The true parameters this plant integrates.
    pub fn params(&self) -> &PlantParams {
        &self.params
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
        // RK4 needs F_L at the start, middle and end of each sub-step: a half-step grid, where
        // the end of one sub-step is the start of the next.
        let mut grid = self.load.grid(self.t_s, 0.5 * h);
        let (c, mut x) = (self.coeff, self.x);
        let mut f_start = grid.next_force_n();
        for _ in 0..n as usize {
            let f_mid = grid.next_force_n();
            let f_end = grid.next_force_n();
            let k1 = c.derivative(&x, u_v, f_start);
            let k2 = c.derivative(&(x + k1 * (0.5 * h)), u_v, f_mid);
            let k3 = c.derivative(&(x + k2 * (0.5 * h)), u_v, f_mid);
            let k4 = c.derivative(&(x + k3 * h), u_v, f_end);
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            f_start = f_end;
        }
        self.x = x;
        self.t_s += dt_s;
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

    fn plant(x0: State) -> Eq1Plant {
        Eq1Plant::new(PlantParams::nominal(), Load::None, x0)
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
        let mut p = Eq1Plant::new(params, Load::None, State::zeros());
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
        let mut p = Eq1Plant::new(params, load, State::new(0.02, 0.0, 0.0)).with_substep(h);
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
            assert!(
                (10.0..24.0).contains(&ratio),
                "ratio {ratio} (e100 {e100}, e50 {e50}, e25 {e25})"
            );
        }
        assert!(
            err(DEFAULT_SUBSTEP_S) < 1e-9,
            "default sub-step error {} m",
            err(DEFAULT_SUBSTEP_S)
        );
        let p_err = (run_with_substep(DEFAULT_SUBSTEP_S)[2] - reference[2]).abs();
        assert!(p_err < 50.0, "default sub-step pressure error {p_err} Pa");
    }
}
