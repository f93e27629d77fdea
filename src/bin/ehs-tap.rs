//! ehs-tap: attach to a running ehsd at any time, look, detach; never perturbs the loop.
//!
//! Exit codes: 0 done (count/duration reached, reader closed the pipe, signal, daemon
//! stopped, the terminal went away), 1 runtime failure (iceoryx2, writing a capture, no
//! trigger before the end), 2 bad command line or config file.

use std::io::{self, BufWriter, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use ehsd::cli::{self, Failure};
use ehsd::tap::csv_stream::{is_broken_pipe, CsvStream};
use ehsd::tap::keys::Keyboard;
use ehsd::tap::select;
use ehsd::tap::source::{drive, stop_flag, End, FnSink, Tap, TapError};
use ehsd::tap::trigger::{numbered_path, write_capture, Edge, Trigger, TriggerSpec};
use ehsd::telemetry::config::ROOT_ENV;
use ehsd::telemetry::services::TELEMETRY_HISTORY;
use ehsd::telemetry::{IpcOptions, ServiceNames, FIELDS};

const EXAMPLES: &str = "\
Modes:
  (default)   Terminal view: current values, loop statistics, and scrolling plots of position vs
              demand, error inside its envelope, and command. Keys: q quit, p pause, +/- window,
              e error view: zoomed onto the error alone, the envelope and the share of it the
              error uses (e/(rho*e_max), e/(rho*e_min) below 0) in the chart's title; e again:
              back to the error inside its envelope.
                ehs-tap --config /etc/ehsd/axis1.toml
  --csv       Stream the --fields of every --every-th sample to stdout (header first).
                ehs-tap --instance axis1 --csv --fields cycle,yd_m,x1_m,e_m | head -20
                ehs-tap --config ehsd.toml --csv --fields cycle,u_v --every 10 --duration 60 > u.csv
  --trigger   Capture like an oscilloscope: when FIELD crosses --level on --edge, save --pre samples
              before and --post from the crossing on (crossing at row --pre) to --out.
                ehs-tap --config ehsd.toml --trigger e_m --level 50e-6 --edge either \\
                        --pre 200 --post 800 --out step.csv
              With --rearm every crossing after a capture is saved again, to step-0001.csv, ...;
              --hysteresis 10e-6 keeps noise around the level from firing it again and again.

The tap only subscribes: a slow or killed tap loses its own oldest samples, never the loop's
time. Lost samples show as jumps of the cycle counter (counted as gaps). If the daemon is not
running yet the tap waits for it (up to --duration, if given). Every mode ends on SIGINT,
SIGTERM or SIGHUP; the terminal view also when its terminal goes away (hang-up, EOF, EIO).";

#[derive(Parser, Debug)]
#[command(
    name = "ehs-tap",
    version,
    about = "Live view, CSV stream and triggered capture of an ehsd's telemetry (attach and detach at any time)",
    after_long_help = EXAMPLES,
    group(clap::ArgGroup::new("mode").args(["csv", "trigger"]))
)]
struct Cli {
    /// The shared ehsd config file: [telemetry] gives the instance and root_path.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["instance", "root"])]
    config: Option<PathBuf>,
    /// Instance to attach to (service names ehsd/<NAME>/...) [default: axis1].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// iceoryx2 root directory [default: $EHSD_IPC_ROOT, else /tmp/iceoryx2].
    #[arg(long, value_name = "PATH")]
    root: Option<PathBuf>,
    /// Past samples to take at attach (the daemon keeps the last 1000).
    #[arg(long, value_name = "N", default_value_t = TELEMETRY_HISTORY as u64,
          value_parser = clap::value_parser!(u64).range(0..=TELEMETRY_HISTORY as u64))]
    history: u64,

    /// Stream CSV rows to stdout instead of the terminal view.
    #[arg(long)]
    csv: bool,
    /// Comma-separated field names for --csv and --trigger's file, or "all" [default: all].
    #[arg(long, value_name = "LIST", value_parser = parse_fields)]
    fields: Option<Fields>,
    /// --csv: write every N-th received sample.
    #[arg(long, value_name = "N", default_value_t = 1, requires = "csv",
          value_parser = clap::value_parser!(u64).range(1..))]
    every: u64,
    /// --csv: stop after N rows.
    #[arg(long, value_name = "N", requires = "csv")]
    count: Option<u64>,
    /// Stop after S seconds from the start, waiting for the daemon included (every mode).
    #[arg(long, value_name = "S", value_parser = cli::positive_seconds)]
    duration: Option<f64>,

    /// Trigger a capture on this field (see --fields for names).
    #[arg(long, value_name = "FIELD", value_parser = parse_field, requires_all = ["level", "out"])]
    trigger: Option<usize>,
    /// Trigger level, in the field's SI unit (m, Pa, V, ...).
    #[arg(long, value_name = "X", allow_negative_numbers = true, requires = "trigger")]
    level: Option<f64>,
    /// Trigger edge: rising, falling or either.
    #[arg(long, value_name = "EDGE", default_value = "rising", value_parser = parse_edge)]
    edge: Edge,
    /// Noise reject, in the field's unit: after an edge the signal must leave the band
    /// level ± H (below it for the next rising edge, above it for the next falling one)
    /// before the next edge fires. 0: every crossing counts.
    #[arg(
        long,
        value_name = "H",
        default_value_t = 0.0,
        allow_negative_numbers = true,
        requires = "trigger"
    )]
    hysteresis: f64,
    /// Samples kept before the crossing.
    #[arg(long, value_name = "N", default_value_t = 500)]
    pre: usize,
    /// Samples kept from the crossing on (the crossing is the first).
    #[arg(long, value_name = "M", default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    post: u64,
    /// Arm again after each capture (files FILE-0001.csv, ...); stop with Ctrl-C or --duration.
    #[arg(long, requires = "trigger")]
    rearm: bool,
    /// The capture's CSV file.
    #[arg(long, value_name = "FILE", requires = "trigger")]
    out: Option<PathBuf>,
}

/// Parsed `--fields` (a newtype, so clap takes the list as one value).
#[derive(Debug, Clone)]
struct Fields(Vec<usize>);

fn parse_fields(s: &str) -> Result<Fields, String> {
    select::parse_fields(s).map(Fields).map_err(|e| e.to_string())
}

fn parse_field(s: &str) -> Result<usize, String> {
    select::field(s).map_err(|e| e.to_string())
}

fn parse_edge(s: &str) -> Result<Edge, String> {
    s.parse()
}

/// A line on stderr. Never panics (as `eprintln!` does when stderr is a terminal that went
/// away).
fn note(msg: &str) {
    let _ = writeln!(io::stderr(), "ehs-tap: {msg}");
}

fn error(msg: &str) {
    let _ = writeln!(io::stderr(), "error: {msg}");
}

/// Instance, iceoryx2 options and the valve's full scale (V at 100 %) from --config, or
/// --instance/--root and the default full scale.
fn target(cli: &Cli) -> Result<(ServiceNames, IpcOptions, f64), Failure> {
    let mut full_scale_v = ehsd::can::protocol::DEFAULT_VALVE_FULL_SCALE_V;
    let (instance, opts) = match &cli.config {
        Some(path) => {
            let (cfg, _) = cli::axis_config(Some(path))?;
            if !cfg.telemetry.enabled {
                note(&format!(
                    "{}: [telemetry] enabled = false, so that daemon publishes nothing; waiting anyway",
                    path.display()
                ));
            }
            full_scale_v = cfg.can.valve_full_scale_v;
            (cfg.telemetry.instance.clone(), cfg.telemetry.ipc_options())
        }
        None => {
            let env = std::env::var_os(ROOT_ENV).filter(|v| !v.is_empty()).map(PathBuf::from);
            let root = cli.root.clone().or(env);
            if let Some(r) = &root {
                if !r.is_absolute() {
                    let m = format!("--root {}: must be an absolute path", r.display());
                    return Err(Failure::usage(m));
                }
            }
            (cli.instance.clone().unwrap_or_else(|| "axis1".into()), IpcOptions { root_path: root })
        }
    };
    let names = ServiceNames::new(&instance).map_err(Failure::usage)?;
    Ok((names, opts, full_scale_v))
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    // --duration counts from the start: waiting for the daemon is part of it.
    let deadline = cli.duration.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let (names, opts, valve_full_scale_v) = target(&cli)?;
    let view = !cli.csv && cli.trigger.is_none();
    let keys = if view {
        let k = ehsd::tap::tui::check_terminal().and_then(|()| {
            Keyboard::open().map_err(|e| format!("the terminal view's keyboard: {e}"))
        });
        Some(k.map_err(Failure::usage)?)
    } else {
        None
    };
    // A bad trigger is refused at once, not after waiting for a daemon.
    let trigger = cli.trigger.map(|field| TriggerSpec {
        field,
        level: cli.level.expect("clap requires --level with --trigger"),
        edge: cli.edge,
        hysteresis: cli.hysteresis,
        pre: cli.pre,
        post: cli.post as usize,
        rearm: cli.rearm,
    });
    if let Some(spec) = &trigger {
        spec.validate().map_err(Failure::usage)?;
    }
    let stop = stop_flag().map_err(|e| Failure::runtime(format!("signal handlers: {e}")))?;
    let past = || deadline.is_some_and(|d| Instant::now() >= d);
    let give_up =
        || stop.load(Ordering::Relaxed) || past() || keys.as_ref().is_some_and(Keyboard::hung_up);
    let mut tap = match Tap::attach(&names, &opts, cli.history as usize, give_up, note) {
        Ok(Some(t)) => t,
        Ok(None) if past() && !stop.load(Ordering::Relaxed) => {
            let what = format!("no daemon published {} within --duration", names.telemetry);
            return if let Some(spec) = trigger {
                let m = format!("no capture: {what}; {} never armed", FIELDS[spec.field].name);
                Err(Failure::runtime(m))
            } else {
                if cli.csv {
                    let fields =
                        cli.fields.clone().map_or_else(|| (0..FIELDS.len()).collect(), |f| f.0);
                    let mut csv = CsvStream::new(io::stdout().lock(), fields, 1, None);
                    let _ = csv.write_header().and_then(|()| csv.flush());
                }
                note(&format!("0 rows: {what}"));
                Ok(ExitCode::SUCCESS)
            };
        }
        Ok(None) => return Ok(ExitCode::SUCCESS),
        Err(e) => return Err(Failure::runtime(e)),
    };
    let fields = cli.fields.clone().map_or_else(|| (0..FIELDS.len()).collect(), |f| f.0);
    let result = if cli.csv {
        note(&format!("attached to {}", names.telemetry));
        run_csv(&mut tap, &stop, deadline, fields, &cli)
    } else if let Some(spec) = trigger {
        let out = cli.out.clone().expect("clap requires --out with --trigger");
        run_trigger(&mut tap, &stop, deadline, spec, &fields, &out)
    } else {
        let keys = keys.as_ref().expect("opened for the view");
        ehsd::tap::tui::run(&mut tap, keys, &stop, deadline, valve_full_scale_v).map(|end| {
            if let ehsd::tap::tui::ViewEnd::TerminalGone(why) = end {
                note(&format!("left the view: {why}"));
            }
            ExitCode::SUCCESS
        })
    };
    let g = tap.gaps;
    if view {
        // The view has cleared the screen; leave the counts behind.
        note(&format!(
            "received {} samples, {} gaps ({} lost), {} restarts",
            g.received, g.gaps, g.lost, g.restarts
        ));
    }
    match result {
        Ok(code) => Ok(code),
        Err(TapError::Io(e)) if is_broken_pipe(&e) => Ok(ExitCode::SUCCESS),
        Err(e) => Err(Failure::runtime(e)),
    }
}

fn run_csv(
    tap: &mut Tap,
    stop: &AtomicBool,
    deadline: Option<Instant>,
    fields: Vec<usize>,
    cli: &Cli,
) -> Result<ExitCode, TapError> {
    let out = BufWriter::with_capacity(1 << 16, io::stdout().lock());
    let mut csv = CsvStream::new(out, fields, cli.every, cli.count);
    csv.write_header()?;
    csv.flush()?;
    let end = drive(tap, stop, deadline, &mut csv)?;
    let g = tap.gaps;
    let why = match end {
        End::Done => "count reached",
        End::Signal => "signal",
        End::Deadline => "duration reached",
        End::DaemonGone => "the daemon stopped publishing",
    };
    note(&format!(
        "{} rows ({why}); {} gaps ({} samples lost), {} restarts",
        csv.written(),
        g.gaps,
        g.lost,
        g.restarts
    ));
    Ok(ExitCode::SUCCESS)
}

fn run_trigger(
    tap: &mut Tap,
    stop: &AtomicBool,
    deadline: Option<Instant>,
    spec: TriggerSpec,
    fields: &[usize],
    out: &Path,
) -> Result<ExitCode, TapError> {
    let name = FIELDS[spec.field].name;
    let edge = format!("{:?}", spec.edge).to_lowercase();
    note(&format!(
        "armed on {}: {name} {edge} through {} ({} pre + {} post samples)",
        tap.names().telemetry,
        spec.level,
        spec.pre,
        spec.post
    ));
    let mut trig = Trigger::new(spec);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut sink = FnSink(|s: &ehsd::telemetry::TelemetrySample| {
        let v = s.value(spec.field);
        lo = lo.min(v);
        hi = hi.max(v);
        let Some(c) = trig.push(s) else { return Ok(ControlFlow::Continue(())) };
        let path = if spec.rearm { numbered_path(out, trig.captures()) } else { out.to_path_buf() };
        write_capture(&path, fields, &c)
            .map_err(|e| io::Error::new(e.kind(), format!("--out {}: {e}", path.display())))?;
        let t = c.trigger_sample();
        note(&format!(
            "triggered at cycle {} ({name} = {}): saved {} pre + {} post samples to {}",
            t.cycle,
            t.value(spec.field),
            c.trigger_index,
            c.samples.len() - c.trigger_index,
            path.display()
        ));
        Ok(if trig.is_stopped() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) })
    });
    let end = drive(tap, stop, deadline, &mut sink)?;
    if trig.captures() > 0 {
        return Ok(ExitCode::SUCCESS);
    }
    let why = match end {
        End::Signal => "stopped by a signal",
        End::Deadline => "--duration passed",
        End::DaemonGone => "the daemon stopped publishing",
        End::Done => "done",
    };
    let seen =
        if lo <= hi { format!("it ranged over [{lo}, {hi}]") } else { "no samples arrived".into() };
    let state =
        if trig.is_capturing() { "; a capture was still collecting post samples" } else { "" };
    error(&format!(
        "no capture ({why}): {name} did not cross {} {edge}; {seen}{state}",
        spec.level
    ));
    Ok(ExitCode::from(1))
}
