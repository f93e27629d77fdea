//! Logging of the daemon processes: `tracing` to stderr, which journald picks up under systemd.
//!
//! The level comes from `[log] level` in the config file (default `info`); `RUST_LOG`, when set,
//! overrides it (same syntax: `warn`, `info,ehsd::telemetry=debug`). No ANSI colours unless stderr is
//! a terminal, and no timestamps when stderr is the journal (`JOURNAL_STREAM` set: journald
//! stamps every line itself).

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// The filter: `RUST_LOG` if set and valid, else `level` (already validated by the config).
pub fn filter(level: &str) -> EnvFilter {
    EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::try_new(level).unwrap_or_else(|_| EnvFilter::new("info")))
}

const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];

/// `Ok` if `level` is a level or comma-separated `target=level` directives (`info`,
/// `warn,ehsd::telemetry=debug`). Stricter than `EnvFilter`, which reads a bare word such as a
/// misspelt level as a target name and enables everything for it.
pub fn validate_level(level: &str) -> Result<(), String> {
    let bad = || {
        format!("{level:?}: expected one of off, error, warn, info, debug, trace, or directives like \"info,ehsd::telemetry=debug\"")
    };
    if level.trim().is_empty() {
        return Err(bad());
    }
    for d in level.split(',') {
        let lvl = d.rsplit_once('=').map_or(d, |(_, l)| l).trim();
        if !LEVELS.contains(&lvl.to_ascii_lowercase().as_str()) {
            return Err(bad());
        }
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
        assert!(validate_level("warn,ehsd::telemetry=debug").is_ok());
        assert!(validate_level("").is_err());
        assert!(validate_level("ehsd=loud").is_err());
        assert!(
            validate_level("loud").is_err(),
            "a bare word is a target for EnvFilter, not a level"
        );
        assert!(validate_level("info,").is_err());
    }
}
