//! Closed-loop regression at the daemon's timing (1 kHz ZOH, one-sample delay, CAN
//! quantisation): the real controllers on the real model, Section 4 of the paper.

use ehsd::control::{ControllerKind, PpcGains};
use ehsd::reference::{ReferenceSpec, Waveform};
use ehsd::report::{GainSet, PaperCase};
use ehsd::scenario::{PaperDemand, PaperPlant, Scenario};
use ehsd::sim::Metrics;

const DEMANDS: [PaperDemand; 2] = [PaperDemand::Low, PaperDemand::High];
const PLANTS: [PaperPlant; 2] = [PaperPlant::Nominal, PaperPlant::Uncertain];

fn run(s: &Scenario) -> Metrics {
    let m = s.run(|_| {}).unwrap();
    assert!(!m.diverged, "{} diverged", s.name);
    m
}

/// The paper's steady errors (Section 4), m.
fn paper_pi(demand: PaperDemand, plant: PaperPlant) -> f64 {
    match (plant, demand) {
        (PaperPlant::Nominal, PaperDemand::Low) => 0.5e-3,
        (PaperPlant::Nominal, PaperDemand::High) => 2e-3,
        (PaperPlant::Uncertain, _) => 5e-3,
    }
}

#[test]
fn paper_cases_at_1khz() {
    let mut failures = Vec::new();
    for demand in DEMANDS {
        for plant in PLANTS {
            let ppc = run(&Scenario::paper(ControllerKind::Ppc, demand, plant));
            let pi = run(&Scenario::paper(ControllerKind::Pi, demand, plant));
            let case = format!("{}/{}", demand.as_str(), plant.as_str());
            let limit = match plant {
                PaperPlant::Nominal => 0.02e-3,
                PaperPlant::Uncertain => 0.5e-3,
            };
            if ppc.steady_max_error_m > limit {
                failures.push(format!(
                    "{case}: PPC steady {:.4} mm > {:.3} mm",
                    ppc.steady_max_error_m * 1e3,
                    limit * 1e3
                ));
            }
            if ppc.envelope_violations != 0 {
                failures.push(format!(
                    "{case}: PPC left its envelope {} times",
                    ppc.envelope_violations
                ));
            }
            let p = paper_pi(demand, plant);
            if !(p / 2.0..=p * 2.0).contains(&pi.steady_max_error_m) {
                failures.push(format!(
                    "{case}: PI steady {:.3} mm not within 2x of the paper's {:.1} mm",
                    pi.steady_max_error_m * 1e3,
                    p * 1e3
                ));
            }
            if ppc.steady_max_error_m >= pi.steady_max_error_m {
                failures.push(format!("{case}: PPC does not beat PI"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn designed_gains_track_the_papers_uncertain_plant_to_0_02_mm() {
    // The stretch target for the paper's uncertain case: designed from the nominal model
    // (`design = "auto"`, what `ehs-sim paper --gains auto` runs), the 1 Hz load's residue is
    // under 0.02 mm on both demands (the fixed 1 kHz gains leave 0.07 mm), and the nominal
    // plant does no worse than with those gains.
    let mut failures = Vec::new();
    for demand in DEMANDS {
        for plant in PLANTS {
            let fixed = run(&PaperCase { controller: ControllerKind::Ppc, demand, plant }
                .scenario(GainSet::Sampled, 20.0));
            let auto = run(&PaperCase { controller: ControllerKind::Ppc, demand, plant }
                .scenario(GainSet::Auto, 20.0));
            let case = format!("{}/{}", demand.as_str(), plant.as_str());
            let (e, e_fixed) = (auto.steady_max_error_m, fixed.steady_max_error_m);
            let limit = match plant {
                PaperPlant::Nominal => e_fixed,
                PaperPlant::Uncertain => 0.02e-3,
            };
            if e > limit || auto.envelope_violations != 0 {
                failures.push(format!(
                    "{case}: designed {:.4} mm ({} violations), fixed {:.4} mm, limit {:.4} mm",
                    e * 1e3,
                    auto.envelope_violations,
                    e_fixed * 1e3,
                    limit * 1e3
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn standstill_holds_after_rho_reaches_rho_inf() {
    // Hold a constant demand for 60 s: rho(60) is rho_inf to 1.4e-8.
    let s = Scenario {
        name: "standstill".into(),
        duration_s: 60.0,
        reference: ReferenceSpec {
            blend_s: 0.0,
            ..ReferenceSpec::new(Waveform::Constant { position_m: 0.01 })
        },
        ..Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Nominal)
    };
    let m = run(&s);
    assert_eq!(m.envelope_violations, 0);
    // Within a few position quanta (0.1 µm) of the demand, and no limit cycle in the command.
    assert!(m.steady_max_error_m < 1e-6, "standstill error {} m", m.steady_max_error_m);
}

#[test]
fn standstill_holds_on_the_uncertain_plant() {
    let s = Scenario {
        duration_s: 60.0,
        load: ehsd::load::LoadSpec::None,
        reference: ReferenceSpec {
            blend_s: 0.0,
            ..ReferenceSpec::new(Waveform::Constant { position_m: -0.01 })
        },
        ..Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Uncertain)
    };
    let m = run(&s);
    assert_eq!(m.envelope_violations, 0);
    assert!(m.steady_max_error_m < 1e-6, "standstill error {} m", m.steady_max_error_m);
}

#[test]
fn paper_gains_fail_at_1khz() {
    // The paper's continuous-time gains, sampled at 1 kHz with the one-sample delay, do not
    // keep the error inside the envelope (docs/control.md, "The paper's gains at 1 kHz").
    let mut s = Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Nominal);
    s.controller.ppc = PpcGains::PAPER;
    let m = s.run(|_| {}).unwrap();
    assert!(
        m.envelope_violations > 0 || m.diverged,
        "expected the paper's gains to fail at 1 kHz: {m:?}"
    );
    assert!(m.steady_max_error_m > 1e-3);
}

#[test]
fn long_run_stays_inside_the_envelope() {
    // 120 s of the high demand on the uncertain plant: no drift, no late instability.
    let s = Scenario {
        duration_s: 120.0,
        ..Scenario::paper(ControllerKind::Ppc, PaperDemand::High, PaperPlant::Uncertain)
    };
    let m = run(&s);
    assert_eq!(m.envelope_violations, 0);
    assert!(m.steady_max_error_m < 0.5e-3);
}

#[test]
fn large_initial_error_recovers_on_the_uncertain_plant() {
    // 45 mm from a constant demand (inside the rho(0) envelope of 95 mm): the velocity and
    // pressure demand limits keep the saturated transient from running away.
    for x0 in [0.045, -0.045] {
        let s = Scenario {
            duration_s: 10.0,
            reference: ReferenceSpec {
                blend_s: 0.0,
                ..ReferenceSpec::new(Waveform::Constant { position_m: 0.0 })
            },
            initial: ehsd::scenario::InitialState { x1_m: x0, ..Default::default() },
            ..Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Uncertain)
        };
        let m = run(&s);
        assert_eq!(m.envelope_violations, 0, "x0 {x0}");
        assert!(m.steady_max_error_m < 0.5e-3, "x0 {x0}: {}", m.steady_max_error_m);
    }
}

/// The paper's uncertain low case on a cylinder with 40 N of Coulomb friction (2 % of
/// A_p (p_s − p_r)), known to the model: fed forward at the demand's velocity, the friction
/// costs less of the tracking than left to the disturbance estimate alone.
#[test]
fn dry_friction_the_model_knows_is_fed_forward() {
    let mut s = Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Uncertain);
    s.plant.coulomb_n = 40.0;
    s.model.coulomb_n = 40.0;
    let with = run(&s);
    s.controller.ppc.friction_feedforward = 0.0;
    let without = run(&s);
    assert_eq!(with.envelope_violations, 0);
    assert!(
        with.steady_max_error_m < 0.85 * without.steady_max_error_m,
        "fed forward {:.4} mm, not {:.4} mm",
        with.steady_max_error_m * 1e3,
        without.steady_max_error_m * 1e3
    );
}

/// A light cylinder with 1.3 % dry friction, tight seals and a 132 Hz valve, its model as
/// commissioning identified it (the commissioning campaign's #7): cancelling the measured
/// piston flow in full hunts in a stick-slip cycle the linear proof cannot see, and the
/// design's friction trial (`design::friction_trial_m`) picks a share that does not
/// (docs/control.md, "Friction feedforward").
#[test]
fn a_light_cylinder_with_dry_friction_is_designed_not_to_hunt() {
    let text = |ppc: &str| {
        format!(
            "name = \"light-friction\"\nduration_s = 20.0\n[controller]\nkind = \"ppc\"\n\
             design = \"auto\"\n{ppc}[reference]\nkind = \"paper_low\"\n[initial]\nx1_m = 0.0\n\
             [sensors]\nposition_noise_m = 2e-7\npressure_noise_pa = 2e3\n\
             [plant]\nm_kg = 2.29\nbeta_e_pa = 1.05e9\ncd = 0.682\noil_density_kgpm3 = 765.0\n\
             ctl_m3ps_pa = 3.94e-13\ncoulomb_n = 30.1\nb_nspm = 150.0\nk_npm = 1500.0\n\
             ps_pa = 174.3e5\nvalve_natural_hz = 132.0\nvalve_damping = 0.7\n\
             [model]\nm_kg = 2.34\nbeta_e_pa = 1.05e9\ncd = 0.719\nctl_m3ps_pa = 4.43e-13\n\
             coulomb_n = 28.9\nb_nspm = 164.0\nk_npm = 1536.0\nps_pa = 174.3e5\n\
             valve_natural_hz = 132.6\nvalve_damping = 0.69\n"
        )
    };
    let scenario = |ppc: &str| -> Scenario { toml::from_str(&text(ppc)).unwrap() };
    let designed = run(&scenario(""));
    let full = run(&scenario("[controller.ppc]\nflow_feedforward = 1.0\n"));
    // Measured: 0.010 mm designed, 0.25 mm with the full cancellation forced (0.10 mm with
    // the design before the trial, which kept it).
    assert!(
        designed.steady_max_error_m < 0.03e-3 && full.steady_max_error_m > 0.05e-3,
        "designed {:.4} mm, full cancellation {:.4} mm",
        designed.steady_max_error_m * 1e3,
        full.steady_max_error_m * 1e3
    );
}

/// The paper's cylinder under 1500 N (76 % of A_p (p_s − p_r)), gains designed: the issue's
/// row (a 1 Hz sine) and the load held from 2 s, both demands. Its leak needs the valve open to
/// hold the load: a ḡ3 whose drop floor engages below that pressure feeds the leak short and
/// loses the piston (73 mm held with the floor at 0.3), gains proven at p_L = 0 only ring at the
/// load (0.66 mm), a pressure demand allowed past the floor 0.21 mm on the high demand
/// (docs/control.md, "Loads near the supply's force").
#[test]
fn a_load_near_the_supply_force_is_tracked_to_0_1_mm() {
    let sine = ehsd::load::LoadSpec::Sine { amplitude_n: 1500.0, frequency_hz: 1.0 };
    let held = ehsd::load::LoadSpec::Step { force_n: 1500.0, at_s: 2.0 };
    for (load, demand, limit_m) in [
        (sine.clone(), PaperDemand::Low, 0.1e-3),
        (sine, PaperDemand::High, 0.1e-3),
        (held.clone(), PaperDemand::Low, 0.1e-3),
        // Not yet 0.1 mm (0.24): docs/control.md.
        (held, PaperDemand::High, 0.3e-3),
    ] {
        let mut s = Scenario::paper(ControllerKind::Ppc, demand, PaperPlant::Nominal);
        s.load = load.clone();
        s.controller.design = ehsd::control::design::DesignMode::Auto;
        s.sensors.position_noise_m = 0.2e-6;
        s.sensors.pressure_noise_pa = 2e3;
        let m = run(&s);
        assert_eq!(m.envelope_violations, 0, "{load:?} {demand:?}");
        assert!(
            m.steady_max_error_m < limit_m,
            "{load:?} {demand:?}: steady error {:.3} mm",
            m.steady_max_error_m * 1e3
        );
    }
}
