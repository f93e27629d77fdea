//! The terminal view: state (a window of recent samples, the latest status, pause, window
//! length) and one pure function that draws it into a ratatui [`Frame`], so tests render it
//! into a `TestBackend` buffer. [`super::tui`] owns the real terminal.
//!
//! Layout: a pane of current values and loop statistics, then three scrolling charts over
//! the last `window` seconds: position and demand (mm), the error (µm, or mm when larger) and
//! the valve command u (V). The error chart shows e inside its envelope e_lo..e_hi, or (key
//! `e`) zoomed onto e alone with the envelope as a marker in its title: with rho large the
//! envelope spans millimetres and the µm error is a flat line under it.

use std::collections::VecDeque;

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, LegendPosition, Paragraph};
use ratatui::Frame;

use crate::control::ControllerKind;
use crate::telemetry::codes::{controller_of_code, DaemonState, FaultKind};
use crate::telemetry::sample::{
    FLAG_ENVELOPE_VIOLATION, FLAG_HELD_SAMPLE, FLAG_HOLD, FLAG_INTERLOCK, FLAG_SATURATED,
    FLAG_VALVE_ENABLE, REJECT_KINDS,
};
use crate::telemetry::{StatusSample, TelemetrySample, FIELDS};

use super::gaps::GapCounter;

/// Window lengths `+`/`-` step through (s).
pub const WINDOWS_S: [f64; 8] = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0];
/// Initial window (index into [`WINDOWS_S`]): 2 s.
const DEFAULT_WINDOW: usize = 4;
/// Samples kept: the longest window at 1 kHz.
pub const MAX_HISTORY: usize = 20_000;

/// `fault_bits` as names (`none` if clear; unknown bits as `bit<N>`).
pub fn fault_names(bits: u16) -> String {
    if bits == 0 {
        return "none".into();
    }
    FaultKind::names_of_bits(bits).join(",")
}

/// `flags` as short words.
pub fn flag_names(flags: u8) -> String {
    let words = [
        (FLAG_VALVE_ENABLE, "valve"),
        (FLAG_HELD_SAMPLE, "held"),
        (FLAG_SATURATED, "sat"),
        (FLAG_ENVELOPE_VIOLATION, "env-viol"),
        (FLAG_HOLD, "hold"),
        (FLAG_INTERLOCK, "interlock"),
    ];
    let v: Vec<&str> = words.iter().filter(|(b, _)| flags & b != 0).map(|(_, n)| *n).collect();
    if v.is_empty() {
        "-".into()
    } else {
        v.join(" ")
    }
}

fn state_name(code: u8) -> &'static str {
    match DaemonState::from_known_code(code) {
        Some(DaemonState::Init) => "init",
        Some(DaemonState::WaitingForSensors) => "waiting for sensors",
        Some(DaemonState::Enabled) => "enabled",
        Some(DaemonState::Fault) => "FAULT",
        None => "unknown",
    }
}

/// How the error chart is scaled (key `e` switches).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorView {
    /// e between e_lo and e_hi, the axis spanning the envelope.
    Envelope,
    /// e alone, the axis spanning e; the envelope and the share of it e uses in the title.
    Zoom,
}

/// The share of its envelope the error uses, on the side it is on: e/(rho·e_max) for e ≥ 0
/// (e_hi = rho·e_max), e/(rho·e_min) below (e_lo = rho·e_min < 0); 1 is the envelope. `None`
/// without an envelope (valve not enabled: the controller fields are 0).
pub fn envelope_use(e_m: f64, e_lo_m: f64, e_hi_m: f64) -> Option<f64> {
    let bound = if e_m >= 0.0 { e_hi_m } else { e_lo_m };
    let u = e_m / bound;
    (bound != 0.0 && bound.signum() == if e_m >= 0.0 { 1.0 } else { -1.0 } && u.is_finite())
        .then_some(u)
}

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    None,
    Quit,
}

/// Everything the view shows.
#[derive(Debug, Clone)]
pub struct ViewState {
    /// Service prefix shown in the title (`ehsd/axis1`).
    pub title: String,
    history: VecDeque<TelemetrySample>,
    pub status: Option<StatusSample>,
    pub gaps: GapCounter,
    pub paused: bool,
    window: usize,
    pub error_view: ErrorView,
    /// A line about the connection (e.g. the daemon stopped), shown in the top pane.
    pub note: Option<String>,
    /// The daemon's `can.valve_full_scale_v` (100 % of spool stroke): `u` is shown in V and %.
    pub valve_full_scale_v: f64,
}

impl ViewState {
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            history: VecDeque::with_capacity(MAX_HISTORY),
            status: None,
            gaps: GapCounter::default(),
            paused: false,
            window: DEFAULT_WINDOW,
            error_view: ErrorView::Envelope,
            note: None,
            valve_full_scale_v: crate::can::protocol::DEFAULT_VALVE_FULL_SCALE_V,
        }
    }

    /// Adds a sample (dropped while paused: the picture stays as it was).
    pub fn push(&mut self, s: TelemetrySample) {
        if self.paused {
            return;
        }
        if self.history.len() == MAX_HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(s);
    }

    pub fn latest(&self) -> Option<&TelemetrySample> {
        self.history.back()
    }

    /// Length of the plotted window (s).
    pub fn window_s(&self) -> f64 {
        WINDOWS_S[self.window]
    }

    /// `q`/Esc/Ctrl-C quit, `p` pause, `+` longer window, `-` shorter, `e` error view.
    pub fn key(&mut self, k: KeyEvent) -> Action {
        match k.code {
            KeyCode::Char('q') | KeyCode::Esc => return Action::Quit,
            KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => {
                return Action::Quit
            }
            KeyCode::Char('p') | KeyCode::Char(' ') => self.paused = !self.paused,
            KeyCode::Char('+') | KeyCode::Char('=') => {
                self.window = (self.window + 1).min(WINDOWS_S.len() - 1)
            }
            KeyCode::Char('-') => self.window = self.window.saturating_sub(1),
            KeyCode::Char('e') => {
                self.error_view = match self.error_view {
                    ErrorView::Envelope => ErrorView::Zoom,
                    ErrorView::Zoom => ErrorView::Envelope,
                }
            }
            _ => {}
        }
        Action::None
    }

    /// Samples of the window, oldest first, with their time relative to the newest (s, ≤ 0).
    fn windowed(&self) -> Vec<(f64, &TelemetrySample)> {
        let Some(newest) = self.history.back() else { return Vec::new() };
        let w = self.window_s();
        let mut v: Vec<(f64, &TelemetrySample)> = self
            .history
            .iter()
            .rev()
            .map(|s| (rel_time_s(s, newest), s))
            .take_while(|(t, _)| *t >= -w)
            .collect();
        v.reverse();
        v
    }
}

/// Time of `s` relative to `newest` (s): from `time_ns`, or at 1 kHz from the cycle when the
/// publisher sets no time.
fn rel_time_s(s: &TelemetrySample, newest: &TelemetrySample) -> f64 {
    if newest.time_ns != 0 {
        -((newest.time_ns.saturating_sub(s.time_ns)) as f64) * 1e-9
    } else {
        -((newest.cycle.saturating_sub(s.cycle)) as f64) * 1e-3
    }
}

/// At most `max` points of `(t, f(s))`: every k-th sample, and always the newest.
fn series(
    win: &[(f64, &TelemetrySample)],
    max: usize,
    f: impl Fn(&TelemetrySample) -> f64,
) -> Vec<(f64, f64)> {
    let stride = win.len().div_ceil(max.max(1)).max(1);
    let mut v: Vec<(f64, f64)> = win.iter().step_by(stride).map(|(t, s)| (*t, f(s))).collect();
    if let Some((t, s)) = win.last() {
        if v.last().map(|p| p.0) != Some(*t) {
            v.push((*t, f(s)));
        }
    }
    v
}

/// Bounds covering every y of `sets`, padded by 5 % (a flat line gets ±1 % or ±1).
fn y_bounds(sets: &[&[(f64, f64)]]) -> [f64; 2] {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in sets.iter().flat_map(|s| s.iter()) {
        if p.1.is_finite() {
            lo = lo.min(p.1);
            hi = hi.max(p.1);
        }
    }
    if !lo.is_finite() {
        return [-1.0, 1.0];
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else if lo != 0.0 {
        0.01 * lo.abs()
    } else {
        1.0
    };
    [lo - pad, hi + pad]
}

fn fmt_axis(v: f64) -> String {
    let a = v.abs();
    if a >= 100.0 || a == 0.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// Nanoseconds as µs or ms.
fn fmt_ns(ns: u64) -> String {
    if ns >= 1_000_000 {
        format!("{:.2} ms", ns as f64 * 1e-6)
    } else {
        format!("{:.1} µs", ns as f64 * 1e-3)
    }
}

fn rejects_text(s: &TelemetrySample) -> String {
    let parts: Vec<String> = (0..REJECT_KINDS)
        .filter(|&k| s.rejects[k] != 0)
        .map(|k| {
            let name = FIELDS
                .iter()
                .find(|f| f.offset == core::mem::offset_of!(TelemetrySample, rejects) + 4 * k);
            let name = name.map_or("?", |f| f.name.trim_start_matches("rejects_"));
            format!("{name} {}", s.rejects[k])
        })
        .collect();
    if parts.is_empty() {
        "0".into()
    } else {
        parts.join(", ")
    }
}

fn label(t: &str) -> Span<'_> {
    Span::styled(t, Style::default().fg(Color::DarkGray))
}

fn values_lines(st: &ViewState) -> Vec<Line<'static>> {
    let mut lines = Vec::new();
    let Some(s) = st.latest() else {
        lines.push(Line::from("waiting for telemetry samples…"));
        if let Some(n) = &st.note {
            lines.push(Line::from(n.clone()));
        }
        return lines;
    };
    let state_style = match DaemonState::from_known_code(s.state) {
        Some(DaemonState::Enabled) => Style::default().fg(Color::Green),
        Some(DaemonState::Fault) => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        _ => Style::default().fg(Color::Yellow),
    };
    let faults = fault_names(s.fault_bits);
    let fault_style =
        if s.fault_bits != 0 { Style::default().fg(Color::Red) } else { Style::default() };
    lines.push(Line::from(vec![
        label("state "),
        Span::styled(state_name(s.state).to_string(), state_style),
        label("  faults "),
        Span::styled(faults, fault_style),
        label("  controller "),
        Span::raw(match controller_of_code(s.controller) {
            Some(ControllerKind::Ppc) => "PPC",
            Some(ControllerKind::Pi) => "PI",
            None => "unknown",
        }),
        label("  cycle "),
        Span::raw(s.cycle.to_string()),
        label("  flags "),
        Span::raw(flag_names(s.flags)),
    ]));
    lines.push(Line::from(vec![
        label("yd "),
        Span::raw(format!("{:.4} mm", s.yd_m * 1e3)),
        label("  x1 "),
        Span::raw(format!("{:.4} mm", s.x1_m * 1e3)),
        label("  e "),
        Span::raw(format!("{:.2} µm", s.e_m * 1e6)),
        label(" in "),
        Span::raw(format!("[{:.2}, {:.2}] µm", s.e_lo_m * 1e6, s.e_hi_m * 1e6)),
        label("  rho "),
        Span::raw(format!("{:.4}", s.rho)),
        label("  u "),
        Span::raw(format!("{:.3} V = {:.2} %", s.u_v, 100.0 * s.u_v / st.valve_full_scale_v)),
        label("  pA "),
        Span::raw(format!("{:.2} MPa", s.p_a_pa * 1e-6)),
        label("  pB "),
        Span::raw(format!("{:.2} MPa", s.p_b_pa * 1e-6)),
    ]));
    let mut l3 = vec![
        label("rejects "),
        Span::raw(rejects_text(s)),
        label("  latency "),
        Span::raw(fmt_ns(s.latency_ns as u64)),
        label("  work "),
        Span::raw(fmt_ns(s.work_ns as u64)),
    ];
    if let Some(ss) = &st.status {
        l3.extend([
            label("  | loop latency p99 "),
            Span::raw(fmt_ns(ss.latency.p99_ns)),
            label(" max "),
            Span::raw(fmt_ns(ss.latency.max_ns)),
            label("  work p99 "),
            Span::raw(fmt_ns(ss.work.p99_ns)),
            label("  overruns "),
            Span::raw(ss.overruns.to_string()),
            label("  missed "),
            Span::raw(ss.missed_cycles.to_string()),
            label("  telemetry failed "),
            Span::raw(ss.telemetry_failed.to_string()),
            label(if ss.rt_fifo == 1 { "  FIFO " } else { "  not RT" }),
            Span::raw(if ss.rt_fifo == 1 { ss.rt_priority.to_string() } else { String::new() }),
        ]);
    }
    lines.push(Line::from(l3));
    let g = &st.gaps;
    let gap_style = if g.gaps > 0 { Style::default().fg(Color::Yellow) } else { Style::default() };
    let mut l4 = vec![
        label("tap: received "),
        Span::raw(g.received.to_string()),
        label("  gaps "),
        Span::styled(format!("{} (lost {})", g.gaps, g.lost), gap_style),
        label("  restarts "),
        Span::raw(g.restarts.to_string()),
        label("  window "),
        Span::raw(format!("{} s", st.window_s())),
    ];
    if st.paused {
        l4.push(Span::styled("  PAUSED", Style::default().fg(Color::Black).bg(Color::Yellow)));
    }
    l4.push(label("   q quit · p pause · +/- window · e error zoom"));
    lines.push(Line::from(l4));
    if let Some(n) = &st.note {
        lines.push(Line::from(Span::styled(n.clone(), Style::default().fg(Color::Yellow))));
    }
    lines
}

/// One line of a chart: name, colour, points.
type Series<'a> = (&'a str, Color, Vec<(f64, f64)>);

/// One chart of `sets` over the window.
fn chart<'a>(title: String, unit: &str, window_s: f64, sets: &'a [Series<'a>]) -> Chart<'a> {
    let pts: Vec<&[(f64, f64)]> = sets.iter().map(|s| s.2.as_slice()).collect();
    let [lo, hi] = y_bounds(&pts);
    let datasets = sets
        .iter()
        .map(|(name, color, p)| {
            Dataset::default()
                .name(*name)
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(*color))
                .data(p)
        })
        .collect();
    Chart::new(datasets)
        .block(Block::bordered().title(title))
        .legend_position(Some(LegendPosition::TopLeft))
        .hidden_legend_constraints((Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)))
        .x_axis(Axis::default().bounds([-window_s, 0.0]).labels([
            fmt_axis(-window_s),
            fmt_axis(-window_s / 2.0),
            "0 s".to_string(),
        ]))
        .y_axis(Axis::default().title(unit.to_string()).bounds([lo, hi]).labels([
            fmt_axis(lo),
            fmt_axis(0.5 * (lo + hi)),
            fmt_axis(hi),
        ]))
}

/// The error chart's title, unit and lines in `view`.
fn error_chart(
    win: &[(f64, &TelemetrySample)],
    view: ErrorView,
    max: usize,
) -> (String, &'static str, Vec<Series<'static>>) {
    let envelope = view == ErrorView::Envelope;
    let big = win.iter().any(|(_, s)| {
        let env = if envelope { s.e_lo_m.abs().max(s.e_hi_m.abs()) } else { 0.0 };
        env.max(s.e_m.abs()) >= 1e-3
    });
    let (scale, unit) = if big { (1e3, "mm") } else { (1e6, "µm") };
    let e = ("e", Color::Green, series(win, max, |s| s.e_m * scale));
    if envelope {
        let lines = vec![
            ("e_hi", Color::Red, series(win, max, |s| s.e_hi_m * scale)),
            ("e_lo", Color::Red, series(win, max, |s| s.e_lo_m * scale)),
            e,
        ];
        return ("error e inside its envelope (e: zoom)".into(), unit, lines);
    }
    let peak = win
        .iter()
        .filter_map(|(_, s)| envelope_use(s.e_m, s.e_lo_m, s.e_hi_m))
        .fold(None, |m: Option<f64>, u| Some(m.map_or(u, |m| m.max(u))));
    let title = match (win.last(), peak) {
        (Some((_, s)), Some(p)) => {
            let env_unit =
                if s.e_lo_m.abs().max(s.e_hi_m) >= 1e-3 { (1e3, "mm") } else { (1e6, "µm") };
            format!(
                "error e, zoomed (e: envelope) — envelope {:.3}..{:.3} {}, e uses up to {:.1} % of it",
                s.e_lo_m * env_unit.0,
                s.e_hi_m * env_unit.0,
                env_unit.1,
                100.0 * p
            )
        }
        _ => "error e, zoomed (e: envelope) — no envelope (valve not enabled)".into(),
    };
    (title, unit, vec![e])
}

/// Draws the whole view into `f`.
pub fn render(f: &mut Frame, st: &ViewState) {
    let area = f.area();
    let top_h = 2 + 4 + u16::from(st.note.is_some() && st.latest().is_some());
    let [top, c1, c2, c3] = Layout::vertical([
        Constraint::Length(top_h),
        Constraint::Ratio(1, 3),
        Constraint::Ratio(1, 3),
        Constraint::Ratio(1, 3),
    ])
    .areas(area);
    let title = format!(" ehs-tap {} ", st.title);
    f.render_widget(Paragraph::new(values_lines(st)).block(Block::bordered().title(title)), top);

    let win = st.windowed();
    let w = st.window_s();
    let max_pts = |r: Rect| 2 * r.width as usize;
    let pos = [
        ("yd", Color::Yellow, series(&win, max_pts(c1), |s| s.yd_m * 1e3)),
        ("x1", Color::Cyan, series(&win, max_pts(c1), |s| s.x1_m * 1e3)),
    ];
    f.render_widget(chart("position x1 vs demand yd".into(), "mm", w, &pos), c1);

    let (title, unit, err) = error_chart(&win, st.error_view, max_pts(c2));
    f.render_widget(chart(title, unit, w, &err), c2);

    let cmd = [("u", Color::Magenta, series(&win, max_pts(c3), |s| s.u_v))];
    f.render_widget(chart("valve command u".into(), "V", w, &cmd), c3);
}

#[cfg(test)]
mod tests;
