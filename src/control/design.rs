//! `[controller] design = "auto"`: the PPC gains, the estimator's tuning and the limits of the
//! virtual controls computed from the nominal model, the loop rate and the measurement delay
//! (docs/control.md, "Designed gains").
//!
//! The law and its structure stay those of eq. (11)–(13); what changes with the cylinder are
//! the numbers. A first guess comes from the three time scales the sampled loop has to respect
//! (the pressure loop's per-sample gain, the servo valve's lag, the hydraulic resonance); then
//! a short coordinate search trades bandwidth for robustness. Every candidate is judged by the
//! linearised sampled loop of `src/analysis.rs` (estimator, delay, valve and all) over the
//! model's uncertainty box: it must be stable at every corner and every rho, with gain margin
//! [`MARGIN_NOMINAL`] on the nominal model and [`MARGIN_BOX`] at every corner. Among those, the
//! search keeps the one with the smallest predicted steady error. It runs before the loop
//! starts (tens of milliseconds), never on the real-time thread.

use serde::{Deserialize, Serialize};

use super::PpcGains;
use crate::analysis::{scale_gains, uncertainty_corners, DiscretePlant, LinearLaw, LinearLoop};
use crate::estimator::{Estimator, EstimatorTuning};
use crate::params::{PlantParams, Uncertainty};

/// Where the PPC gains come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DesignMode {
    /// `[controller.ppc]` as written, missing keys from `PpcGains::default()` (today's
    /// behaviour; what an old file that has no `design` key gets).
    #[default]
    Fixed,
    /// Designed from `[model]`, the loop rate and the measurement delay; keys written in
    /// `[controller.ppc]` still override the designed values.
    Auto,
}

/// Gain margin required on the nominal model (6 dB) …
pub const MARGIN_NOMINAL: f64 = 2.0;
/// … and at every corner of the uncertainty box (3.5 dB).
pub const MARGIN_BOX: f64 = 1.5;

/// What the design achieved, for the operator (printed by `ehs-sim design`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DesignReport {
    pub rate_hz: f64,
    pub delay_samples: u32,
    /// Smallest gain margin over the rho grid, nominal model.
    pub gain_margin_nominal: f64,
    /// Smallest gain margin over every corner of the uncertainty box and the rho grid.
    pub gain_margin_box: f64,
    /// Largest closed-loop eigenvalue magnitude over box and rho grid (< 1: stable).
    pub spectral_radius_max: f64,
    /// The share of the paper's uncertainty box (±50 % β_e, K, b; ±20 % C_tl; ±10 % C_d, ρ)
    /// the margins hold over: 1 = all of it; less when no gains hold the whole box.
    pub box_fraction: f64,
    /// The corner where the margin is smallest.
    pub worst_corner: Uncertainty,
    /// −3 dB bandwidth of the position loop, demand to position without the demand's
    /// velocity fed forward (Hz), nominal model at rho_inf.
    pub position_bandwidth_hz: f64,
    /// Position error per newton of a 1 Hz load force (m/N), worst corner at rho_inf.
    pub load_compliance_1hz_m_per_n: f64,
    /// Predicted steady error of the design objective (m): that compliance times the reference
    /// load plus the tracking error of a 25 mm, 0.8 Hz demand.
    pub predicted_error_m: f64,
    /// The plant's own time scales the design worked from (Hz).
    pub hydraulic_hz: f64,
    pub leakage_pole_hz: f64,
    pub valve_hz: Option<f64>,
    /// Candidates the search evaluated.
    pub candidates: usize,
}

/// A designed controller: gains, estimator tuning and what they achieve.
#[derive(Clone, Debug, PartialEq)]
pub struct Design {
    pub gains: PpcGains,
    pub estimator: EstimatorTuning,
    pub report: DesignReport,
}

/// The search's coordinates: every designed number follows from these.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Knobs {
    /// k1 (1/s), the position loop's bandwidth.
    k1: f64,
    /// k2/k1 and k3/k2: the separation of the cascade's loops.
    r21: f64,
    r32: f64,
    /// γ r(rho_inf)² / (k1 k2): the weight of the backstepping cross term as a stiffness
    /// relative to the cascade's own.
    stiffness: f64,
    /// Random walks of the Δ2 and Δ3 estimates relative to the defaults' continuous intensity.
    d2: f64,
    d3: f64,
    /// The pressure's process noise relative to the default: how far the estimator trusts the
    /// valve model over the pressure sensors (tight cylinders need the model).
    pp: f64,
}

/// Sample rate the defaults were tuned at; per-sample noises scale as √(dt/DT_REF).
const DT_REF_S: f64 = 1e-3;
/// Corners of the uncertainty box used while searching (nominal + β_e, C_tl, flow gain at both
/// ends); the final check uses all of [`uncertainty_corners`].
const SEARCH_CORNERS: [usize; 9] = [0, 17, 18, 19, 20, 1, 2, 3, 4];

struct Problem {
    model: PlantParams,
    dt_s: f64,
    base: EstimatorTuning,
    template: PpcGains,
    /// Corners and their discretised true plants.
    corners: Vec<(Uncertainty, DiscretePlant)>,
    /// r at e = 0 for rho = 1 (r scales as 1/rho).
    r_unit: f64,
    /// Load force of the objective (N).
    load_n: f64,
    candidates: usize,
}

/// Result of judging one candidate over some corners.
#[derive(Clone, Copy, Debug)]
struct Verdict {
    feasible: bool,
    objective_m: f64,
    /// Largest spectral radius seen, and the corner closest to instability at its margin.
    radius: f64,
    worst: usize,
}

impl Problem {
    fn gains(&self, k: &Knobs) -> PpcGains {
        let k2 = k.k1 * k.r21;
        let r_inf = self.r_unit / self.template.rho.rho_inf;
        PpcGains {
            k1: k.k1,
            k2,
            k3: k2 * k.r32,
            tau1_s: self.dt_s,
            tau2_s: self.dt_s,
            gamma: k.stiffness * k.k1 * k2 / (r_inf * r_inf),
            ..self.template
        }
    }

    /// The estimator's process noises. The Δ estimates are the loop's integral action: their
    /// bandwidth must follow the loop's. A Kalman filter's bandwidth grows as (q/r)^(1/2n) for
    /// n integrators between the disturbance and what is measured: n = 2 from Δ2 to x1 (p_L is
    /// measured), n = 1 from Δ3 to p_L, so σ_Δ2 ∝ k1² and σ_Δ3 ∝ k3 keep them in step with
    /// the 1 kHz defaults (k1 = 100, k3 = 2000 1/s); d2, d3 move them from there.
    fn tuning(&self, k: &Knobs) -> EstimatorTuning {
        let per_sample = (self.dt_s / DT_REF_S).sqrt();
        let d = EstimatorTuning::default();
        let g = self.gains(k);
        EstimatorTuning {
            velocity_process_mps: d.velocity_process_mps * per_sample,
            pressure_process_pa: d.pressure_process_pa * per_sample * k.pp,
            delta2_process_mps2: d.delta2_process_mps2 * per_sample * k.d2 * (g.k1 / 100.0).powi(2),
            delta3_process_paps: d.delta3_process_paps * per_sample * k.d3 * (g.k3 / 2000.0),
            ..self.base
        }
    }

    fn rhos(&self, full: bool) -> Vec<f64> {
        let r = self.template.rho;
        if full {
            vec![r.rho_inf, (r.rho_inf * r.rho0).sqrt(), r.rho0]
        } else {
            vec![r.rho_inf, r.rho0]
        }
    }

    /// The law of `k` linearised at `rho` with its k1..k3 scaled by κ.
    fn law(&self, est: &Estimator, k: &Knobs, rho: f64, kappa: f64) -> LinearLaw {
        let g = scale_gains(self.gains(k), kappa);
        LinearLaw::new(est, g, &self.model, &self.tuning(k), rho, self.dt_s)
    }

    fn radius(&self, corner: usize, law: &LinearLaw) -> f64 {
        LinearLoop::assemble(&self.corners[corner].1, law, &self.model).spectral_radius()
    }

    /// Stability with margin at the given corners; objective at the nominal and worst corner.
    fn judge(&mut self, k: &Knobs, corners: &[usize], full: bool) -> Verdict {
        self.candidates += 1;
        let estimator = Estimator::new(self.model, self.tuning(k), self.dt_s);
        let mut v = Verdict { feasible: true, objective_m: f64::INFINITY, radius: 0.0, worst: 0 };
        let mut worst_slack = f64::INFINITY;
        for rho in self.rhos(full) {
            let laws =
                [1.0, MARGIN_NOMINAL, MARGIN_BOX].map(|kappa| self.law(&estimator, k, rho, kappa));
            for &c in corners {
                let r1 = self.radius(c, &laws[0]);
                let rk = self.radius(c, &laws[if c == 0 { 1 } else { 2 }]);
                v.radius = v.radius.max(r1);
                if 1.0 - rk < worst_slack {
                    worst_slack = 1.0 - rk;
                    v.worst = c;
                }
                if !(r1 < 1.0 && rk < 1.0) {
                    v.feasible = false;
                    return v;
                }
            }
        }
        // Predicted steady error at rho_inf: load compliance at 1 Hz times the reference load,
        // plus the tracking error of a 25 mm 0.8 Hz demand (the paper's fastest component).
        let law = self.law(&estimator, k, self.template.rho.rho_inf, 1.0);
        let mut objective: f64 = 0.0;
        for c in [0, v.worst] {
            let l = LinearLoop::assemble(&self.corners[c].1, &law, &self.model);
            let (_, hf) = l.response(1.0);
            let (hy, _) = l.response(0.8);
            objective = objective.max(hf.norm() * self.load_n + (hy - 1.0).norm() * 0.025);
        }
        v.objective_m = objective;
        v
    }

    /// Largest κ in 1..20 keeping `corner` stable at `rho` (bisection).
    fn margin(&self, est: &Estimator, k: &Knobs, corner: usize, rho: f64) -> f64 {
        let stable = |kappa: f64| self.radius(corner, &self.law(est, k, rho, kappa)) < 1.0;
        let (mut lo, mut hi) = (1.0f64, 20.0f64);
        if stable(hi) {
            return hi;
        }
        for _ in 0..12 {
            let mid = (lo * hi).sqrt();
            if stable(mid) {
                lo = mid
            } else {
                hi = mid
            }
        }
        lo
    }
}

/// Per-sample gain of a first-order lag with pole −a (1/s) over a held sample of dt:
/// (1 − e^{−a dt})/a (dt itself when a → 0).
fn held_gain_s(a_per_s: f64, dt_s: f64) -> f64 {
    if a_per_s * dt_s < 1e-9 {
        dt_s
    } else {
        -(-a_per_s * dt_s).exp_m1() / a_per_s
    }
}

/// The first guess: the pressure loop takes half its per-sample error away (k3 φ(a) = 1/2,
/// the 1 kHz redesign's value) and stays under the valve's bandwidth; the velocity and position
/// loops follow with the 1 kHz redesign's separations, the velocity loop under a third of the
/// hydraulic resonance.
fn first_guess(model: &PlantParams, dt_s: f64) -> Knobs {
    let c = 4.0 * model.beta_e_pa / model.vt_m3;
    let a = c * model.ctl_m3ps_pa;
    let mut k3 = 0.5 / held_gain_s(a, dt_s);
    if let Some(f) = model.valve_natural_hz {
        k3 = k3.min(0.5 * std::f64::consts::TAU * f);
    }
    let k2 = (k3 / 3.3).min(model.hydraulic_natural_frequency_radps() / 3.0);
    let k1 = k2 / 6.0;
    Knobs { k1, r21: k2 / k1, r32: k3 / k2, stiffness: 1.5, d2: 1.0, d3: 1.0, pp: 1.0 }
}

/// Box fractions tried in turn when no gains hold the whole box.
const BOX_FRACTIONS: [f64; 4] = [1.0, 0.5, 0.25, 0.0];

/// Design the PPC gains and the estimator's tuning for `model` sampled every `dt_s` with the
/// measurement delay and sensor noise of `base` (its four process noises are designed).
pub fn design(model: &PlantParams, dt_s: f64, base: &EstimatorTuning) -> Result<Design, String> {
    model.validate().map_err(|e| format!("model.{e}"))?;
    if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.01) {
        return Err(format!("design: the loop period must be within (0, 10] ms, got {dt_s} s"));
    }
    let template = PpcGains { compensation: 1.0, ..virtual_limits(model, PpcGains::default()) };
    let b = template.bounds;
    let mut candidates = 0;
    for fraction in BOX_FRACTIONS {
        let corners = uncertainty_corners(fraction)
            .into_iter()
            .map(|u| (u, DiscretePlant::new(&model.with_uncertainty(&u), model, dt_s)))
            .collect();
        let mut p = Problem {
            model: *model,
            dt_s,
            base: *base,
            template,
            corners,
            r_unit: (b.e_max_m - b.e_min_m) / (b.e_max_m * -b.e_min_m),
            load_n: 0.5 * model.ap_m2 * model.supply_drop_pa(),
            candidates,
        };
        let found = search(&mut p);
        candidates = p.candidates;
        if let Some((best, fin)) = found {
            let report = report(&p, &best, &fin, fraction);
            return Ok(Design { gains: p.gains(&best), estimator: p.tuning(&best), report });
        }
    }
    Err(format!(
        "design: no gains keep the sampled loop stable with gain margin {MARGIN_NOMINAL} on this \
         model at {:.0} Hz ({candidates} candidates tried)",
        1.0 / dt_s
    ))
}

/// The search over one box: a coarse start, a coordinate search, the proof on every corner.
fn search(p: &mut Problem) -> Option<(Knobs, Verdict)> {
    let guess = first_guess(&p.model, p.dt_s);
    // Start: the best feasible point of a coarse grid around the first guess (lower gains
    // are not always safer: the Δ estimates are integral action, so both ends can fail).
    let mut start: Option<(Knobs, Verdict)> = None;
    for scale in [1.0, 0.5, 2.0, 0.25, 0.125] {
        for pp in [1.0, 0.1, 0.01] {
            let k = Knobs { k1: guess.k1 * scale, pp, ..guess };
            let v = p.judge(&k, &SEARCH_CORNERS, false);
            if v.feasible && start.is_none_or(|(_, s)| v.objective_m < s.objective_m) {
                start = Some((k, v));
            }
        }
    }
    let (mut best, mut v) = start?;
    // Coordinate search: multiply one knob at a time, keep what lowers the objective.
    let mut step = 1.6f64;
    for _round in 0..3 {
        let mut improved = true;
        let mut sweeps = 0;
        while improved && sweeps < 3 {
            improved = false;
            sweeps += 1;
            for knob in 0..7 {
                for dir in [step, 1.0 / step] {
                    let mut k = best;
                    match knob {
                        0 => k.k1 *= dir,
                        1 => k.r21 = (k.r21 * dir).max(2.0),
                        2 => k.r32 = (k.r32 * dir).max(2.0),
                        3 => k.stiffness *= dir,
                        4 => k.d2 *= dir,
                        5 => k.d3 *= dir,
                        _ => k.pp *= dir,
                    }
                    if k == best {
                        continue;
                    }
                    let w = p.judge(&k, &SEARCH_CORNERS, false);
                    if w.feasible && w.objective_m < v.objective_m * 0.995 {
                        best = k;
                        v = w;
                        improved = true;
                        break;
                    }
                }
            }
        }
        step = step.sqrt();
    }
    // The proof: every corner, every rho of the grid. Back off (all loops together) if a
    // corner the search skipped fails.
    let all: Vec<usize> = (0..p.corners.len()).collect();
    for _ in 0..8 {
        let fin = p.judge(&best, &all, true);
        if fin.feasible {
            return Some((best, fin));
        }
        best.k1 *= 0.85;
    }
    None
}

/// The limits of the virtual controls from what the cylinder can do: the velocity demand β1 is
/// one it can stop from within 10 mm with half its force (and half the valve's no-load
/// velocity at most), the pressure demand β2 at most 90 % of the supply.
pub fn virtual_limits(model: &PlantParams, g: PpcGains) -> PpcGains {
    let brake_mps2 = 0.5 * model.ap_m2 * model.supply_drop_pa() / model.m_kg;
    let stop_mps = (2.0 * brake_mps2 * 0.010).sqrt();
    let valve_mps = 0.5 * model.velocity_gain_mps_per_v() * model.u_max_v();
    PpcGains { beta1_max_mps: stop_mps.min(valve_mps), beta2_max_fraction: 0.9, ..g }
}

fn report(p: &Problem, k: &Knobs, fin: &Verdict, box_fraction: f64) -> DesignReport {
    let tuning = p.tuning(k);
    let estimator = Estimator::new(p.model, tuning, p.dt_s);
    let rhos = p.rhos(true);
    let min_over_rho = |c: usize| {
        rhos.iter().map(|&r| p.margin(&estimator, k, c, r)).fold(f64::INFINITY, f64::min)
    };
    let nominal = min_over_rho(0);
    let worst = min_over_rho(fin.worst);
    let rho_inf = p.template.rho.rho_inf;
    let law = p.law(&estimator, k, rho_inf, 1.0);
    let l0 = LinearLoop::assemble(&p.corners[0].1, &law, &p.model);
    // Feedback-only −3 dB bandwidth, scanned up to Nyquist.
    let nyquist = 0.5 / p.dt_s;
    let mut bw = f64::NAN;
    let mut f = 0.1;
    while f < nyquist {
        if l0.feedback_response(f).norm() < std::f64::consts::FRAC_1_SQRT_2 {
            bw = f;
            break;
        }
        f *= 1.05;
    }
    let lw = LinearLoop::assemble(&p.corners[fin.worst].1, &law, &p.model);
    let (_, hf) = lw.response(1.0);
    let c = 4.0 * p.model.beta_e_pa / p.model.vt_m3;
    DesignReport {
        rate_hz: 1.0 / p.dt_s,
        delay_samples: tuning.delay_samples,
        gain_margin_nominal: nominal,
        gain_margin_box: worst.min(nominal),
        spectral_radius_max: fin.radius,
        box_fraction,
        worst_corner: p.corners[fin.worst].0,
        position_bandwidth_hz: bw,
        load_compliance_1hz_m_per_n: hf.norm(),
        predicted_error_m: fin.objective_m,
        hydraulic_hz: p.model.hydraulic_natural_frequency_radps() / std::f64::consts::TAU,
        leakage_pole_hz: c * p.model.ctl_m3ps_pa / std::f64::consts::TAU,
        valve_hz: p.model.valve_natural_hz,
        candidates: p.candidates,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_gain_is_dt_for_a_pure_integrator_and_one_over_a_for_a_fast_lag() {
        assert_eq!(held_gain_s(0.0, 1e-3), 1e-3);
        assert!((held_gain_s(1e5, 1e-3) - 1e-5).abs() < 1e-12);
        let exact = (1.0 - (-4.0f64).exp()) / 4000.0;
        assert!((held_gain_s(4000.0, 1e-3) - exact).abs() < 1e-15);
    }
}
