//! ehs-ident: the plant's parameters fitted to a logged run (issue 10, docs/commissioning.md).
//!
//! Exit codes: 0 identified, 1 the run cannot be identified (the reason is printed), 2 bad
//! arguments, config or log.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use ehsd::cli::{self, Failure};
use ehsd::ident::{identify, IdentOptions, Identified, Record};

#[derive(Parser, Debug)]
#[command(
    name = "ehs-ident",
    version,
    about = "Fits the cylinder's physical parameters to a logged closed-loop run",
    long_about = "Reads an ehs-logger MCAP file, takes its longest run of enabled samples \
(measured position, load pressure, applied valve command) and fits eq. (1) of the paper to it: \
flow gain (written as model.cd), leakage C_tl, moving mass, viscous friction, spring rate, Coulomb \
friction, and the servo valve's natural frequency and damping. Piston area, volume, supply and \
return pressure and the valve's stroke come from the config's [model] (datasheet values); the \
bulk modulus is kept from it too (a position loop's run cannot separate it, see \
docs/commissioning.md). Prints the fit with standard deviations and writes the identified \
[model] section with --out.\n\nA run is refused with the reason when the valve was saturated, \
the piston hardly moved, or a parameter is not determined by it.\n\nExit codes: 0 identified, 1 \
refused (reason on stderr), 2 bad arguments, config or log."
)]
struct Cli {
    /// The MCAP log of the identification run (ehs-logger).
    log: PathBuf,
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

fn main() -> ExitCode {
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    let (cfg, _) = cli::axis_config(cli.config.as_deref())?;
    let log = ehsd::logger::read::read_mcap(&cli.log).map_err(Failure::usage)?;
    let samples: Vec<_> = log.telemetry.into_iter().map(|(_, d)| d).collect();
    let record = Record::from_log(&samples, cfg.loop_.dt_s()).ok_or_else(|| {
        Failure::usage(format!("{}: no enabled sample in the log", cli.log.display()))
    })?;
    let id = identify(&record, &cfg.model, &IdentOptions::default())
        .map_err(|e| Failure::runtime(format!("{}: {e}", cli.log.display())))?;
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
