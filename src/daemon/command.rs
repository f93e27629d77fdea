//! The command server: answers `ehsd/<instance>/command` requests on its own thread, outside
//! the real-time loop, and hands validated commands to the loop through wait-free
//! single-producer/single-consumer rings (`rtrb`); no lock is shared with the loop.
//!
//! A request is parsed and validated here (TOML text, gains bounds, the sampled loop's
//! stability for new PPC gains, reference files); the loop applies it between two cycles and
//! answers with [`Applied`]. Every request has a deadline (its own, or `command_timeout_ms`
//! from its receipt): a request picked up or validated after it is answered `Timeout` without
//! reaching the loop, and the loop drops an envelope it takes after it, so a command is
//! applied by its deadline or never, and `Timeout` always means "nothing changed, and nothing
//! will". Every answer carries the loop's own state of that moment (a refused request and
//! stored gains ask the loop too: the loop counts the refusal in `commands_rejected`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rtrb::{Consumer, Producer, RingBuffer};
use serde::Deserialize;

use super::cycle::{Applied, Cycle, LoopCommand};
use super::heartbeat::Heartbeat;
use crate::config::AxisConfig;
use crate::control::spec::overlay;
use crate::control::{ControllerKind, ControllerSpec};
use crate::reference::{Reference, ReferenceSpec};
use crate::rt::monotonic_now;
use crate::telemetry::command::{
    CommandKind, CommandRecord, CommandRequest, CommandResponse, CommandResult, COMMAND_VERSION,
};
use crate::telemetry::services::{self, port_err, IpcError, ServiceNames};

pub use crate::control::spec::MIN_GAIN_MARGIN;

/// Slots of each ring (one command is in flight at a time; the rest is margin).
const RING: usize = 4;

/// A command with its sequence number and the latest time the loop may take it.
#[derive(Debug)]
pub struct Envelope {
    pub seq: u64,
    pub deadline_ns: u64,
    pub cmd: LoopCommand,
}

/// The loop's answer, tagged with the request's sequence number.
#[derive(Debug)]
pub struct Reply {
    pub seq: u64,
    /// `None`: the deadline had passed; not applied.
    pub applied: Option<Applied>,
}

/// Loop side of the rings.
pub struct LoopMailbox {
    rx: Consumer<Envelope>,
    tx: Producer<Reply>,
    taken: Arc<AtomicU64>,
}

/// Server side of the rings.
pub struct ServerChannel {
    tx: Producer<Envelope>,
    rx: Consumer<Reply>,
    /// The sequence number of the last envelope the loop took (its reply follows at once).
    taken: Arc<AtomicU64>,
}

impl ServerChannel {
    /// Hands a command to the loop (fails if the ring is full).
    pub fn try_send(&mut self, env: Envelope) -> Result<(), Envelope> {
        self.tx.push(env).map_err(|rtrb::PushError::Full(e)| e)
    }

    /// The loop's next reply, if any.
    pub fn try_recv(&mut self) -> Option<Reply> {
        self.rx.pop().ok()
    }

    /// Whether the loop has taken the envelope `seq` off the ring.
    pub fn taken(&self, seq: u64) -> bool {
        self.taken.load(Ordering::Acquire) >= seq
    }
}

/// The two rings between server and loop.
pub fn mailbox() -> (ServerChannel, LoopMailbox) {
    let (ctx, lrx) = RingBuffer::new(RING);
    let (ltx, crx) = RingBuffer::new(RING);
    let taken = Arc::new(AtomicU64::new(0));
    (
        ServerChannel { tx: ctx, rx: crx, taken: taken.clone() },
        LoopMailbox { rx: lrx, tx: ltx, taken },
    )
}

/// Counts of the loop side.
#[derive(Debug, Clone, Copy, Default)]
pub struct MailboxCounts {
    pub applied: u64,
    pub rejected: u64,
}

impl LoopMailbox {
    /// Loop thread, once per cycle: applies at most one waiting command. Wait-free.
    /// `executed`: cycles run so far, the telemetry `cycle` of the first sample that runs with
    /// the command (what the response reports, not the pacer's period index).
    #[inline]
    pub fn serve(
        &mut self,
        cycle: &mut Cycle,
        now_ns: u64,
        executed: u64,
        counts: &mut MailboxCounts,
    ) {
        let Ok(env) = self.rx.pop() else {
            return;
        };
        self.taken.store(env.seq, Ordering::Release);
        let reply = if now_ns > env.deadline_ns {
            // Too late: the server already answered Timeout. Hand the command back unapplied
            // (it may own a controller or a reference, which must not be freed here).
            counts.rejected += 1;
            Reply { seq: env.seq, applied: None }
        } else {
            let mut a = cycle.apply(env.cmd);
            a.cycle = executed;
            if a.ok {
                counts.applied += 1;
            } else {
                counts.rejected += 1;
            }
            Reply { seq: env.seq, applied: Some(a) }
        };
        if let Err(rtrb::PushError::Full(r)) = self.tx.push(reply) {
            // Cannot happen (one command in flight, RING slots); never free on this thread.
            std::mem::forget(r);
        }
    }
}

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

/// The response for a request the loop did not answer (rejected here, or timed out): the
/// state from the heartbeat, the controller from the server's view (it alone changes it).
fn response(
    result: CommandResult,
    message: &str,
    hb: &Heartbeat,
    kind: ControllerKind,
) -> CommandResponse {
    let mut r = CommandResponse::new(result, message);
    let v = hb.view();
    r.cycle = v.cycles;
    r.state = v.state;
    r.fault_bits = v.fault_bits;
    r.controller = crate::daemon::cycle::controller_code(kind);
    r
}

fn response_of(a: &Applied) -> CommandResponse {
    let result = if a.ok { CommandResult::Ok } else { CommandResult::Rejected };
    let mut r = match a.refusal {
        Some((measured, limit)) => CommandResponse::new(
            result,
            &format!("{}: measured {measured}, limit {limit}", a.message),
        ),
        None => CommandResponse::new(result, a.message),
    };
    r.cycle = a.cycle;
    r.state = a.state as u8;
    r.fault_bits = a.fault_bits;
    r.controller = a.controller;
    r.flags = a.flags;
    r
}

/// How long past its deadline the server waits for the loop's reply to a command the loop
/// took (it replies in the same cycle).
const REPLY_WAIT_NS: u64 = 50_000_000;

/// What became of an envelope handed to the loop.
enum Outcome {
    Applied(Applied),
    /// Not applied: the loop did not take it by its deadline (and drops it when it does).
    Late,
    /// The loop has stopped, or its ring is full: not sent.
    NotSent(&'static str),
    /// Taken, but no reply came (the loop hung right after taking it): unknown.
    NoReply,
}

/// The server: owns the rings' server side and the translator.
pub struct Server {
    chan: ServerChannel,
    translator: Translator,
    seq: u64,
    timeout: Duration,
    heartbeat: Arc<Heartbeat>,
}

impl Server {
    pub fn new(cfg: &AxisConfig, chan: ServerChannel, heartbeat: Arc<Heartbeat>) -> Self {
        Self {
            chan,
            translator: Translator::new(cfg),
            seq: 0,
            timeout: Duration::from_secs_f64(cfg.telemetry.command_timeout_ms / 1e3),
            heartbeat,
        }
    }

    fn timeout_ns(&self) -> u64 {
        self.timeout.as_nanos() as u64
    }

    fn fallback(&self, result: CommandResult, message: &str) -> CommandResponse {
        response(result, message, &self.heartbeat, self.translator.spec.kind)
    }

    /// Hands `cmd` to the loop to be applied by `deadline_ns`, and waits for its reply.
    fn send_to_loop(&mut self, cmd: LoopCommand, deadline_ns: u64) -> Outcome {
        if self.heartbeat.view().stopped {
            return Outcome::NotSent("the loop has stopped");
        }
        self.seq += 1;
        let seq = self.seq;
        if self.chan.try_send(Envelope { seq, deadline_ns, cmd }).is_err() {
            return Outcome::NotSent("the loop's command ring is full");
        }
        // A little past the deadline, so a command taken just before it is answered truthfully.
        let give_up = deadline_ns.saturating_add(REPLY_WAIT_NS);
        loop {
            match self.chan.try_recv() {
                Some(Reply { seq: s, applied }) if s == seq => {
                    // `a.garbage` (the replaced controller/reference) is freed on this thread.
                    return applied.map_or(Outcome::Late, Outcome::Applied);
                }
                Some(_stale) => continue,
                None => {}
            }
            let now = monotonic_now();
            if now > give_up && !self.chan.taken(seq) {
                // Still in the ring: the loop drops it when it gets to it (past its deadline).
                return Outcome::Late;
            }
            if now > give_up.saturating_add(self.timeout_ns()) || self.heartbeat.view().stopped {
                return Outcome::NoReply;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// The loop's own state now, in an answer the server writes (`refused`: the loop counts
    /// a rejected command). Falls back to the heartbeat if the loop does not answer.
    fn answer(&mut self, result: CommandResult, message: &str, refused: bool) -> CommandResponse {
        let cmd = if refused { LoopCommand::Refused } else { LoopCommand::Status };
        let deadline = monotonic_now() + self.timeout_ns();
        match self.send_to_loop(cmd, deadline) {
            Outcome::Applied(a) => {
                let mut r = response_of(&a);
                r.result = result as u32;
                r.set_message(message);
                r
            }
            _ => self.fallback(result, message),
        }
    }

    /// Handles one request end to end: validate, hand to the loop, wait for its answer.
    /// `None`: no truthful answer exists (the loop took the command and hung); the client's
    /// own deadline tells it the outcome is unknown.
    pub fn handle(&mut self, req: &CommandRequest) -> Option<CommandResponse> {
        let received = monotonic_now();
        let deadline =
            if req.deadline_ns == 0 { received + self.timeout_ns() } else { req.deadline_ns };
        let late = |now: u64, what: &str| {
            format!(
                "not applied: its deadline passed {:.1} ms ago {what}; it never will be",
                now.saturating_sub(deadline) as f64 / 1e6
            )
        };
        if received > deadline {
            return Some(self.answer(
                CommandResult::Timeout,
                &late(received, "before the command server got to it (busy)"),
                false,
            ));
        }
        let (cmd, new_spec) = match self.translator.translate(req) {
            Ok(x) => x,
            Err(msg) => return Some(self.answer(CommandResult::Rejected, &msg, true)),
        };
        let now = monotonic_now();
        if now > deadline {
            let took = format!("(validating it took {:.0} ms)", (now - received) as f64 / 1e6);
            return Some(self.answer(CommandResult::Timeout, &late(now, &took), false));
        }
        let Some(cmd) = cmd else {
            // Gains stored for the controller that is not running.
            if let Some(s) = new_spec {
                self.translator.spec = s;
            }
            let stored = "gains stored; they act when that controller is selected";
            return Some(self.answer(CommandResult::Ok, stored, false));
        };
        // The loop takes it within command_timeout_ms of now, or by the request's deadline.
        let loop_deadline = deadline.min(now + self.timeout_ns());
        Some(match self.send_to_loop(cmd, loop_deadline) {
            Outcome::Applied(a) => {
                if a.ok {
                    if let Some(spec) = new_spec {
                        self.translator.spec = spec;
                    }
                }
                response_of(&a)
            }
            Outcome::Late => self.fallback(
                CommandResult::Timeout,
                "not applied: the loop did not take it by its deadline (busy or hung); it never will be",
            ),
            Outcome::NotSent(why) => {
                self.fallback(CommandResult::Timeout, &format!("not applied: {why}"))
            }
            Outcome::NoReply => return None,
        })
    }
}

/// Runs the iceoryx2 command server until `stop` (or the loop stops). Own thread, own node.
pub fn serve(cfg: &AxisConfig, mut server: Server, stop: &AtomicBool) -> Result<(), IpcError> {
    let t = &cfg.telemetry;
    let names = ServiceNames::new(&t.instance)?;
    let node = services::create_node(&format!("ehsd-{}-cmd", t.instance), &t.ipc_options())?;
    let port = services::command_service(&node, &names)?
        .server_builder()
        .create()
        .map_err(|e| port_err(&names.command, e))?;
    // Every command acted on, for ehs-logger and `ehs-sim replay` (src/replay.rs). Without it
    // the commands still work; only their record is missing.
    let log = services::command_log_service(&node, &names)
        .and_then(|s| s.publisher_builder().create().map_err(|e| port_err(&names.command_log, e)));
    let log = log.map_err(|e| tracing::warn!("command log not published: {e}")).ok();
    while !stop.load(Ordering::Relaxed) && !server.heartbeat.view().stopped {
        match port.receive() {
            Ok(Some(active)) => {
                let kind = active.command_kind().map_or("unknown", CommandKind::name);
                let Some(resp) = server.handle(&active) else {
                    tracing::warn!(
                        command = kind,
                        "the loop took the command and did not answer: no response"
                    );
                    continue;
                };
                match resp.command_result() {
                    Some(CommandResult::Ok) => {
                        tracing::info!(
                            command = kind,
                            source = active.source,
                            "{}",
                            resp.message()
                        );
                        if let Some(log) = log
                            .as_ref()
                            .filter(|_| active.command_kind() != Some(CommandKind::Status))
                        {
                            let r = CommandRecord {
                                cycle: resp.cycle,
                                version: COMMAND_VERSION,
                                result: resp.result,
                                request: *active,
                            };
                            if let Err(e) = log.send_copy(r) {
                                tracing::warn!(command = kind, "command log: {e:?}");
                            }
                        }
                    }
                    _ => tracing::warn!(
                        command = kind,
                        source = active.source,
                        "rejected: {}",
                        resp.message()
                    ),
                }
                if let Err(e) = active.send_copy(resp) {
                    tracing::warn!(command = kind, "response not delivered: {e:?}");
                }
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(2)),
            Err(e) => {
                tracing::warn!("command service: {e:?}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    Ok(())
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
