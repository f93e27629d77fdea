//! The prescribed-performance backstepping controller with dynamic surfaces, eq. (11)–(13).

use super::dsc::DscFilter;
use super::valve_lead::ValveLead;
use super::{saturate, Command, Controller, Demand, Signals, StateEstimate};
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
    /// Share (0..1) of the piston's flow A_p x2 that f̄3 cancels from the measured velocity,
    /// the rest from the velocity demand α1 (1 = eq. 13). Cancelling the measured flow
    /// decouples p_L from the motion; behind a servo valve slower than a lightly damped
    /// hydraulic resonance that cancellation arrives late and feeds the resonance, while the
    /// demand's flow still lets the valve supply what tracking needs (docs/control.md,
    /// "Designed gains").
    pub flow_feedforward: f64,
    /// Share (0..1) of the model's dry friction (Coulomb + Stribeck, `[model] coulomb_n`)
    /// fed forward in β2 at the demand's velocity ẏ_d (0 = the paper's law, which has no
    /// friction). A feedforward, not a feedback: it flips with the demand, not with a noisy
    /// velocity estimate, and leaves the loop's linearisation and its proof unchanged
    /// (docs/control.md, "Friction feedforward").
    pub friction_feedforward: f64,
    /// Floor of the valve pressure drop p_s − p_r − sgn(u) x3 used in ḡ3, as a fraction of
    /// p_s − p_r: bounds the inversion 1/ḡ3 to 1/√floor of the no-load one as |p_L| → p_s,
    /// where a little more pressure would ask for ever more opening (docs/control.md,
    /// "Never away from the demand"). Inactive while |p_L| < (1 − floor)(p_s − p_r).
    pub valve_drop_floor_fraction: f64,
    /// Limit on the velocity demand β1 (m/s) and on the load-pressure demand β2 as a fraction
    /// of p_s − p_r: large-signal guards, inactive in normal tracking (docs/control.md,
    /// "Virtual-control limits").
    pub beta1_max_mps: f64,
    pub beta2_max_fraction: f64,
    /// How many times faster than the model's servo valve (`[model] valve_natural_hz`) the
    /// valve lead between the law and the valve makes it ([`ValveLead`]; 1 = no lead, the
    /// paper's law; ignored for an ideal valve). docs/control.md, "Valve lead".
    pub valve_lead: f64,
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
        flow_feedforward: 1.0,
        friction_feedforward: 0.0,
        valve_drop_floor_fraction: 0.01,
        beta1_max_mps: f64::INFINITY,
        beta2_max_fraction: f64::INFINITY,
        valve_lead: 1.0,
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
        flow_feedforward: 1.0,
        friction_feedforward: 1.0,
        valve_drop_floor_fraction: 0.2,
        beta1_max_mps: 1.0,
        // 1 − valve_drop_floor_fraction: the pressure demand stays where ḡ3 is exact.
        beta2_max_fraction: 0.8,
        valve_lead: 1.0,
        rho: PerformanceFunction::PAPER,
        bounds: ErrorBounds::PAPER,
    };

    /// The lead these gains ask for in front of `model`'s valve at period `dt_s` (`None`: an
    /// ideal valve or no lead).
    pub fn lead(&self, model: &PlantParams, dt_s: f64) -> Option<ValveLead> {
        let hz = model.valve_natural_hz?;
        ValveLead::new(hz, model.valve_damping, self.valve_lead, dt_s)
    }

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
        if !(self.valve_drop_floor_fraction > 0.0 && self.valve_drop_floor_fraction <= 1.0) {
            return Err(format!(
                "gains.valve_drop_floor_fraction must be within (0, 1], got {}",
                self.valve_drop_floor_fraction
            ));
        }
        if !(self.disturbance_lead_s.is_finite() && (0.0..=0.1).contains(&self.disturbance_lead_s))
        {
            return Err(format!(
                "gains.disturbance_lead_s must be within 0..0.1 s, got {}",
                self.disturbance_lead_s
            ));
        }
        if !(0.0..=1.0).contains(&self.friction_feedforward) {
            return Err(format!(
                "gains.friction_feedforward must be within 0..1, got {}",
                self.friction_feedforward
            ));
        }
        if !(0.0..=1.0).contains(&self.flow_feedforward) {
            return Err(format!(
                "gains.flow_feedforward must be within 0..1, got {}",
                self.flow_feedforward
            ));
        }
        if !(self.valve_lead.is_finite() && (1.0..=MAX_VALVE_LEAD).contains(&self.valve_lead)) {
            return Err(format!(
                "gains.valve_lead must be within 1..{MAX_VALVE_LEAD}, got {}",
                self.valve_lead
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

/// The largest valve lead accepted: each factor multiplies the sample-to-sample noise on the
/// valve command by about its square.
pub const MAX_VALVE_LEAD: f64 = 5.0;

impl Default for PpcGains {
    fn default() -> Self {
        Self::SAMPLED_1KHZ
    }
}

/// The PPC-DSC controller. `model` holds the *nominal* parameters (the barred quantities).
#[derive(Clone, Debug)]
pub struct PpcDsc {
    pub gains: PpcGains,
    pub model: PlantParams,
    filter1: DscFilter,
    filter2: DscFilter,
    /// Largest acceleration A_p (p_s − p_r)/m (m/s²) and pressure rate 4β_e Q_max/V_t (Pa/s)
    /// the model's cylinder can give: the bounds of S1/τ1 and S2/τ2.
    accel_max: f64,
    p_rate_max: f64,
    /// Controller time since reset (s): the sum of the dt it was stepped with.
    t_s: f64,
    /// Leaky count of samples where the law asked for the rail away from the demand
    /// ([`AWAY_WEIGHT`] up per such sample, 1 down per other); latches at [`AWAY_LATCH`].
    away_count: u32,
    /// Latched runaway: the command is the centred valve until `reset`.
    latched: bool,
    sig: Signals,
}

/// Weight of a sample at the rail away from the demand in the leaky runaway count, and the
/// count that latches (docs/control.md, "Never away from the demand"): a law that asks for the
/// wrong rail more than one sample in five for AWAY_LATCH / (AWAY_WEIGHT − 4) samples latches;
/// a transient of a few samples does not.
const AWAY_WEIGHT: u32 = 5;
const AWAY_LATCH: u32 = 250;

impl PpcDsc {
    pub fn new(gains: PpcGains, model: PlantParams) -> Self {
        Self {
            filter1: DscFilter::new(gains.tau1_s),
            filter2: DscFilter::new(gains.tau2_s),
            accel_max: model.ap_m2 * model.supply_drop_pa() / model.m_kg,
            p_rate_max: 4.0 * model.beta_e_pa / model.vt_m3
                * model.velocity_gain_mps_per_v()
                * model.u_max_v()
                * model.ap_m2,
            gains,
            model,
            t_s: 0.0,
            away_count: 0,
            latched: false,
            sig: Signals::default(),
        }
    }

    /// The law latched a runaway: it asked for the rail away from the demand again and again.
    /// It now commands the centred valve until [`Controller::reset`]; the loop around it treats
    /// this as a fault (safe setpoint).
    pub fn runaway_latched(&self) -> bool {
        self.latched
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

    /// f̄2 = −(K̄ x1 + b̄ x2 + F_f)/m (eq. 3 with the fed-forward dry friction F_f, N).
    fn f2(&self, m: &StateEstimate, friction_n: f64) -> f64 {
        -(self.model.k_npm * m.x1_m + self.model.b_nspm * m.x2_mps + friction_n) / self.model.m_kg
    }

    /// f̄3 = −4β̄e A_p x2/V_t − 4β̄e C̄_tl x3/V_t (eq. 3), the piston's flow taken at the
    /// velocity `flow_feedforward` x2 + (1 − `flow_feedforward`) α1.
    fn f3(&self, m: &StateEstimate, alpha1_mps: f64) -> f64 {
        let c = 4.0 * self.model.beta_e_pa / self.model.vt_m3;
        let ff = self.gains.flow_feedforward;
        let velocity = ff * m.x2_mps + (1.0 - ff) * alpha1_mps;
        -c * (self.model.ap_m2 * velocity + self.model.ctl_m3ps_pa * m.x3_pa)
    }

    /// ḡ3(x3, u) = 4β̄e C̄_d w K_sv √(p_s − p_r − sgn(u) x3) / (V_t √ρ̄) (eq. 3), drop floored.
    fn g3(&self, x3_pa: f64, sign_u: f64) -> f64 {
        let p = &self.model;
        let floor = self.gains.valve_drop_floor_fraction * p.supply_drop_pa();
        let drop = (p.supply_drop_pa() - sign_u * x3_pa).max(floor);
        4.0 * p.beta_e_pa * p.cd * p.w_m * p.ksv_mpv * drop.sqrt()
            / (p.vt_m3 * p.oil_density_kgpm3.sqrt())
    }
}

impl Controller for PpcDsc {
    fn step(&mut self, m: &StateEstimate, d: &Demand, dt_s: f64) -> Command {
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
        // S1/τ1 is the filter's estimate of β̇1: bounded by the acceleration the cylinder can
        // give (anti-windup for the surface: a clamp that engages is a step in β1).
        let s1_rate = (s1 / g.tau1_s).clamp(-self.accel_max, self.accel_max);
        let z2 = m.x2_mps - alpha1; // eq. (11)

        let g2 = self.g2();
        let delta2 = g.compensation * (m.delta2_mps2 + g.disturbance_lead_s * m.delta2_rate_mps3);
        let p_max = g.beta2_max_fraction * self.model.supply_drop_pa();
        let friction_n = g.friction_feedforward * self.model.dry_friction_n(d.yd_dot_mps);
        let beta2 = (-(g.k2 * z2 + g.gamma * r * z1 + self.f2(m, friction_n) + delta2 + s1_rate)
            / g2)
            .clamp(-p_max, p_max);
        let alpha2 = self.filter2.output(beta2);
        let s2 = alpha2 - beta2;
        // Likewise S2/τ2 ≈ β̇2, bounded by the pressure rate the open valve can give.
        let s2_rate = (s2 / g.tau2_s).clamp(-self.p_rate_max, self.p_rate_max);
        let z3 = m.x3_pa - alpha2; // eq. (11)

        // u = −(k3 z3 + f̄3 + Δ̂3 + ḡ2 z2 + S2/τ2)/ḡ3; ḡ3 > 0 depends on sgn(u) = sgn(numerator).
        let delta3 = g.compensation * m.delta3_paps;
        let v = -(g.k3 * z3 + self.f3(m, alpha1) + delta3 + g2 * z2 + s2_rate);
        let u_raw = v / self.g3(m.x3_pa, v.signum());
        let mut cmd = saturate(u_raw, self.model.u_max_v());
        // Never the rail away from the demand: such a sample gets the centred valve, and a law
        // that keeps asking for it latches (docs/control.md, "Never away from the demand").
        let away = cmd.saturated && cmd.u_v * e > 0.0;
        self.away_count =
            if away { self.away_count + AWAY_WEIGHT } else { self.away_count.saturating_sub(1) };
        self.latched |= self.away_count >= AWAY_LATCH;
        if away || self.latched {
            cmd.u_v = 0.0;
        }

        // The surfaces never hold a demand beyond the virtual-control limits (anti-windup).
        self.filter1.advance(beta1, dt_s);
        self.filter2.advance(beta2, dt_s);
        self.filter1.clamp_state(g.beta1_max_mps);
        self.filter2.clamp_state(p_max);
        self.t_s = t + dt_s;
        cmd.friction_n = friction_n;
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
            runaway: self.latched,
        };
        cmd
    }

    fn signals(&self) -> &Signals {
        &self.sig
    }

    fn valve_lead(&self, dt_s: f64) -> Option<ValveLead> {
        self.gains.lead(&self.model, dt_s)
    }

    fn reset(&mut self) {
        self.filter1.reset();
        self.filter2.reset();
        self.t_s = 0.0;
        self.away_count = 0;
        self.latched = false;
        self.sig = Signals::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 50 mm above a demand at 0, moving toward it with p_L at 90 % of the supply: the law
    /// wants to open upwards, away from the demand, and a valve of ±3 V is at its rail.
    const BRAKING: StateEstimate = StateEstimate {
        x1_m: 0.05,
        x2_mps: -0.2,
        x3_pa: 9e6,
        delta2_mps2: 0.0,
        delta3_paps: 0.0,
        delta2_rate_mps3: 0.0,
    };

    /// The paper's cylinder with a valve of ±3 V (x_vmax = 14.7 µm).
    fn small_valve() -> PlantParams {
        PlantParams { xv_max_m: 3.0 * PlantParams::nominal().ksv_mpv, ..PlantParams::nominal() }
    }

    #[test]
    fn the_rail_away_from_the_demand_becomes_the_centred_valve_and_then_latches() {
        let mut c = PpcDsc::new(PpcGains::default(), small_valve());
        let d = Demand::default();
        let mut latched_at = None;
        for k in 0..AWAY_LATCH {
            let cmd = c.step(&BRAKING, &d, 1e-3);
            assert!(
                cmd.saturated && cmd.u_raw_v > 0.0,
                "the law did not ask for the rail: {cmd:?}"
            );
            assert_eq!(cmd.u_v, 0.0, "sample {k}: {cmd:?}");
            if c.runaway_latched() && latched_at.is_none() {
                latched_at = Some(k);
            }
        }
        assert_eq!(latched_at, Some(AWAY_LATCH / AWAY_WEIGHT - 1));
        assert!(c.signals().runaway);
        // Latched: centred even where the law would now point toward the demand.
        let toward = StateEstimate { x3_pa: 0.0, ..BRAKING };
        let cmd = c.step(&toward, &d, 1e-3);
        assert!(cmd.u_raw_v < 0.0 && cmd.u_v == 0.0, "{cmd:?}");
        c.reset();
        assert!(!c.runaway_latched());
        assert!(c.step(&toward, &d, 1e-3).u_v < 0.0);
    }

    #[test]
    fn a_few_samples_at_the_wrong_rail_do_not_latch() {
        let mut c = PpcDsc::new(PpcGains::default(), small_valve());
        let d = Demand::default();
        let toward = StateEstimate { x3_pa: 0.0, ..BRAKING };
        for _ in 0..20 {
            for _ in 0..5 {
                c.step(&BRAKING, &d, 1e-3);
            }
            for _ in 0..30 {
                c.step(&toward, &d, 1e-3);
            }
        }
        assert!(!c.runaway_latched());
    }

    #[test]
    fn the_surfaces_never_hold_more_than_the_virtual_control_limits() {
        let model = PlantParams::nominal();
        let g = PpcGains::default();
        let mut c = PpcDsc::new(g, model);
        for _ in 0..10 {
            c.step(&BRAKING, &Demand::default(), 1e-3);
            let (a1, a2) = c.surfaces();
            assert!(a1.unwrap().abs() <= g.beta1_max_mps);
            assert!(a2.unwrap().abs() <= g.beta2_max_fraction * model.supply_drop_pa());
        }
    }

    /// `flow_feedforward` moves the piston flow's cancellation from the measured velocity to
    /// the velocity demand α1: ḡ3 u differs by 4β̄e A_p (x2 − α1)/V_t · (1 − ff).
    #[test]
    fn flow_feedforward_takes_the_piston_flow_from_the_velocity_demand() {
        let model = PlantParams::nominal();
        let at = StateEstimate { x1_m: 1e-4, x2_mps: 0.01, x3_pa: 1e5, ..BRAKING };
        let flow = |ff: f64| {
            let g = PpcGains { flow_feedforward: ff, ..PpcGains::default() };
            let mut c = PpcDsc::new(g, model);
            let u = c.step(&at, &Demand::default(), 1e-3).u_raw_v;
            (u * c.g3(at.x3_pa, u.signum()), c.signals().alpha1)
        };
        let (v1, alpha1) = flow(1.0);
        let (v0, alpha1_0) = flow(0.0);
        assert_eq!(alpha1, alpha1_0);
        let c = 4.0 * model.beta_e_pa / model.vt_m3;
        let expected = c * model.ap_m2 * (at.x2_mps - alpha1);
        assert!((v1 - v0 - expected).abs() < 1e-9 * expected.abs(), "{v1} {v0} {expected}");
        assert!(PpcGains { flow_feedforward: 1.5, ..PpcGains::default() }.validate().is_err());
    }

    #[test]
    fn friction_feedforward_raises_the_pressure_demand_by_the_models_friction_toward_the_demand() {
        let model = PlantParams { coulomb_n: 40.0, ..PlantParams::nominal() };
        let at = StateEstimate { x1_m: 1e-4, x2_mps: 0.0, x3_pa: 1e5, ..BRAKING };
        let beta2 = |ff: f64, yd_dot_mps: f64| {
            let g = PpcGains { friction_feedforward: ff, ..PpcGains::default() };
            let mut c = PpcDsc::new(g, model);
            let cmd = c.step(&at, &Demand { yd_dot_mps, ..Demand::default() }, 1e-3);
            (c.signals().beta2, cmd.friction_n)
        };
        for v in [0.01, -0.01] {
            let ((with, told), (without, none)) = (beta2(1.0, v), beta2(0.0, v));
            let expected = 40.0 * v.signum() / model.ap_m2;
            assert!((with - without - expected).abs() < 1e-6 * expected.abs(), "{with} {without}");
            assert!((told - 40.0 * v.signum()).abs() < 1e-9, "told the estimator {told}");
            assert_eq!(none, 0.0);
        }
        // At a standing demand nothing is fed forward; the paper's law feeds nothing forward.
        assert_eq!(beta2(1.0, 0.0).1, 0.0);
        assert_eq!(PpcGains::PAPER.friction_feedforward, 0.0);
        assert!(PpcGains { friction_feedforward: -0.1, ..PpcGains::default() }.validate().is_err());
    }
}
