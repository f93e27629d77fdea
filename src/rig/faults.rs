//! Sensor-side fault injection: what a broken sensor or bus does to the controller's input.

use serde::Serialize;

use crate::can::RawFrame;

/// Which faults to inject. Times are plant (simulated) time in s, which is wall time since
/// start in the real-time pacings; frame counts run over position and pressure frames together.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultConfig {
    /// Stop publishing sensor frames once t ≥ this (s).
    pub drop_sensors_after_s: Option<f64>,
    /// From t ≥ this (s) on, keep sending the values of the first sample at or after it, with
    /// counters still incrementing (a frozen sensor the counter check cannot see).
    pub freeze_after_s: Option<f64>,
    /// Flip bits of one payload byte in every Nth sensor frame (bad CRC at the receiver); 0 = off.
    pub corrupt_every: u64,
    /// Every Nth sensor frame repeats its kind's previous alive counter; 0 = off.
    pub stale_counter_every: u64,
    /// Send sensor frames this long after they were sampled (ns).
    pub delay_ns: u64,
    /// The hydraulic power unit is off for t in [start, end) (s; end `None` = for good): the
    /// supply pressure p_S reads the tank pressure p_r (the controller's `supply_min_pa`
    /// interlock is what this exercises).
    pub hpu_off_s: Option<(f64, Option<f64>)>,
}

impl FaultConfig {
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("drop_sensors_after_s", self.drop_sensors_after_s),
            ("freeze_after_s", self.freeze_after_s),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!(
                        "{name} must be a non-negative number of seconds, got {v}"
                    ));
                }
            }
        }
        if let Some((a, b)) = self.hpu_off_s {
            if !(a.is_finite() && a >= 0.0 && b.is_none_or(|b| b.is_finite() && b > a)) {
                return Err(format!(
                    "HPU off window must start at >= 0 s and end after it, got {a} .. {b:?}"
                ));
            }
        }
        Ok(())
    }

    /// The HPU is off at plant time `t_s`.
    pub fn hpu_off(&self, t_s: f64) -> bool {
        hpu_off_at(self.hpu_off_s, t_s)
    }
}

/// What the injection did (for the status file).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FaultCounters {
    /// Sensor pairs not published because of `drop_sensors_after_s`.
    pub dropped_samples: u64,
    /// Sensor pairs published with frozen values.
    pub frozen_samples: u64,
    pub corrupted_frames: u64,
    pub stale_frames: u64,
    /// Frames lost because the delay queue was full.
    pub outbox_overflow: u64,
    /// Sensor pairs published with the HPU off (p_S = p_r).
    pub hpu_off_samples: u64,
}

/// The HPU is off at `t_s` in the window [start, end) (end `None` = for good). The sim bus and
/// ehs-plant share it, so both drop p_S alike.
pub fn hpu_off_at(window: Option<(f64, Option<f64>)>, t_s: f64) -> bool {
    window.is_some_and(|(a, b)| t_s >= a && b.is_none_or(|b| t_s < b))
}

/// True for every `n`th item (1-based `seq`); never for `n` = 0.
pub(crate) fn every(n: u64, seq: u64) -> bool {
    n > 0 && seq % n == 0
}

/// Flips four bits of byte 0. CRC-8/SAE-J1850 detects every error burst of up to 8 bits, so the
/// receiver always sees `Reject::BadCrc`.
pub(crate) fn corrupt(f: &mut RawFrame) {
    f.data[0] ^= 0x5A;
}
