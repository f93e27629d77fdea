//! The configs of commissioning (issue 10, docs/commissioning.md): the identification
//! experiment derived from an axis config, and the axis config with the identified model and
//! designed gains written in. TOML text in, TOML text out; every other section is kept as it
//! was. No I/O.

use crate::config::AxisConfig;
use crate::control::spec::MIN_GAIN_MARGIN;
use crate::control::PiGains;
use crate::params::PlantParams;

/// The identification experiment's controller and reference (docs/commissioning.md): PI at low
/// gain, a multisine of 1–25 Hz and at most 7 mm around the middle of `[limits]` (set by
/// [`experiment_config`]), reached from the position at enable by a 3 s blend. On top, four
/// components of 80–305 Hz, 0.2 mm each in the reference: far above the loop's bandwidth, they
/// move the piston by tens of µm, but around the hydraulic resonance ω_h (50–400 Hz over the
/// envelope) where the compressibility flow (V_t/4β_e)·ṗ_L is a sizeable share of the piston
/// flow, which makes β_e observable (`ident::fit_bulk_modulus`).
pub const EXPERIMENT: &str = r#"
[controller]
kind = "pi"
[controller.pi]
kp_per_s = 60.0
ki_per_s2 = 5.0
[reference]
kind = "multisine"
blend_s = 3.0
[[reference.components]]
amplitude_m = 0.002
frequency_hz = 1.0
[[reference.components]]
amplitude_m = 0.0016
frequency_hz = 2.3
phase_rad = 1.3
[[reference.components]]
amplitude_m = 0.0012
frequency_hz = 4.7
phase_rad = 2.6
[[reference.components]]
amplitude_m = 0.0009
frequency_hz = 9.1
phase_rad = 3.9
[[reference.components]]
amplitude_m = 0.0007
frequency_hz = 15.0
phase_rad = 5.2
[[reference.components]]
amplitude_m = 0.0005
frequency_hz = 25.0
phase_rad = 6.5
[[reference.components]]
amplitude_m = 0.0002
frequency_hz = 80.0
phase_rad = 0.4
[[reference.components]]
amplitude_m = 0.0002
frequency_hz = 125.0
phase_rad = 1.9
[[reference.components]]
amplitude_m = 0.0002
frequency_hz = 195.0
phase_rad = 3.4
[[reference.components]]
amplitude_m = 0.0002
frequency_hz = 305.0
phase_rad = 4.9
"#;

fn parse(text: &str) -> Result<toml::Table, String> {
    toml::from_str(text).map_err(|e| e.to_string().trim_end().to_owned())
}

/// `sections` of `with` replace those of `base`; the result must be a valid axis config.
fn replace(base: &str, with: toml::Table, why: &str) -> Result<String, String> {
    let mut t = parse(base)?;
    for (k, v) in with {
        t.insert(k, v);
    }
    let out = toml::to_string(&t).map_err(|e| e.to_string())?;
    AxisConfig::from_toml(&out).map_err(|e| format!("{why}: {e}"))?;
    Ok(out)
}

/// The axis config `text` running the identification experiment instead of its own controller
/// and reference (limits, bus, model, everything else as they are).
pub fn experiment_config(text: &str) -> Result<String, String> {
    let l = AxisConfig::from_toml(text).map_err(|e| format!("the axis config: {e}"))?.limits;
    let mut with = parse(EXPERIMENT).expect("EXPERIMENT is TOML");
    let centre = 0.5 * (l.position_min_m + l.position_max_m);
    if let Some(toml::Value::Table(r)) = with.get_mut("reference") {
        r.insert("offset_m".into(), toml::Value::Float(centre));
    }
    replace(text, with, "the experiment config")
}

/// What [`commissioned_config`] wrote: the config, and what it had to change beyond `[model]`
/// and the PPC design (for the engineer to read).
#[derive(Clone, Debug, PartialEq)]
pub struct Commissioned {
    pub text: String,
    pub notes: Vec<String>,
}

/// The axis config `text` with `model` as its `[model]` and the PPC controller designed from
/// it (`design = "auto"`); its PI gains (the fallback, `ehs-ctl controller pi`) kept unless they
/// would not hold the identified model ([`fallback_pi`]); its reference and everything else as
/// they are.
pub fn commissioned_config(text: &str, model: &PlantParams) -> Result<Commissioned, String> {
    let axis = AxisConfig::from_toml(text).map_err(|e| format!("the axis config: {e}"))?;
    let (pi, notes) = fallback_pi(axis.controller.pi, model, axis.loop_.dt_s())?;
    let mut with = toml::Table::new();
    with.insert("model".into(), toml::Value::try_from(model).map_err(|e| e.to_string())?);
    let mut ctl = parse("kind = \"ppc\"\ndesign = \"auto\"\n").expect("TOML");
    ctl.insert("pi".into(), toml::Value::try_from(pi).map_err(|e| e.to_string())?);
    with.insert("controller".into(), toml::Value::Table(ctl));
    let text = replace(text, with, "the commissioned config")?;
    Ok(Commissioned { text, notes: notes.into_iter().collect() })
}

/// The PI gains for `model`: `pi` if they leave the sampled loop [`MIN_GAIN_MARGIN`], else
/// both scaled down to leave 1.1 × that margin. The margin is the factor on both gains at which
/// the loop goes unstable, so it scales as 1/s exactly. A heavy cylinder needs this: the
/// paper's 150/10 leave a 51 kg cylinder with a 160 Hz valve 1.07 (campaign cylinder 17).
fn fallback_pi(
    pi: PiGains,
    model: &PlantParams,
    dt_s: f64,
) -> Result<(PiGains, Option<String>), String> {
    let margin = crate::analysis::pi_gain_margin(pi, *model, *model, dt_s);
    if margin >= MIN_GAIN_MARGIN {
        return Ok((pi, None));
    }
    if margin < 1e-3 {
        return Err(format!(
            "controller.pi: no PI gains of the shape kp_per_s = {}, ki_per_s2 = {} hold the \
             identified model (gain margin {margin:.4})",
            pi.kp_per_s, pi.ki_per_s2
        ));
    }
    let s = margin / (1.1 * MIN_GAIN_MARGIN);
    // Rounded down to 0.01: still inside the 10 % of headroom.
    let down = |g: f64| (g * s * 100.0).floor() / 100.0;
    let slow = PiGains { kp_per_s: down(pi.kp_per_s), ki_per_s2: down(pi.ki_per_s2) };
    let note = format!(
        "controller.pi: kp_per_s = {} and ki_per_s2 = {} would leave the identified model's \
         sampled loop a gain margin of {margin:.2} (at least {MIN_GAIN_MARGIN} required): \
         written as {} and {} (× {s:.2})",
        pi.kp_per_s, pi.ki_per_s2, slow.kp_per_s, slow.ki_per_s2
    );
    Ok((slow, Some(note)))
}

/// A cylinder of the campaign's envelope (`campaign::Cylinder`, issue 9) as a commissioning
/// test rig: the axis config for the daemon's sim bus with the truth — the drawn cylinder
/// with the paper's uncertainty applied (C_d +10 %, β_e +50 %, ρ −10 %, C_tl +20 %, b and K
/// +50 %) — written in `[sim.plant]` only, and a `[model]` of what a rig engineer types in:
/// the datasheet geometry and the gauge's p_s; the paper's values for everything else (the
/// guesses identification replaces). The drawn 1 Hz load is left out: the identification
/// run assumes none acts. Returns (config text, truth).
pub fn campaign_config(c: &crate::campaign::Cylinder) -> Result<(String, PlantParams), String> {
    let truth = c.model().with_uncertainty(&crate::params::Uncertainty::paper());
    let base = PlantParams { ps_pa: truth.ps_pa, ..PlantParams::nominal() };
    let head = "[bus]\nkind = \"sim\"\n[rt]\npolicy = \"best_effort\"\n[safety]\n\
                max_missed_periods = 0\n[reference]\nkind = \"hold_present\"\n[sim]\n\
                initial_position_m = 0.0\n";
    let mut t = parse(head)?;
    t.insert("model".into(), toml::Value::try_from(base).map_err(|e| e.to_string())?);
    if let Some(toml::Value::Table(sim)) = t.get_mut("sim") {
        sim.insert("plant".into(), toml::Value::try_from(truth).map_err(|e| e.to_string())?);
    }
    let out = toml::to_string(&t).map_err(|e| e.to_string())?;
    AxisConfig::from_toml(&out).map_err(|e| format!("cylinder {}: {e}", c.index))?;
    Ok((out, truth))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::design::DesignMode;
    use crate::control::ControllerKind;

    const AXIS: &str =
        "[bus]\nkind = \"sim\"\n[limits]\nposition_min_m = -0.05\nposition_max_m = 0.05\n\
                        [reference]\nkind = \"hold_present\"\n[sim.plant]\nm_kg = 6.0\n";

    #[test]
    fn the_experiment_keeps_everything_but_controller_and_reference() {
        let c = AxisConfig::from_toml(&experiment_config(AXIS).unwrap()).unwrap();
        assert_eq!(c.controller.kind, ControllerKind::Pi);
        assert_eq!(c.controller.pi.kp_per_s, 60.0);
        assert_eq!(c.limits.position_max_m, 0.05);
        assert_eq!(c.sim.plant.m_kg, 6.0);
        assert_eq!(c.reference.offset_m, 0.0, "the middle of [limits]");
        // Tighter limits than the experiment's stroke are refused, naming the reference.
        let tight = AXIS.replace("0.05", "0.004");
        let e = experiment_config(&tight).unwrap_err();
        assert!(e.contains("experiment") && e.contains("limits.position"), "{e}");
    }

    #[test]
    fn the_commissioned_config_has_the_model_and_designs_its_gains() {
        let mut m = PlantParams::nominal();
        m.m_kg = 5.8;
        let out = commissioned_config(AXIS, &m).unwrap();
        assert_eq!(out.notes, Vec::<String>::new(), "the PI gains hold 5.8 kg as they are");
        let c = AxisConfig::from_toml(&out.text).unwrap();
        assert_eq!(c.controller.pi, PiGains::default());
        assert_eq!(c.model.m_kg, 5.8);
        assert_eq!(
            (c.controller.kind, c.controller.design),
            (ControllerKind::Ppc, DesignMode::Auto)
        );
        assert_ne!(c.controller.ppc, crate::control::PpcGains::default(), "designed gains");
        assert_eq!(c.sim.plant.m_kg, 6.0, "the truth of the sim bus stays");
    }

    /// Campaign cylinder 17 as identified (51 kg, tight seals, 160 Hz valve, 170 bar): the
    /// default PI gains would leave it 1.07, and the commissioned config would be refused.
    #[test]
    fn a_heavy_cylinder_gets_pi_gains_that_hold_it() {
        let m = PlantParams {
            m_kg: 51.27,
            ctl_m3ps_pa: 6.68e-13,
            beta_e_pa: 0.955e9,
            b_nspm: 385.6,
            k_npm: 2036.0,
            cd: 0.717,
            ps_pa: 170.4e5,
            valve_natural_hz: Some(160.0),
            valve_damping: 0.7,
            ..PlantParams::nominal()
        };
        let axis = AXIS.replace("[reference]", "[controller.pi]\nki_per_s2 = 12.0\n[reference]");
        let out = commissioned_config(&axis, &m).unwrap();
        let c = AxisConfig::from_toml(&out.text).expect("the commissioned config is valid");
        let pi = c.controller.pi;
        assert!(pi.kp_per_s < 150.0 && pi.ki_per_s2 < 12.0, "{pi:?}");
        // The shape is the axis config's: ki/kp kept to the rounding.
        assert!((pi.ki_per_s2 / pi.kp_per_s / (12.0 / 150.0) - 1.0).abs() < 0.01, "{pi:?}");
        let margin = crate::analysis::pi_gain_margin(pi, m, m, 1e-3);
        assert!((MIN_GAIN_MARGIN..1.3 * MIN_GAIN_MARGIN).contains(&margin), "margin {margin}");
        assert_eq!(out.notes.len(), 1);
        assert!(out.notes[0].contains("controller.pi") && out.notes[0].contains("written as"));
    }

    #[test]
    fn a_campaign_cylinder_hides_its_truth_in_the_sim_plant() {
        use rand::SeedableRng;
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let cyl = crate::campaign::Cylinder::draw(&mut rng, 0);
        let (text, truth) = campaign_config(&cyl).unwrap();
        let c = AxisConfig::from_toml(&text).unwrap();
        assert_eq!(c.sim.plant, truth);
        assert_eq!(truth.m_kg, cyl.m_kg);
        assert!((truth.beta_e_pa / PlantParams::nominal().beta_e_pa - 1.5).abs() < 1e-12);
        // The controller's model: the paper's guesses, the gauge's supply pressure.
        assert_eq!(c.model.m_kg, PlantParams::nominal().m_kg);
        assert_eq!(c.model.ps_pa, truth.ps_pa);
    }
}
