//! What every binary shares: argument parsers, loading the axis config, and how a failed run
//! becomes its exit code. Each binary's `main` is `cli::exit(run(Cli::parse()))`.

use std::fmt::Display;
use std::io::Write;
use std::path::Path;
use std::process::ExitCode;

use crate::config::AxisConfig;

/// Exit code of a run that failed at run time (I/O, IPC, signal set-up, a rejected command).
pub const EXIT_FAILURE: u8 = 1;
/// Exit code of bad input: arguments or a config file (the message names the field).
pub const EXIT_USAGE: u8 = 2;

/// A failed run: the message for stderr and the exit code.
#[derive(Debug)]
pub struct Failure {
    pub code: u8,
    /// Printed as `error: MESSAGE`; `None` when the run already reported it (e.g. to the journal).
    pub message: Option<String>,
}

impl Failure {
    /// Bad input (exit 2).
    pub fn usage(message: impl Display) -> Self {
        Self { code: EXIT_USAGE, message: Some(message.to_string()) }
    }
    /// A failure at run time (exit 1).
    pub fn runtime(message: impl Display) -> Self {
        Self { code: EXIT_FAILURE, message: Some(message.to_string()) }
    }
    /// Exit with `code`, the reason already reported.
    pub fn reported(code: u8) -> Self {
        Self { code, message: None }
    }
}

/// `?` on any error (I/O, a library's typed error, an `anyhow` chain) is a failure at run time;
/// the message is the whole cause chain on one line (`{:#}`). Bad input says so with
/// [`Failure::usage`] instead.
impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        Self::runtime(format!("{:#}", e.into()))
    }
}

/// The process's exit code for a run's result; prints a failure's message as `error: MESSAGE`.
pub fn exit(result: Result<ExitCode, Failure>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(f) => {
            if let Some(m) = f.message {
                // Not `eprintln!`: it panics when stderr is a terminal that went away.
                let _ = writeln!(std::io::stderr(), "error: {m}");
            }
            ExitCode::from(f.code)
        }
    }
}

/// clap value parser for a duration in seconds: finite and positive.
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number of seconds, got {s:?}")),
    }
}

/// The axis config from `--config FILE`, or the built-in defaults without one; with the name
/// messages give it (the path, or `defaults`).
pub fn axis_config(path: Option<&Path>) -> Result<(AxisConfig, String), Failure> {
    match path {
        Some(p) => {
            let cfg = AxisConfig::from_file(p).map_err(Failure::usage)?;
            Ok((cfg, p.display().to_string()))
        }
        None => Ok((AxisConfig::default(), "defaults".into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positive_seconds_refuses_zero_negative_and_non_finite() {
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        for bad in ["0", "-1", "inf", "NaN", "", "1s"] {
            let e = positive_seconds(bad).unwrap_err();
            assert!(e.contains(&format!("{bad:?}")), "{e}");
        }
    }

    #[test]
    fn failures_map_to_their_exit_codes() {
        assert_eq!(Failure::usage("x").code, EXIT_USAGE);
        assert_eq!(Failure::runtime("x").code, EXIT_FAILURE);
        assert!(Failure::reported(3).message.is_none());
        assert_eq!(exit(Err(Failure::reported(3))), ExitCode::from(3));
        assert_eq!(exit(Ok(ExitCode::SUCCESS)), ExitCode::SUCCESS);
    }

    #[test]
    fn a_missing_config_names_the_file() {
        let e = axis_config(Some(Path::new("/nonexistent/ehsd.toml"))).unwrap_err();
        assert_eq!(e.code, EXIT_USAGE);
        assert!(e.message.unwrap().contains("/nonexistent/ehsd.toml"));
        assert_eq!(axis_config(None).unwrap().1, "defaults");
    }
}
