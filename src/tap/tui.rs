//! Runs the [`view`](super::view) on the real terminal: drains the tap, redraws at 20 Hz,
//! reads keys. The terminal is restored on every way out (quit, signal, error, panic), and the
//! view leaves when its terminal goes away (hang-up, EOF, EIO: see [`keys`](super::keys)),
//! when its parent dies, on SIGHUP/SIGINT/SIGTERM and at the deadline.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ratatui::crossterm::event::KeyEventKind;

use super::keys::{Input, Keyboard};
use super::source::{Tap, TapError};
use super::view::{render, Action, ViewState};

const FRAME: Duration = Duration::from_millis(50);
/// Key wait: also the receive period of the loop.
const KEY_POLL: Duration = Duration::from_millis(5);

/// The view needs a terminal on stdout (checked before waiting for the daemon).
pub fn check_terminal() -> Result<(), String> {
    if std::io::stdout().is_terminal() {
        Ok(())
    } else {
        Err("the terminal view needs a terminal on stdout; use --csv to stream rows to a pipe or file".into())
    }
}

/// Why the view ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ViewEnd {
    Quit,
    Signal,
    Deadline,
    /// The terminal went away, or the parent died: why.
    TerminalGone(String),
}

/// Runs until `q`, a signal, `deadline`, or the terminal goes away.
pub fn run(
    tap: &mut Tap,
    keys: &Keyboard,
    stop: &AtomicBool,
    deadline: Option<Instant>,
    valve_full_scale_v: f64,
) -> Result<ViewEnd, TapError> {
    check_terminal().map_err(|e| TapError::Io(std::io::Error::other(e)))?;
    let title = tap.names().telemetry.trim_end_matches("/telemetry").to_string();
    let mut terminal = ratatui::try_init()?;
    let mut st = ViewState::new(title);
    st.valve_full_scale_v = valve_full_scale_v;
    let r = event_loop(&mut terminal, tap, keys, stop, deadline, st);
    // Not ratatui::restore(): it prints its failure, and printing to a dead terminal panics.
    let _ = ratatui::try_restore();
    if matches!(r, Ok(ViewEnd::TerminalGone(_))) {
        // Dropping the terminal would show the cursor and print why it cannot: same panic.
        std::mem::forget(terminal);
    }
    r
}

fn event_loop(
    terminal: &mut ratatui::DefaultTerminal,
    tap: &mut Tap,
    keys: &Keyboard,
    stop: &AtomicBool,
    deadline: Option<Instant>,
    mut st: ViewState,
) -> Result<ViewEnd, TapError> {
    let mut last_draw: Option<Instant> = None;
    let mut last_sample = Instant::now();
    // A view whose parent died (the terminal emulator, ssh, `script`) has lost its terminal.
    let parent = std::os::unix::process::parent_id();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(ViewEnd::Signal);
        }
        if std::os::unix::process::parent_id() != parent {
            return Ok(ViewEnd::TerminalGone("the parent process died".into()));
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(ViewEnd::Deadline);
        }
        while let Some(s) = tap.receive()? {
            st.push(s);
            last_sample = Instant::now();
        }
        st.gaps = tap.gaps;
        st.status = tap.status()?;
        st.note = if tap.publishers() == 0 {
            Some("no publisher: the daemon is not running (waiting for it)".into())
        } else if last_sample.elapsed() > Duration::from_secs(1) {
            Some(format!("no samples for {:.0} s", last_sample.elapsed().as_secs_f64()))
        } else {
            None
        };
        if last_draw.is_none_or(|t| t.elapsed() >= FRAME) {
            if let Err(e) = terminal.draw(|f| render(f, &st)) {
                return Ok(ViewEnd::TerminalGone(format!("drawing failed: {e}")));
            }
            last_draw = Some(Instant::now());
        }
        match keys.wait(KEY_POLL) {
            Input::Idle => {}
            Input::Gone(why) => return Ok(ViewEnd::TerminalGone(why)),
            Input::Keys(ks) => {
                for k in ks {
                    if k.kind == KeyEventKind::Press && st.key(k) == Action::Quit {
                        return Ok(ViewEnd::Quit);
                    }
                }
            }
        }
    }
}
