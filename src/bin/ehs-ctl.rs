//! ehs-ctl: operator commands to a running ehsd over iceoryx2 (docs/telemetry.md, "ehs-ctl").
//!
//! Exit codes: 0 done, 1 rejected by the daemon, 2 bad arguments, 3 no daemon or no answer.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Args, Parser, Subcommand, ValueEnum};
use ehsd::cli::{self, Failure, EXIT_FAILURE, EXIT_USAGE};
use ehsd::ctl;
use ehsd::telemetry::client::{open_command_service, CommandClient};
use ehsd::telemetry::command::SOURCE_OPERATOR;
use ehsd::telemetry::services::{self, IpcOptions, ServiceNames};
use ehsd::telemetry::{CommandKind, CommandRequest, CommandResult, StatusSample};

#[derive(Parser, Debug)]
#[command(
    name = "ehs-ctl",
    version,
    about = "Operator commands to a running ehsd (status, enable, reset, controller, reference, gains, ...)",
    long_about = "Sends one command to ehsd/<instance>/command and prints the daemon's answer. The \
daemon validates every command; a rejected one changes nothing. A command carries its deadline \
(--timeout-ms from now): the daemon applies it by then or never, so exit 3 means it did not \
act and will not act later (\"timeout\": not applied), or that no answer came at all (then \
whether it acted in time is unknown: look with `ehs-ctl status`).\n\nExit codes: 0 done, 1 \
rejected by the daemon, 2 bad arguments, 3 no daemon, not applied by the deadline, or no answer."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Shared config file, for telemetry.instance and telemetry.root_path.
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Instance of the daemon (default: telemetry.instance, "axis1").
    #[arg(long, global = true, value_name = "NAME")]
    instance: Option<String>,
    /// iceoryx2 root directory (default: telemetry.root_path, EHSD_IPC_ROOT, /tmp/iceoryx2).
    #[arg(long, global = true, value_name = "DIR")]
    root: Option<PathBuf>,
    /// The command's deadline (ms from now): applied by then or never. The answer is
    /// awaited until 250 ms after it.
    #[arg(long, global = true, value_name = "MS", default_value_t = 1000,
          value_parser = clap::value_parser!(u64).range(1..=3_600_000))]
    timeout_ms: u64,
    /// Print the answer as one JSON object.
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand, Debug)]
#[allow(clippy::large_enum_variant)] // parsed once per run
enum Cmd {
    /// The daemon's state, controller, faults and flags (changes nothing).
    Status,
    /// Allow the valve to be enabled (bumpless start from the measured position).
    Enable,
    /// Safe command, valve disabled, until `enable`.
    Disable,
    /// Clear a latched fault or interlock (refused while a daemon or supervisor limit is still
    /// violated); the valve stays off until `enable`. Alias `reset-fault` (the wire name).
    #[command(alias = "reset-fault")]
    Reset,
    /// Freeze the reference at its present value.
    Hold,
    /// Resume the reference from the present position.
    Release,
    /// Latch the interlock (safe command) until `reset`.
    Interlock,
    /// Switch the controller bumplessly.
    Controller {
        #[arg(value_enum)]
        which: Which,
    },
    /// Load a new reference: --file with a [reference] table, --csv profile, or --kind and its flags.
    Reference(RefArgs),
    /// Change gains within the daemon's bounds: `gains ppc --set k1=150 --set tau1_s=0.001`.
    Gains {
        #[arg(value_enum)]
        which: Which,
        /// KEY=VALUE of the [controller.ppc] / [controller.pi] table (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE", required = true)]
        set: Vec<String>,
    },
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Which {
    Ppc,
    Pi,
}

impl Which {
    fn code(self) -> u32 {
        match self {
            Which::Ppc => 0,
            Which::Pi => 1,
        }
    }
}

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["file", "csv", "kind"])))]
struct RefArgs {
    /// A TOML file with a [reference] table (config/ehsd.toml syntax).
    #[arg(long, value_name = "FILE")]
    file: Option<PathBuf>,
    /// A CSV profile (header t,position; s, m).
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Function generator waveform: sine, step, ramp, constant, multisine, sweep_linear,
    /// sweep_log, paper_low, paper_high.
    #[arg(long, value_name = "KIND")]
    kind: Option<String>,
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    amplitude_m: Option<f64>,
    #[arg(long, value_name = "HZ")]
    frequency_hz: Option<f64>,
    #[arg(long, value_name = "RAD", allow_negative_numbers = true)]
    phase_rad: Option<f64>,
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    height_m: Option<f64>,
    #[arg(long, value_name = "S")]
    at_s: Option<f64>,
    #[arg(long, value_name = "S")]
    rise_s: Option<f64>,
    #[arg(long, value_name = "M/S", allow_negative_numbers = true)]
    rate_mps: Option<f64>,
    #[arg(long, value_name = "S")]
    start_s: Option<f64>,
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    #[arg(long, value_name = "HZ")]
    f0_hz: Option<f64>,
    #[arg(long, value_name = "HZ")]
    f1_hz: Option<f64>,
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    position_m: Option<f64>,
    /// Common keys, for every source but --file.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    offset_m: Option<f64>,
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    amplitude_scale: Option<f64>,
    #[arg(long, value_name = "S")]
    blend_s: Option<f64>,
    /// CSV interpolation (e.g. linear).
    #[arg(long, value_name = "NAME", requires = "csv")]
    interpolation: Option<String>,
    /// Any other KEY=VALUE of the table (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

impl RefArgs {
    /// The TOML text of the reference table.
    fn text(&self) -> Result<String, String> {
        if let Some(f) = &self.file {
            let common = [self.offset_m, self.amplitude_scale, self.blend_s];
            if common.iter().any(Option::is_some)
                || !self.set.is_empty()
                || self.flags().next().is_some()
            {
                return Err("--file takes the whole [reference] table from the file: no other reference flags".into());
            }
            return ctl::reference_from_file(f);
        }
        let mut lines = Vec::new();
        if let Some(k) = &self.kind {
            ctl::check_key(k).map_err(|e| format!("--kind: {e}"))?;
            lines.push(format!("kind = {}", toml::Value::String(k.clone())));
            lines.extend(self.flags().map(|(k, v)| format!("{k} = {}", toml::Value::Float(v))));
        } else if self.flags().next().is_some() {
            return Err("waveform flags (--amplitude-m, ...) need --kind".into());
        }
        for (k, v) in [
            ("offset_m", self.offset_m),
            ("amplitude_scale", self.amplitude_scale),
            ("blend_s", self.blend_s),
        ] {
            if let Some(v) = v {
                lines.push(format!("{k} = {}", toml::Value::Float(v)));
            }
        }
        if let Some(i) = &self.interpolation {
            lines.push(format!("interpolation = {}", toml::Value::String(i.clone())));
        }
        for s in &self.set {
            lines.push(ctl::set_line(s)?);
        }
        match &self.csv {
            Some(csv) => ctl::reference_from_csv(csv, &lines),
            None => ctl::table_text(&lines),
        }
    }

    /// The waveform flags given, as (TOML key, value).
    fn flags(&self) -> impl Iterator<Item = (&'static str, f64)> + '_ {
        [
            ("amplitude_m", self.amplitude_m),
            ("frequency_hz", self.frequency_hz),
            ("phase_rad", self.phase_rad),
            ("height_m", self.height_m),
            ("at_s", self.at_s),
            ("rise_s", self.rise_s),
            ("rate_mps", self.rate_mps),
            ("start_s", self.start_s),
            ("duration_s", self.duration_s),
            ("f0_hz", self.f0_hz),
            ("f1_hz", self.f1_hz),
            ("position_m", self.position_m),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
    }
}

/// The request of a command line (syntax errors: `Err`, exit 2).
fn request(cmd: &Cmd) -> Result<(CommandKind, CommandRequest), String> {
    let simple = |k: CommandKind| Ok((k, CommandRequest::new(k, SOURCE_OPERATOR)));
    match cmd {
        Cmd::Status => simple(CommandKind::Status),
        Cmd::Enable => simple(CommandKind::Enable),
        Cmd::Disable => simple(CommandKind::Disable),
        Cmd::Reset => simple(CommandKind::ResetFault),
        Cmd::Hold => simple(CommandKind::Hold),
        Cmd::Release => simple(CommandKind::Release),
        Cmd::Interlock => simple(CommandKind::Interlock),
        Cmd::Controller { which } => {
            let k = CommandKind::SelectController;
            Ok((k, CommandRequest::new(k, SOURCE_OPERATOR).with_arg(which.code())))
        }
        Cmd::Reference(r) => {
            let k = CommandKind::LoadReference;
            let text = r.text()?;
            Ok((
                k,
                CommandRequest::new(k, SOURCE_OPERATOR)
                    .with_text(&text)
                    .map_err(|e| format!("reference: {e}"))?,
            ))
        }
        Cmd::Gains { which, set } => {
            let k = CommandKind::SetGains;
            let lines = set.iter().map(|s| ctl::set_line(s)).collect::<Result<Vec<_>, _>>()?;
            let text = ctl::table_text(&lines)?;
            let req =
                CommandRequest::new(k, SOURCE_OPERATOR).with_arg(which.code()).with_text(&text);
            Ok((k, req.map_err(|e| format!("gains: {e}"))?))
        }
    }
}

fn ipc(cli: &Cli) -> Result<(ServiceNames, IpcOptions), String> {
    let (cfg, _) =
        cli::axis_config(cli.config.as_deref()).map_err(|f| f.message.unwrap_or_default())?;
    let instance = cli.instance.clone().unwrap_or_else(|| cfg.telemetry.instance.clone());
    let names = ServiceNames::new(&instance).map_err(|e| format!("--instance: {e}"))?;
    let opts = match &cli.root {
        Some(r) if !r.is_absolute() => {
            return Err(format!("--root {}: must be absolute", r.display()))
        }
        Some(r) => IpcOptions { root_path: Some(r.clone()) },
        None => cfg.telemetry.ipc_options(),
    };
    Ok((names, opts))
}

/// The daemon's latest status sample, if one comes within `wait`.
fn latest_status(
    node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    names: &ServiceNames,
    wait: Duration,
) -> Option<StatusSample> {
    let svc = services::status_service(node, names).ok()?;
    let sub = svc.subscriber_builder().create().ok()?;
    let t0 = Instant::now();
    let mut last = None;
    while t0.elapsed() < wait {
        while let Ok(Some(s)) = sub.receive() {
            last = Some(*s);
        }
        if last.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    last
}

/// Exit code: no daemon answered (no service, no server, no answer in time).
const EXIT_NO_DAEMON: u8 = 3;

/// ehs-ctl's own messages read `ehs-ctl: ...` (an operator's scripts match on them).
fn fail(code: u8, message: impl std::fmt::Display) -> Failure {
    eprintln!("ehs-ctl: {message}");
    Failure::reported(code)
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    let (kind, req) = request(&cli.cmd).map_err(|e| fail(EXIT_USAGE, e))?;
    let (names, opts) = ipc(&cli).map_err(|e| fail(EXIT_USAGE, e))?;
    let root = services::effective_root(&opts);
    let no_daemon = |e: &dyn std::fmt::Display| {
        let m = format!("{e} (instance {:?}, root {})", names.instance, root.display());
        fail(EXIT_NO_DAEMON, m)
    };
    let node = services::create_node(&format!("ehs-ctl-{}", std::process::id()), &opts)
        .map_err(|e| no_daemon(&e))?;
    let resp = open_command_service(&node, &names)
        .and_then(|svc| Ok(CommandClient::new(&svc, &names)?))
        .and_then(|client| client.call(&req, Duration::from_millis(cli.timeout_ms)));
    // No service, no server, no answer in time, or an IPC failure: all "no daemon".
    let resp = resp.map_err(|e| no_daemon(&e))?;
    let status = (kind == CommandKind::Status)
        .then(|| latest_status(&node, &names, Duration::from_millis(300)))
        .flatten();
    let out = if cli.json {
        ctl::response_json(kind, &resp, status.as_ref()).to_string()
    } else {
        ctl::response_text(kind, &resp, status.as_ref())
    };
    let _ = writeln!(std::io::stdout(), "{out}");
    Ok(match resp.command_result() {
        Some(CommandResult::Ok) => ExitCode::SUCCESS,
        Some(CommandResult::Timeout) => ExitCode::from(EXIT_NO_DAEMON),
        _ => ExitCode::from(EXIT_FAILURE),
    })
}
