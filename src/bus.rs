//! What the loop talks to: a small frame-in, frame-out trait, the SocketCAN adapter, and the
//! built-in simulation bus (an in-process plant behind the same CAN codec).
//!
//! The cycle code only sees [`Bus`]; it cannot tell the simulation from a real bus.

use serde::Serialize;

use crate::can::{Codec, Decoded, RawFrame, Reject, ValveSetpoint};
use crate::can_socket::{CanBus, CanBusError, CanStats, SendOutcome};
use crate::load::Load;
use crate::plant::{Plant, State};
use crate::rig::{CommandSource, FaultConfig, Pacing, Rig, RigConfig};
use crate::rt::{monotonic_now, sleep_until};
use crate::sim::SensorNoise;

use crate::config::{SimConfig, SimSensors};
use crate::cycle::Cycle;

/// Most frames drained in one cycle; a flood beyond it waits for the next cycle (counted).
pub const MAX_FRAMES_PER_CYCLE: usize = 64;

/// Hands the cycle every queued frame, at most [`MAX_FRAMES_PER_CYCLE`]; `true` when that
/// budget ran out with frames still queued. The run loop and `ehs-sim replay` both drain so.
#[inline]
pub fn drain<B: Bus>(bus: &mut B, cycle: &mut Cycle) -> bool {
    for _ in 0..MAX_FRAMES_PER_CYCLE {
        match bus.recv() {
            Some(f) => cycle.on_frame(&f),
            None => return false,
        }
    }
    true
}

/// A non-blocking frame bus. Every method is hot-path safe: no allocation, no locks, no logs.
pub trait Bus {
    /// The next received frame, or `None` when nothing is queued. Never blocks.
    fn recv(&mut self) -> Option<RawFrame>;
    /// Queues one frame; a full queue or a downed link is reported, never waited for.
    fn send(&mut self, frame: &RawFrame) -> SendOutcome;
    /// Waits until a frame can be read (true) or CLOCK_MONOTONIC reaches `deadline_ns` (false).
    fn wait_readable_until(&mut self, deadline_ns: u64) -> bool;
    /// Simulation only: `dt_s` of plant time passes under the last valve command, after the
    /// sensors are sampled (their frames are readable at once, i.e. one sample late by the
    /// time the controller uses them). A real bus ignores it: its plant runs by itself.
    fn advance(&mut self, _dt_s: f64) {}
    /// Counters for the status report (outside the loop; may allocate).
    fn report(&self) -> serde_json::Value;
}

/// [`CanBus`] as a [`Bus`]: I/O errors are counted in its [`CanStats`] and never block.
#[derive(Debug)]
pub struct CanBusAdapter {
    bus: CanBus,
    /// Failed ppoll calls (treated as "nothing readable").
    wait_errors: u64,
}

impl CanBusAdapter {
    /// Opens `ifname`, receives only the sensor frames of `codec`, asks for error frames.
    pub fn open(ifname: &str, codec: &Codec) -> Result<Self, CanBusError> {
        let bus = CanBus::open(ifname)?;
        let p = codec.protocol();
        bus.set_filters(&[p.position_id, p.pressure_id])?;
        bus.enable_error_frames()?;
        Ok(Self { bus, wait_errors: 0 })
    }

    pub fn stats(&self) -> CanStats {
        self.bus.stats()
    }
}

impl Bus for CanBusAdapter {
    fn recv(&mut self) -> Option<RawFrame> {
        // An error is counted in CanStats::rx_errors; treat it as "nothing more this cycle".
        self.bus.recv_raw().unwrap_or_default()
    }

    fn send(&mut self, frame: &RawFrame) -> SendOutcome {
        // Other send errors are counted in CanStats::tx_errors; report them as a drop.
        self.bus.send_raw(frame).unwrap_or(SendOutcome::Dropped)
    }

    fn wait_readable_until(&mut self, deadline_ns: u64) -> bool {
        match self.bus.wait_readable_until(deadline_ns) {
            Ok(r) => r,
            Err(_) => {
                self.wait_errors += 1;
                false
            }
        }
    }

    fn report(&self) -> serde_json::Value {
        serde_json::json!({
            "kind": "can",
            "interface": self.bus.ifname(),
            "stats": self.bus.stats(),
            "bus_off": self.bus.is_bus_off(),
            "wait_errors": self.wait_errors,
        })
    }
}

/// Received-frame queue capacity of the sim bus: two frames per sample, 32 samples (a 32 ms
/// stall); beyond it the oldest are dropped and the controller sees a counter skip.
const QUEUE: usize = 64;

/// The valve setpoint as the simulated amplifier last received it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ValveRecord {
    /// % of full spool stroke, as on the bus.
    pub command_pct: f64,
    /// The same in the model's volts (`valve_full_scale_v` = 100 %).
    pub command_v: f64,
    pub enable: bool,
    pub mode: &'static str,
    pub counter: u8,
}

impl ValveRecord {
    fn new(s: ValveSetpoint, codec: &Codec) -> Self {
        Self {
            command_pct: s.command_pct,
            command_v: codec.v_from_pct(s.command_pct),
            enable: s.enable,
            mode: s.mode.name(),
            counter: s.counter,
        }
    }
}

/// What the sim bus saw, for the status report and the tests.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimRecord {
    /// Sensor samples emitted (one position and one pressure frame each).
    pub sensor_samples: u64,
    /// Position frames sent with a flipped bit (`corrupt_every`).
    pub corrupted_frames: u64,
    /// Plant time of the last emitted sensor sample (s).
    pub last_sensor_t_s: f64,
    pub sensors_stopped: bool,
    pub valve_frames: u64,
    /// Valve frames the amplifier refused (CRC, counter, range).
    pub valve_rejects: u64,
    pub sync_frames: u64,
    pub status_frames: u64,
    /// Plant steps run with the valve enabled (closed loop or test).
    pub driven_steps: u64,
    /// The last valve frame received (None before the first).
    pub last_valve: Option<ValveRecord>,
    /// Plant time (s) and true state at the end.
    pub plant_t_s: f64,
    pub plant_position_m: f64,
    pub plant_velocity_mps: f64,
    pub plant_load_pressure_pa: f64,
}

/// The built-in simulation bus: the rig of `ehs-plant` ([`Rig`], the one plant behind the
/// codec: amplifier, plant, sensors) run in process in [`Pacing::Driven`] on this bus's clock.
///
/// The amplifier applies the one rule of `ValveSetpoint::drive_pct` (docs/can-protocol.md):
/// only `enable` with mode ClosedLoop drives the spool to the frame's %, anything else puts it
/// at its fail-safe position, centre (0 %). It maps % to the plant's input through
/// `valve_full_scale_v` (100 %), so the plant's own K_sv (with `[sim.uncertainty]`) turns it into
/// the spool position and a K_sv error stays a gain error. Without a new frame it holds the last
/// one (no watchdog: the loop itself drives this bus). p_S can be dropped with `[sim] hpu_off_s`.
///
/// What is this bus's own: the clock (plant time advances by [`Bus::advance`], or by the
/// sensors' own clock with sensor pacing), when the sensors sample (every period, or on SYNC),
/// the daemon's receive queue (drop-oldest, like a full kernel queue) and the `[sim]
/// corrupt_every` injection (every N-th position frame).
pub struct SimBus {
    rig: Rig,
    codec: Codec,
    /// Plant time (ns since start).
    t_ns: u64,
    queue: [RawFrame; QUEUE],
    head: usize,
    len: usize,
    corrupt_every: Option<u64>,
    /// Sensor sample period (ns): `advance` samples once per period it covers.
    sensor_period_ns: u64,
    sensors: SimSensors,
    /// On-SYNC sensors: the sample taken at the last SYNC, readable from the next `advance`.
    pending: Option<[RawFrame; 2]>,
    /// Sensor pacing: the sensors run on their own clock with this period (ns).
    self_clock: Option<SelfClock>,
    rec: SimRecord,
}

#[derive(Debug, Clone, Copy)]
struct SelfClock {
    period_ns: u64,
    next_ns: u64,
}

/// Seconds to ns, rounded.
fn ns(t_s: f64) -> u64 {
    (t_s * 1e9).round() as u64
}

impl SimBus {
    /// A plant from `[sim]`, at rest at `initial_position_m`, spool at its fail-safe centre.
    pub fn new(sim: &SimConfig, codec: Codec) -> Result<Self, String> {
        let truth = sim.plant.with_uncertainty(&sim.uncertainty);
        let load = Load::from_spec(&sim.load).map_err(|e| format!("sim.{e}"))?;
        let plant = Plant::new(truth, load, State::new(sim.initial_position_m, 0.0, 0.0));
        let bus = Self {
            rig: Self::rig(sim, codec, plant, 1_000_000)?,
            codec,
            t_ns: 0,
            queue: [RawFrame::default(); QUEUE],
            head: 0,
            len: 0,
            corrupt_every: sim.corrupt_every,
            sensor_period_ns: 1_000_000,
            sensors: sim.sensors,
            pending: None,
            self_clock: None,
            rec: SimRecord {
                sensor_samples: 0,
                corrupted_frames: 0,
                last_sensor_t_s: f64::NAN,
                sensors_stopped: false,
                valve_frames: 0,
                valve_rejects: 0,
                sync_frames: 0,
                status_frames: 0,
                driven_steps: 0,
                last_valve: None,
                plant_t_s: 0.0,
                plant_position_m: 0.0,
                plant_velocity_mps: 0.0,
                plant_load_pressure_pa: 0.0,
            },
        };
        Ok(bus)
    }

    /// The rig for `[sim]`: driven, no watchdog, centre fail-safe, no sensor noise (the codec's
    /// quantisation only).
    fn rig(sim: &SimConfig, codec: Codec, plant: Plant, period_ns: u64) -> Result<Rig, String> {
        let cfg = RigConfig {
            protocol: *codec.protocol(),
            pacing: Pacing::Driven,
            period_ns,
            watchdog_ns: None,
            valve_latency_ns: ns(sim.valve_latency_s),
            fail_safe_pct: 0.0,
            noise: SensorNoise::default(),
            faults: FaultConfig {
                drop_sensors_after_s: sim.stop_sensors_after_s,
                hpu_off_s: sim.hpu_off_window(),
                ..FaultConfig::default()
            },
            lockstep_start_on_sync: false,
        };
        Rig::new(cfg, plant, 0).map_err(|e| format!("sim: {e}"))
    }

    /// Sensors sample every `period_s` of plant time (default 1 ms; set it to the loop period).
    pub fn with_sensor_period(mut self, period_s: f64) -> Self {
        assert!(period_s > 0.0 && period_s.is_finite(), "sensor period must be positive");
        self.sensor_period_ns = ns(period_s).max(1);
        self
    }

    /// Sensor pacing: the simulated sensors sample every `period_ns` of real time on their own
    /// clock (first sample one period after the first wait); `advance` is then not needed.
    pub fn self_clocked(mut self, period_ns: u64) -> Self {
        self.self_clock = Some(SelfClock { period_ns, next_ns: 0 });
        self
    }

    pub fn plant(&self) -> &Plant {
        self.rig.plant()
    }

    /// The command the simulated valve applies now (V).
    pub fn applied_command_v(&self) -> f64 {
        self.rig.applied_command_v()
    }

    pub fn record(&self) -> SimRecord {
        // The bus's own counts in `rec`; the rest is the rig's, read when asked.
        let mut rec = self.rec;
        let plant = self.rig.plant();
        rec.plant_t_s = plant.t_s;
        rec.plant_position_m = plant.position_m();
        rec.plant_velocity_mps = plant.velocity_mps();
        rec.plant_load_pressure_pa = plant.load_pressure_pa();
        (rec.valve_frames, rec.sync_frames, rec.status_frames) = self.rig.frames_accepted();
        let r = self.rig.validator().rejects();
        rec.valve_rejects =
            Reject::ALL.iter().filter(|&&k| k != Reject::UnknownId).map(|&k| r.get(k)).sum();
        rec.last_valve = self.rig.last_setpoint().map(|s| ValveRecord::new(s, &self.codec));
        rec.sensors_stopped = self.rig.fault_counters().dropped_samples > 0;
        rec
    }

    fn push(&mut self, f: RawFrame) {
        if self.len == QUEUE {
            // Full: drop the oldest, as a kernel receive queue would drop the newest; either
            // way the controller sees a counter skip.
            self.head = (self.head + 1) % QUEUE;
            self.len -= 1;
        }
        self.queue[(self.head + self.len) % QUEUE] = f;
        self.len += 1;
    }

    /// Samples the sensors now; returns their frames (none when stopped by fault injection).
    fn sample(&mut self) -> Option<[RawFrame; 2]> {
        let before = self.rig.samples_published();
        self.rig.sample(self.t_ns);
        let mut out = [RawFrame::default(); 2];
        let mut n = 0;
        while let Some(f) = self.rig.pop_due(self.t_ns) {
            out[n.min(1)] = f;
            n += 1;
        }
        if self.rig.samples_published() == before || n != 2 {
            return None;
        }
        self.rec.sensor_samples += 1;
        if let Some(every) = self.corrupt_every {
            if self.rec.sensor_samples % every == 0 {
                crate::rig::corrupt(&mut out[0]);
                self.rec.corrupted_frames += 1;
            }
        }
        self.rec.last_sensor_t_s = self.rig.plant().t_s;
        Some(out)
    }

    /// Samples the sensors and queues their frames for the loop.
    fn emit_sensors(&mut self) {
        if let Some([a, b]) = self.sample() {
            self.push(a);
            self.push(b);
        }
    }

    /// `dt_ns` of plant time under the applied command.
    fn step_plant(&mut self, dt_ns: u64) {
        let driven = self.rig.command_source() == CommandSource::Setpoint;
        self.t_ns += dt_ns;
        self.rig.advance_to(self.t_ns);
        if driven {
            self.rec.driven_steps += 1;
        }
    }
}

impl Bus for SimBus {
    fn recv(&mut self) -> Option<RawFrame> {
        if self.len == 0 {
            return None;
        }
        let f = self.queue[self.head];
        self.head = (self.head + 1) % QUEUE;
        self.len -= 1;
        Some(f)
    }

    fn send(&mut self, frame: &RawFrame) -> SendOutcome {
        let sync = matches!(self.codec.decode(frame), Ok(Decoded::Sync));
        self.rig.on_frame(self.t_ns, frame);
        if sync && self.sensors == SimSensors::OnSync {
            // Sample now; the answer is on the bus by the next cycle.
            self.pending = self.sample().or(self.pending);
        }
        SendOutcome::Sent
    }

    fn wait_readable_until(&mut self, deadline_ns: u64) -> bool {
        if self.len > 0 {
            return true;
        }
        let Some(mut clk) = self.self_clock else {
            // Driven by `advance`: nothing arrives while the loop waits.
            sleep_until(deadline_ns);
            return self.len > 0;
        };
        if clk.next_ns == 0 {
            clk.next_ns = monotonic_now() + clk.period_ns;
        }
        loop {
            if clk.next_ns > deadline_ns {
                self.self_clock = Some(clk);
                sleep_until(deadline_ns);
                return false;
            }
            sleep_until(clk.next_ns);
            // Sample, then integrate the period that follows, as in `advance`.
            self.emit_sensors();
            self.step_plant(clk.period_ns);
            clk.next_ns += clk.period_ns;
            if self.len > 0 {
                self.self_clock = Some(clk);
                return true;
            }
        }
    }

    fn advance(&mut self, dt_s: f64) {
        if self.self_clock.is_some() {
            return;
        }
        // The sensors are free-running: after a stall of several periods the loop finds a
        // sample from every period queued, the newest one period old.
        let dt_ns = ns(dt_s);
        let n = (dt_ns as f64 / self.sensor_period_ns as f64).round().max(1.0) as u64;
        if let Some([a, b]) = self.pending.take() {
            self.push(a);
            self.push(b);
        }
        for i in 0..n {
            if self.sensors == SimSensors::FreeRunning {
                self.emit_sensors();
            }
            // The sub-periods end on the ns grid of `dt`, whatever its rounding.
            self.step_plant(dt_ns * (i + 1) / n - dt_ns * i / n);
        }
    }

    fn report(&self) -> serde_json::Value {
        serde_json::json!({ "kind": "sim", "sim": self.record() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::{RxValidator, ValveMode};

    fn bus() -> SimBus {
        SimBus::new(&SimConfig::default(), Codec::default()).unwrap()
    }

    #[test]
    fn advance_emits_one_sample_late_frames() {
        let mut b = bus();
        assert_eq!(b.recv(), None, "no frames before the first sample");
        b.advance(1e-3);
        let codec = Codec::default();
        let p = codec.decode(&b.recv().unwrap()).unwrap();
        let Decoded::Position(p) = p else { panic!("position first, got {p:?}") };
        assert!((p.position_m - 0.02).abs() < 1e-7, "sampled before the step: {}", p.position_m);
        assert!(matches!(codec.decode(&b.recv().unwrap()), Ok(Decoded::Pressure(_))));
        assert_eq!(b.recv(), None);
        assert!((b.plant().t_s - 1e-3).abs() < 1e-12);
    }

    #[test]
    fn a_stall_queues_one_sample_per_period() {
        let mut b = bus();
        b.advance(3e-3);
        let codec = Codec::default();
        let mut positions = Vec::new();
        while let Some(f) = b.recv() {
            if let Ok(Decoded::Position(p)) = codec.decode(&f) {
                positions.push((p.counter, p.position_m));
            }
        }
        assert_eq!(positions.iter().map(|p| p.0).collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!(b.record().sensor_samples, 3);
        assert!((b.plant().t_s - 3e-3).abs() < 1e-12);
    }

    #[test]
    fn valve_follows_only_when_enabled_in_closed_loop() {
        let mut b = bus();
        let c = Codec::default();
        let send = |b: &mut SimBus, v: f64, enable: bool, mode: ValveMode, counter: u8| {
            let sp = ValveSetpoint { counter, ..c.setpoint_v(v, enable, mode) };
            b.send(&c.encode_valve(&sp).frame);
            b.applied_command_v()
        };
        assert_eq!(send(&mut b, 5.0, false, ValveMode::ClosedLoop, 0), 0.0);
        assert!((send(&mut b, 5.0, true, ValveMode::ClosedLoop, 1) - 5.0).abs() < 1e-2);
        assert!(
            (b.record().last_valve.unwrap().command_pct
                - 100.0 * 5.0 / c.protocol().valve_full_scale_v)
                .abs()
                < 1e-4
        );
        assert_eq!(send(&mut b, 5.0, true, ValveMode::Safe, 2), 0.0);
        assert_eq!(send(&mut b, 5.0, true, ValveMode::Off, 3), 0.0);
        // A repeated counter is refused by the amplifier: it holds the last good command.
        assert_eq!(send(&mut b, 7.0, true, ValveMode::ClosedLoop, 3), 0.0);
        assert_eq!(b.record().valve_rejects, 1);
        assert_eq!(b.record().last_valve.unwrap().mode, "Off");
    }

    #[test]
    fn fault_injection_stops_and_corrupts() {
        let sim = SimConfig {
            stop_sensors_after_s: Some(0.0025),
            corrupt_every: Some(2),
            ..SimConfig::default()
        };
        let mut b = SimBus::new(&sim, Codec::default()).unwrap();
        let mut v = RxValidator::new(Codec::default());
        let mut bad = 0;
        for _ in 0..10 {
            b.advance(1e-3);
            while let Some(f) = b.recv() {
                bad += v.accept(&f).is_err() as u32;
            }
        }
        let r = b.record();
        assert_eq!(r.sensor_samples, 3, "samples at t = 0, 1, 2 ms only");
        assert!(r.sensors_stopped);
        assert_eq!((r.corrupted_frames, bad), (1, 1));
        assert_eq!(v.rejects().get(Reject::BadCrc), 1);
    }
}
