//! A small robustness campaign (issue 9, item 4): cylinders from the envelope, gains designed
//! from each nominal model, both paper demands on the two-chamber plant with the paper's
//! uncertainty on top. The real controller on the real plant; the 200-plant run and its
//! distribution are in docs/control.md.

use ehsd::campaign::{self, Summary};

#[test]
fn six_drawn_cylinders_neither_diverge_nor_leave_the_envelope() {
    let runs = campaign::run(6, 1, 20.0, 1000.0, 2);
    assert_eq!(runs.len(), 12);
    let s = Summary::of(&runs);
    let report = campaign::text(&runs, 12);
    assert_eq!(s.divergences, 0, "{report}");
    assert_eq!(s.runs_with_envelope_violations, 0, "{report}");
    assert!(runs.iter().all(|r| r.error.is_none()), "{report}");
    // Each cylinder is drawn independently of the thread that runs it.
    assert_eq!(campaign::run(2, 1, 1.0, 1000.0, 1), campaign::run(2, 1, 1.0, 1000.0, 2));
}

/// The corner where the paper's law failed (seed 1, 2026-12-17): tight seals behind a valve
/// slower than the lightly damped hydraulic resonance, with a large load. #51 reached an end
/// stop, #82 got no gains, #189 left its envelope for 36 mm. With the piston flow cancelled
/// partly from the velocity demand (`flow_feedforward`) all three hold the whole
/// uncertainty box and track the paper's high demand with the paper's uncertainty on top.
#[test]
fn tight_slow_valve_loaded_cylinders_track_inside_their_envelope() {
    let drawn = [
        (51, 57.097, 0.010239, 198.96, 241.87, 0.5478, 0.01630),
        (82, 4.0903, 0.010611, 104.14, 98.259, 0.4860, 0.01960),
        (189, 27.705, 0.016278, 159.65, 92.397, 0.3000, 0.01298),
    ];
    for (index, m_kg, leakage_factor, ps_bar, valve_hz, load_fraction, friction_fraction) in drawn {
        let c = campaign::Cylinder {
            index,
            m_kg,
            leakage_factor,
            ps_bar,
            valve_hz: Some(valve_hz),
            load_fraction,
            friction_fraction,
        };
        let m = c
            .scenario(ehsd::scenario::PaperDemand::High, 20.0, 1000.0)
            .run(|_| {})
            .unwrap_or_else(|e| panic!("#{index}: {e}"));
        assert!(!m.diverged, "#{index}: {m:?}");
        assert_eq!(m.envelope_violations, 0, "#{index}: {m:?}");
        assert!(m.steady_max_error_m < 0.5e-3, "#{index}: {m:?}");
    }
}

/// Cylinder 161 of the 200-plant campaign (seed 1): 55.9 kg, C_tl × 0.012, 100 bar, a 222 Hz
/// valve, its 54 Hz resonance lightly damped. With the paper's fast surface filters the box
/// margin held only a 0.9 Hz position loop at 1 kHz, and the true plant's 16 % more flow gain
/// left 0.96 mm on the high demand (0.087 mm at 2 kHz). The slow filters (src/control/design.rs,
/// `SURFACE_FILTERS`) keep the derivative of the position loop's virtual control out of the
/// modes above the resonance: k1 goes 0.9 → 12 1/s.
#[test]
fn a_heavy_tight_cylinder_tracks_at_1_and_2_khz_with_slow_surface_filters() {
    let c = campaign::Cylinder {
        index: 161,
        m_kg: 55.912,
        leakage_factor: 0.012_427,
        ps_bar: 100.132,
        valve_hz: Some(221.703),
        load_fraction: 0.189_75,
        friction_fraction: 0.010_086,
    };
    for rate_hz in [1000.0, 2000.0] {
        let s = c.scenario(ehsd::scenario::PaperDemand::High, 20.0, rate_hz);
        assert_eq!(s.timing.dt_s, 1.0 / rate_hz);
        let m = s.run(|_| {}).unwrap();
        assert!(!m.diverged && m.envelope_violations == 0, "{rate_hz} Hz: {m:?}");
        assert!(m.steady_max_error_m < 0.05e-3, "{rate_hz} Hz: {m:?}");
    }
}

/// Cylinder 188 of the 200-plant campaign (seed 1) at 2 kHz: 23.7 kg, C_tl × 0.027, 182 bar,
/// a 124 Hz valve, 57 % of the force as load. The slow surface filters' best grid start, once
/// descended, missed the target; their second start (descended only then,
/// `SurfaceFilter::more_if_missed`) holds the high demand to 0.011 mm, against 0.153 mm.
#[test]
fn a_tight_loaded_cylinder_at_2_khz_gets_a_second_slow_filter_descent() {
    let c = campaign::Cylinder {
        index: 188,
        m_kg: 23.701_689_227_931_83,
        leakage_factor: 0.027_308_994_908_208_917,
        ps_bar: 182.011_114_867_963_5,
        valve_hz: Some(123.667_950_682_607_38),
        load_fraction: 0.574_639_323_190_955_8,
        friction_fraction: 0.007_571_338_396_104_81,
    };
    let m = c.scenario(ehsd::scenario::PaperDemand::High, 20.0, 2000.0).run(|_| {}).unwrap();
    assert!(!m.diverged && m.envelope_violations == 0, "{m:?}");
    assert!(m.steady_max_error_m < 0.05e-3, "{m:?}");
}

/// Cylinder 41 of the 200-plant campaign (seed 1): 56 kg, C_tl × 0.87, 144 bar, a 92 Hz valve
/// under a 54 Hz resonance, a load of 31 %, 1.9 % friction. Without a valve lead its gains sat
/// on the box margin and it tracked the high demand to 0.194 mm, nearly all of it load
/// compliance and demand acceleration the margin would not let higher gains take; behind a
/// lead that makes the valve three times faster the design proves more bandwidth and the run
/// meets the 0.05 mm target (docs/control.md, "Valve lead").
#[test]
fn a_heavy_leaky_cylinder_behind_a_slow_valve_is_led_and_meets_the_target() {
    let c = campaign::cylinders(42, 1).swap_remove(41);
    assert_eq!((c.index, c.valve_hz.map(f64::round)), (41, Some(92.0)), "{c:?}");
    let s = c.scenario(ehsd::scenario::PaperDemand::High, 20.0, 1000.0);
    let r = s.resolved().unwrap();
    assert_eq!(r.spec.ppc.valve_lead, 3.0, "{:?}", r.spec.ppc);
    let m = s.run(|_| {}).unwrap();
    assert!(!m.diverged && m.envelope_violations == 0, "{m:?}");
    assert!(m.steady_max_error_m < 0.05e-3, "{m:?}");
}

/// Cylinder 76 of the 200-plant campaign (seed 1) at 2 kHz: 3.1 kg, C_tl × 0.039, 105 bar, a
/// 125 Hz valve, 1.5 % friction. Its gains (k2 = 566 1/s) were proven standing and holding
/// loads, but moving at 0.17 m/s against 30 % of the force the valve's open slope in p_L made
/// a 580 Hz mode unstable: once rho(t) was small it chattered through every fast stretch of
/// the high demand (1.15 mm). The proof now checks two motions as well.
#[test]
fn a_light_cylinder_at_2_khz_is_proven_moving_and_does_not_chatter() {
    let c = campaign::Cylinder {
        index: 76,
        m_kg: 3.094_811_5,
        leakage_factor: 0.038_640_35,
        ps_bar: 104.920_63,
        valve_hz: Some(124.516_11),
        load_fraction: 0.217_375,
        friction_fraction: 0.014_696_79,
    };
    let s = c.scenario(ehsd::scenario::PaperDemand::High, 20.0, 2000.0);
    let report = s.resolved().unwrap().report.unwrap();
    assert!(report.proven_moving_mps > 0.17, "{report:?}");
    let m = s.run(|_| {}).unwrap();
    assert!(!m.diverged && m.envelope_violations == 0, "{m:?}");
    assert!(m.steady_max_error_m < 0.1e-3, "{m:?}");
}

/// Cylinder 12 of the 200-plant campaign (seed 1): 2.6 kg, C_tl × 0.031, 195 bar, a 203 Hz
/// valve. From its 20 mm start it fell into a 67 Hz limit cycle, p_L swinging ±150 bar, for
/// 8 s (rms error 1.87 mm, the campaign's median 0.61), and left its envelope once rho(t) had
/// shrunk onto it: the pressure demand reached where ḡ3's drop floor bounds the inversion, and
/// the loop's gain grew with the swing. With β2 capped where the floor engages it converges.
#[test]
fn a_light_cylinder_does_not_limit_cycle_after_a_large_start() {
    let c = campaign::Cylinder {
        index: 12,
        m_kg: 2.565_51,
        leakage_factor: 0.030_905,
        ps_bar: 195.158,
        valve_hz: Some(203.265),
        load_fraction: 0.156_73,
        friction_fraction: 0.008_232,
    };
    for demand in [ehsd::scenario::PaperDemand::Low, ehsd::scenario::PaperDemand::High] {
        let m = c.scenario(demand, 20.0, 1000.0).run(|_| {}).unwrap();
        assert!(!m.diverged, "{demand:?}: {m:?}");
        assert_eq!(m.envelope_violations, 0, "{demand:?}: {m:?}");
        assert!(m.rms_error_m < 1e-3, "{demand:?}: {m:?}");
        assert!(m.steady_max_error_m < 0.05e-3, "{demand:?}: {m:?}");
    }
}

/// Cylinder 7 of `tools/commission-campaign --seed 1` as commissioned (2026-12-24): 2.3 kg,
/// tight seals, a 132 Hz valve, its 329 Hz hydraulic resonance at a third of the loop rate.
/// The design on the identified model held every corner of the box, but the true plant
/// (β_e 4.5 % under the model's, b half of it) lies between corners where the loop is
/// unstable: the resonance grew once rho(t) had shrunk, at 20.2 s, into a pressure_limit
/// fault. The design now also checks the inside of the box.
#[test]
fn a_commissioned_tight_cylinder_stays_stable_between_the_corners_of_its_box() {
    use ehsd::control::{design::DesignMode, ControllerKind};
    use ehsd::params::{PlantParams, Uncertainty};
    use ehsd::scenario::{PaperDemand, PaperPlant, Scenario};
    let n = PlantParams::nominal();
    let common = PlantParams { ps_pa: 17.4305e6, ..n };
    let identified = PlantParams {
        m_kg: 2.3085,
        b_nspm: 311.46,
        beta_e_pa: 1.1001e9,
        cd: 0.71875,
        ctl_m3ps_pa: 4.4319e-13,
        k_npm: 1565.0,
        valve_natural_hz: Some(136.48),
        valve_damping: 0.7185,
        ..common
    };
    let truth = PlantParams {
        m_kg: 2.2942,
        b_nspm: 150.0,
        beta_e_pa: 1.05e9,
        cd: 0.682,
        oil_density_kgpm3: 765.0,
        coulomb_n: 30.116,
        ctl_m3ps_pa: 3.938e-13,
        k_npm: 1500.0,
        valve_natural_hz: Some(132.02),
        valve_damping: 0.7,
        ..common
    };
    let mut s = Scenario::paper(ControllerKind::Ppc, PaperDemand::Low, PaperPlant::Nominal);
    s.duration_s = 30.0;
    s.model = identified;
    s.plant = truth;
    s.uncertainty = Uncertainty::none();
    s.initial.x1_m = 0.0;
    s.controller.design = DesignMode::Auto;
    let m = s.run(|_| {}).unwrap();
    assert!(!m.diverged, "{m:?}");
    assert_eq!(m.envelope_violations, 0, "{m:?}");
    assert!(m.steady_max_error_m < 0.1e-3, "{m:?}");
}

/// Cylinders 70 and 77 of the 200-plant campaign (seed 1): light (3.5 and 2.4 kg), ideal valve,
/// 1.9 % dry friction. Their low demands ended in 50 Hz friction cycles at the reversals,
/// 0.134 and 0.113 mm: #70's only on a plant with the flow gain 5 % above the model's, #77's
/// only after rho had shrunk for more than 10 s, so a 10 s friction trial on the nominal plant
/// saw neither. The trial now runs as long as a run on the box's high-gain corner
/// (docs/control.md, "The friction trial at the box's edge"), and both stay under 0.1 mm
/// (0.033 and 0.015 mm when measured).
#[test]
fn light_cylinders_with_dry_friction_do_not_cycle_at_their_reversals() {
    let all = campaign::cylinders(78, 1);
    for i in [70, 77] {
        let c = &all[i];
        assert!(c.valve_hz.is_none() && c.friction_fraction > 0.018, "{c:?}");
        let m = c.scenario(ehsd::scenario::PaperDemand::Low, 20.0, 1000.0).run(|_| {}).unwrap();
        assert!(!m.diverged && m.envelope_violations == 0, "#{i}: {m:?}");
        assert!(m.steady_max_error_m < 0.1e-3, "#{i}: {m:?}");
    }
}
