//! Deterministic replay of a logged sim-bus run (`ehs-sim replay LOG.mcap`, issue 11 item 1).
//!
//! On the simulation bus everything the loop receives is a function of the config, the
//! pacer's periods, the operator's commands and the valve commands: the plant runs the elapsed
//! grid periods under the last valve command, its free-running sensors queue one sample per
//! period (or answer SYNC), and the codec, the validator, the estimator and the controller are
//! pure. The log holds the periods (`period` of every telemetry sample, where a stall shows as
//! a jump), every operator command (below) and every valve command the loop sent (`u_v`). So
//! the replay rebuilds the sim bus and the very same [`Cycle`] from the config, runs each
//! logged cycle as the run loop does (advance the plant by the periods since the previous
//! cycle, optional SYNC, drain at most [`bus::MAX_FRAMES_PER_CYCLE`] frames, finish, send), and
//! compares every logged valve command, state and fault word bit for bit with the one it
//! computes. A stall pattern of a real run thus becomes an offline input: replayed, bisected
//! and kept as a regression test.
//!
//! The replay runs [`crate::cycle`] and [`crate::bus`], the modules the daemon's run loop
//! stands on: the daemon's own per-cycle code, not a copy.
//!
//! Operator and supervisor commands: the daemon's command thread republishes every request it
//! answered `Ok` with the telemetry cycle from which it acts (`CommandRecord`, logged on
//! `/ehsd/<instance>/commands`); the replay translates each with the daemon's own
//! [`Translator`] (same validation, same controller and reference built from the config) and
//! applies it to the cycle between the same two cycles as the loop did.
//!
//! Not replayable (refused with the reason): sensor pacing (the sim bus then runs on its own
//! wall clock), a log that does not start at the first cycle or has lost samples, a config
//! other than the one that ran (the status samples' `config_hash`), a command the replay's
//! translator refuses (a reference file that changed or is gone). What depends on another
//! process's timing is not in the inputs: a `supervisor_lost` fault (heartbeats) shows as a
//! difference at its cycle (docs/ehs-sim.md, "replay").

use crate::bus::{self, Bus, SimBus};
use crate::can::Codec;
use crate::config::{AxisConfig, BusKind, Pacing};
use crate::cycle::translate::Translator;
use crate::cycle::Cycle;
use crate::logger::read::LogContents;
use crate::telemetry::command::CommandRecord;
use crate::telemetry::sample::field_index;

/// What the log says one cycle did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedCycle {
    /// Executed cycles before this one (consecutive in a whole log).
    pub cycle: u64,
    /// The pacer's period index (jumps over missed periods).
    pub period: u64,
    /// The command sent (V, the model's volts; exact f64).
    pub u_v: f64,
    pub state: u8,
    pub fault_bits: u16,
}

/// The result of a replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Every logged cycle reproduced bit for bit.
    Identical { cycles: u64 },
    /// The first cycle that differs: the logged and the replayed values.
    Differs { at: LoggedCycle, replayed: LoggedCycle, cycles_identical: u64 },
}

impl Outcome {
    /// One line for the terminal.
    pub fn line(&self) -> String {
        match self {
            Self::Identical { cycles } => format!("replay: {cycles} cycles, identical"),
            Self::Differs { at, replayed, cycles_identical } => format!(
                "replay: cycle {} (period {}) differs after {cycles_identical} identical cycles: \
                 logged u_v = {:e} V (state {}, faults {:#x}), replayed u_v = {:e} V (state {}, \
                 faults {:#x})",
                at.cycle,
                at.period,
                at.u_v,
                at.state,
                at.fault_bits,
                replayed.u_v,
                replayed.state,
                replayed.fault_bits
            ),
        }
    }
}

/// The logged cycles of a log, in order; `Err` if they are not the whole run from its first
/// cycle (a late logger, lost samples): a replay must start where the daemon started.
pub fn logged_cycles(log: &LogContents) -> Result<Vec<LoggedCycle>, String> {
    let idx = |name: &str| field_index(name).ok_or_else(|| format!("no field {name}"));
    let (period, u_v, state, faults) =
        (idx("period")?, idx("u_v")?, idx("state")?, idx("fault_bits")?);
    let mut out = Vec::with_capacity(log.telemetry.len());
    for (_, d) in &log.telemetry {
        let c = LoggedCycle {
            cycle: d.cycle,
            period: d.values[period] as u64,
            u_v: d.values[u_v],
            state: d.values[state] as u8,
            fault_bits: d.values[faults] as u16,
        };
        let want = out.last().map_or(0, |p: &LoggedCycle| p.cycle + 1);
        if c.cycle != want {
            return Err(if want == 0 {
                format!("the log starts at cycle {}, not at the daemon's first cycle", c.cycle)
            } else {
                format!("the log lost samples: cycle {} follows cycle {}", c.cycle, want - 1)
            });
        }
        out.push(c);
    }
    if out.is_empty() {
        return Err("the log holds no telemetry".into());
    }
    Ok(out)
}

/// The config hashes the log's status samples name (the daemon's `config_hash`).
pub fn config_hashes(log: &LogContents) -> Vec<u64> {
    let mut v: Vec<u64> = log.status.iter().filter_map(|s| s["config_hash"].as_u64()).collect();
    v.sort_unstable();
    v.dedup();
    v
}

/// The commands of a log, in the order the daemon acted on them.
pub fn logged_commands(log: &LogContents) -> Result<Vec<CommandRecord>, String> {
    let mut v = log
        .commands
        .iter()
        .map(crate::logger::command_json::decode_command)
        .collect::<Result<Vec<_>, _>>()?;
    v.sort_by_key(|c| c.cycle); // stable: the daemon's order within a cycle
    Ok(v)
}

/// Replays `cycles` with the daemon's own cycle over a fresh sim bus built from `cfg`, with
/// `commands` applied before the cycle each names.
pub fn replay(
    cfg: &AxisConfig,
    cycles: &[LoggedCycle],
    commands: &[CommandRecord],
) -> Result<Outcome, String> {
    if cfg.bus.kind != BusKind::Sim {
        return Err("only sim-bus runs can be replayed (bus.kind = \"sim\")".into());
    }
    if cfg.loop_.pacing != Pacing::Timer {
        return Err("sensor pacing runs the sim bus on the wall clock: not replayable".into());
    }
    let mut cycle = Cycle::new(cfg)?;
    let codec: Codec = *cycle.codec();
    let dt_s = cfg.loop_.dt_s();
    let mut bus = SimBus::new(&cfg.sim, codec)?.with_sensor_period(dt_s);
    let sync = cycle.sync_frame();
    let mut translator = Translator::new(cfg);
    let mut pending = commands.iter().peekable();
    let mut prev: Option<u64> = None;
    for (n, at) in cycles.iter().enumerate() {
        // The loop applied them after the cycle before (`LoopMailbox::serve`).
        while let Some(c) = pending.next_if(|c| c.cycle <= at.cycle) {
            let kind = c.request.command_kind().map_or("unknown", |k| k.name());
            let (cmd, spec) = translator
                .translate(&c.request)
                .map_err(|e| format!("the {kind} command before cycle {}: {e}", c.cycle))?;
            let ok = match cmd {
                Some(cmd) => cycle.apply(cmd).ok,
                None => true, // gains stored for the controller not running
            };
            if let (true, Some(s)) = (ok, spec) {
                translator.adopt(s);
            }
        }
        let periods = prev.map_or(1, |p| at.period.saturating_sub(p));
        prev = Some(at.period);
        bus.advance(periods as f64 * dt_s);
        if cfg.loop_.send_sync {
            bus.send(&sync);
        }
        cycle.begin(at.period);
        bus::drain(&mut bus, &mut cycle);
        let out = cycle.finish();
        bus.send(&out.valve);
        if let Some(s) = &out.status {
            bus.send(s);
        }
        let replayed = LoggedCycle {
            cycle: at.cycle,
            period: at.period,
            u_v: cycle.trace().u_v,
            state: out.state as u8,
            fault_bits: cycle.fault_bits(),
        };
        if replayed.u_v.to_bits() != at.u_v.to_bits()
            || replayed.state != at.state
            || replayed.fault_bits != at.fault_bits
        {
            return Ok(Outcome::Differs { at: *at, replayed, cycles_identical: n as u64 });
        }
    }
    Ok(Outcome::Identical { cycles: cycles.len() as u64 })
}
