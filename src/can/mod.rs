//! The ehsd CAN protocol: frame layout, scaling, alive counters and CRC-8 (see
//! `config/ehsd.dbc` and `docs/can-protocol.md`). Pure data in, data out: no sockets here, so
//! the offline simulator and the tests use exactly the codec the daemon uses.
//!
//! Frames with data carry a 4-bit alive counter in the low nibble of byte 6 and a CRC-8
//! (SAE J1850, poly 0x1D) in byte 7, computed over the CAN id (2 bytes, little-endian) and
//! bytes 0..=6.

pub mod codec;
pub mod protocol;
pub mod rx;

#[cfg(test)]
mod proptests;

pub use codec::{
    frame_crc, next_counter, Codec, ControllerStatus, Decoded, Encoded, PositionSample,
    PressureSample, RawFrame, Reject, ValveMode, ValveSetpoint, CAN_EFF_FLAG, CAN_ERR_FLAG,
    CAN_RTR_FLAG,
};
pub use protocol::{CanProtocol, FrameKind, MessageSpec, ProtocolError, SignalSpec, MESSAGES};
pub use rx::{CounterCheck, CounterTracker, RejectCounters, RxValidator};
