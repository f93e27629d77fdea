//! Identification (issue 10) on runs of the real PI loop on the two-chamber plant whose truth
//! only the test knows: the fitted parameters against that truth.

use ehsd::ident::{identify, IdentError, IdentOptions, Identified, Record};
use ehsd::params::PlantParams;
use ehsd::scenario::Scenario;

/// The identification experiment: `commission::EXPERIMENT`'s PI loop and multisine (1–25 Hz
/// for the motion, 80–320 Hz for β_e) around mid-stroke, its amplitudes scaled by
/// `amplitude_mm / 2` (2: the experiment's own), the truth in `[plant]`, the paper's nominal
/// model for the controller.
fn experiment(truth: &str, amplitude_mm: f64) -> Scenario {
    let e: toml::Table = toml::from_str(ehsd::commission::EXPERIMENT).unwrap();
    let scale = amplitude_mm / 2.0;
    let comps: String = e["reference"]["components"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let get = |k: &str| c.get(k).and_then(|v| v.as_float()).unwrap_or(0.0);
            format!(
                "[[reference.components]]\namplitude_m = {:e}\nfrequency_hz = {}\nphase_rad = {}\n",
                get("amplitude_m") * scale,
                get("frequency_hz"),
                get("phase_rad")
            )
        })
        .collect();
    let text = format!(
        "name = \"ident\"\nduration_s = 12.0\n[plant]\n{truth}\n[controller]\nkind = \"pi\"\n\
         [controller.pi]\nkp_per_s = 60.0\nki_per_s2 = 5.0\n[reference]\nkind = \"multisine\"\n\
         offset_m = 0.0\nblend_s = 0.5\n{comps}[initial]\nx1_m = 0.0\n"
    );
    toml::from_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"))
}

/// Runs it and returns what the sensors would have logged, with their noise.
fn record(s: &Scenario, position_noise_m: f64, pressure_noise_pa: f64) -> Record {
    let mut r = Record { dt_s: s.timing.dt_s, ..Record::default() };
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut gauss = move || {
        // Box-Muller on xorshift.
        let mut uni = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (a, b) = (uni().max(1e-300), uni());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    };
    let m = s
        .run(|row| {
            r.x_m.push(row.x1_m + position_noise_m * gauss());
            r.p_l_pa.push(row.x3_pa + pressure_noise_pa * gauss());
            r.u_v.push(row.u_v);
        })
        .unwrap();
    assert!(!m.diverged, "the experiment itself must hold: {m:?}");
    r
}

fn within(what: &str, got: f64, truth: f64, tol: f64) {
    let rel = (got - truth) / truth;
    assert!(
        rel.abs() <= tol,
        "{what}: identified {got:.4e}, truth {truth:.4e} ({:+.1} %, allowed ±{:.0} %)",
        100.0 * rel,
        100.0 * tol
    );
}

fn flow_gain(p: &PlantParams) -> f64 {
    p.cd * p.w_m * p.ksv_mpv / p.oil_density_kgpm3.sqrt()
}

/// The targets: mass ±20 %, flow gain ±10 %, valve frequency ±25 %, β_e ±30 %
/// where the run shows it (`observable`), else β_e is left at the base model's and its spread
/// must cover the truth: the fit may say "not seen", never a wrong number with a small spread.
fn check(id: &Identified, base: &PlantParams, truth: &PlantParams, observable: bool) {
    eprintln!(
        "beta_e {:?} (share {:.3}, misfit {:.3}) against truth {:.3e}",
        id.beta_e_pa, id.compressibility_share, id.beta_misfit, truth.beta_e_pa
    );
    within("moving mass", id.model.m_kg, truth.m_kg, 0.2);
    within("flow gain", flow_gain(&id.model), flow_gain(truth), 0.1);
    within("leakage", id.model.ctl_m3ps_pa, truth.ctl_m3ps_pa, 0.2);
    assert_eq!(id.beta_observable, observable, "β_e observable: {id:#?}");
    if observable {
        within("bulk modulus", id.model.beta_e_pa, truth.beta_e_pa, 0.3);
    } else {
        assert_eq!(id.model.beta_e_pa, base.beta_e_pa, "an unseen β_e keeps the base model's");
        let (b, spread) = id.beta_e_pa.expect("a β_e estimate with its spread");
        assert!(
            (truth.beta_e_pa - b).abs() <= 2.0 * spread,
            "the spread {spread:.3e} of β_e {b:.3e} covers the truth {:.3e}",
            truth.beta_e_pa
        );
    }
    if let Some(f) = truth.valve_natural_hz {
        within("valve natural frequency", id.valve_natural_hz.unwrap_or(f64::INFINITY), f, 0.25);
    }
}

fn truth_of(s: &Scenario) -> PlantParams {
    s.plant.with_uncertainty(&s.uncertainty)
}

/// The experiment on `truth` with 0.2 µm / 2 kPa of sensor noise, and its fit.
fn identified(truth: &str, opts: &IdentOptions) -> (Scenario, Identified) {
    let s = experiment(truth, 2.0);
    let r = record(&s, 2e-7, 2e3);
    let id = identify(&r, &s.model, opts).unwrap();
    (s, id)
}

/// The paper's cylinder with a real servo valve (250 Hz).
#[test]
fn the_paper_cylinder_with_a_real_valve_is_identified() {
    let s = experiment("valve_natural_hz = 250.0\nvalve_damping = 0.7", 2.0);
    let r = record(&s, 0.0, 0.0);
    let id = identify(&r, &s.model, &IdentOptions::default()).unwrap();
    eprintln!("{id:#?}");
    check(&id, &s.model, &truth_of(&s), true);
}

/// With the paper's leakage the pressure's own pole 4β_e·C_tl/V_t (5700 rad/s for 1 GPa)
/// lies above the loop's Nyquist frequency: the sampled pressure shows β_e only through the
/// images of the held command, which `freqresp::pressure_response` sums (before it did, and
/// with the position's response alone, this read 0.80 GPa with a spread of 1.23 GPa and was
/// left unseen; now 0.99 GPa for 1.0). docs/commissioning.md, "What β_e the run shows".
#[test]
fn a_heavier_cylinder_with_sensor_noise_is_identified() {
    let s = experiment("m_kg = 8.0\nbeta_e_pa = 1.0e9\ncd = 0.7", 2.0);
    let r = record(&s, 2e-7, 2e3);
    let id = identify(&r, &s.model, &IdentOptions::default()).unwrap();
    eprintln!("{id:#?}");
    check(&id, &s.model, &truth_of(&s), true);
}

#[test]
fn a_100_hz_valve_is_identified() {
    let s = experiment("valve_natural_hz = 100.0\nvalve_damping = 0.7", 2.0);
    let r = record(&s, 2e-7, 2e3);
    let id = identify(&r, &s.model, &IdentOptions::default()).unwrap();
    eprintln!("{id:#?}");
    check(&id, &s.model, &truth_of(&s), true);
}

#[test]
fn a_run_without_excitation_is_refused() {
    let s = experiment("", 0.05);
    let r = record(&s, 2e-7, 2e3);
    let e = identify(&r, &s.model, &IdentOptions::default()).unwrap_err();
    assert!(matches!(e, IdentError::TooLittleMotion(_) | IdentError::Unidentifiable { .. }), "{e}");
}

/// Missed periods (a stalled host) cut the log into stretches: with the samples of two stalls
/// removed and breaks where they were, the fit is as good; without the breaks, the derivatives
/// across the holes would be wrong.
#[test]
fn a_run_cut_by_missed_periods_is_identified_from_its_stretches() {
    let s = experiment("valve_natural_hz = 100.0\nvalve_damping = 0.7", 2.0);
    let full = record(&s, 2e-7, 2e3);
    let mut r = Record { dt_s: full.dt_s, ..Record::default() };
    for (k, ((x, p), u)) in full.x_m.iter().zip(&full.p_l_pa).zip(&full.u_v).enumerate() {
        if (3000..3040).contains(&k) || (7000..7025).contains(&k) {
            continue;
        }
        if k == 3040 || k == 7025 {
            r.breaks.push(r.x_m.len());
        }
        r.x_m.push(*x);
        r.p_l_pa.push(*p);
        r.u_v.push(*u);
    }
    let id = identify(&r, &s.model, &IdentOptions::default()).unwrap();
    check(&id, &s.model, &truth_of(&s), true);
    within("valve natural frequency", id.valve_natural_hz.unwrap_or(f64::INFINITY), 100.0, 0.25);
}

/// The β_e fit measures the response at `ident::EXPERIMENT_HZ`: they must be the experiment's.
#[test]
fn the_fit_looks_at_the_experiments_frequencies() {
    let e: toml::Table = toml::from_str(ehsd::commission::EXPERIMENT).unwrap();
    let f: Vec<f64> = e["reference"]["components"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["frequency_hz"].as_float().unwrap())
        .collect();
    assert_eq!(f, ehsd::ident::EXPERIMENT_HZ.to_vec());
}

/// The paper's cylinder with its ideal valve. The valve holds each command for a sample, so the
/// pressure carries a ripple whose samples miss the force it puts on the piston; without
/// `freqresp::intersample_mass_kg` the mass came out 27 % low here (1.27 kg for 1.739).
#[test]
fn the_paper_cylinder_with_its_ideal_valve_is_identified() {
    let (s, id) = identified("", &IdentOptions::default());
    let truth = truth_of(&s);
    within("moving mass", id.model.m_kg, truth.m_kg, 0.05);
    within("flow gain", flow_gain(&id.model), flow_gain(&truth), 0.1);
    assert_eq!(id.valve_natural_hz, None, "an ideal valve reads ideal");
    // The paper's leakage settles the pressure within each held sample; its images still show
    // β_e (measured 0.687 GPa for 0.7; without them it ended at the grid's edge, unseen).
    assert!(id.beta_observable, "{id:#?}");
    within("bulk modulus", id.model.beta_e_pa, truth.beta_e_pa, 0.1);
}

/// A light cylinder with tight seals, an ideal valve and Coulomb friction of 1.2 % of the
/// supply's force (commissioning campaign #11's kind, which came out 22–25 % light).
#[test]
fn a_light_tight_cylinder_with_friction_is_identified() {
    let truth = "m_kg = 3.6\nctl_m3ps_pa = 5e-13\ncoulomb_n = 25.0\nbeta_e_pa = 1.05e9";
    let (s, id) = identified(truth, &IdentOptions::default());
    let truth = truth_of(&s);
    within("moving mass", id.model.m_kg, truth.m_kg, 0.05);
    within("flow gain", flow_gain(&id.model), flow_gain(&truth), 0.1);
    assert!(id.beta_observable, "tight seals show β_e: {id:#?}");
    within("bulk modulus", id.model.beta_e_pa, truth.beta_e_pa, 0.3);
    assert_eq!(id.valve_natural_hz, None, "an ideal valve reads ideal");
}

/// A heavy cylinder (56 kg, hydraulic 66 Hz) with a 228 Hz valve, its loop delay known as on
/// the sim bus: the valve and β_e within the target (before the fit took the valve's
/// flow-pressure coefficient, the leakage and the pressure's response in, β_e read +90 % with
/// a spread of 17 %, and was then left unseen; now +3 %).
#[test]
fn a_heavy_cylinder_with_its_loop_delay_known_is_identified() {
    // These offline records log the plant's position at the command's own sample: delay 0.
    let opts = IdentOptions { delay_samples: Some(0.0), ..IdentOptions::default() };
    let (s, id) = identified(
        "m_kg = 56.0\nctl_m3ps_pa = 4.2e-12\nvalve_natural_hz = 228.0\nvalve_damping = 0.7\n\
         beta_e_pa = 1.05e9\ncoulomb_n = 20.0",
        &opts,
    );
    check(&id, &s.model, &truth_of(&s), true);
    assert_eq!(id.high_band.delay_samples, 0.0, "the known delay is kept");
}

/// A light leaky cylinder with Coulomb friction of 2 % of the supply's force (campaign #13's
/// kind): the frequency-domain fit sees the friction as the force it is (the time-domain
/// fit's F_c on the measured velocity), so its linear model explains the response.
#[test]
fn the_frequency_fit_takes_the_friction_as_an_input() {
    let (s, id) = identified(
        "m_kg = 3.3\nctl_m3ps_pa = 1.75e-11\nvalve_natural_hz = 212.0\nvalve_damping = 0.7\n\
         beta_e_pa = 1.05e9\ncoulomb_n = 40.0",
        &IdentOptions::default(),
    );
    // RMS |ln(H_measured/H_model)| over the excitation, position and pressure: 0.20 with the
    // friction left out, 0.06 with it (the piston that sticks moves 15–25 % less at 195–305 Hz
    // than the smooth friction input says; those points weigh less).
    assert!(id.beta_misfit < 0.08, "misfit {}: {id:#?}", id.beta_misfit);
    check(&id, &s.model, &truth_of(&s), id.beta_observable);
}
