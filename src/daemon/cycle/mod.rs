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
//!   pressure beyond its limit, a non-finite estimate, a sensor-pacing timeout, or (if so
//!   configured) a PPC envelope violation. Every cycle from then on sends the safe setpoint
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
mod timing;
mod trace;

pub use crate::telemetry::codes::{controller_code, DaemonState, FaultKind};
pub use operator::{Applied, Garbage, LoopCommand};
use timing::EstimateTiming;
pub use trace::Trace;

use serde::Serialize;

use crate::can::{
    next_counter, Codec, ControllerStatus, Decoded, FrameKind, PositionSample, PressureSample,
    RawFrame, RejectCounters, RxValidator, ValveMode, ValveSetpoint,
};
use crate::control::{saturate, AnyController, Controller};
use crate::estimator::{Estimator, SensorSample};
use crate::reference::{Demand, Reference};

use super::stats::TrackingStats;
use crate::config::{AxisConfig, EnvelopeAction, LimitsConfig};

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
        Ok(Self {
            cfg,
            codec,
            rx: RxValidator::new(codec),
            estimator: Estimator::new(c.model, c.estimator, cfg.dt_s),
            controller: c.controller.build(&c.model),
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
        let sat = saturate(cmd.u_v, self.cfg.command_max_v);
        // On the bus in % of spool stroke; the model's volts stay inside the law.
        let sp = self.codec.setpoint_v(sat.u_v, true, ValveMode::ClosedLoop);
        // The estimator is told the command the valve will really get (after quantisation).
        self.estimator.applied(self.codec.v_from_pct(self.codec.quantise_valve(&sp).command_pct));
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
mod tests {
    use super::*;
    use crate::can::{Reject, ValveMode};

    /// Synthetic sensors: position/pressure frames with running counters.
    struct Sensors {
        codec: Codec,
        pc: u8,
        qc: u8,
    }

    impl Sensors {
        fn new() -> Self {
            Self { codec: Codec::default(), pc: 0, qc: 0 }
        }
        fn position(&mut self, x: f64) -> RawFrame {
            let f = self
                .codec
                .encode_position(&PositionSample {
                    position_m: x,
                    sensor_fault: false,
                    counter: self.pc,
                })
                .frame;
            self.pc = next_counter(self.pc);
            f
        }
        fn pressure(&mut self, pa: f64, pb: f64) -> RawFrame {
            let f = self
                .codec
                .encode_pressure(&PressureSample {
                    p_a_pa: pa,
                    p_b_pa: pb,
                    p_s_pa: 10e6,
                    counter: self.qc,
                })
                .frame;
            self.qc = next_counter(self.qc);
            f
        }
    }

    /// A cycle that enables by itself (`safety.start_enabled = true`, a test bench): these
    /// tests are about the loop; the operator's enable has its own tests.
    fn cycle(toml: &str) -> Cycle {
        let mut c = AxisConfig::from_toml(toml).unwrap();
        c.safety.start_enabled = true;
        Cycle::new(&c).unwrap()
    }

    /// A cycle as installed: the valve stays off until an `Enable`.
    fn cycle_disabled(toml: &str) -> Cycle {
        Cycle::new(&AxisConfig::from_toml(toml).unwrap()).unwrap()
    }

    /// Runs cycle `k` with the given frames.
    fn run(c: &mut Cycle, k: u64, frames: &[RawFrame]) -> CycleOutput {
        c.begin(k);
        for f in frames {
            c.on_frame(f);
        }
        c.finish()
    }

    fn decode_valve(c: &Cycle, f: &RawFrame) -> ValveSetpoint {
        match c.codec().decode(f) {
            Ok(Decoded::Valve(v)) => v,
            other => panic!("not a valve frame: {other:?}"),
        }
    }

    #[test]
    fn waits_disabled_until_both_sensors_are_fresh() {
        let mut c = cycle("");
        let mut s = Sensors::new();
        let out = run(&mut c, 0, &[]);
        assert_eq!(out.state, DaemonState::WaitingForSensors);
        assert!(!decode_valve(&c, &out.valve).enable);
        // Position alone is not enough.
        let out = run(&mut c, 1, &[s.position(0.02)]);
        assert_eq!(out.state, DaemonState::WaitingForSensors);
        assert_eq!(decode_valve(&c, &out.valve).mode, ValveMode::Off);
        let out = run(&mut c, 2, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::Enabled);
        let v = decode_valve(&c, &out.valve);
        assert!(v.enable && v.mode == ValveMode::ClosedLoop);
        assert_eq!(c.enabled_cycle(), Some(2));
    }

    #[test]
    fn installed_default_stays_off_with_fresh_sensors_until_enable() {
        let mut c = cycle_disabled("");
        let mut s = Sensors::new();
        for k in 0..50 {
            let out = run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
            assert_eq!(out.state, DaemonState::WaitingForSensors, "cycle {k}");
            assert!(!decode_valve(&c, &out.valve).enable);
            assert!(c.ready_to_run(), "ready to enable (systemd READY=1), cycle {k}");
        }
        assert!(c.apply(LoopCommand::Enable).ok);
        let out = run(&mut c, 50, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::Enabled);
        assert!(decode_valve(&c, &out.valve).enable);
    }

    #[test]
    fn reset_clears_the_fault_but_does_not_enable() {
        let mut c = cycle("");
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert!(c.apply(LoopCommand::Interlock).ok);
        assert!(!c.apply(LoopCommand::Enable).ok, "enable refused while latched");
        let a = c.apply(LoopCommand::ResetFault);
        assert!(a.ok, "{}", a.message);
        assert!(a.message.contains("ehs-ctl enable"), "{}", a.message);
        for k in 1..30 {
            let out = run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
            assert_eq!(out.state, DaemonState::WaitingForSensors, "cycle {k}: no re-enable");
            assert!(!decode_valve(&c, &out.valve).enable);
        }
        assert!(c.apply(LoopCommand::Enable).ok);
        assert_eq!(
            run(&mut c, 30, &[s.position(0.02), s.pressure(5e6, 5e6)]).state,
            DaemonState::Enabled
        );
    }

    #[test]
    fn reset_is_refused_while_a_daemon_or_supervisor_limit_is_violated() {
        // Issue 14: interlocked at 32.3 mm against supervisor max_m = 0.015, reset at 32.8 mm.
        let mut c = cycle(
            "[supervisor.position]\nmax_m = 0.015\nhysteresis_m = 0.002\n\
             [supervisor.pressure]\nmax_pa = 10e6\nhysteresis_pa = 1e6\n",
        );
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.0323), s.pressure(5e6, 5e6)]);
        assert!(c.apply(LoopCommand::Interlock).ok);
        run(&mut c, 1, &[s.position(0.0328), s.pressure(5e6, 5e6)]);
        let a = c.apply(LoopCommand::ResetFault);
        assert!(!a.ok);
        assert!(a.message.contains("supervisor.position.max_m"), "{}", a.message);
        let (x, at) = a.refusal.unwrap();
        assert!((x - 0.0328).abs() < 1e-6 && (at - 0.013).abs() < 1e-12, "{x} {at}");
        // Inside max_m but not yet re-armed (the hysteresis band): still refused.
        run(&mut c, 2, &[s.position(0.014), s.pressure(5e6, 5e6)]);
        assert!(!c.apply(LoopCommand::ResetFault).ok);
        // Position fine, pressure above the supervisor's re-arm level.
        run(&mut c, 3, &[s.position(0.01), s.pressure(9.5e6, 1e6)]);
        let a = c.apply(LoopCommand::ResetFault);
        assert!(!a.ok && a.message.contains("supervisor.pressure.max_pa"), "{}", a.message);
        assert_eq!(a.refusal, Some((9.5e6, 9e6)));
        run(&mut c, 4, &[s.position(0.01), s.pressure(5e6, 5e6)]);
        let a = c.apply(LoopCommand::ResetFault);
        assert!(a.ok, "{}", a.message);
        assert_eq!(a.refusal, None);
    }

    #[test]
    fn supply_window_checks_both_bounds_and_nan_only_when_configured() {
        let mut l = LimitsConfig::default();
        assert_eq!(supply_violation(&l, 0.0), None, "off when absent");
        l.supply_min_pa = Some(8e6);
        l.supply_max_pa = Some(12e6);
        assert_eq!(supply_violation(&l, 10e6), None);
        assert_eq!(supply_violation(&l, 8e6), None, "the bound itself is inside");
        assert!(supply_violation(&l, 7.9e6).unwrap().0.contains("supply_min_pa"));
        assert_eq!(supply_violation(&l, 12.1e6).map(|v| v.1), Some(12e6));
        assert!(supply_violation(&l, f64::NAN).is_some(), "NaN is outside");
    }

    #[test]
    fn a_supervisor_limit_that_does_not_interlock_does_not_block_reset() {
        let mut c = cycle("[supervisor.position]\nmax_m = 0.015\naction = \"hold\"\n");
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.03), s.pressure(5e6, 5e6)]);
        assert!(c.apply(LoopCommand::Interlock).ok);
        assert!(c.apply(LoopCommand::ResetFault).ok);
    }

    #[test]
    fn a_codec_clamp_counts_as_saturation() {
        // Issue 14: full scale 10 V beside command_max_v 1612 V (validation now refuses it; the
        // cycle still counts a clamp as saturation, as the docs tell operators to watch).
        let mut cfg = AxisConfig::from_toml(
            "[reference]\nkind = \"constant\"\nposition_m = 0.024\nblend_s = 0\n",
        )
        .unwrap();
        cfg.can.valve_full_scale_v = 10.0;
        cfg.safety.start_enabled = true;
        let mut c = Cycle::new(&cfg).unwrap();
        let mut s = Sensors { codec: *c.codec(), pc: 0, qc: 0 };
        let mut u = 0.0f64;
        for k in 0..20 {
            let out = run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
            u = u.max(c.codec().v_from_pct(out.setpoint.command_pct).abs());
        }
        let n = c.counters();
        assert!(u > 10.0 && u < cfg.command_max_v(), "controller not saturated: {u} V");
        assert!(n.valve_encode_clamped > 0, "{n:?}");
        assert!(n.saturated_cycles >= n.valve_encode_clamped, "{n:?}");
    }

    #[test]
    fn bumpless_start_from_the_measured_position() {
        // The demand starts at the measured 30 mm, not at the waveform's 0: the first error is ~0.
        let mut c = cycle("");
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.03), s.pressure(5e6, 5e6)]);
        let e = c.tracking().summary().max_abs_m;
        assert!(e < 1e-4, "first tracking error {e} m (30 mm without the blend)");
        // Without the blend the same start is 30 mm off.
        let mut c = cycle("[reference]\nkind = \"paper_low\"\nblend_s = 0.0\n");
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.03), s.pressure(5e6, 5e6)]);
        assert!(c.tracking().summary().max_abs_m > 0.02);
    }

    #[test]
    fn valve_counter_increments_every_cycle() {
        let mut c = cycle("");
        let codec = Codec::default();
        let counters: Vec<u8> = (0..20)
            .map(|k| match codec.decode(&run(&mut c, k, &[]).valve) {
                Ok(Decoded::Valve(v)) => v.counter,
                other => panic!("{other:?}"),
            })
            .collect();
        for w in counters.windows(2) {
            assert_eq!(w[1], next_counter(w[0]));
        }
    }

    #[test]
    fn stale_sensor_faults_after_n_cycles_and_latches() {
        let mut c = cycle("[safety]\nstale_cycles = 3\n");
        let mut s = Sensors::new();
        for k in 0..10 {
            assert_eq!(
                run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]).state,
                DaemonState::Enabled
            );
        }
        // Last fresh position in cycle 9; pressure keeps coming.
        for k in 10..=12 {
            let out = run(&mut c, k, &[s.pressure(5e6, 5e6)]);
            assert_eq!(out.state, DaemonState::Enabled, "age {} <= 3 is tolerated", k - 9);
        }
        let out = run(&mut c, 13, &[s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::Fault);
        assert_eq!(c.fault(), Some(FaultKind::StalePosition));
        assert_eq!(c.fault_cycle(), Some(13));
        let v = decode_valve(&c, &out.valve);
        assert_eq!((v.enable, v.mode, v.command_pct), (false, ValveMode::Safe, 0.0));
        // Fresh sensors again do not clear the latch.
        let out = run(&mut c, 14, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::Fault);
        assert_eq!(decode_valve(&c, &out.valve).mode, ValveMode::Safe);
    }

    #[test]
    fn missed_cycles_age_the_samples() {
        let mut c = cycle("");
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        // The pacer skipped cycles 1..=4: the held samples are 5 periods old.
        assert_eq!(run(&mut c, 5, &[]).state, DaemonState::Fault);
    }

    #[test]
    fn a_stall_of_more_than_max_missed_periods_latches_stall() {
        let on = || [DaemonState::Enabled, DaemonState::Fault];
        for (missed, toml, want) in [
            (40, "", on()[0]),
            (41, "", on()[1]),
            (16, "[safety]\nmax_missed_periods = 15\n", on()[1]),
            (100, "[safety]\nmax_missed_periods = 0\n", on()[0]),
        ] {
            let mut c = cycle(toml);
            let mut s = Sensors::new();
            for k in 0..3 {
                run(&mut c, k, &[s.position(0.02), s.pressure(5e6, 5e6)]);
            }
            assert_eq!(c.state(), DaemonState::Enabled);
            // Fresh samples after the stall: only the missed periods can trip.
            let out = run(&mut c, 3 + missed, &[s.position(0.02), s.pressure(5e6, 5e6)]);
            assert_eq!(out.state, want, "{missed} missed periods, config {toml:?}");
            if want == DaemonState::Fault {
                assert_eq!(c.fault(), Some(FaultKind::Stall));
                assert!(!out.setpoint.enable, "the safe setpoint in the same cycle");
            }
        }
    }

    #[test]
    fn limits_trip_in_any_state() {
        let mut c =
            cycle("[reference]\nkind = \"hold_present\"\n[limits]\nposition_max_m = 0.05\n");
        let mut s = Sensors::new();
        run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        assert_eq!(
            run(&mut c, 1, &[s.position(0.051), s.pressure(5e6, 5e6)]).state,
            DaemonState::Fault
        );
        assert_eq!(c.fault(), Some(FaultKind::PositionLimit));

        let mut c = cycle("[limits]\npressure_max_pa = 8e6\n");
        let mut s = Sensors::new();
        let out = run(&mut c, 0, &[s.position(0.02), s.pressure(9e6, 1e6)]);
        assert_eq!(out.state, DaemonState::Fault, "never enabled beyond a limit");
        assert_eq!(c.fault(), Some(FaultKind::PressureLimit));
        assert_eq!(c.fault_bits(), FaultKind::PressureLimit.bit());
    }

    #[test]
    fn corrupt_frames_are_counted_and_tolerated() {
        let mut c = cycle("");
        let mut s = Sensors::new();
        for k in 0..30 {
            let mut p = s.position(0.02);
            if k % 3 == 2 {
                p.data[1] ^= 0x40;
            }
            let out = run(&mut c, k, &[p, s.pressure(5e6, 5e6), RawFrame::new(0x123, 2, [0; 8])]);
            assert_eq!(out.state, DaemonState::Enabled, "cycle {k}");
        }
        assert_eq!(c.rejects().get(Reject::BadCrc), 10);
        assert_eq!(c.rejects().get(Reject::UnknownId), 30);
        assert_eq!(c.rejects().get(Reject::SkippedCounter), 9, "each corrupted frame leaves a gap");
        assert_eq!(c.counters().held_sample_cycles, 10);
    }

    #[test]
    fn envelope_violation_can_fault() {
        // A demand far from the measured position with no blend: e/rho is out of bounds at once.
        let toml = "[reference]\nkind = \"constant\"\nposition_m = 0.12\nblend_s = 0.0\n[limits]\nposition_max_m = 0.15\n[safety]\nenvelope_violation = \"fault\"\n";
        let mut c = cycle(toml);
        let mut s = Sensors::new();
        let out = run(&mut c, 0, &[s.position(0.0), s.pressure(5e6, 5e6)]);
        assert_eq!(out.state, DaemonState::Fault);
        assert_eq!(c.fault(), Some(FaultKind::Envelope));
        let mut c = cycle(&toml.replace("\"fault\"", "\"count\""));
        let mut s = Sensors::new();
        assert_eq!(
            run(&mut c, 0, &[s.position(0.0), s.pressure(5e6, 5e6)]).state,
            DaemonState::Enabled
        );
        assert_eq!(c.counters().envelope_violations, 1);
    }

    #[test]
    fn sensor_timeout_faults_only_when_enabled() {
        let mut c = cycle("");
        let mut s = Sensors::new();
        c.begin(0);
        c.sensor_timeout();
        assert_eq!(c.finish().state, DaemonState::WaitingForSensors);
        run(&mut c, 1, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        c.begin(2);
        c.sensor_timeout();
        assert_eq!(c.finish().state, DaemonState::Fault);
        assert_eq!(c.fault(), Some(FaultKind::SensorTimeout));
    }

    #[test]
    fn shutdown_sends_safe_setpoint_and_status_reports_state() {
        let mut c = cycle("[loop]\nstatus_every_cycles = 10\n");
        let mut s = Sensors::new();
        let out = run(&mut c, 0, &[s.position(0.02), s.pressure(5e6, 5e6)]);
        let status = out.status.expect("first cycle sends a status frame");
        match c.codec().decode(&status) {
            Ok(Decoded::Status(st)) => assert_eq!(st.state, DaemonState::Enabled as u8),
            other => panic!("{other:?}"),
        }
        assert!(run(&mut c, 1, &[s.position(0.02), s.pressure(5e6, 5e6)]).status.is_none());
        let out = c.shutdown_output();
        let v = decode_valve(&c, &out.valve);
        assert_eq!((v.enable, v.mode), (false, ValveMode::Safe));
    }
}
