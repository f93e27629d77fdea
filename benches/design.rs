//! Speed of `[controller] design = "auto"` (`control::design::design`, what `ehs-sim design`
//! and the daemon's start-up run): the gain search and its proof on the linearised sampled loop
//! over the uncertainty box. Target (issue 9, docs/BENCHMARKS.md): ≤ 1 s. Also the spectral
//! radius the design computes for every loop it judges, side by side with nalgebra's Schur
//! decomposition it replaced.

use criterion::{criterion_group, criterion_main, Criterion};
use ehsd::analysis::{LinearLoop, LoopSetup};
use ehsd::control::design::design;
use ehsd::estimator::EstimatorTuning;
use ehsd::params::PlantParams;
use std::hint::black_box;
use std::time::Duration;

fn designs(c: &mut Criterion) {
    let nominal = PlantParams::nominal();
    // The heavy end of the campaign's envelope: 60 kg and the slowest valve it draws.
    let heavy = PlantParams { m_kg: 60.0, valve_natural_hz: Some(80.0), ..nominal };
    // The slowest design of the campaign's seed 1 (#51): tight seals behind a valve, where the
    // search also tries the smaller flow feedforwards.
    let tight = PlantParams {
        m_kg: 57.1,
        ctl_m3ps_pa: 0.0102 * nominal.ctl_m3ps_pa,
        ps_pa: 199e5,
        valve_natural_hz: Some(241.9),
        ..nominal
    };
    let base = EstimatorTuning::default();
    let mut g = c.benchmark_group("design_auto");
    // About 0.1 s per design: 10 samples need more than criterion's default 5 s.
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    for (name, model) in [
        ("nominal_1khz", nominal),
        ("heavy_60kg_valve80hz_1khz", heavy),
        ("tight_57kg_valve242hz_1khz", tight),
    ] {
        let d = design(&model, 1e-3, &base).expect("the design succeeds");
        eprintln!(
            "{name}: {} candidates, gain margin {:.2} nominal / {:.2} box, box fraction {}, \
             flow feedforward {}",
            d.report.candidates,
            d.report.gain_margin_nominal,
            d.report.gain_margin_box,
            d.report.box_fraction,
            d.gains.flow_feedforward
        );
        g.bench_function(name, |b| {
            b.iter(|| black_box(design(black_box(&model), 1e-3, &base).unwrap()))
        });
    }
    g.finish();
}

/// The loops of the designed gains at rho_inf for the paper's cylinder (14 states: an ideal
/// valve) and the heavy one (16: the valve's two), the sizes of the loops a design judges.
fn spectral_radius(c: &mut Criterion) {
    let nominal = PlantParams::nominal();
    let heavy = PlantParams { m_kg: 60.0, valve_natural_hz: Some(80.0), ..nominal };
    let base = EstimatorTuning::default();
    let mut g = c.benchmark_group("spectral_radius");
    for (name, model) in [("nominal", nominal), ("heavy_60kg_valve80hz", heavy)] {
        let d = design(&model, 1e-3, &base).expect("the design succeeds");
        let setup =
            LoopSetup { gains: d.gains, tuning: d.estimator, truth: model, model, dt_s: 1e-3 };
        let l = LinearLoop::new(&setup, d.gains.rho.rho_inf);
        let j = l.jacobian().clone();
        let n = j.nrows();
        let schur = |j: &nalgebra::DMatrix<f64>| {
            nalgebra::Schur::try_new(j.clone(), f64::EPSILON, 100 * n).map_or(f64::INFINITY, |s| {
                s.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max)
            })
        };
        let ours = ehsd::eigen::spectral_radius(&j);
        assert!((ours - schur(&j)).abs() < 1e-10, "{ours} against {}", schur(&j));
        eprintln!("{name}: {n} states, radius {ours:.6}");
        g.bench_function(format!("{name}/eigen_hqr"), |b| {
            b.iter(|| black_box(ehsd::eigen::spectral_radius(black_box(&j))))
        });
        g.bench_function(format!("{name}/nalgebra_schur"), |b| {
            b.iter(|| black_box(schur(black_box(&j))))
        });
    }
    g.finish();
}

criterion_group!(benches, spectral_radius, designs);
criterion_main!(benches);
