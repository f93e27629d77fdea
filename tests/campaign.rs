//! A small robustness campaign (issue 9, item 4): cylinders from the envelope, gains designed
//! from each nominal model, both paper demands on the two-chamber plant with the paper's
//! uncertainty on top. The real controller on the real plant; the 200-plant run and its
//! distribution are in docs/control.md.

use ehsd::campaign::{self, Summary};

#[test]
fn six_drawn_cylinders_neither_diverge_nor_leave_the_envelope() {
    let runs = campaign::run(6, 1, 20.0, 2);
    assert_eq!(runs.len(), 12);
    let s = Summary::of(&runs);
    let report = campaign::text(&runs, 12);
    assert_eq!(s.divergences, 0, "{report}");
    assert_eq!(s.runs_with_envelope_violations, 0, "{report}");
    assert!(runs.iter().all(|r| r.error.is_none()), "{report}");
    // Each cylinder is drawn independently of the thread that runs it.
    assert_eq!(campaign::run(2, 1, 1.0, 1), campaign::run(2, 1, 1.0, 2));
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
            .scenario(ehsd::scenario::PaperDemand::High, 20.0)
            .run(|_| {})
            .unwrap_or_else(|e| panic!("#{index}: {e}"));
        assert!(!m.diverged, "#{index}: {m:?}");
        assert_eq!(m.envelope_violations, 0, "#{index}: {m:?}");
        assert!(m.steady_max_error_m < 0.5e-3, "#{index}: {m:?}");
    }
}
