//! The `[controller]` section shared by scenario files and the daemon's config: which controller
//! runs, where its PPC gains come from (`design`), the gains of both, and the one place a
//! controller is built from it.

use serde::{Deserialize, Serialize};

use super::design::{self, Design, DesignMode, DesignReport};
use super::{AnyController, ControllerKind, Pi, PiGains, PpcDsc, PpcGains};
use crate::estimator::EstimatorTuning;
use crate::params::PlantParams;

/// The controller section: which one runs, and the gains of both.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "RawSpec")]
pub struct ControllerSpec {
    pub kind: ControllerKind,
    /// `"fixed"` (the default: `ppc` as written) or `"auto"` (designed, see
    /// [`ControllerSpec::resolve`]).
    pub design: DesignMode,
    /// The PPC gains: the keys written in `[controller.ppc]` over `PpcGains::default()`.
    pub ppc: PpcGains,
    pub pi: PiGains,
    /// The keys `[controller.ppc]` set explicitly: with `design = "auto"` they override the
    /// designed values.
    #[serde(skip)]
    pub ppc_keys: toml::Table,
}

/// The section as written; `ppc` is kept as a table so that the keys it sets are known.
#[derive(Deserialize)]
#[serde(default, deny_unknown_fields)]
struct RawSpec {
    kind: ControllerKind,
    design: DesignMode,
    ppc: toml::Table,
    pi: PiGains,
}

impl Default for RawSpec {
    fn default() -> Self {
        let s = ControllerSpec::default();
        Self { kind: s.kind, design: s.design, ppc: toml::Table::new(), pi: s.pi }
    }
}

impl TryFrom<RawSpec> for ControllerSpec {
    type Error = String;
    fn try_from(r: RawSpec) -> Result<Self, String> {
        let ppc = overlay(&PpcGains::default(), r.ppc.clone(), "controller.ppc")?;
        Ok(Self { kind: r.kind, design: r.design, ppc, pi: r.pi, ppc_keys: r.ppc })
    }
}

/// Equal when they run the same controller: with `design = "fixed"` the keys that were written
/// are only how `ppc` was given (a file that spells out the defaults equals the built-in spec);
/// with `"auto"` they are overrides still to apply, so they count.
impl PartialEq for ControllerSpec {
    fn eq(&self, o: &Self) -> bool {
        (self.kind, self.design, &self.ppc, &self.pi) == (o.kind, o.design, &o.ppc, &o.pi)
            && (self.design == DesignMode::Fixed || self.ppc_keys == o.ppc_keys)
    }
}

impl Default for ControllerSpec {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Ppc,
            design: DesignMode::Fixed,
            ppc: PpcGains::default(),
            pi: PiGains::default(),
            ppc_keys: toml::Table::new(),
        }
    }
}

/// A controller section with its design done: what the loop runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Resolved {
    pub spec: ControllerSpec,
    pub estimator: EstimatorTuning,
    /// The design's margins and bandwidths (`design = "auto"` only).
    pub report: Option<DesignReport>,
}

impl ControllerSpec {
    /// The controller of `kind` with its gains, on the nominal `model` (allocates nothing, but
    /// runs before the loop or on the command thread, never inside a cycle).
    pub fn build(&self, model: &PlantParams) -> AnyController {
        match self.kind {
            ControllerKind::Ppc => AnyController::Ppc(PpcDsc::new(self.ppc, *model)),
            ControllerKind::Pi => AnyController::Pi(Pi::new(self.pi, model)),
        }
    }

    /// With `design = "auto"`: the PPC gains and the estimator's process noises designed for
    /// `model` at the loop period `dt_s` and the delay and sensor noise of `estimator`
    /// (src/control/design.rs), then the keys written in `[controller.ppc]` laid over the
    /// designed gains. With `design = "fixed"`: this section and `estimator` unchanged.
    /// Takes up to about a second on every core: call it once, before the loop.
    pub fn resolve(
        &self,
        model: &PlantParams,
        dt_s: f64,
        estimator: &EstimatorTuning,
    ) -> Result<Resolved, String> {
        if self.design == DesignMode::Fixed {
            return Ok(Resolved { spec: self.clone(), estimator: *estimator, report: None });
        }
        let Design { gains, estimator, report } = design::design(model, dt_s, estimator)?;
        let ppc = overlay(&gains, self.ppc_keys.clone(), "controller.ppc")?;
        ppc.validate().map_err(|e| format!("controller.ppc.{e}"))?;
        Ok(Resolved { spec: Self { ppc, ..self.clone() }, estimator, report: Some(report) })
    }
}

/// Least gain margin of the sampled loop that the gains of either controller must leave, on the
/// nominal model at the loop rate (src/analysis.rs; docs/control.md, "Sampled-loop stability").
/// The paper's PPC gains have 0.10 at 1 kHz and diverge on a rig; the daemon's default has 2.1.
pub const MIN_GAIN_MARGIN: f64 = 1.5;

impl ControllerSpec {
    /// The PPC gains leave the sampled loop at rho_inf a gain margin of [`MIN_GAIN_MARGIN`] on
    /// `model` with `estimator` at the period `dt_s`: the exact linearisation `design = "auto"`
    /// proves its gains on (`analysis::linear_gain_margin`), so what the design prints passes.
    /// Tens of milliseconds: before the loop or on the command thread.
    pub fn check_ppc_margin(
        &self,
        model: &PlantParams,
        estimator: &EstimatorTuning,
        dt_s: f64,
    ) -> Result<(), String> {
        let g = self.ppc;
        let setup = crate::analysis::LoopSetup {
            gains: g,
            tuning: *estimator,
            truth: *model,
            model: *model,
            dt_s,
        };
        let margin = crate::analysis::linear_gain_margin(&setup, g.rho.rho_inf);
        if margin >= MIN_GAIN_MARGIN {
            return Ok(());
        }
        Err(format!(
            "controller.ppc: at {:.0} Hz the sampled loop would have a gain margin of {margin:.2} \
             at rho_inf = {} (at least {MIN_GAIN_MARGIN} required); lower k1..k3",
            1.0 / dt_s,
            g.rho.rho_inf
        ))
    }

    /// The PI gains leave the sampled loop a gain margin of [`MIN_GAIN_MARGIN`] on `model` at
    /// the period `dt_s` (`analysis::pi_gain_margin`; well under a millisecond).
    pub fn check_pi_margin(&self, model: &PlantParams, dt_s: f64) -> Result<(), String> {
        let margin = crate::analysis::pi_gain_margin(self.pi, *model, *model, dt_s);
        if margin >= MIN_GAIN_MARGIN {
            return Ok(());
        }
        Err(format!(
            "controller.pi: kp_per_s = {} and ki_per_s2 = {} at {:.0} Hz would leave the sampled \
             loop a gain margin of {margin:.2} (at least {MIN_GAIN_MARGIN} required); lower them",
            self.pi.kp_per_s,
            self.pi.ki_per_s2,
            1.0 / dt_s
        ))
    }
}

/// `base` with the keys of `table` laid over it (nested tables merged key by key); unknown keys
/// are errors naming `section`.
pub fn overlay<T>(base: &T, table: toml::Table, section: &str) -> Result<T, String>
where
    T: serde::Serialize + serde::de::DeserializeOwned,
{
    let mut merged = toml::Table::try_from(base).map_err(|e| format!("{section}: {e}"))?;
    merge(&mut merged, table);
    T::deserialize(toml::Value::Table(merged))
        .map_err(|e| format!("{section}: {}", e.to_string().trim_end()))
}

fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_old_section_without_design_keeps_its_gains() {
        let s: ControllerSpec = toml::from_str("kind = \"ppc\"\n[ppc]\nk2 = 500.0\n").unwrap();
        assert_eq!(s.design, DesignMode::Fixed);
        assert_eq!(s.ppc, PpcGains { k2: 500.0, ..PpcGains::default() });
        let r = s.resolve(&PlantParams::nominal(), 1e-3, &EstimatorTuning::default()).unwrap();
        assert_eq!(r.spec, s);
        assert_eq!(r.estimator, EstimatorTuning::default());
        assert!(r.report.is_none());
    }

    #[test]
    fn explicit_keys_override_the_design() {
        let text = "design = \"auto\"\n[ppc]\nk1 = 77.0\n[ppc.rho]\nrho0 = 0.9\nrho_inf = 0.05\nlambda_per_s = 0.5\n";
        let s: ControllerSpec = toml::from_str(text).unwrap();
        let model = PlantParams::nominal();
        let r = s.resolve(&model, 1e-3, &EstimatorTuning::default()).unwrap();
        let designed = design::design(&model, 1e-3, &EstimatorTuning::default()).unwrap();
        assert_eq!(r.spec.ppc.k1, 77.0);
        assert_eq!(r.spec.ppc.rho.rho_inf, 0.05);
        // Every key not written is the designed one.
        assert_eq!(r.spec.ppc.k2, designed.gains.k2);
        assert_eq!(r.spec.ppc.gamma, designed.gains.gamma);
        assert_eq!(r.estimator, designed.estimator);
        assert_ne!(designed.gains.k2, PpcGains::default().k2, "the design changed nothing");
    }

    #[test]
    fn unknown_keys_are_named() {
        let e = toml::from_str::<ControllerSpec>("[ppc]\nk4 = 1.0\n").unwrap_err().to_string();
        assert!(e.contains("controller.ppc") && e.contains("k4"), "{e}");
        let e = toml::from_str::<ControllerSpec>("design = \"magic\"\n").unwrap_err().to_string();
        assert!(e.contains("magic"), "{e}");
        let e = toml::from_str::<ControllerSpec>("desing = \"auto\"\n").unwrap_err().to_string();
        assert!(e.contains("desing"), "{e}");
    }
}
