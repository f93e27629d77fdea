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

use super::heartbeat::Heartbeat;
use crate::config::AxisConfig;
use crate::control::ControllerKind;
use crate::cycle::translate::Translator;
use crate::cycle::{controller_code, Applied, Cycle, LoopCommand};
use crate::rt::monotonic_now;
use crate::telemetry::command::{
    CommandKind, CommandRecord, CommandRequest, CommandResponse, CommandResult, COMMAND_VERSION,
};
use crate::telemetry::services::{self, port_err, IpcError, ServiceNames};
use rtrb::{Consumer, Producer, RingBuffer};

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
    r.controller = controller_code(kind);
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
        response(result, message, &self.heartbeat, self.translator.spec().kind)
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
                self.translator.adopt(s);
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
                        self.translator.adopt(spec);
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
