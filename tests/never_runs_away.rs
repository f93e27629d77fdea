//! Issue 9, item 2: whatever the cylinder and the start error, the PPC law never drives the
//! valve to a rail away from the demand, the loop does not diverge and the piston stays off
//! its end stops. Real controller (`design = "auto"`, model known), real two-chamber plant.

use ehsd::control::design::DesignMode;
use ehsd::control::ControllerKind;
use ehsd::load::LoadSpec;
use ehsd::params::PlantParams;
use ehsd::scenario::{InitialState, PaperDemand, PaperPlant, Scenario};

/// The cylinders of the sweep: name, plant (= model), load.
fn plants() -> Vec<(&'static str, PlantParams, LoadSpec)> {
    let n = PlantParams::nominal();
    let force = n.ap_m2 * n.supply_drop_pa();
    let no_load_mps = n.velocity_gain_mps_per_v() * n.u_max_v();
    vec![
        ("paper", n, LoadSpec::None),
        ("mass x3", PlantParams { m_kg: 3.0 * n.m_kg, ..n }, LoadSpec::None),
        ("mass x10", PlantParams { m_kg: 10.0 * n.m_kg, ..n }, LoadSpec::None),
        ("tight seals", PlantParams { ctl_m3ps_pa: n.ctl_m3ps_pa / 100.0, ..n }, LoadSpec::None),
        // A valve sized to the cylinder (0.3 m/s at no load, not the paper's 60 m/s): the
        // large start errors drive it to its rail.
        (
            "valve 0.3 m/s",
            PlantParams { xv_max_m: n.xv_max_m * 0.3 / no_load_mps, ..n },
            LoadSpec::None,
        ),
        ("valve 80 Hz", PlantParams { valve_natural_hz: Some(80.0), ..n }, LoadSpec::None),
        ("load 0.75 F", n, LoadSpec::Sine { amplitude_n: 0.75 * force, frequency_hz: 1.0 }),
        ("load 0.85 F", n, LoadSpec::Sine { amplitude_n: 0.85 * force, frequency_hz: 1.0 }),
    ]
}

const START_ERRORS_M: [f64; 8] = [0.001, -0.001, 0.005, -0.005, 0.02, -0.02, 0.05, -0.05];

/// What went wrong in one run (empty: nothing), and the samples at the rail.
fn run(
    name: &str,
    plant: PlantParams,
    load: &LoadSpec,
    e0: f64,
    mode: DesignMode,
) -> (Vec<String>, u64, bool) {
    let mut s = Scenario {
        name: format!("{name} {mode:?} e0 {:+.0} mm", e0 * 1e3),
        duration_s: 8.0,
        plant,
        model: plant,
        load: load.clone(),
        initial: InitialState { x1_m: e0, ..Default::default() },
        ..Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Nominal)
    };
    s.controller.design = mode;
    s.sensors.position_noise_m = 0.2e-6;
    s.sensors.pressure_noise_pa = 2e3;
    // Fixed gains the daemon refuses for this model (the sampled loop's margin check at config
    // load and `set-gains`): they may limit-cycle into an end stop (the 80 Hz valve does, at
    // about ±40 mm, also against a 2 µs reference), but must still never push away at the rail.
    let refused = mode == DesignMode::Fixed && {
        let r = s.resolved().unwrap();
        r.spec.check_ppc_margin(&plant, &r.estimator, s.timing.dt_s).is_err()
    };
    let u_max = plant.u_max_v();
    let (mut away, mut first_away, mut rail) = (0u64, None, 0u64);
    let m = s
        .run(|row| {
            // At the rail, the command must point toward the demand (u > 0 moves x1 up).
            let at_rail = row.u_v.abs() >= 0.999 * u_max;
            rail += u64::from(at_rail);
            if at_rail && row.u_v * row.e_m > 0.0 {
                away += 1;
                first_away.get_or_insert((row.t_s, row.e_m, row.u_v));
            }
        })
        .unwrap();
    let mut bad = Vec::new();
    if away > 0 {
        let (t, e, u) = first_away.unwrap();
        bad.push(format!(
            "{}: {away} samples at the rail away from the demand (first at {t:.3} s, e {:.2} mm, u {u:.0} V)",
            s.name,
            e * 1e3
        ));
    }
    if m.diverged && !refused {
        bad.push(format!("{}: diverged (end stop) at {:.3} s", s.name, m.duration_s));
    }
    if std::env::var_os("SWEEP_PRINT").is_some() {
        eprintln!(
            "{:34} steady {:.4} mm  rail {rail} rail-away {away}  sat {:.3}  viol {}  div {}  refused {refused}",
            s.name,
            m.steady_max_error_m * 1e3,
            m.saturated_fraction,
            m.envelope_violations,
            m.diverged
        );
    }
    (bad, rail, refused)
}

#[test]
fn the_command_points_toward_the_demand_for_every_cylinder_and_start_error() {
    let cases: Vec<_> = plants()
        .into_iter()
        .flat_map(|(n, p, l)| {
            START_ERRORS_M.into_iter().flat_map(move |e0| {
                [DesignMode::Auto, DesignMode::Fixed].map(|m| (n, p, l.clone(), e0, m))
            })
        })
        .collect();
    let runs: Vec<(Vec<String>, u64, bool)> = std::thread::scope(|s| {
        let (a, b) = cases.split_at(cases.len() / 2);
        let h: Vec<_> = [a, b]
            .map(|half| {
                s.spawn(move || {
                    half.iter().map(|(n, p, l, e0, m)| run(n, *p, l, *e0, *m)).collect::<Vec<_>>()
                })
            })
            .into_iter()
            .collect();
        h.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    let rail: u64 = runs.iter().map(|r| r.1).sum();
    // Only the cylinders the fixed gains were not made for are exempt from the end stops.
    let exempt: Vec<&str> =
        cases.iter().zip(&runs).filter(|(_, r)| r.2).map(|((n, ..), _)| *n).collect();
    assert!(
        exempt.iter().all(|n| ["mass x10", "tight seals", "valve 80 Hz"].contains(n)),
        "fixed gains refused on {exempt:?}"
    );
    let failures: Vec<String> = runs.into_iter().flat_map(|r| r.0).collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // The sweep must reach the rail, or it says nothing about the rail.
    assert!(rail > 200, "only {rail} samples at the rail");
}
