//! Non-blocking SocketCAN adapter for the loop: raw classic CAN frames in and out, counted
//! drops instead of blocking, sub-millisecond waits via [`crate::rt::poll_readable_until`].
//!
//! Why non-blocking + ppoll: socketcan 4.0's `read_frame_timeout` truncates to whole ms and
//! `set_read_timeout` is tick-granular (platform notes).
//!
//! Identifier convention (Linux `can_id`): a standard id is the 11-bit value; an extended id
//! carries [`CAN_EFF_FLAG`] (bit 31). On send, an id above 0x7FF is taken as extended even
//! without the flag.
#![forbid(unsafe_code)]

use std::io;
use std::os::fd::{AsFd, BorrowedFd};

use serde::Serialize;
use socketcan::frame::can_frame_default;
use socketcan::{CanFilter, CanFrame, CanSocket, Socket, SocketOptions};

/// Extended-frame flag in `can_id` (linux/can.h).
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// Remote-transmission-request flag.
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// Error-frame flag.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// Standard (11-bit) id mask.
pub const CAN_SFF_MASK: u32 = 0x0000_07FF;
/// Extended (29-bit) id mask.
pub const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;
/// Error class bits (linux/can/error.h) used here.
pub const CAN_ERR_CRTL: u32 = 0x0000_0004;
pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
pub const CAN_ERR_RESTARTED: u32 = 0x0000_0100;

/// One classic CAN frame: the codec's own type, so frames pass between socket and codec as is.
pub use crate::can::RawFrame;

/// Why the CAN adapter failed.
#[derive(Debug, thiserror::Error)]
pub enum CanBusError {
    #[error(
        "interface {ifname} not found: the kernel has no CAN/vcan support or the link is down"
    )]
    NoDevice { ifname: String },
    #[error("kernel has no CAN (CONFIG_CAN off): socket(AF_CAN) is not supported")]
    NoCanSupport,
    #[error("invalid CAN frame: id {id:#x}, len {len} (classic CAN: id <= 0x1FFFFFFF, len <= 8)")]
    InvalidFrame { id: u32, len: u8 },
    #[error("CAN {ifname}: {op}: {source}")]
    Io {
        ifname: String,
        op: &'static str,
        #[source]
        source: io::Error,
    },
}

/// Result of a non-blocking send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendOutcome {
    Sent,
    /// Transmit queue full (ENOBUFS/EAGAIN): frame dropped, counted in `tx_dropped`.
    Dropped,
    /// Interface down or gone (ENETDOWN/ENXIO/ENODEV), e.g. after bus-off: counted in `tx_link_down`.
    LinkDown,
}

/// Event counters (read them outside the hot loop; they are plain fields, no atomics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CanStats {
    pub rx_frames: u64,
    /// Error frames received (only with [`CanBus::enable_error_frames`]).
    pub rx_error_frames: u64,
    /// Remote frames received and ignored.
    pub rx_remote_frames: u64,
    /// Read failures other than "nothing to read".
    pub rx_errors: u64,
    pub tx_frames: u64,
    pub tx_dropped: u64,
    pub tx_link_down: u64,
    /// Send failures of any other kind.
    pub tx_errors: u64,
    pub bus_off_events: u64,
}

/// A raw CAN socket bound to one interface, in non-blocking mode.
#[derive(Debug)]
pub struct CanBus {
    sock: CanSocket,
    ifname: String,
    stats: CanStats,
    bus_off: bool,
}

/// Maps an open/bind error to the message an operator can act on.
pub fn open_error(ifname: &str, e: io::Error) -> CanBusError {
    match e.raw_os_error() {
        Some(libc::ENODEV) => CanBusError::NoDevice { ifname: ifname.to_owned() },
        Some(libc::EAFNOSUPPORT) => CanBusError::NoCanSupport,
        _ => CanBusError::Io { ifname: ifname.to_owned(), op: "open", source: e },
    }
}

impl CanBus {
    /// Opens a raw CAN socket on `ifname` (e.g. "can0", "vcan0") in non-blocking mode.
    pub fn open(ifname: &str) -> Result<Self, CanBusError> {
        let sock = CanSocket::open(ifname).map_err(|e| open_error(ifname, e))?;
        let bus =
            Self { sock, ifname: ifname.to_owned(), stats: CanStats::default(), bus_off: false };
        bus.sock.set_nonblocking(true).map_err(|e| bus.io("set_nonblocking", e))?;
        Ok(bus)
    }

    fn io(&self, op: &'static str, source: io::Error) -> CanBusError {
        CanBusError::Io { ifname: self.ifname.clone(), op, source }
    }

    pub fn ifname(&self) -> &str {
        &self.ifname
    }

    /// Receives only data frames with these ids (see the module's id convention). An id with
    /// [`CAN_EFF_FLAG`] or above 0x7FF gets an extended filter (flag in id and mask, as the
    /// kernel needs); others match standard frames only. Remote frames never match.
    /// An empty list receives no data frames. Set-up only (allocates).
    pub fn set_filters(&self, ids: &[u32]) -> Result<(), CanBusError> {
        if ids.is_empty() {
            return self.sock.set_filter_drop_all().map_err(|e| self.io("set_filters", e));
        }
        let filters: Vec<CanFilter> = ids.iter().map(|&id| filter_for(id)).collect();
        self.sock.set_filters(&filters).map_err(|e| self.io("set_filters", e))
    }

    /// Receives every data frame (the kernel default).
    pub fn set_filter_accept_all(&self) -> Result<(), CanBusError> {
        self.sock.set_filter_accept_all().map_err(|e| self.io("set_filter_accept_all", e))
    }

    /// Asks for error frames on controller problems, bus-off and restarts, so
    /// [`CanBus::is_bus_off`] can track the bus state.
    pub fn enable_error_frames(&self) -> Result<(), CanBusError> {
        self.sock
            .set_error_filter(CAN_ERR_CRTL | CAN_ERR_BUSOFF | CAN_ERR_RESTARTED)
            .map_err(|e| self.io("set_error_filter", e))
    }

    /// Sets SO_RCVBUF to hold bursts; returns what the kernel granted (it doubles the value
    /// and caps it at net.core.rmem_max).
    pub fn set_recv_buffer_bytes(&self, bytes: usize) -> Result<usize, CanBusError> {
        let raw = self.sock.as_raw_socket();
        raw.set_recv_buffer_size(bytes).map_err(|e| self.io("SO_RCVBUF", e))?;
        raw.recv_buffer_size().map_err(|e| self.io("SO_RCVBUF", e))
    }

    /// Next data frame, or `None` when nothing is queued. Error frames update the counters
    /// and the bus-off state and are consumed; remote frames are counted and skipped.
    /// Never blocks; allocates only when it returns an error.
    pub fn recv_raw(&mut self) -> Result<Option<RawFrame>, CanBusError> {
        loop {
            match self.sock.read_raw_frame() {
                Ok(f) => {
                    let id = f.can_id;
                    if id & CAN_ERR_FLAG != 0 {
                        self.stats.rx_error_frames += 1;
                        if id & CAN_ERR_BUSOFF != 0 {
                            self.bus_off = true;
                            self.stats.bus_off_events += 1;
                        }
                        if id & CAN_ERR_RESTARTED != 0 {
                            self.bus_off = false;
                        }
                        continue;
                    }
                    if id & CAN_RTR_FLAG != 0 {
                        self.stats.rx_remote_frames += 1;
                        continue;
                    }
                    self.stats.rx_frames += 1;
                    let id = if id & CAN_EFF_FLAG != 0 {
                        id & (CAN_EFF_FLAG | CAN_EFF_MASK)
                    } else {
                        id & CAN_SFF_MASK
                    };
                    return Ok(Some(RawFrame { id, len: f.can_dlc.min(8), data: f.data }));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    self.stats.rx_errors += 1;
                    return Err(self.io("recv", e));
                }
            }
        }
    }

    /// Waits until a frame can be read or CLOCK_MONOTONIC reaches `deadline_ns`
    /// (sub-millisecond; see [`crate::rt::poll_readable_until`]).
    pub fn wait_readable_until(&self, deadline_ns: u64) -> Result<bool, CanBusError> {
        crate::rt::poll_readable_until(self.sock.as_fd(), deadline_ns)
            .map_err(|e| self.io("ppoll", e))
    }

    /// Queues one data frame without blocking. A full queue drops the frame, a downed link
    /// reports [`SendOutcome::LinkDown`]; both are counted, neither blocks.
    pub fn send_raw(&mut self, frame: &RawFrame) -> Result<SendOutcome, CanBusError> {
        let can_id = tx_can_id(frame.id)
            .ok_or(CanBusError::InvalidFrame { id: frame.id, len: frame.len })?;
        if frame.len > 8 {
            return Err(CanBusError::InvalidFrame { id: frame.id, len: frame.len });
        }
        let mut raw = can_frame_default();
        raw.can_id = can_id;
        raw.can_dlc = frame.len;
        raw.data = frame.data;
        let out = CanFrame::from(raw);
        loop {
            match self.sock.write_frame(&out) {
                Ok(()) => {
                    self.stats.tx_frames += 1;
                    return Ok(SendOutcome::Sent);
                }
                Err(e) => match classify_send_error(&e) {
                    SendError::Retry => continue,
                    SendError::Dropped => {
                        self.stats.tx_dropped += 1;
                        return Ok(SendOutcome::Dropped);
                    }
                    SendError::LinkDown => {
                        self.stats.tx_link_down += 1;
                        return Ok(SendOutcome::LinkDown);
                    }
                    SendError::Other => {
                        self.stats.tx_errors += 1;
                        return Err(self.io("send", e));
                    }
                },
            }
        }
    }

    /// Counters since open.
    pub fn stats(&self) -> CanStats {
        self.stats
    }

    /// True after a bus-off error frame until a restart frame (needs error frames enabled).
    pub fn is_bus_off(&self) -> bool {
        self.bus_off
    }
}

impl AsFd for CanBus {
    fn as_fd(&self) -> BorrowedFd<'_> {
        self.sock.as_fd()
    }
}

/// Kernel filter for one id (see [`CanBus::set_filters`]).
pub fn filter_for(id: u32) -> CanFilter {
    if id & CAN_EFF_FLAG != 0 || id > CAN_SFF_MASK {
        CanFilter::new(
            (id & CAN_EFF_MASK) | CAN_EFF_FLAG,
            CAN_EFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG,
        )
    } else {
        CanFilter::new(id, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG)
    }
}

/// The `can_id` word to send for a [`RawFrame::id`], or `None` if it is not a valid id
/// (RTR/ERR flags set, or more than 29 bits).
pub fn tx_can_id(id: u32) -> Option<u32> {
    let bare = id & !CAN_EFF_FLAG;
    if bare & !CAN_EFF_MASK != 0 {
        return None;
    }
    if id & CAN_EFF_FLAG != 0 || bare > CAN_SFF_MASK {
        Some(bare | CAN_EFF_FLAG)
    } else {
        Some(bare)
    }
}

enum SendError {
    Retry,
    Dropped,
    LinkDown,
    Other,
}

fn classify_send_error(e: &io::Error) -> SendError {
    match e.raw_os_error() {
        Some(libc::EINTR) => SendError::Retry,
        Some(libc::ENOBUFS) | Some(libc::EAGAIN) => SendError::Dropped,
        Some(libc::ENETDOWN) | Some(libc::ENXIO) | Some(libc::ENODEV) => SendError::LinkDown,
        _ if e.kind() == io::ErrorKind::WouldBlock => SendError::Dropped,
        _ => SendError::Other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_errors_are_explained() {
        let e = open_error("vcan0", io::Error::from_raw_os_error(libc::ENODEV));
        assert_eq!(
            e.to_string(),
            "interface vcan0 not found: the kernel has no CAN/vcan support or the link is down"
        );
        let e = open_error("vcan0", io::Error::from_raw_os_error(libc::EAFNOSUPPORT));
        assert_eq!(
            e.to_string(),
            "kernel has no CAN (CONFIG_CAN off): socket(AF_CAN) is not supported"
        );
        assert!(matches!(
            open_error("x", io::Error::from_raw_os_error(libc::EPERM)),
            CanBusError::Io { .. }
        ));
    }

    #[test]
    fn tx_ids() {
        assert_eq!(tx_can_id(0x123), Some(0x123));
        assert_eq!(tx_can_id(0x7FF), Some(0x7FF));
        assert_eq!(tx_can_id(0x800), Some(0x800 | CAN_EFF_FLAG));
        assert_eq!(tx_can_id(0x10 | CAN_EFF_FLAG), Some(0x10 | CAN_EFF_FLAG));
        assert_eq!(tx_can_id(CAN_EFF_MASK), Some(CAN_EFF_MASK | CAN_EFF_FLAG));
        assert_eq!(tx_can_id(0x123 | CAN_RTR_FLAG), None);
        assert_eq!(tx_can_id(0x123 | CAN_ERR_FLAG), None);
    }

    #[test]
    fn filters_carry_eff_flag_in_id_and_mask() {
        let std = filter_for(0x181);
        let std: &libc::can_filter = std.as_ref();
        assert_eq!(std.can_id, 0x181);
        assert_eq!(std.can_mask, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG);
        let ext = filter_for(0x18FF_0001);
        let ext: &libc::can_filter = ext.as_ref();
        assert_eq!(ext.can_id, 0x18FF_0001 | CAN_EFF_FLAG);
        assert_eq!(ext.can_mask & CAN_EFF_FLAG, CAN_EFF_FLAG);
    }

    #[test]
    fn send_errors_classified() {
        let c = |n| classify_send_error(&io::Error::from_raw_os_error(n));
        assert!(matches!(c(libc::ENOBUFS), SendError::Dropped));
        assert!(matches!(c(libc::EAGAIN), SendError::Dropped));
        assert!(matches!(c(libc::ENETDOWN), SendError::LinkDown));
        assert!(matches!(c(libc::EINTR), SendError::Retry));
        assert!(matches!(c(libc::EBADF), SendError::Other));
    }
}
