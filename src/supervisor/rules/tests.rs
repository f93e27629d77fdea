use super::*;
use proptest::prelude::*;

const MS: u64 = 1_000_000;
const T0: u64 = 1_000 * MS;

fn sample(cycle: u64, x: f64) -> TelemetrySample {
    TelemetrySample {
        cycle,
        time_ns: T0 + cycle * MS,
        x1_meas_m: x,
        p_a_pa: 5e6,
        p_b_pa: 4e6,
        state: STATE_ENABLED,
        ..Default::default()
    }
}

fn cfg() -> SupervisorConfig {
    SupervisorConfig::default()
}

/// Feeds positions, one per cycle, and returns the transitions.
fn run_positions(r: &mut Rules, xs: &[f64]) -> Vec<Transition> {
    let mut out = Vec::new();
    for (k, &x) in xs.iter().enumerate() {
        r.on_sample(T0 + k as u64 * MS, &sample(k as u64, x), &mut out);
    }
    out
}

#[test]
fn position_trips_after_debounce_and_rearms_past_the_hysteresis() {
    let mut r = Rules::new(&cfg(), T0);
    // max 0.095, hysteresis 0.002, debounce 3.
    let out = run_positions(&mut r, &[0.05, 0.096, 0.096, 0.05, 0.096, 0.096]);
    assert!(out.is_empty(), "two in a row are not three: {out:?}");
    let mut r = Rules::new(&cfg(), T0);
    let out = run_positions(&mut r, &[0.05, 0.096, 0.097, 0.098, 0.099]);
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].limit, out[0].tripped, out[0].value, out[0].threshold),
        (Limit::Position, true, 0.098, 0.095)
    );
    assert_eq!(r.level(), ActionLevel::Interlock);
    assert_eq!(r.active_bits(), Limit::Position.bit());
    // Back inside the limit but within the hysteresis band: still tripped.
    let mut out = Vec::new();
    for k in 5..20 {
        r.on_sample(T0, &sample(k, 0.094), &mut out);
    }
    assert!(out.is_empty() && r.is_tripped(Limit::Position));
    for k in 20..23 {
        r.on_sample(T0, &sample(k, 0.092), &mut out);
    }
    assert_eq!(out.len(), 1);
    assert!(!out[0].tripped);
    assert_eq!(r.level(), ActionLevel::Ok);
    assert_eq!(r.trips(Limit::Position), 1);
}

#[test]
fn lower_position_limit_names_its_threshold() {
    let mut c = cfg();
    c.position.debounce_samples = 1;
    let mut r = Rules::new(&c, T0);
    let out = run_positions(&mut r, &[-0.2]);
    assert_eq!((out[0].threshold, out[0].value), (-0.095, -0.2));
}

#[test]
fn non_finite_values_count_as_beyond() {
    let mut c = cfg();
    c.position.debounce_samples = 1;
    c.pressure.debounce_samples = 1;
    let mut r = Rules::new(&c, T0);
    let mut s = sample(0, f64::NAN);
    s.p_b_pa = f64::NAN;
    let mut out = Vec::new();
    r.on_sample(T0, &s, &mut out);
    let limits: Vec<_> = out.iter().map(|t| t.limit).collect();
    assert_eq!(limits, [Limit::Position, Limit::Pressure]);
}

#[test]
fn held_samples_do_not_count_and_history_is_skipped() {
    let mut c = cfg();
    c.position.debounce_samples = 1;
    let mut r = Rules::new(&c, T0 + 10 * MS);
    let mut out = Vec::new();
    // Published before the supervisor started: history.
    assert!(!r.on_sample(T0, &sample(3, 0.5), &mut out));
    let mut s = sample(20, 0.5);
    s.flags = FLAG_HELD_SAMPLE;
    assert!(r.on_sample(T0, &s, &mut out));
    assert!(out.is_empty());
    assert!(!r.on_sample(T0, &sample(20, 0.5), &mut out), "same cycle again");
    assert!(out.is_empty());
    assert_eq!(r.counts().history_skipped, 1);
    assert_eq!(r.counts().duplicates, 1);
    r.on_sample(T0, &sample(25, 0.5), &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(r.counts().cycles_lost, 4);
    r.on_sample(T0, &sample(24, 0.0), &mut out);
    assert_eq!(r.counts().daemon_restarts, 1);
}

#[test]
fn pressure_uses_the_higher_chamber() {
    let mut c = cfg();
    c.pressure.debounce_samples = 2;
    let mut r = Rules::new(&c, T0);
    let mut out = Vec::new();
    for k in 0..2 {
        let mut s = sample(k, 0.0);
        s.p_b_pa = 14.5e6;
        r.on_sample(T0, &s, &mut out);
    }
    assert_eq!(out.len(), 1);
    assert_eq!((out[0].limit, out[0].value), (Limit::Pressure, 14.5e6));
}

#[test]
fn tracking_error_is_watched_only_while_enabled() {
    let mut c = cfg();
    c.tracking_error.debounce_samples = 2;
    let mut r = Rules::new(&c, T0);
    let mut out = Vec::new();
    for k in 0..5 {
        let mut s = sample(k, 0.0);
        s.e_m = -0.02;
        s.state = 1;
        r.on_sample(T0, &s, &mut out);
    }
    assert!(out.is_empty(), "waiting for sensors: no tracking");
    for k in 5..7 {
        let mut s = sample(k, 0.0);
        s.e_m = -0.02;
        r.on_sample(T0, &s, &mut out);
    }
    assert_eq!(
        (out[0].limit, out[0].action, out[0].value),
        (Limit::TrackingError, Action::Hold, 0.02)
    );
    assert_eq!(r.level(), ActionLevel::Hold);
    assert!(r.any_tripped_with(Action::Hold));
}

#[test]
fn off_limits_never_trip() {
    let mut c = cfg();
    c.position.action = Action::Off;
    c.position.debounce_samples = 1;
    let mut r = Rules::new(&c, T0);
    assert!(run_positions(&mut r, &[1.0, 1.0, 1.0]).is_empty());
    assert_eq!(r.level(), ActionLevel::Ok);
}

#[test]
fn stale_trips_after_the_timeout_and_clears_on_the_next_cycle() {
    let mut r = Rules::new(&cfg(), T0);
    let mut out = Vec::new();
    r.on_tick(T0 + 10_000 * MS, &mut out);
    assert!(out.is_empty(), "nothing seen yet: not stale");
    r.on_sample(T0, &sample(0, 0.0), &mut out);
    r.on_tick(T0 + 100 * MS, &mut out);
    assert!(out.is_empty(), "exactly the timeout is not past it");
    r.on_tick(T0 + 101 * MS, &mut out);
    r.on_tick(T0 + 200 * MS, &mut out);
    assert_eq!(out.len(), 1, "one trip per stale period: {out:?}");
    assert_eq!(
        (out[0].limit, out[0].tripped, out[0].action),
        (Limit::Stale, true, Action::Interlock)
    );
    assert!(out[0].value > 100.0);
    assert_eq!(r.level(), ActionLevel::Interlock);
    r.on_sample(T0 + 300 * MS, &sample(0, 0.0), &mut out);
    assert_eq!(out.len(), 1, "the same cycle again is not life");
    r.on_sample(T0 + 300 * MS, &sample(1, 0.0), &mut out);
    assert_eq!(out.len(), 2);
    assert!(!out[1].tripped);
    assert_eq!(r.level(), ActionLevel::Ok);
}

fn status(t_s: f64, envelope: u64, overruns: u64) -> StatusSample {
    StatusSample {
        time_ns: T0 + (t_s * 1e9) as u64,
        envelope_violations: envelope,
        overruns,
        ..Default::default()
    }
}

#[test]
fn rates_are_counted_over_the_window() {
    let mut c = cfg();
    c.overrun_rate.max_per_s = 20.0;
    let mut r = Rules::new(&c, T0);
    let mut out = Vec::new();
    // 10 overruns/s for 3 s: below 20/s.
    for k in 0..30 {
        r.on_status(&status(k as f64 * 0.1, 0, k), &mut out);
    }
    assert!(out.is_empty(), "{out:?}");
    // Then 50/s: trips within about half a window.
    for k in 30..40 {
        r.on_status(&status(k as f64 * 0.1, 0, 29 + (k - 29) * 5), &mut out);
    }
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].limit, Limit::OverrunRate);
    assert!(out[0].value > 20.0, "{}", out[0].value);
    // A daemon restart (counter back to 0) starts afresh, then a quiet second clears it.
    for k in 40..60 {
        r.on_status(&status(k as f64 * 0.1, 0, 0), &mut out);
    }
    assert_eq!(out.len(), 2);
    assert!(!out[1].tripped);
}

#[test]
fn status_history_is_skipped() {
    let mut c = cfg();
    c.envelope_rate.max_per_s = 0.0;
    let mut r = Rules::new(&c, T0 + 10_000 * MS);
    let mut out = Vec::new();
    for k in 0..30 {
        r.on_status(&status(k as f64 * 0.1, k * 100, 0), &mut out);
    }
    assert!(out.is_empty());
    assert_eq!(r.counts().status_samples, 0);
}

proptest! {
    /// Whatever the sequence, transitions of a limit alternate trip, clear, trip, ... and a
    /// trip needs `debounce` consecutive samples beyond the limit.
    #[test]
    fn trips_alternate_and_need_debounce(
        xs in proptest::collection::vec(-0.12f64..0.12, 1..300),
        debounce in 1u32..6,
    ) {
        let mut c = cfg();
        c.position.debounce_samples = debounce;
        let mut r = Rules::new(&c, T0);
        let mut out = Vec::new();
        let mut expect_trip = true;
        let mut run = 0u32;
        for (k, &x) in xs.iter().enumerate() {
            let n = out.len();
            r.on_sample(T0, &sample(k as u64, x), &mut out);
            let beyond = x.abs() > 0.095;
            run = if beyond { run + 1 } else { 0 };
            for t in &out[n..] {
                prop_assert_eq!(t.tripped, expect_trip);
                if t.tripped {
                    prop_assert!(run >= debounce, "tripped after {} beyond", run);
                }
                expect_trip = !expect_trip;
            }
            prop_assert_eq!(r.is_tripped(Limit::Position), !expect_trip);
            prop_assert_eq!(r.level() == ActionLevel::Interlock, !expect_trip);
        }
    }

    /// Values inside the limits never trip anything, however noisy.
    #[test]
    fn inside_never_trips(
        xs in proptest::collection::vec(-0.095f64..=0.095, 1..300),
        es in proptest::collection::vec(-0.005f64..=0.005, 300),
    ) {
        let mut r = Rules::new(&cfg(), T0);
        let mut out = Vec::new();
        for (k, &x) in xs.iter().enumerate() {
            let mut s = sample(k as u64, x);
            s.e_m = es[k];
            r.on_sample(T0 + k as u64 * MS, &s, &mut out);
            r.on_tick(T0 + k as u64 * MS, &mut out);
        }
        prop_assert!(out.is_empty());
        prop_assert_eq!(r.level(), ActionLevel::Ok);
    }

    /// One noisy sample among good ones never trips a limit with debounce >= 2.
    #[test]
    fn a_single_outlier_never_trips(
        good in proptest::collection::vec(-0.09f64..0.09, 2..100),
        at in 0usize..100,
        outlier in prop_oneof![0.096f64..10.0, -10.0f64..-0.096, Just(f64::NAN), Just(f64::INFINITY)],
    ) {
        let mut xs = good.clone();
        xs.insert(at.min(xs.len()), outlier);
        let mut r = Rules::new(&cfg(), T0);
        prop_assert!(run_positions(&mut r, &xs).is_empty());
    }
}
