//! ehs-supervisor: watches the daemon's telemetry and liveness independently of it and applies
//! a graded action per limit (docs/telemetry.md, "ehs-supervisor").
//!
//! - [`config`]: `[supervisor]` of the shared config file.
//! - [`rules`]: pure limit evaluation (debounce, hysteresis, stale telemetry).
//! - [`actions`]: trips → Hold/Release/Interlock requests, confirmation, escalation.
//! - [`can_fallback`]: the safe setpoint on CAN when the daemon does not answer.
//! - [`run`]: the single-threaded loop of the binary (iceoryx2 ports are not `Send`).

pub mod actions;
pub mod can_fallback;
pub mod config;
pub mod rules;

pub use config::{Action, SupervisorConfig};

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::Serialize;
use serde_json::json;

use crate::can::CanProtocol;
use crate::rt::monotonic_now;
use crate::telemetry::client::{CommandClient, PendingCommand};
use crate::telemetry::services::{self, port_err, IpcOptions, ServiceNames};
use crate::telemetry::status::HEARTBEAT_VERSION;
use crate::telemetry::{CommandRequest, CommandResponse, SupervisorHeartbeat};
use actions::{ActionCounts, ActionEvent, Actions, CommandPort};
use can_fallback::{CanFallback, FallbackCounts};
use rules::{Limit, Rules, SampleCounts, Transition};

/// Period of the supervisor's loop: telemetry drained, timeouts checked, frames sent.
pub const TICK: Duration = Duration::from_millis(2);

/// The CAN fallback's bus, when there is one.
#[derive(Debug, Clone)]
pub struct FallbackTarget {
    pub interface: String,
    pub protocol: CanProtocol,
    pub safe_command_v: f64,
}

/// Everything [`run`] needs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub cfg: SupervisorConfig,
    pub names: ServiceNames,
    pub ipc: IpcOptions,
    /// `None`: no fallback (disabled, or the daemon runs on its simulated bus).
    pub fallback: Option<FallbackTarget>,
    /// Stop after this long (default: until the shutdown flag).
    pub duration: Option<Duration>,
}

/// The final JSON line of ehs-supervisor.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub instance: String,
    pub runtime_s: f64,
    /// Trips per limit name.
    pub trips: serde_json::Map<String, serde_json::Value>,
    pub actions: ActionCounts,
    pub fallback_available: bool,
    pub fallback: FallbackCounts,
    pub telemetry: SampleCounts,
    pub heartbeats: u64,
    /// Limits tripped at exit, and the level in force.
    pub active_limits: Vec<&'static str>,
    pub level: &'static str,
}

/// [`CommandPort`] over the iceoryx2 command client.
struct IpcPort {
    client: CommandClient,
    pending: Option<PendingCommand>,
}

impl CommandPort for IpcPort {
    fn send(&mut self, req: &CommandRequest) -> Result<(), String> {
        self.pending = None;
        let p = self.client.send(req).map_err(|e| e.to_string())?;
        self.pending = Some(p);
        Ok(())
    }

    fn poll(&mut self) -> Option<CommandResponse> {
        let r = self.pending.as_ref()?.try_receive().ok().flatten();
        if r.is_some() {
            self.pending = None;
        }
        r
    }

    fn abandon(&mut self) {
        self.pending = None;
    }
}

fn level_name(l: crate::telemetry::status::ActionLevel) -> &'static str {
    use crate::telemetry::status::ActionLevel as L;
    match l {
        L::Ok => "ok",
        L::Indicate => "indicate",
        L::Hold => "hold",
        L::Interlock => "interlock",
    }
}

fn transition_json(t_s: f64, t: &Transition) -> serde_json::Value {
    json!({
        "t_s": t_s,
        "event": if t.tripped { "trip" } else { "clear" },
        "limit": t.limit.name(),
        "action": t.action.name(),
        "value": t.value,
        "threshold": t.threshold,
    })
}

fn action_json(t_s: f64, e: &ActionEvent) -> serde_json::Value {
    match e {
        ActionEvent::Sent { kind, reason } => {
            json!({"t_s": t_s, "event": "request", "command": kind.name(), "reason": reason})
        }
        ActionEvent::Answered { kind, result, message } => json!({
            "t_s": t_s, "event": "response", "command": kind.name(),
            "result": format!("{result:?}").to_lowercase(), "message": message,
        }),
        ActionEvent::TimedOut { kind } => {
            json!({"t_s": t_s, "event": "timeout", "command": kind.name()})
        }
        ActionEvent::SendFailed { kind, error } => {
            json!({"t_s": t_s, "event": "send_failed", "command": kind.name(), "error": error})
        }
        ActionEvent::InterlockConfirmed => json!({"t_s": t_s, "event": "interlock_confirmed"}),
        ActionEvent::FallbackOn { reason } => {
            json!({"t_s": t_s, "event": "fallback_on", "reason": reason})
        }
        ActionEvent::FallbackOff => json!({"t_s": t_s, "event": "fallback_off"}),
    }
}

/// Runs the supervisor until `shutdown` is set (or `duration` passed). Event lines (JSON) go
/// to `log`. `Err`: could not start (IPC or CAN).
pub fn run(
    opts: &RunOptions,
    shutdown: &AtomicBool,
    log: &mut dyn FnMut(serde_json::Value),
) -> Result<Summary, String> {
    let cfg = &opts.cfg;
    let names = &opts.names;
    let node = services::create_node("ehs-supervisor", &opts.ipc).map_err(|e| e.to_string())?;
    let telemetry = services::telemetry_service(&node, names).map_err(|e| e.to_string())?;
    let status = services::status_service(&node, names).map_err(|e| e.to_string())?;
    let heartbeat = services::heartbeat_service(&node, names).map_err(|e| e.to_string())?;
    let command = services::command_service(&node, names).map_err(|e| e.to_string())?;
    let tel_sub = telemetry
        .subscriber_builder()
        .create()
        .map_err(|e| port_err(&names.telemetry, e).to_string())?;
    let status_sub =
        status.subscriber_builder().create().map_err(|e| port_err(&names.status, e).to_string())?;
    let hb_pub = heartbeat
        .publisher_builder()
        .create()
        .map_err(|e| port_err(&names.supervisor, e).to_string())?;
    let mut port = IpcPort {
        client: CommandClient::new(&command, names).map_err(|e| e.to_string())?,
        pending: None,
    };
    let mut can = match &opts.fallback {
        Some(t) => Some(CanFallback::open(
            &t.interface,
            t.protocol,
            t.safe_command_v,
            cfg.can_fallback.rate_hz,
        )?),
        None => None,
    };

    let start_ns = monotonic_now();
    let t_s = |now: u64| (now.saturating_sub(start_ns)) as f64 * 1e-9;
    let mut rules = Rules::new(cfg, start_ns);
    let mut actions = Actions::new(cfg.command_timeout_ms, cfg.release_after_ms);
    let hb_period_ns = (1e9 / cfg.heartbeat_hz) as u64;
    let mut next_hb_ns = start_ns;
    let mut seq = 0u64;
    let mut transitions = Vec::with_capacity(16);
    let mut events = Vec::with_capacity(16);
    let mut seen_first = false;
    let end_ns = opts.duration.map(|d| start_ns + d.as_nanos() as u64);
    log(json!({
        "t_s": 0.0, "event": "start", "instance": names.instance, "pid": std::process::id(),
        "fallback": can.as_ref().map(|c| c.ifname().to_owned()),
    }));

    while !shutdown.load(Ordering::Relaxed) && end_ns.is_none_or(|e| monotonic_now() < e) {
        let now = monotonic_now();
        loop {
            match tel_sub.receive() {
                Ok(Some(s)) => {
                    if rules.on_sample(now, &s, &mut transitions) {
                        if !seen_first {
                            seen_first = true;
                            log(
                                json!({"t_s": t_s(now), "event": "telemetry", "first_cycle": s.cycle}),
                            );
                        }
                        actions.on_telemetry(&s, &mut events);
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    log(
                        json!({"t_s": t_s(now), "event": "receive_error", "service": names.telemetry, "error": format!("{e:?}")}),
                    );
                    break;
                }
            }
        }
        while let Ok(Some(s)) = status_sub.receive() {
            rules.on_status(&s, &mut transitions);
        }
        rules.on_tick(now, &mut transitions);
        for t in transitions.drain(..) {
            log(transition_json(t_s(now), &t));
            actions.on_transition(&t);
        }
        actions.tick(now, rules.any_tripped_with(Action::Hold), &mut port, &mut events);
        for e in events.drain(..) {
            match (&e, &can) {
                (ActionEvent::FallbackOn { reason }, None) => log(json!({
                    "t_s": t_s(now), "event": "fallback_unavailable", "reason": reason,
                    "note": "no CAN fallback: the safe setpoint is not enforced by the supervisor",
                })),
                _ => log(action_json(t_s(now), &e)),
            }
        }
        if let Some(c) = can.as_mut() {
            c.observe_bus();
            c.tick(now, actions.fallback_active());
        }
        if now >= next_hb_ns {
            // On the grid (no drift from the tick); after a stall, from now.
            next_hb_ns += hb_period_ns;
            if next_hb_ns <= now {
                next_hb_ns = now + hb_period_ns;
            }
            let mut level = rules.level();
            if actions.fallback_active() {
                level = crate::telemetry::status::ActionLevel::Interlock;
            }
            let hb = SupervisorHeartbeat {
                seq,
                time_ns: now,
                last_cycle: rules.last_sample().map_or(0, |s| s.cycle),
                version: HEARTBEAT_VERSION,
                pid: std::process::id(),
                active_limits: rules.active_bits(),
                level: level as u8,
                _pad: [0; 3],
            };
            if hb_pub.send_copy(hb).is_ok() {
                seq += 1;
            }
        }
        std::thread::sleep(TICK);
    }

    let now = monotonic_now();
    let mut trips = serde_json::Map::new();
    for l in Limit::ALL {
        trips.insert(l.name().into(), rules.trips(l).into());
    }
    let summary = Summary {
        instance: names.instance.clone(),
        runtime_s: t_s(now),
        trips,
        actions: actions.counts(),
        fallback_available: can.is_some(),
        fallback: can.as_ref().map(|c| c.counts()).unwrap_or_default(),
        telemetry: rules.counts(),
        heartbeats: seq,
        active_limits: Limit::ALL
            .iter()
            .filter(|l| rules.is_tripped(**l))
            .map(|l| l.name())
            .collect(),
        level: level_name(rules.level()),
    };
    Ok(summary)
}
