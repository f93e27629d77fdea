//! Reference generator: values, analytic derivatives, blend, profiles, spec validation and TOML.

use std::f64::consts::PI;
use std::io::Write;

use ehsd::reference::{
    Demand, Interpolation, Reference, ReferenceError, ReferenceSpec, SineComponent, Waveform,
};
use proptest::prelude::*;

fn raw(w: Waveform) -> Reference {
    Reference::new(&ReferenceSpec { blend_s: 0.0, ..ReferenceSpec::new(w) }).unwrap()
}

/// Central differences of yd and yd_dot at t; returns (|Δ velocity|, |Δ acceleration|).
fn fd_error(r: &Reference, t: f64, h: f64) -> (f64, f64) {
    let (m, p, c) = (r.sample(t - h), r.sample(t + h), r.sample(t));
    let v = (p.yd_m - m.yd_m) / (2.0 * h);
    let a = (p.yd_dot_mps - m.yd_dot_mps) / (2.0 * h);
    ((v - c.yd_dot_mps).abs(), (a - c.yd_ddot_mps2).abs())
}

/// Smooth waveforms (no kinks) with O(1) derivatives at the test times.
fn smooth_waveforms() -> Vec<Waveform> {
    vec![
        Waveform::PaperLow {},
        Waveform::PaperHigh {},
        Waveform::Multisine {
            components: vec![
                SineComponent { amplitude_m: 0.01, frequency_hz: 1.3, phase_rad: 0.4 },
                SineComponent { amplitude_m: -0.004, frequency_hz: 3.0, phase_rad: 0.0 },
            ],
        },
        Waveform::Sine { amplitude_m: 0.02, frequency_hz: 2.0, phase_rad: 1.0 },
        Waveform::SweepLinear { amplitude_m: 0.01, f0_hz: 0.5, f1_hz: 5.0, duration_s: 8.0 },
        Waveform::SweepLog { amplitude_m: 0.01, f0_hz: 0.2, f1_hz: 5.0, duration_s: 8.0 },
        Waveform::SweepLog { amplitude_m: 0.01, f0_hz: 4.0, f1_hz: 0.5, duration_s: 8.0 },
        Waveform::Step { height_m: 0.01, at_s: 1.0, rise_s: 0.5 },
    ]
}

proptest! {
    #[test]
    fn analytic_derivatives_match_finite_differences(t in 0.01f64..12.0, idx in 0usize..8) {
        let w = smooth_waveforms().swap_remove(idx);
        let r = raw(w.clone());
        let (ev, ea) = fd_error(&r, t, 1e-5);
        // Sweeps end at 8 s (acceleration steps there); skip acceleration near the joint.
        let near_joint = (t - 8.0).abs() < 1e-4;
        prop_assert!(ev < 1e-6, "{w:?} t={t} velocity error {ev}");
        prop_assert!(near_joint || ea < 1e-4, "{w:?} t={t} acceleration error {ea}");
    }

    #[test]
    fn blended_derivatives_match_finite_differences(t in 0.001f64..3.0, p0 in -0.05f64..0.05) {
        let mut r = Reference::new(&ReferenceSpec {
            blend_s: 2.0,
            offset_m: 0.003,
            amplitude_scale: 0.7,
            ..ReferenceSpec::new(Waveform::PaperHigh {})
        })
        .unwrap();
        r.start(p0, 0.0);
        let (ev, ea) = fd_error(&r, t, 1e-5);
        prop_assert!(ev < 1e-6 && ea < 1e-4, "t={t} errors {ev} {ea}");
    }

    #[test]
    fn blend_starts_at_measured_position_and_ends_on_the_waveform(
        p0 in -0.05f64..0.05, t0 in 0.0f64..100.0, blend in 0.1f64..5.0, after in 0.0f64..10.0,
    ) {
        let mut r = Reference::new(&ReferenceSpec {
            blend_s: blend,
            ..ReferenceSpec::new(Waveform::PaperLow {})
        }).unwrap();
        r.start(p0, t0);
        prop_assert_eq!(r.sample(t0), Demand { yd_m: p0, yd_dot_mps: 0.0, yd_ddot_mps2: 0.0 });
        // Past the blend the demand is the raw waveform (compared at the same τ, as rounding
        // makes (t0 + x) − t0 differ from x).
        let t = t0 + blend + after + 1e-9;
        prop_assert_eq!(r.sample(t), r.sample_raw(t - t0));
    }
}

#[test]
fn paper_low_and_high_match_the_formulas() {
    let t = 0.3;
    let low = 0.025 * ((0.8 * PI * t).sin() + (0.4 * PI * t).sin() + (0.2 * PI * t).sin());
    let high = 0.025 * ((1.6 * PI * t).sin() + (0.8 * PI * t).sin() + (0.4 * PI * t).sin());
    let low_dot = 0.025
        * PI
        * (0.8 * (0.8 * PI * t).cos() + 0.4 * (0.4 * PI * t).cos() + 0.2 * (0.2 * PI * t).cos());
    let l = raw(Waveform::PaperLow {}).sample(t);
    assert!((l.yd_m - low).abs() < 1e-15, "{} vs {low}", l.yd_m);
    assert!((l.yd_dot_mps - low_dot).abs() < 1e-14);
    assert!((raw(Waveform::PaperHigh {}).sample(t).yd_m - high).abs() < 1e-15);
}

#[test]
fn zero_blend_is_the_raw_waveform_from_the_first_sample() {
    // Paper Section 4: x1(0) = 20 mm, yd(0) = 0 and no blend.
    let mut r = Reference::new(&ReferenceSpec {
        blend_s: 0.0,
        offset_m: 0.001,
        ..ReferenceSpec::new(Waveform::PaperLow {})
    })
    .unwrap();
    r.start(0.020, 0.0);
    let d = r.sample(0.0);
    assert_eq!(d.yd_m, 0.001);
    assert!((d.yd_dot_mps - 0.025 * 1.4 * PI).abs() < 1e-12);
    for t in [0.0, 0.1, 0.7, 3.0] {
        assert_eq!(r.sample(t), r.sample_raw(t));
    }
}

#[test]
fn before_start_time_the_demand_holds_still() {
    let mut r = raw(Waveform::Sine { amplitude_m: 0.01, frequency_hz: 1.0, phase_rad: 0.5 });
    r.start(0.0, 10.0);
    let d = r.sample(9.0);
    assert_eq!(d, Demand { yd_m: 0.01 * 0.5f64.sin(), ..Demand::default() });
    assert_eq!(r.sample(10.25).yd_m, 0.01 * (0.5 * PI + 0.5).sin());
}

#[test]
fn non_finite_measurement_does_not_poison_the_demand() {
    let mut r = Reference::new(&ReferenceSpec::new(Waveform::PaperLow {})).unwrap();
    r.start(f64::NAN, 0.0);
    assert!(r.sample(0.2).yd_m.is_finite());
}

#[test]
fn constant_step_and_ramp_values() {
    let c = raw(Waveform::Constant { position_m: 0.012 });
    assert_eq!(c.sample(5.0), Demand { yd_m: 0.012, ..Demand::default() });

    let s = raw(Waveform::Step { height_m: 0.01, at_s: 1.0, rise_s: 0.0 });
    assert_eq!(s.sample(0.999), Demand::default());
    assert_eq!(s.sample(1.0), Demand { yd_m: 0.01, ..Demand::default() });
    assert_eq!(s.sample(7.0), Demand { yd_m: 0.01, ..Demand::default() });

    let sr = raw(Waveform::Step { height_m: 0.01, at_s: 1.0, rise_s: 0.2 });
    assert_eq!(sr.sample(1.0).yd_m, 0.0);
    assert!((sr.sample(1.1).yd_m - 0.005).abs() < 1e-15);
    assert!((sr.sample(1.1).yd_dot_mps - 1.875 * 0.01 / 0.2).abs() < 1e-12);
    assert_eq!(sr.sample(1.2001), Demand { yd_m: 0.01, ..Demand::default() });

    let r = raw(Waveform::Ramp { rate_mps: 0.002, start_s: 1.0, duration_s: Some(5.0) });
    assert_eq!(r.sample(0.5), Demand::default());
    let mid = r.sample(3.0);
    assert!((mid.yd_m - 0.004).abs() < 1e-15 && mid.yd_dot_mps == 0.002);
    assert_eq!(r.sample(10.0), Demand { yd_m: 0.01, ..Demand::default() });

    let unending = raw(Waveform::Ramp { rate_mps: -0.001, start_s: 0.0, duration_s: None });
    assert!((unending.sample(100.0).yd_m + 0.1).abs() < 1e-12);
}

#[test]
fn scale_and_offset_apply_to_value_and_derivatives() {
    let base = raw(Waveform::PaperHigh {}).sample(1.7);
    let r = Reference::new(&ReferenceSpec {
        amplitude_scale: 0.5,
        offset_m: 0.01,
        blend_s: 0.0,
        ..ReferenceSpec::new(Waveform::PaperHigh {})
    })
    .unwrap();
    let d = r.sample(1.7);
    assert_eq!(d.yd_m, 0.01 + 0.5 * base.yd_m);
    assert_eq!(d.yd_dot_mps, 0.5 * base.yd_dot_mps);
    assert_eq!(d.yd_ddot_mps2, 0.5 * base.yd_ddot_mps2);
}

#[test]
fn sweeps_run_phase_continuously_past_their_end() {
    for w in [
        Waveform::SweepLinear { amplitude_m: 0.01, f0_hz: 1.0, f1_hz: 3.0, duration_s: 2.0 },
        Waveform::SweepLog { amplitude_m: 0.01, f0_hz: 1.0, f1_hz: 3.0, duration_s: 2.0 },
    ] {
        let r = raw(w);
        let (a, b) = (r.sample(2.0 - 1e-9), r.sample(2.0 + 1e-9));
        assert!((a.yd_m - b.yd_m).abs() < 1e-9 && (a.yd_dot_mps - b.yd_dot_mps).abs() < 1e-6);
        // Instantaneous frequency f1 afterwards: the period is 1/3 s.
        let (p, q) = (r.sample(5.0), r.sample(5.0 + 1.0 / 3.0));
        assert!((p.yd_m - q.yd_m).abs() < 1e-12 && (p.yd_dot_mps - q.yd_dot_mps).abs() < 1e-9);
    }
    // Linear chirp phase at T: 2π(f0·T + (f1−f0)·T/2) = 2π·4 → sin = 0, velocity A·2π·f1.
    let lin =
        raw(Waveform::SweepLinear { amplitude_m: 0.01, f0_hz: 1.0, f1_hz: 3.0, duration_s: 2.0 });
    assert!(lin.sample(2.0).yd_m.abs() < 1e-12);
    assert!((lin.sample(2.0).yd_dot_mps - 0.01 * 2.0 * PI * 3.0).abs() < 1e-12);
}

fn write_profile(dir: &tempfile::TempDir, text: &str) -> std::path::PathBuf {
    let path = dir.path().join("p.csv");
    std::fs::File::create(&path).unwrap().write_all(text.as_bytes()).unwrap();
    path
}

#[test]
fn profile_linear_interpolation_and_hold() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_profile(&dir, "t,position\n# comment\n0.0, 0.0\n1.0, 0.010\n3.0, 0.0\n");
    let r = raw(Waveform::Profile { path, interpolation: Interpolation::Linear });
    let d = r.sample(0.25);
    assert!((d.yd_m - 0.0025).abs() < 1e-15 && (d.yd_dot_mps - 0.01).abs() < 1e-15);
    let d = r.sample(2.0);
    assert!((d.yd_m - 0.005).abs() < 1e-15 && (d.yd_dot_mps + 0.005).abs() < 1e-15);
    assert_eq!(r.sample(1.0).yd_m, 0.010);
    assert_eq!(r.sample(9.0), Demand::default());
}

#[test]
fn profile_cubic_is_smooth_and_matches_finite_differences() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_profile(&dir, "t,position\n0,0\n0.5,0.004\n1.2,0.010\n2,0.002\n3,0.006\n");
    let r = raw(Waveform::Profile { path, interpolation: Interpolation::Cubic });
    assert!((r.sample(1.2).yd_m - 0.010).abs() < 1e-15);
    for t in [0.1, 0.45, 0.9, 1.7, 2.6] {
        let (ev, ea) = fd_error(&r, t, 1e-5);
        assert!(ev < 1e-8 && ea < 1e-5, "t={t}: {ev} {ea}");
    }
    assert_eq!(r.sample(4.0), Demand { yd_m: 0.006, ..Demand::default() });
}

#[test]
fn with_base_dir_resolves_relative_profile_paths() {
    let dir = tempfile::tempdir().unwrap();
    write_profile(&dir, "t,position\n0,0\n1,0.01\n");
    let spec = ReferenceSpec::new(Waveform::Profile {
        path: "p.csv".into(),
        interpolation: Interpolation::Linear,
    });
    assert!(Reference::new(&spec.clone().with_base_dir(dir.path())).is_ok());
}

#[test]
fn shipped_example_profile_loads() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/profiles");
    let text = std::fs::read_to_string(dir.join("example.toml")).unwrap();
    let spec: ReferenceSpec = toml::from_str(&text).unwrap();
    let r = Reference::new(&spec.with_base_dir(&dir)).unwrap();
    assert!(r.sample(1.0).yd_m.abs() < 0.05);
}

fn bad_field(spec: ReferenceSpec) -> String {
    match Reference::new(&spec) {
        Err(e) => e.field().unwrap().to_string(),
        Ok(_) => panic!("accepted {spec:?}"),
    }
}

#[test]
fn bad_specs_name_the_field() {
    let sine = |a: f64, f: f64| {
        ReferenceSpec::new(Waveform::Sine { amplitude_m: a, frequency_hz: f, phase_rad: 0.0 })
    };
    assert_eq!(bad_field(sine(0.01, -1.0)), "frequency_hz");
    assert_eq!(bad_field(sine(f64::NAN, 1.0)), "amplitude_m");
    assert_eq!(bad_field(ReferenceSpec { blend_s: -1.0, ..sine(0.01, 1.0) }), "blend_s");
    assert_eq!(bad_field(ReferenceSpec { offset_m: f64::INFINITY, ..sine(0.01, 1.0) }), "offset_m");
    assert_eq!(
        bad_field(ReferenceSpec::new(Waveform::Multisine {
            components: vec![
                SineComponent { amplitude_m: 0.01, frequency_hz: 1.0, phase_rad: 0.0 },
                SineComponent { amplitude_m: 0.01, frequency_hz: 0.0, phase_rad: 0.0 },
            ]
        })),
        "components[1].frequency_hz"
    );
    assert_eq!(
        bad_field(ReferenceSpec::new(Waveform::Multisine { components: vec![] })),
        "components"
    );
    let log = |f0, f1| {
        ReferenceSpec::new(Waveform::SweepLog {
            amplitude_m: 0.01,
            f0_hz: f0,
            f1_hz: f1,
            duration_s: 1.0,
        })
    };
    assert_eq!(bad_field(log(0.0, 1.0)), "f0_hz");
    assert_eq!(bad_field(log(1.0, 1.0)), "f1_hz");
    assert_eq!(
        bad_field(ReferenceSpec::new(Waveform::Ramp {
            rate_mps: 0.1,
            start_s: 0.0,
            duration_s: Some(0.0)
        })),
        "duration_s"
    );
    assert_eq!(
        bad_field(ReferenceSpec::new(Waveform::Step { height_m: 0.1, at_s: 0.0, rise_s: -0.1 })),
        "rise_s"
    );
}

#[test]
fn bad_profiles_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let spec =
        |path| ReferenceSpec::new(Waveform::Profile { path, interpolation: Interpolation::Cubic });

    let unsorted = write_profile(&dir, "t,position\n0,0\n2,0.01\n1,0.02\n");
    let e = Reference::new(&spec(unsorted)).unwrap_err();
    assert_eq!(e.field(), Some("profile row 3: t"), "{e}");

    let nan = write_profile(&dir, "t,position\n0,0\n1,NaN\n");
    assert_eq!(Reference::new(&spec(nan)).unwrap_err().field(), Some("profile row 2: position"));

    let short = write_profile(&dir, "t,position\n0,0\n");
    assert_eq!(Reference::new(&spec(short)).unwrap_err().field(), Some("path"));

    let wrong_header = write_profile(&dir, "time,pos\n0,0\n1,1\n");
    assert!(matches!(Reference::new(&spec(wrong_header)), Err(ReferenceError::ProfileRead { .. })));

    let missing = Reference::new(&spec(dir.path().join("nope.csv"))).unwrap_err();
    assert!(matches!(missing, ReferenceError::ProfileRead { .. }));
}

#[derive(serde::Deserialize, serde::Serialize, Debug, PartialEq)]
struct Scenario {
    reference: ReferenceSpec,
}

#[test]
fn toml_paper_case_with_defaults() {
    let s: Scenario = toml::from_str("[reference]\nkind = \"paper_low\"\nblend_s = 0.0\n").unwrap();
    assert_eq!(
        s.reference,
        ReferenceSpec { blend_s: 0.0, ..ReferenceSpec::new(Waveform::PaperLow {}) }
    );
    let s: Scenario = toml::from_str("[reference]\nkind = \"paper_high\"\nblend_s = 2\n").unwrap();
    assert_eq!(
        (s.reference.blend_s, s.reference.amplitude_scale, s.reference.offset_m),
        (2.0, 1.0, 0.0)
    );
    let s: Scenario =
        toml::from_str("[reference]\nkind = \"constant\"\nposition_m = 0.0\n").unwrap();
    assert_eq!(s.reference.blend_s, ReferenceSpec::DEFAULT_BLEND_S);
}

#[test]
fn toml_round_trip_of_every_kind() {
    let mut specs: Vec<ReferenceSpec> =
        smooth_waveforms().into_iter().map(ReferenceSpec::new).collect();
    specs.push(ReferenceSpec {
        offset_m: 0.01,
        amplitude_scale: 2.0,
        blend_s: 0.0,
        ..ReferenceSpec::new(Waveform::Constant { position_m: 0.003 })
    });
    specs.push(ReferenceSpec::new(Waveform::Ramp {
        rate_mps: 0.001,
        start_s: 1.0,
        duration_s: None,
    }));
    specs.push(ReferenceSpec::new(Waveform::Ramp {
        rate_mps: 0.001,
        start_s: 1.0,
        duration_s: Some(3.0),
    }));
    specs.push(ReferenceSpec::new(Waveform::Profile {
        path: "profiles/x.csv".into(),
        interpolation: Interpolation::Cubic,
    }));
    for reference in specs {
        let s = Scenario { reference };
        let text = toml::to_string(&s).unwrap();
        let back: Scenario = toml::from_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(back, s, "{text}");
    }
}

#[test]
fn toml_rejects_unknown_kind_and_fields() {
    let err = |text: &str| toml::from_str::<Scenario>(text).unwrap_err().to_string();
    let e = err("[reference]\nkind = \"sinus\"\n");
    assert!(e.contains("sinus"), "{e}");
    let e =
        err("[reference]\nkind = \"sine\"\namplitude_m = 0.01\nfrequency_hz = 1.0\nfreq = 2.0\n");
    assert!(e.contains("freq"), "{e}");
    let e = err("[reference]\nkind = \"paper_low\"\nblend = 0.0\n");
    assert!(e.contains("blend"), "{e}");
    let e = err("[reference]\nkind = \"sine\"\namplitude_m = 0.01\n");
    assert!(e.contains("frequency_hz"), "{e}");
    let e = err("[reference]\nkind = \"paper_low\"\nblend_s = \"fast\"\n");
    assert!(e.contains("blend_s"), "{e}");
    let e = err("[reference]\nblend_s = 0.0\n");
    assert!(e.contains("kind"), "{e}");
}

#[test]
fn paper_demands_peak_above_the_paper_stroke_limits() {
    // Fact for scenario writers: 25 mm × 3 sines peaks at 55.8 mm, beyond y_max = 50 mm (paper
    // Section 4), so the paper's constraint is violated unless the scale or stroke is changed.
    for w in [Waveform::PaperLow {}, Waveform::PaperHigh {}] {
        let r = raw(w);
        let peak = (0..200_000).map(|k| r.sample(k as f64 * 1e-4).yd_m.abs()).fold(0.0, f64::max);
        assert!(peak > 0.0557 && peak < 0.0559, "peak {peak}");
    }
}
