//! ehs-ident: the plant's parameters fitted to a logged run (issue 10, docs/commissioning.md).
//!
//! Exit codes: 0 identified, 1 the run cannot be identified (the reason is printed), 2 bad
//! arguments, config or log.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use ehsd::cli::{self, Failure};
use ehsd::commission;
use ehsd::freqresp::{self, ResponsePoint};
use ehsd::ident::{identify, IdentOptions, Identified, Record};
use ehsd::ident_plot;
use ehsd::params::PlantParams;
use ehsd::reference::Waveform;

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
return pressure and the valve's stroke come from the config's [model] (datasheet values). The \
bulk modulus is fitted in the run's band above 60 Hz (the experiment's 80–305 Hz components) \
and written only when that band's compressibility flow was large enough, else the base value \
is kept (docs/commissioning.md). Prints the fit with standard deviations and writes the identified \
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
    /// Write DIR/bode.png (measured command → position response at the config's multisine
    /// frequencies against the identified model's) and DIR/overlay.png (the identified plant
    /// driven by the logged command, over the measured position and load pressure).
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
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
    /// Write the sim-bus axis configs of cylinders drawn from the campaign's envelope (the
    /// truth in [sim.plant] only, the paper's guesses in [model]) as DIR/cyl-NN.toml, and
    /// their truths as DIR/cyl-NN-truth.json (tools/commission-campaign runs them).
    Campaign {
        /// How many cylinders.
        #[arg(long, value_name = "N", default_value_t = 20)]
        plants: usize,
        /// Seed of the draw (the same seed draws the same cylinders as `ehs-sim campaign`).
        #[arg(long, value_name = "S", default_value_t = 1)]
        seed: u64,
        /// Where to write them.
        #[arg(long, value_name = "DIR")]
        dir: PathBuf,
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
            let out = commission::commissioned_config(&read(config)?, &m)
                .map_err(|e| Failure::usage(format!("{}: {e}", config.display())))?;
            for n in &out.notes {
                eprintln!("ehs-ident apply: {n}");
            }
            print!("{}", out.text);
            return Ok(ExitCode::SUCCESS);
        }
        Some(Cmd::Campaign { plants, seed, dir }) => {
            campaign(*plants, *seed, dir)?;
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
    let opts =
        IdentOptions { delay_samples: cfg.known_loop_delay_samples(), ..IdentOptions::default() };
    let id = identify(&record, &cfg.model, &opts)
        .map_err(|e| Failure::runtime(format!("{}: {e}", log_path.display())))?;
    if let Some(out) = &cli.out {
        let text = model_toml(&id).map_err(Failure::runtime)?;
        std::fs::write(out, text)
            .map_err(|e| Failure::runtime(format!("--out {}: {e}", out.display())))?;
    }
    if let Some(dir) = &cli.plots {
        plots(dir, &record, &id, &cfg.reference.waveform).map_err(Failure::runtime)?;
    }
    let n = record.x_m.len();
    if cli.json {
        println!("{}", report_json(&id, n, record.dt_s));
    } else {
        print!("{}", report_text(&id, n, record.dt_s));
    }
    Ok(ExitCode::SUCCESS)
}

fn campaign(plants: usize, seed: u64, dir: &std::path::Path) -> Result<(), Failure> {
    use rand::SeedableRng;
    let w = |p: std::path::PathBuf, text: String| {
        std::fs::write(&p, text).map_err(|e| Failure::runtime(format!("{}: {e}", p.display())))
    };
    std::fs::create_dir_all(dir)
        .map_err(|e| Failure::runtime(format!("{}: {e}", dir.display())))?;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    for i in 0..plants {
        let c = ehsd::campaign::Cylinder::draw(&mut rng, i);
        let (text, truth) = commission::campaign_config(&c).map_err(Failure::runtime)?;
        w(dir.join(format!("cyl-{i:02}.toml")), text)?;
        let json = serde_json::json!({
            "cylinder": c,
            "m_kg": truth.m_kg,
            "beta_e_pa": truth.beta_e_pa,
            "flow_gain": truth.cd * truth.w_m * truth.ksv_mpv / truth.oil_density_kgpm3.sqrt(),
            "valve_natural_hz": truth.valve_natural_hz,
            "ctl_m3ps_pa": truth.ctl_m3ps_pa,
            "ps_pa": truth.ps_pa,
            "hydraulic_hz": truth.hydraulic_natural_frequency_radps() / std::f64::consts::TAU,
        });
        w(dir.join(format!("cyl-{i:02}-truth.json")), json.to_string())?;
    }
    Ok(())
}

/// The report's two PNGs (`--plots`).
fn plots(
    dir: &std::path::Path,
    r: &Record,
    id: &Identified,
    waveform: &Waveform,
) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("--plots {}: {e}", dir.display()))?;
    // The experiment's own frequencies: there the command's excitation dominates.
    let mut freqs: Vec<f64> = match waveform {
        Waveform::Multisine { components } => components.iter().map(|c| c.frequency_hz).collect(),
        _ => (0..24).map(|i| 10f64.powf(i as f64 / 8.0)).collect(),
    };
    freqs.retain(|f| *f < 0.5 / r.dt_s);
    freqs.sort_by(f64::total_cmp);
    let measured = freqresp::measured_response(r, &freqs);
    let (lo, hi) = (freqs.first().copied().unwrap_or(1.0), freqs.last().copied().unwrap_or(100.0));
    let model: Vec<ResponsePoint> = (0..=200)
        .map(|i| {
            let f = lo * 0.8 * (hi * 1.25 / (lo * 0.8)).powf(i as f64 / 200.0);
            ResponsePoint { f_hz: f, h: freqresp::model_response(id, r.dt_s, f) }
        })
        .collect();
    ident_plot::bode(&dir.join("bode.png"), "command u -> position x", &measured, &model)
        .map_err(|e| e.to_string())?;
    // One second from the longest stretch, after its first two seconds (the blend).
    let g = r.stretches().into_iter().max_by_key(|g| g.len()).ok_or("no stretch")?;
    let skip = ((2.0 / r.dt_s) as usize).min(g.len() / 2);
    let len = ((1.0 / r.dt_s) as usize).min(g.len() - skip);
    let (meas, sim) = freqresp::simulate_logged(r, id, g.start + skip, len);
    ident_plot::overlay(
        &dir.join("overlay.png"),
        "identified plant driven by the logged command",
        &meas,
        &sim,
    )
    .map_err(|e| e.to_string())
}

fn model_toml(id: &Identified) -> Result<String, String> {
    let mut t = toml::Table::new();
    t.insert("model".into(), toml::Value::try_from(id.model).map_err(|e| e.to_string())?);
    let body = toml::to_string(&t).map_err(|e| e.to_string())?;
    Ok(format!(
        "# Identified by ehs-ident (flow gain as cd, ctl, m, b, k, coulomb, valve, and beta_e \
         when the run excited it: {}); the rest is the base [model].\n{body}",
        if id.beta_observable { "it did" } else { "it did not, the base value is kept" }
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
        "beta_e_pa": id.beta_e_pa.map(pair),
        "beta_e_used": id.beta_observable,
        "beta_e_model_pa": id.model.beta_e_pa,
        "compressibility_share": id.compressibility_share,
        "beta_misfit": id.beta_misfit,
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
    match id.beta_e_pa {
        Some(b) if id.beta_observable => s += &line("bulk modulus β_e", b, "Pa"),
        Some((b, _)) => {
            s += &format!(
                "  (bulk modulus estimate {b:.3e} Pa not used: compressibility share {:.1} % of \
                 the high band's flow, the base value {:.3e} Pa is kept)\n",
                100.0 * id.compressibility_share,
                id.model.beta_e_pa
            )
        }
        None => {
            s += &format!(
                "  (no bulk modulus from this run: the base value {:.3e} Pa is kept)\n",
                id.model.beta_e_pa
            )
        }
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
