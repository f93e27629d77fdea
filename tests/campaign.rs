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
