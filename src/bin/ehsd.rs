//! ehsd: the real-time controller daemon (see docs/daemon.md).
//!
//! Exit codes: 0 stopped cleanly (duration or SIGTERM/SIGINT), 1 could not start (bus, RT
//! with policy "require"), 2 bad command line or config file, 3 stopped with a latched fault.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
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
    #[arg(long, value_name = "S", value_parser = positive_seconds)]
    duration: Option<f64>,
    /// Also write the final JSON status to FILE.
    #[arg(long, value_name = "FILE")]
    status_json: Option<PathBuf>,
    /// Keep a live JSON status in FILE (loop state, cycles, RT report; rewritten about once a
    /// second, or every WATCHDOG_USEC/4 under systemd), e.g. /run/ehsd/AXIS/status.json.
    #[arg(long, value_name = "FILE")]
    status_file: Option<PathBuf>,
}

fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number of seconds, got {s:?}")),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();

    if let Some(path) = cli.check_config {
        return match AxisConfig::from_file(&path) {
            Ok(c) => {
                // A closed stdout (e.g. `| head -1`) is not an error of the config.
                let _ = writeln!(std::io::stdout(), "{}: ok\n{}", path.display(), c.summary());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        };
    }
    let path = cli.config.expect("clap requires --config or --check-config");
    let config_hash = std::fs::read(&path).map_or(0, |b| daemon::publish::config_hash(&b));
    let cfg = match AxisConfig::from_file(&path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    // ---- systemd: logging level from [log], notifier thread (daemon/notify.rs) ----
    ehsd::logging::init(&cfg.log.level);
    let opts = RunOptions { duration_s: cli.duration, config_hash, ..RunOptions::default() };
    let notify_opts = NotifyOptions { status_file: cli.status_file, bus: BusInfo::of(&cfg) };
    let notifier = match Notifier::spawn(opts.heartbeat.clone(), notify_opts) {
        Ok(n) => n,
        Err(e) => {
            tracing::error!("notifier thread: {e}");
            return ExitCode::from(1);
        }
    };
    let status = match daemon::run(&cfg, &opts) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e}");
            notifier.finish(None, Some(&e.to_string()));
            return ExitCode::from(1);
        }
    };
    notifier.finish(Some(&status), None);
    // ---- end systemd ----
    daemon::log_summary(&status);
    let json = serde_json::to_string(&status).expect("status serialises");
    if let Some(p) = cli.status_json {
        if let Err(e) = std::fs::write(&p, format!("{json}\n")) {
            tracing::error!("--status-json {}: {e}", p.display());
            return ExitCode::from(1);
        }
    }
    if writeln!(std::io::stdout(), "{json}").is_err() {
        tracing::warn!("stdout closed: status line not printed");
    }
    ExitCode::from(status.exit_code)
}
