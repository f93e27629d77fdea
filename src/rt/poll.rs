//! Sub-millisecond readiness waits with `ppoll`.
//!
//! socketcan's own timeouts are millisecond- or tick-granular (platform notes), so the daemon
//! keeps its sockets non-blocking and waits here with a nanosecond `timespec` instead.

use std::io;
use std::os::fd::BorrowedFd;

use nix::errno::Errno;
use nix::poll::{ppoll, PollFd, PollFlags};

use super::clock::{monotonic_now, ns_to_timespec};

/// Waits until `fd` is readable or CLOCK_MONOTONIC reaches `deadline_ns`.
///
/// Returns `Ok(true)` when a read will not block (data, or an error/hang-up the read will
/// report), `Ok(false)` once the deadline has passed with nothing to read. A deadline already
/// past still polls once with a zero timeout, so pending data is never missed. Signals
/// (EINTR) restart the wait with the remaining time. No allocation.
pub fn poll_readable_until(fd: BorrowedFd<'_>, deadline_ns: u64) -> io::Result<bool> {
    loop {
        let remaining = deadline_ns.saturating_sub(monotonic_now());
        let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
        match ppoll(&mut fds, Some(ns_to_timespec(remaining)), None) {
            Ok(0) => {
                if remaining == 0 || monotonic_now() >= deadline_ns {
                    return Ok(false);
                }
                // Woke before the deadline with nothing ready: wait for the rest.
            }
            Ok(_) => {
                let revents = fds[0].revents().unwrap_or(PollFlags::empty());
                if revents.contains(PollFlags::POLLNVAL) {
                    return Err(io::Error::from_raw_os_error(libc::EBADF));
                }
                return Ok(
                    revents.intersects(PollFlags::POLLIN | PollFlags::POLLERR | PollFlags::POLLHUP)
                );
            }
            Err(Errno::EINTR) => {}
            Err(e) => return Err(io::Error::from(e)),
        }
    }
}
