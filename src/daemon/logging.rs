//! Logging of the daemon processes: `tracing` to stderr, which journald picks up under systemd.
//!
//! The level comes from `[log] level` in the config file (default `info`); `RUST_LOG`, when set,
//! overrides it (same syntax: `warn`, `info,ehsd::daemon=debug`). No ANSI colours unless stderr is
//! a terminal, and no timestamps when stderr is the journal (`JOURNAL_STREAM` set: journald
//! stamps every line itself).

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// The filter: `RUST_LOG` if set and valid, else `level` (already validated by the config).
pub fn filter(level: &str) -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        EnvFilter::try_new(level).unwrap_or_else(|_| EnvFilter::new("info"))
    })
}

/// `Ok` if `level` is a valid filter (`info`, `warn,ehsd=debug`, ...).
pub fn validate_level(level: &str) -> Result<(), String> {
    if level.trim().is_empty() {
        return Err("must name a level (error, warn, info, debug, trace) or filter directives".into());
    }
    EnvFilter::try_new(level).map(|_| ()).map_err(|e| format!("{level:?}: {e}"))
}

/// Installs the global subscriber (once per process; later calls do nothing).
pub fn init(level: &str) {
    let stderr = std::io::stderr();
    let ansi = stderr.is_terminal();
    let builder = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_env_filter(filter(level));
    let _ = if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.without_time().try_init()
    } else {
        builder.try_init()
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_and_directives_validate_typos_do_not() {
        assert!(validate_level("info").is_ok());
        assert!(validate_level("warn,ehsd::daemon=debug").is_ok());
        assert!(validate_level("").is_err());
        assert!(validate_level("ehsd=loud").is_err());
    }
}
