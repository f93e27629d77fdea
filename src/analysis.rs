//! Stability of the *sampled* closed loop: plant (eq. 1, ZOH), one-sample measurement delay,
//! estimator and controller, linearised about a standstill at a frozen rho.
//!
//! The loop is nonlinear, but about a standstill every nonlinearity is smooth except sgn(u),
//! whose effect on ḡ3 vanishes with p_L → 0. A perturbation small enough to stay linear
//! (1 nm) therefore grows or decays like λ_max^k, where λ_max is the largest closed-loop
//! eigenvalue magnitude (the spectral radius). Measuring the decay of the free response is the
//! same number a Jacobian would give, without exposing every internal state.

//!
//! [`LinearLoop`] is the exact counterpart used by the gain design (src/control/design.rs): the
//! Jacobian of one sample of the whole loop — the true plant linearised about mid-stroke with
//! its servo-valve lag, discretised exactly for the held command, the measurement delay, and
//! the real estimator and controller code differentiated numerically — and its eigenvalues.
//! It costs microseconds where the free response costs milliseconds, so a design can check
//! every corner of the uncertainty box at every rho; `tests::linear_and_free_response_agree`
//! keeps the two methods honest with each other.

use crate::control::valve_lead::ValveLead;
use crate::control::{Controller, Demand, PiGains, PpcDsc, PpcGains};
use crate::estimator::{self, Estimator, EstimatorTuning, SensorSample};
use crate::load::Load;
use crate::params::{PlantParams, Uncertainty};
use crate::plant::{valve_flow_m3ps, Eq1Plant, State};
use crate::ppc::PerformanceFunction;
use nalgebra::{Complex, DMatrix, DVector};

/// Spectral radius of the sampled PPC loop at a frozen rho (rho_dot = 0), estimated from the
/// envelope of the free response over samples 3000..3500 against 3500..4000 after a small
/// perturbation of every plant state (late enough that the slowest stable mode has not masked a
/// growing one started by round-off).
/// Below 1: stable; above 1: the loop diverges (in the real loop, until saturation).
pub fn spectral_radius(
    gains: PpcGains,
    truth: PlantParams,
    model: PlantParams,
    rho: f64,
    dt_s: f64,
) -> f64 {
    let g = PpcGains { rho: PerformanceFunction { rho0: rho, rho_inf: rho, ..gains.rho }, ..gains };
    let mut controller = PpcDsc::new(g, model);
    let mut estimator = Estimator::new(model, EstimatorTuning::default(), dt_s);
    // Eq. (1) with fixed-step RK4: a linear method on a linearised loop, so the decay of a 1 nm
    // perturbation is the same at every scale (an error-controlled step would not be).
    let mut plant = Eq1Plant::new(truth, Load::None, State::new(1e-9, 1e-7, 1.0));
    let demand = Demand::default();
    let mut last = plant.sensors();
    let mut peak = [0.0f64; 2];
    for k in 0..4000 {
        let now = plant.sensors();
        let m = estimator.estimate(&SensorSample {
            position_m: last.position_m,
            p_a_pa: last.p_a_pa,
            p_b_pa: last.p_b_pa,
        });
        let cmd = controller.step(&m, &demand, dt_s);
        let u = cmd.u_v;
        estimator.applied(u, cmd.friction_n);
        last = now;
        plant.step(u, dt_s);
        // Position and velocity scaled to comparable size (1 ms of motion).
        let size = plant.x[0].abs() + plant.x[1].abs() * dt_s;
        // A million times the perturbation is growth: beyond it the law's large-signal guards
        // (bounded surface rates, the rail guard) would hold a growing mode to a limit cycle,
        // which a window-to-window ratio would read as stable.
        if !size.is_finite() || size >= 1e-3 {
            return f64::INFINITY;
        }
        if k >= 3000 {
            let w = (k - 3000) / 500;
            peak[w] = peak[w].max(size);
        }
    }
    if peak[1] == 0.0 {
        return 0.0;
    }
    // Window-to-window growth, per sample.
    ((peak[1] / peak[0]).ln() / 500.0).exp()
}

/// Gain margin of the sampled loop at a frozen rho: the largest factor κ by which k1, k2, k3
/// can all be multiplied before the spectral radius reaches 1 (bisection over 0.05..20).
pub fn gain_margin(
    gains: PpcGains,
    truth: PlantParams,
    model: PlantParams,
    rho: f64,
    dt_s: f64,
) -> f64 {
    let scaled = |kappa: f64| PpcGains {
        k1: gains.k1 * kappa,
        k2: gains.k2 * kappa,
        k3: gains.k3 * kappa,
        ..gains
    };
    let stable = |kappa: f64| spectral_radius(scaled(kappa), truth, model, rho, dt_s) < 0.9999;
    let (lo, hi) = (0.05f64, 20.0f64);
    if !stable(lo) {
        return 0.0;
    }
    if stable(hi) {
        return hi;
    }
    largest_stable(lo, hi, 12, stable)
}

/// Spectral radius of the sampled PI loop of eq. (30) on `truth` (the controller built on
/// `model`), linearised about a standstill: the plant exactly discretised (ZOH), the position it
/// acts on measured one sample late (the daemon's bus delay). It uses the measured position, not
/// the estimator's (one sample ahead): the PI law does not need the estimator, and the check is
/// then a little conservative.
///
/// Loop state (scaled): [plant (3 or 5), last measured x1, ∫e]; with k_i = 0 the integral is
/// left out (it would be a decoupled eigenvalue of exactly 1).
pub fn pi_spectral_radius(
    gains: PiGains,
    truth: PlantParams,
    model: PlantParams,
    dt_s: f64,
) -> f64 {
    let plant = DiscretePlant::new(&truth, &model, dt_s);
    let z = Sizes::of(&model);
    let np = plant.phi.nrows();
    let with_integral = gains.ki_per_s2 != 0.0;
    let n = np + 1 + usize::from(with_integral);
    // ũ = c·(k_p e + k_i ∫e) in scaled units, e = −x1 measured (y_d = 0); the integral is
    // updated before it is used (as `Pi::step`): ∫e_{k+1} = ∫e_k + e_k·dt.
    let c = z.x_m / (model.velocity_gain_mps_per_v() * z.u_v);
    let (m, i) = (np, np + 1);
    let mut j = DMatrix::zeros(n, n);
    for r in 0..np {
        for col in 0..np {
            j[(r, col)] = plant.phi[(r, col)];
        }
        j[(r, m)] = -plant.gamma[r] * c * (gains.kp_per_s + gains.ki_per_s2 * dt_s);
        if with_integral {
            j[(r, i)] = plant.gamma[r] * c * gains.ki_per_s2;
        }
    }
    j[(m, 0)] = 1.0;
    if with_integral {
        j[(i, m)] = -dt_s;
        j[(i, i)] = 1.0;
    }
    crate::eigen::spectral_radius(&j)
}

/// Gain margin of the sampled PI loop: the largest factor κ by which k_p and k_i can both be
/// multiplied before [`pi_spectral_radius`] reaches 1 (0.05..1000; 0 if even 0.05 is unstable).
pub fn pi_gain_margin(gains: PiGains, truth: PlantParams, model: PlantParams, dt_s: f64) -> f64 {
    let scaled = |kappa: f64| PiGains {
        kp_per_s: gains.kp_per_s * kappa,
        ki_per_s2: gains.ki_per_s2 * kappa,
    };
    // Not 0.9999 as for the PPC loop: the integral's own pole sits at about
    // 1 − (k_i/k_p)·dt (0.99993 for the paper's gains at 1 kHz), whatever κ.
    let stable = |kappa: f64| pi_spectral_radius(scaled(kappa), truth, model, dt_s) < 1.0 - 1e-9;
    let (lo, hi) = (0.05f64, 1000.0f64);
    if !stable(lo) {
        return 0.0;
    }
    if stable(hi) {
        return hi;
    }
    largest_stable(lo, hi, 20, stable)
}

/// The largest κ in `lo..hi` with `stable(κ)`, by `steps` geometric bisections, given that
/// `lo` is stable and `hi` is not (the margins' search: gains scale multiplicatively).
pub fn largest_stable(mut lo: f64, mut hi: f64, steps: u32, stable: impl Fn(f64) -> bool) -> f64 {
    for _ in 0..steps {
        let mid = (lo * hi).sqrt();
        if stable(mid) {
            lo = mid
        } else {
            hi = mid
        }
    }
    lo
}

/// `gains` with rho frozen at `rho` (rho_dot = 0): the loop about a standstill at one instant.
/// Without the dry-friction feedforward: like the plant's dry friction it is left out of the
/// linear loop (a relay in the demand's velocity, not a small-signal path).
fn frozen(gains: PpcGains, rho: f64) -> PpcGains {
    PpcGains {
        rho: PerformanceFunction { rho0: rho, rho_inf: rho, ..gains.rho },
        friction_feedforward: 0.0,
        ..gains
    }
}

/// `gains` with k1, k2, k3 multiplied by κ: the family a gain margin is measured over.
pub fn scale_gains(gains: PpcGains, kappa: f64) -> PpcGains {
    PpcGains { k1: gains.k1 * kappa, k2: gains.k2 * kappa, k3: gains.k3 * kappa, ..gains }
}

/// The true plant of eq. (1) linearised about a standstill at mid-stroke, with the servo
/// valve's second-order lag when it has one: ẋ = A x + B u + E F_L, states
/// [x1 (m), x2 (m/s), p_L (Pa), (x_v (m), ẋ_v (m/s))], command u (V), load F_L (N).
/// Coulomb and Stribeck friction are not smooth at standstill and are left out (they act as a
/// disturbance, which the estimator's Δ2 absorbs); the viscous b stays.
pub fn linear_plant(p: &PlantParams) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
    linear_plant_at(p, &OperatingPoint::STANDSTILL)
}

/// A point a linearisation is taken about: a standstill held against a constant load
/// F_L = A_p p_L, or a motion at constant velocity against it. Away from p_L = 0 the valve's
/// flow gain falls as √(p_s − p_r − |p_L|) on the metering side (and rises on an overrunning
/// load), and the open valve adds the flow-pressure coefficient ∂Q/∂p_L to the leakage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OperatingPoint {
    /// Load pressure p_L (Pa).
    pub p_l_pa: f64,
    /// Piston velocity x2 (m/s), the demand's with it.
    pub v_mps: f64,
}

impl OperatingPoint {
    pub const STANDSTILL: Self = Self { p_l_pa: 0.0, v_mps: 0.0 };

    /// The load pressure at `fraction` of p_s − p_r of `p`.
    pub fn loaded(p: &PlantParams, fraction: f64) -> Self {
        Self { p_l_pa: fraction * p.supply_drop_pa(), v_mps: 0.0 }
    }

    /// Moving at `v_mps` against the load pressure at `fraction` of p_s − p_r.
    pub fn moving(p: &PlantParams, v_mps: f64, fraction: f64) -> Self {
        Self { v_mps, ..Self::loaded(p, fraction) }
    }

    /// The flow the valve must pass here (m³/s): the leakage C_tl p_L and the piston's A_p x2.
    fn flow_m3ps(&self, p: &PlantParams) -> f64 {
        p.ctl_m3ps_pa * self.p_l_pa + p.ap_m2 * self.v_mps
    }

    /// The command (V) that passes that flow, and the flow per volt there.
    fn command(&self, p: &PlantParams) -> (f64, f64) {
        let q = self.flow_m3ps(p);
        let s = if q < 0.0 || (q == 0.0 && self.p_l_pa < 0.0) { -1.0 } else { 1.0 };
        let q_per_v = valve_flow_m3ps(p, s, self.p_l_pa) * s;
        (q / q_per_v, q_per_v)
    }
}

/// [`linear_plant`] about an [`OperatingPoint`].
pub fn linear_plant_at(
    p: &PlantParams,
    op: &OperatingPoint,
) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
    let n = if p.valve_natural_hz.is_some() { 5 } else { 3 };
    let c = 4.0 * p.beta_e_pa / p.vt_m3;
    // Flow per volt (the orifice law of the plant, regularisation included) and its slope in
    // p_L at the operating point's opening (0 at standstill with no load).
    let (u0, q_per_v) = op.command(p);
    let h = 1e-4 * p.supply_drop_pa();
    let dq_dp =
        (valve_flow_m3ps(p, u0, op.p_l_pa + h) - valve_flow_m3ps(p, u0, op.p_l_pa - h)) / (2.0 * h);
    let mut a = DMatrix::zeros(n, n);
    let mut b = DVector::zeros(n);
    let mut e = DVector::zeros(n);
    a[(0, 1)] = 1.0;
    a[(1, 0)] = -p.k_npm / p.m_kg;
    a[(1, 1)] = -p.b_nspm / p.m_kg;
    a[(1, 2)] = p.ap_m2 / p.m_kg;
    e[1] = -1.0 / p.m_kg;
    a[(2, 1)] = -c * p.ap_m2;
    a[(2, 2)] = -c * (p.ctl_m3ps_pa - dq_dp);
    match p.valve_natural_hz {
        Some(f_hz) => {
            // ẍ_v = ω² (K_sv u − x_v) − 2ζω ẋ_v; the flow follows the spool.
            let w = std::f64::consts::TAU * f_hz;
            a[(2, 3)] = c * q_per_v / p.ksv_mpv;
            a[(3, 4)] = 1.0;
            a[(4, 3)] = -w * w;
            a[(4, 4)] = -2.0 * p.valve_damping * w;
            b[4] = w * w * p.ksv_mpv;
        }
        None => b[2] = c * q_per_v,
    }
    (a, b, e)
}

/// Exact zero-order-hold discretisation of ẋ = A x + B u (+ E F_L): (Φ, Γ, Γ_F).
fn discretise(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    e: &DVector<f64>,
    dt_s: f64,
) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
    let n = a.nrows();
    let mut m = DMatrix::zeros(n + 2, n + 2);
    m.view_mut((0, 0), (n, n)).copy_from(a);
    m.view_mut((0, n), (n, 1)).copy_from(b);
    m.view_mut((0, n + 1), (n, 1)).copy_from(e);
    let x = (m * dt_s).exp();
    (
        x.view((0, 0), (n, n)).into_owned(),
        x.column(n).rows(0, n).into(),
        x.column(n + 1).rows(0, n).into(),
    )
}

/// One operating point of the sampled loop: what [`LinearLoop`] linearises.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopSetup {
    pub gains: PpcGains,
    pub tuning: EstimatorTuning,
    /// The true plant (uncertainty applied); its valve lag is part of the loop.
    pub truth: PlantParams,
    /// The nominal model of controller and estimator.
    pub model: PlantParams,
    pub dt_s: f64,
}

/// Natural sizes of one mode of the loop, from the nominal model: 1 µm, 1 mm/s, the pressure of
/// 1 m/s², the spool opening and the command of 1 mm/s. The linearisation works in states
/// divided by these, so its matrices are well conditioned.
#[derive(Clone, Copy, Debug)]
struct Sizes {
    x_m: f64,
    v_mps: f64,
    p_pa: f64,
    xv_m: f64,
    u_v: f64,
}

impl Sizes {
    fn of(model: &PlantParams) -> Self {
        let (x_m, v_mps) = (1e-6, 1e-3);
        let flow_per_m = valve_flow_m3ps(model, 1.0, 0.0) / model.ksv_mpv;
        let xv_m = model.ap_m2 * v_mps / flow_per_m;
        Self { x_m, v_mps, p_pa: model.m_kg / model.ap_m2, xv_m, u_v: xv_m / model.ksv_mpv }
    }

    /// Sizes of the control law's inputs: measurement (x1, p_L), estimator prior
    /// [x1, x2, p_L, Δ2, Δ3, Δ̇2], the command applied since the last measurement, α1, α2.
    fn law_inputs(&self) -> [f64; LAW_IN] {
        let s = self;
        [s.x_m, s.p_pa, s.x_m, s.v_mps, s.p_pa, 1.0, s.p_pa * 1e3, 1e3, s.u_v, s.v_mps, s.p_pa]
    }
}

/// The true plant linearised (see [`linear_plant`]) and discretised for one sample period, in
/// the scaled coordinates of the loop: the part of a [`LinearLoop`] that depends on the truth.
#[derive(Clone, Debug)]
pub struct DiscretePlant {
    /// x_{k+1} = Φ x_k + Γ u_k + Γ_F F_L (scaled states, scaled command, load in N).
    phi: DMatrix<f64>,
    gamma: DVector<f64>,
    gamma_f: DVector<f64>,
}

impl DiscretePlant {
    /// `truth` sampled every `dt_s`, scaled by the sizes of the nominal `model`.
    pub fn new(truth: &PlantParams, model: &PlantParams, dt_s: f64) -> Self {
        Self::at(truth, model, dt_s, &OperatingPoint::STANDSTILL)
    }

    /// [`DiscretePlant::new`] about an operating point.
    pub fn at(truth: &PlantParams, model: &PlantParams, dt_s: f64, op: &OperatingPoint) -> Self {
        let (a, b, e) = linear_plant_at(truth, op);
        let (phi, gamma, gamma_f) = discretise(&a, &b, &e, dt_s);
        let z = Sizes::of(model);
        let mut size = vec![z.x_m, z.v_mps, z.p_pa];
        if phi.nrows() == 5 {
            size.extend([z.xv_m, z.xv_m * 1e3]);
        }
        let n = size.len();
        Self {
            phi: DMatrix::from_fn(n, n, |i, j| phi[(i, j)] * size[j] / size[i]),
            gamma: DVector::from_fn(n, |i, _| gamma[i] * z.u_v / size[i]),
            gamma_f: DVector::from_fn(n, |i, _| gamma_f[i] / size[i]),
        }
    }

    /// This plant behind a valve lead (the law's command u through F(z) to the valve), the
    /// lead's two states appended in the command's scaled units. Transposed direct form II:
    /// y = b0 u + s1, s1' = (b1 − c1 b0) u − c1 s1 + s2, s2' = (b2 − c2 b0) u − c2 s1.
    pub fn with_lead(self, lead: Option<&ValveLead>) -> Self {
        let Some(lead) = lead else { return self };
        let ([b0, b1, b2], [c1, c2]) = lead.coefficients();
        let np = self.phi.nrows();
        let mut phi = DMatrix::zeros(np + 2, np + 2);
        phi.view_mut((0, 0), (np, np)).copy_from(&self.phi);
        for r in 0..np {
            phi[(r, np)] = self.gamma[r];
        }
        (phi[(np, np)], phi[(np, np + 1)], phi[(np + 1, np)]) = (-c1, 1.0, -c2);
        let mut gamma = self.gamma.clone().resize_vertically(np + 2, 0.0) * b0;
        (gamma[np], gamma[np + 1]) = (b1 - c1 * b0, b2 - c2 * b0);
        Self { phi, gamma, gamma_f: self.gamma_f.resize_vertically(np + 2, 0.0) }
    }
}

/// Estimator and controller of one candidate, linearised about a standstill at a frozen rho:
/// (u, prior', u_applied', α1', α2') as linear functions of (measurement seen, prior,
/// u_applied, α1, α2) and of the demand (y_d, ẏ_d). It does not depend on the true plant, so a
/// design differentiates it once and pairs it with every corner of the box.
#[derive(Clone, Debug)]
pub struct LinearLaw {
    /// LAW_OUT × LAW_IN, scaled coordinates (rows: u, prior, u_applied, α1, α2).
    jac: DMatrix<f64>,
    /// LAW_OUT × 2: columns per metre of y_d and per m/s of ẏ_d.
    demand: DMatrix<f64>,
    delay_samples: u32,
    dt_s: f64,
    /// The estimator's Δ̇2 state is used (its random walk is not 0).
    rate_state: bool,
}

/// Finite-difference step relative to a state's natural size (see [`LinearLaw::new`]).
const FD_STEP: f64 = 1e-4;

/// The law's inputs: measurement (2), estimator prior, command applied, α1, α2 …
const LAW_IN: usize = estimator::STATES + 5;
/// … and outputs: command, estimator prior, command applied, α1, α2.
const LAW_OUT: usize = estimator::STATES + 4;

/// The demand of one linearisation sample.
#[derive(Clone, Copy, Debug, Default)]
struct Inputs {
    yd_m: f64,
    yd_dot_mps: f64,
}

impl LinearLaw {
    /// Central differences of the real `Estimator` (built for `model` and `tuning`; pass one
    /// already built to skip its Riccati iteration) and the real `PpcDsc` with `gains` at `rho`.
    pub fn new(
        estimator: &Estimator,
        gains: PpcGains,
        model: &PlantParams,
        tuning: &EstimatorTuning,
        rho: f64,
        dt_s: f64,
    ) -> Self {
        Self::at(estimator, gains, model, tuning, rho, dt_s, &OperatingPoint::STANDSTILL)
    }

    /// [`LinearLaw::new`] about an operating point: the estimator holding p_L with Δ2 and Δ3
    /// explaining the load and the leakage (its stationary state), the command feeding the
    /// model's leakage, the virtual controls at rest at α1 = 0, α2 = p_L.
    pub fn at(
        estimator: &Estimator,
        gains: PpcGains,
        model: &PlantParams,
        tuning: &EstimatorTuning,
        rho: f64,
        dt_s: f64,
        op: &OperatingPoint,
    ) -> Self {
        let controller = PpcDsc::new(frozen(gains, rho), *model);
        let m = model;
        let (p0, v0) = (op.p_l_pa, op.v_mps);
        let (u0, _) = op.command(m);
        let c = 4.0 * m.beta_e_pa / m.vt_m3;
        // Δ2 and Δ3 explain the load, the viscous force and the flow of the held motion.
        let d2 = (m.b_nspm * v0 - m.ap_m2 * p0) / m.m_kg;
        let d3 = -c * (valve_flow_m3ps(m, u0, p0) - m.ctl_m3ps_pa * p0 - m.ap_m2 * v0);
        let mut base = [0.0; LAW_IN];
        (base[1], base[3], base[4], base[5], base[6]) = (p0, v0, p0, d2, d3);
        (base[8], base[9], base[10]) = (u0, v0, p0);
        let size = Sizes::of(model).law_inputs();
        let mut out_size = [0.0; LAW_OUT];
        out_size[0] = Sizes::of(model).u_v;
        out_size[1..].copy_from_slice(&size[2..]);
        const N: usize = estimator::STATES;
        let step = |x: &[f64; LAW_IN], d: Inputs| -> [f64; LAW_OUT] {
            let mut est = estimator.clone();
            let mut ctl = controller.clone();
            let mut prior = [0.0; N];
            prior.copy_from_slice(&x[2..2 + N]);
            est.set_state(prior, x[2 + N]);
            ctl.set_surfaces(x[3 + N], x[4 + N]);
            let m = est.estimate(&SensorSample { position_m: x[0], p_a_pa: x[1], p_b_pa: 0.0 });
            let demand = Demand { yd_m: d.yd_m, yd_dot_mps: v0 + d.yd_dot_mps, yd_ddot_mps2: 0.0 };
            let cmd = ctl.step(&m, &demand, dt_s);
            let u = cmd.u_v;
            est.applied(u, cmd.friction_n);
            let (prior, u_applied) = est.state();
            let (a1, a2) = ctl.surfaces();
            let mut out = [0.0; LAW_OUT];
            out[0] = u;
            out[1..1 + N].copy_from_slice(&prior);
            out[1 + N] = u_applied;
            out[2 + N] = a1.unwrap_or(0.0);
            out[3 + N] = a2.unwrap_or(0.0);
            out
        };
        // Central difference along x (scaled units) and d (SI), scaled outputs. The step is
        // 10⁻⁴ of a state's natural size: ḡ3 and the estimator's flow depend on sgn(u)·p_L,
        // whose derivative has a kink at standstill, so the difference has an error of the
        // order of step/(2 (p_s − p_r)) — 4·10⁻⁴ of the DC gain at the full size, 4·10⁻⁸ here.
        let diff = |dx: &[f64; LAW_IN], d: Inputs, per: f64| -> [f64; LAW_OUT] {
            let mut plus = base;
            let mut minus = base;
            for i in 0..LAW_IN {
                plus[i] += dx[i] * size[i] * FD_STEP;
                minus[i] -= dx[i] * size[i] * FD_STEP;
            }
            let neg = Inputs { yd_m: -d.yd_m, yd_dot_mps: -d.yd_dot_mps };
            let (fp, fm) = (step(&plus, d), step(&minus, neg));
            let mut out = [0.0; LAW_OUT];
            for i in 0..LAW_OUT {
                out[i] = (fp[i] - fm[i]) / (2.0 * per * FD_STEP * out_size[i]);
            }
            out
        };
        let mut jac = DMatrix::zeros(LAW_OUT, LAW_IN);
        for c in 0..LAW_IN {
            let mut dx = [0.0; LAW_IN];
            dx[c] = 1.0;
            jac.set_column(c, &DVector::from_row_slice(&diff(&dx, Inputs::default(), 1.0)));
        }
        let zero = [0.0; LAW_IN];
        let mut demand = DMatrix::zeros(LAW_OUT, 2);
        let by = diff(&zero, Inputs { yd_m: 1e-6 * FD_STEP, ..Inputs::default() }, 1e-6);
        let bv = diff(&zero, Inputs { yd_dot_mps: 1e-3 * FD_STEP, ..Inputs::default() }, 1e-3);
        demand.set_column(0, &DVector::from_row_slice(&by));
        demand.set_column(1, &DVector::from_row_slice(&bv));
        Self {
            jac,
            demand,
            delay_samples: tuning.delay_samples,
            dt_s,
            rate_state: tuning.delta2_rate_process_mps3 != 0.0,
        }
    }
}

/// The sampled loop linearised about a standstill at a frozen rho: x_{k+1} = J x_k + B d_k.
///
/// Its state is [plant (3 or 5), last measurement (x1, p_L), estimator prior, command
/// applied since the last measurement, α1, α2]: everything the real code carries from one
/// sample to the next, in the order `sim::run` updates it (measure, estimate, control, apply,
/// advance the plant). The plant part is exact (ZOH); the estimator and controller are the
/// real code differentiated ([`LinearLaw`]).
pub struct LinearLoop {
    j: DMatrix<f64>,
    /// Columns per metre of y_d, per m/s of ẏ_d, per newton of load.
    b: DMatrix<f64>,
    /// Size of x1 in the scaled coordinates (m).
    x1_size_m: f64,
    dt_s: f64,
}

impl LinearLoop {
    /// Everything built from `setup` (the estimator's Riccati iteration and the plant's matrix
    /// exponential take most of the time: a design builds them once, see
    /// [`LinearLoop::assemble`]).
    pub fn new(setup: &LoopSetup, rho: f64) -> Self {
        let lead = setup.gains.lead(&setup.model, setup.dt_s);
        let plant =
            DiscretePlant::new(&setup.truth, &setup.model, setup.dt_s).with_lead(lead.as_ref());
        let estimator = Estimator::new(setup.model, setup.tuning, setup.dt_s);
        let law =
            LinearLaw::new(&estimator, setup.gains, &setup.model, &setup.tuning, rho, setup.dt_s);
        Self::assemble(&plant, &law, &setup.model)
    }

    /// The loop of a discretised true plant and a linearised law.
    pub fn assemble(plant: &DiscretePlant, law: &LinearLaw, model: &PlantParams) -> Self {
        let np = plant.phi.nrows();
        let n = np + LAW_IN;
        let mut j = DMatrix::zeros(n, n);
        // Which law inputs the measurement comes from: the stored last one, or (no delay) the
        // plant's present position and pressure.
        let seen = |j: &mut DMatrix<f64>, row: usize, coeff: [f64; 2], scale: f64| {
            let (c0, c1) = if law.delay_samples == 0 { (0, 2) } else { (np, np + 1) };
            j[(row, c0)] += scale * coeff[0];
            j[(row, c1)] += scale * coeff[1];
        };
        // Law rows: outputs 1.. (prior, u_applied, α1, α2) are loop states np+2.., in the
        // order of the law's inputs 2...
        for r in 1..LAW_OUT {
            let row = np + 1 + r;
            seen(&mut j, row, [law.jac[(r, 0)], law.jac[(r, 1)]], 1.0);
            for c in 2..LAW_IN {
                j[(row, np + c)] += law.jac[(r, c)];
            }
        }
        // Plant rows: x' = Φ x + Γ u, with u the law's first output.
        for r in 0..np {
            for c in 0..np {
                j[(r, c)] = plant.phi[(r, c)];
            }
            let g = plant.gamma[r];
            seen(&mut j, r, [law.jac[(0, 0)], law.jac[(0, 1)]], g);
            for c in 2..LAW_IN {
                j[(r, np + c)] += g * law.jac[(0, c)];
            }
        }
        // The stored measurement becomes the present (x1, p_L).
        j[(np, 0)] = 1.0;
        j[(np + 1, 2)] = 1.0;
        let mut b = DMatrix::zeros(n, 3);
        for k in 0..2 {
            for r in 0..np {
                b[(r, k)] = plant.gamma[r] * law.demand[(0, k)];
            }
            for r in 1..LAW_OUT {
                b[(np + 1 + r, k)] = law.demand[(r, k)];
            }
        }
        for r in 0..np {
            b[(r, 2)] = plant.gamma_f[r];
        }
        if !law.rate_state {
            // An unused Δ̇2 stays at 0 whatever happens: a mode at 1 nothing excites. Leave it
            // out, or it would read as a marginally stable loop.
            let i = np + 2 + 5;
            j = j.remove_row(i).remove_column(i);
            b = b.remove_row(i);
        }
        Self { j, b, x1_size_m: Sizes::of(model).x_m, dt_s: law.dt_s }
    }

    /// Number of loop states.
    pub fn order(&self) -> usize {
        self.j.nrows()
    }

    /// The one-sample Jacobian J in scaled coordinates (same eigenvalues as unscaled).
    pub fn jacobian(&self) -> &DMatrix<f64> {
        &self.j
    }

    /// The input matrix B (columns: y_d in m, ẏ_d in m/s, F_L in N; scaled state rows) and the
    /// size of x1 in the scaled coordinates (m).
    pub fn input_matrix(&self) -> (&DMatrix<f64>, f64) {
        (&self.b, self.x1_size_m)
    }

    /// Largest closed-loop eigenvalue magnitude: < 1 is stable.
    pub fn spectral_radius(&self) -> f64 {
        self.dominant_mode().map_or(f64::INFINITY, |(r, _)| r)
    }

    /// The eigenvalue of largest magnitude as (magnitude, frequency in Hz, 0 for a real one):
    /// the mode that loses stability first, and so what limits a design (`None`: not finite,
    /// or the eigenvalues did not converge).
    pub fn dominant_mode(&self) -> Option<(f64, f64)> {
        let hz = |l: &Complex<f64>| l.arg().abs() / (std::f64::consts::TAU * self.dt_s);
        crate::eigen::eigenvalues(&self.j)?
            .iter()
            .map(|l| (l.norm(), hz(l)))
            .max_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// Frequency responses at `f_hz` of the plant position x1 to the demand (y_d with its
    /// derivative fed forward, as the reference supplies it) and to the load force (m/N).
    /// For several frequencies of one loop, [`LinearLoop::responses`] once is cheaper.
    pub fn response(&self, f_hz: f64) -> (Complex<f64>, Complex<f64>) {
        self.responses().at(f_hz)
    }

    /// Frequency response of x1 to y_d alone (no velocity feed-forward): the feedback loop's
    /// own bandwidth.
    pub fn feedback_response(&self, f_hz: f64) -> Complex<f64> {
        self.responses().feedback_at(f_hz)
    }

    /// The loop brought to Hessenberg form, from which each frequency's responses cost one
    /// O(n²) solve instead of an LU of zI − J.
    pub fn responses(&self) -> Responses {
        let (mut h, mut tb) = (self.j.clone(), self.b.clone());
        crate::eigen::hessenberg_carrying(&mut h, &mut tb);
        Responses { h, tb, x1_size_m: self.x1_size_m, dt_s: self.dt_s }
    }
}

/// A [`LinearLoop`]'s frequency responses: J = T H T⁻¹ with H upper Hessenberg and T leaving
/// x1 alone, so e1ᵀ (zI − J)⁻¹ b = e1ᵀ (zI − H)⁻¹ (T⁻¹ b).
pub struct Responses {
    h: DMatrix<f64>,
    /// T⁻¹ B: the inputs in the Hessenberg coordinates.
    tb: DMatrix<f64>,
    x1_size_m: f64,
    dt_s: f64,
}

impl Responses {
    /// [`LinearLoop::response`].
    pub fn at(&self, f_hz: f64) -> (Complex<f64>, Complex<f64>) {
        let (one, zero) = (Complex::new(1.0, 0.0), Complex::new(0.0, 0.0));
        let jw = Complex::new(0.0, std::f64::consts::TAU * f_hz);
        let [d, l] = self.solve(f_hz, [[one, jw, zero], [zero, zero, one]]);
        (d, l)
    }

    /// [`LinearLoop::feedback_response`].
    pub fn feedback_at(&self, f_hz: f64) -> Complex<f64> {
        let (one, zero) = (Complex::new(1.0, 0.0), Complex::new(0.0, 0.0));
        self.solve(f_hz, [[one, zero, zero]])[0]
    }

    /// x1 per unit input at f_hz for each input b = B·w (w: weights of the columns y_d, ẏ_d,
    /// F_L): e1ᵀ (zI − H)⁻¹ T⁻¹ b, z = e^{jωT}, by Gaussian elimination with partial
    /// pivoting, which on a Hessenberg matrix only ever chooses between a row and the next.
    fn solve<const K: usize>(
        &self,
        f_hz: f64,
        weights: [[Complex<f64>; 3]; K],
    ) -> [Complex<f64>; K] {
        let n = self.h.nrows();
        let z = Complex::from_polar(1.0, std::f64::consts::TAU * f_hz * self.dt_s);
        // Row-major zI − H and the right-hand sides.
        let mut a: Vec<Complex<f64>> = Vec::with_capacity(n * n);
        for r in 0..n {
            a.extend((0..n).map(|c| {
                let d = if r == c { z } else { Complex::new(0.0, 0.0) };
                d - self.h[(r, c)]
            }));
        }
        let mut x: Vec<[Complex<f64>; K]> =
            (0..n).map(|i| weights.map(|w| (0..3).map(|j| w[j] * self.tb[(i, j)]).sum())).collect();
        for k in 0..n.saturating_sub(1) {
            let (upper, lower) = a.split_at_mut((k + 1) * n);
            let (rk, rn) = (&mut upper[k * n..], &mut lower[..n]);
            if rn[k].norm_sqr() > rk[k].norm_sqr() {
                rk[k..].swap_with_slice(&mut rn[k..]);
                x.swap(k, k + 1);
            }
            if rn[k] == Complex::new(0.0, 0.0) {
                continue;
            }
            let m = rn[k] / rk[k];
            for c in k + 1..n {
                rn[c] -= m * rk[c];
            }
            let xk = x[k];
            for (xi, xk) in x[k + 1].iter_mut().zip(xk) {
                *xi -= m * xk;
            }
        }
        for r in (0..n).rev() {
            let row = &a[r * n..(r + 1) * n];
            let (head, solved) = x.split_at_mut(r + 1);
            let xr = &mut head[r];
            for (arc, xc) in row[r + 1..].iter().zip(solved.iter()) {
                for (v, xck) in xr.iter_mut().zip(xc) {
                    *v -= arc * xck;
                }
            }
            for v in xr.iter_mut() {
                *v /= row[r];
            }
        }
        x[0].map(|v| if v.is_finite() { v * self.x1_size_m } else { Complex::new(f64::NAN, 0.0) })
    }
}

/// The corners of the paper's uncertainty box (Section 4.2's magnitudes, both signs, times
/// `fraction`) that matter to the loop, plus its centre: β_e, C_tl, K and b at both ends, and
/// C_d/√ρ (the only way C_d and ρ enter) at its two extremes. 33 plants.
pub fn uncertainty_corners(fraction: f64) -> Vec<Uncertainty> {
    let u = Uncertainty::paper();
    let mut v = vec![Uncertainty::none()];
    for bits in 0..32u32 {
        let sign = |i: u32| if bits & (1 << i) != 0 { fraction } else { -fraction };
        let flow = sign(4);
        v.push(Uncertainty {
            beta_e: sign(0) * u.beta_e.abs(),
            ctl: sign(1) * u.ctl.abs(),
            k: sign(2) * u.k.abs(),
            b: sign(3) * u.b.abs(),
            // C_d up and ρ down both raise the flow gain.
            cd: flow * u.cd.abs(),
            oil_density: -flow * u.oil_density.abs(),
        });
    }
    v
}

/// Gain margin of the linearised loop of `setup` at a frozen rho: the largest κ in 1..20 by
/// which k1, k2, k3 can all be multiplied with the loop still stable (bisection); 0 if it is
/// unstable as it is. Measured upwards from the gains themselves: with the Δ estimates as
/// integral action a loop can also fail when its gains are *lowered* a lot, which this does
/// not ask about.
pub fn linear_gain_margin(setup: &LoopSetup, rho: f64) -> f64 {
    let lead = setup.gains.lead(&setup.model, setup.dt_s);
    let plant = DiscretePlant::new(&setup.truth, &setup.model, setup.dt_s).with_lead(lead.as_ref());
    let estimator = Estimator::new(setup.model, setup.tuning, setup.dt_s);
    let stable = |kappa: f64| {
        let g = scale_gains(setup.gains, kappa);
        let law = LinearLaw::new(&estimator, g, &setup.model, &setup.tuning, rho, setup.dt_s);
        LinearLoop::assemble(&plant, &law, &setup.model).spectral_radius() < 1.0
    };
    let (lo, hi) = (1.0f64, 20.0f64);
    if !stable(lo) {
        return 0.0;
    }
    if stable(hi) {
        return hi;
    }
    largest_stable(lo, hi, 14, stable)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Uncertainty;

    #[test]
    fn the_spectral_radius_of_a_loop_nalgebras_schur_does_not_deflate() {
        // A 16-state loop of a design experiment (docs/control.md, "Loads near the supply's
        // force") on which nalgebra's `complex_eigenvalues` never returned and its bounded
        // `Schur::try_new` gave up (the loop was then "not proven"). LAPACK's dgeev (numpy)
        // gives 0.9426188578672982, faer 0.9426188578672969.
        let text = include_str!("../tests/data/schur-no-deflation.txt");
        let rows: Vec<Vec<f64>> = text
            .lines()
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect();
        let n = rows.len();
        let j = DMatrix::from_fn(n, n, |r, c| rows[r][c]);
        let l = LinearLoop { j, b: DMatrix::zeros(n, 3), x1_size_m: 1.0, dt_s: 1e-3 };
        assert!(
            (l.spectral_radius() - 0.9426188578672982).abs() < 1e-12,
            "{}",
            l.spectral_radius()
        );
    }

    #[test]
    fn a_loaded_operating_point_has_less_flow_gain_and_the_orifice_s_pressure_feedback() {
        let p = PlantParams::nominal();
        let (a0, b0, _) = linear_plant(&p);
        let (a, b, _) = linear_plant_at(&p, &OperatingPoint::loaded(&p, 0.5));
        // Flow per volt falls as √(p_s − p_r − p_L): √0.5 at half the supply.
        assert!((b[2] / b0[2] - 0.5f64.sqrt()).abs() < 1e-3, "{} vs {}", b[2], b0[2]);
        // The open valve's ∂Q/∂p_L < 0 adds to the leakage's damping of p_L.
        assert!(a[(2, 2)] < a0[(2, 2)], "{} vs {}", a[(2, 2)], a0[(2, 2)]);
        // At standstill without load it is the plain linearisation.
        assert_eq!(linear_plant_at(&p, &OperatingPoint::STANDSTILL), (a0, b0, linear_plant(&p).2));
    }

    #[test]
    fn a_motion_opens_the_valve_for_the_piston_s_flow_on_the_side_the_load_sets() {
        let p = PlantParams::nominal();
        let drop = p.supply_drop_pa();
        let (a0, b0, _) = linear_plant(&p);
        for (v, f) in [(0.2, 0.3), (0.2, -0.3), (-0.2, 0.3)] {
            let op = OperatingPoint::moving(&p, v, f);
            let (u0, _) = op.command(&p);
            // The held command passes the piston's flow and the leak's.
            let q = valve_flow_m3ps(&p, u0, f * drop);
            assert!((q - (p.ap_m2 * v + p.ctl_m3ps_pa * f * drop)).abs() < 1e-9 * q.abs());
            // Metering against the load (sgn u = sgn p_L) the drop is p_s − p_r − |p_L|; an
            // overrunning load (v and p_L of opposite signs) raises it to p_s − p_r + |p_L|.
            let drop_seen = drop - u0.signum() * f * drop;
            let (a, b, _) = linear_plant_at(&p, &op);
            assert!((b[2] / b0[2] - (drop_seen / drop).sqrt()).abs() < 1e-3, "{v} {f}");
            // The open valve adds its flow-pressure coefficient to the leakage's damping.
            assert!(a[(2, 2)] < a0[(2, 2)], "{v} {f}: {} vs {}", a[(2, 2)], a0[(2, 2)]);
        }
    }

    #[test]
    fn paper_gains_lose_stability_as_rho_shrinks_at_1khz() {
        // r ≈ 20/rho grows as rho(t) → rho_inf: stable at rho(0), unstable at rho_inf.
        let n = PlantParams::nominal();
        let start = spectral_radius(PpcGains::PAPER, n, n, 0.95, 1e-3);
        let end = spectral_radius(PpcGains::PAPER, n, n, 0.03, 1e-3);
        assert!(start < 1.0, "paper gains at rho(0): spectral radius {start}");
        assert!(end >= 0.9999, "paper gains at rho_inf: spectral radius {end}");
        assert!(gain_margin(PpcGains::PAPER, n, n, 0.03, 1e-3) < 1.0);
    }

    #[test]
    fn paper_gains_are_stable_when_sampled_fast() {
        // The same law at 10 kHz is stable: the instability is the sampling, not the law.
        let n = PlantParams::nominal();
        let r = spectral_radius(PpcGains::PAPER, n, n, 0.03, 1e-4);
        assert!(r < 1.0, "paper gains at 10 kHz, rho_inf: spectral radius {r}");
    }

    #[test]
    fn default_gains_are_stable_for_every_rho_and_both_plants() {
        let n = PlantParams::nominal();
        let u = n.with_uncertainty(&Uncertainty::paper());
        let g = PpcGains::default();
        for truth in [n, u] {
            for rho in [g.rho.rho0, 0.5, 0.2, 0.1, 0.05, g.rho.rho_inf] {
                let r = spectral_radius(g, truth, n, rho, 1e-3);
                assert!(r < 0.995, "rho {rho}: spectral radius {r}");
            }
            // At rho_inf, where r is largest, the gains can still grow by half before the
            // sampled loop goes unstable.
            let margin = gain_margin(g, truth, n, g.rho.rho_inf, 1e-3);
            assert!(margin > 1.5, "gain margin {margin}");
        }
    }

    #[test]
    fn linear_and_free_response_agree() {
        let n = PlantParams::nominal();
        let u = n.with_uncertainty(&Uncertainty::paper());
        for truth in [n, u] {
            for rho in [0.95, 0.03] {
                let g = PpcGains::SAMPLED_1KHZ;
                let setup = LoopSetup {
                    gains: g,
                    tuning: EstimatorTuning::default(),
                    truth,
                    model: n,
                    dt_s: 1e-3,
                };
                let lin = LinearLoop::new(&setup, rho).spectral_radius();
                let free = spectral_radius(g, truth, n, rho, 1e-3);
                assert!((lin - free).abs() < 3e-4, "rho {rho}: linear {lin}, free response {free}");
            }
        }
    }

    /// 30 s holding a constant demand 0.1 mm away with rho frozen at rho_inf; steady error (m).
    fn hold(gains: PpcGains) -> f64 {
        use crate::control::ControllerKind;
        use crate::reference::{ReferenceSpec, Waveform};
        use crate::scenario::{PaperDemand, PaperPlant, Scenario};
        let mut s = Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Nominal);
        let rho_inf = gains.rho.rho_inf;
        s.controller.ppc =
            PpcGains { rho: PerformanceFunction { rho0: 1.01 * rho_inf, ..gains.rho }, ..gains };
        s.duration_s = 30.0;
        s.initial.x1_m = 1e-4;
        s.reference = ReferenceSpec {
            blend_s: 0.0,
            ..ReferenceSpec::new(Waveform::Constant { position_m: 0.0 })
        };
        let m = s.run(|_| {}).unwrap();
        if m.diverged {
            f64::INFINITY
        } else {
            m.steady_max_error_m
        }
    }

    #[test]
    fn the_linear_margin_is_where_the_real_loop_starts_to_oscillate() {
        // The real plant (RK4), CAN quantisation and the real code, against the linearisation.
        let g = PpcGains::SAMPLED_1KHZ;
        let n = PlantParams::nominal();
        let setup = LoopSetup {
            gains: g,
            tuning: EstimatorTuning::default(),
            truth: n,
            model: n,
            dt_s: 1e-3,
        };
        let margin = linear_gain_margin(&setup, g.rho.rho_inf);
        assert!((2.3..2.6).contains(&margin), "margin {margin}");
        let below = hold(scale_gains(g, 0.97 * margin));
        let above = hold(scale_gains(g, 1.04 * margin));
        assert!(below < 5e-6, "3 % under the margin the loop holds: {below} m");
        assert!(above > 5e-5, "4 % over it it oscillates: {above} m");
    }

    #[test]
    fn the_linearised_loop_has_unit_gain_at_dc() {
        // Guards the finite differences: the kink of sgn(u)·p_L at standstill would show as a
        // static gain error of step/(2 (p_s − p_r)).
        let n = PlantParams::nominal();
        let setup = LoopSetup {
            gains: PpcGains::SAMPLED_1KHZ,
            tuning: EstimatorTuning::default(),
            truth: n,
            model: n,
            dt_s: 1e-3,
        };
        let h = LinearLoop::new(&setup, 0.04).response(1e-3).0;
        assert!((h - 1.0).norm() < 1e-5, "H(0) = {h}");
    }

    #[test]
    fn the_hessenberg_responses_equal_a_dense_solve() {
        // Against an LU of zI − J itself, on the paper's loop and on one behind an 80 Hz valve
        // (two more states), from far below the loop's bandwidth to Nyquist.
        let n = PlantParams::nominal();
        for truth in [n, PlantParams { valve_natural_hz: Some(80.0), ..n }] {
            let setup = LoopSetup {
                gains: PpcGains::SAMPLED_1KHZ,
                tuning: EstimatorTuning::default(),
                truth,
                model: truth,
                dt_s: 1e-3,
            };
            let l = LinearLoop::new(&setup, 0.03);
            let (b, size) = l.input_matrix();
            for f in [1e-3, 0.4, 1.0, 37.0, 210.0, 499.0] {
                let z = Complex::from_polar(1.0, std::f64::consts::TAU * f * 1e-3);
                let m = DMatrix::identity(l.order(), l.order()).map(|v: f64| z * v)
                    - l.jacobian().map(|v| Complex::new(v, 0.0));
                let col = |k: usize| b.column(k).map(|v| Complex::new(v, 0.0));
                let jw = Complex::new(0.0, std::f64::consts::TAU * f);
                let lu = m.lu();
                let dense = |rhs| lu.solve(&rhs).unwrap()[0] * size;
                let (d, ld) = (dense(col(0) + col(1) * jw), dense(col(2)));
                let (h, hl) = l.response(f);
                assert!((h - d).norm() <= 1e-9 * d.norm(), "{f} Hz: {h} against {d}");
                assert!((hl - ld).norm() <= 1e-9 * ld.norm(), "{f} Hz: {hl} against {ld}");
                let fb = l.feedback_response(f);
                assert!((fb - dense(col(0))).norm() <= 1e-9 * fb.norm(), "{f} Hz feedback");
            }
        }
    }

    #[test]
    fn a_slow_servo_valve_costs_margin() {
        let n = PlantParams::nominal();
        let slow = PlantParams { valve_natural_hz: Some(80.0), ..n };
        let at = |truth: PlantParams| {
            let s = LoopSetup {
                gains: PpcGains::SAMPLED_1KHZ,
                tuning: EstimatorTuning::default(),
                truth,
                model: truth,
                dt_s: 1e-3,
            };
            linear_gain_margin(&s, 0.03)
        };
        let (ideal, lagging) = (at(n), at(slow));
        assert!(lagging < 0.8 * ideal, "ideal valve {ideal}, 80 Hz valve {lagging}");
    }
}
