//! The measurements behind the plant's integrator (docs/control.md, "Plant integration"):
//! accuracy against a 1 µs-capped reference and cost per simulated millisecond, for the
//! two-chamber plant at several tolerances and for eq. (1) with RK4, on a small-signal run (the
//! paper's uncertain plant, 50 ms) and a full-opening slam into the end stop.
//!
//! `cargo run --release --example plant_integration`

use ehsd::load::Load;
use ehsd::params::{PlantParams, Uncertainty};
use ehsd::plant::{Eq1Plant, Plant, State};
use std::time::Instant;

fn small_command(k: usize) -> f64 {
    3.0 * (k as f64 * 0.2).sin() + 1.0
}

/// Run `steps` ms; returns (x1, x2, p_L, p_A, p_B) and ns per simulated ms (best of 5).
fn run_plant(
    make: &dyn Fn() -> Plant,
    u: &dyn Fn(usize) -> f64,
    steps: usize,
) -> ([f64; 5], f64, u64) {
    let mut best = f64::INFINITY;
    let mut out = [0.0; 5];
    let mut accepted = 0;
    for _ in 0..5 {
        let mut p = make();
        let t = Instant::now();
        for k in 0..steps {
            p.step(u(k), 1e-3);
        }
        best = best.min(t.elapsed().as_nanos() as f64 / steps as f64);
        let (pa, pb) = p.chamber_pressures_pa();
        out = [p.position_m(), p.velocity_mps(), p.load_pressure_pa(), pa, pb];
        accepted = p.stats().accepted();
    }
    (out, best, accepted)
}

fn run_eq1(make: &dyn Fn() -> Eq1Plant, u: &dyn Fn(usize) -> f64, steps: usize) -> ([f64; 3], f64) {
    let mut best = f64::INFINITY;
    let mut out = [0.0; 3];
    for _ in 0..5 {
        let mut p = make();
        let t = Instant::now();
        for k in 0..steps {
            p.step(u(k), 1e-3);
        }
        best = best.min(t.elapsed().as_nanos() as f64 / steps as f64);
        out = [p.x[0], p.x[1], p.x[2]];
    }
    (out, best)
}

fn main() {
    let uncertain = PlantParams::nominal().with_uncertainty(&Uncertainty::paper());
    let sine = Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 };
    let x0 = State::new(0.02, 0.0, 0.0);
    let cases: [(&str, PlantParams, Load, &dyn Fn(usize) -> f64); 3] = [
        ("small signal, uncertain plant, 50 ms", uncertain, sine.clone(), &small_command),
        ("full opening from rest, 50 ms", PlantParams::nominal(), Load::None, &|_| 1612.2),
        (
            "full opening, 150 Hz valve, 50 ms",
            PlantParams { valve_natural_hz: Some(150.0), ..PlantParams::nominal() },
            Load::None,
            &|_| 1612.2,
        ),
    ];
    for (name, params, load, u) in cases {
        println!("## {name}");
        let reference = run_plant(
            &|| {
                Plant::new(params, load.clone(), x0)
                    .with_max_substep(1e-6)
                    .with_tolerance_scale(1e-3)
            },
            u,
            50,
        )
        .0;
        println!(
            "reference (1 µs cap): x1 {:.9e} m, x2 {:.6e} m/s, p_L {:.3} bar, p_A {:.3} bar, p_B {:.3} bar",
            reference[0],
            reference[1],
            reference[2] * 1e-5,
            reference[3] * 1e-5,
            reference[4] * 1e-5
        );
        println!("| integrator | sub-steps per ms | x1 error (m) | p_L error (Pa) | ns per ms |");
        println!("|---|---|---|---|---|");
        for scale in [10.0, 3.0, 1.0, 0.3, 0.1] {
            let (x, ns, acc) = run_plant(
                &|| Plant::new(params, load.clone(), x0).with_tolerance_scale(scale),
                u,
                50,
            );
            println!(
                "| ROS4, tolerance ×{scale} | {:.1} | {:.2e} | {:.2e} | {ns:.0} |",
                acc as f64 / 50.0,
                (x[0] - reference[0]).abs(),
                (x[2] - reference[2]).abs()
            );
        }
        if params.valve_natural_hz.is_none() {
            for h in [125e-6, 10e-6] {
                let (x, ns) =
                    run_eq1(&|| Eq1Plant::new(params, load.clone(), x0).with_substep(h), u, 50);
                println!(
                    "| eq. (1) RK4, {:.0} µs | {:.0} | {:.2e} | {:.2e} | {ns:.0} |  (x2 {:.3} m/s, p_L {:.1} bar)",
                    h * 1e6,
                    1e-3 / h,
                    (x[0] - reference[0]).abs(),
                    (x[2] - reference[2]).abs(),
                    x[1],
                    x[2] * 1e-5
                );
            }
        }
        println!();
    }
}
