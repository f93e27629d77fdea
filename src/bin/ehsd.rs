//! ehsd: the real-time controller daemon (see docs/daemon.md).
//!
//! Exit codes: 0 stopped cleanly (duration or SIGTERM/SIGINT), 1 could not start (bus, RT
//! with policy "require"), 2 bad command line or config file, 3 stopped with a latched fault.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ehsd::cli::{self, Failure, EXIT_FAILURE};
use ehsd::config::AxisConfig;
use ehsd::daemon::notify::{BusInfo, Notifier, NotifyOptions};
use ehsd::daemon::{self, RunOptions};

#[derive(Parser, Debug)]
#[command(
    name = "ehsd",
    version,
    about = "Real-time prescribed-performance controller daemon for an electro-hydraulic servo cylinder",
    long_about = "Runs the 1 kHz control loop: reads position and pressure frames, estimates, \
controls, and writes the valve setpoint, over SocketCAN ([bus] kind = \"can\") or the built-in \
simulation bus ([bus] kind = \"sim\", the default; no CAN needed). SIGTERM/SIGINT send the safe \
setpoint and stop. At exit a summary goes to stderr and one JSON status line to stdout.\n\n\
Exit codes: 0 clean stop, 1 start-up failure, 2 bad config or arguments, 3 stopped with a \
latched fault.",
    group(clap::ArgGroup::new("mode").required(true).args(["config", "check_config"]))
)]
struct Cli {
    /// Run with this config file (TOML; see config/ehsd.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Validate this config file and print a short summary; errors name the field (exit 2).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["duration", "status_json"])]
    check_config: Option<PathBuf>,
    /// Stop after S seconds (default: run until SIGTERM/SIGINT).
    #[arg(long, value_name = "S", value_parser = cli::positive_seconds)]
    duration: Option<f64>,
    /// Also write the final JSON status to FILE.
    #[arg(long, value_name = "FILE")]
    status_json: Option<PathBuf>,
    /// Keep a live JSON status in FILE (loop state, cycles, RT report; rewritten about once a
    /// second, or every WATCHDOG_USEC/4 under systemd), e.g. /run/ehsd/AXIS/status.json.
    #[arg(long, value_name = "FILE")]
    status_file: Option<PathBuf>,
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    if let Some(path) = cli.check_config {
        let c = AxisConfig::from_file(&path).map_err(Failure::usage)?;
        // A closed stdout (e.g. `| head -1`) is not an error of the config.
        let _ = writeln!(std::io::stdout(), "{}: ok\n{}", path.display(), c.summary());
        return Ok(ExitCode::SUCCESS);
    }
    let path = cli.config.expect("clap requires --config or --check-config");
    let config_hash = std::fs::read(&path).map_or(0, |b| ehsd::config::config_hash(&b));
    let cfg = AxisConfig::from_file(&path).map_err(Failure::usage)?;
    // ---- systemd: logging level from [log], notifier thread (daemon/notify.rs) ----
    ehsd::logging::init(&cfg.log.level);
    let opts = RunOptions { duration_s: cli.duration, config_hash, ..RunOptions::default() };
    let notify_opts = NotifyOptions { status_file: cli.status_file, bus: BusInfo::of(&cfg) };
    let notifier = Notifier::spawn(opts.heartbeat.clone(), notify_opts).map_err(|e| {
        tracing::error!("notifier thread: {e}");
        Failure::reported(EXIT_FAILURE)
    })?;
    let status = match daemon::run(&cfg, &opts) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e}");
            notifier.finish(None, Some(&e.to_string()));
            return Err(Failure::reported(EXIT_FAILURE));
        }
    };
    notifier.finish(Some(&status), None);
    // ---- end systemd ----
    daemon::log_summary(&status);
    let json = serde_json::to_string(&status).expect("status serialises");
    if let Some(p) = cli.status_json {
        std::fs::write(&p, format!("{json}\n")).map_err(|e| {
            tracing::error!("--status-json {}: {e}", p.display());
            Failure::reported(EXIT_FAILURE)
        })?;
    }
    if writeln!(std::io::stdout(), "{json}").is_err() {
        tracing::warn!("stdout closed: status line not printed");
    }
    Ok(ExitCode::from(status.exit_code))
}
