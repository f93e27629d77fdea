//! The terminal view's keyboard, read from the terminal directly (poll(2), then read(2)).
//!
//! crossterm's own event reader loops inside `read()` when the terminal returns EOF or EIO
//! (a pty whose emulator, tmux session or ssh went away): it never returns to the caller, so
//! neither a SIGHUP flag nor anything else is looked at again, and the process burns a CPU
//! forever. Here every wait returns: a hung-up terminal (POLLHUP/POLLERR, a read of 0 bytes or
//! an error) is [`Input::Gone`], and a signal interrupts the wait.

use std::fs::File;
use std::io::{self, IsTerminal};
use std::os::fd::{AsFd, BorrowedFd};
use std::time::Duration;

use nix::errno::Errno;
use nix::poll::{PollFd, PollFlags, PollTimeout};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// What one wait on the terminal gave.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Input {
    /// Nothing within the timeout (or a signal interrupted the wait).
    Idle,
    Keys(Vec<KeyEvent>),
    /// The terminal is gone (hung up, EOF, EIO): why.
    Gone(String),
}

/// The terminal the view reads keys from: stdin if it is a terminal, else `/dev/tty` (as
/// crossterm does).
pub enum Keyboard {
    Stdin(io::Stdin),
    Tty(File),
}

impl Keyboard {
    pub fn open() -> io::Result<Self> {
        let stdin = io::stdin();
        Ok(if stdin.is_terminal() {
            Self::Stdin(stdin)
        } else {
            Self::Tty(File::open("/dev/tty")?)
        })
    }

    fn fd(&self) -> BorrowedFd<'_> {
        match self {
            Self::Stdin(s) => s.as_fd(),
            Self::Tty(f) => f.as_fd(),
        }
    }

    fn poll(&self, timeout: Duration) -> io::Result<PollFlags> {
        let ms = u16::try_from(timeout.as_millis()).unwrap_or(u16::MAX);
        let mut fds = [PollFd::new(self.fd(), PollFlags::POLLIN)];
        match nix::poll::poll(&mut fds, PollTimeout::from(ms)) {
            Ok(_) => Ok(fds[0].revents().unwrap_or(PollFlags::empty())),
            Err(Errno::EINTR) => Ok(PollFlags::empty()),
            Err(e) => Err(e.into()),
        }
    }

    /// True if the terminal has hung up (does not read, so typed keys stay queued).
    pub fn hung_up(&self) -> bool {
        self.poll(Duration::ZERO).map_or(true, |r| r.intersects(gone_flags()))
    }

    /// Waits up to `timeout` for keys.
    pub fn wait(&self, timeout: Duration) -> Input {
        let r = match self.poll(timeout) {
            Ok(r) => r,
            Err(e) => return Input::Gone(format!("poll: {e}")),
        };
        if r.intersects(gone_flags()) && !r.contains(PollFlags::POLLIN) {
            return Input::Gone(format!("the terminal hung up ({r:?})"));
        }
        if !r.contains(PollFlags::POLLIN) {
            return Input::Idle;
        }
        let mut buf = [0u8; 256];
        match nix::unistd::read(self.fd(), &mut buf) {
            Ok(0) => Input::Gone("the terminal reads end of file".into()),
            Ok(n) => Input::Keys(parse(&buf[..n])),
            Err(Errno::EINTR | Errno::EAGAIN) => Input::Idle,
            Err(e) => Input::Gone(format!("the terminal reads {e}")),
        }
    }
}

fn gone_flags() -> PollFlags {
    PollFlags::POLLHUP | PollFlags::POLLERR | PollFlags::POLLNVAL
}

/// Keys of the bytes a raw-mode terminal sent: printable characters, Ctrl-C, a lone Esc;
/// escape sequences (arrows, function keys) are skipped whole.
pub fn parse(bytes: &[u8]) -> Vec<KeyEvent> {
    let mut keys = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        i += 1;
        match b {
            0x1b => match bytes.get(i) {
                None => keys.push(KeyEvent::new(KeyCode::Esc, KeyModifiers::NONE)),
                // CSI: parameters, then one final byte in 0x40..=0x7e.
                Some(b'[') => {
                    i += 1;
                    while i < bytes.len() && !(0x40..=0x7e).contains(&bytes[i]) {
                        i += 1;
                    }
                    i += 1;
                }
                // SS3 (F1-F4, keypad): one more byte.
                Some(b'O') => i += 2,
                // Alt+key: the key itself is not one of the view's.
                Some(_) => i += 1,
            },
            0x03 => keys.push(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)),
            0x20..=0x7e => keys.push(KeyEvent::new(KeyCode::Char(b as char), KeyModifiers::NONE)),
            _ => {}
        }
    }
    keys
}

#[cfg(test)]
mod tests {
    use super::*;

    fn codes(b: &[u8]) -> Vec<(KeyCode, KeyModifiers)> {
        parse(b).into_iter().map(|k| (k.code, k.modifiers)).collect()
    }

    #[test]
    fn keys_of_raw_terminal_bytes() {
        let none = KeyModifiers::NONE;
        let chars = |s: &str| s.chars().map(|c| (KeyCode::Char(c), none)).collect::<Vec<_>>();
        assert_eq!(codes(b"qp +-"), chars("qp +-"));
        assert_eq!(codes(&[0x03]), [(KeyCode::Char('c'), KeyModifiers::CONTROL)]);
        assert_eq!(codes(&[0x1b]), [(KeyCode::Esc, none)]);
        // Arrow up, F1, Alt-x, then q: only q is a key of the view.
        assert_eq!(codes(b"\x1b[A\x1bOP\x1bxq"), [(KeyCode::Char('q'), none)]);
        assert_eq!(codes(b"\x1b[1;5Cp"), [(KeyCode::Char('p'), none)]);
        assert_eq!(codes(b"\x1b[12"), [], "a cut-off sequence is dropped");
    }
}
