//! Speed of the control core: one controller step, one 1 ms plant step (the two-chamber plant
//! beside eq. (1)'s RK4 plant, small and large signal), one 20 s scenario.
//! Targets (docs/BENCHMARKS.md): step ≤ 200 ns median; 20 s scenario ≥ 1000× real time.

use criterion::{criterion_group, criterion_main, Criterion};
use ehsd::control::{
    Controller, ControllerKind, Demand, Pi, PiGains, PpcDsc, PpcGains, StateEstimate,
};
use ehsd::estimator::{Estimator, EstimatorTuning, SensorSample};
use ehsd::load::Load;
use ehsd::params::PlantParams;
use ehsd::plant::{Eq1Plant, Plant, State};
use ehsd::scenario::{PaperDemand, PaperPlant, Scenario};
use std::hint::black_box;

fn controller_step(c: &mut Criterion) {
    let model = PlantParams::nominal();
    let mut ppc = PpcDsc::new(PpcGains::default(), model);
    let mut pi = Pi::new(PiGains::default(), &model);
    let m = StateEstimate {
        x1_m: 0.0201,
        x2_mps: 0.01,
        x3_pa: 2.0e5,
        delta2_mps2: 1.0,
        delta3_paps: 1.0e4,
        delta2_rate_mps3: 0.0,
    };
    let d = Demand { yd_m: 0.02, yd_dot_mps: 0.05, yd_ddot_mps2: 0.1 };
    c.bench_function("ppc_step", |b| {
        b.iter(|| black_box(ppc.step(black_box(&m), black_box(&d), 1e-3)))
    });
    c.bench_function("pi_step", |b| {
        b.iter(|| black_box(pi.step(black_box(&m), black_box(&d), 1e-3)))
    });
    let mut est = Estimator::new(model, EstimatorTuning::default(), 1e-3);
    let s = SensorSample { position_m: 0.02, p_a_pa: 5.1e6, p_b_pa: 4.9e6 };
    c.bench_function("estimator_step", |b| {
        b.iter(|| {
            let m = est.estimate(black_box(&s));
            est.applied(black_box(1.0), 0.0);
            black_box(m)
        })
    });
}

/// The sine load of the paper's Section 4.2 and the start state both plants get.
const LOAD: Load = Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 };
const X0: [f64; 3] = [0.02, 0.0, 0.0];

fn two_chamber() -> Plant {
    Plant::new(PlantParams::nominal(), LOAD, State::from(X0))
}

fn eq1_rk4() -> Eq1Plant {
    Eq1Plant::new(PlantParams::nominal(), LOAD, State::from(X0))
}

/// Large signal: half the valve's command range, its sign alternating every 50 ms, so that the
/// piston runs into its end stops and the chamber pressures swing between tank and supply.
fn large_command_v(k: u64) -> f64 {
    let u = 0.5 * PlantParams::nominal().u_max_v();
    if (k / 50) % 2 == 0 {
        u
    } else {
        -u
    }
}

/// What each case does over 2 s of simulated time (printed once, before the timing): the
/// ranges of x1 and p_L, and for the two-chamber plant the integrator's steps per 1 ms call.
fn describe_cases() {
    let span = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let steps = 2000u64;
    for (name, command) in [
        ("small (u = 1 V)", (|_| 1.0) as fn(u64) -> f64),
        ("large (±50 % every 50 ms)", large_command_v),
    ] {
        let (mut two, mut one) = (two_chamber(), eq1_rk4());
        let (mut x2, mut p2, mut x1, mut p1) = (vec![], vec![], vec![], vec![]);
        for k in 0..steps {
            two.step(command(k), 1e-3);
            one.step(command(k), 1e-3);
            x2.push(two.position_m());
            p2.push(two.load_pressure_pa());
            x1.push(one.x[0]);
            p1.push(one.x[2]);
        }
        let st = two.stats();
        let per = |n: u64| n as f64 / steps as f64;
        let (a, b) = span(&x2);
        let (c, d) = span(&p2);
        eprintln!(
            "{name}, 2 s: two_chamber x1 {:.4}..{:.4} m, p_L {:.1}..{:.1} bar, per 1 ms: {:.1} explicit, \
             {:.1} implicit, {:.2} rejected, {:.2} kinks",
            a,
            b,
            c / 1e5,
            d / 1e5,
            per(st.explicit),
            per(st.implicit),
            per(st.rejected),
            per(st.kinks)
        );
        let (a, b) = span(&x1);
        let (c, d) = span(&p1);
        eprintln!(
            "{name}, 2 s: eq1_rk4     x1 {a:.4}..{b:.4} m, p_L {:.1}..{:.1} bar, finite {}",
            c / 1e5,
            d / 1e5,
            one.x.iter().all(|v| v.is_finite())
        );
    }
}

/// Both plants side by side in one group, on the same input: 1 ms steps, the sine load, the
/// nominal parameters; small signal (u = 1 V held) and large signal ([`large_command_v`]).
fn plant_step(c: &mut Criterion) {
    describe_cases();
    let mut g = c.benchmark_group("plant_step_1ms");
    let mut plant = two_chamber();
    g.bench_function("two_chamber", |b| b.iter(|| plant.step(black_box(1.0), 1e-3)));
    let mut plant = eq1_rk4();
    g.bench_function("eq1_rk4", |b| b.iter(|| plant.step(black_box(1.0), 1e-3)));
    let (mut plant, mut k) = (two_chamber(), 0u64);
    g.bench_function("two_chamber_large", |b| {
        b.iter(|| {
            plant.step(black_box(large_command_v(k)), 1e-3);
            k += 1;
        })
    });
    let (mut plant, mut k) = (eq1_rk4(), 0u64);
    g.bench_function("eq1_rk4_large", |b| {
        b.iter(|| {
            plant.step(black_box(large_command_v(k)), 1e-3);
            k += 1;
        })
    });
    g.finish();
}

fn scenario(c: &mut Criterion) {
    let mut g = c.benchmark_group("scenario");
    g.sample_size(10);
    let s = Scenario::paper(ControllerKind::Ppc, PaperDemand::High, PaperPlant::Uncertain);
    g.bench_function("paper_ppc_high_uncertain_20s", |b| {
        b.iter(|| black_box(s.run(|_| {}).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, controller_step, plant_step, scenario);
criterion_main!(benches);
