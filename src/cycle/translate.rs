//! Operator requests into loop commands: [`Translator`] decodes an `ehsd.CommandRequest`,
//! checks it against every bound the config file is held to (gains and their sampled-loop
//! margin, references against the limits, the plant's speed and the loop's Nyquist rate) and
//! builds the controller or reference it asks for. Pure: the daemon's command server runs it
//! on its own thread, `ehs-sim replay` on a logged run's commands.

use serde::Deserialize;

use super::LoopCommand;
use crate::config::AxisConfig;
use crate::control::spec::overlay;
use crate::control::{ControllerKind, ControllerSpec};
use crate::reference::{Reference, ReferenceSpec};
use crate::telemetry::command::{CommandKind, CommandRequest, COMMAND_VERSION};

/// A request, decoded and checked ([`Translator::decode`]).
#[derive(Debug)]
pub enum Decoded {
    /// Ready for the loop.
    Now(LoopCommand),
    /// Switch to this controller.
    Select(ControllerSpec),
    /// New gains for one controller (the running one, or stored for the other).
    Gains(ControllerKind, ControllerSpec),
}

/// Turns requests into loop commands; keeps the server's view of the controller settings
/// (only the server changes them, so the view is exact).
pub struct Translator {
    cfg: AxisConfig,
    spec: ControllerSpec,
}

impl Translator {
    pub fn new(cfg: &AxisConfig) -> Self {
        Self { cfg: cfg.clone(), spec: cfg.controller.clone() }
    }

    /// The controller settings in force (after the accepted commands).
    pub fn spec(&self) -> &ControllerSpec {
        &self.spec
    }

    /// Adopts the settings of a command the loop applied (or of gains stored for the
    /// controller not running): what [`Server`] does after the loop's answer; `ehs-sim replay`.
    pub fn adopt(&mut self, spec: ControllerSpec) {
        self.spec = spec;
    }

    /// Validates `req`. `Ok((cmd, new_spec))`: send `cmd`, and adopt `new_spec` once the loop
    /// applied it. `Err(message)`: rejected here, nothing sent.
    pub fn translate(
        &self,
        req: &CommandRequest,
    ) -> Result<(Option<LoopCommand>, Option<ControllerSpec>), String> {
        Ok(match self.decode(req)? {
            Decoded::Now(cmd) => (Some(cmd), None),
            Decoded::Select(spec) => (Some(self.controller(&spec)), Some(spec)),
            Decoded::Gains(which, spec) => {
                // The same margins as the config file's (AxisConfig::validate).
                match which {
                    ControllerKind::Ppc => {
                        spec.check_ppc_margin(&self.cfg.model, &self.cfg.estimator, self.dt_s())?
                    }
                    ControllerKind::Pi => spec.check_pi_margin(&self.cfg.model, self.dt_s())?,
                }
                // Gains of the controller not running are stored; they act when it is selected.
                let cmd = (which == spec.kind).then(|| self.controller(&spec));
                (cmd, Some(spec))
            }
        })
    }

    /// The request decoded and checked against every bound, except the sampled loop's
    /// stability of new PPC gains (about 60 ms: [`Self::translate`] adds it).
    pub fn decode(&self, req: &CommandRequest) -> Result<Decoded, String> {
        if req.version != COMMAND_VERSION {
            return Err(format!(
                "request version {} refused: this ehsd reads ehsd.CommandRequest.v{COMMAND_VERSION} \
                 requests with version = {COMMAND_VERSION} (docs/telemetry.md, \"Commands\")",
                req.version
            ));
        }
        let kind =
            req.command_kind().ok_or_else(|| format!("unknown command kind {}", req.kind))?;
        Ok(match kind {
            CommandKind::Status => Decoded::Now(LoopCommand::Status),
            CommandKind::Enable => Decoded::Now(LoopCommand::Enable),
            CommandKind::Disable => Decoded::Now(LoopCommand::Disable),
            CommandKind::ResetFault => Decoded::Now(LoopCommand::ResetFault),
            CommandKind::Hold => Decoded::Now(LoopCommand::Hold),
            CommandKind::Release => Decoded::Now(LoopCommand::Release),
            CommandKind::Interlock => Decoded::Now(LoopCommand::Interlock),
            CommandKind::SelectController => {
                let want = controller_kind(req.arg_u32)?;
                if want == self.spec.kind {
                    return Err(format!("controller {} is already running", want.as_str()));
                }
                Decoded::Select(ControllerSpec { kind: want, ..self.spec.clone() })
            }
            CommandKind::SetGains => {
                let which = controller_kind(req.arg_u32)?;
                let table = table_of(req.text()?, &["controller", which.as_str()])?;
                let mut spec = self.spec.clone();
                match which {
                    ControllerKind::Ppc => {
                        spec.ppc = overlay(&self.spec.ppc, table, "controller.ppc")?;
                        spec.ppc.validate().map_err(|e| format!("controller.ppc: {e}"))?;
                    }
                    ControllerKind::Pi => {
                        spec.pi = overlay(&self.spec.pi, table, "controller.pi")?;
                        spec.pi.validate().map_err(|e| format!("controller.pi: {e}"))?;
                    }
                }
                Decoded::Gains(which, spec)
            }
            CommandKind::LoadReference => {
                let table = table_of(req.text()?, &["reference"])?;
                let spec = ReferenceSpec::deserialize(toml::Value::Table(table))
                    .map_err(|e| format!("reference: {}", e.to_string().trim_end()))?;
                let r = Reference::new(&spec).map_err(|e| e.to_string())?;
                let l = &self.cfg.limits;
                r.check_within(l.position_min_m, l.position_max_m)?;
                // The config's checks (AxisConfig::validate), the same function.
                r.check_dynamics(self.cfg.loop_.rate_hz, self.cfg.model.max_speed_mps())?;
                Decoded::Now(LoopCommand::Reference(Box::new(r)))
            }
        })
    }

    fn controller(&self, spec: &ControllerSpec) -> LoopCommand {
        let c = spec.build(&self.cfg.model);
        LoopCommand::Controller(Box::new(c))
    }

    fn dt_s(&self) -> f64 {
        self.cfg.loop_.dt_s()
    }
}

fn controller_kind(arg: u32) -> Result<ControllerKind, String> {
    match arg {
        0 => Ok(ControllerKind::Ppc),
        1 => Ok(ControllerKind::Pi),
        v => Err(format!("controller {v}: expected 0 (ppc) or 1 (pi)")),
    }
}

/// Parses `text` as TOML; accepts bare keys or the keys nested under `path`
/// (`[reference]`, `[controller.ppc]`).
fn table_of(text: &str, path: &[&str]) -> Result<toml::Table, String> {
    let mut t: toml::Table =
        text.parse().map_err(|e: toml::de::Error| format!("not valid TOML: {}", e.message()))?;
    for key in path {
        match t.get(*key) {
            Some(toml::Value::Table(_)) if t.len() == 1 => {
                let Some(toml::Value::Table(inner)) = t.remove(*key) else { unreachable!() };
                t = inner;
            }
            _ => break,
        }
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PpcGains;
    use crate::telemetry::command::SOURCE_OPERATOR;

    fn translator() -> Translator {
        Translator::new(&AxisConfig::default())
    }

    fn req(kind: CommandKind, arg: u32, text: &str) -> CommandRequest {
        CommandRequest::new(kind, SOURCE_OPERATOR).with_arg(arg).with_text(text).unwrap()
    }

    #[test]
    fn gains_overlay_keeps_the_other_keys_and_rejects_unknown_ones() {
        let t = translator();
        let (_, spec) = t.translate(&req(CommandKind::SetGains, 0, "k1 = 120.0")).unwrap();
        let spec = spec.unwrap();
        assert_eq!(spec.ppc.k1, 120.0);
        assert_eq!(spec.ppc.k2, t.spec().ppc.k2);
        let e = t.translate(&req(CommandKind::SetGains, 0, "kk1 = 1.0")).unwrap_err();
        assert!(e.contains("controller.ppc") && e.contains("kk1"), "{e}");
        let e = t.translate(&req(CommandKind::SetGains, 0, "k1 = -1.0")).unwrap_err();
        assert!(e.contains("controller.ppc"), "{e}");
    }

    #[test]
    fn the_papers_gains_are_refused_as_unstable_at_1khz() {
        let t = translator();
        let p = PpcGains::PAPER;
        let text =
            format!("k1 = {}\nk2 = {}\nk3 = {}\ngamma = 1.0\ncompensation = 0.0", p.k1, p.k2, p.k3);
        let e = t.translate(&req(CommandKind::SetGains, 0, &text)).unwrap_err();
        assert!(e.contains("gain margin of 0.00"), "{e}");
        // The default gains, sent back unchanged, pass.
        assert!(t.translate(&req(CommandKind::SetGains, 0, "k1 = 100.0")).is_ok());
    }

    #[test]
    fn a_reference_beyond_the_loops_nyquist_rate_is_refused() {
        let t = translator();
        let text = "kind = \"sine\"\namplitude_m = 0.01\nfrequency_hz = 1e6";
        let e = t.translate(&req(CommandKind::LoadReference, 0, text)).unwrap_err();
        assert!(e.contains("Nyquist"), "{e}");
    }

    #[test]
    fn pi_gains_beyond_the_sampled_loop_margin_are_refused() {
        // kp = 1e12 was answered "ok", then `controller pi` latched pressure_limit.
        let t = translator();
        let e = t.translate(&req(CommandKind::SetGains, 1, "kp_per_s = 1e12")).unwrap_err();
        assert!(e.contains("controller.pi") && e.contains("gain margin"), "{e}");
        assert!(t.translate(&req(CommandKind::SetGains, 1, "kp_per_s = 100.0")).is_ok());
    }

    #[test]
    fn nested_tables_and_references_parse_with_the_config_syntax() {
        let t = translator();
        let (cmd, _) = t
            .translate(&req(
                CommandKind::LoadReference,
                0,
                "[reference]\nkind = \"sine\"\namplitude_m = 0.01\nfrequency_hz = 0.5",
            ))
            .unwrap();
        assert!(matches!(cmd, Some(LoopCommand::Reference(_))));
        let e = t.translate(&req(CommandKind::LoadReference, 0, "kind = \"nope\"")).err().unwrap();
        assert!(e.starts_with("reference"), "{e}");
        let e = t.translate(&req(CommandKind::LoadReference, 0, "kind = ")).err().unwrap();
        assert!(e.contains("not valid TOML"), "{e}");
    }

    #[test]
    fn selecting_the_running_controller_is_rejected_and_pi_gains_are_stored() {
        let t = translator();
        let e = t.translate(&req(CommandKind::SelectController, 0, "")).err().unwrap();
        assert!(e.contains("already running"), "{e}");
        let (cmd, spec) = t.translate(&req(CommandKind::SetGains, 1, "kp_per_s = 5.0")).unwrap();
        assert!(cmd.is_none());
        assert_eq!(spec.unwrap().pi.kp_per_s, 5.0);
        assert!(t.translate(&req(CommandKind::SelectController, 7, "")).is_err());
    }

    #[test]
    fn a_request_of_another_version_is_refused_with_its_version_named() {
        let t = translator();
        // A v1 client (no deadline field) is told both versions.
        for v in [0, 1, 3, u32::MAX] {
            let mut r = req(CommandKind::Status, 0, "");
            r.version = v;
            let e = t.translate(&r).err().unwrap();
            assert!(e.starts_with(&format!("request version {v} refused")), "{e}");
            assert!(e.contains("ehsd.CommandRequest.v2 requests with version = 2"), "{e}");
            assert!(matches!(t.decode(&r), Err(d) if d == e), "decode refuses it too");
        }
        assert!(t.translate(&req(CommandKind::Status, 0, "")).is_ok());
    }

    #[test]
    fn gains_of_the_pi_must_be_valid() {
        let t = translator();
        assert!(t.translate(&req(CommandKind::SetGains, 1, "kp_per_s = -5.0")).is_err());
    }
}
