//! Speed of the identification fit (issue 10): `ident::identify` on a 30 s log of the
//! identification experiment (`commission::EXPERIMENT` on the paper's cylinder with a 250 Hz
//! valve, 1 kHz). Target (docs/BENCHMARKS.md): ≤ 5 s for a 30 s log.

use criterion::{criterion_group, criterion_main, Criterion};
use ehsd::ident::{identify, IdentOptions, Record};
use ehsd::scenario::Scenario;
use std::hint::black_box;
use std::time::Duration;

/// The experiment's multisine, 30 s, as a scenario.
fn record_30s() -> Record {
    let e: toml::Table = toml::from_str(ehsd::commission::EXPERIMENT).expect("TOML");
    let mut text = String::from(
        "name = \"ident-bench\"\nduration_s = 30.0\n[plant]\nvalve_natural_hz = 250.0\n\
         [controller]\nkind = \"pi\"\n[controller.pi]\nkp_per_s = 60.0\nki_per_s2 = 5.0\n\
         [reference]\nkind = \"multisine\"\nblend_s = 0.5\n",
    );
    for c in e["reference"]["components"].as_array().expect("components") {
        text += &format!("[[reference.components]]\n{}", toml::to_string(c).expect("TOML"));
    }
    let s: Scenario = toml::from_str(&text).expect("a scenario");
    let mut r = Record { dt_s: s.timing.dt_s, ..Record::default() };
    s.run(|row| {
        r.x_m.push(row.x1_m);
        r.p_l_pa.push(row.x3_pa);
        r.u_v.push(row.u_v);
    })
    .expect("runs");
    r
}

fn fit(c: &mut Criterion) {
    let r = record_30s();
    let base = ehsd::params::PlantParams::nominal();
    let mut g = c.benchmark_group("ident");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.bench_function("identify_30s_log", |b| {
        b.iter(|| black_box(identify(black_box(&r), &base, &IdentOptions::default())))
    });
    g.finish();
}

criterion_group!(benches, fit);
criterion_main!(benches);
