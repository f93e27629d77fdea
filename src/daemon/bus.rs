//! What the loop talks to: a small frame-in, frame-out trait, the SocketCAN adapter, and the
//! built-in simulation bus (an in-process plant behind the same CAN codec).
//!
//! The cycle code only sees [`Bus`]; it cannot tell the simulation from a real bus.

use serde::Serialize;

use crate::can::{
    Codec, Decoded, PositionSample, PressureSample, RawFrame, Reject, RxValidator, ValveMode,
    ValveSetpoint,
};
use crate::canbus::{CanBus, CanBusError, CanStats, SendOutcome};
use crate::load::Load;
use crate::plant::{Plant, State};
use crate::rt::{monotonic_now, sleep_until};

use crate::config::{SimConfig, SimSensors};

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
    pub command_v: f64,
    pub enable: bool,
    pub mode: &'static str,
    pub counter: u8,
}

impl From<ValveSetpoint> for ValveRecord {
    fn from(s: ValveSetpoint) -> Self {
        Self { command_v: s.command_v, enable: s.enable, mode: s.mode.name(), counter: s.counter }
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

/// The built-in simulation bus: a [`Plant`] run in process, sampled into encoded
/// `SensorPosition`/`SensorPressure` frames and driven by decoded `ValveSetpoint` frames.
///
/// The valve follows `command_v` only with `enable` set in mode ClosedLoop or Test; disabled,
/// Off or Safe put it at the safe command. Without a new frame it holds the last one.
pub struct SimBus {
    plant: Plant,
    codec: Codec,
    valve_rx: RxValidator,
    safe_command_v: f64,
    /// The command the plant integrates (V).
    applied_v: f64,
    /// The command before the last valve frame, still applied for `valve_latency_s`.
    prev_applied_v: f64,
    valve_latency_s: f64,
    /// The last valve frame enabled closed-loop (or test) control.
    follows: bool,
    pos_counter: u8,
    pres_counter: u8,
    queue: [RawFrame; QUEUE],
    head: usize,
    len: usize,
    stop_after_s: Option<f64>,
    corrupt_every: Option<u64>,
    /// Sensor sample period (s): `advance` samples once per period it covers.
    sensor_period_s: f64,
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
    dt_s: f64,
    next_ns: u64,
}

impl SimBus {
    /// A plant from `[sim]`, at rest at `initial_position_m`. `safe_command_v` is where the
    /// simulated valve goes when disabled or in Safe mode.
    pub fn new(sim: &SimConfig, codec: Codec, safe_command_v: f64) -> Result<Self, String> {
        let truth = sim.plant.with_uncertainty(&sim.uncertainty);
        let load = Load::from_spec(&sim.load).map_err(|e| format!("sim.{e}"))?;
        let plant = Plant::new(truth, load, State::new(sim.initial_position_m, 0.0, 0.0));
        let mut bus = Self {
            plant,
            codec,
            valve_rx: RxValidator::new(codec),
            safe_command_v,
            applied_v: safe_command_v,
            follows: false,
            prev_applied_v: safe_command_v,
            valve_latency_s: sim.valve_latency_s,
            pos_counter: 0,
            pres_counter: 0,
            queue: [RawFrame::default(); QUEUE],
            head: 0,
            len: 0,
            stop_after_s: sim.stop_sensors_after_s,
            corrupt_every: sim.corrupt_every,
            sensor_period_s: 1e-3,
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
        bus.update_record();
        Ok(bus)
    }

    /// Sensors sample every `period_s` of plant time (default 1 ms; set it to the loop period).
    pub fn with_sensor_period(mut self, period_s: f64) -> Self {
        assert!(period_s > 0.0 && period_s.is_finite(), "sensor period must be positive");
        self.sensor_period_s = period_s;
        self
    }

    /// Sensor pacing: the simulated sensors sample every `period_ns` of real time on their own
    /// clock (first sample one period after the first wait); `advance` is then not needed.
    pub fn self_clocked(mut self, period_ns: u64) -> Self {
        self.self_clock = Some(SelfClock { period_ns, dt_s: period_ns as f64 * 1e-9, next_ns: 0 });
        self
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The command the simulated valve applies now (V).
    pub fn applied_command_v(&self) -> f64 {
        self.applied_v
    }

    pub fn record(&self) -> SimRecord {
        self.rec
    }

    fn update_record(&mut self) {
        self.rec.plant_t_s = self.plant.t_s;
        self.rec.plant_position_m = self.plant.position_m();
        self.rec.plant_velocity_mps = self.plant.velocity_mps();
        self.rec.plant_load_pressure_pa = self.plant.load_pressure_pa();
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

    /// Samples the sensors now and queues their frames (unless stopped by fault injection).
    fn emit_sensors(&mut self) {
        if let Some(t) = self.stop_after_s {
            if self.plant.t_s > t {
                self.rec.sensors_stopped = true;
                return;
            }
        }
        let v = self.plant.sensors();
        let pos = PositionSample {
            position_m: v.position_m,
            sensor_fault: false,
            counter: self.pos_counter,
        };
        let pre = PressureSample {
            p_a_pa: v.p_a_pa,
            p_b_pa: v.p_b_pa,
            p_s_pa: v.p_s_pa,
            counter: self.pres_counter,
        };
        self.pos_counter = crate::can::next_counter(self.pos_counter);
        self.pres_counter = crate::can::next_counter(self.pres_counter);
        let mut pf = self.codec.encode_position(&pos).frame;
        self.rec.sensor_samples += 1;
        if let Some(n) = self.corrupt_every {
            if self.rec.sensor_samples % n == 0 {
                pf.data[0] ^= 0x01;
                self.rec.corrupted_frames += 1;
            }
        }
        self.push(pf);
        self.push(self.codec.encode_pressure(&pre).frame);
        self.rec.last_sensor_t_s = self.plant.t_s;
    }

    fn step_plant(&mut self, dt_s: f64) {
        self.plant.step(self.applied_v, dt_s);
        if self.follows {
            self.rec.driven_steps += 1;
        }
        self.update_record();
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
        match self.valve_rx.accept(frame) {
            Ok(Decoded::Valve(s)) => {
                self.rec.valve_frames += 1;
                self.rec.last_valve = Some(s.into());
                self.follows =
                    s.enable && matches!(s.mode, ValveMode::ClosedLoop | ValveMode::Test);
                self.prev_applied_v = self.applied_v;
                self.applied_v = if self.follows { s.command_v } else { self.safe_command_v };
            }
            Ok(Decoded::Sync) => {
                self.rec.sync_frames += 1;
                if self.sensors == SimSensors::OnSync {
                    // Sample now; the answer is on the bus by the next cycle.
                    let before = self.len;
                    self.emit_sensors();
                    let mut out = [RawFrame::default(); 2];
                    let mut n = 0;
                    while self.len > before && n < 2 {
                        // The two frames just pushed are at the back of the ring.
                        let i = (self.head + self.len - 1) % QUEUE;
                        out[1 - n] = self.queue[i];
                        self.len -= 1;
                        n += 1;
                    }
                    if n == 2 {
                        self.pending = Some(out);
                    }
                }
            }
            Ok(Decoded::Status(_)) => self.rec.status_frames += 1,
            Ok(_) => {}
            Err(Reject::UnknownId) => {}
            Err(_) => self.rec.valve_rejects += 1,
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
            self.step_plant(clk.dt_s);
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
        let n = ((dt_s / self.sensor_period_s).round() as u64).max(1);
        let h = dt_s / n as f64;
        if let Some([a, b]) = self.pending.take() {
            self.push(a);
            self.push(b);
        }
        for i in 0..n {
            if self.sensors == SimSensors::FreeRunning {
                self.emit_sensors();
            }
            let lat = self.valve_latency_s.min(h);
            if i == 0 && lat > 0.0 {
                // The new command reaches the valve `lat` into the period (bus + amplifier).
                let new = self.applied_v;
                self.applied_v = self.prev_applied_v;
                self.plant.step(self.applied_v, lat);
                self.applied_v = new;
                self.prev_applied_v = new;
                self.step_plant(h - lat);
            } else {
                self.step_plant(h);
            }
        }
    }

    fn report(&self) -> serde_json::Value {
        serde_json::json!({ "kind": "sim", "sim": self.rec })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bus() -> SimBus {
        SimBus::new(&SimConfig::default(), Codec::default(), 0.0).unwrap()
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
            b.send(&c.encode_valve(&ValveSetpoint { command_v: v, enable, mode, counter }).frame);
            b.applied_command_v()
        };
        assert_eq!(send(&mut b, 5.0, false, ValveMode::ClosedLoop, 0), 0.0);
        assert!((send(&mut b, 5.0, true, ValveMode::ClosedLoop, 1) - 5.0).abs() < 1e-2);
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
        let mut b = SimBus::new(&sim, Codec::default(), 0.0).unwrap();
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
