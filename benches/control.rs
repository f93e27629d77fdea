//! Speed of the control core: one controller step, one 1 ms plant step, one 20 s scenario.
//! Targets (docs/BENCHMARKS.md): step ≤ 200 ns median; 20 s scenario ≥ 1000× real time.

use criterion::{criterion_group, criterion_main, Criterion};
use ehsd::control::{
    Controller, ControllerKind, Demand, Pi, PiGains, PpcDsc, PpcGains, StateEstimate,
};
use ehsd::estimator::{Estimator, EstimatorTuning, SensorSample};
use ehsd::load::Load;
use ehsd::params::PlantParams;
use ehsd::plant::{Plant, State};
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
            est.applied(black_box(1.0));
            black_box(m)
        })
    });
}

fn plant_step(c: &mut Criterion) {
    let mut plant = Plant::new(
        PlantParams::nominal(),
        Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 },
        State::new(0.02, 0.0, 0.0),
    );
    c.bench_function("plant_step_1ms", |b| b.iter(|| plant.step(black_box(1.0), 1e-3)));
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
