//! The prescribed-performance backstepping controller with dynamic surfaces, eq. (11)–(13).

use super::dsc::DscFilter;
use super::{saturate, Command, Controller, Demand, Measurement, Signals};
use crate::params::PlantParams;
use crate::ppc::{ErrorBounds, PerformanceFunction};
use serde::{Deserialize, Serialize};

/// Gains and design parameters of eq. (13). Units: k1, k2, k3 in 1/s; τ in s.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpcGains {
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub tau1_s: f64,
    pub tau2_s: f64,
    /// Weight γ of the backstepping cross term r·z1 in β2 (1 = the paper). See
    /// docs/control.md, "Sampled-loop redesign": it scales the extra stiffness γ r² that
    /// otherwise grows like 1/rho² as rho(t) shrinks.
    pub gamma: f64,
    /// Fraction (0..1) of the estimated uncertainties Δ2, Δ3 cancelled in β2 and u
    /// (0 = the paper's law; docs/control.md, "Disturbance compensation").
    pub compensation: f64,
    /// How far ahead (s) the cancelled Δ2 is predicted from its estimated rate, Δ̂2 + lead·Δ̂̇2:
    /// the lag of the pressure loop and the filters it must pass (0 = Δ̂2 as estimated).
    pub disturbance_lead_s: f64,
    /// Limit on the velocity demand β1 (m/s) and on the load-pressure demand β2 as a fraction
    /// of p_s − p_r: large-signal guards, inactive in normal tracking (docs/control.md,
    /// "Virtual-control limits").
    pub beta1_max_mps: f64,
    pub beta2_max_fraction: f64,
    pub rho: PerformanceFunction,
    pub bounds: ErrorBounds,
}

impl PpcGains {
    /// The paper's Section 4 values, tuned in continuous time.
    pub const PAPER: Self = Self {
        k1: 100.0,
        k2: 1200.0,
        k3: 6000.0,
        tau1_s: 1e-3,
        tau2_s: 1e-3,
        gamma: 1.0,
        compensation: 0.0,
        disturbance_lead_s: 0.0,
        beta1_max_mps: f64::INFINITY,
        beta2_max_fraction: f64::INFINITY,
        rho: PerformanceFunction::PAPER,
        bounds: ErrorBounds::PAPER,
    };

    /// This project's redesign for the daemon's 1 kHz loop with a one-sample delay
    /// (docs/control.md, "Sampled-loop redesign"): same law, gains inside the sampled loop's
    /// stability region for every rho(t), and the estimated uncertainties cancelled.
    pub const SAMPLED_1KHZ: Self = Self {
        k1: 100.0,
        k2: 600.0,
        k3: 2000.0,
        tau1_s: 1e-3,
        tau2_s: 1e-3,
        gamma: 0.2,
        compensation: 1.0,
        disturbance_lead_s: 0.0,
        beta1_max_mps: 1.0,
        beta2_max_fraction: 0.9,
        rho: PerformanceFunction::PAPER,
        bounds: ErrorBounds::PAPER,
    };

    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("k1", self.k1),
            ("k2", self.k2),
            ("k3", self.k3),
            ("tau1_s", self.tau1_s),
            ("tau2_s", self.tau2_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("gains.{name} must be a positive finite number, got {v}"));
            }
        }
        if !(self.gamma.is_finite() && self.gamma >= 0.0) {
            return Err(format!(
                "gains.gamma must be a non-negative finite number, got {}",
                self.gamma
            ));
        }
        if self.beta1_max_mps.is_nan() || self.beta1_max_mps <= 0.0 {
            return Err(format!(
                "gains.beta1_max_mps must be positive, got {}",
                self.beta1_max_mps
            ));
        }
        if self.beta2_max_fraction.is_nan() || self.beta2_max_fraction <= 0.0 {
            return Err(format!(
                "gains.beta2_max_fraction must be positive, got {}",
                self.beta2_max_fraction
            ));
        }
        if !(self.disturbance_lead_s.is_finite() && (0.0..=0.1).contains(&self.disturbance_lead_s))
        {
            return Err(format!(
                "gains.disturbance_lead_s must be within 0..0.1 s, got {}",
                self.disturbance_lead_s
            ));
        }
        if !(0.0..=1.0).contains(&self.compensation) {
            return Err(format!(
                "gains.compensation must be within 0..1, got {}",
                self.compensation
            ));
        }
        self.rho.validate().map_err(|e| format!("gains.rho: {e}"))?;
        self.bounds.validate().map_err(|e| format!("gains.bounds: {e}"))
    }
}

impl Default for PpcGains {
    fn default() -> Self {
        Self::SAMPLED_1KHZ
    }
}

/// Lowest valve pressure drop (Pa) used in ḡ3, so that 1/ḡ3 stays finite when |p_L| → p_s.
const MIN_VALVE_DROP_PA: f64 = 1.0e5;

/// The PPC-DSC controller. `model` holds the *nominal* parameters (the barred quantities).
#[derive(Clone, Debug)]
pub struct PpcDsc {
    pub gains: PpcGains,
    pub model: PlantParams,
    filter1: DscFilter,
    filter2: DscFilter,
    /// Controller time since reset (s): the sum of the dt it was stepped with.
    t_s: f64,
    sig: Signals,
}

impl PpcDsc {
    pub fn new(gains: PpcGains, model: PlantParams) -> Self {
        Self {
            filter1: DscFilter::new(gains.tau1_s),
            filter2: DscFilter::new(gains.tau2_s),
            gains,
            model,
            t_s: 0.0,
            sig: Signals::default(),
        }
    }

    /// The dynamic-surface outputs (α1, α2) of eq. (12), for the linearisation of the sampled
    /// loop (src/analysis.rs).
    pub fn surfaces(&self) -> (Option<f64>, Option<f64>) {
        (self.filter1.state(), self.filter2.state())
    }

    /// Set α1, α2 (the inverse of [`PpcDsc::surfaces`]).
    pub fn set_surfaces(&mut self, alpha1: f64, alpha2: f64) {
        self.filter1.set_state(alpha1);
        self.filter2.set_state(alpha2);
    }

    /// ḡ2 = A_p / m (eq. 3).
    fn g2(&self) -> f64 {
        self.model.ap_m2 / self.model.m_kg
    }

    /// f̄2 = −(K̄ x1 + b̄ x2)/m (eq. 3).
    fn f2(&self, m: &Measurement) -> f64 {
        -(self.model.k_npm * m.x1_m + self.model.b_nspm * m.x2_mps) / self.model.m_kg
    }

    /// f̄3 = −4β̄e A_p x2/V_t − 4β̄e C̄_tl x3/V_t (eq. 3).
    fn f3(&self, m: &Measurement) -> f64 {
        let c = 4.0 * self.model.beta_e_pa / self.model.vt_m3;
        -c * (self.model.ap_m2 * m.x2_mps + self.model.ctl_m3ps_pa * m.x3_pa)
    }

    /// ḡ3(x3, u) = 4β̄e C̄_d w K_sv √(p_s − p_r − sgn(u) x3) / (V_t √ρ̄) (eq. 3), drop floored.
    fn g3(&self, x3_pa: f64, sign_u: f64) -> f64 {
        let p = &self.model;
        let drop = (p.supply_drop_pa() - sign_u * x3_pa).max(MIN_VALVE_DROP_PA);
        4.0 * p.beta_e_pa * p.cd * p.w_m * p.ksv_mpv * drop.sqrt()
            / (p.vt_m3 * p.oil_density_kgpm3.sqrt())
    }
}

impl Controller for PpcDsc {
    fn step(&mut self, m: &Measurement, d: &Demand, dt_s: f64) -> Command {
        let g = self.gains;
        let t = self.t_s;
        let (rho, rho_dot) = g.rho.rho_and_rate(t);
        let e = m.x1_m - d.yd_m; // eq. (4)
        let tr = g.bounds.transform(e, rho); // eq. (7), (14)
        let (z1, r) = (tr.z1, tr.r_per_m);

        // eq. (13), first stabilising function and its dynamic surface (12).
        let beta1 = (d.yd_dot_mps + rho_dot / rho * e - g.k1 * z1 / r)
            .clamp(-g.beta1_max_mps, g.beta1_max_mps);
        let alpha1 = self.filter1.output(beta1);
        let s1 = alpha1 - beta1;
        let z2 = m.x2_mps - alpha1; // eq. (11)

        let g2 = self.g2();
        let delta2 = g.compensation * (m.delta2_mps2 + g.disturbance_lead_s * m.delta2_rate_mps3);
        let p_max = g.beta2_max_fraction * self.model.supply_drop_pa();
        let beta2 = (-(g.k2 * z2 + g.gamma * r * z1 + self.f2(m) + delta2 + s1 / g.tau1_s) / g2)
            .clamp(-p_max, p_max);
        let alpha2 = self.filter2.output(beta2);
        let s2 = alpha2 - beta2;
        let z3 = m.x3_pa - alpha2; // eq. (11)

        // u = −(k3 z3 + f̄3 + Δ̂3 + ḡ2 z2 + S2/τ2)/ḡ3; ḡ3 > 0 depends on sgn(u) = sgn(numerator).
        let delta3 = g.compensation * m.delta3_paps;
        let v = -(g.k3 * z3 + self.f3(m) + delta3 + g2 * z2 + s2 / g.tau2_s);
        let u_raw = v / self.g3(m.x3_pa, v.signum());
        let cmd = saturate(u_raw, self.model.u_max_v());

        self.filter1.advance(beta1, dt_s);
        self.filter2.advance(beta2, dt_s);
        self.t_s = t + dt_s;
        self.sig = Signals {
            t_s: t,
            e_m: e,
            rho,
            e_lo_m: rho * g.bounds.e_min_m,
            e_hi_m: rho * g.bounds.e_max_m,
            z1,
            z2,
            z3,
            s1,
            s2,
            alpha1,
            alpha2,
            beta1,
            beta2,
            r_per_m: r,
            envelope_violation: tr.violated,
        };
        cmd
    }

    fn signals(&self) -> &Signals {
        &self.sig
    }

    fn reset(&mut self) {
        self.filter1.reset();
        self.filter2.reset();
        self.t_s = 0.0;
        self.sig = Signals::default();
    }
}
