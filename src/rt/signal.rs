//! SIGTERM/SIGINT → a shutdown flag the loop polls (one relaxed atomic load per cycle).

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::flag;

static SHUTDOWN: AtomicBool = AtomicBool::new(false);
static INSTALLED: Mutex<bool> = Mutex::new(false);

/// The process-wide shutdown flag; set by the handler, or by [`request_shutdown`].
pub fn shutdown_flag() -> &'static AtomicBool {
    &SHUTDOWN
}

/// True once SIGTERM/SIGINT arrived or shutdown was requested.
#[inline]
pub fn shutdown_requested() -> bool {
    SHUTDOWN.load(Ordering::Relaxed)
}

/// Sets the shutdown flag from code (a fault path, a test).
pub fn request_shutdown() {
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// Installs handlers: the first SIGTERM/SIGINT sets the flag (graceful stop); a second one,
/// arriving while the flag is already set, exits at once with 128 + signal number, so a
/// stuck shutdown can still be interrupted. Idempotent. Returns the flag.
pub fn install_shutdown_handler() -> io::Result<&'static AtomicBool> {
    let mut installed = INSTALLED.lock().unwrap_or_else(|p| p.into_inner());
    if !*installed {
        for sig in [SIGTERM, SIGINT] {
            // Order matters: the conditional exit must be registered before the flag setter.
            flag::register_conditional_shutdown(sig, 128 + sig, &SHUTDOWN)?;
            flag::register(sig, &SHUTDOWN)?;
        }
        *installed = true;
    }
    Ok(&SHUTDOWN)
}
