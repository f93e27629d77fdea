//! A closed-loop scenario (plant, load, controller, reference, timing, sensors, initial state),
//! as read from a TOML file under `config/scenarios/`, and the paper's Section 4 cases.

use crate::can::{CanProtocol, Codec};
use crate::control::spec::Resolved;
use crate::control::{AnyController, ControllerKind, ControllerSpec};
use crate::estimator::{Estimator, EstimatorTuning};
use crate::load::{Load, LoadSpec};
use crate::params::{PlantParams, Uncertainty};
use crate::plant::{Plant, State};
use crate::reference::{Reference, ReferenceSpec, Waveform};
use crate::sim::{self, Metrics, SensorNoise, SignalPath, Timing, TraceRow};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Sample period and measurement delay.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimingSpec {
    pub dt_s: f64,
    pub delay_samples: u32,
}

impl Default for TimingSpec {
    fn default() -> Self {
        Self { dt_s: 1e-3, delay_samples: 1 }
    }
}

/// Initial plant state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialState {
    pub x1_m: f64,
    pub x2_mps: f64,
    pub x3_pa: f64,
}

impl Default for InitialState {
    /// The paper's x1(0) = 20 mm, x2(0) = 0, x3(0) = 0.
    fn default() -> Self {
        Self { x1_m: 0.02, x2_mps: 0.0, x3_pa: 0.0 }
    }
}

/// One closed-loop scenario. Every section is optional and defaults to the paper's nominal case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub duration_s: f64,
    /// The true plant (before `uncertainty` is applied).
    pub plant: PlantParams,
    /// Relative deviations of the true plant from `plant` (Section 4.2).
    pub uncertainty: Uncertainty,
    /// The nominal model the controller and estimator use.
    pub model: PlantParams,
    pub load: LoadSpec,
    pub controller: ControllerSpec,
    pub reference: ReferenceSpec,
    pub timing: TimingSpec,
    /// Sensor noise (quantisation is the CAN protocol's).
    pub sensors: SensorNoise,
    pub estimator: EstimatorTuning,
    pub initial: InitialState,
    /// CAN protocol whose quantisation the simulated bus applies.
    pub can: CanProtocol,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "unnamed".into(),
            duration_s: 20.0,
            plant: PlantParams::nominal(),
            uncertainty: Uncertainty::none(),
            model: PlantParams::nominal(),
            load: LoadSpec::None,
            controller: ControllerSpec::default(),
            reference: ReferenceSpec { blend_s: 0.0, ..ReferenceSpec::new(Waveform::PaperLow {}) },
            timing: TimingSpec::default(),
            sensors: SensorNoise::default(),
            estimator: EstimatorTuning::default(),
            initial: InitialState::default(),
            can: CanProtocol::default(),
        }
    }
}

/// Which demand of Section 4.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PaperDemand {
    Low,
    High,
}

/// Which plant of Section 4: 4.1 nominal, or 4.2 uncertain with F_L = 500 sin(2πt) N.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PaperPlant {
    Nominal,
    Uncertain,
}

impl PaperDemand {
    pub fn as_str(self) -> &'static str {
        match self {
            PaperDemand::Low => "low",
            PaperDemand::High => "high",
        }
    }
}

impl PaperPlant {
    pub fn as_str(self) -> &'static str {
        match self {
            PaperPlant::Nominal => "nominal",
            PaperPlant::Uncertain => "uncertain",
        }
    }
}

/// A scenario file failed to load or made no sense; the message names the file and field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl Scenario {
    /// One of the eight Section 4 cases, with this project's 1 kHz defaults.
    pub fn paper(kind: ControllerKind, demand: PaperDemand, plant: PaperPlant) -> Self {
        let waveform = match demand {
            PaperDemand::Low => Waveform::PaperLow {},
            PaperDemand::High => Waveform::PaperHigh {},
        };
        let (uncertainty, load) = match plant {
            PaperPlant::Nominal => (Uncertainty::none(), LoadSpec::None),
            PaperPlant::Uncertain => (Uncertainty::paper(), LoadSpec::paper()),
        };
        Self {
            name: format!("paper-{}-{}-{}", kind.as_str(), demand.as_str(), plant.as_str()),
            uncertainty,
            load,
            controller: ControllerSpec { kind, ..ControllerSpec::default() },
            reference: ReferenceSpec { blend_s: 0.0, ..ReferenceSpec::new(waveform) },
            ..Self::default()
        }
    }

    /// Read a scenario TOML file; relative profile paths are taken from the file's folder.
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|source| ScenarioError::Read { path: shown.clone(), source })?;
        let mut s: Scenario = toml::from_str(&text)
            .map_err(|e| ScenarioError::Parse { path: shown.clone(), message: e.to_string() })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        s.reference = s.reference.with_base_dir(dir);
        if let LoadSpec::File { path: p } = &s.load {
            if p.is_relative() {
                s.load = LoadSpec::File { path: dir.join(p) };
            }
        }
        s.validate().map_err(|m| ScenarioError::Parse { path: shown, message: m })?;
        Ok(s)
    }

    /// Check every section; the message names the bad field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(format!("duration_s must be positive, got {}", self.duration_s));
        }
        self.plant.validate().map_err(|e| format!("plant.{e}"))?;
        self.model.validate().map_err(|e| format!("model.{e}"))?;
        self.plant
            .with_uncertainty(&self.uncertainty)
            .validate()
            .map_err(|e| format!("uncertainty makes plant.{e}"))?;
        self.controller.ppc.validate().map_err(|e| format!("controller.ppc.{e}"))?;
        self.controller.pi.validate().map_err(|e| format!("controller.{e}"))?;
        let t = self.timing;
        if !(t.dt_s.is_finite() && t.dt_s > 0.0 && t.dt_s <= 0.1) {
            return Err(format!("timing.dt_s must be within (0, 0.1] s, got {}", t.dt_s));
        }
        if t.delay_samples > 1 {
            return Err(format!("timing.delay_samples must be 0 or 1, got {}", t.delay_samples));
        }
        for (name, v) in [
            ("sensors.position_noise_m", self.sensors.position_noise_m),
            ("sensors.pressure_noise_pa", self.sensors.pressure_noise_pa),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a non-negative number, got {v}"));
            }
        }
        self.can.validate().map_err(|e| format!("can: {e}"))?;
        Reference::new(&self.reference).map_err(|e| e.to_string())?;
        Load::from_spec(&self.load)?;
        Ok(())
    }

    /// Build the controller this scenario asks for, with its gains as written (see
    /// [`Scenario::loop_parts`] for `design = "auto"`).
    pub fn build_controller(&self) -> AnyController {
        self.controller.build(&self.model)
    }

    /// The controller section with its design done (`design = "auto"`) and the estimator's
    /// tuning for this scenario's timing.
    pub fn resolved(&self) -> Result<Resolved, String> {
        let tuning = EstimatorTuning { delay_samples: self.timing.delay_samples, ..self.estimator };
        self.controller.resolve(&self.model, self.timing.dt_s, &tuning)
    }

    /// Run it; `on_row` sees every sample.
    pub fn run(&self, on_row: impl FnMut(&TraceRow)) -> Result<Metrics, ScenarioError> {
        self.validate().map_err(ScenarioError::Invalid)?;
        let r = self.resolved().map_err(ScenarioError::Invalid)?;
        self.run_resolved(&r, on_row)
    }

    /// Run it with the controller already resolved ([`Scenario::resolved`] of this scenario or
    /// of one with the same model and timing: a design depends on nothing else).
    pub fn run_resolved(
        &self,
        r: &Resolved,
        on_row: impl FnMut(&TraceRow),
    ) -> Result<Metrics, ScenarioError> {
        self.validate().map_err(ScenarioError::Invalid)?;
        let truth = self.plant.with_uncertainty(&self.uncertainty);
        let load = Load::from_spec(&self.load).map_err(ScenarioError::Invalid)?;
        let i = self.initial;
        let mut plant = Plant::new(truth, load, State::new(i.x1_m, i.x2_mps, i.x3_pa));
        let mut controller = r.spec.build(&self.model);
        let mut estimator = Estimator::new(self.model, r.estimator, self.timing.dt_s);
        let codec =
            Codec::new(self.can).map_err(|e| ScenarioError::Invalid(format!("can: {e}")))?;
        let mut signals = SignalPath::new(codec, self.sensors);
        let mut reference =
            Reference::new(&self.reference).map_err(|e| ScenarioError::Invalid(e.to_string()))?;
        reference.start(i.x1_m, 0.0);
        let timing = Timing { dt_s: self.timing.dt_s, delay_samples: self.timing.delay_samples };
        Ok(sim::run(
            &mut plant,
            &mut controller,
            &mut estimator,
            &mut signals,
            timing,
            self.duration_s,
            |t| reference.sample(t),
            on_row,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_paper_nominal_low_case() {
        let s: Scenario = toml::from_str("").unwrap();
        assert_eq!(s.reference.waveform, Waveform::PaperLow {});
        assert_eq!(s.initial.x1_m, 0.02);
        s.validate().unwrap();
    }

    #[test]
    fn unknown_field_is_named() {
        let e = toml::from_str::<Scenario>("[plant]\nbeta = 3\n").unwrap_err().to_string();
        assert!(e.contains("beta"), "{e}");
        let e =
            toml::from_str::<Scenario>("[controller]\nkind = \"lqr\"\n").unwrap_err().to_string();
        assert!(e.contains("lqr"), "{e}");
    }

    #[test]
    fn invalid_values_are_named() {
        let s: Scenario = toml::from_str("[timing]\ndt_s = -1.0\n").unwrap();
        assert!(s.validate().unwrap_err().contains("timing.dt_s"));
        let s: Scenario = toml::from_str("[controller.ppc]\nk2 = 0.0\n").unwrap();
        assert!(s.validate().unwrap_err().contains("controller.ppc.gains.k2"));
        let s: Scenario = toml::from_str("[plant]\nm_kg = -1.0\n").unwrap();
        assert!(s.validate().unwrap_err().contains("plant.m_kg"));
    }
}
