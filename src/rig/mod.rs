//! The simulated test rig behind `ehs-plant`: a valve amplifier with a watchdog, the cylinder of
//! eq. (1) and its sensors, as seen from the CAN bus. Pure logic with an injected clock (every
//! call takes `now_ns`), so the host tests drive it with synthetic frames and a fake clock and
//! the binary only moves frames between it and a socket (docs/ehs-plant.md).
//!
//! It is the one plant behind the codec: `ehs-plant` puts it on a CAN socket, the daemon's sim
//! bus (`bus::SimBus`) drives it in process.
//!
//! Four pacings:
//! - [`Pacing::FreeRunning`]: the plant runs in real time and publishes a sensor pair on every
//!   tick of the 1 kHz grid ([`Rig::on_tick`]).
//! - [`Pacing::Sync`]: the plant runs in real time and publishes when a SYNC frame arrives.
//! - [`Pacing::Lockstep`]: simulated time advances exactly one period per valid setpoint, in the
//!   order of `crate::sim::run` with `delay_samples = 1` (see [`Rig::on_frame`]).
//! - [`Pacing::Driven`]: the owner says when the sensors sample ([`Rig::sample`]) and how far
//!   the plant runs ([`Rig::advance_to`]), on its own clock (the daemon's sim bus).
//!
//! No allocation after [`Rig::new`]: the outgoing queue is a fixed-capacity ring, rejects are
//! counted in the `RxValidator`, events are counters.

mod faults;

pub(crate) use faults::corrupt;
pub use faults::{hpu_off_at, FaultConfig, FaultCounters};

use std::collections::VecDeque;

use serde::Serialize;

use crate::can::{
    next_counter, CanProtocol, Codec, Decoded, FrameKind, PositionSample, PressureSample, RawFrame,
    Reject, RxValidator, ValveMode, ValveSetpoint,
};
use crate::estimator::SensorSample;
use crate::plant::Plant;
use crate::sim::{SensorNoise, SignalPath};

/// Default sample period: 1 ms (1 kHz).
pub const DEFAULT_PERIOD_NS: u64 = 1_000_000;
/// Default valve watchdog: 20 ms without a valid setpoint.
pub const DEFAULT_WATCHDOG_NS: u64 = 20_000_000;

/// When the rig samples and publishes its sensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Pacing {
    /// Every tick of the period grid, in real time.
    FreeRunning,
    /// On every SYNC frame, plant in real time.
    Sync,
    /// One period of simulated time per valid setpoint; no real time, no watchdog.
    Lockstep,
    /// Sampling and time are the owner's: [`Rig::sample`], [`Rig::advance_to`].
    Driven,
}

/// Why the valve has the command it has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandSource {
    /// No valid setpoint yet: fail-safe position.
    Startup,
    /// An enabled `ClosedLoop` setpoint: its command.
    Setpoint,
    /// A setpoint with the enable bit clear or mode `Off`: fail-safe position.
    Disabled,
    /// A setpoint in mode `Safe`: fail-safe position.
    SafeMode,
    /// The watchdog tripped: fail-safe position until a valid enabled setpoint.
    Watchdog,
}

/// Everything the rig needs besides the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigConfig {
    pub protocol: CanProtocol,
    pub pacing: Pacing,
    /// Sample period (ns): the free-running grid and the lockstep step.
    pub period_ns: u64,
    /// Trip after this long without a valid setpoint (ns); `None` = no watchdog. Ignored in
    /// lockstep. Armed by the first valid setpoint.
    pub watchdog_ns: Option<u64>,
    /// A valid setpoint acts on the spool this long after it arrives (bus and amplifier
    /// latency, ns); 0 = at once. Ignored in lockstep. One setpoint is in flight at a time: a
    /// newer one makes a pending one act at once (only a latency of a period or more sees this).
    pub valve_latency_ns: u64,
    /// Spool position the amplifier goes to when not commanded, % of full stroke. The spec
    /// requires centre (0 %, the default); another value only lets a test tell it from a 0 %
    /// command.
    pub fail_safe_pct: f64,
    /// Gaussian sensor noise and its seed (the same generator as `crate::sim::SignalPath`).
    pub noise: SensorNoise,
    pub faults: FaultConfig,
    /// Lockstep only: publish y(t0) on the first SYNC frame instead of at start, so the plant can
    /// start before a controller that opens the cycle with a SYNC. Later SYNCs are ignored, and
    /// so are setpoints before the first SYNC (counted in `setpoints_before_start`): they belong
    /// to a cycle whose start the plant did not see, and stepping on one would put the plant a
    /// period ahead of the controller.
    pub lockstep_start_on_sync: bool,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            protocol: CanProtocol::default(),
            pacing: Pacing::FreeRunning,
            period_ns: DEFAULT_PERIOD_NS,
            watchdog_ns: Some(DEFAULT_WATCHDOG_NS),
            valve_latency_ns: 0,
            fail_safe_pct: 0.0,
            noise: SensorNoise::default(),
            faults: FaultConfig::default(),
            lockstep_start_on_sync: false,
        }
    }
}

/// Reject counts by name, for the status file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RejectCounts {
    pub unknown_id: u64,
    pub wrong_dlc: u64,
    pub bad_crc: u64,
    pub repeated_counter: u64,
    pub skipped_counter: u64,
    pub out_of_range: u64,
    pub sensor_fault: u64,
}

/// The last setpoint accepted, as decoded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SetpointStatus {
    /// % of full spool stroke, as on the bus.
    pub command_pct: f64,
    /// The same in the model's volts (`valve_full_scale_v` = 100 %).
    pub command_v: f64,
    pub enable: bool,
    pub mode: &'static str,
    pub counter: u8,
}

/// Plant state in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StateStatus {
    pub t_s: f64,
    pub x1_m: f64,
    pub x2_mps: f64,
    pub x3_pa: f64,
}

/// What `ehs-plant --status-json` writes at exit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RigStatus {
    pub pacing: Pacing,
    pub frames_received: u64,
    pub setpoints_accepted: u64,
    pub syncs_accepted: u64,
    /// Valid frames of other kinds (ignored).
    pub other_frames: u64,
    pub rejects: RejectCounts,
    /// Setpoints inferred lost from counter skips.
    pub setpoints_lost: u64,
    pub position_frames_sent: u64,
    pub pressure_frames_sent: u64,
    /// Sensor pairs sampled (published or dropped by fault injection).
    pub samples: u64,
    pub lockstep_steps: u64,
    /// Lockstep with start on SYNC: setpoints ignored because no SYNC had started the plant.
    pub setpoints_before_start: u64,
    pub watchdog_trips: u64,
    pub watchdog_tripped: bool,
    /// The spool demand applied now, in the plant model's volts and in % of stroke.
    pub applied_command_v: f64,
    pub applied_command_pct: f64,
    pub command_source: CommandSource,
    /// The HPU is off now (`FaultConfig::hpu_off_s`): p_S reads the tank pressure.
    pub hpu_off: bool,
    pub last_setpoint: Option<SetpointStatus>,
    pub faults: FaultCounters,
    pub state: StateStatus,
}

/// The rig. See the module docs for the pacings and docs/ehs-plant.md for the timing contract.
pub struct Rig {
    cfg: RigConfig,
    codec: Codec,
    rx: RxValidator,
    plant: Plant,
    signals: SignalPath,
    /// Time the plant state refers to (CLOCK_MONOTONIC ns); unused in lockstep.
    t_ns: u64,
    applied_v: f64,
    source: CommandSource,
    /// A setpoint that arrived but acts only at this time (`valve_latency_ns`).
    pending: Option<(u64, f64, CommandSource)>,
    last_setpoint: Option<ValveSetpoint>,
    /// Last valid setpoint (ns); `None` until the first one (watchdog not armed).
    last_valid_ns: Option<u64>,
    tripped: bool,
    trips: u64,
    counters: [u8; 2],
    frame_seq: u64,
    frozen: Option<(SensorSample, f64)>,
    outbox: VecDeque<(u64, RawFrame)>,
    outbox_cap: usize,
    /// Lockstep: y(t0) has been published.
    started: bool,
    n: Counts,
    fc: FaultCounters,
}

#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    frames_received: u64,
    setpoints: u64,
    syncs: u64,
    other: u64,
    position_sent: u64,
    pressure_sent: u64,
    samples: u64,
    lockstep_steps: u64,
    before_start: u64,
}

impl Rig {
    /// A rig at CLOCK_MONOTONIC `now_ns` with the plant at its initial state. In lockstep it
    /// publishes the initial sample y(t0) at once (queued for [`Rig::pop_due`]).
    pub fn new(cfg: RigConfig, plant: Plant, now_ns: u64) -> Result<Self, String> {
        let codec = Codec::new(cfg.protocol).map_err(|e| format!("CAN protocol: {e}"))?;
        if cfg.period_ns == 0 {
            return Err("period must be > 0".into());
        }
        if !(cfg.fail_safe_pct.is_finite() && cfg.fail_safe_pct.abs() <= 100.0) {
            return Err(format!(
                "fail-safe position must be within ±100 %, got {}",
                cfg.fail_safe_pct
            ));
        }
        cfg.faults.validate()?;
        // Room for every pair still in flight during the delay, plus slack for bursts.
        let outbox_cap = 2 * (cfg.faults.delay_ns / cfg.period_ns) as usize + 64;
        let mut rig = Self {
            codec,
            rx: RxValidator::new(codec),
            signals: SignalPath::new(codec, cfg.noise),
            plant,
            t_ns: now_ns,
            applied_v: codec.v_from_pct(cfg.fail_safe_pct),
            source: CommandSource::Startup,
            pending: None,
            last_setpoint: None,
            last_valid_ns: None,
            tripped: false,
            trips: 0,
            counters: [0; 2],
            frame_seq: 0,
            frozen: None,
            outbox: VecDeque::with_capacity(outbox_cap),
            outbox_cap,
            started: false,
            n: Counts::default(),
            fc: FaultCounters::default(),
            cfg,
        };
        if cfg.pacing == Pacing::Lockstep && !cfg.lockstep_start_on_sync {
            rig.start_lockstep(now_ns);
        }
        Ok(rig)
    }

    fn start_lockstep(&mut self, now_ns: u64) {
        self.started = true;
        self.publish(now_ns);
    }

    pub fn config(&self) -> &RigConfig {
        &self.cfg
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The command the valve is driven with now (V).
    pub fn applied_command_v(&self) -> f64 {
        self.applied_v
    }

    pub fn command_source(&self) -> CommandSource {
        self.source
    }

    pub fn watchdog_tripped(&self) -> bool {
        self.tripped
    }

    pub fn watchdog_trips(&self) -> u64 {
        self.trips
    }

    pub fn validator(&self) -> &RxValidator {
        &self.rx
    }

    /// The last valid setpoint, as decoded.
    pub fn last_setpoint(&self) -> Option<ValveSetpoint> {
        self.last_setpoint
    }

    /// Valid setpoints, SYNCs and other valid frames received (the status file's counts).
    pub fn frames_accepted(&self) -> (u64, u64, u64) {
        (self.n.setpoints, self.n.syncs, self.n.other)
    }

    /// Position frames published (a sample each; fault-dropped ones not counted).
    pub fn samples_published(&self) -> u64 {
        self.n.position_sent
    }

    pub fn fault_counters(&self) -> FaultCounters {
        self.fc
    }

    /// One received frame at `now_ns` (frames must come in time order).
    ///
    /// - Valve setpoint (valid per `RxValidator`): in real-time pacings the plant is first
    ///   integrated up to `now_ns` with the old command, then the new one applies (zero-order
    ///   hold with the true switching time) and the watchdog is fed. In lockstep: first the
    ///   sample of the current state x(t_k) is published, then the plant advances exactly one
    ///   period with this command u_k. So after the initial y(t0), setpoint k answers with
    ///   y(t_k): the controller's step k+1 sees the sample of step k, as in `sim::run`.
    /// - SYNC (sync pacing): integrate to `now_ns` and publish. In lockstep with
    ///   `lockstep_start_on_sync`, the first SYNC publishes y(t0); otherwise SYNC is ignored there.
    /// - Invalid frames are counted and change nothing.
    pub fn on_frame(&mut self, now_ns: u64, f: &RawFrame) {
        self.n.frames_received += 1;
        match self.rx.accept(f) {
            Ok(Decoded::Valve(sp)) => self.on_setpoint(now_ns, sp),
            Ok(Decoded::Sync) => {
                self.n.syncs += 1;
                match self.cfg.pacing {
                    Pacing::Sync => {
                        self.advance_to(now_ns);
                        self.publish(now_ns);
                    }
                    Pacing::Lockstep if !self.started => self.start_lockstep(now_ns),
                    _ => {}
                }
            }
            Ok(_) => self.n.other += 1,
            Err(_) => {}
        }
    }

    fn on_setpoint(&mut self, now_ns: u64, sp: ValveSetpoint) {
        self.n.setpoints += 1;
        self.last_setpoint = Some(sp);
        let (u, source) = self.command_for(&sp);
        if self.cfg.pacing == Pacing::Lockstep {
            if !self.started {
                // Only with start on SYNC (else y(t0) went out at start): a cycle begun
                // before this plant listened. Stepping on it would put the plant one period
                // ahead of the controller (measured in tests/vm/20: 2.3 µm off ehs-sim).
                self.n.before_start += 1;
                return;
            }
            self.publish(now_ns);
            self.applied_v = u;
            self.source = source;
            self.plant.step(u, self.cfg.period_ns as f64 * 1e-9);
            self.n.lockstep_steps += 1;
            return;
        }
        self.advance_to(now_ns);
        self.last_valid_ns = Some(now_ns);
        if self.tripped && sp.enable {
            self.tripped = false;
        }
        let (u, source) =
            if self.tripped { (self.fail_safe_v(), CommandSource::Watchdog) } else { (u, source) };
        if self.cfg.valve_latency_ns == 0 {
            self.applied_v = u;
            self.source = source;
        } else {
            // One setpoint in flight at a time: one still pending acts now, overtaken.
            if let Some((_, v, s)) = self.pending.take() {
                self.applied_v = v;
                self.source = s;
            }
            self.pending = Some((now_ns + self.cfg.valve_latency_ns, u, source));
        }
    }

    /// The amplifier's fail-safe spool position as the plant's input (V).
    fn fail_safe_v(&self) -> f64 {
        self.codec.v_from_pct(self.cfg.fail_safe_pct)
    }

    /// The amplifier's reading of a setpoint: the one rule of `ValveSetpoint::drive_pct`. The %
    /// becomes the plant's input through `valve_full_scale_v` (100 %), and the true K_sv makes
    /// it a spool position.
    fn command_for(&self, sp: &ValveSetpoint) -> (f64, CommandSource) {
        match (sp.drive_pct(), sp.mode) {
            (Some(pct), _) => (self.codec.v_from_pct(pct), CommandSource::Setpoint),
            (None, ValveMode::Safe) if sp.enable => (self.fail_safe_v(), CommandSource::SafeMode),
            (None, _) => (self.fail_safe_v(), CommandSource::Disabled),
        }
    }

    /// A tick of the period grid at `tick_ns` (real-time pacings): integrate up to it, run the
    /// watchdog, and in free-running pacing publish a sensor pair. No-op in lockstep.
    pub fn on_tick(&mut self, tick_ns: u64) {
        if matches!(self.cfg.pacing, Pacing::Lockstep | Pacing::Driven) {
            return;
        }
        self.advance_to(tick_ns);
        if self.cfg.pacing == Pacing::FreeRunning {
            self.publish(tick_ns);
        }
    }

    /// Driven pacing: samples the sensors now and queues their frames for [`Rig::pop_due`].
    pub fn sample(&mut self, now_ns: u64) {
        self.publish(now_ns);
    }

    /// Integrates the plant from the rig's time to `now_ns` with the applied command, tripping
    /// the watchdog at its exact moment and applying a pending setpoint at its own on the way.
    /// No-op in lockstep (a setpoint steps the plant there).
    pub fn advance_to(&mut self, now_ns: u64) {
        if self.cfg.pacing == Pacing::Lockstep || now_ns <= self.t_ns {
            return;
        }
        if let (Some(wd), Some(last), false) =
            (self.cfg.watchdog_ns, self.last_valid_ns, self.tripped)
        {
            let trip_at = last.saturating_add(wd);
            if now_ns > trip_at {
                self.integrate_to(trip_at);
                self.tripped = true;
                self.trips += 1;
                self.pending = None;
                self.applied_v = self.fail_safe_v();
                self.source = CommandSource::Watchdog;
            }
        }
        self.integrate_to(now_ns);
    }

    fn integrate_to(&mut self, t_ns: u64) {
        if let Some((at, u, source)) = self.pending {
            if at <= t_ns {
                self.step_to(at);
                self.applied_v = u;
                self.source = source;
                self.pending = None;
            }
        }
        self.step_to(t_ns);
    }

    fn step_to(&mut self, t_ns: u64) {
        if t_ns > self.t_ns {
            self.plant.step(self.applied_v, (t_ns - self.t_ns) as f64 * 1e-9);
            self.t_ns = t_ns;
        }
    }

    /// Samples the sensors and queues a position and a pressure frame for `now_ns` (+ delay).
    fn publish(&mut self, now_ns: u64) {
        self.n.samples += 1;
        let t = self.plant.t_s;
        let faults = self.cfg.faults;
        if faults.drop_sensors_after_s.is_some_and(|d| t >= d) {
            self.fc.dropped_samples += 1;
            return;
        }
        let values = self.plant.sensors();
        let freeze = faults.freeze_after_s.is_some_and(|s| t >= s);
        let (sample, p_s) = match (freeze, self.frozen) {
            (true, Some(frozen)) => {
                self.fc.frozen_samples += 1;
                frozen
            }
            _ => {
                let s = (self.signals.read(&values), values.p_s_pa);
                if freeze {
                    self.frozen = Some(s);
                    self.fc.frozen_samples += 1;
                }
                s
            }
        };
        let pos = PositionSample { position_m: sample.position_m, sensor_fault: false, counter: 0 };
        // HPU off: the supply line reads the tank pressure p_r (the plant still has its supply;
        // this exercises the controller's p_S interlock, not the hydraulics of a stopped pump).
        let p_s = if faults.hpu_off(t) {
            self.fc.hpu_off_samples += 1;
            self.plant.params().pr_pa
        } else {
            p_s
        };
        let pre = PressureSample {
            p_a_pa: sample.p_a_pa,
            p_b_pa: sample.p_b_pa,
            p_s_pa: p_s,
            counter: 0,
        };
        let release = now_ns.saturating_add(faults.delay_ns);
        let f = self.sealed(FrameKind::Position, |c, k| {
            c.encode_position(&PositionSample { counter: k, ..pos }).frame
        });
        self.enqueue(release, f);
        self.n.position_sent += 1;
        let f = self.sealed(FrameKind::Pressure, |c, k| {
            c.encode_pressure(&PressureSample { counter: k, ..pre }).frame
        });
        self.enqueue(release, f);
        self.n.pressure_sent += 1;
    }

    /// Encodes one sensor frame with its kind's alive counter, applying the counter and
    /// corruption faults by the frame's sequence number (1-based, both kinds together).
    fn sealed(&mut self, kind: FrameKind, encode: impl Fn(&Codec, u8) -> RawFrame) -> RawFrame {
        self.frame_seq += 1;
        let slot = (kind == FrameKind::Pressure) as usize;
        let faults = self.cfg.faults;
        let counter = if faults::every(faults.stale_counter_every, self.frame_seq) {
            // Repeat the previous counter of this kind (the receiver sees a stale frame).
            self.fc.stale_frames += 1;
            self.counters[slot].wrapping_sub(1) & 0x0F
        } else {
            let c = self.counters[slot];
            self.counters[slot] = next_counter(c);
            c
        };
        let mut f = encode(&self.codec, counter);
        if faults::every(faults.corrupt_every, self.frame_seq) {
            faults::corrupt(&mut f);
            self.fc.corrupted_frames += 1;
        }
        f
    }

    fn enqueue(&mut self, release_ns: u64, f: RawFrame) {
        if self.outbox.len() < self.outbox_cap {
            self.outbox.push_back((release_ns, f));
        } else {
            self.fc.outbox_overflow += 1;
        }
    }

    /// The next frame due at `now_ns`, oldest first.
    pub fn pop_due(&mut self, now_ns: u64) -> Option<RawFrame> {
        match self.outbox.front() {
            Some(&(release, _)) if release <= now_ns => self.outbox.pop_front().map(|(_, f)| f),
            _ => None,
        }
    }

    /// When the next queued frame becomes due (CLOCK_MONOTONIC ns), if any is queued.
    pub fn next_release_ns(&self) -> Option<u64> {
        self.outbox.front().map(|&(t, _)| t)
    }

    /// Counters and state for the status file (allocates nothing, but call it off the hot path).
    pub fn status(&self) -> RigStatus {
        let r = self.rx.rejects();
        let x = self.plant.state();
        RigStatus {
            pacing: self.cfg.pacing,
            frames_received: self.n.frames_received,
            setpoints_accepted: self.n.setpoints,
            syncs_accepted: self.n.syncs,
            other_frames: self.n.other,
            rejects: RejectCounts {
                unknown_id: r.get(Reject::UnknownId),
                wrong_dlc: r.get(Reject::WrongDlc),
                bad_crc: r.get(Reject::BadCrc),
                repeated_counter: r.get(Reject::RepeatedCounter),
                skipped_counter: r.get(Reject::SkippedCounter),
                out_of_range: r.get(Reject::OutOfRange),
                sensor_fault: r.get(Reject::SensorFault),
            },
            setpoints_lost: self.rx.lost(),
            position_frames_sent: self.n.position_sent,
            pressure_frames_sent: self.n.pressure_sent,
            samples: self.n.samples,
            lockstep_steps: self.n.lockstep_steps,
            setpoints_before_start: self.n.before_start,
            watchdog_trips: self.trips,
            watchdog_tripped: self.tripped,
            applied_command_v: self.applied_v,
            applied_command_pct: self.codec.pct_from_v(self.applied_v),
            command_source: self.source,
            hpu_off: self.cfg.faults.hpu_off(self.plant.t_s),
            last_setpoint: self.last_setpoint.map(|s| SetpointStatus {
                command_pct: s.command_pct,
                command_v: self.codec.v_from_pct(s.command_pct),
                enable: s.enable,
                mode: s.mode.name(),
                counter: s.counter,
            }),
            faults: self.fc,
            state: StateStatus { t_s: self.plant.t_s, x1_m: x[0], x2_mps: x[1], x3_pa: x[2] },
        }
    }
}

/// A `ValveSetpoint` frame for tools and tests (`ehs-plant encode-setpoint`).
pub fn encode_setpoint(protocol: &CanProtocol, sp: &ValveSetpoint) -> Result<RawFrame, String> {
    let codec = Codec::new(*protocol).map_err(|e| format!("CAN protocol: {e}"))?;
    let e = codec.encode_valve(sp);
    if e.clamped {
        return Err(format!("command {} % is outside ±100 % of the spool stroke", sp.command_pct));
    }
    Ok(e.frame)
}

/// `ID#HEX` as `cansend` takes it and `candump -L` prints it (standard ids as 3 hex digits).
pub fn cansend_text(f: &RawFrame) -> String {
    let mut s = if f.id <= 0x7FF {
        format!("{:03X}#", f.id)
    } else {
        format!("{:08X}#", f.id & 0x1FFF_FFFF)
    };
    for b in f.payload() {
        s.push_str(&format!("{b:02X}"));
    }
    s
}

/// Parses `ID#HEX`, alone or at the end of a `candump -L` line (`(ts) vcan0 181#00..`).
pub fn parse_cansend_text(line: &str) -> Option<RawFrame> {
    let word = line.split_whitespace().last()?;
    let (id, hex) = word.split_once('#')?;
    let mut raw_id = u32::from_str_radix(id, 16).ok()?;
    if id.len() > 3 {
        raw_id |= crate::can::CAN_EFF_FLAG;
    }
    if hex.len() % 2 != 0 || hex.len() > 16 {
        return None;
    }
    let mut bytes = [0u8; 8];
    for (i, b) in bytes.iter_mut().enumerate().take(hex.len() / 2) {
        *b = u8::from_str_radix(hex.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    RawFrame::from_slice(raw_id, &bytes[..hex.len() / 2])
}
