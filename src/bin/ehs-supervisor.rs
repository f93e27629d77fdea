//! ehs-supervisor: independent limit watch of one ehsd instance (docs/telemetry.md).
//!
//! Exit codes: 0 stopped (SIGTERM/SIGINT or --duration), 1 could not start (IPC, CAN),
//! 2 bad command line or config file.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ehsd::cli::{self, Failure};
use ehsd::config::BusKind;
use ehsd::supervisor::{self, FallbackTarget, RunOptions};
use ehsd::telemetry::services::{IpcOptions, ServiceNames};

#[derive(Parser, Debug)]
#[command(
    name = "ehs-supervisor",
    version,
    about = "Watches an ehsd instance's telemetry and liveness and applies graded limit actions",
    long_about = "Subscribes to ehsd/<instance>/telemetry and .../status, checks the [supervisor] \
limits of the shared config file (position, pressure, tracking error, envelope-violation and \
overrun rates, stale telemetry) and asks the daemon to hold, release or interlock over \
ehsd/<instance>/command. An interlock the daemon does not confirm within command_timeout_ms is \
enforced by writing the safe valve setpoint on CAN itself (with [bus] kind = \"can\"). Publishes \
a 10 Hz heartbeat on ehsd/<instance>/supervisor. Event lines (JSON) go to stderr; at exit one \
JSON summary line goes to stdout.\n\nExit codes: 0 stopped by SIGTERM/SIGINT or --duration, 1 \
start-up failure (IPC, CAN), 2 bad arguments or config."
)]
struct Cli {
    /// The shared config file (TOML; [supervisor], [telemetry], [bus], [can], [safety]).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Instance to supervise (overrides telemetry.instance).
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// iceoryx2 root directory (overrides telemetry.root_path and EHSD_IPC_ROOT).
    #[arg(long, value_name = "DIR")]
    root: Option<PathBuf>,
    /// Stop after S seconds (default: until SIGTERM/SIGINT).
    #[arg(long, value_name = "S", value_parser = cli::positive_seconds)]
    duration: Option<f64>,
}

fn options(cli: &Cli) -> Result<RunOptions, Failure> {
    let (mut cfg, shown) = cli::axis_config(cli.config.as_deref())?;
    cfg.supervisor.validate().map_err(|e| Failure::usage(format!("{shown}: {e}")))?;
    if let Some(i) = &cli.instance {
        cfg.telemetry.instance = i.clone();
    }
    let names = ServiceNames::new(&cfg.telemetry.instance)
        .map_err(|e| Failure::usage(format!("--instance: {e}")))?;
    let ipc = match &cli.root {
        Some(r) if !r.is_absolute() => {
            return Err(Failure::usage(format!("--root {}: must be absolute", r.display())))
        }
        Some(r) => IpcOptions { root_path: Some(r.clone()) },
        None => cfg.telemetry.ipc_options(),
    };
    let fb = &cfg.supervisor.can_fallback;
    let fallback = (fb.enabled && cfg.bus.kind == BusKind::Can).then(|| FallbackTarget {
        interface: fb.interface.clone().unwrap_or_else(|| cfg.bus.interface.clone()),
        protocol: cfg.can,
        safe_command_v: cfg.safety.safe_command_v,
    });
    Ok(RunOptions {
        cfg: cfg.supervisor.clone(),
        names,
        ipc,
        fallback,
        duration: cli.duration.map(Duration::from_secs_f64),
    })
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    let opts = options(&cli)?;
    let shutdown = ehsd::rt::install_shutdown_handler()
        .map_err(|e| Failure::runtime(format!("signal handlers: {e}")))?;
    if opts.fallback.is_none() {
        eprintln!(
            "ehs-supervisor: no CAN fallback ({}): an unanswered interlock is reported, not enforced",
            if opts.cfg.can_fallback.enabled { "the daemon runs on the simulated bus" } else { "can_fallback.enabled = false" }
        );
    }
    let mut log = |v: serde_json::Value| {
        let _ = writeln!(std::io::stderr(), "{v}");
    };
    match supervisor::run(&opts, shutdown, &mut log) {
        Ok(summary) => {
            let line = serde_json::to_string(&summary)
                .unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"));
            let _ = writeln!(std::io::stdout(), "{line}");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => Err(Failure::runtime(e)),
    }
}
