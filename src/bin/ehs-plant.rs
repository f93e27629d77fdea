//! ehs-plant: the simulated hydraulic cylinder on a CAN bus (valve amplifier with watchdog,
//! eq. (1) in real time, position and pressure sensors). The logic is `ehsd::rig`; this file
//! parses flags and moves frames between the rig and the socket. See docs/ehs-plant.md.
//!
//! Exit codes: 0 ok (also after SIGTERM/SIGINT), 1 runtime failure (CAN, status file),
//! 2 bad command line or scenario file.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Args, Parser, Subcommand, ValueEnum};
use ehsd::can::{
    CanProtocol, Codec, Decoded, FrameKind, Reject, RxValidator, ValveMode, ValveSetpoint,
};
use ehsd::can_socket::CanBus;
use ehsd::cli::{self, Failure};
use ehsd::load::{Load, LoadSpec};
use ehsd::params::{PlantParams, Uncertainty};
use ehsd::plant::{Plant, State};
use ehsd::rig::{self, FaultConfig, Pacing, Rig, RigConfig};
use ehsd::rt::{self, RtConfig, RtPolicy};
use ehsd::scenario::Scenario;
use ehsd::sim::SensorNoise;

#[derive(Parser, Debug)]
#[command(
    name = "ehs-plant",
    version,
    about = "Simulated electro-hydraulic cylinder on a CAN bus: reads ValveSetpoint frames, integrates eq. (1) \
             in real time, publishes SensorPosition/SensorPressure frames",
    long_about = "Simulated electro-hydraulic cylinder on a CAN bus.\n\n\
        Reads ValveSetpoint frames (checked like the daemon checks its input: id, DLC, CRC, alive counter, \
        range), drives the valve like an amplifier (enable clear or mode Off/Safe -> fail-safe spool \
        position, centre; enable with ClosedLoop -> the command, % of spool stroke; mode 3 is rejected as out_of_range), integrates eq. (1) with the TRUE plant parameters and \
        publishes SensorPosition and SensorPressure frames: every 1 ms (default), on every SYNC frame \
        (--sync), or one simulated millisecond per setpoint (--lockstep).\n\n\
        Valve watchdog (not in --lockstep): after --watchdog-ms without a valid setpoint the spool goes to \
        the fail-safe position, a line saying watchdog_tripped goes to stderr and the trip is counted; only a \
        valid setpoint with the enable bit set recovers. The watchdog arms with the first valid setpoint.\n\n\
        Lockstep order (matches ehs-sim with delay_samples = 1): at start the plant publishes y(t0); on each \
        valid setpoint u_k it first publishes y(t_k), the sample of its current state, then advances 1 ms with \
        u_k. N setpoints therefore produce N + 1 sensor pairs.\n\n\
        Subcommands: encode-setpoint prints a ValveSetpoint frame for cansend; check-dump validates \
        candump -L output. Exit codes: 0 ok (also on SIGTERM/SIGINT), 1 runtime failure, 2 bad usage.",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print one ValveSetpoint frame as `201#XXXXXXXXXXXXXXXX` (cansend's syntax).
    EncodeSetpoint(EncodeArgs),
    /// Read `candump -L` lines from stdin, check every frame as the daemon would (id, DLC, CRC,
    /// alive counter, range) and print `key value` lines: frames, accepted per kind, rejects per
    /// reason, lost, first/last position.
    CheckDump,
}

#[derive(Args, Debug)]
struct EncodeArgs {
    /// Valve command in % of full spool stroke (what the frame carries).
    #[arg(long, value_name = "PCT", allow_negative_numbers = true, conflicts_with = "command_v")]
    command_pct: Option<f64>,
    /// Valve command in the model's V (±x_vmax/K_sv = ±1612.245 V is ±100 %), converted to %.
    #[arg(long, value_name = "V", allow_negative_numbers = true, default_value_t = 0.0)]
    command_v: f64,
    /// Alive counter 0..=15.
    #[arg(long, value_name = "K", default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=15))]
    counter: u8,
    /// Clear the enable bit.
    #[arg(long)]
    disable: bool,
    #[arg(long, value_enum, default_value_t = ModeArg::ClosedLoop)]
    mode: ModeArg,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ModeArg {
    Off,
    ClosedLoop,
    Safe,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
enum LoadArg {
    /// No external force.
    None,
    /// The paper's Section 4.2 load, F_L = 500 sin(2πt) N.
    Paper,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// CAN interface.
    #[arg(long, value_name = "IF", default_value = "vcan0")]
    can: String,
    /// Publish on every SYNC frame (id 0x080) instead of every 1 ms; the plant still runs in real time.
    #[arg(long, conflicts_with = "lockstep")]
    sync: bool,
    /// Advance exactly 1 ms of simulated time per valid setpoint (no real time, no watchdog).
    #[arg(long)]
    lockstep: bool,
    /// With --lockstep: publish the initial sample y(t0) on the first SYNC frame instead of at
    /// start (for a controller that opens every cycle with a SYNC and may start after the plant).
    #[arg(long, requires = "lockstep")]
    start_on_sync: bool,
    /// Valve watchdog in ms (0 = off): no valid setpoint for this long -> fail-safe spool position.
    #[arg(long, value_name = "N", default_value_t = 20)]
    watchdog_ms: u64,
    /// Fail-safe spool position in % of stroke. The spec requires centre (0, the default);
    /// another value lets a test tell the fail-safe position from a 0 % command.
    #[arg(long, value_name = "PCT", allow_negative_numbers = true, default_value_t = 0.0)]
    fail_safe_pct: f64,
    /// Switch the hydraulic power unit off at this plant time (s): p_S then reads the tank
    /// pressure p_r (exercises the daemon's limits.supply_min_pa interlock).
    #[arg(long, value_name = "S")]
    hpu_off_after: Option<f64>,
    /// With --hpu-off-after: switch the HPU on again at this plant time (s).
    #[arg(long, value_name = "S", requires = "hpu_off_after")]
    hpu_on_after: Option<f64>,
    /// True plant = nominal with the paper's Section 4.2 deviations (ΔC_d = 0.1, Δβ_e = 0.5, …).
    #[arg(long, conflicts_with = "scenario")]
    uncertain: bool,
    /// External load force.
    #[arg(long, value_enum, default_value_t = LoadArg::None, conflicts_with = "scenario")]
    load: LoadArg,
    /// Initial position x1(0) in m (x2 = x3 = 0).
    #[arg(
        long,
        value_name = "M",
        allow_negative_numbers = true,
        default_value_t = 0.02,
        conflicts_with = "scenario"
    )]
    initial_position_m: f64,
    /// Scenario TOML (config/scenarios/*.toml): takes [plant], [uncertainty], [load], [initial], [can] and,
    /// unless the noise flags are given, [sensors] from it; the controller sections are ignored.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Gaussian position noise σ in m (added before the codec's 0.1 µm quantisation).
    #[arg(long, value_name = "M")]
    noise_position_m: Option<f64>,
    /// Gaussian noise σ on each chamber pressure in Pa.
    #[arg(long, value_name = "PA")]
    noise_pressure_pa: Option<f64>,
    /// Noise seed (same generator and order as ehs-sim).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Stop publishing sensor frames after S seconds of plant time.
    #[arg(long, value_name = "S")]
    drop_sensors_after: Option<f64>,
    /// After S seconds keep sending the same sensor values (counters still increment).
    #[arg(long, value_name = "S")]
    freeze_after: Option<f64>,
    /// Corrupt one byte of every Nth sensor frame (bad CRC at the receiver).
    #[arg(long, value_name = "N", default_value_t = 0)]
    corrupt_every: u64,
    /// Every Nth sensor frame repeats the previous alive counter (stale at the receiver).
    #[arg(long, value_name = "N", default_value_t = 0)]
    stale_counter_every: u64,
    /// Send sensor frames D ms after they were sampled.
    #[arg(long, value_name = "D", default_value_t = 0)]
    delay_ms: u64,
    /// Stop after S seconds of wall time (default: run until SIGTERM/SIGINT).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Stop once the plant has simulated S seconds, after sending their last sensor frames
    /// (with --lockstep: S·1000 setpoints, whatever the wall clock did; a test run of a fixed
    /// length on a slow machine).
    #[arg(long, value_name = "S")]
    plant_seconds: Option<f64>,
    /// Write counters and the final state as JSON here at exit.
    #[arg(long, value_name = "FILE")]
    status_json: Option<PathBuf>,
    /// SCHED_FIFO priority (best effort; 0 = stay SCHED_OTHER).
    #[arg(long, value_name = "P", default_value_t = 70, value_parser = clap::value_parser!(u8).range(0..=99))]
    rt_priority: u8,
    /// Pin to these CPUs (comma-separated).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    cpus: Vec<usize>,
    /// Skip all real-time set-up (no FIFO, no mlockall).
    #[arg(long)]
    no_rt: bool,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .init();
    cli::exit(run(Cli::parse()))
}

fn run(cli: Cli) -> Result<ExitCode, Failure> {
    match cli.command {
        Some(Command::EncodeSetpoint(a)) => encode(&a)?,
        Some(Command::CheckDump) => check_dump()?,
        None => {
            // Errors in the flags or the scenario file are bad input (exit 2).
            let (cfg, plant) = build(&cli.run).map_err(|e| Failure::usage(format!("{e:#}")))?;
            return Ok(serve(&cli.run, cfg, plant)?);
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn encode(a: &EncodeArgs) -> anyhow::Result<()> {
    let mode = match a.mode {
        ModeArg::Off => ValveMode::Off,
        ModeArg::ClosedLoop => ValveMode::ClosedLoop,
        ModeArg::Safe => ValveMode::Safe,
    };
    let codec = Codec::default();
    let command_pct = a.command_pct.unwrap_or_else(|| codec.pct_from_v(a.command_v));
    let sp = ValveSetpoint { command_pct, enable: !a.disable, mode, counter: a.counter };
    let f = rig::encode_setpoint(&CanProtocol::default(), &sp).map_err(anyhow::Error::msg)?;
    println!("{}", rig::cansend_text(&f));
    Ok(())
}

fn check_dump() -> anyhow::Result<()> {
    let mut v = RxValidator::new(Codec::default());
    let (mut frames, mut unparsed) = (0u64, 0u64);
    let (mut first, mut last) = (None, None);
    for line in std::io::stdin().lock().lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let Some(f) = rig::parse_cansend_text(&line) else {
            unparsed += 1;
            continue;
        };
        frames += 1;
        if let Ok(Decoded::Position(p)) = v.accept(&f) {
            first.get_or_insert(p.position_m);
            last = Some(p.position_m);
        }
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "frames {frames}")?;
    writeln!(out, "unparsed {unparsed}")?;
    for k in FrameKind::ALL {
        writeln!(out, "accepted_{} {}", k.name(), v.accepted(k))?;
    }
    for r in Reject::ALL {
        writeln!(out, "reject_{} {}", r.name(), v.rejects().get(r))?;
    }
    writeln!(out, "lost {}", v.lost())?;
    if let (Some(a), Some(b)) = (first, last) {
        writeln!(out, "first_position_m {a}")?;
        writeln!(out, "last_position_m {b}")?;
    }
    Ok(())
}

/// Rig configuration and plant from the flags (errors here are usage errors, exit 2).
fn build(a: &RunArgs) -> anyhow::Result<(RigConfig, Plant)> {
    let positive = |name: &str, v: Option<f64>| -> anyhow::Result<()> {
        if let Some(v) = v {
            if !(v.is_finite() && v >= 0.0) {
                bail!("--{name} must be a non-negative number, got {v}");
            }
        }
        Ok(())
    };
    positive("noise-position-m", a.noise_position_m)?;
    positive("noise-pressure-pa", a.noise_pressure_pa)?;
    positive("duration", a.duration)?;
    positive("plant-seconds", a.plant_seconds)?;
    let (truth, load, x0, mut noise, protocol) = match &a.scenario {
        Some(path) => {
            let s = Scenario::from_file(path).map_err(|e| anyhow::anyhow!("{e}"))?;
            let load = Load::from_spec(&s.load).map_err(anyhow::Error::msg)?;
            let i = s.initial;
            let noise = s.sensors;
            (
                s.plant.with_uncertainty(&s.uncertainty),
                load,
                State::new(i.x1_m, i.x2_mps, i.x3_pa),
                noise,
                s.can,
            )
        }
        None => {
            let u = if a.uncertain { Uncertainty::paper() } else { Uncertainty::none() };
            let spec = if a.load == LoadArg::Paper { LoadSpec::paper() } else { LoadSpec::None };
            let load = Load::from_spec(&spec).map_err(anyhow::Error::msg)?;
            if !a.initial_position_m.is_finite() {
                bail!("--initial-position-m must be finite");
            }
            let x0 = State::new(a.initial_position_m, 0.0, 0.0);
            (
                PlantParams::nominal().with_uncertainty(&u),
                load,
                x0,
                SensorNoise::default(),
                CanProtocol::default(),
            )
        }
    };
    if let Some(v) = a.noise_position_m {
        noise.position_noise_m = v;
    }
    if let Some(v) = a.noise_pressure_pa {
        noise.pressure_noise_pa = v;
    }
    if let Some(v) = a.seed {
        noise.seed = v;
    }
    truth.validate().map_err(|e| anyhow::anyhow!("plant: {e}"))?;
    let pacing = if a.lockstep {
        Pacing::Lockstep
    } else if a.sync {
        Pacing::Sync
    } else {
        Pacing::FreeRunning
    };
    let cfg = RigConfig {
        protocol,
        pacing,
        period_ns: rig::DEFAULT_PERIOD_NS,
        watchdog_ns: (a.watchdog_ms > 0).then(|| a.watchdog_ms * 1_000_000),
        valve_latency_ns: 0,
        fail_safe_pct: a.fail_safe_pct,
        noise,
        faults: FaultConfig {
            drop_sensors_after_s: a.drop_sensors_after,
            freeze_after_s: a.freeze_after,
            corrupt_every: a.corrupt_every,
            stale_counter_every: a.stale_counter_every,
            delay_ns: a.delay_ms * 1_000_000,
            hpu_off_s: a.hpu_off_after.map(|t| (t, a.hpu_on_after)),
        },
        lockstep_start_on_sync: a.start_on_sync,
    };
    cfg.faults.validate().map_err(anyhow::Error::msg)?;
    Ok((cfg, Plant::new(truth, load, x0)))
}

/// Moves frames between the rig and the CAN socket until SIGTERM/SIGINT, `--duration` or
/// `--plant-seconds`.
fn serve(a: &RunArgs, cfg: RigConfig, plant: Plant) -> anyhow::Result<ExitCode> {
    let stop = rt::install_shutdown_handler().context("signal handlers")?;
    let mut bus = CanBus::open(&a.can)?;
    let proto = cfg.protocol;
    bus.set_filters(&[proto.valve_id, proto.sync_id])?;
    let _rt = if a.no_rt {
        None
    } else {
        let rc = RtConfig {
            policy: RtPolicy::BestEffort,
            fifo_priority: (a.rt_priority > 0).then_some(a.rt_priority),
            cpus: a.cpus.clone(),
            ..RtConfig::default()
        };
        Some(rt::setup_current_thread(&rc).context("real-time set-up")?)
    };

    let start = rt::monotonic_now();
    let end = a.duration.map(|d| start + (d * 1e9) as u64);
    let mut rig = Rig::new(cfg, plant, start).map_err(anyhow::Error::msg)?;
    let period = cfg.period_ns;
    let realtime = cfg.pacing != Pacing::Lockstep;
    let mut next_tick = start + period;
    let (mut missed_ticks, mut tx_failed, mut trips_seen) = (0u64, 0u64, 0u64);
    eprintln!("ehs-plant: running on {} ({:?})", a.can, cfg.pacing);

    loop {
        let mut now = rt::monotonic_now();
        if stop.load(std::sync::atomic::Ordering::Relaxed) || end.is_some_and(|e| now >= e) {
            break;
        }
        while let Some(f) = rig.pop_due(now) {
            if !matches!(bus.send_raw(&f), Ok(ehsd::can_socket::SendOutcome::Sent)) {
                tx_failed += 1;
            }
        }
        // Half a period of slack: the plant's clock is a sum of steps.
        if a.plant_seconds.is_some_and(|s| rig.plant().t_s >= s - 0.5e-9 * period as f64) {
            break;
        }
        // Wake for the next tick, the next delayed frame, the end, or at least every 10 ms.
        let mut wake = now + 10 * period;
        if realtime {
            wake = wake.min(next_tick);
        }
        if let Some(r) = rig.next_release_ns() {
            wake = wake.min(r);
        }
        if let Some(e) = end {
            wake = wake.min(e);
        }
        bus.wait_readable_until(wake)?;
        now = rt::monotonic_now();
        if realtime && now >= next_tick {
            // The tick first: a frame that arrived before it would have ended the wait earlier.
            // Missed ticks are skipped and the grid keeps its phase (rt::Periodic's overrun
            // policy); the plant still integrates across the gap.
            let late = (now - next_tick) / period;
            missed_ticks += late;
            let tick = next_tick + late * period;
            rig.on_tick(tick);
            next_tick = tick + period;
        }
        while let Some(f) = bus.recv_raw()? {
            rig.on_frame(now, &f);
        }
        if rig.watchdog_trips() != trips_seen {
            // Rare event, once per trip: worth a line even in the loop.
            trips_seen = rig.watchdog_trips();
            eprintln!(
                "ehs-plant: watchdog_tripped: no valid setpoint for {} ms, spool to fail-safe {} % (trip {trips_seen})",
                a.watchdog_ms, cfg.fail_safe_pct
            );
        }
    }

    let st = rig.status();
    eprintln!(
        "ehs-plant: stopped: t = {:.3} s, x1 = {:.6} m, setpoints {}, sensor frames {}, watchdog trips {}{}",
        st.state.t_s,
        st.state.x1_m,
        st.setpoints_accepted,
        st.position_frames_sent + st.pressure_frames_sent,
        st.watchdog_trips,
        if st.watchdog_tripped { " (watchdog_tripped)" } else { "" }
    );
    if let Some(path) = &a.status_json {
        let mut v = serde_json::to_value(&st)?;
        v["missed_ticks"] = missed_ticks.into();
        v["tx_failed"] = tx_failed.into();
        v["can"] = serde_json::to_value(bus.stats())?;
        std::fs::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}
