//! PNG plots of a simulation trace, the equivalents of the paper's Figures 3–10: position vs
//! demand, error with the prescribed envelope rho·[e_min, e_max], the steady-state error zoomed
//! (last 5 s, the window of `Metrics::steady_max_error_m`), and the valve command; and the
//! robustness campaign's error distribution ([`error_distribution`]).
//!
//! Text needs a TrueType font loaded at run time (plotters' `ab_glyph` feature, no system
//! fontconfig): [`load_font`] tries `$EHS_SIM_FONT` (`none`: no labels), then DejaVu Sans (Debian package
//! fonts-dejavu-core). Without one the plots are still drawn, unlabelled.

use crate::sim::{TraceRow, STEADY_WINDOW_S};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Where a sans-serif TTF is looked for, after `$EHS_SIM_FONT`.
pub const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

static FONT: OnceLock<Option<PathBuf>> = OnceLock::new();

/// Load and register the label font once per process; returns the file used, or `None` when
/// no usable font was found or `EHS_SIM_FONT` is `none` (plots are then drawn without text).
pub fn load_font() -> Option<&'static Path> {
    FONT.get_or_init(|| {
        let env = std::env::var_os("EHS_SIM_FONT");
        if env.as_deref().is_some_and(|v| v.is_empty() || v == "none") {
            return None;
        }
        let candidates =
            env.map(PathBuf::from).into_iter().chain(FONT_PATHS.iter().map(PathBuf::from));
        for p in candidates {
            let Ok(bytes) = std::fs::read(&p) else { continue };
            // register_font needs 'static bytes: the font lives for the whole process anyway.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                return Some(p);
            }
        }
        None
    })
    .as_deref()
}

/// What to draw besides the trace.
#[derive(Clone, Debug, Default)]
pub struct PlotInfo {
    /// Top title, e.g. "Fig. 4 equivalent: PPC, low demand, nominal plant".
    pub title: String,
    /// Whether to draw the ±rho envelope (PPC; the PI has none).
    pub envelope: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{0}: nothing to plot (empty trace)")]
    Empty(String),
    #[error("{path}: {message}")]
    Draw { path: String, message: String },
}

/// Pixel size of a figure.
pub const SIZE_PX: (u32, u32) = (1200, 1300);

/// Smallest and largest finite value, padded by `pad(lo, hi)`; (−1, 1) if none is finite.
pub(crate) fn padded_span(
    values: impl Iterator<Item = f64>,
    pad: impl Fn(f64, f64) -> f64,
) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let p = pad(lo, hi);
    (lo - p, hi + p)
}

/// Ranges ignoring non-finite values; never empty.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    padded_span(values, |lo, hi| ((hi - lo) * 0.05).max(hi.abs().max(lo.abs()) * 1e-3).max(1e-9))
}

/// Draw `rows` into a four-panel PNG at `path`. Signals are shown in mm (position, error), µm
/// (steady error) and V (command); time in s.
pub fn plot_trace(path: &Path, rows: &[TraceRow], info: &PlotInfo) -> Result<(), PlotError> {
    let shown = path.display().to_string();
    if rows.is_empty() {
        return Err(PlotError::Empty(shown));
    }
    let labelled = load_font().is_some();
    draw(path, rows, info, labelled)
        .map_err(|e| PlotError::Draw { path: shown, message: e.to_string() })
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw(path: &Path, rows: &[TraceRow], info: &PlotInfo, labelled: bool) -> DrawResult {
    let root = BitMapBackend::new(path, SIZE_PX).into_drawing_area();
    root.fill(&WHITE)?;
    let root = if labelled { root.titled(&info.title, ("sans-serif", 26))? } else { root };
    let panels = root.split_evenly((4, 1));
    let t_end = rows.last().map(|r| r.t_s).unwrap_or(1.0).max(1e-3);
    let all = (0.0, t_end);
    let mm = |v: f64| v * 1e3;
    let um = |v: f64| v * 1e6;
    let grey = RGBColor(150, 150, 150);
    let green = RGBColor(0, 140, 0);

    // Panel 1: position x1 over the demand yd (drawn wider, underneath, so both show).
    let (lo, hi) = range(rows.iter().flat_map(|r| [mm(r.x1_m), mm(r.yd_m)]));
    let series = [
        Line::new("demand yd", grey, 4, rows.iter().map(|r| (r.t_s, mm(r.yd_m)))),
        Line::new("position x1", BLUE, 1, rows.iter().map(|r| (r.t_s, mm(r.x1_m)))),
    ];
    panel(&panels[0], labelled, "position (mm)", all, (lo, hi), &series)?;

    // Panel 2: error with the whole envelope rho·[e_min, e_max].
    let env = |r: &&TraceRow| {
        info.envelope && r.rho > 0.0 && r.e_lo_m.is_finite() && r.e_hi_m.is_finite()
    };
    let (lo, hi) = range(
        rows.iter()
            .map(|r| mm(r.e_m))
            .chain(rows.iter().filter(env).flat_map(|r| [mm(r.e_lo_m), mm(r.e_hi_m)])),
    );
    let mut series =
        vec![Line::new("error e = x1 - yd", RED, 2, rows.iter().map(|r| (r.t_s, mm(r.e_m))))];
    if info.envelope {
        series.push(Line::new(
            "rho*e_max",
            green,
            2,
            rows.iter().filter(env).map(|r| (r.t_s, mm(r.e_hi_m))),
        ));
        series.push(Line::new(
            "rho*e_min",
            green,
            2,
            rows.iter().filter(env).map(|r| (r.t_s, mm(r.e_lo_m))),
        ));
    }
    panel(&panels[1], labelled, "error (mm)", all, (lo, hi), &series)?;

    // Panel 3: the steady-state error, zoomed (the window of steady_max_error_m), in µm.
    let t0 = (t_end - STEADY_WINDOW_S).max(0.0);
    let tail: Vec<&TraceRow> = rows.iter().filter(|r| r.t_s >= t0).collect();
    let peak = tail.iter().map(|r| um(r.e_m).abs()).filter(|v| v.is_finite()).fold(0.0, f64::max);
    let (lo, hi) = range(tail.iter().map(|r| um(r.e_m)).chain([-peak, peak]));
    let label = format!("error, last {:.0} s (max |e| = {:.2} µm)", t_end - t0, peak);
    let series = [Line::new(&label, RED, 2, tail.iter().map(|r| (r.t_s, um(r.e_m))))];
    panel(&panels[2], labelled, "steady error (µm)", (t0, t_end), (lo, hi), &series)?;

    // Panel 4: valve command.
    let (lo, hi) = range(rows.iter().map(|r| r.u_v));
    let series = [Line::new("command u", MAGENTA, 2, rows.iter().map(|r| (r.t_s, r.u_v)))];
    panel(&panels[3], labelled, "command u (V)", all, (lo, hi), &series)?;

    root.present()?;
    Ok(())
}

/// One set of a campaign's runs: a label and each run's steady max error (m; `None`: diverged
/// or no gains found).
pub struct ErrorSet<'a> {
    pub label: &'a str,
    pub errors_m: &'a [Option<f64>],
}

/// The steady max errors of a campaign as empirical distribution functions, one line per set,
/// over a log axis in mm, with vertical lines at `targets_m` (e.g. the 0.05 mm for p95
/// and 0.1 mm for the maximum) and a horizontal one at 95 %. A run without an error (diverged)
/// counts in the total but never on the axis, so its line stops short of 100 %.
pub fn error_distribution(
    path: &Path,
    title: &str,
    sets: &[ErrorSet<'_>],
    targets_m: &[f64],
) -> Result<(), PlotError> {
    let shown = path.display().to_string();
    if sets.iter().all(|s| s.errors_m.iter().flatten().next().is_none()) {
        return Err(PlotError::Empty(shown));
    }
    let labelled = load_font().is_some();
    draw_distribution(path, title, sets, targets_m, labelled)
        .map_err(|e| PlotError::Draw { path: shown, message: e.to_string() })
}

/// The (error in mm, cumulative fraction) steps of one set, and the labels' numbers.
fn cdf_steps(errors_m: &[Option<f64>]) -> Vec<(f64, f64)> {
    let n = errors_m.len().max(1) as f64;
    let mut v: Vec<f64> =
        errors_m.iter().flatten().map(|e| e * 1e3).filter(|e| e.is_finite() && *e > 0.0).collect();
    v.sort_by(f64::total_cmp);
    let mut pts = Vec::with_capacity(2 * v.len());
    for (i, e) in v.iter().enumerate() {
        pts.push((*e, i as f64 / n));
        pts.push((*e, (i + 1) as f64 / n));
    }
    pts
}

fn draw_distribution(
    path: &Path,
    title: &str,
    sets: &[ErrorSet<'_>],
    targets_m: &[f64],
    labelled: bool,
) -> DrawResult {
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = if labelled { root.titled(title, ("sans-serif", 26))? } else { root };
    let steps: Vec<Vec<(f64, f64)>> = sets.iter().map(|s| cdf_steps(s.errors_m)).collect();
    let xs = steps.iter().flatten().map(|p| p.0).chain(targets_m.iter().map(|t| t * 1e3));
    let (lo, hi) = xs.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
    let (lo, hi) = (lo / 1.5, hi * 1.5);
    let mut b = ChartBuilder::on(&root);
    b.margin(16);
    if labelled {
        b.x_label_area_size(50).y_label_area_size(70);
    }
    let mut chart = b.build_cartesian_2d((lo..hi).log_scale(), 0.0..1.02)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(WHITE.mix(0.0)).bold_line_style(BLACK.mix(0.12));
    if labelled {
        mesh.x_label_formatter(&tick)
            .y_label_formatter(&|f: &f64| format!("{:.0} %", f * 100.0))
            .x_desc("steady max |e|, last 5 s (mm, log)")
            .y_desc("runs at or below")
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw()?;
    let grey = BLACK.mix(0.45).stroke_width(1);
    for t in targets_m {
        chart.draw_series(LineSeries::new([(t * 1e3, 0.0), (t * 1e3, 1.02)], grey))?;
    }
    chart.draw_series(LineSeries::new([(lo, 0.95), (hi, 0.95)], grey))?;
    let colors = [BLUE, RED, RGBColor(0, 140, 0), MAGENTA];
    for (i, (set, pts)) in sets.iter().zip(&steps).enumerate() {
        let style = colors[i % colors.len()].stroke_width(2);
        let s = chart.draw_series(LineSeries::new(pts.iter().copied(), style))?;
        if labelled {
            s.label(set.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    if labelled {
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    }
    root.present()?;
    Ok(())
}

/// The series labels in a framed box at `position`, as every plot of this crate draws them.
pub(crate) fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 16))
        .draw()
}

/// Tick label: plain with up to 4 significant digits, scientific when very large or small.
fn tick(v: &f64) -> String {
    let a = v.abs();
    if a < 1e-9 {
        // Values here are mm, µm or V: anything this small is a rounding residue of 0.
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else {
        let decimals = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
        let s = format!("{v:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    }
}

/// One line of a panel.
struct Line<'a> {
    name: &'a str,
    color: RGBColor,
    width: u32,
    points: Vec<(f64, f64)>,
}

impl<'a> Line<'a> {
    fn new(
        name: &'a str,
        color: RGBColor,
        width: u32,
        points: impl Iterator<Item = (f64, f64)>,
    ) -> Self {
        Self {
            name,
            color,
            width,
            points: points.filter(|(t, v)| t.is_finite() && v.is_finite()).collect(),
        }
    }
}

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    labelled: bool,
    y_desc: &str,
    (t0, t1): (f64, f64),
    (lo, hi): (f64, f64),
    series: &[Line<'_>],
) -> DrawResult {
    let mut b = ChartBuilder::on(area);
    b.margin(12);
    if labelled {
        b.x_label_area_size(40).y_label_area_size(80);
    }
    let mut chart = b.build_cartesian_2d(t0..t1.max(t0 + 1e-3), lo..hi)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(WHITE.mix(0.0)).bold_line_style(BLACK.mix(0.12));
    if labelled {
        mesh.x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .x_desc("time (s)")
            .y_desc(y_desc)
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw()?;
    for line in series {
        let style = line.color.stroke_width(line.width);
        let s = chart.draw_series(LineSeries::new(line.points.iter().copied(), style))?;
        if labelled {
            s.label(line.name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    if labelled {
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_ignores_non_finite_and_is_never_empty() {
        let (lo, hi) = range([1.0, f64::NAN, 3.0, f64::INFINITY].into_iter());
        assert!(lo < 1.0 && hi > 3.0 && hi < 3.5, "{lo} {hi}");
        let (lo, hi) = range([2.0, 2.0].into_iter());
        assert!(lo < 2.0 && hi > 2.0);
        assert_eq!(range(std::iter::empty()), (-1.0, 1.0));
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(&20.0), "20");
        assert_eq!(tick(&-2.5), "-2.5");
        assert_eq!(tick(&0.0125), "0.0125");
        assert_eq!(tick(&1.0e7), "1.0e7");
        assert_eq!(tick(&0.0), "0");
        assert_eq!(tick(&-2.2e-16), "0");
    }

    #[test]
    fn writes_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.png");
        let rows: Vec<TraceRow> = (0..500)
            .map(|k| {
                let t = k as f64 * 1e-3;
                TraceRow {
                    t_s: t,
                    yd_m: t.sin(),
                    x1_m: t.sin() + 1e-4,
                    e_m: 1e-4,
                    rho: 0.5,
                    e_lo_m: -0.05,
                    e_hi_m: 0.05,
                    u_v: 1.0,
                    ..Default::default()
                }
            })
            .collect();
        plot_trace(&p, &rows, &PlotInfo { title: "t".into(), envelope: true }).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(plot_trace(&p, &[], &PlotInfo::default()).is_err());
        // Without a font nothing may try to draw text (plotters would fail on it).
        let q = dir.path().join("plain.png");
        draw(&q, &rows, &PlotInfo { title: "t".into(), envelope: true }, false).unwrap();
        assert_eq!(&std::fs::read(&q).unwrap()[1..4], b"PNG");
    }

    #[test]
    fn the_error_distribution_counts_a_diverged_run_in_the_total_and_draws_a_png() {
        let errs = [Some(2e-5), Some(1e-5), None, Some(4e-5)];
        let steps = cdf_steps(&errs);
        // Sorted, in mm, each run one step of 1/4; the diverged one never reached.
        assert_eq!(steps.first(), Some(&(0.01, 0.0)));
        assert_eq!(steps.last(), Some(&(0.04, 0.75)));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dist.png");
        let sets = [ErrorSet { label: "low", errors_m: &errs }];
        error_distribution(&path, "t", &sets, &[5e-5, 1e-4]).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
        let none = [ErrorSet { label: "x", errors_m: &[None] }];
        assert!(matches!(error_distribution(&path, "t", &none, &[]), Err(PlotError::Empty(_))));
    }
}
