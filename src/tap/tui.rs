//! Runs the [`view`](super::view) on the real terminal: drains the tap, redraws at 20 Hz,
//! reads keys. The terminal is restored on every way out (quit, signal, error, panic).

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ratatui::crossterm::event::{self, Event, KeyEventKind};

use super::source::{Tap, TapError};
use super::view::{render, Action, ViewState};

const FRAME: Duration = Duration::from_millis(50);
/// Key poll timeout: also the receive period of the loop.
const KEY_POLL: Duration = Duration::from_millis(5);

/// The view needs a terminal on stdout (checked before waiting for the daemon).
pub fn check_terminal() -> Result<(), String> {
    if std::io::stdout().is_terminal() {
        Ok(())
    } else {
        Err("the terminal view needs a terminal on stdout; use --csv to stream rows to a pipe or file".into())
    }
}

/// Runs until `q` or a signal.
pub fn run(tap: &mut Tap, stop: &AtomicBool) -> Result<(), TapError> {
    check_terminal().map_err(|e| TapError::Io(std::io::Error::other(e)))?;
    let title = tap.names().telemetry.trim_end_matches("/telemetry").to_string();
    let mut terminal = ratatui::try_init()?;
    let r = event_loop(&mut terminal, tap, stop, ViewState::new(title));
    ratatui::restore();
    r
}

fn event_loop(
    terminal: &mut ratatui::DefaultTerminal,
    tap: &mut Tap,
    stop: &AtomicBool,
    mut st: ViewState,
) -> Result<(), TapError> {
    let mut last_draw: Option<Instant> = None;
    let mut last_sample = Instant::now();
    // A view whose parent died (the terminal emulator, ssh, `script`) has lost its terminal:
    // leave instead of spinning on a hung-up tty.
    let parent = std::os::unix::process::parent_id();
    loop {
        if stop.load(Ordering::Relaxed) || std::os::unix::process::parent_id() != parent {
            return Ok(());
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
            terminal.draw(|f| render(f, &st))?;
            last_draw = Some(Instant::now());
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        if event::poll(KEY_POLL)? {
            if let Event::Key(k) = event::read()? {
                if k.kind == KeyEventKind::Press && st.key(k) == Action::Quit {
                    return Ok(());
                }
            }
        }
    }
}
