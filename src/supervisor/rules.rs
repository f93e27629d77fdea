//! Pure evaluation of the supervisor's limits: telemetry and status samples in, trips and
//! clears out. No clock, no I/O: every call takes the supervisor's `now_ns`.
//!
//! Each limit is a debounced detector with hysteresis: it trips after `debounce_samples`
//! consecutive fresh samples beyond the limit, and re-arms (clears) after as many samples back
//! inside the limit by the hysteresis. A trip is an edge: one trip per excursion, whatever
//! happens in between. Stale telemetry is its own limit, tripped by [`Rules::on_tick`] when no
//! new cycle arrived for `telemetry_timeout_ms`, cleared by the next new cycle.

use crate::telemetry::codes::DaemonState;
use std::collections::VecDeque;

use super::config::{Action, RateLimit, SupervisorConfig};
use crate::telemetry::sample::FLAG_HELD_SAMPLE;
use crate::telemetry::status::ActionLevel;
use crate::telemetry::{StatusSample, TelemetrySample};

const STATE_ENABLED: u8 = DaemonState::Enabled as u8;

/// `v` beyond `max`, NaN included (the safe side).
fn above(v: f64, max: f64) -> bool {
    v.is_nan() || v > max
}

/// The limits, with their bit in `SupervisorHeartbeat::active_limits` (`1 << limit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Limit {
    Position = 0,
    Pressure = 1,
    TrackingError = 2,
    EnvelopeRate = 3,
    OverrunRate = 4,
    /// No new telemetry for `telemetry_timeout_ms`: the daemon is hung or dead.
    Stale = 5,
}

impl Limit {
    pub const COUNT: usize = 6;
    pub const ALL: [Limit; Self::COUNT] = [
        Self::Position,
        Self::Pressure,
        Self::TrackingError,
        Self::EnvelopeRate,
        Self::OverrunRate,
        Self::Stale,
    ];

    pub const fn bit(self) -> u32 {
        1 << self as u8
    }

    pub const fn name(self) -> &'static str {
        match self {
            Self::Position => "position",
            Self::Pressure => "pressure",
            Self::TrackingError => "tracking_error",
            Self::EnvelopeRate => "envelope_rate",
            Self::OverrunRate => "overrun_rate",
            Self::Stale => "stale_telemetry",
        }
    }
}

/// A limit changed state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub limit: Limit,
    /// True: tripped; false: cleared (re-armed).
    pub tripped: bool,
    /// The configured action of the limit.
    pub action: Action,
    /// The value that decided it (m, Pa, 1/s, or ms without telemetry for `Stale`).
    pub value: f64,
    /// The limit it was compared with.
    pub threshold: f64,
}

/// Debounced threshold with hysteresis. `beyond`: the value exceeds the limit; `inside`: it is
/// back inside by the hysteresis (both false: in the hysteresis band, which resets both counts).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Detector {
    debounce: u32,
    over: u32,
    under: u32,
    tripped: bool,
}

impl Detector {
    pub const fn new(debounce: u32) -> Self {
        Self {
            debounce: if debounce == 0 { 1 } else { debounce },
            over: 0,
            under: 0,
            tripped: false,
        }
    }

    pub const fn is_tripped(&self) -> bool {
        self.tripped
    }

    /// One fresh observation; `Some(true)` on the trip, `Some(false)` on the clear.
    pub fn update(&mut self, beyond: bool, inside: bool) -> Option<bool> {
        if self.tripped {
            self.under = if inside { self.under + 1 } else { 0 };
            if self.under >= self.debounce {
                self.tripped = false;
                self.under = 0;
                return Some(false);
            }
        } else {
            self.over = if beyond { self.over + 1 } else { 0 };
            if self.over >= self.debounce {
                self.tripped = true;
                self.over = 0;
                return Some(true);
            }
        }
        None
    }

    /// Trips or clears at once (stale telemetry: the timeout is the debounce).
    fn force(&mut self, tripped: bool) -> Option<bool> {
        self.over = 0;
        self.under = 0;
        (self.tripped != tripped).then(|| {
            self.tripped = tripped;
            tripped
        })
    }
}

/// Rate of a cumulative counter over a sliding window of status samples.
#[derive(Debug, Clone, Default)]
struct RateWindow {
    points: VecDeque<(u64, u64)>,
}

impl RateWindow {
    /// Adds (time, count); returns the rate (1/s) over the window once it spans at least half
    /// of it. A counter that went down (daemon restarted) starts the window afresh.
    fn push(&mut self, t_ns: u64, count: u64, window_ns: u64) -> Option<f64> {
        if let Some(&(t, c)) = self.points.back() {
            if count < c || t_ns <= t {
                self.points.clear();
            }
        }
        self.points.push_back((t_ns, count));
        while let Some(&(t, _)) = self.points.front() {
            if t_ns - t > window_ns && self.points.len() > 2 {
                self.points.pop_front();
            } else {
                break;
            }
        }
        let (t0, c0) = *self.points.front()?;
        let span = t_ns.saturating_sub(t0);
        (span > 0 && span * 2 >= window_ns).then(|| (count - c0) as f64 / (span as f64 * 1e-9))
    }
}

/// Counters of what the rules saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SampleCounts {
    /// New telemetry cycles evaluated.
    pub samples: u64,
    /// Samples published before the supervisor started (the service's history), not evaluated.
    pub history_skipped: u64,
    /// Repeated cycles (not evaluated).
    pub duplicates: u64,
    /// Cycles missing between samples (a slow supervisor or lost samples).
    pub cycles_lost: u64,
    /// The cycle counter went back: the daemon restarted.
    pub daemon_restarts: u64,
    pub status_samples: u64,
}

/// All limits of one supervisor.
#[derive(Debug, Clone)]
pub struct Rules {
    cfg: SupervisorConfig,
    det: [Detector; Limit::COUNT],
    rates: [RateWindow; 2],
    /// Samples with `time_ns` before this are history.
    start_ns: u64,
    last_cycle: Option<u64>,
    last_fresh_ns: Option<u64>,
    last_sample: Option<TelemetrySample>,
    counts: SampleCounts,
    trips: [u64; Limit::COUNT],
}

impl Rules {
    /// Rules for a supervisor started at `start_ns` (CLOCK_MONOTONIC, the clock of
    /// `TelemetrySample::time_ns`).
    pub fn new(cfg: &SupervisorConfig, start_ns: u64) -> Self {
        let det = [
            Detector::new(cfg.position.debounce_samples),
            Detector::new(cfg.pressure.debounce_samples),
            Detector::new(cfg.tracking_error.debounce_samples),
            Detector::new(cfg.envelope_rate.debounce_samples),
            Detector::new(cfg.overrun_rate.debounce_samples),
            Detector::new(1),
        ];
        Self {
            cfg: cfg.clone(),
            det,
            rates: Default::default(),
            start_ns,
            last_cycle: None,
            last_fresh_ns: None,
            last_sample: None,
            counts: SampleCounts::default(),
            trips: [0; Limit::COUNT],
        }
    }

    pub fn action(&self, l: Limit) -> Action {
        match l {
            Limit::Position => self.cfg.position.action,
            Limit::Pressure => self.cfg.pressure.action,
            Limit::TrackingError => self.cfg.tracking_error.action,
            Limit::EnvelopeRate => self.cfg.envelope_rate.action,
            Limit::OverrunRate => self.cfg.overrun_rate.action,
            Limit::Stale => self.cfg.stale_action,
        }
    }

    pub fn is_tripped(&self, l: Limit) -> bool {
        self.det[l as usize].is_tripped()
    }

    /// Bits of the tripped limits (`1 << Limit`).
    pub fn active_bits(&self) -> u32 {
        Limit::ALL.iter().filter(|l| self.is_tripped(**l)).map(|l| l.bit()).sum()
    }

    /// The highest action level in force.
    pub fn level(&self) -> ActionLevel {
        Limit::ALL
            .iter()
            .filter(|l| self.is_tripped(**l))
            .map(|l| self.action(*l).level())
            .max()
            .unwrap_or(ActionLevel::Ok)
    }

    /// True while a tripped limit has the given action.
    pub fn any_tripped_with(&self, action: Action) -> bool {
        Limit::ALL.iter().any(|l| self.is_tripped(*l) && self.action(*l) == action)
    }

    pub fn counts(&self) -> SampleCounts {
        self.counts
    }

    /// Trips so far, per limit.
    pub fn trips(&self, l: Limit) -> u64 {
        self.trips[l as usize]
    }

    /// The last new sample evaluated.
    pub fn last_sample(&self) -> Option<&TelemetrySample> {
        self.last_sample.as_ref()
    }

    /// When the last new cycle arrived (supervisor clock).
    pub fn last_fresh_ns(&self) -> Option<u64> {
        self.last_fresh_ns
    }

    fn step(
        &mut self,
        l: Limit,
        beyond: bool,
        inside: bool,
        value: f64,
        threshold: f64,
        out: &mut Vec<Transition>,
    ) {
        let action = self.action(l);
        if action == Action::Off {
            return;
        }
        if let Some(tripped) = self.det[l as usize].update(beyond, inside) {
            self.record(l, tripped, value, threshold, out);
        }
    }

    fn record(
        &mut self,
        limit: Limit,
        tripped: bool,
        value: f64,
        threshold: f64,
        out: &mut Vec<Transition>,
    ) {
        if tripped {
            self.trips[limit as usize] += 1;
        }
        out.push(Transition { limit, tripped, action: self.action(limit), value, threshold });
    }

    /// One telemetry sample received at `now_ns`. Returns whether it was a new cycle (fresh).
    pub fn on_sample(
        &mut self,
        now_ns: u64,
        s: &TelemetrySample,
        out: &mut Vec<Transition>,
    ) -> bool {
        if s.time_ns < self.start_ns {
            self.counts.history_skipped += 1;
            return false;
        }
        match self.last_cycle {
            Some(c) if s.cycle == c => {
                self.counts.duplicates += 1;
                return false;
            }
            Some(c) if s.cycle < c => self.counts.daemon_restarts += 1,
            Some(c) => self.counts.cycles_lost += s.cycle - c - 1,
            None => {}
        }
        self.last_cycle = Some(s.cycle);
        self.last_fresh_ns = Some(now_ns);
        self.last_sample = Some(*s);
        self.counts.samples += 1;
        if let Some(false) = self.det[Limit::Stale as usize].force(false) {
            self.record(Limit::Stale, false, 0.0, self.cfg.telemetry_timeout_ms, out);
        }

        if s.flags & FLAG_HELD_SAMPLE == 0 {
            let p = self.cfg.position;
            let x = s.x1_meas_m;
            let beyond = !(p.min_m..=p.max_m).contains(&x);
            let inside = x >= p.min_m + p.hysteresis_m && x <= p.max_m - p.hysteresis_m;
            let threshold = if x < p.min_m { p.min_m } else { p.max_m };
            self.step(Limit::Position, beyond, inside, x, threshold, out);

            let q = self.cfg.pressure;
            let pmax = s.p_a_pa.max(s.p_b_pa);
            let pmax = if s.p_a_pa.is_nan() || s.p_b_pa.is_nan() { f64::NAN } else { pmax };
            self.step(
                Limit::Pressure,
                above(pmax, q.max_pa),
                pmax <= q.max_pa - q.hysteresis_pa,
                pmax,
                q.max_pa,
                out,
            );
        }
        if s.state == STATE_ENABLED {
            let t = self.cfg.tracking_error;
            let e = s.e_m.abs();
            self.step(
                Limit::TrackingError,
                above(e, t.max_m),
                e <= t.max_m - t.hysteresis_m,
                e,
                t.max_m,
                out,
            );
        }
        true
    }

    /// One status sample (10 Hz): the envelope-violation and overrun rates.
    pub fn on_status(&mut self, s: &StatusSample, out: &mut Vec<Transition>) {
        if s.time_ns < self.start_ns {
            return;
        }
        self.counts.status_samples += 1;
        let specs: [(Limit, RateLimit, u64); 2] = [
            (Limit::EnvelopeRate, self.cfg.envelope_rate, s.envelope_violations),
            (Limit::OverrunRate, self.cfg.overrun_rate, s.overruns),
        ];
        for (k, (l, r, count)) in specs.into_iter().enumerate() {
            let window_ns = (r.window_s * 1e9) as u64;
            if let Some(rate) = self.rates[k].push(s.time_ns, count, window_ns) {
                self.step(l, rate > r.max_per_s, rate <= r.max_per_s, rate, r.max_per_s, out);
            }
        }
    }

    /// The passage of time: trips `Stale` once no new cycle arrived for `telemetry_timeout_ms`
    /// (only after the first one: a daemon that has not started yet is not stale).
    pub fn on_tick(&mut self, now_ns: u64, out: &mut Vec<Transition>) {
        let Some(t) = self.last_fresh_ns else { return };
        let age_ms = now_ns.saturating_sub(t) as f64 * 1e-6;
        if age_ms > self.cfg.telemetry_timeout_ms && self.action(Limit::Stale) != Action::Off {
            if let Some(true) = self.det[Limit::Stale as usize].force(true) {
                self.record(Limit::Stale, true, age_ms, self.cfg.telemetry_timeout_ms, out);
            }
        }
    }
}

#[cfg(test)]
mod tests;
