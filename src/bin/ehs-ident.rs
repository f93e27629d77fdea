//! ehs-ident: the plant's parameters fitted to a logged run (issue 10, docs/commissioning.md).
//!
//! Exit codes: 0 identified, 1 the run cannot be identified (the reason is printed), 2 bad
//! arguments, config or log.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use ehsd::cli::{self, Failure};
use ehsd::commission;
use ehsd::ident::{identify, IdentOptions, Identified, Record};
use ehsd::params::PlantParams;

#[derive(Parser, Debug)]
#[command(
    name = "ehs-ident",
    version,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true,
    about = "Fits the cylinder's physical parameters to a logged closed-loop run",
    long_about = "Reads an ehs-logger MCAP file, takes its enabled samples (measured position, \
load pressure, applied valve command; split where periods were missed) and fits eq. (1) of the paper to it: \
flow gain (written as model.cd), leakage C_tl, moving mass, viscous friction, spring rate, Coulomb \
friction, and the servo valve's natural frequency and damping. Piston area, volume, supply and \
return pressure and the valve's stroke come from the config's [model] (datasheet values); the \
bulk modulus is kept from it too (a position loop's run cannot separate it, see \
docs/commissioning.md). Prints the fit with standard deviations and writes the identified \
[model] section with --out.\n\nA run is refused with the reason when the valve was saturated, \
the piston hardly moved, or a parameter is not determined by it.\n\n`ehs-ident experiment` \
prints the identification run's config, `ehs-ident apply` the commissioned one \
(tools/commission runs all three).\n\nExit codes: 0 identified, 1 refused (reason on stderr), 2 \
bad arguments, config or log."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    /// The MCAP log of the identification run (ehs-logger).
    #[arg(required = true)]
    log: Option<PathBuf>,
    /// The axis config: its [model] is the base (geometry, p_s), its loop.rate_hz the sample time.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Write the identified [model] section here (TOML).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Print the result as one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Print the axis config running the identification experiment (PI at low gain, a 1–25 Hz
    /// multisine around the middle of [limits]); every other section as it is.
    Experiment {
        /// The axis config.
        #[arg(long, value_name = "FILE")]
        config: PathBuf,
    },
    /// Print the axis config with the identified [model] and the PPC controller designed from
    /// it (design = "auto"); every other section as it is.
    Apply {
        /// The axis config.
        #[arg(long, value_name = "FILE")]
        config: PathBuf,
        /// The identified model (ehs-ident --out).
        #[arg(long, value_name = "FILE")]
        model: PathBuf,
    },
}

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn read(path: &std::path::Path) -> Result<String, Failure> {
    std::fs::read_to_string(path).map_err(|e| Failure::usage(format!("{}: {e}", path.display())))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    match &cli.cmd {
        Some(Cmd::Experiment { config }) => {
            let text = commission::experiment_config(&read(config)?)
                .map_err(|e| Failure::usage(format!("{}: {e}", config.display())))?;
            print!("{text}");
            return Ok(ExitCode::SUCCESS);
        }
        Some(Cmd::Apply { config, model }) => {
            let m: toml::Table = toml::from_str(&read(model)?)
                .map_err(|e| Failure::usage(format!("{}: {e}", model.display())))?;
            let m: PlantParams = m
                .get("model")
                .cloned()
                .ok_or_else(|| Failure::usage(format!("{}: no [model]", model.display())))?
                .try_into()
                .map_err(|e| Failure::usage(format!("{}: [model]: {e}", model.display())))?;
            let text = commission::commissioned_config(&read(config)?, &m)
                .map_err(|e| Failure::usage(format!("{}: {e}", config.display())))?;
            print!("{text}");
            return Ok(ExitCode::SUCCESS);
        }
        None => {}
    }
    let log_path = cli.log.clone().expect("clap requires LOG without a subcommand");
    let (cfg, _) = cli::axis_config(cli.config.as_deref())?;
    let log = ehsd::logger::read::read_mcap(&log_path).map_err(Failure::usage)?;
    let samples: Vec<_> = log.telemetry.into_iter().map(|(_, d)| d).collect();
    let record = Record::from_log(&samples, cfg.loop_.dt_s()).ok_or_else(|| {
        Failure::usage(format!("{}: no enabled sample in the log", log_path.display()))
    })?;
    let id = identify(&record, &cfg.model, &IdentOptions::default())
        .map_err(|e| Failure::runtime(format!("{}: {e}", log_path.display())))?;
    if let Some(out) = &cli.out {
        let text = model_toml(&id).map_err(Failure::runtime)?;
        std::fs::write(out, text)
            .map_err(|e| Failure::runtime(format!("--out {}: {e}", out.display())))?;
    }
    let n = record.x_m.len();
    if cli.json {
        println!("{}", report_json(&id, n, record.dt_s));
    } else {
        print!("{}", report_text(&id, n, record.dt_s));
    }
    Ok(ExitCode::SUCCESS)
}

fn model_toml(id: &Identified) -> Result<String, String> {
    let mut t = toml::Table::new();
    t.insert("model".into(), toml::Value::try_from(id.model).map_err(|e| e.to_string())?);
    let body = toml::to_string(&t).map_err(|e| e.to_string())?;
    Ok(format!(
        "# Identified by ehs-ident (flow gain as cd, ctl, m, b, k, coulomb, valve); the rest \
         is the base [model].\n{body}"
    ))
}

fn report_json(id: &Identified, n: usize, dt_s: f64) -> serde_json::Value {
    let pair = |(v, sd): (f64, f64)| serde_json::json!({"value": v, "sd": sd});
    serde_json::json!({
        "samples": n,
        "duration_s": n as f64 * dt_s,
        "flow_gain": pair(id.flow_gain),
        "ctl_m3ps_pa": pair(id.ctl_m3ps_pa),
        "m_kg": pair(id.m_kg),
        "b_nspm": pair(id.b_nspm),
        "k_npm": pair(id.k_npm),
        "coulomb_n": pair(id.coulomb_n),
        "offset_n": id.offset_n,
        "valve_natural_hz": id.valve_natural_hz,
        "valve_damping": id.valve_damping,
        "delay_samples": id.delay_samples,
        "beta_e_estimate_pa": id.beta_e_pa.map(pair),
        "flow_misfit": id.flow_misfit,
        "force_misfit": id.force_misfit,
        "saturated_fraction": id.saturated_fraction,
    })
}

fn report_text(id: &Identified, n: usize, dt_s: f64) -> String {
    let line = |name: &str, (v, sd): (f64, f64), unit: &str| {
        let rel = if v != 0.0 { 100.0 * sd / v.abs() } else { f64::INFINITY };
        format!("  {name:<22} {v:>12.5e} {unit:<10} ± {rel:.1} %\n")
    };
    let mut s = format!("identified from {n} samples ({:.1} s)\n", n as f64 * dt_s);
    s += &line("flow gain", id.flow_gain, "m³/s/V/√Pa");
    s += &line("leakage C_tl", id.ctl_m3ps_pa, "m³/s/Pa");
    s += &line("moving mass", id.m_kg, "kg");
    s += &line("viscous friction b", id.b_nspm, "N·s/m");
    s += &line("spring rate K", id.k_npm, "N/m");
    s += &line("Coulomb friction", id.coulomb_n, "N");
    s += &match id.valve_natural_hz {
        Some(f) => format!("  valve                  {f:.0} Hz, damping {:.1}\n", id.valve_damping),
        None => "  valve                  ideal (no lag fitted better)\n".into(),
    };
    if let Some((b, _)) = id.beta_e_pa {
        s += &format!("  (bulk modulus estimate {b:.3e} Pa, not used: the base value is kept)\n");
    }
    s += &format!(
        "  misfit (1 - R²): flow {:.2e}, force {:.2e}; delay {} samples; saturated {:.1} %\n",
        id.flow_misfit,
        id.force_misfit,
        id.delay_samples,
        100.0 * id.saturated_fraction
    );
    s
}
