//! ehs-logger: records every telemetry sample of one ehsd instance to MCAP and/or CSV
//! (docs/telemetry.md, "ehs-logger").
//!
//! Exit codes: 0 stopped cleanly (SIGTERM/SIGINT or --duration), 1 failed while running
//! (iceoryx2, disk) or a `--check` file that is not a valid log, 2 bad command line or config
//! file.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use ehsd::cli::{self, Failure};
use ehsd::logger::{self, Format, RunSettings};
use ehsd::telemetry::services::validate_instance;

#[derive(Parser, Debug)]
#[command(
    name = "ehs-logger",
    version,
    about = "Records every ehsd telemetry sample to MCAP (Foxglove, PlotJuggler) and/or CSV",
    long_about = "Subscribes to the telemetry and status services of one ehsd instance over \
iceoryx2 and writes every sample to disk: MCAP with JSON messages and JSON Schemas (channels \
/ehsd/<instance>/telemetry, /status and /logger_events), and/or CSV. Lost samples are found from \
the cycle counter and written to the log as gap events. Files are named \
<instance>-<UTC start>-<seq>.mcap and rotate by size or age ([logger] rotate_mb, rotate_s).\n\n\
Settings come from the shared ehsd config file: [telemetry] (instance, root_path; env \
EHSD_IPC_ROOT overrides the root) and [logger] (dir, format, rotate_mb, rotate_s, csv_fields, \
poll_ms, queue_samples, flush_ms, compress, record_history). Without --config the defaults apply.\n\n\
SIGTERM/SIGINT (or the end of --duration): drain what is buffered, write the stop event, finish \
every file (MCAP summary and index), print one JSON summary line on stdout (samples, gaps, lost \
samples, files, receipt latency) and exit 0.\n\n\
--check FILE... reads logs back instead (one JSON line per valid file) and exits 1 if any \
file is not a whole, undamaged log (the reason on stderr): both magics, header, data section \
and summary CRCs, chunk CRCs and index, statistics, the three channels and their schemas, \
every message decoded. --partial also accepts a file a killed logger left (no summary; it \
ends inside its last record) if what it holds is undamaged.\n\n\
Exit codes: 0 clean stop (or every --check file valid), 1 failure while running (iceoryx2, \
disk) or a --check file not valid, 2 bad arguments or config."
)]
struct Cli {
    /// The shared ehsd config file (TOML; [telemetry] and [logger] are used).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Folder of the log files (overrides logger.dir; relative to the working directory,
    /// where a relative logger.dir is taken from the config file's folder).
    #[arg(long, value_name = "DIR")]
    dir: Option<PathBuf>,
    /// mcap, csv or both (overrides logger.format).
    #[arg(long, value_name = "FORMAT")]
    format: Option<Format>,
    /// ehsd instance to record (overrides telemetry.instance).
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Stop after S seconds (default: until SIGTERM/SIGINT).
    #[arg(long, value_name = "S", value_parser = cli::positive_seconds)]
    duration: Option<f64>,
    /// Do not record: check these MCAP logs and print one JSON line per valid file (samples,
    /// first/last cycle, gaps and lost samples in its cycle sequence, whether it is complete);
    /// exit 1 if one is not a valid log.
    #[arg(long, value_name = "FILE", num_args = 1.., conflicts_with_all = ["config", "dir", "format", "instance", "duration"])]
    check: Vec<PathBuf>,
    /// With --check: also accept a file without summary that a killed logger left, read up
    /// to its last complete record (reported as "complete": false).
    #[arg(long, requires = "check")]
    partial: bool,
}

fn settings(cli: Cli) -> Result<RunSettings, Failure> {
    let (cfg, shown) = cli::axis_config(cli.config.as_deref())?;
    let mut lg = cfg.logger.clone();
    // A relative logger.dir is taken from the config file's folder (like the daemon's paths).
    if let Some(p) = &cli.config {
        if lg.dir.is_relative() {
            lg.dir = p.parent().unwrap_or(std::path::Path::new(".")).join(&lg.dir);
        }
    }
    if let Some(d) = cli.dir {
        lg.dir = d;
    }
    if let Some(f) = cli.format {
        lg.format = f;
    }
    lg.validate().map_err(|e| Failure::usage(format!("{shown}: {e}")))?;
    let instance = cli.instance.unwrap_or(cfg.telemetry.instance.clone());
    validate_instance(&instance)
        .map_err(|e| Failure::usage(format!("--instance {instance:?}: {e}")))?;
    Ok(RunSettings {
        instance,
        ipc: cfg.telemetry.ipc_options(),
        logger: lg,
        duration: cli.duration.map(Duration::from_secs_f64),
        rate_hz: cfg.loop_.rate_hz,
    })
}

fn check(files: &[PathBuf], partial: bool) -> ExitCode {
    let mut code = ExitCode::SUCCESS;
    for f in files {
        match logger::read::check(f, partial) {
            Ok(c) => println!("{}", serde_json::to_string(&c).expect("check serialises")),
            Err(e) => {
                eprintln!("error: {e}");
                code = ExitCode::from(1);
            }
        }
    }
    code
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    if !cli.check.is_empty() {
        return Ok(check(&cli.check, cli.partial));
    }
    let s = settings(cli)?;
    let stop = ehsd::rt::install_shutdown_handler()
        .map_err(|e| Failure::runtime(format!("signal handlers: {e}")))?;
    match logger::run(&s, stop) {
        Ok(sum) => {
            let r = &sum.recorder;
            eprintln!(
                "ehs-logger {}: {} samples (cycles {:?}..{:?}), {} gaps, {} lost, {} queue drops, files: {}",
                sum.instance,
                r.samples,
                r.first_cycle,
                r.last_cycle,
                r.gaps,
                r.lost_samples,
                sum.queue_dropped,
                r.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(" ")
            );
            let line = serde_json::to_string(&sum).expect("summary serialises");
            let _ = writeln!(std::io::stdout(), "{line}");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => Err(Failure::runtime(e)),
    }
}
