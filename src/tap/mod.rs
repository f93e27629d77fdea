//! ehs-tap: live, read-only views of one instance's telemetry (docs/telemetry.md "ehs-tap").
//!
//! The tap is a subscriber only. The telemetry service has safe overflow, so a tap that stalls
//! or is `kill -9`ed loses its own oldest samples and never slows the 1 kHz publisher; lost
//! samples show up as jumps of the cycle counter ([`gaps`]).
//!
//! - [`select`]: `--fields` against [`crate::telemetry::FIELDS`].
//! - [`gaps`]: lost samples and daemon restarts from the cycle counter.
//! - [`csv_stream`]: selected fields as CSV rows to any writer (`--csv`).
//! - [`trigger`]: an oscilloscope-style triggered capture with pre-trigger samples.
//! - [`source`]: attaching to the iceoryx2 services (waits for the daemon).
//! - [`view`]: the terminal view's state and rendering (ratatui); [`tui`] runs it, reading
//!   keys with [`keys`] (which notices a terminal that went away).

pub mod csv_stream;
pub mod gaps;
pub mod keys;
pub mod select;
pub mod source;
pub mod trigger;
pub mod tui;
pub mod view;
