//! The offline simulator's results: the paper's Section 4 case table (run in parallel), the
//! per-run metrics record (one JSON object a line) and the trace CSV.
//!
//! Everything here is off the hot path: it allocates freely.

use crate::control::design::DesignMode;
use crate::control::{ControllerKind, PpcGains};
use crate::scenario::{PaperDemand, PaperPlant, Scenario, ScenarioError};
use crate::sim::{Metrics, TraceRow, STEADY_WINDOW_S};
use serde::Serialize;
use std::fmt::Write as _;
use std::io::Write;

/// Which PPC gain set the paper cases run with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum GainSet {
    /// `PpcGains::SAMPLED_1KHZ`: this project's redesign for the 1 kHz, one-sample-late loop.
    #[default]
    Sampled,
    /// `PpcGains::PAPER`: the paper's continuous-time gains (k2 = 1200, k3 = 6000, γ = 1).
    Paper,
    /// `design = "auto"`: gains and estimator tuning designed from the nominal model
    /// (src/control/design.rs), as a rig's commissioning would; the PI cases are unchanged.
    Auto,
}

impl GainSet {
    pub fn as_str(self) -> &'static str {
        match self {
            GainSet::Sampled => "sampled",
            GainSet::Paper => "paper",
            GainSet::Auto => "auto",
        }
    }

    /// Set this gain set into a paper case's scenario.
    fn apply(self, s: &mut Scenario) {
        match self {
            GainSet::Sampled => s.controller.ppc = PpcGains::SAMPLED_1KHZ,
            GainSet::Paper => s.controller.ppc = PpcGains::PAPER,
            GainSet::Auto if s.controller.kind == ControllerKind::Ppc => {
                s.controller.design = DesignMode::Auto
            }
            GainSet::Auto => {}
        }
    }
}

/// One of the eight Section 4 cases.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PaperCase {
    pub controller: ControllerKind,
    pub demand: PaperDemand,
    pub plant: PaperPlant,
}

impl PaperCase {
    /// All eight, in table order: plant, then demand, then PPC before PI.
    pub fn all() -> Vec<PaperCase> {
        let mut v = Vec::with_capacity(8);
        for plant in [PaperPlant::Nominal, PaperPlant::Uncertain] {
            for demand in [PaperDemand::Low, PaperDemand::High] {
                for controller in [ControllerKind::Ppc, ControllerKind::Pi] {
                    v.push(PaperCase { controller, demand, plant });
                }
            }
        }
        v
    }

    /// The steady tracking error Δx1 the paper reports for this case (m), Section 4.1/4.2.
    pub fn paper_steady_error_m(&self) -> f64 {
        use ControllerKind::*;
        use PaperDemand::*;
        use PaperPlant::*;
        let mm = match (self.controller, self.plant, self.demand) {
            (Ppc, Nominal, Low) => 0.01,
            (Ppc, Nominal, High) => 0.05,
            (Ppc, Uncertain, _) => 2.0,
            (Pi, Nominal, Low) => 0.5,
            (Pi, Nominal, High) => 2.0,
            (Pi, Uncertain, _) => 5.0,
        };
        mm * 1e-3
    }

    /// The paper's figure showing this case (Figures 3–10).
    pub fn paper_figure(&self) -> u32 {
        let base = match self.plant {
            PaperPlant::Nominal => 3,
            PaperPlant::Uncertain => 7,
        };
        let d = match self.demand {
            PaperDemand::Low => 0,
            PaperDemand::High => 2,
        };
        let c = match self.controller {
            ControllerKind::Pi => 0,
            ControllerKind::Ppc => 1,
        };
        base + d + c
    }

    /// The scenario: `Scenario::paper` with the chosen PPC gains and duration.
    pub fn scenario(&self, gains: GainSet, duration_s: f64) -> Scenario {
        let mut s = Scenario::paper(self.controller, self.demand, self.plant);
        gains.apply(&mut s);
        s.duration_s = duration_s;
        s
    }

    /// `paper-ppc-low-nominal` etc., the name of the scenario and of its shipped file.
    pub fn name(&self) -> String {
        format!(
            "paper-{}-{}-{}",
            self.controller.as_str(),
            self.demand.as_str(),
            self.plant.as_str()
        )
    }
}

/// Metrics of one run, as printed with `--json` (one object a line). SI units; a diverged run
/// has `null` errors (JSON has no infinity).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Record {
    pub scenario: String,
    pub controller: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub demand: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant: Option<&'static str>,
    /// PPC gain set of a paper case ("sampled" | "paper").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gains: Option<&'static str>,
    pub steady_max_error_m: Option<f64>,
    pub rms_error_m: Option<f64>,
    pub max_abs_u: f64,
    pub saturated_fraction: f64,
    pub envelope_violations: u64,
    pub duration_s: f64,
    pub steady_window_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_steady_error_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_figure: Option<u32>,
    pub diverged: bool,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl Record {
    /// The record of any scenario run.
    pub fn new(scenario: &Scenario, m: &Metrics) -> Self {
        Self {
            scenario: scenario.name.clone(),
            controller: scenario.controller.kind.as_str(),
            demand: None,
            plant: None,
            gains: None,
            steady_max_error_m: finite(m.steady_max_error_m),
            rms_error_m: finite(m.rms_error_m),
            max_abs_u: m.max_abs_u_v,
            saturated_fraction: m.saturated_fraction,
            envelope_violations: m.envelope_violations,
            duration_s: m.duration_s,
            steady_window_s: STEADY_WINDOW_S.min(scenario.duration_s),
            paper_steady_error_m: None,
            paper_figure: None,
            diverged: m.diverged,
        }
    }

    /// The record of a paper case, with the paper's figure for comparison.
    pub fn paper(case: &PaperCase, gains: GainSet, scenario: &Scenario, m: &Metrics) -> Self {
        Self {
            demand: Some(case.demand.as_str()),
            plant: Some(case.plant.as_str()),
            gains: Some(gains.as_str()),
            paper_steady_error_m: Some(case.paper_steady_error_m()),
            paper_figure: Some(case.paper_figure()),
            ..Self::new(scenario, m)
        }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a Record always serialises")
    }
}

/// A finished paper case: metrics, and the trace when it was asked for.
#[derive(Clone, Debug)]
pub struct CaseOutcome {
    pub case: PaperCase,
    pub scenario: Scenario,
    pub metrics: Metrics,
    pub trace: Option<Vec<TraceRow>>,
}

impl CaseOutcome {
    pub fn record(&self, gains: GainSet) -> Record {
        Record::paper(&self.case, gains, &self.scenario, &self.metrics)
    }
}

/// Run `scenario`, keeping every trace row when `keep_trace`.
pub fn run_scenario(
    scenario: &Scenario,
    keep_trace: bool,
) -> Result<(Metrics, Option<Vec<TraceRow>>), ScenarioError> {
    if keep_trace {
        let n = (scenario.duration_s / scenario.timing.dt_s).round() as usize;
        let mut rows = Vec::with_capacity(n);
        let m = scenario.run(|r| rows.push(*r))?;
        Ok((m, Some(rows)))
    } else {
        Ok((scenario.run(|_| {})?, None))
    }
}

/// Run the cases on up to `threads` threads (std::thread::scope), results in input order.
/// `after` runs on the worker thread with each outcome (e.g. to write its plot), so the slow
/// part is parallel too; its error is returned with the case's.
pub fn run_parallel<E: Send>(
    cases: &[PaperCase],
    gains: GainSet,
    duration_s: f64,
    keep_trace: bool,
    threads: usize,
    after: impl Fn(&CaseOutcome) -> Result<(), E> + Sync,
) -> Vec<Result<CaseOutcome, CaseError<E>>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let threads = threads.clamp(1, cases.len().max(1));
    let mut out: Vec<(usize, Result<CaseOutcome, CaseError<E>>)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(case) = cases.get(i) else { break };
                        let scenario = case.scenario(gains, duration_s);
                        let r = run_scenario(&scenario, keep_trace)
                            .map_err(CaseError::Scenario)
                            .and_then(|(metrics, trace)| {
                                let o = CaseOutcome { case: *case, scenario, metrics, trace };
                                after(&o).map_err(CaseError::After)?;
                                Ok(o)
                            });
                        done.push((i, r));
                    }
                    done
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().expect("simulation thread panicked")).collect()
    });
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, r)| r).collect()
}

/// Why a paper case failed.
#[derive(Debug, thiserror::Error)]
pub enum CaseError<E> {
    #[error(transparent)]
    Scenario(ScenarioError),
    #[error("{0}")]
    After(E),
}

fn mm(v: f64) -> String {
    if v.is_finite() {
        format!("{:.4}", v * 1e3)
    } else {
        "diverged".into()
    }
}

/// The paper comparison table, one row per case, side by side with the paper's Δx1.
pub fn paper_table(outcomes: &[CaseOutcome], gains: GainSet) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Section 4 cases, PPC gains: {} | steady = max |e| over the last {} s",
        gains.as_str(),
        STEADY_WINDOW_S
    );
    let _ = writeln!(
        s,
        "{:<4} {:<6} {:<9} {:>12} {:>10} {:>10} {:>10} {:>7} {:>9} {:>5}",
        "ctrl",
        "demand",
        "plant",
        "steady(mm)",
        "paper(mm)",
        "rms(mm)",
        "max|u|(V)",
        "sat%",
        "env.viol",
        "fig"
    );
    for o in outcomes {
        let m = &o.metrics;
        let _ = writeln!(
            s,
            "{:<4} {:<6} {:<9} {:>12} {:>10} {:>10} {:>10.1} {:>7.2} {:>9} {:>5}",
            o.case.controller.as_str(),
            o.case.demand.as_str(),
            o.case.plant.as_str(),
            if m.diverged { format!("div@{:.1}s", m.duration_s) } else { mm(m.steady_max_error_m) },
            format!("{}", o.case.paper_steady_error_m() * 1e3),
            mm(m.rms_error_m),
            m.max_abs_u_v,
            100.0 * m.saturated_fraction,
            m.envelope_violations,
            o.case.paper_figure(),
        );
    }
    s
}

/// The metrics of one scenario run as human-readable lines.
pub fn metrics_text(scenario: &Scenario, m: &Metrics) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "scenario            {}", scenario.name);
    let _ = writeln!(s, "controller          {}", scenario.controller.kind.as_str());
    let _ = writeln!(
        s,
        "duration            {} s{}",
        m.duration_s,
        if m.diverged { " (DIVERGED, stopped)" } else { "" }
    );
    let _ = writeln!(
        s,
        "steady max |e|      {} mm (last {} s)",
        mm(m.steady_max_error_m),
        STEADY_WINDOW_S.min(scenario.duration_s)
    );
    let _ = writeln!(s, "rms error           {} mm", mm(m.rms_error_m));
    let _ = writeln!(s, "max |u|             {:.2} V", m.max_abs_u_v);
    let _ = writeln!(s, "saturated           {:.2} %", 100.0 * m.saturated_fraction);
    let _ = writeln!(s, "envelope violations {}", m.envelope_violations);
    s
}

/// The CSV header of a trace.
pub const CSV_HEADER: [&str; 8] = ["t", "yd", "x1", "x2", "x3", "u", "e", "rho"];

/// Write a trace as CSV, columns `t,yd,x1,x2,x3,u,e,rho` in SI units (s, m, m, m/s, Pa, V, m, –).
pub fn write_csv<W: Write>(out: W, rows: &[TraceRow]) -> Result<(), csv::Error> {
    let mut w = csv::Writer::from_writer(out);
    w.write_record(CSV_HEADER)?;
    for r in rows {
        w.serialize((r.t_s, r.yd_m, r.x1_m, r.x2_mps, r.x3_pa, r.u_v, r.e_m, r.rho))?;
    }
    w.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_figures_cover_3_to_10_once() {
        let mut figs: Vec<u32> = PaperCase::all().iter().map(|c| c.paper_figure()).collect();
        figs.sort();
        assert_eq!(figs, (3..=10).collect::<Vec<_>>());
        // Figure 3 is PI, low demand, nominal; Figure 10 PPC, high, uncertain.
        let c = PaperCase {
            controller: ControllerKind::Pi,
            demand: PaperDemand::Low,
            plant: PaperPlant::Nominal,
        };
        assert_eq!(c.paper_figure(), 3);
        let c = PaperCase {
            controller: ControllerKind::Ppc,
            demand: PaperDemand::High,
            plant: PaperPlant::Uncertain,
        };
        assert_eq!(c.paper_figure(), 10);
    }

    #[test]
    fn diverged_metrics_serialise_as_null_not_invalid_json() {
        let s = Scenario::default();
        let m = Metrics {
            steady_max_error_m: f64::INFINITY,
            rms_error_m: f64::INFINITY,
            diverged: true,
            ..Default::default()
        };
        let j: serde_json::Value = serde_json::from_str(&Record::new(&s, &m).to_json()).unwrap();
        assert!(j["steady_max_error_m"].is_null());
        assert_eq!(j["diverged"], true);
    }

    #[test]
    fn csv_has_header_and_one_line_per_row() {
        let rows = vec![TraceRow { t_s: 0.001, yd_m: 0.02, rho: 0.95, ..Default::default() }; 3];
        let mut buf = Vec::new();
        write_csv(&mut buf, &rows).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t,yd,x1,x2,x3,u,e,rho");
        assert_eq!(lines.len(), 4);
        let f: Vec<f64> = lines[1].split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!(f, vec![0.001, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.95]);
    }
}
