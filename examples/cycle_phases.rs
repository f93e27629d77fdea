//! Where the loop's per-cycle work goes: times each phase of one daemon cycle on the simulation
//! bus (the same calls `daemon::run_loop` makes, in the same order), in three modes that
//! alternate in blocks within one run, so the host's load hits them alike:
//!
//! - `warm`: cycles back to back, no sleep (caches, TLB and branch predictors stay hot);
//! - `sleep`: paced at the loop rate with absolute `clock_nanosleep` (what ehsd does);
//! - `spin`: paced at the loop rate by busy-waiting on the clock (the CPU never leaves the
//!   thread, so nothing else runs on it between cycles).
//!
//! Usage (as root, for SCHED_FIFO and mlockall; best effort otherwise):
//!   cargo run --release --example cycle_phases -- [--seconds S] [--cpu C] [--prio P]
//!
//! Prints per-phase p50/p99 (µs) per mode. Phases: `advance` (SimBus: plant RK4 + sensor frame
//! encode), `drain` (recv + validate/decode), `finish` (state machine, estimator, controller,
//! valve encode), `send` (SimBus decodes the valve frame), `telemetry` (TelemetryTx: sample
//! fill + ring push; a publisher thread drains the ring as in the daemon), `serve` (command
//! mailbox poll), `total` (first to last timestamp, what the daemon's `work` measures minus its
//! own bookkeeping). Timestamps are CLOCK_MONOTONIC (vDSO); `clock` is the cost of one read.
use std::hint::black_box;

use ehsd::bus::{Bus, SimBus};
use ehsd::config::AxisConfig;
use ehsd::cycle::Cycle;
use ehsd::daemon::command::{mailbox, MailboxCounts};
use ehsd::daemon::publish::{self, StatusStatics};
use ehsd::rt::{self, monotonic_now, sleep_until, RtConfig, RtPolicy};

const PHASES: [&str; 8] =
    ["clock", "advance", "drain", "finish", "send", "telemetry", "serve", "total"];
const MODES: [&str; 3] = ["warm", "sleep", "spin"];
/// Cycles per block; modes alternate block by block.
const BLOCK: usize = 500;

fn arg(args: &[String], name: &str, default: f64) -> f64 {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map_or(default, |v| v.parse().expect("a number"))
}

fn pct(v: &mut [u32], q: f64) -> f64 {
    v.sort_unstable();
    let i = ((v.len() as f64 * q).ceil() as usize).clamp(1, v.len()) - 1;
    f64::from(v[i]) / 1e3
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = arg(&args, "--seconds", 20.0);
    let cpu = arg(
        &args,
        "--cpu",
        (std::thread::available_parallelism().map_or(1, |n| n.get()) - 1) as f64,
    ) as usize;
    let prio = arg(&args, "--prio", 80.0) as u8;

    let dir = tempfile::tempdir().expect("tempdir");
    let toml = format!(
        "[telemetry]\ninstance = \"phases{}\"\nroot_path = \"{}\"\n",
        std::process::id(),
        dir.path().display()
    );
    let cfg = AxisConfig::from_toml(&toml).expect("config");
    let period_ns = cfg.loop_.period_ns();
    let dt_s = cfg.loop_.dt_s();
    let mut cycle = Cycle::new(&cfg).expect("cycle");
    let mut bus = SimBus::new(&cfg.sim, *cycle.codec()).expect("sim").with_sensor_period(dt_s);
    let (mut tx, rx) = publish::channel(&cfg.telemetry, cfg.loop_.rate_hz, StatusStatics::UNKNOWN);
    let done = tx.done_signal();
    let tcfg = cfg.telemetry.clone();
    let publisher = std::thread::spawn(move || {
        publish::Publisher::open(&tcfg).expect("iceoryx2").run(rx);
    });
    let (_chan, mut mb) = mailbox();
    let mut counts = MailboxCounts::default();

    // Per mode: one row of phase times (ns) per cycle, allocated before the loop.
    let per_mode = ((seconds * cfg.loop_.rate_hz) as usize).div_ceil(3 * BLOCK) * BLOCK;
    let mut rows: Vec<Vec<[u32; PHASES.len()]>> =
        (0..3).map(|_| Vec::with_capacity(per_mode)).collect();

    let rtc = RtConfig {
        policy: RtPolicy::BestEffort,
        fifo_priority: Some(prio),
        cpus: vec![cpu],
        ..RtConfig::default()
    };
    let session = rt::setup_current_thread(&rtc).expect("rt set-up");
    eprintln!(
        "cycle_phases: {:?} prio {} on CPUs {:?}, mlockall {}, {} cycles per mode in blocks of {BLOCK}",
        session.report().policy,
        session.report().priority,
        session.report().affinity,
        session.report().memory_locked,
        per_mode
    );
    tx.start(monotonic_now());
    let mut k = 0u64;
    let mut deadline = monotonic_now() + period_ns;
    let mut minflt = [0i64; 3];
    while rows[2].len() < per_mode {
        for (m, row) in rows.iter_mut().enumerate() {
            let before = minor_faults();
            for _ in 0..BLOCK {
                match m {
                    0 => {}
                    1 => sleep_until(deadline),
                    _ => {
                        while monotonic_now() < deadline {
                            std::hint::spin_loop();
                        }
                    }
                }
                let mut t = [0u64; PHASES.len() + 1];
                t[0] = monotonic_now();
                t[1] = monotonic_now();
                bus.advance(dt_s);
                t[2] = monotonic_now();
                cycle.begin(k);
                while let Some(f) = bus.recv() {
                    cycle.on_frame(&f);
                }
                t[3] = monotonic_now();
                let out = cycle.finish();
                t[4] = monotonic_now();
                black_box(bus.send(&out.valve));
                if let Some(s) = &out.status {
                    black_box(bus.send(s));
                }
                t[5] = monotonic_now();
                tx.publish_cycle(&cycle, k, t[0], 0, 0);
                t[6] = monotonic_now();
                mb.serve(&mut cycle, t[0], k + 1, &mut counts);
                t[7] = monotonic_now();
                t[8] = t[7];
                let mut r = [0u32; PHASES.len()];
                for p in 0..PHASES.len() - 1 {
                    r[p] = (t[p + 1] - t[p]) as u32;
                }
                r[PHASES.len() - 1] = (t[7] - t[1]) as u32;
                row.push(r);
                k += 1;
                // Paced modes keep the grid; warm mode moves it on so the next paced block
                // starts one period from now.
                deadline = if m == 0 { monotonic_now() + period_ns } else { deadline + period_ns };
            }
            minflt[m] += minor_faults() - before;
        }
    }
    drop(session);
    done();
    publisher.join().expect("publisher");

    println!("| phase | {} |", MODES.map(|m| format!("{m} p50 | {m} p99")).join(" | "));
    println!("|---|{}", "---|".repeat(2 * MODES.len()));
    for (p, name) in PHASES.iter().enumerate() {
        let cells: Vec<String> = rows
            .iter()
            .map(|row| {
                let mut v: Vec<u32> = row.iter().map(|r| r[p]).collect();
                format!("{:.2} | {:.2}", pct(&mut v, 0.5), pct(&mut v, 0.99))
            })
            .collect();
        println!("| {name} | {} |", cells.join(" | "));
    }
    println!("minor faults during the blocks (warm, sleep, spin): {minflt:?}");
    println!("cycle state at the end: {:?}, {} commands", cycle.state(), counts.applied);
}

/// Minor page faults of the calling thread so far (getrusage RUSAGE_THREAD).
fn minor_faults() -> i64 {
    use nix::sys::resource::{getrusage, UsageWho};
    getrusage(UsageWho::RUSAGE_THREAD).map_or(0, |u| u.minor_page_faults())
}
