use super::*;
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::KeyEventKind;
use ratatui::Terminal;

fn key(c: char) -> KeyEvent {
    KeyEvent::new_with_kind(KeyCode::Char(c), KeyModifiers::NONE, KeyEventKind::Press)
}

fn screen(st: &ViewState, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| render(f, st)).unwrap();
    let buf = t.backend().buffer();
    (0..h)
        .map(|y| (0..w).map(|x| buf[(x, y)].symbol()).collect::<String>())
        .collect::<Vec<_>>()
        .join("\n")
}

/// 3 s of a 1 kHz run: a 10 mm sine demand tracked with a small error.
fn history(st: &mut ViewState) {
    for k in 0..3000u64 {
        let t = k as f64 * 1e-3;
        let yd = 0.01 * (2.0 * std::f64::consts::PI * t).sin();
        let mut s = TelemetrySample {
            cycle: 100 + k,
            time_ns: 5_000_000_000 + k * 1_000_000,
            yd_m: yd,
            x1_m: yd + 3e-6,
            e_m: 3e-6,
            e_lo_m: -20e-6,
            e_hi_m: 20e-6,
            rho: 0.02,
            u_v: 2.5,
            p_a_pa: 7.5e6,
            p_b_pa: 2.25e6,
            latency_ns: 12_000,
            work_ns: 31_000,
            state: 2,
            controller: 0,
            flags: FLAG_VALVE_ENABLE,
            ..Default::default()
        };
        s.rejects[2] = 4;
        st.push(s);
        st.gaps.observe(s.cycle);
    }
}

#[test]
fn current_values_charts_and_loop_stats_appear() {
    let mut st = ViewState::new("ehsd/axis1");
    history(&mut st);
    st.status = Some(StatusSample {
        overruns: 7,
        latency: crate::telemetry::status::HistStats {
            p99_ns: 35_000,
            max_ns: 2_100_000,
            ..Default::default()
        },
        ..Default::default()
    });
    let text = screen(&st, 200, 40);
    if std::env::var_os("SHOW_SCREEN").is_some() {
        println!("{text}");
    }
    for want in [
        "ehs-tap ehsd/axis1",
        "state enabled",
        "faults none",
        "controller PPC",
        "cycle 3099",
        "flags valve",
        "u 2.500 V = 0.16 %",
        "pA 7.50 MPa",
        "pB 2.25 MPa",
        "e 3.00 µm in [-20.00, 20.00] µm",
        "rejects bad_crc 4",
        "latency 12.0 µs",
        "work 31.0 µs",
        "loop latency p99 35.0 µs max 2.10 ms",
        "overruns 7",
        "gaps 0 (lost 0)",
        "window 2 s",
        "position x1 vs demand yd",
        "error e inside its envelope",
        "valve command u",
        "-2.00",
    ] {
        assert!(text.contains(want), "{want:?} not on screen:\n{text}");
    }
    // The error axis is in µm and spans the envelope (±20 µm padded by 5 %: ±22 µm).
    assert!(text.contains("22.00 │µm") && text.contains("-22.00│"), "{text}");
    // The line is drawn: Braille dots in the chart areas.
    assert!(text.chars().filter(|c| ('\u{2801}'..='\u{28ff}').contains(c)).count() > 100, "{text}");
}

#[test]
fn faults_gaps_and_pause_are_shown() {
    let mut st = ViewState::new("ehsd/x");
    history(&mut st);
    let mut s = *st.latest().unwrap();
    s.cycle += 11; // 10 lost
    s.state = 3;
    s.fault_bits = FaultKind::PositionLimit.bit() | FaultKind::NonFinite.bit() | 1 << 12;
    st.push(s);
    st.gaps.observe(s.cycle);
    assert_eq!(st.key(key('p')), Action::None);
    st.push(TelemetrySample { cycle: 1, ..s });
    assert_eq!(st.latest().unwrap().cycle, s.cycle, "paused: no new samples shown");
    let text = screen(&st, 200, 40);
    for want in
        ["state FAULT", "faults position_limit,non_finite,bit12", "gaps 1 (lost 10)", "PAUSED"]
    {
        assert!(text.contains(want), "{want:?} not on screen:\n{text}");
    }
}

#[test]
fn fault_names_are_the_daemons_own() {
    for k in FaultKind::ALL {
        assert_eq!(serde_json::to_value(k).unwrap(), k.name(), "{k:?}");
        assert_eq!(fault_names(k.bit()), k.name());
    }
}

#[test]
fn keys_change_the_window_and_quit() {
    let mut st = ViewState::new("x");
    assert_eq!(st.window_s(), 2.0);
    st.key(key('+'));
    assert_eq!(st.window_s(), 5.0);
    for _ in 0..10 {
        st.key(key('-'));
    }
    assert_eq!(st.window_s(), 0.1);
    assert_eq!(st.key(key('q')), Action::Quit);
    let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
    assert_eq!(st.key(ctrl_c), Action::Quit);
}

#[test]
fn the_window_holds_only_its_seconds_and_series_are_bounded() {
    let mut st = ViewState::new("x");
    history(&mut st);
    let win = st.windowed();
    assert_eq!(win.len(), 2001, "2 s at 1 kHz, both ends included");
    assert_eq!(win.last().unwrap().0, 0.0);
    let s = series(&win, 300, |s| s.u_v);
    assert!(s.len() <= 301, "{}", s.len());
    assert_eq!(s.last().unwrap().0, 0.0, "the newest point is always drawn");
}

#[test]
fn envelope_use_is_e_over_rho_e_max_or_rho_e_min_on_its_side() {
    // rho = 0.02, e_max = 1 mm, e_min = -0.5 mm: e_hi = 20 µm, e_lo = -10 µm.
    let (lo, hi) = (-10e-6, 20e-6);
    assert_eq!(envelope_use(5e-6, lo, hi), Some(0.25));
    assert_eq!(envelope_use(20e-6, lo, hi), Some(1.0));
    assert_eq!(envelope_use(-5e-6, lo, hi), Some(0.5));
    assert_eq!(envelope_use(-15e-6, lo, hi), Some(1.5), "outside: more than 1");
    assert_eq!(envelope_use(0.0, lo, hi), Some(0.0));
    assert_eq!(envelope_use(0.0, 0.0, 0.0), None, "no envelope while not enabled");
    assert_eq!(envelope_use(-1e-6, 1e-6, 2e-6), None, "a lower bound above zero is no envelope");
    assert_eq!(envelope_use(f64::NAN, lo, hi), None);
}

/// rho large: a ±2 mm envelope around a 3 µm error.
fn wide_envelope(st: &mut ViewState) {
    for k in 0..2000u64 {
        let t = k as f64 * 1e-3;
        let s = TelemetrySample {
            cycle: k,
            time_ns: k * 1_000_000,
            e_m: 3e-6 * (2.0 * std::f64::consts::PI * t).sin(),
            e_lo_m: -2e-3,
            e_hi_m: 2e-3,
            rho: 2.0,
            state: 2,
            ..Default::default()
        };
        st.push(s);
    }
}

#[test]
fn the_e_key_zooms_the_error_onto_itself_with_the_envelope_as_a_marker() {
    let mut st = ViewState::new("ehsd/z");
    wide_envelope(&mut st);
    let text = screen(&st, 200, 40);
    assert!(text.contains("error e inside its envelope (e: zoom)"), "{text}");
    // The axis spans the envelope: ±2 mm padded by 5 % of the range; e is a flat line.
    assert!(text.contains("2.20 │mm") && text.contains("-2.20│"), "{text}");
    assert_eq!(st.key(key('e')), Action::None);
    assert_eq!(st.error_view, ErrorView::Zoom);
    let text = screen(&st, 200, 40);
    assert!(text.contains("envelope -2.000..2.000 mm, e uses up to 0.1 % of it"), "{text}");
    // The axis spans the error alone: ±3 µm padded by 5 % of the range, in µm.
    assert!(text.contains("3.30 │µm") && text.contains("-3.30│"), "{text}");
    st.key(key('e'));
    assert_eq!(st.error_view, ErrorView::Envelope);
}

#[test]
fn an_empty_view_says_it_waits() {
    let mut st = ViewState::new("ehsd/a");
    st.note = Some("daemon not publishing".into());
    let text = screen(&st, 120, 30);
    assert!(text.contains("waiting for telemetry samples"), "{text}");
    assert!(text.contains("daemon not publishing"), "{text}");
}
