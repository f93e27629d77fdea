//! One control cycle and the safety state machine, as pure logic: frames in, frames out, time
//! as a cycle index. No clock, no I/O, no allocation; the run loop and the tests drive it.
//!
//! Per cycle: [`Cycle::begin`] → [`Cycle::on_frame`] for every received frame →
//! [`Cycle::finish`] (or [`Cycle::sensor_timeout`] first, in sensor pacing) → send the frames
//! of the returned [`CycleOutput`]. [`Cycle::shutdown_output`] gives the safe setpoint to send
//! on the way out.
//!
//! States: Init → WaitingForSensors → Enabled → Fault (latched).
//! - WaitingForSensors: valve disabled (mode Off, command `safe_command_v`) until a position
//!   and a pressure frame arrived in the same cycle. Then the estimator and controller are
//!   reset and the reference is started at the measured position (bumpless blend).
//! - Enabled: estimate (one-sample-late measurement), control, saturate, send with enable set.
//! - Fault: a sensor stale for more than `stale_cycles` cycles, a measured position or chamber
//!   pressure beyond its limit, a non-finite estimate, a sensor-pacing timeout, a runaway
//!   latched by the PPC law, or (if so configured) a PPC envelope violation. Every cycle from then on sends the safe setpoint
//!   (mode Safe, enable false, command `safe_command_v`). An operator `reset` (ehs-ctl)
//!   clears it once the cause is gone (daemon and supervisor limits); the valve then stays off
//!   until `ehs-ctl enable`, which re-enables through the bumpless start.
//! - Start: with `safety.start_enabled = false` (the default) the valve stays off after a start
//!   until `ehs-ctl enable`; `true` enables by itself once sensors are fresh (test benches).
//!
//! Operator and supervisor commands ([`operator`]) are applied between cycles: disable and
//! enable, reset, hold/release of the reference, interlock, and bumpless switches of
//! controller, gains and reference.

mod operator;
pub mod stats;
mod timing;
mod trace;
pub mod translate;

pub use crate::telemetry::codes::{controller_code, DaemonState, FaultKind};
pub use operator::{Applied, Garbage, LoopCommand};
use timing::EstimateTiming;
pub use trace::Trace;

use serde::Serialize;

use crate::can::{
    next_counter, Codec, ControllerStatus, Decoded, FrameKind, PositionSample, PressureSample,
    RawFrame, RejectCounters, RxValidator, ValveMode, ValveSetpoint,
};
use crate::control::valve_lead::ValveLead;
use crate::control::{saturate, AnyController, Controller};
use crate::estimator::{Estimator, SensorSample};
use crate::reference::{Demand, Reference};

use crate::config::{AxisConfig, EnvelopeAction, LimitsConfig};
use stats::TrackingStats;

/// Everything the cycle needs from the config (copied; no allocation per cycle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleConfig {
    pub dt_s: f64,
    pub stale_cycles: u32,
    /// 0 = off.
    pub max_missed_periods: u32,
    pub safe_command_v: f64,
    pub command_max_v: f64,
    pub limits: LimitsConfig,
    pub envelope: EnvelopeAction,
    /// ControllerStatus every N cycles (0 = never).
    pub status_every_cycles: u32,
    /// The supervisor's interlock limits, where `reset` must find the measurements back.
    pub rearm: RearmBands,
}

/// Where the supervisor's interlocking limits re-arm (`[supervisor]` of the shared config
/// file, which the daemon reads too): inside the limit by its hysteresis. `reset` is refused
/// outside, so a reset never re-enables into a supervisor limit that is still tripped (issue 14:
/// reset at 32.8 mm against `max_m = 0.015` re-enabled, and the supervisor tripped again).
/// `None`: that limit does not interlock (action off, indicate or hold).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RearmBands {
    /// (lowest, highest) measured position, m.
    pub position_m: Option<(f64, f64)>,
    /// Highest chamber pressure max(p_A, p_B), Pa.
    pub pressure_max_pa: Option<f64>,
}

impl RearmBands {
    pub fn of(s: &crate::supervisor::SupervisorConfig) -> Self {
        use crate::supervisor::Action;
        let p = &s.position;
        let q = &s.pressure;
        Self {
            position_m: (p.action == Action::Interlock)
                .then_some((p.min_m + p.hysteresis_m, p.max_m - p.hysteresis_m)),
            pressure_max_pa: (q.action == Action::Interlock).then_some(q.max_pa - q.hysteresis_pa),
        }
    }
}

impl CycleConfig {
    pub fn from_config(c: &AxisConfig) -> Self {
        Self {
            dt_s: c.loop_.dt_s(),
            stale_cycles: c.safety.stale_cycles,
            max_missed_periods: c.safety.max_missed_periods,
            safe_command_v: c.safety.safe_command_v,
            command_max_v: c.command_max_v(),
            limits: c.limits,
            envelope: c.safety.envelope_violation,
            status_every_cycles: c.loop_.status_every_cycles,
            rearm: RearmBands::of(&c.supervisor),
        }
    }
}

/// The `[limits]` supply window p_S violates, if any: (reset's refusal, the limit). NaN is
/// outside.
fn supply_violation(l: &LimitsConfig, p_s_pa: f64) -> Option<(&'static str, f64)> {
    if let Some(lo) = l.supply_min_pa.filter(|&lo| p_s_pa.is_nan() || p_s_pa < lo) {
        return Some((
            "reset refused: supply pressure p_S below limits.supply_min_pa (HPU off?)",
            lo,
        ));
    }
    l.supply_max_pa
        .filter(|&hi| p_s_pa.is_nan() || p_s_pa > hi)
        .map(|hi| ("reset refused: supply pressure p_S above limits.supply_max_pa", hi))
}

/// Frames to send at the end of a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutput {
    pub valve: RawFrame,
    /// What `valve` encodes.
    pub setpoint: ValveSetpoint,
    pub status: Option<RawFrame>,
    pub state: DaemonState,
}

/// Event counters of the cycle (plain fields; read after the loop).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CycleCounters {
    pub cycles: u64,
    pub enabled_cycles: u64,
    pub saturated_cycles: u64,
    pub envelope_violations: u64,
    /// Enabled cycles that ran on a held (not fresh) position or pressure sample.
    pub held_sample_cycles: u64,
    /// Valid frames of a kind the daemon does not consume (SYNC, valve, status echoes).
    pub other_frames: u64,
    /// The valve command hit the codec's ±100 % range.
    pub valve_encode_clamped: u64,
    pub sensor_timeouts: u64,
}

/// The latest valid sample of a sensor and the cycle it arrived in.
#[derive(Debug, Clone, Copy)]
struct Held<T> {
    sample: T,
    cycle: u64,
}

/// The per-cycle logic and safety state machine (see the module doc).
pub struct Cycle {
    cfg: CycleConfig,
    codec: Codec,
    rx: RxValidator,
    estimator: Estimator,
    controller: AnyController,
    /// The filter between the law and the valve the controller asks for (docs/control.md,
    /// "Valve lead").
    lead: Option<ValveLead>,
    reference: Reference,
    state: DaemonState,
    fault: Option<FaultKind>,
    fault_cycle: Option<u64>,
    enabled_cycle: Option<u64>,
    cycle: u64,
    prev_cycle: Option<u64>,
    pos: Option<Held<PositionSample>>,
    pres: Option<Held<PressureSample>>,
    valve_counter: u8,
    status_counter: u8,
    counters: CycleCounters,
    tracking: TrackingStats,
    last_setpoint: ValveSetpoint,
    /// Where the estimate and the newest position sample stand on the pacer's grid.
    timing: EstimateTiming,
    /// `ehs-ctl disable`: stay in WaitingForSensors (valve off) until `enable`.
    operator_disabled: bool,
    /// Frozen demand (supervisor "hold"); the reference is restarted on release.
    hold: Option<Demand>,
    /// Bumpless controller hand-over in progress: blend from the old command.
    transfer: Option<operator::Transfer>,
    /// What this cycle computed, for telemetry.
    trace: Trace,
    /// The numbers of the latest refused command (taken by `apply`).
    refusal: Option<(f64, f64)>,
}

impl Cycle {
    /// Builds codec, validator, estimator, controller and reference from a validated config
    /// (allocates: do it before the loop).
    pub fn new(c: &AxisConfig) -> Result<Self, String> {
        let codec = Codec::new(c.can).map_err(|e| format!("can: {e}"))?;
        let reference = Reference::new(&c.reference).map_err(|e| e.to_string())?;
        let cfg = CycleConfig::from_config(c);
        let controller = c.controller.build(&c.model);
        Ok(Self {
            cfg,
            codec,
            rx: RxValidator::new(codec),
            estimator: Estimator::new(c.model, c.estimator, cfg.dt_s),
            lead: controller.valve_lead(cfg.dt_s),
            controller,
            reference,
            state: DaemonState::Init,
            fault: None,
            fault_cycle: None,
            enabled_cycle: None,
            cycle: 0,
            prev_cycle: None,
            pos: None,
            pres: None,
            valve_counter: 0,
            status_counter: 0,
            counters: CycleCounters::default(),
            tracking: TrackingStats::new(c.loop_.rate_hz),
            last_setpoint: ValveSetpoint::fail_safe(0),
            timing: EstimateTiming::default(),
            operator_disabled: !c.safety.start_enabled,
            hold: None,
            transfer: None,
            trace: Trace::default(),
            refusal: None,
        })
    }

    /// Starts cycle number `index` (the pacer's grid index: it jumps over missed cycles, so
    /// sample ages count real periods).
    #[inline]
    pub fn begin(&mut self, index: u64) {
        self.cycle = index;
    }

    /// One received frame: validated (rejects counted by kind); a valid sensor sample replaces
    /// the held one.
    #[inline]
    pub fn on_frame(&mut self, f: &RawFrame) {
        match self.rx.accept(f) {
            Ok(Decoded::Position(p)) => {
                self.timing.on_position(p.counter, p.position_m);
                self.pos = Some(Held { sample: p, cycle: self.cycle });
            }
            Ok(Decoded::Pressure(p)) => {
                self.timing.on_pressure(p.counter, p.p_a_pa, p.p_b_pa);
                self.pres = Some(Held { sample: p, cycle: self.cycle });
            }
            Ok(_) => self.counters.other_frames += 1,
            Err(_) => {}
        }
    }

    /// Both sensors delivered a valid frame in this cycle.
    #[inline]
    pub fn has_fresh_set(&self) -> bool {
        self.pos.is_some_and(|h| h.cycle == self.cycle)
            && self.pres.is_some_and(|h| h.cycle == self.cycle)
    }

    /// Sensors fresh in this cycle and no fault: the valve is enabled or can be (systemd's
    /// READY=1, `daemon::notify`).
    #[inline]
    pub fn ready_to_run(&self) -> bool {
        self.state != DaemonState::Fault && self.has_fresh_set()
    }

    /// Sensor pacing: the wait for a complete set timed out. A fault once enabled; while
    /// waiting for sensors it only means "still waiting".
    pub fn sensor_timeout(&mut self) {
        self.counters.sensor_timeouts += 1;
        if self.state == DaemonState::Enabled {
            self.latch(FaultKind::SensorTimeout);
        }
    }

    fn latch(&mut self, kind: FaultKind) {
        if self.fault.is_none() {
            self.fault = Some(kind);
            self.fault_cycle = Some(self.cycle);
        }
        self.state = DaemonState::Fault;
    }

    /// Age in cycles of a held sample (`u64::MAX` if none yet).
    fn age(&self, at: Option<u64>) -> u64 {
        at.map_or(u64::MAX, |c| self.cycle.saturating_sub(c))
    }

    /// Checks the freshly received samples against the limits.
    fn check_limits(&mut self) {
        let l = self.cfg.limits;
        if let Some(h) = self.pos.filter(|h| h.cycle == self.cycle) {
            let x = h.sample.position_m;
            if !(l.position_min_m..=l.position_max_m).contains(&x) {
                self.latch(FaultKind::PositionLimit);
            }
        }
        if let Some(h) = self.pres.filter(|h| h.cycle == self.cycle) {
            let s = h.sample;
            if s.p_a_pa > l.pressure_max_pa || s.p_b_pa > l.pressure_max_pa {
                self.latch(FaultKind::PressureLimit);
            } else if supply_violation(&l, s.p_s_pa).is_some() {
                self.latch(FaultKind::SupplyPressure);
            }
        }
    }

    /// Ends the cycle: state machine, estimate, control, and the frames to send.
    pub fn finish(&mut self) -> CycleOutput {
        self.counters.cycles += 1;
        let held = !self.has_fresh_set();
        self.trace.begin(
            self.pos.map_or(0.0, |h| h.sample.position_m),
            self.pres.map_or(0.0, |h| h.sample.p_a_pa),
            self.pres.map_or(0.0, |h| h.sample.p_b_pa),
            held,
        );
        if self.state == DaemonState::Init {
            self.state = DaemonState::WaitingForSensors;
        }
        if self.state != DaemonState::Fault {
            self.check_limits();
        }
        let t_s = self.cycle as f64 * self.cfg.dt_s;
        if self.state == DaemonState::WaitingForSensors
            && self.has_fresh_set()
            && !self.operator_disabled
        {
            let x = self.pos.map_or(0.0, |h| h.sample.position_m);
            self.estimator.reset();
            self.controller.reset();
            if let Some(l) = &mut self.lead {
                l.hold(0.0);
            }
            self.timing.restart(self.cycle);
            self.reference.start(x, t_s);
            self.hold = None;
            self.transfer = None;
            self.enabled_cycle = Some(self.cycle);
            self.prev_cycle = None;
            self.state = DaemonState::Enabled;
        }
        if self.state == DaemonState::Enabled {
            let n = u64::from(self.cfg.stale_cycles);
            if self.age(self.pos.map(|h| h.cycle)) > n {
                self.latch(FaultKind::StalePosition);
            } else if self.age(self.pres.map(|h| h.cycle)) > n {
                self.latch(FaultKind::StalePressure);
            }
        }
        let setpoint = match self.state {
            DaemonState::Enabled => self.control(t_s),
            DaemonState::Fault => self.safe_setpoint(),
            DaemonState::Init | DaemonState::WaitingForSensors => {
                self.codec.setpoint_v(self.cfg.safe_command_v, false, ValveMode::Off)
            }
        };
        self.emit(setpoint)
    }

    /// Enabled: estimate, control, saturate. May latch a fault (then returns the safe setpoint).
    fn control(&mut self, t_s: f64) -> ValveSetpoint {
        let (Some(pos), Some(pres)) = (self.pos, self.pres) else {
            self.latch(FaultKind::StalePosition);
            return self.safe_setpoint();
        };
        let periods = self.prev_cycle.map_or(1, |p| self.cycle.saturating_sub(p).max(1));
        self.prev_cycle = Some(self.cycle);
        let max_missed = u64::from(self.cfg.max_missed_periods);
        if max_missed > 0 && periods - 1 > max_missed {
            // The valve held one command for the whole stall. Beyond what the estimator can
            // bridge (measured: 43 periods bridged, 70 ran away; it propagates at most 50) the
            // estimate no longer describes the plant.
            self.latch(FaultKind::Stall);
            return self.safe_setpoint();
        }
        let now = self.cycle;
        let fresh = (pos.cycle == now, pres.cycle == now);
        let sample = SensorSample {
            position_m: pos.sample.position_m,
            p_a_pa: pres.sample.p_a_pa,
            p_b_pa: pres.sample.p_b_pa,
        };
        let m = self.timing.estimate(&mut self.estimator, now, sample, fresh);
        if !(fresh.0 && fresh.1) {
            self.counters.held_sample_cycles += 1;
        }
        let d = self.hold.unwrap_or_else(|| self.reference.sample(t_s));
        if !(m.x1_m.is_finite()
            && m.x2_mps.is_finite()
            && m.x3_pa.is_finite()
            && d.yd_m.is_finite())
        {
            self.latch(FaultKind::NonFinite);
            return self.safe_setpoint();
        }
        let mut cmd = self.controller.step(&m, &d, periods as f64 * self.cfg.dt_s);
        if let Some(t) = &mut self.transfer {
            cmd.u_v = t.blend(cmd.u_v);
            if t.done() {
                self.transfer = None;
            }
        }
        let u_law_v = cmd.u_v;
        if let Some(l) = &mut self.lead {
            cmd.u_v = l.step(cmd.u_v);
        }
        let sat = saturate(cmd.u_v, self.cfg.command_max_v);
        // On the bus in % of spool stroke; the model's volts stay inside the law.
        let sp = self.codec.setpoint_v(sat.u_v, true, ValveMode::ClosedLoop);
        // The estimator is told the command the valve will really get (after quantisation);
        // behind a lead, the law's command, which the led valve follows.
        let u_applied_v = match self.lead {
            Some(_) => saturate(u_law_v, self.cfg.command_max_v).u_v,
            None => self.codec.v_from_pct(self.codec.quantise_valve(&sp).command_pct),
        };
        self.estimator.applied(u_applied_v, cmd.friction_n);
        // A clamp in the codec (beyond ±100 %) is saturation too, not only a codec count.
        let sat_saturated = sat.saturated || self.codec.encode_valve(&sp).clamped;
        let sig = *self.controller.signals();
        self.trace.record_control(
            &d,
            &m,
            &sig,
            cmd.u_raw_v,
            sat.u_v,
            cmd.saturated || sat_saturated,
        );
        self.counters.enabled_cycles += 1;
        self.counters.saturated_cycles += u64::from(cmd.saturated || sat_saturated);
        self.tracking.record(sig.e_m);
        if sig.envelope_violation {
            self.counters.envelope_violations += 1;
            if self.cfg.envelope == EnvelopeAction::Fault {
                self.latch(FaultKind::Envelope);
                return self.safe_setpoint();
            }
        }
        if sig.runaway {
            // The law centres the valve once latched; the loop makes it a fault the operator
            // sees and resets (the safe setpoint, not a centred valve that may drift).
            self.latch(FaultKind::Runaway);
            return self.safe_setpoint();
        }
        sp
    }

    fn safe_setpoint(&self) -> ValveSetpoint {
        self.codec.setpoint_v(self.cfg.safe_command_v, false, ValveMode::Safe)
    }

    /// Encodes `sp` with the next valve counter, plus the status frame when due.
    fn emit(&mut self, mut sp: ValveSetpoint) -> CycleOutput {
        sp.counter = self.valve_counter;
        self.valve_counter = next_counter(self.valve_counter);
        let enc = self.codec.encode_valve(&sp);
        self.counters.valve_encode_clamped += u64::from(enc.clamped);
        self.last_setpoint = sp;
        self.trace.record_output(
            &sp,
            self.codec.v_from_pct(sp.command_pct),
            self.hold.is_some(),
            self.fault == Some(FaultKind::Interlock),
        );
        let every = u64::from(self.cfg.status_every_cycles);
        let status = (every > 0 && self.counters.cycles % every == 1 % every).then(|| {
            let s = ControllerStatus {
                state: self.state as u8,
                faults: self.fault_bits(),
                counter: self.status_counter,
            };
            self.status_counter = next_counter(self.status_counter);
            self.codec.encode_status(&s)
        });
        CycleOutput { valve: enc.frame, setpoint: sp, status, state: self.state }
    }

    /// The frames to send when stopping (SIGTERM, end of `--duration`): the safe setpoint.
    /// The state is left as it is (a fault stays reported).
    pub fn shutdown_output(&mut self) -> CycleOutput {
        let sp = self.safe_setpoint();
        let mut out = self.emit(sp);
        out.status = None;
        out
    }

    /// A SYNC frame for the start of a cycle.
    pub fn sync_frame(&self) -> RawFrame {
        self.codec.encode_sync()
    }

    pub fn state(&self) -> DaemonState {
        self.state
    }
    pub fn fault(&self) -> Option<FaultKind> {
        self.fault
    }
    pub fn fault_bits(&self) -> u16 {
        self.fault.map_or(0, FaultKind::bit)
    }
    /// Cycle index in which the fault latched.
    pub fn fault_cycle(&self) -> Option<u64> {
        self.fault_cycle
    }
    pub fn enabled_cycle(&self) -> Option<u64> {
        self.enabled_cycle
    }
    /// Cycle index of the last valid frame of each sensor.
    pub fn last_position_cycle(&self) -> Option<u64> {
        self.pos.map(|h| h.cycle)
    }
    pub fn last_pressure_cycle(&self) -> Option<u64> {
        self.pres.map(|h| h.cycle)
    }
    pub fn rejects(&self) -> &RejectCounters {
        self.rx.rejects()
    }
    pub fn validator(&self) -> &RxValidator {
        &self.rx
    }
    pub fn accepted(&self, kind: FrameKind) -> u64 {
        self.rx.accepted(kind)
    }
    pub fn counters(&self) -> &CycleCounters {
        &self.counters
    }
    pub fn tracking(&self) -> &TrackingStats {
        &self.tracking
    }
    pub fn last_setpoint(&self) -> ValveSetpoint {
        self.last_setpoint
    }
    pub fn codec(&self) -> &Codec {
        &self.codec
    }
}

#[cfg(test)]
mod tests;
