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
//! starts (0.1–0.7 s on every core of a slow 2-core host), never on the real-time thread.

use serde::{Deserialize, Serialize};

use super::PpcGains;
use crate::analysis::{
    scale_gains, uncertainty_corners, DiscretePlant, LinearLaw, LinearLoop, OperatingPoint,
};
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
    /// Largest held load, as a fraction of A_p (p_s − p_r), at which the nominal loop is also
    /// proven stable (0: only at p_L = 0; see `LOADED_POINTS`).
    pub held_load_fraction: f64,
    /// Frequency (Hz; 0: a real mode) of the mode that goes unstable first at that corner,
    /// with the gains raised by [`MARGIN_BOX`] at rho_inf: what limits the design. Between
    /// the hydraulic resonance and a slow servo valve, the valve's lag plus the sample's
    /// (docs/control.md, "What limits the tail").
    pub limiting_mode_hz: f64,
    /// Velocity (m/s) at which the nominal loop is also proven stable moving against ±30 %
    /// of the force (0: only standing; see `MOVING_POINTS`).
    pub proven_moving_mps: f64,
    /// The corner where the margin is smallest.
    pub worst_corner: Uncertainty,
    /// −3 dB bandwidth of the position loop, demand to position without the demand's
    /// velocity fed forward (Hz), nominal model at rho_inf.
    pub position_bandwidth_hz: f64,
    /// Position error per newton of a 1 Hz load force (m/N), worst corner at rho_inf.
    pub load_compliance_1hz_m_per_n: f64,
    /// Predicted steady error of the design objective (m): that compliance times the reference
    /// load (30 % of A_p (p_s − p_r)) plus the tracking errors of the paper's high demand.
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

impl Design {
    /// The design as TOML the daemon's config reads: `[loop] rate_hz`, `[controller]` with
    /// `design = "fixed"` and the designed `[controller.ppc]`, and `[estimator]`, so that the
    /// numbers run as printed; then what they achieve as `# ` comment lines which, with the
    /// `# ` removed, are the TOML table `[design]` (a [`DesignReport`]).
    pub fn to_toml(&self) -> Result<String, String> {
        #[derive(Serialize)]
        struct Loop {
            rate_hz: f64,
        }
        #[derive(Serialize)]
        struct Controller<'a> {
            kind: &'static str,
            design: DesignMode,
            ppc: &'a PpcGains,
        }
        #[derive(Serialize)]
        struct Config<'a> {
            #[serde(rename = "loop")]
            loop_: Loop,
            controller: Controller<'a>,
            estimator: &'a EstimatorTuning,
        }
        #[derive(Serialize)]
        struct Report<'a> {
            design: &'a DesignReport,
        }
        let config = Config {
            loop_: Loop { rate_hz: self.report.rate_hz },
            controller: Controller { kind: "ppc", design: DesignMode::Fixed, ppc: &self.gains },
            estimator: &self.estimator,
        };
        let body = toml::to_string(&config).map_err(|e| e.to_string())?;
        let report =
            toml::to_string(&Report { design: &self.report }).map_err(|e| e.to_string())?;
        let mut out = String::from(
            "# Designed by `ehs-sim design` (src/control/design.rs): gains proven on the\n\
             # linearised sampled loop over the model's uncertainty box (src/analysis.rs).\n\n",
        );
        out.push_str(&body);
        out.push_str(
            "\n# What the design achieves (margins: gain factors on k1..k3 to instability).\n",
        );
        for line in report.lines() {
            out.push_str(if line.is_empty() { "#" } else { "# " });
            out.push_str(line);
            out.push('\n');
        }
        Ok(out)
    }
}

/// The search's coordinates: every designed number follows from these.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Knobs {
    /// k1, k2, k3 (1/s): the bandwidths of the position, velocity and pressure loops.
    k1: f64,
    k2: f64,
    k3: f64,
    /// γ r(rho_inf)² / (k1 k2): the weight of the backstepping cross term as a stiffness
    /// relative to the cascade's own.
    stiffness: f64,
    /// Random walks of the Δ2 and Δ3 estimates relative to the defaults' continuous intensity.
    d2: f64,
    d3: f64,
    /// The pressure's process noise relative to the default: how far the estimator trusts the
    /// valve model over the pressure sensors (tight cylinders need the model).
    pp: f64,
    /// Random walk of Δ̇2 relative to [`RATE_REF_MPS3`] (0: no rate state).
    rate: f64,
    /// Lead of the Δ2 cancellation relative to the lag it must bridge (2 dt + 1/k3).
    lead: f64,
    /// The dynamic surfaces' time constants τ1 = τ2, in sample periods.
    tau: f64,
    /// `flow_feedforward`: the share of the piston's flow the law cancels.
    ff: f64,
    /// `valve_lead`: fixed per [`Problem`] (its plants are discretised with the lead).
    valve_lead: f64,
}

/// Δ̇2 random walk per sample at the 1 kHz defaults' k1 = 100 1/s (m/s³).
const RATE_REF_MPS3: f64 = 100.0;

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
    /// Plants inside the box the proof also checks (stability only): see [`interior`].
    interior: Vec<DiscretePlant>,
    /// Held loads of the nominal model the proof also checks (stability only), lightest
    /// first: see [`LOADED_POINTS`].
    loaded: Vec<(OperatingPoint, DiscretePlant)>,
    /// How many of `loaded` the proof checks now.
    loaded_checked: usize,
    /// Motions of the nominal model the proof also checks (stability only) while
    /// `moving_checked`: see [`MOVING_POINTS`].
    moving: Vec<(OperatingPoint, DiscretePlant)>,
    moving_checked: bool,
    /// r at e = 0 for rho = 1 (r scales as 1/rho).
    r_unit: f64,
    /// Load force of the objective (N).
    load_n: f64,
    /// The plant of the box where dry friction first sustains a cycle: the flow gain and the
    /// oil's stiffness at their highest, the rest nominal (see [`friction_trial_m`]).
    friction_corner: Uncertainty,
    candidates: usize,
    /// The corner where the last infeasible candidate failed.
    last_failure: usize,
}

/// Result of judging one candidate over some corners.
#[derive(Clone, Copy, Debug)]
struct Verdict {
    feasible: bool,
    objective_m: f64,
    /// Largest spectral radius seen, and the corner closest to instability at its margin.
    radius: f64,
    worst: usize,
    /// How many of the held loads were checked (the proof's: `Problem::loaded_checked`).
    loads: usize,
    /// Whether the motions were (the proof's: `Problem::moving_checked`).
    moving: bool,
}

impl Verdict {
    /// The target: the predicted error within [`GOOD_ENOUGH_M`], proven moving and holding
    /// all `loads` loads.
    fn meets_target(&self, loads: usize) -> bool {
        self.objective_m <= GOOD_ENOUGH_M && self.loads == loads && self.moving
    }

    /// Better: proven moving, then at more held loads, then a smaller predicted error.
    fn better_than(&self, other: &Verdict) -> bool {
        (self.moving, self.loads, -self.objective_m)
            > (other.moving, other.loads, -other.objective_m)
    }
}

impl Problem {
    /// The problem over `fraction` of the uncertainty box: its corners' and interior plants, the
    /// held loads and motions, each discretised once.
    fn new(
        model: &PlantParams,
        dt_s: f64,
        base: &EstimatorTuning,
        fraction: f64,
        valve_lead: f64,
    ) -> Self {
        let template = PpcGains {
            compensation: 1.0,
            valve_lead,
            ..virtual_limits(model, PpcGains::default())
        };
        let b = template.bounds;
        let held_max = 1.0 - template.valve_drop_floor_fraction;
        let lead = template.lead(model, dt_s);
        let discrete = |u: &Uncertainty| {
            DiscretePlant::new(&model.with_uncertainty(u), model, dt_s).with_lead(lead.as_ref())
        };
        let at = |op: OperatingPoint| {
            (op, DiscretePlant::at(model, model, dt_s, &op).with_lead(lead.as_ref()))
        };
        Self {
            model: *model,
            dt_s,
            base: *base,
            template,
            corners: uncertainty_corners(fraction).into_iter().map(|u| (u, discrete(&u))).collect(),
            interior: interior(fraction).iter().map(discrete).collect(),
            loaded: LOADED_POINTS
                .iter()
                .map(|&f| at(OperatingPoint::loaded(model, f * held_max)))
                .collect(),
            loaded_checked: 0,
            moving_checked: true,
            moving: MOVING_POINTS
                .iter()
                .map(|&(v, f)| {
                    let v_mps = v * HIGH_DEMAND_PEAK_MPS.min(template.beta1_max_mps);
                    at(OperatingPoint::moving(model, v_mps, f))
                })
                .collect(),
            r_unit: (b.e_max_m - b.e_min_m) / (b.e_max_m * -b.e_min_m),
            load_n: REFERENCE_LOAD * model.ap_m2 * model.supply_drop_pa(),
            friction_corner: {
                let u = Uncertainty::paper();
                Uncertainty {
                    beta_e: fraction * u.beta_e.abs(),
                    cd: fraction * u.cd.abs(),
                    oil_density: -fraction * u.oil_density.abs(),
                    ..Uncertainty::none()
                }
            },
            candidates: 0,
            last_failure: 0,
        }
    }

    fn gains(&self, k: &Knobs) -> PpcGains {
        let r_inf = self.r_unit / self.template.rho.rho_inf;
        let k2 = k.k2;
        PpcGains {
            k1: k.k1,
            k2,
            k3: k.k3,
            tau1_s: k.tau * self.dt_s,
            tau2_s: k.tau * self.dt_s,
            gamma: k.stiffness * k.k1 * k2 / (r_inf * r_inf),
            disturbance_lead_s: k.lead * (2.0 * self.dt_s + 1.0 / k.k3),
            flow_feedforward: k.ff,
            valve_lead: k.valve_lead,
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
            // n = 3 integrators from Δ̇2 to x1: σ ∝ k1³.
            delta2_rate_process_mps3: RATE_REF_MPS3 * per_sample * k.rate * (g.k1 / 100.0).powi(3),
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
        self.law_at(est, k, rho, kappa, &OperatingPoint::STANDSTILL)
    }

    /// [`Problem::law`] linearised about a held load.
    fn law_at(
        &self,
        est: &Estimator,
        k: &Knobs,
        rho: f64,
        kappa: f64,
        op: &OperatingPoint,
    ) -> LinearLaw {
        let g = scale_gains(self.gains(k), kappa);
        LinearLaw::at(est, g, &self.model, &self.tuning(k), rho, self.dt_s, op)
    }

    fn radius(&self, corner: usize, law: &LinearLaw) -> f64 {
        LinearLoop::assemble(&self.corners[corner].1, law, &self.model).spectral_radius()
    }

    /// Stability with margin at the given corners; objective at the nominal and worst corner.
    /// The corner that failed last is tried first and alone (most candidates that fail, fail
    /// there); then every other loop of the candidate at once, spread over the design's threads.
    fn judge(&mut self, k: &Knobs, corners: &[usize], full: bool) -> Verdict {
        self.candidates += 1;
        let estimator = Estimator::new(self.model, self.tuning(k), self.dt_s);
        let mut v = Verdict {
            feasible: false,
            objective_m: f64::INFINITY,
            radius: 0.0,
            worst: 0,
            loads: if full { self.loaded_checked } else { 0 },
            moving: full && self.moving_checked,
        };
        let rhos = self.rhos(full);
        // The law a corner's margin is judged with (while searching, stability at the margin
        // stands for stability at κ = 1 too; the proof checks both).
        let kappas = [1.0, MARGIN_NOMINAL, MARGIN_BOX];
        let at_margin = |c: usize| if c == 0 { 1 } else { 2 };
        let probe = corners.contains(&self.last_failure).then_some(self.last_failure);
        let probed = probe.map(|c| {
            let law = self.law(&estimator, k, rhos[0], kappas[at_margin(c)]);
            self.radius(c, &law)
        });
        if probed.is_some_and(|r| r.is_nan() || r >= 1.0) {
            return v;
        }
        let laws: Vec<[LinearLaw; 3]> = rhos
            .iter()
            .map(|&rho| kappas.map(|kappa| self.law(&estimator, k, rho, kappa)))
            .collect();
        let held: Vec<&(OperatingPoint, DiscretePlant)> = self.loaded[..self.loaded_checked]
            .iter()
            .chain(self.moving.iter().filter(|_| self.moving_checked))
            .collect();
        let held_laws: Vec<Vec<LinearLaw>> = rhos
            .iter()
            .filter(|_| full)
            .map(|&rho| {
                held.iter().map(|(op, _)| self.law_at(&estimator, k, rho, 1.0, op)).collect()
            })
            .collect();
        // Every loop to judge: its plant and law, and the corner whose margin it is.
        let mut loops: Vec<(&DiscretePlant, &LinearLaw, Option<usize>)> = Vec::new();
        let mut probe_at = None;
        for (i, laws) in laws.iter().enumerate() {
            for &c in corners {
                if i == 0 && Some(c) == probe {
                    probe_at = Some(loops.len());
                }
                loops.push((&self.corners[c].1, &laws[at_margin(c)], Some(c)));
                if full {
                    loops.push((&self.corners[c].1, &laws[0], None));
                }
            }
            if full {
                // Stability only: the held loads, then the plants inside the box.
                loops.extend(held.iter().zip(&held_laws[i]).map(|((_, p), l)| (p, l, None)));
                loops.extend(self.interior.iter().map(|p| (p, &laws[0], None)));
            }
        }
        let radii = spread(loops.len(), |i| {
            let (plant, law, _) = loops[i];
            let r = match probed {
                Some(r) if probe_at == Some(i) => r,
                _ => LinearLoop::assemble(plant, law, &self.model).spectral_radius(),
            };
            (r < 1.0).then_some(r)
        });
        let radii = match radii {
            Ok(r) => r,
            Err(i) => {
                self.last_failure = loops[i].2.unwrap_or(self.last_failure);
                return v;
            }
        };
        // The largest radius at κ = 1 and the corner closest to instability at its margin.
        let mut worst_slack = f64::INFINITY;
        for (&(_, _, c), &r) in loops.iter().zip(&radii) {
            match c {
                Some(c) if 1.0 - r < worst_slack => (worst_slack, v.worst) = (1.0 - r, c),
                Some(_) => {}
                None => v.radius = v.radius.max(r),
            }
        }
        v.feasible = true;
        // Predicted steady error at rho_inf: the tracking errors of the paper's high demand
        // ([`HIGH_DEMAND_HZ`]) plus the error of the reference load at 1 Hz, on the
        // nominal model plus the worst of the corners judged.
        let law = &laws[0][0];
        let error = |c: usize| {
            let l = LinearLoop::assemble(&self.corners[c].1, law, &self.model).responses();
            let (_, hf) = l.at(1.0);
            let tracking: f64 = HIGH_DEMAND_HZ
                .iter()
                .map(|&f| (l.at(f).0 - 1.0).norm() * HIGH_DEMAND_AMPLITUDE_M)
                .sum();
            hf.norm() * self.load_n + tracking
        };
        // The nominal model first, then the other corners judged.
        let at: Vec<usize> =
            std::iter::once(0).chain(corners.iter().copied().filter(|&c| c != 0)).collect();
        let errors = spread(at.len(), |i| Some(error(at[i]))).expect("an error is always computed");
        let judged = if corners.contains(&0) { &errors[..] } else { &errors[1..] };
        v.objective_m = errors[0] + judged.iter().fold(0.0, |m: f64, &e| m.max(e));
        v
    }

    /// Largest κ in 1..20 keeping `corner` stable at `rho` (bisection).
    fn margin(&self, est: &Estimator, k: &Knobs, corner: usize, rho: f64) -> f64 {
        let stable = |kappa: f64| self.radius(corner, &self.law(est, k, rho, kappa)) < 1.0;
        let (lo, hi) = (1.0f64, 20.0f64);
        if stable(hi) {
            return hi;
        }
        crate::analysis::largest_stable(lo, hi, 12, stable)
    }
}

/// `f(0)`, …, `f(n − 1)` on the threads of the design's pool, in order; `Err(i)` as soon as an
/// item `i` gives `None` (which failing item is reported may depend on the threads' timing;
/// the values never do).
fn spread<T: Send>(
    n: usize,
    f: impl Fn(usize) -> Option<T> + Sync + Send,
) -> Result<Vec<T>, usize> {
    use rayon::prelude::*;
    if rayon::current_num_threads() == 1 {
        return (0..n).map(|i| f(i).ok_or(i)).collect();
    }
    (0..n).into_par_iter().map(|i| f(i).ok_or(i)).collect()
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

/// Plants inside the box that the proof checks for stability as well: β_e in steps of 1/8 of
/// its range with the damping at its least (b and C_tl low) and the flow gain at both ends.
/// Stability is not convex in the parameters: a lightly damped resonance that passes a bad
/// phase of the sampled loop (campaign cylinder #7 of the commissioning campaign: a 2.3 kg
/// tight cylinder whose 329 Hz resonance sits at f_s/3) can be unstable between corners that
/// are all stable.
fn interior(fraction: f64) -> Vec<Uncertainty> {
    let u = Uncertainty::paper();
    let mut v = Vec::new();
    for i in -7..=7 {
        for flow in [-fraction, fraction] {
            v.push(Uncertainty {
                beta_e: f64::from(i) / 8.0 * fraction * u.beta_e.abs(),
                ctl: -fraction * u.ctl.abs(),
                k: fraction * u.k.abs(),
                b: -fraction * u.b.abs(),
                cd: flow * u.cd.abs(),
                oil_density: -flow * u.oil_density.abs(),
            });
        }
    }
    v
}

/// The valve lead a design puts in front of a servo valve (docs/control.md, "Valve lead"):
/// `VALVE_LEAD` times faster, but the led valve no faster than `VALVE_LEAD_MAX_RATE` of the
/// loop rate, and none when that leaves less than `VALVE_LEAD_MIN`.
pub fn valve_lead(model: &PlantParams, dt_s: f64) -> f64 {
    let Some(f) = model.valve_natural_hz else { return 1.0 };
    let factor = VALVE_LEAD.min(VALVE_LEAD_MAX_RATE / (dt_s * f));
    if factor >= VALVE_LEAD_MIN {
        factor
    } else {
        1.0
    }
}

/// See [`valve_lead`]. Three times faster takes the campaign's slow valves past the hydraulic
/// resonances they sit under; 0.3 of the loop rate keeps the led valve's poles where a sample
/// still resolves them.
const VALVE_LEAD: f64 = 3.0;
const VALVE_LEAD_MAX_RATE: f64 = 0.3;
const VALVE_LEAD_MIN: f64 = 1.2;

/// The first guess: the pressure loop takes half its per-sample error away (k3 φ(a) = 1/2,
/// the 1 kHz redesign's value) and stays under the valve's bandwidth; the velocity and position
/// loops follow with the 1 kHz redesign's separations, the velocity loop under a third of the
/// hydraulic resonance; the flow feedforward and the surface filter are the search's.
fn first_guess(
    model: &PlantParams,
    dt_s: f64,
    ff: f64,
    filter: SurfaceFilter,
    valve_lead: f64,
) -> Knobs {
    let c = 4.0 * model.beta_e_pa / model.vt_m3;
    let a = c * model.ctl_m3ps_pa;
    let mut k3 = 0.5 / held_gain_s(a, dt_s);
    if let Some(f) = model.valve_natural_hz {
        k3 = k3.min(0.5 * std::f64::consts::TAU * f * valve_lead);
    }
    let k2 = (k3 / 3.3).min(model.hydraulic_natural_frequency_radps() / 3.0);
    let k1 = k2 / 6.0;
    Knobs {
        k1,
        k2,
        k3,
        stiffness: filter.stiffness,
        d2: 0.3,
        d3: 1.0,
        pp: 1.0,
        rate: 1.0,
        lead: 1.2,
        tau: filter.tau_samples,
        ff,
        valve_lead,
    }
}

/// The load the design objective rejects, as a fraction of the force A_p (p_s − p_r).
const REFERENCE_LOAD: f64 = 0.3;

/// Held loads the proof checks on the nominal model, as fractions of the load pressure where
/// ḡ3's drop floor engages, (1 − floor)(p_s − p_r): at a load the valve stands open to feed the
/// leak, and the loop about that point is not the one about p_L = 0 (docs/control.md, "Loads
/// near the supply's force"). The proof backs off to the lighter ones when a cylinder's gains
/// cannot hold the heavier (the report says how far it got).
const LOADED_POINTS: [f64; 2] = [0.5, 0.95];

/// Motions the proof checks on the nominal model, as (velocity relative to the paper's high
/// demand's peak, load as a fraction of p_s − p_r): moving, the valve stands open and the law's
/// ḡ3, the estimator's flow and the orifice all have a slope in p_L they lack at standstill.
/// Found on campaign cylinder #76 at 2 kHz (3.1 kg, 1.5 % friction, k2 = 566 1/s): proven at
/// standstill and under held loads, unstable at 0.17 m/s against 30 % of the force (a 580 Hz
/// mode), and it chattered through every fast stretch of the high demand once rho(t) was small.
/// Both load signs: against the motion the valve meters in at a lower drop, with it at a
/// higher one (an overrunning load raises the flow gain).
const MOVING_POINTS: [(f64, f64); 2] = [(1.0, REFERENCE_LOAD), (1.0, -REFERENCE_LOAD)];

/// The paper's high demand (src/reference/waveform.rs, `PaperHigh`), which the design
/// objective tracks and the motions of the proof move at: a sine of this amplitude at each of
/// these frequencies.
const HIGH_DEMAND_HZ: [f64; 3] = [0.2, 0.4, 0.8];
const HIGH_DEMAND_AMPLITUDE_M: f64 = 0.025;

/// Its peak velocity bound (m/s): the three sines in phase.
const HIGH_DEMAND_PEAK_MPS: f64 = std::f64::consts::TAU
    * HIGH_DEMAND_AMPLITUDE_M
    * (HIGH_DEMAND_HZ[0] + HIGH_DEMAND_HZ[1] + HIGH_DEMAND_HZ[2]);

/// Box fractions tried in turn when no gains hold the whole box.
const BOX_FRACTIONS: [f64; 4] = [1.0, 0.5, 0.25, 0.0];

/// Shares of the piston flow cancelled from the measured velocity (`flow_feedforward`),
/// tried in turn at each box fraction: behind a valve slower than a lightly damped resonance
/// the late cancellation feeds the resonance whatever the loop gains are.
const FLOW_FEEDFORWARDS: [f64; 3] = [1.0, 0.5, 0.0];

/// A predicted error (m) at which the search stops trying other flow feedforwards: the
/// campaign's steady-error target (docs/control.md).
const GOOD_ENOUGH_M: f64 = 50e-6;

/// Where the search starts its dynamic-surface filters (τ1 = τ2) and the backstepping cross
/// term's stiffness (see [`Knobs`]).
#[derive(Clone, Copy, Debug, PartialEq)]
struct SurfaceFilter {
    tau_samples: f64,
    stiffness: f64,
    /// How many of the grid's best starts are descended and proven …
    descents: usize,
    /// … and how many more while the best proven design misses the target (the error
    /// [`GOOD_ENOUGH_M`] with the full proof).
    more_if_missed: usize,
}

/// Both starts are searched: the coordinate search cannot cross from one to the other (the
/// loops between are unstable).
/// - The paper's fast filters (half a sample): α̇1 fed forward up to a few hundred Hz.
/// - Slow filters (10 samples, 16 Hz at 1 kHz) with a ten times stiffer cross term: the
///   filtered α̇1 carries k1 times the velocity error, and through a fast filter it reaches the
///   modes above the hydraulic resonance (campaign #86, 52 kg, tight, 102 Hz valve: k1 doubled
///   from its fast-filter optimum of 2.0 1/s is unstable at 270 Hz). Cut above 16 Hz, k1 goes
///   to 11 1/s and the steady error from 0.61/1.10 to 0.011/0.046 mm (low/high demand;
///   docs/control.md, "Slow surface filters").
const SURFACE_FILTERS: [SurfaceFilter; 2] = [
    SurfaceFilter { tau_samples: 0.5, stiffness: 1.5, descents: 2, more_if_missed: 0 },
    SurfaceFilter { tau_samples: 10.0, stiffness: 15.0, descents: 1, more_if_missed: 1 },
];

/// How far (×) a friction trial may be above the best one and its gains still be preferred
/// for a stronger proof (motions, held loads).
const TRIAL_TOLERANCE: f64 = 2.0;

/// Among designs with their friction trials: the best proven (moving, then held loads) of
/// those whose trial is within [`TRIAL_TOLERANCE`] of the best trial (or within the error
/// target), then the smallest sum of the trial and the predicted error. A stronger proof with
/// a much worse trial is not taken: campaign #112 (11 kg, leaky, 107 Hz valve) has slow-filter
/// gains proven moving whose trial diverges, and fast-filter gains proven standing with
/// 0.060 mm (its runs: 1.66 against 0.026 mm). The trial is the friction's part of a run's
/// error (the low demand on the nominal model), the prediction the linear part (the high demand
/// and the load over the box); a run has both (campaign #150, 2026-12-25: the smallest trial
/// predicted 0.33 mm and ran 0.115 mm, the pick 0.068 + 0.125 mm and ran 0.041 mm;
/// docs/control.md, "The trial and the prediction together").
fn pick_by_trial(found: &[(f64, Knobs, Verdict)]) -> Option<(Knobs, Verdict)> {
    let best = found.iter().map(|f| f.0).fold(f64::INFINITY, f64::min);
    let near = |f: &&(f64, Knobs, Verdict)| f.0 <= (TRIAL_TOLERANCE * best).max(GOOD_ENOUGH_M);
    let proven = found.iter().filter(near).map(|f| (f.2.moving, f.2.loads)).max();
    found
        .iter()
        .filter(near)
        .filter(|f| Some((f.2.moving, f.2.loads)) == proven)
        .min_by(|a, b| (a.0 + a.2.objective_m).total_cmp(&(b.0 + b.2.objective_m)))
        .map(|f| (f.1, f.2))
}

/// Candidates after which no further search is started once some gains are proven: bounds a
/// design's time (about 1 s on the slowest host measured, docs/BENCHMARKS.md) and, unlike a
/// clock, gives the same gains on every machine.
const CANDIDATE_BUDGET: usize = 1400;

/// Design the PPC gains and the estimator's tuning for `model` sampled every `dt_s` with the
/// measurement delay and sensor noise of `base` (its four process noises are designed).
/// Runs on a pool of one thread per core, gone when it returns (the real-time loop has not
/// started yet), or on the caller's pool when it has one (a campaign's); the gains do not
/// depend on the number of threads.
pub fn design(model: &PlantParams, dt_s: f64, base: &EstimatorTuning) -> Result<Design, String> {
    if rayon::current_thread_index().is_some() {
        return design_on_this_pool(model, dt_s, base);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(pool) => pool.install(|| design_on_this_pool(model, dt_s, base)),
        Err(_) => design_on_this_pool(model, dt_s, base),
    }
}

fn design_on_this_pool(
    model: &PlantParams,
    dt_s: f64,
    base: &EstimatorTuning,
) -> Result<Design, String> {
    model.validate().map_err(|e| format!("model.{e}"))?;
    if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.01) {
        return Err(format!("design: the loop period must be within (0, 10] ms, got {dt_s} s"));
    }
    let mut candidates = 0;
    // Without a valve lead first; with one (if the valve is slow enough for it) when the
    // first search without misses, and then only the better of the two is searched on: the
    // lead's proof is its own (docs/control.md, "Valve lead").
    let lead = valve_lead(model, dt_s);
    let leads: &[f64] = if lead > 1.0 { &[1.0, lead] } else { &[1.0] };
    for fraction in BOX_FRACTIONS {
        let mut problems: Vec<Problem> = Vec::with_capacity(leads.len());
        // The paper's full cancellation and fast filters first; the slow filters, then the
        // other shares, when that holds no gains, only gains that miss the error target, or,
        // with dry friction in the model, gains whose friction trial plus predicted error
        // misses it (the high demand meets the friction too, which its prediction does not
        // see): then the trial picks among the designs found ([`pick_by_trial`]).
        let friction = model.coulomb_n > 0.0 || model.stribeck_n > 0.0;
        let mut found: Vec<(f64, Knobs, Verdict)> = Vec::new();
        let mut best: Option<(Knobs, Verdict)> = None;
        let mut active = leads;
        'searches: for ff in FLOW_FEEDFORWARDS {
            for filter in SURFACE_FILTERS {
                for (i, &lead) in leads.iter().enumerate() {
                    if !active.contains(&lead) {
                        continue;
                    }
                    if let Some((k, v)) = best {
                        let good = v.meets_target(problems[0].loaded.len());
                        let trial = || found.iter().find(|f| f.1 == k).map_or(0.0, |f| f.0);
                        if good && (!friction || trial() + v.objective_m <= GOOD_ENOUGH_M) {
                            break 'searches;
                        }
                    }
                    let tried = candidates + problems.iter().map(|p| p.candidates).sum::<usize>();
                    if best.is_some() && tried >= CANDIDATE_BUDGET {
                        break 'searches;
                    }
                    if problems.len() == i {
                        problems.push(Problem::new(model, dt_s, base, fraction, lead));
                    }
                    let p = &mut problems[i];
                    if let Some((k, v)) = search(p, ff, filter) {
                        if friction {
                            found.push((friction_trial_m(p, &k), k, v));
                        }
                        if best.is_none_or(|(_, b)| v.better_than(&b)) {
                            best = Some((k, v));
                        }
                    }
                }
                if let Some((k, _)) = best {
                    active = if k.valve_lead > 1.0 { &leads[1..] } else { &leads[..1] };
                }
            }
        }
        if found.len() > 1 {
            best = pick_by_trial(&found);
        }
        let picked = best.map(|(k, v)| {
            let i = problems.iter().position(|p| p.template.valve_lead == k.valve_lead);
            let i = i.expect("every design comes from one of the problems");
            match found.iter().find(|f| f.1 == k) {
                Some(&(trial, ..)) => {
                    (i, faster_friction_estimate(&mut problems[i], (trial, k, v)))
                }
                None => (i, (k, v)),
            }
        });
        candidates += problems.iter().map(|p| p.candidates).sum::<usize>();
        if let Some((i, (best, fin))) = picked {
            let p = &problems[i];
            let report = report(p, &best, &fin, fraction, candidates);
            return Ok(Design { gains: p.gains(&best), estimator: p.tuning(&best), report });
        }
    }
    Err(format!(
        "design: no gains keep the sampled loop stable with gain margin {MARGIN_NOMINAL} on this \
         model at {:.0} Hz ({candidates} candidates tried)",
        1.0 / dt_s
    ))
}

/// Seconds of the paper's low demand the friction trial runs; its error is the max |e| over
/// the last 5 of them. As long as a run: rho shrinks for all of it (λ = 0.3 1/s), and with it
/// the loop's envelope gain r(rho) rises; a 10 s trial still had rho at 2.5 × rho_inf and missed
/// the cycles campaign #77 (2.4 kg, 1.9 % friction) starts only later (a trial of 0.022 mm, a
/// run of 0.10 mm on the same plant; docs/control.md, "The friction trial at the box's edge").
const FRICTION_TRIAL_S: f64 = 20.0;

/// The friction trial of a candidate (m): the model *with its dry friction*, which the linear
/// proof and objective do not see, at the box's `friction_corner` (the flow gain and β_e at
/// their highest: the loop's gain, and with it the friction's cycles, at its highest; campaign
/// #70, 3.5 kg and 1.9 % friction, cycles at 50 Hz with 5 % more flow gain and not on the
/// nominal plant), driven through the paper's low demand (three reversals a second at most)
/// against the objective's 1 Hz reference load, with the sensor noise the estimator is tuned
/// for: its max |e| over the last 5 s. Cancelling the measured piston flow (`flow_feedforward`
/// = 1) removes the damping the piston's own displacement puts on the pressure, which is what
/// stops a stick-slip cycle on a light cylinder; a heavy one needs it to reject its load.
/// Measured on the commissioning campaign's #7 (2.3 kg, 1.3 % friction): 0.102 mm with ff = 1,
/// 0.016 mm with 0.5, 0.012 with 0 (docs/control.md, "Friction feedforward").
fn friction_trial_m(p: &Problem, k: &Knobs) -> f64 {
    use crate::control::{ControllerKind, ControllerSpec};
    use crate::load::LoadSpec;
    use crate::scenario::{Scenario, TimingSpec};
    let timing = TimingSpec { dt_s: p.dt_s, ..TimingSpec::default() };
    let s = Scenario {
        name: "friction-trial".into(),
        duration_s: FRICTION_TRIAL_S,
        plant: p.model,
        uncertainty: p.friction_corner,
        model: p.model,
        load: LoadSpec::Sine { amplitude_n: p.load_n, frequency_hz: 1.0 },
        controller: ControllerSpec {
            kind: ControllerKind::Ppc,
            design: DesignMode::Fixed,
            ppc: p.gains(k),
            ..ControllerSpec::default()
        },
        estimator: EstimatorTuning { delay_samples: timing.delay_samples, ..p.tuning(k) },
        timing,
        // The sensors' noise the estimator is tuned for: a cycle it excites counts.
        sensors: crate::sim::SensorNoise {
            position_noise_m: p.base.position_noise_m,
            pressure_noise_pa: p.base.pressure_noise_pa,
            ..crate::sim::SensorNoise::default()
        },
        ..Scenario::default()
    };
    match s.run(|_| {}) {
        Ok(m) if !m.diverged => m.steady_max_error_m,
        _ => f64::INFINITY,
    }
}

/// Faster Δ2 estimates tried on a pick whose friction trial misses the target: Δ2 is the
/// loop's integral action on the friction, which steps by twice its level at every reversal,
/// while the search tunes it for the load alone (σ_Δ2 ∝ k1², [`Problem::tuning`]). Up to 4×
/// the random walk, each proven as the pick was (the same motions and held loads) and kept if
/// it lowers the pick's sum of trial and predicted error. Campaign #184 (4.9 kg, 1.7 % friction,
/// a 287 Hz valve): 0.077 / 0.057 mm with the searched tuning, 0.071 / 0.052 mm with Δ2's
/// faster (high / low demand; docs/control.md, "The friction trial at the box's edge").
fn faster_friction_estimate(
    p: &mut Problem,
    (trial, k, v): (f64, Knobs, Verdict),
) -> (Knobs, Verdict) {
    if trial <= GOOD_ENOUGH_M {
        return (k, v);
    }
    let all: Vec<usize> = (0..p.corners.len()).collect();
    (p.moving_checked, p.loaded_checked) = (v.moving, v.loads);
    let mut best = (trial + v.objective_m, k, v);
    for factor in [2.0, 4.0] {
        let faster = Knobs { d2: k.d2 * factor, ..k };
        let fin = p.judge(&faster, &all, true);
        if !fin.feasible {
            break;
        }
        let sum = friction_trial_m(p, &faster) + fin.objective_m;
        if sum < best.0 {
            best = (sum, faster, fin);
        }
    }
    (best.1, best.2)
}

/// The search over one box from one surface filter: a coarse grid, a coordinate search from
/// its best points (`SurfaceFilter::descents` of them, more while the target is missed), the
/// proof on every corner.
fn search(p: &mut Problem, ff: f64, filter: SurfaceFilter) -> Option<(Knobs, Verdict)> {
    let guess = first_guess(&p.model, p.dt_s, ff, filter, p.template.valve_lead);
    // Start: a coarse grid of loop speeds around the first guess and of how far the estimator
    // trusts the valve model (lower gains are not always safer: the Δ estimates are integral
    // action, so both ends can fail).
    let mut starts: Vec<(Knobs, Verdict)> = Vec::new();
    for i in -6..=2 {
        let s = 2f64.powf(0.5 * f64::from(i));
        for pp in [1.0, 0.1, 0.01] {
            let k = Knobs { k1: guess.k1 * s, k2: guess.k2 * s, k3: guess.k3 * s, pp, ..guess };
            let v = p.judge(&k, &SEARCH_CORNERS, false);
            if v.feasible {
                starts.push((k, v));
            }
        }
    }
    starts.sort_by(|a, b| a.1.objective_m.total_cmp(&b.1.objective_m));
    let mut found: Option<(Knobs, Verdict)> = None;
    for (i, (k, v)) in starts.into_iter().take(filter.descents + filter.more_if_missed).enumerate()
    {
        if i >= filter.descents && found.is_some_and(|(_, f)| f.meets_target(p.loaded.len())) {
            break;
        }
        let (k, _) = descend(p, k, v);
        if let Some((k, fin)) = prove(p, k) {
            if found.is_none_or(|(_, f)| fin.better_than(&f)) {
                found = Some((k, fin));
            }
        }
    }
    found
}

/// Coordinate search: multiply one knob at a time, keep what lowers the objective.
fn descend(p: &mut Problem, mut best: Knobs, mut v: Verdict) -> (Knobs, Verdict) {
    let mut step = 1.5f64;
    for _round in 0..2 {
        let mut improved = true;
        let mut sweeps = 0;
        while improved && sweeps < 3 {
            improved = false;
            sweeps += 1;
            for knob in 0..11 {
                for dir in [step, 1.0 / step] {
                    let mut k = best;
                    match knob {
                        0 => (k.k1, k.k2, k.k3) = (k.k1 * dir, k.k2 * dir, k.k3 * dir),
                        1 => k.k1 *= dir,
                        2 => k.k2 *= dir,
                        3 => k.k3 *= dir,
                        4 => k.stiffness *= dir,
                        5 => k.d2 *= dir,
                        6 => k.d3 *= dir,
                        7 => k.pp *= dir,
                        8 => k.rate *= dir,
                        9 => k.lead *= dir,
                        _ => k.tau *= dir,
                    }
                    // Keep the cascade's loops apart: k3 ≥ 2 k2 ≥ 4 k1.
                    if k == best || k.k2 < 2.0 * k.k1 || k.k3 < 2.0 * k.k2 {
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
    (best, v)
}

/// The proof: every corner, every rho of the grid, the held loads and the motions. Backs off
/// (all loops together) if a corner the search skipped fails; then drops the heaviest held
/// load; without the motions when no gains hold them (the report says which). Leaves
/// `p.loaded_checked` and `p.moving_checked` at what the returned gains were proven at.
fn prove(p: &mut Problem, k0: Knobs) -> Option<(Knobs, Verdict)> {
    let all: Vec<usize> = (0..p.corners.len()).collect();
    for moving in [true, false] {
        p.moving_checked = moving;
        for loads in (0..=p.loaded.len()).rev() {
            p.loaded_checked = loads;
            let mut k = k0;
            for _ in 0..8 {
                let fin = p.judge(&k, &all, true);
                if fin.feasible {
                    return Some((k, fin));
                }
                (k.k1, k.k2, k.k3) = (k.k1 * 0.85, k.k2 * 0.85, k.k3 * 0.85);
            }
        }
    }
    None
}

/// The limits of the virtual controls from what the cylinder can do: the velocity demand β1 is
/// one it can stop from within 10 mm with half its force (and half the valve's no-load
/// velocity at most), the pressure demand β2 no further than where ḡ3's drop floor engages,
/// (1 − floor)(p_s − p_r): the inversion is exact wherever the demand can be (docs/control.md,
/// "Loads near the supply's force").
pub fn virtual_limits(model: &PlantParams, g: PpcGains) -> PpcGains {
    let brake_mps2 = 0.5 * model.ap_m2 * model.supply_drop_pa() / model.m_kg;
    let stop_mps = (2.0 * brake_mps2 * 0.010).sqrt();
    let valve_mps = 0.5 * model.velocity_gain_mps_per_v() * model.u_max_v();
    PpcGains {
        beta1_max_mps: stop_mps.min(valve_mps),
        beta2_max_fraction: 1.0 - g.valve_drop_floor_fraction,
        ..g
    }
}

fn report(
    p: &Problem,
    k: &Knobs,
    fin: &Verdict,
    box_fraction: f64,
    candidates: usize,
) -> DesignReport {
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
    let l0 = LinearLoop::assemble(&p.corners[0].1, &law, &p.model).responses();
    // Feedback-only −3 dB bandwidth, scanned up to Nyquist.
    let nyquist = 0.5 / p.dt_s;
    let mut bw = f64::NAN;
    let mut f = 0.1;
    while f < nyquist {
        if l0.feedback_at(f).norm() < std::f64::consts::FRAC_1_SQRT_2 {
            bw = f;
            break;
        }
        f *= 1.05;
    }
    let lw = LinearLoop::assemble(&p.corners[fin.worst].1, &law, &p.model);
    let (_, hf) = lw.response(1.0);
    let kappa = if fin.worst == 0 { MARGIN_NOMINAL } else { MARGIN_BOX };
    let raised = p.law(&estimator, k, rho_inf, kappa);
    let limiting = LinearLoop::assemble(&p.corners[fin.worst].1, &raised, &p.model).dominant_mode();
    let c = 4.0 * p.model.beta_e_pa / p.model.vt_m3;
    DesignReport {
        rate_hz: 1.0 / p.dt_s,
        delay_samples: tuning.delay_samples,
        gain_margin_nominal: nominal,
        gain_margin_box: worst.min(nominal),
        spectral_radius_max: fin.radius,
        box_fraction,
        held_load_fraction: match fin.loads {
            0 => 0.0,
            n => LOADED_POINTS[n - 1] * (1.0 - p.template.valve_drop_floor_fraction),
        },
        limiting_mode_hz: limiting.map_or(f64::NAN, |(_, hz)| hz),
        proven_moving_mps: if fin.moving { p.moving[0].0.v_mps } else { 0.0 },
        worst_corner: p.corners[fin.worst].0,
        position_bandwidth_hz: bw,
        load_compliance_1hz_m_per_n: hf.norm(),
        predicted_error_m: fin.objective_m,
        hydraulic_hz: p.model.hydraulic_natural_frequency_radps() / std::f64::consts::TAU,
        leakage_pole_hz: c * p.model.ctl_m3ps_pa / std::f64::consts::TAU,
        valve_hz: p.model.valve_natural_hz,
        candidates,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::linear_gain_margin;
    use crate::analysis::LoopSetup;

    #[test]
    fn held_gain_is_dt_for_a_pure_integrator_and_one_over_a_for_a_fast_lag() {
        assert_eq!(held_gain_s(0.0, 1e-3), 1e-3);
        assert!((held_gain_s(1e5, 1e-3) - 1e-5).abs() < 1e-12);
        let exact = (1.0 - (-4.0f64).exp()) / 4000.0;
        assert!((held_gain_s(4000.0, 1e-3) - exact).abs() < 1e-15);
    }

    #[test]
    fn the_papers_cylinder_gets_gains_that_hold_their_margins_at_1_2_and_4_khz() {
        let model = PlantParams::nominal();
        for rate_hz in [1000.0, 2000.0, 4000.0] {
            let dt = 1.0 / rate_hz;
            let d = design(&model, dt, &EstimatorTuning::default()).unwrap();
            let r = &d.report;
            assert_eq!(r.box_fraction, 1.0, "{rate_hz} Hz: {r:?}");
            assert!(r.gain_margin_nominal >= MARGIN_NOMINAL, "{rate_hz} Hz: {r:?}");
            assert!(r.gain_margin_box >= MARGIN_BOX, "{rate_hz} Hz: {r:?}");
            assert!(r.spectral_radius_max < 1.0);
            d.gains.validate().unwrap();
            // Checked again from scratch, at rho_inf, on the paper's uncertain plant and on a
            // corner the search did not use.
            let corners = uncertainty_corners(1.0);
            for (u, need) in [
                (Uncertainty::none(), MARGIN_NOMINAL),
                (Uncertainty::paper(), MARGIN_BOX),
                (corners[31], MARGIN_BOX),
            ] {
                let s = LoopSetup {
                    gains: d.gains,
                    tuning: d.estimator,
                    truth: model.with_uncertainty(&u),
                    model,
                    dt_s: dt,
                };
                let m = linear_gain_margin(&s, d.gains.rho.rho_inf);
                assert!(m >= need, "{rate_hz} Hz, {u:?}: margin {m}");
            }
        }
    }

    #[test]
    fn the_issues_cylinders_get_gains_over_the_whole_box() {
        let n = PlantParams::nominal();
        for (name, model) in [
            ("mass x3", PlantParams { m_kg: 3.0 * n.m_kg, ..n }),
            ("mass x10", PlantParams { m_kg: 10.0 * n.m_kg, ..n }),
            ("leakage /10", PlantParams { ctl_m3ps_pa: n.ctl_m3ps_pa / 10.0, ..n }),
            ("80 Hz valve", PlantParams { valve_natural_hz: Some(80.0), ..n }),
        ] {
            let d = design(&model, 1e-3, &EstimatorTuning::default()).unwrap();
            assert_eq!(d.report.box_fraction, 1.0, "{name}: {:?}", d.report);
            assert!(d.report.gain_margin_box >= MARGIN_BOX, "{name}: {:?}", d.report);
        }
        // A tight cylinder (leakage /100: a lightly damped 300 Hz resonance) holds the margins
        // over half the box at 1 kHz and over all of it at 2 kHz.
        let tight = PlantParams { ctl_m3ps_pa: n.ctl_m3ps_pa / 100.0, ..n };
        for (rate_hz, fraction) in [(1000.0, 0.5), (2000.0, 1.0)] {
            let d = design(&tight, 1.0 / rate_hz, &EstimatorTuning::default()).unwrap();
            assert!(d.report.box_fraction >= fraction, "{rate_hz} Hz: {:?}", d.report);
        }
    }

    #[test]
    fn a_tight_cylinder_behind_a_slower_valve_gets_the_whole_box_with_less_flow_feedforward() {
        // Campaign #189 (seed 1): 27.7 kg, C_tl × 0.016, 160 bar, a 92 Hz valve under a
        // 77–94 Hz resonance. With the paper's full cancellation no gains held more than a
        // quarter of the box.
        let n = PlantParams::nominal();
        let model = PlantParams {
            m_kg: 27.7,
            ctl_m3ps_pa: 0.0163 * n.ctl_m3ps_pa,
            ps_pa: 159.6e5,
            valve_natural_hz: Some(92.4),
            ..n
        };
        let d = design(&model, 1e-3, &EstimatorTuning::default()).unwrap();
        assert_eq!(d.report.box_fraction, 1.0, "{:?}", d.report);
        assert!(d.gains.flow_feedforward < 1.0, "{:?}", d.gains);
        // The paper's cylinder keeps eq. (13)'s full cancellation.
        let paper = design(&n, 1e-3, &EstimatorTuning::default()).unwrap();
        assert_eq!(paper.gains.flow_feedforward, 1.0);
    }

    #[test]
    fn virtual_control_limits_follow_what_the_cylinder_can_do() {
        let n = PlantParams::nominal();
        let light = virtual_limits(&n, PpcGains::default());
        let heavy = virtual_limits(&PlantParams { m_kg: 60.0, ..n }, PpcGains::default());
        // The heavy one stops from its limit within 10 mm with half its force, too.
        let brake = 0.5 * n.ap_m2 * n.supply_drop_pa() / 60.0;
        assert!((heavy.beta1_max_mps.powi(2) / (2.0 * brake) - 0.010).abs() < 1e-9);
        assert!(heavy.beta1_max_mps < light.beta1_max_mps);
        assert!((heavy.beta2_max_fraction - (1.0 - heavy.valve_drop_floor_fraction)).abs() < 1e-15);
    }

    /// The largest spectral radius over the proof's rho grid of `g` on `m` holding `held`.
    fn loaded_radius(m: &PlantParams, d: &Design, g: PpcGains, held: f64) -> f64 {
        let op = OperatingPoint::loaded(m, held);
        let est = Estimator::new(*m, d.estimator, 1e-3);
        let plant = DiscretePlant::at(m, m, 1e-3, &op);
        let r = d.gains.rho;
        [r.rho_inf, (r.rho_inf * r.rho0).sqrt(), r.rho0]
            .map(|rho| {
                let law = LinearLaw::at(&est, g, m, &d.estimator, rho, 1e-3, &op);
                LinearLoop::assemble(&plant, &law, m).spectral_radius()
            })
            .into_iter()
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_papers_cylinder_is_proven_holding_a_load_near_the_supply_force() {
        let m = PlantParams::nominal();
        let d = design(&m, 1e-3, &EstimatorTuning::default()).unwrap();
        let held = d.report.held_load_fraction;
        assert!((held - 0.76).abs() < 1e-12, "{:?}", d.report);
        assert!(loaded_radius(&m, &d, d.gains, held) < 1.0);
    }

    #[test]
    fn the_trial_picks_a_stronger_proof_only_near_the_best_trial() {
        let k = |ff: f64| first_guess(&PlantParams::nominal(), 1e-3, ff, SURFACE_FILTERS[0], 1.0);
        let v = |moving: bool, loads: usize| Verdict {
            feasible: true,
            objective_m: 1e-4,
            radius: 0.99,
            worst: 0,
            loads,
            moving,
        };
        let pick = |found: &[(f64, Knobs, Verdict)]| pick_by_trial(found).unwrap().0.ff;
        // Campaign #112: proven standing with a 0.060 mm trial, proven moving with a diverging
        // one and with 0.135 mm (2.25x): the standing one.
        let c112 = [
            (60e-6, k(1.0), v(false, 2)),
            (f64::INFINITY, k(0.5), v(true, 2)),
            (135e-6, k(0.0), v(true, 1)),
        ];
        assert_eq!(pick(&c112), 1.0);
        // Within 2x of the best trial, the stronger proof, then the smaller trial.
        let near = [
            (60e-6, k(1.0), v(false, 2)),
            (110e-6, k(0.5), v(true, 1)),
            (100e-6, k(0.0), v(true, 1)),
        ];
        assert_eq!(pick(&near), 0.0);
        // Under the error target every trial counts as near.
        let good = [(10e-6, k(1.0), v(true, 1)), (45e-6, k(0.5), v(true, 2))];
        assert_eq!(pick(&good), 0.5);
        // Campaign #150 at 1 kHz, all four proven moving with both loads: not the smallest
        // trial (ff 0, 0.043 mm, predicted 0.33 mm), the smallest sum of the two.
        let predicted = |objective_m: f64| Verdict { objective_m, ..v(true, 2) };
        let c150 = [
            (352.7e-6, k(1.0), predicted(172.3e-6)),
            (43.21e-6, k(0.5), predicted(211.1e-6)),
            (67.8e-6, Knobs { tau: 1.98, ..k(0.5) }, predicted(124.9e-6)),
            (43.19e-6, k(0.0), predicted(331.9e-6)),
        ];
        let picked = pick_by_trial(&c150).unwrap().0;
        assert_eq!((picked.ff, picked.tau), (0.5, 1.98));
    }

    #[test]
    fn a_heavy_cylinder_is_proven_at_the_load_it_can_hold_and_no_further() {
        let m = PlantParams { m_kg: 60.0, ..PlantParams::nominal() };
        // The paper's fast surface filters alone (the design before the slow ones).
        let mut p = Problem::new(&m, 1e-3, &EstimatorTuning::default(), 1.0, 1.0);
        let (k, v) = search(&mut p, 1.0, SURFACE_FILTERS[0]).unwrap();
        let fast = Design {
            gains: p.gains(&k),
            estimator: p.tuning(&k),
            report: report(&p, &k, &v, 1.0, p.candidates),
        };
        let held = fast.report.held_load_fraction;
        assert!(held > 0.0 && held < 0.76, "{:?}", fast.report);
        assert!(loaded_radius(&m, &fast, fast.gains, held) < 1.0);
        // The check bites: these gains, proven at p_L = 0, lose the heavier load.
        assert!(loaded_radius(&m, &fast, fast.gains, 0.76) >= 1.0);
        // With the slow filters searched too (their start descends to τ = 1.6 samples here),
        // the design holds it, and predicts less than half the error.
        let d = design(&m, 1e-3, &EstimatorTuning::default()).unwrap();
        assert!((d.report.held_load_fraction - 0.76).abs() < 1e-12, "{:?}", d.report);
        assert!(loaded_radius(&m, &d, d.gains, 0.76) < 1.0);
        assert!(d.report.predicted_error_m < 0.5 * fast.report.predicted_error_m);
    }

    /// Campaign cylinder #86 (seed 1): 52 kg, 71 bar, C_tl × 0.018, a 102 Hz valve.
    fn campaign_86() -> PlantParams {
        let n = PlantParams::nominal();
        PlantParams {
            m_kg: 52.13,
            ctl_m3ps_pa: n.ctl_m3ps_pa * 0.0183,
            ps_pa: 71.04e5,
            valve_natural_hz: Some(101.94),
            ..n
        }
    }

    #[test]
    fn a_heavy_tight_cylinder_behind_a_slow_valve_gets_a_lead_and_the_valve_stops_limiting() {
        // Campaign cylinder #86: 52 kg, 71 bar, C_tl x0.018, a 102 Hz valve, a 56 Hz resonance.
        // Without a lead its best gains sat on the box margin (1.5) with the limiting mode
        // between the resonance and the valve (the valve's and the sample's lag), and a
        // predicted 0.18 mm; the design now leads the valve 300/102 = 2.9 times faster.
        let m = campaign_86();
        let d = design(&m, 1e-3, &EstimatorTuning::default()).unwrap();
        let r = d.report;
        assert!((d.gains.valve_lead - 0.3 / (1e-3 * 101.94)).abs() < 1e-9, "{:?}", d.gains);
        // With the lead the box margin no longer binds and the mode that goes first is not
        // between the resonance and the valve any more.
        assert!(r.gain_margin_box > 1.6, "{r:?}");
        let resonance_hz = r.hydraulic_hz * (1.0 + r.worst_corner.beta_e).sqrt();
        let f = r.limiting_mode_hz;
        assert!(!(f > resonance_hz && f < 101.94), "{f} Hz, resonance {resonance_hz} Hz: {r:?}");
        assert!(r.predicted_error_m < 0.12e-3, "{r:?}");
    }

    #[test]
    fn the_gains_do_not_depend_on_how_many_threads_judge_the_candidates() {
        // Campaign cylinder #86 (the test above): a led design whose search meets failing
        // candidates, proof back-offs and both filter starts. One thread takes the sequential
        // path of `spread`, three race for the loops of each candidate.
        let m = campaign_86();
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| design_on_this_pool(&m, 1e-3, &EstimatorTuning::default()).unwrap())
        };
        let one = on(1);
        assert!(one.gains.valve_lead > 1.0, "{:?}", one.gains);
        assert_eq!(on(3), one);
    }
}
