//! What one cycle measured and computed, kept for the telemetry sample (plain copies, no
//! allocation).

use super::Cycle;
use crate::can::{Reject, ValveSetpoint};
use crate::control::{ControllerKind, Signals, StateEstimate};
use crate::reference::Demand;
use crate::telemetry::codes::controller_code;
use crate::telemetry::sample::{
    TelemetrySample, FLAG_ENVELOPE_VIOLATION, FLAG_HELD_SAMPLE, FLAG_HOLD, FLAG_INTERLOCK,
    FLAG_SATURATED, FLAG_VALVE_ENABLE, SAMPLE_VERSION,
};

/// The latest cycle's values. Controller fields are zero while the valve is not enabled.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Trace {
    pub demand: Demand,
    pub estimate: StateEstimate,
    pub signals: Signals,
    /// Latest accepted sensor values (m, Pa).
    pub x1_meas_m: f64,
    pub p_a_pa: f64,
    pub p_b_pa: f64,
    /// Command before and after saturation (V).
    pub u_raw_v: f64,
    pub u_v: f64,
    /// `FLAG_*` bits of the telemetry sample.
    pub flags: u8,
}

impl Trace {
    /// Start of a cycle's record: the held sensor values, controller fields cleared.
    pub(super) fn begin(&mut self, x1_m: f64, p_a_pa: f64, p_b_pa: f64, held: bool) {
        *self = Trace {
            x1_meas_m: x1_m,
            p_a_pa,
            p_b_pa,
            flags: if held { FLAG_HELD_SAMPLE } else { 0 },
            ..Trace::default()
        };
    }

    pub(super) fn record_control(
        &mut self,
        d: &Demand,
        m: &StateEstimate,
        sig: &Signals,
        u_raw_v: f64,
        u_v: f64,
        saturated: bool,
    ) {
        self.demand = *d;
        self.estimate = *m;
        self.signals = *sig;
        self.u_raw_v = u_raw_v;
        self.u_v = u_v;
        if saturated {
            self.flags |= FLAG_SATURATED;
        }
        if sig.envelope_violation {
            self.flags |= FLAG_ENVELOPE_VIOLATION;
        }
    }

    /// `u_v`: the setpoint's command in the model's volts (the frame carries %); an enabled
    /// cycle keeps the controller's exact volts from `record_control`.
    pub(super) fn record_output(
        &mut self,
        sp: &ValveSetpoint,
        u_v: f64,
        hold: bool,
        interlock: bool,
    ) {
        if !sp.enable {
            self.u_v = u_v;
            self.u_raw_v = u_v;
        }
        self.flags |= (u8::from(sp.enable) * FLAG_VALVE_ENABLE)
            | (u8::from(hold) * FLAG_HOLD)
            | (u8::from(interlock) * FLAG_INTERLOCK);
    }
}

impl Cycle {
    /// The latest cycle's values.
    pub fn trace(&self) -> &Trace {
        &self.trace
    }

    /// Controller in use.
    pub fn controller_kind(&self) -> ControllerKind {
        self.controller.kind()
    }

    /// Fills the telemetry sample of the cycle just finished (everything but the loop's own
    /// timing fields `time_ns`, `latency_ns`, `work_ns`). `cycle` gets the period index; the
    /// loop moves it to `period` and sets the executed-cycle count.
    pub fn fill_telemetry(&self, s: &mut TelemetrySample) {
        let t = &self.trace;
        let sig = &t.signals;
        s.version = SAMPLE_VERSION;
        s.cycle = self.cycle;
        s.yd_m = t.demand.yd_m;
        s.yd_dot_mps = t.demand.yd_dot_mps;
        s.x1_meas_m = t.x1_meas_m;
        s.x1_m = t.estimate.x1_m;
        s.x2_mps = t.estimate.x2_mps;
        s.x3_pa = t.estimate.x3_pa;
        s.p_a_pa = t.p_a_pa;
        s.p_b_pa = t.p_b_pa;
        s.p_l_pa = t.p_a_pa - t.p_b_pa;
        s.e_m = sig.e_m;
        s.rho = sig.rho;
        s.e_lo_m = sig.e_lo_m;
        s.e_hi_m = sig.e_hi_m;
        s.z1 = sig.z1;
        s.z2 = sig.z2;
        s.z3 = sig.z3;
        s.s1 = sig.s1;
        s.s2 = sig.s2;
        s.u_raw_v = t.u_raw_v;
        s.u_v = t.u_v;
        for r in Reject::ALL {
            s.rejects[r as usize] = self.rejects().get(r) as u32;
        }
        s.fault_bits = self.fault_bits();
        s.state = self.state as u8;
        s.controller = controller_code(self.controller.kind());
        s.flags = t.flags;
    }
}
