//! Operator and supervisor commands, applied by the loop between two cycles.
//!
//! Everything that allocates or can fail slowly (parsing, validation, building a controller
//! or a reference) happens on the command thread (`daemon::command`); the loop gets a ready
//! [`LoopCommand`], swaps it in, and hands the old controller or reference back in
//! [`Applied::garbage`] so nothing is freed on the loop thread.
//!
//! Bumpless hand-overs: PPC → PI presets the PI integrator to the last command (exact);
//! anything else blends the command from the last one over [`TRANSFER_S`].

use super::{Cycle, DaemonState, FaultKind};
use crate::control::{AnyController, Controller};
use crate::reference::{Demand, Reference};
use crate::telemetry::status::{STATUS_HOLD, STATUS_INTERLOCK, STATUS_OPERATOR_DISABLED};

/// Duration of the command blend of a bumpless controller or gains change (s).
pub const TRANSFER_S: f64 = 0.1;

/// A validated, ready-to-apply command.
#[derive(Debug)]
pub enum LoopCommand {
    Status,
    /// A request the command server refused: changes nothing, counts as rejected.
    Refused,
    Enable,
    Disable,
    ResetFault,
    /// A new controller (another kind, or the same kind with new gains), built on the model.
    Controller(Box<AnyController>),
    /// A new reference, started (blended) from the present position.
    Reference(Box<Reference>),
    Hold,
    Release,
    Interlock,
}

/// Old objects the loop replaced; dropped by the command thread.
#[derive(Debug, Default)]
pub struct Garbage {
    pub controller: Option<Box<AnyController>>,
    pub reference: Option<Box<Reference>>,
}

/// The loop's answer to a command. `message` is static: the loop does not format.
#[derive(Debug)]
pub struct Applied {
    pub ok: bool,
    pub message: &'static str,
    /// The pacer's period index; `LoopMailbox::serve` answers with the telemetry cycle.
    pub cycle: u64,
    pub state: DaemonState,
    pub fault_bits: u16,
    pub controller: u8,
    /// `STATUS_*` bits.
    pub flags: u8,
    /// A refusal's numbers: (measured value, the limit it violates), SI units.
    pub refusal: Option<(f64, f64)>,
    pub garbage: Garbage,
}

/// Linear blend from the command before a hand-over to the new controller's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Transfer {
    from_v: f64,
    left: u32,
    total: u32,
}

impl Transfer {
    fn new(from_v: f64, cycles: u32) -> Self {
        Self { from_v, left: cycles.max(1), total: cycles.max(1) }
    }

    /// The blended command for this cycle; the weight of the new command rises to 1.
    pub(super) fn blend(&mut self, u_new_v: f64) -> f64 {
        self.left = self.left.saturating_sub(1);
        let w = 1.0 - f64::from(self.left) / f64::from(self.total);
        self.from_v + w * (u_new_v - self.from_v)
    }

    pub(super) fn done(&self) -> bool {
        self.left == 0
    }
}

impl Cycle {
    /// `STATUS_*` bits of the present state.
    pub fn status_flags(&self) -> u8 {
        (u8::from(self.hold.is_some()) * STATUS_HOLD)
            | (u8::from(self.fault == Some(FaultKind::Interlock)) * STATUS_INTERLOCK)
            | (u8::from(self.operator_disabled) * STATUS_OPERATOR_DISABLED)
    }

    /// Latches `kind` from outside the cycle (supervisor loss).
    pub fn latch_external(&mut self, kind: FaultKind) {
        self.latch(kind);
    }

    /// Applies one command between cycles. A rejected command changes nothing.
    pub fn apply(&mut self, cmd: LoopCommand) -> Applied {
        let mut garbage = Garbage::default();
        self.refusal = None;
        let result = match cmd {
            LoopCommand::Status => Ok("ok"),
            LoopCommand::Refused => Err("refused"),
            LoopCommand::Enable => {
                if self.state == DaemonState::Fault {
                    Err("a fault is latched: `ehs-ctl reset` first")
                } else {
                    self.operator_disabled = false;
                    Ok("enabled: the valve enables with fresh sensors (bumpless start)")
                }
            }
            LoopCommand::Disable => {
                self.operator_disabled = true;
                if self.state == DaemonState::Enabled {
                    self.state = DaemonState::WaitingForSensors;
                }
                Ok("disabled: valve off at the safe command")
            }
            LoopCommand::ResetFault => self.reset_fault(),
            LoopCommand::Controller(new) => self.swap_controller(new, &mut garbage),
            LoopCommand::Reference(mut new) => {
                if self.state == DaemonState::Enabled {
                    new.start(self.trace.x1_meas_m, self.now_s());
                }
                std::mem::swap(&mut self.reference, &mut *new);
                garbage.reference = Some(new);
                self.hold = None;
                Ok("reference loaded (blended from the present position)")
            }
            LoopCommand::Hold => {
                if self.hold.is_none() {
                    self.hold = Some(Demand { yd_m: self.held_demand_m(), ..Demand::default() });
                }
                Ok("reference held")
            }
            LoopCommand::Release => {
                if self.hold.take().is_some() && self.state == DaemonState::Enabled {
                    self.reference.start(self.trace.x1_meas_m, self.now_s());
                }
                Ok("reference released (restarted from the present position)")
            }
            LoopCommand::Interlock => {
                self.latch(FaultKind::Interlock);
                // An interlock wins over an earlier fault in the report: it needs the reset.
                self.fault = Some(FaultKind::Interlock);
                Ok("interlock latched: safe setpoint until `ehs-ctl reset` and `ehs-ctl enable`")
            }
        };
        let (ok, message) = match result {
            Ok(m) => (true, m),
            Err(m) => (false, m),
        };
        Applied {
            ok,
            message,
            cycle: self.cycle,
            state: self.state,
            fault_bits: self.fault_bits(),
            controller: crate::telemetry::codes::controller_code(self.controller.kind()),
            flags: self.status_flags(),
            refusal: self.refusal.take(),
            garbage,
        }
    }

    fn now_s(&self) -> f64 {
        self.cycle as f64 * self.cfg.dt_s
    }

    /// Demand to hold: the last one used, or the measured position if none.
    fn held_demand_m(&self) -> f64 {
        if self.state == DaemonState::Enabled {
            self.trace.demand.yd_m
        } else {
            self.trace.x1_meas_m
        }
    }

    fn reset_fault(&mut self) -> Result<&'static str, &'static str> {
        if self.state != DaemonState::Fault {
            return Err("no fault is latched");
        }
        if let Some(refused) = self.still_violated() {
            self.refusal = Some(refused.1);
            return Err(refused.0);
        }
        self.fault = None;
        self.fault_cycle = None;
        self.hold = None;
        self.state = DaemonState::WaitingForSensors;
        // A reset acknowledges the fault; it is not an enable (issue 14).
        self.operator_disabled = true;
        Ok("fault reset: the valve stays off until `ehs-ctl enable`")
    }

    /// The first daemon (`[limits]`) or supervisor (`[supervisor]` interlock, at its re-arm
    /// band) limit the latest measurements still violate: the reason and (measured, limit).
    fn still_violated(&self) -> Option<(&'static str, (f64, f64))> {
        let l = self.cfg.limits;
        let b = self.cfg.rearm;
        if let Some(h) = self.pos {
            let x = h.sample.position_m;
            if x > l.position_max_m {
                return Some((
                    "reset refused: position beyond limits.position_max_m",
                    (x, l.position_max_m),
                ));
            }
            if x < l.position_min_m {
                return Some((
                    "reset refused: position beyond limits.position_min_m",
                    (x, l.position_min_m),
                ));
            }
            if let Some((lo, hi)) = b.position_m {
                if x > hi {
                    return Some(("reset refused: position beyond supervisor.position.max_m (re-arms inside by hysteresis_m)", (x, hi)));
                }
                if x < lo {
                    return Some(("reset refused: position beyond supervisor.position.min_m (re-arms inside by hysteresis_m)", (x, lo)));
                }
            }
        }
        if let Some(h) = self.pres {
            let p = h.sample.p_a_pa.max(h.sample.p_b_pa);
            if p > l.pressure_max_pa {
                return Some((
                    "reset refused: a chamber pressure is above limits.pressure_max_pa",
                    (p, l.pressure_max_pa),
                ));
            }
            if let Some(max) = b.pressure_max_pa.filter(|&max| p > max) {
                return Some(("reset refused: a chamber pressure is above supervisor.pressure.max_pa (re-arms below by hysteresis_pa)", (p, max)));
            }
            let p_s = h.sample.p_s_pa;
            if let Some((reason, limit)) = super::supply_violation(&l, p_s) {
                return Some((reason, (p_s, limit)));
            }
        }
        None
    }

    fn swap_controller(
        &mut self,
        mut new: Box<AnyController>,
        garbage: &mut Garbage,
    ) -> Result<&'static str, &'static str> {
        let enabled = self.state == DaemonState::Enabled;
        let u_last = self.codec.v_from_pct(self.last_setpoint.command_pct);
        new.reset();
        self.transfer = None;
        if enabled {
            match &mut *new {
                AnyController::Pi(pi) => {
                    let err = self.trace.demand.yd_m - self.trace.estimate.x1_m;
                    pi.preset_output(u_last, err);
                }
                AnyController::Ppc(_) => {
                    let cycles = (TRANSFER_S / self.cfg.dt_s).round() as u32;
                    self.transfer = Some(Transfer::new(u_last, cycles));
                }
            }
        }
        std::mem::swap(&mut self.controller, &mut *new);
        // The new law's valve lead, if any, starts from the command the valve holds.
        self.lead = self.controller.valve_lead(self.cfg.dt_s);
        if let Some(l) = &mut self.lead {
            l.hold(u_last);
        }
        garbage.controller = Some(new);
        Ok("controller switched (bumpless)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transfer_goes_from_the_old_command_to_the_new_one() {
        let mut t = Transfer::new(10.0, 4);
        let u: Vec<f64> = (0..4).map(|_| t.blend(20.0)).collect();
        assert_eq!(u, vec![12.5, 15.0, 17.5, 20.0]);
        assert!(t.done());
    }
}
