//! ehs-sim: offline closed-loop simulator of ehsd's controllers (no CAN, no real time).
//!
//! `ehs-sim paper` reproduces the paper's Section 4 comparison; `ehs-sim run` runs one
//! scenario file. Exit codes: 0 ok, 1 run/output failure, 2 bad command line or scenario file.

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use ehsd::cli::{self, Failure};
use ehsd::estimator::EstimatorTuning;
use ehsd::params::PlantParams;
use ehsd::plot::{self, PlotInfo};
use ehsd::report::{self, CaseOutcome, GainSet, PaperCase, Record};
use ehsd::scenario::Scenario;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "ehs-sim",
    version,
    about = "Offline simulator of the ehsd cylinder controllers (PPC-DSC and PI)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the paper's Section 4 cases (2 demands x nominal/uncertain plant x PPC/PI) and
    /// print them next to the paper's steady tracking errors.
    Paper(PaperArgs),
    /// Run one scenario file (TOML, see config/scenarios/) and print its metrics.
    Run(RunArgs),
    /// Design the PPC gains for a cylinder (`design = "auto"`) and print them, with the
    /// margins and bandwidths they achieve, as TOML the daemon's config reads.
    Design(DesignArgs),
    /// Robustness campaign: draw cylinders from the issue-9 envelope, design gains for each,
    /// run both paper demands with the paper's uncertainty on top, print the distribution.
    Campaign(CampaignArgs),
    /// Replay a logged sim-bus run (an ehs-logger MCAP file) through the daemon's own cycle
    /// and compare every logged valve command bit for bit: "replay: N cycles, identical", or
    /// the first differing cycle with both values (exit 1).
    Replay(ReplayArgs),
}

#[derive(Args, Debug)]
struct ReplayArgs {
    /// The ehs-logger MCAP file of the run (from the daemon's first cycle, without gaps).
    log: PathBuf,
    /// The config file the daemon ran with (checked against the log's config_hash).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
}

#[derive(Args, Debug)]
struct CampaignArgs {
    /// Number of cylinders drawn (two runs each).
    #[arg(long, value_name = "N", default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    plants: u32,
    /// Seed of the draw: the same seed draws the same cylinders.
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
    /// Simulated time of each run (s); the steady error is the max |e| over the last 5 s.
    #[arg(long, value_name = "S", default_value_t = 20.0, value_parser = simulated_seconds)]
    duration: f64,
    /// Loop rate the gains are designed for and the runs sampled at (Hz), the measurement one
    /// sample late as in the daemon.
    #[arg(long, value_name = "R", default_value_t = 1000.0, value_parser = rate_hz)]
    rate_hz: f64,
    /// Print one JSON object {summary, runs} instead of the text report.
    #[arg(long)]
    json: bool,
    /// How many worst runs to name (and write with --write-worst).
    #[arg(long, value_name = "N", default_value_t = 5)]
    worst: usize,
    /// Write the worst runs as scenario files into DIR (rerun with `ehs-sim run --scenario`).
    #[arg(long, value_name = "DIR")]
    write_worst: Option<PathBuf>,
    /// Worker threads (default: the number of CPUs).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    /// Draw the steady errors' distribution (both demands, with the targets) as a PNG.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct DesignArgs {
    /// The cylinder: a TOML file with a `[model]` table (a daemon config or a scenario) or
    /// the model's keys at the top level. Its `[estimator]` table, if any, gives the
    /// measurement delay and sensor noise the design assumes.
    #[arg(long, value_name = "FILE")]
    model: PathBuf,
    /// Loop rate (Hz) the gains are designed for (the daemon's `loop.rate_hz`).
    #[arg(long, value_name = "R", default_value_t = 1000.0, value_parser = rate_hz)]
    rate_hz: f64,
}

#[derive(Args, Debug)]
struct PaperArgs {
    /// Simulated time of each case, in seconds. The steady error is the max |e| over the
    /// last 5 s (or the whole run if shorter).
    #[arg(long, value_name = "S", default_value_t = 20.0, value_parser = simulated_seconds)]
    duration: f64,
    /// PPC gain set of the cases ("paper" is not stable in the 1 kHz loop with a one-sample
    /// measurement delay).
    #[arg(long, value_enum, default_value_t = GainSet::Sampled)]
    gains: GainSet,
    /// Write one PNG per case into DIR (figNN-<controller>-<demand>-<plant>.png, the
    /// equivalents of the paper's Figures 3-10): position vs demand, error with the ±rho
    /// envelope, steady error (last 5 s) zoomed, valve command. Creates DIR if needed.
    #[arg(long, value_name = "DIR")]
    plot_dir: Option<PathBuf>,
    /// Print one JSON object per case and line instead of the table (SI units; errors are
    /// null for a diverged run).
    #[arg(long)]
    json: bool,
    /// Worker threads (default: the number of CPUs).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Scenario file (TOML). Every section is optional and defaults to the paper's nominal
    /// low-demand PPC case; unknown or invalid fields are reported by name (exit code 2).
    #[arg(long, value_name = "FILE")]
    scenario: PathBuf,
    /// Override the file's duration_s, in seconds.
    #[arg(long, value_name = "S", value_parser = simulated_seconds)]
    duration: Option<f64>,
    /// Write the trace as CSV, one row per sample, columns t,yd,x1,x2,x3,u,e,rho in SI units
    /// (s, m, m, m/s, Pa, V, m, -). "-" writes to stdout (then the metrics go to stderr).
    #[arg(long, value_name = "OUT")]
    csv: Option<PathBuf>,
    /// Write a PNG: position vs demand, error with the ±rho envelope (PPC), steady error
    /// (last 5 s) zoomed, valve command.
    #[arg(long, value_name = "OUT.png")]
    plot: Option<PathBuf>,
    /// Print the metrics as one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// A simulated duration: positive and at most 1e5 s (a day of 1 kHz samples is already 86 M rows).
fn simulated_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 1.0e5 => Ok(v),
        Ok(v) => Err(format!("must be a positive number of seconds up to 1e5, got {v}")),
        Err(e) => Err(e.to_string()),
    }
}

/// A loop rate: 100 Hz to 20 kHz.
fn rate_hz(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (100.0..=20_000.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("must be within 100..20000 Hz, got {v}")),
        Err(e) => Err(e.to_string()),
    }
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    match cli.command {
        Command::Paper(a) => paper(a),
        Command::Run(a) => run_scenario(a),
        Command::Design(a) => design(a),
        Command::Campaign(a) => campaign(a),
        Command::Replay(a) => replay(a),
    }
    .map(|()| ExitCode::SUCCESS)
}

fn figure_title(case: &PaperCase, gains: GainSet) -> String {
    format!(
        "Fig. {} equivalent: {}, {} demand, {} plant (PPC gains: {})",
        case.paper_figure(),
        case.controller.as_str().to_uppercase(),
        case.demand.as_str(),
        case.plant.as_str(),
        gains.as_str()
    )
}

fn warn_if_unlabelled() {
    if plot::load_font().is_none() {
        eprintln!(
            "ehs-sim: warning: no TTF font found (install fonts-dejavu-core or set EHS_SIM_FONT); plots have no labels"
        );
    }
}

fn paper(a: PaperArgs) -> Result<(), Failure> {
    let gains = a.gains;
    let cases = PaperCase::all();
    if let Some(dir) = &a.plot_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        warn_if_unlabelled();
    }
    let threads = a
        .threads
        .map(usize::from)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let plot_case = |o: &CaseOutcome| -> Result<(), plot::PlotError> {
        let (Some(dir), Some(rows)) = (&a.plot_dir, &o.trace) else { return Ok(()) };
        let path = dir.join(format!(
            "fig{:02}-{}.png",
            o.case.paper_figure(),
            &o.case.name()["paper-".len()..]
        ));
        let info = PlotInfo {
            title: figure_title(&o.case, gains),
            envelope: o.case.controller == ehsd::control::ControllerKind::Ppc,
        };
        plot::plot_trace(&path, rows, &info)
    };
    let results =
        report::run_parallel(&cases, gains, a.duration, a.plot_dir.is_some(), threads, plot_case);
    let mut outcomes = Vec::with_capacity(results.len());
    for r in results {
        // The built-in cases always validate, so any error here is an output failure.
        outcomes.push(r.map_err(anyhow::Error::from)?);
    }
    let mut out = std::io::stdout().lock();
    if a.json {
        for o in &outcomes {
            writeln!(out, "{}", o.record(gains).to_json())?;
        }
    } else {
        write!(out, "{}", report::paper_table(&outcomes, gains))?;
        if outcomes.iter().any(|o| o.metrics.diverged) {
            writeln!(out, "(div@T = the loop went unstable at T s (|x1| > 10 m or non-finite); the run stopped there)")?;
        }
        if let Some(dir) = &a.plot_dir {
            writeln!(out, "plots written to {}", dir.display())?;
        }
    }
    Ok(())
}

fn load(path: &Path, duration: Option<f64>) -> Result<Scenario, Failure> {
    let mut s = Scenario::from_file(path)
        .map_err(|e| Failure::usage(format!("{:#}", anyhow::Error::from(e))))?;
    if let Some(d) = duration {
        s.duration_s = d;
    }
    Ok(s)
}

fn replay(a: ReplayArgs) -> Result<(), Failure> {
    use ehsd::replay::{config_hashes, logged_commands, logged_cycles, replay, Outcome};
    let usage = |e: String| Failure::usage(e);
    let bytes =
        std::fs::read(&a.config).map_err(|e| usage(format!("{}: {e}", a.config.display())))?;
    let cfg = ehsd::config::AxisConfig::from_file(&a.config).map_err(|e| usage(e.to_string()))?;
    let log = ehsd::logger::read::read_mcap(&a.log).map_err(usage)?;
    let hash = ehsd::config::config_hash(&bytes);
    let hashes = config_hashes(&log);
    if !hashes.is_empty() && hashes != [hash] {
        return Err(usage(format!(
            "{}: the log ran config_hash {hashes:x?}, {} hashes to {hash:#x}",
            a.log.display(),
            a.config.display()
        )));
    }
    let cycles = logged_cycles(&log).map_err(|e| usage(format!("{}: {e}", a.log.display())))?;
    let commands = logged_commands(&log).map_err(|e| usage(format!("{}: {e}", a.log.display())))?;
    let outcome =
        replay(&cfg, &cycles, &commands).map_err(|e| usage(format!("{}: {e}", a.log.display())))?;
    println!("{}", outcome.line());
    match outcome {
        Outcome::Identical { .. } => Ok(()),
        Outcome::Differs { .. } => {
            Err(Failure::runtime(format!("{}: the replay differs from the log", a.log.display())))
        }
    }
}

fn run_scenario(a: RunArgs) -> Result<(), Failure> {
    let scenario = load(&a.scenario, a.duration)?;
    let keep = a.csv.is_some() || a.plot.is_some();
    if a.plot.is_some() {
        warn_if_unlabelled();
    }
    // Errors found only when the run starts (an unreadable profile or load file) are input
    // errors too.
    let (metrics, trace) = report::run_scenario(&scenario, keep).map_err(|e| {
        Failure::usage(format!(
            "{:#}",
            anyhow::Error::from(e).context(a.scenario.display().to_string())
        ))
    })?;
    let rows = trace.unwrap_or_default();
    let csv_to_stdout = a.csv.as_deref() == Some(Path::new("-"));
    if let Some(p) = &a.csv {
        if csv_to_stdout {
            report::write_csv(std::io::stdout().lock(), &rows).context("writing CSV to stdout")?;
        } else {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create {}", p.display()))?;
            report::write_csv(std::io::BufWriter::new(f), &rows)
                .with_context(|| format!("writing {}", p.display()))?;
        }
    }
    if let Some(p) = &a.plot {
        let info = PlotInfo {
            title: format!(
                "{} ({})",
                scenario.name,
                scenario.controller.kind.as_str().to_uppercase()
            ),
            envelope: scenario.controller.kind == ehsd::control::ControllerKind::Ppc,
        };
        plot::plot_trace(p, &rows, &info)?;
    }
    let text = if a.json {
        Record::new(&scenario, &metrics).to_json() + "\n"
    } else {
        report::metrics_text(&scenario, &metrics)
    };
    if csv_to_stdout {
        eprint!("{text}");
    } else {
        print!("{text}");
    }
    Ok(())
}

/// The model (and estimator base) of a `--model` file, errors naming the file and key.
fn read_model(path: &Path) -> Result<(PlantParams, EstimatorTuning), Failure> {
    let bad = |e: String| Failure::usage(format!("{}: {e}", path.display()));
    let text = std::fs::read_to_string(path)
        .map_err(|e| Failure::usage(format!("cannot read {}: {e}", path.display())))?;
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let estimator = match table.remove("estimator") {
        Some(v) => v.try_into().map_err(|e: toml::de::Error| bad(format!("estimator: {e}")))?,
        None => EstimatorTuning::default(),
    };
    let model_table = match table.remove("model") {
        Some(toml::Value::Table(t)) => t,
        Some(_) => return Err(bad("model must be a table".into())),
        // The model's keys at the top level; other tables (a config's) are not the model's.
        None => table.into_iter().filter(|(_, v)| !v.is_table()).collect(),
    };
    let model: PlantParams = toml::Value::Table(model_table)
        .try_into()
        .map_err(|e: toml::de::Error| bad(format!("model: {}", e.to_string().trim_end())))?;
    model.validate().map_err(|e| bad(format!("model.{e}")))?;
    Ok((model, estimator))
}

fn design(a: DesignArgs) -> Result<(), Failure> {
    let (model, estimator) = read_model(&a.model)?;
    let d = ehsd::control::design::design(&model, 1.0 / a.rate_hz, &estimator)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.model.display()))?;
    print!("{}", d.to_toml().map_err(anyhow::Error::msg)?);
    Ok(())
}

fn campaign(a: CampaignArgs) -> Result<(), Failure> {
    let threads = a
        .threads
        .map(usize::from)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let runs = ehsd::campaign::run(a.plants as usize, a.seed, a.duration, a.rate_hz, threads);
    if let Some(dir) = &a.write_worst {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for r in ehsd::campaign::worst(&runs, a.worst) {
            let demand = if r.demand == "low" {
                ehsd::scenario::PaperDemand::Low
            } else {
                ehsd::scenario::PaperDemand::High
            };
            let s = r.cylinder.scenario(demand, a.duration, a.rate_hz);
            let path = dir.join(format!("{}.toml", s.name));
            let text = ehsd::campaign::scenario_toml(&s).map_err(anyhow::Error::msg)?;
            std::fs::write(&path, text)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    if let Some(path) = &a.plot {
        ehsd::campaign::plot(&runs, a.seed, path)?;
    }
    let mut out = std::io::stdout().lock();
    if a.json {
        let v = serde_json::json!({ "summary": ehsd::campaign::Summary::of(&runs), "runs": runs });
        writeln!(out, "{v}")?;
    } else {
        write!(out, "{}", ehsd::campaign::text(&runs, a.worst))?;
    }
    Ok(())
}
