//! The robustness campaign of issue 9 (`ehs-sim campaign`): cylinders drawn from an envelope,
//! gains designed from each nominal model (`design = "auto"`), both paper demands run on the
//! two-chamber plant with the paper's uncertainty on top, and the distribution of the results.
//!
//! Off the hot path: it allocates freely and uses every core it is given.

use crate::control::design::DesignMode;
use crate::control::ControllerKind;
use crate::load::LoadSpec;
use crate::params::{PlantParams, Uncertainty, BAR};
use crate::scenario::{PaperDemand, PaperPlant, Scenario};
use crate::sim::Metrics;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// One drawn cylinder: what was drawn (for the operator) and the scenario parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cylinder {
    pub index: usize,
    pub m_kg: f64,
    /// C_tl relative to the paper's.
    pub leakage_factor: f64,
    pub ps_bar: f64,
    /// `None`: the ideal valve.
    pub valve_hz: Option<f64>,
    /// Amplitude of the 1 Hz load as a fraction of A_p (p_s − p_r).
    pub load_fraction: f64,
    /// Coulomb friction as a fraction of A_p (p_s − p_r).
    pub friction_fraction: f64,
}

impl Cylinder {
    /// Draw cylinder `index` from the envelope: moving mass 1.7–60 kg and C_tl × 0.01–1
    /// (log-uniform), p_s 70–210 bar, servo valve 80–400 Hz (log-uniform) or ideal (one in
    /// four), a 1 Hz load up to 60 % of A_p (p_s − p_r), Coulomb friction up to 2 % of it.
    pub fn draw(rng: &mut SmallRng, index: usize) -> Self {
        let log_uniform = |rng: &mut SmallRng, lo: f64, hi: f64| {
            (lo.ln() + rng.random::<f64>() * (hi / lo).ln()).exp()
        };
        Self {
            index,
            m_kg: log_uniform(rng, 1.7, 60.0),
            leakage_factor: log_uniform(rng, 0.01, 1.0),
            ps_bar: 70.0 + 140.0 * rng.random::<f64>(),
            valve_hz: (rng.random::<f64>() >= 0.25).then(|| log_uniform(rng, 80.0, 400.0)),
            load_fraction: 0.6 * rng.random::<f64>(),
            friction_fraction: 0.02 * rng.random::<f64>(),
        }
    }

    /// The nominal model: the paper's cylinder with the drawn values.
    pub fn model(&self) -> PlantParams {
        let n = PlantParams::nominal();
        let p = PlantParams {
            m_kg: self.m_kg,
            ctl_m3ps_pa: n.ctl_m3ps_pa * self.leakage_factor,
            ps_pa: self.ps_bar * BAR,
            valve_natural_hz: self.valve_hz,
            ..n
        };
        PlantParams { coulomb_n: self.friction_fraction * self.force_n(&p), ..p }
    }

    fn force_n(&self, p: &PlantParams) -> f64 {
        p.ap_m2 * p.supply_drop_pa()
    }

    /// The scenario of one paper demand: the drawn cylinder as model, the paper's uncertainty
    /// on the true plant, the drawn load, sensor noise 0.2 µm / 2 kPa, gains designed for a
    /// loop of `rate_hz` (the measurement one sample late, as in the daemon).
    pub fn scenario(&self, demand: PaperDemand, duration_s: f64, rate_hz: f64) -> Scenario {
        let model = self.model();
        let mut s = Scenario::paper(ControllerKind::Ppc, demand, PaperPlant::Uncertain);
        s.name = format!("campaign-{}-{}", self.index, demand.as_str());
        s.duration_s = duration_s;
        s.timing.dt_s = 1.0 / rate_hz;
        s.plant = model;
        s.model = model;
        s.uncertainty = Uncertainty::paper();
        s.load = LoadSpec::Sine {
            amplitude_n: self.load_fraction * self.force_n(&model),
            frequency_hz: 1.0,
        };
        s.controller.design = DesignMode::Auto;
        s.sensors.position_noise_m = 0.2e-6;
        s.sensors.pressure_noise_pa = 2e3;
        s
    }
}

/// A campaign scenario as a file `ehs-sim run --scenario` reruns: without `[controller.ppc]`,
/// whose keys would all count as written and override the design.
pub fn scenario_toml(s: &Scenario) -> Result<String, String> {
    let mut t = toml::Table::try_from(s).map_err(|e| e.to_string())?;
    if let Some(toml::Value::Table(c)) = t.get_mut("controller") {
        c.remove("ppc");
    }
    toml::to_string(&t).map_err(|e| e.to_string())
}

/// One run of the campaign.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Run {
    pub cylinder: Cylinder,
    pub demand: &'static str,
    /// max |e| over the last 5 s (m); `None` if it diverged or could not be designed.
    pub steady_max_error_m: Option<f64>,
    pub diverged: bool,
    pub envelope_violations: u64,
    pub saturated_fraction: f64,
    /// Why the run could not start (no gains found), if so.
    pub error: Option<String>,
}

impl Run {
    fn of(c: &Cylinder, demand: PaperDemand, r: Result<Metrics, String>) -> Self {
        let (m, error) = match r {
            Ok(m) => (m, None),
            Err(e) => (Metrics { diverged: true, ..Metrics::default() }, Some(e)),
        };
        Self {
            cylinder: c.clone(),
            demand: demand.as_str(),
            steady_max_error_m: (!m.diverged).then_some(m.steady_max_error_m),
            diverged: m.diverged,
            envelope_violations: m.envelope_violations,
            saturated_fraction: m.saturated_fraction,
            error,
        }
    }
}

/// The first `plants` cylinders a campaign with `seed` draws (cylinder `i` is the same in
/// every campaign of that seed with more than `i` plants).
pub fn cylinders(plants: usize, seed: u64) -> Vec<Cylinder> {
    let mut rng = SmallRng::seed_from_u64(seed);
    (0..plants).map(|i| Cylinder::draw(&mut rng, i)).collect()
}

/// Draw `plants` cylinders from `seed` and run both demands of each with a `rate_hz` loop on
/// `threads` threads. The cylinders and their designs share one pool: a design's candidates are
/// judged on whichever threads are idle (the last cylinders' designs on all of them), and no
/// design starts a pool of its own beside the campaign's (`design::design`).
pub fn run(plants: usize, seed: u64, duration_s: f64, rate_hz: f64, threads: usize) -> Vec<Run> {
    use rayon::prelude::*;
    let cylinders = cylinders(plants, seed);
    let each = |c: &Cylinder| {
        // One design per cylinder: it depends on the model, not the demand.
        let designed = c.scenario(PaperDemand::Low, duration_s, rate_hz).resolved();
        [PaperDemand::Low, PaperDemand::High].map(|d| {
            let r = designed.as_ref().map_err(String::clone).and_then(|r| {
                let s = c.scenario(d, duration_s, rate_hz);
                s.run_resolved(r, |_| {}).map_err(|e| e.to_string())
            });
            Run::of(c, d, r)
        })
    };
    let all =
        |cylinders: &[Cylinder]| -> Vec<Run> { cylinders.par_iter().flat_map_iter(each).collect() };
    let mut runs = match rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build() {
        Ok(pool) => pool.install(|| all(&cylinders)),
        Err(_) => all(&cylinders),
    };
    runs.sort_by(|a, b| (a.cylinder.index, a.demand).cmp(&(b.cylinder.index, b.demand)));
    runs
}

/// The distribution of a campaign.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub runs: usize,
    pub p50_steady_error_m: f64,
    pub p95_steady_error_m: f64,
    /// Over the runs that did not diverge.
    pub max_steady_error_m: f64,
    pub divergences: usize,
    /// Runs with at least one envelope violation.
    pub runs_with_envelope_violations: usize,
    pub mean_saturated_fraction: f64,
    pub max_saturated_fraction: f64,
}

impl Summary {
    pub fn of(runs: &[Run]) -> Self {
        let mut e: Vec<f64> = runs.iter().filter_map(|r| r.steady_max_error_m).collect();
        e.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if e.is_empty() {
                f64::NAN
            } else {
                e[((p * (e.len() - 1) as f64).round() as usize).min(e.len() - 1)]
            }
        };
        let n = runs.len().max(1) as f64;
        Self {
            runs: runs.len(),
            p50_steady_error_m: q(0.5),
            p95_steady_error_m: q(0.95),
            max_steady_error_m: e.last().copied().unwrap_or(f64::NAN),
            divergences: runs.iter().filter(|r| r.diverged).count(),
            runs_with_envelope_violations: runs
                .iter()
                .filter(|r| r.envelope_violations > 0)
                .count(),
            mean_saturated_fraction: runs.iter().map(|r| r.saturated_fraction).sum::<f64>() / n,
            max_saturated_fraction: runs.iter().map(|r| r.saturated_fraction).fold(0.0, f64::max),
        }
    }
}

/// The targets for the steady max error: p95 and maximum (m).
pub const TARGETS_M: [f64; 2] = [0.05e-3, 0.1e-3];

/// The distribution of the steady errors as a PNG, one line per demand
/// ([`crate::plot::error_distribution`]), each labelled with its p95, maximum and divergences.
pub fn plot(runs: &[Run], seed: u64, path: &std::path::Path) -> Result<(), crate::plot::PlotError> {
    let by_demand = |d: &str| -> (Vec<Option<f64>>, String) {
        let set: Vec<Run> = runs.iter().filter(|r| r.demand == d).cloned().collect();
        let s = Summary::of(&set);
        let label = format!(
            "{d} demand: p95 {:.3} mm, max {:.3} mm, {} of {} diverged",
            s.p95_steady_error_m * 1e3,
            s.max_steady_error_m * 1e3,
            s.divergences,
            s.runs
        );
        (set.iter().map(|r| r.steady_max_error_m).collect(), label)
    };
    let (low, low_label) = by_demand("low");
    let (high, high_label) = by_demand("high");
    let sets = [
        crate::plot::ErrorSet { label: &low_label, errors_m: &low },
        crate::plot::ErrorSet { label: &high_label, errors_m: &high },
    ];
    let title = format!(
        "Robustness campaign: {} cylinders (seed {seed}), design = \"auto\"; targets p95 0.05 mm, max 0.1 mm",
        runs.len() / 2
    );
    crate::plot::error_distribution(path, &title, &sets, &TARGETS_M)
}

/// The `n` worst runs: diverged first, then by steady error.
pub fn worst(runs: &[Run], n: usize) -> Vec<&Run> {
    let mut v: Vec<&Run> = runs.iter().collect();
    v.sort_by(|a, b| {
        let key = |r: &Run| r.steady_max_error_m.unwrap_or(f64::INFINITY);
        key(b).total_cmp(&key(a))
    });
    v.truncate(n);
    v
}

/// The text report: the distribution and the worst runs with their parameters.
pub fn text(runs: &[Run], worst_n: usize) -> String {
    use std::fmt::Write as _;
    let s = Summary::of(runs);
    let mut out = String::new();
    let mm = |v: f64| v * 1e3;
    let _ = writeln!(
        out,
        "{} runs ({} cylinders x 2 demands)\nsteady max error: p50 {:.4} mm, p95 {:.4} mm, max {:.4} mm\n\
         divergences: {}\nruns with envelope violations: {}\ntime saturated: mean {:.4}, max {:.4}",
        s.runs,
        s.runs / 2,
        mm(s.p50_steady_error_m),
        mm(s.p95_steady_error_m),
        mm(s.max_steady_error_m),
        s.divergences,
        s.runs_with_envelope_violations,
        s.mean_saturated_fraction,
        s.max_saturated_fraction
    );
    let _ = writeln!(out, "worst runs:");
    for r in worst(runs, worst_n) {
        let c = &r.cylinder;
        let e = r.steady_max_error_m.map_or("diverged".into(), |e| format!("{:.4} mm", mm(e)));
        let _ = writeln!(
            out,
            "  #{:<4} {:4} {e:>12}  viol {:<5} sat {:.3}  m {:.1} kg, C_tl x{:.3}, p_s {:.0} bar, valve {}, load {:.0} %, friction {:.2} %{}",
            c.index,
            r.demand,
            r.envelope_violations,
            r.saturated_fraction,
            c.m_kg,
            c.leakage_factor,
            c.ps_bar,
            c.valve_hz.map_or("ideal".into(), |f| format!("{f:.0} Hz")),
            100.0 * c.load_fraction,
            100.0 * c.friction_fraction,
            r.error.as_ref().map_or(String::new(), |e| format!(" ({e})"))
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_stay_in_the_envelope_and_repeat_with_the_seed() {
        let mut a = SmallRng::seed_from_u64(7);
        let mut b = SmallRng::seed_from_u64(7);
        for i in 0..500 {
            let c = Cylinder::draw(&mut a, i);
            assert_eq!(c, Cylinder::draw(&mut b, i));
            assert!((1.7..=60.0).contains(&c.m_kg));
            assert!((0.01..=1.0).contains(&c.leakage_factor));
            assert!((70.0..=210.0).contains(&c.ps_bar));
            assert!(c.valve_hz.is_none_or(|f| (80.0..=400.0).contains(&f)));
            assert!((0.0..=0.6).contains(&c.load_fraction));
            assert!((0.0..=0.02).contains(&c.friction_fraction));
            c.model().validate().unwrap();
        }
    }

    #[test]
    fn a_written_scenario_reads_back_as_the_same_run() {
        let c = Cylinder::draw(&mut SmallRng::seed_from_u64(3), 0);
        let s = c.scenario(PaperDemand::Low, 1.0, 1000.0);
        let back: Scenario = toml::from_str(&scenario_toml(&s).unwrap()).unwrap();
        assert_eq!(back.resolved().unwrap(), s.resolved().unwrap());
        assert_eq!((back.plant, back.model, back.load), (s.plant, s.model, s.load));
    }

    #[test]
    fn quantiles_and_worst_runs() {
        let c = Cylinder::draw(&mut SmallRng::seed_from_u64(1), 0);
        let run = |e: Option<f64>| Run {
            cylinder: c.clone(),
            demand: "low",
            steady_max_error_m: e,
            diverged: e.is_none(),
            envelope_violations: 0,
            saturated_fraction: 0.0,
            error: None,
        };
        let mut runs: Vec<Run> = (1..=100).map(|i| run(Some(f64::from(i) * 1e-6))).collect();
        runs.push(run(None));
        let s = Summary::of(&runs);
        assert_eq!(s.divergences, 1);
        assert!((s.p50_steady_error_m - 51e-6).abs() < 1e-12, "{s:?}");
        assert!((s.p95_steady_error_m - 95e-6).abs() < 1e-12, "{s:?}");
        assert!((s.max_steady_error_m - 100e-6).abs() < 1e-12, "{s:?}");
        let w = worst(&runs, 2);
        assert!(w[0].diverged && w[1].steady_max_error_m == runs[99].steady_max_error_m);
    }
}
