//! The measurements behind the plant's integrator (docs/control.md, "Plant integration"):
//! accuracy against a 1 µs-capped reference and cost per simulated millisecond, for the
//! two-chamber plant at several tolerances and for eq. (1) with RK4 at 125 µs (the plant before),
//! on a small-signal run (the paper's uncertain plant, 50 ms) and on full-opening slams into the
//! end stop. Errors are the largest over the run's 1 ms samples.
//!
//! `cargo run --release --example plant_integration`

use ehsd::load::Load;
use ehsd::params::{PlantParams, Uncertainty};
use ehsd::plant::{Eq1Plant, Plant, State};
use std::time::Instant;

const MS: usize = 50;

/// The trajectory [x1, p_L] at every 1 ms sample.
type Trace = Vec<[f64; 2]>;

/// A named case: plant, load and the command at sample k.
type Case<'a> = (&'a str, PlantParams, Load, &'a dyn Fn(usize) -> f64);

fn trace_plant(mut p: Plant, u: &dyn Fn(usize) -> f64) -> (Trace, Plant) {
    let mut out = Vec::with_capacity(MS);
    for k in 0..MS {
        p.step(u(k), 1e-3);
        out.push([p.position_m(), p.load_pressure_pa()]);
    }
    (out, p)
}

fn trace_eq1(mut p: Eq1Plant, u: &dyn Fn(usize) -> f64) -> Trace {
    (0..MS)
        .map(|k| {
            p.step(u(k), 1e-3);
            [p.x[0], p.x[2]]
        })
        .collect()
}

/// Largest |Δx1| and |Δp_L| against the reference.
fn worst(a: &Trace, r: &Trace) -> (f64, f64) {
    a.iter().zip(r).fold((0.0f64, 0.0f64), |(ex, ep), (a, r)| {
        let (dx, dp) = ((a[0] - r[0]).abs(), (a[1] - r[1]).abs());
        // A non-finite value (a blown-up integration) is the worst error there is.
        (
            if dx.is_nan() { f64::INFINITY } else { ex.max(dx) },
            if dp.is_nan() { f64::INFINITY } else { ep.max(dp) },
        )
    })
}

/// Best of 7 wall-clock times of `f`, per simulated ms.
fn ns_per_ms(mut f: impl FnMut()) -> f64 {
    (0..7)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_nanos() as f64 / MS as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let uncertain = PlantParams::nominal().with_uncertainty(&Uncertainty::paper());
    let sine = Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 };
    let x0 = State::new(0.02, 0.0, 0.0);
    let small = |k: usize| 3.0 * (k as f64 * 0.2).sin() + 1.0;
    let full = |_: usize| 1612.2;
    let valve = PlantParams { valve_natural_hz: Some(150.0), ..PlantParams::nominal() };
    let cases: [Case; 4] = [
        ("small signal, uncertain plant (ideal valve)", uncertain, sine.clone(), &small),
        (
            "small signal, uncertain plant, 150 Hz valve",
            PlantParams { valve_natural_hz: Some(150.0), ..uncertain },
            sine,
            &small,
        ),
        (
            "full opening from rest into the stop (ideal valve)",
            PlantParams::nominal(),
            Load::None,
            &full,
        ),
        ("full opening from rest into the stop, 150 Hz valve", valve, Load::None, &full),
    ];
    for (name, params, load, u) in cases {
        println!("## {name}, 50 ms");
        let make = || Plant::new(params, load.clone(), x0);
        let (reference, r) =
            trace_plant(make().with_max_substep(1e-6).with_tolerance_scale(1e-3), u);
        println!(
            "reference (1 µs cap) at 50 ms: x1 {:.6} mm, x2 {:.4} m/s, p_A {:.3} bar, p_B {:.3} bar",
            r.position_m() * 1e3,
            r.velocity_mps(),
            r.chamber_pressures_pa().0 * 1e-5,
            r.chamber_pressures_pa().1 * 1e-5
        );
        println!("| integrator | sub-steps per ms (explicit / Rosenbrock) | max x1 error (m) | max p_L error (Pa) | ns per ms |");
        println!("|---|---|---|---|---|");
        for scale in [10.0, 3.0, 1.0, 0.3] {
            let make = || make().with_tolerance_scale(scale);
            let (tr, p) = trace_plant(make(), u);
            let (ex, ep) = worst(&tr, &reference);
            let ns = ns_per_ms(|| {
                std::hint::black_box(trace_plant(make(), u));
            });
            let s = p.stats();
            println!(
                "| two-chamber, tolerance ×{scale} | {:.1} ({:.1} / {:.1}) | {ex:.1e} | {ep:.1e} | {ns:.0} |",
                s.accepted() as f64 / MS as f64,
                s.explicit as f64 / MS as f64,
                s.implicit as f64 / MS as f64,
            );
        }
        if params.valve_natural_hz.is_none() {
            // Against its own 1 µs run: the integration error (against the two-chamber reference
            // the model difference would dominate).
            let make = || Eq1Plant::new(params, load.clone(), x0);
            let own = trace_eq1(make().with_substep(1e-6), u);
            let tr = trace_eq1(make(), u);
            let (ex, ep) = worst(&tr, &own);
            let ns = ns_per_ms(|| {
                std::hint::black_box(trace_eq1(make(), u));
            });
            let last = tr[MS - 1];
            println!(
                "| eq. (1), RK4 125 µs, against eq. (1) at 1 µs | 8 | {ex:.1e} | {ep:.1e} | {ns:.0} |  (at 50 ms: x1 {:.3} mm, p_L {:.1} bar)",
                last[0] * 1e3,
                last[1] * 1e-5
            );
        }
        println!();
    }
}
