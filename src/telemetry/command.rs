//! Operator and supervisor commands over iceoryx2 request-response (`ehsd/<instance>/command`).
//!
//! Requests carry a kind, a few numeric arguments and a short TOML text (a `[reference]` or
//! gains table), parsed and validated off the real-time thread with the same code as the
//! config file. Every request gets one [`CommandResponse`]; a rejected command changes nothing.
//!
//! A request carries its deadline (CLOCK_MONOTONIC; the daemon and its clients share a host):
//! the daemon applies the command by then or never, so a client that has given up waiting
//! knows the command will not act later (v2; v1 had no deadline, and a reference that took
//! longer to validate than the client waited was applied after the client said "timeout").

use iceoryx2::prelude::ZeroCopySend;

/// Layout version of the command types.
pub const COMMAND_VERSION: u32 = 2;
/// Bytes of TOML text a request can carry.
pub const TEXT_LEN: usize = 2048;
/// Bytes of the response message.
pub const MESSAGE_LEN: usize = 256;

/// What a request asks for (`CommandRequest::kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// Current state; changes nothing.
    Status = 0,
    /// Allow the valve to be enabled (bumpless start from the measured position).
    Enable = 1,
    /// Safe command, valve disabled, until `Enable`.
    Disable = 2,
    /// Clear a latched fault or interlock (the cause must be gone); the valve re-enables
    /// through the bumpless start unless disabled.
    ResetFault = 3,
    /// Switch controller bumplessly: `arg_u32` 0 PPC, 1 PI.
    SelectController = 4,
    /// New reference: `text` is a `[reference]` table (config/ehsd.toml syntax).
    LoadReference = 5,
    /// New gains: `text` is a `[controller.ppc]` (arg_u32 0) or `[controller.pi]` (1) table.
    SetGains = 6,
    /// Freeze the reference at its present value (supervisor "hold").
    Hold = 7,
    /// Resume the reference from the present position (bumpless).
    Release = 8,
    /// Latch the interlock: safe command, valve disabled, until `ResetFault`.
    Interlock = 9,
}

impl CommandKind {
    pub const ALL: [CommandKind; 10] = [
        Self::Status,
        Self::Enable,
        Self::Disable,
        Self::ResetFault,
        Self::SelectController,
        Self::LoadReference,
        Self::SetGains,
        Self::Hold,
        Self::Release,
        Self::Interlock,
    ];

    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u32 == v)
    }

    pub const fn name(self) -> &'static str {
        match self {
            Self::Status => "status",
            Self::Enable => "enable",
            Self::Disable => "disable",
            Self::ResetFault => "reset-fault",
            Self::SelectController => "select-controller",
            Self::LoadReference => "load-reference",
            Self::SetGains => "set-gains",
            Self::Hold => "hold",
            Self::Release => "release",
            Self::Interlock => "interlock",
        }
    }
}

/// Who sent a request (`CommandRequest::source`), for the daemon's counters and log.
pub const SOURCE_OPERATOR: u32 = 0;
pub const SOURCE_SUPERVISOR: u32 = 1;

/// One command.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.CommandRequest.v2")]
pub struct CommandRequest {
    pub version: u32,
    /// [`CommandKind`] code.
    pub kind: u32,
    /// `SOURCE_*`.
    pub source: u32,
    pub arg_u32: u32,
    /// Valid bytes of `text`.
    pub text_len: u32,
    pub _pad: u32,
    /// CLOCK_MONOTONIC (ns) by which the command must be applied, or it never is; 0: the
    /// daemon's `telemetry.command_timeout_ms` from when it receives the request.
    pub deadline_ns: u64,
    pub text: [u8; TEXT_LEN],
}

impl CommandRequest {
    pub fn new(kind: CommandKind, source: u32) -> Self {
        Self {
            version: COMMAND_VERSION,
            kind: kind as u32,
            source,
            arg_u32: 0,
            text_len: 0,
            _pad: 0,
            deadline_ns: 0,
            text: [0; TEXT_LEN],
        }
    }

    /// Sets the deadline (CLOCK_MONOTONIC ns).
    pub fn with_deadline_ns(mut self, deadline_ns: u64) -> Self {
        self.deadline_ns = deadline_ns;
        self
    }

    pub fn with_arg(mut self, arg: u32) -> Self {
        self.arg_u32 = arg;
        self
    }

    /// Sets the text argument; errors if it does not fit.
    pub fn with_text(mut self, text: &str) -> Result<Self, String> {
        let b = text.as_bytes();
        if b.len() > TEXT_LEN {
            return Err(format!(
                "the table is {} bytes, a request carries at most {TEXT_LEN}",
                b.len()
            ));
        }
        self.text[..b.len()].copy_from_slice(b);
        self.text_len = b.len() as u32;
        Ok(self)
    }

    pub fn command_kind(&self) -> Option<CommandKind> {
        CommandKind::from_u32(self.kind)
    }

    /// The text argument; a length beyond the buffer or invalid UTF-8 is an error.
    pub fn text(&self) -> Result<&str, String> {
        let n = self.text_len as usize;
        if n > TEXT_LEN {
            return Err(format!("text_len {n} is more than the {TEXT_LEN} bytes a request holds"));
        }
        std::str::from_utf8(&self.text[..n]).map_err(|e| format!("text is not UTF-8: {e}"))
    }
}

/// A command the daemon acted on, republished by its command thread on
/// `ehsd/<instance>/command_log` for ehs-logger (and `ehs-sim replay`): the request as received
/// and the telemetry cycle from which it acts. Only commands answered `Ok` are recorded (a
/// rejected or late one changed nothing).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.CommandRecord.v1")]
pub struct CommandRecord {
    /// Telemetry `cycle` of the first sample that ran with the command (the response's
    /// `cycle`); for gains stored for the controller not running, of the next sample.
    pub cycle: u64,
    /// Layout version, [`COMMAND_VERSION`].
    pub version: u32,
    /// [`CommandResult`] code of the answer (always `Ok` today).
    pub result: u32,
    pub request: CommandRequest,
}

/// Outcome codes (`CommandResponse::result`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandResult {
    /// Applied (or, for `Status`, answered).
    Ok = 0,
    /// Invalid or not allowed now; nothing changed. `message` says why.
    Rejected = 1,
    /// Not applied by its deadline, and never will be; nothing changed.
    Timeout = 2,
}

impl CommandResult {
    pub fn from_u32(v: u32) -> Option<Self> {
        [Self::Ok, Self::Rejected, Self::Timeout].into_iter().find(|k| *k as u32 == v)
    }
}

/// The answer to one request, with the daemon's state after it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ehsd.CommandResponse.v2")]
pub struct CommandResponse {
    /// Telemetry `cycle` of the first sample that ran with the command (if not applied: of
    /// the next sample).
    pub cycle: u64,
    pub version: u32,
    /// [`CommandResult`] code.
    pub result: u32,
    /// Valid bytes of `message`.
    pub message_len: u32,
    /// Latched fault bits after the command.
    pub fault_bits: u16,
    /// `DaemonState` code after the command.
    pub state: u8,
    /// 0 PPC, 1 PI.
    pub controller: u8,
    /// `STATUS_*` bits (hold, interlock, operator disabled, supervisor alive).
    pub flags: u8,
    pub _pad: [u8; 7],
    pub message: [u8; MESSAGE_LEN],
}

impl CommandResponse {
    pub fn new(result: CommandResult, message: &str) -> Self {
        let mut r = Self {
            cycle: 0,
            version: COMMAND_VERSION,
            result: result as u32,
            message_len: 0,
            fault_bits: 0,
            state: 0,
            controller: 0,
            flags: 0,
            _pad: [0; 7],
            message: [0; MESSAGE_LEN],
        };
        r.set_message(message);
        r
    }

    /// Sets the message, cut at a character boundary to fit.
    pub fn set_message(&mut self, message: &str) {
        let mut n = message.len().min(MESSAGE_LEN);
        while !message.is_char_boundary(n) {
            n -= 1;
        }
        self.message = [0; MESSAGE_LEN];
        self.message[..n].copy_from_slice(&message.as_bytes()[..n]);
        self.message_len = n as u32;
    }

    pub fn message(&self) -> &str {
        let n = (self.message_len as usize).min(MESSAGE_LEN);
        std::str::from_utf8(&self.message[..n]).unwrap_or("<invalid UTF-8>")
    }

    pub fn command_result(&self) -> Option<CommandResult> {
        CommandResult::from_u32(self.result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_round_trip_and_unknown_is_none() {
        for k in CommandKind::ALL {
            assert_eq!(CommandKind::from_u32(k as u32), Some(k));
        }
        assert_eq!(CommandKind::from_u32(99), None);
    }

    #[test]
    fn text_and_message_fit_or_are_refused() {
        let r = CommandRequest::new(CommandKind::LoadReference, SOURCE_OPERATOR)
            .with_text("kind = \"sine\"")
            .unwrap();
        assert_eq!(r.text().unwrap(), "kind = \"sine\"");
        assert!(CommandRequest::new(CommandKind::LoadReference, 0)
            .with_text(&"x".repeat(TEXT_LEN + 1))
            .is_err());
        let mut r = CommandRequest::new(CommandKind::LoadReference, 0);
        r.text_len = TEXT_LEN as u32 + 1;
        assert!(r.text().unwrap_err().contains("text_len 2049"), "not cut silently");
        let m = CommandResponse::new(CommandResult::Rejected, &"é".repeat(200));
        assert!(m.message().len() <= MESSAGE_LEN && m.message().chars().all(|c| c == 'é'));
    }
}
