//! The PNGs of an identification report (issue 10, `ehs-ident --plots DIR`): a Bode plot of
//! the measured command → position response against the identified model's, and the
//! identified plant driven by the logged command over the measured position and pressure, so
//! an engineer can judge the fit by eye. Drawing only; the numbers come from
//! [`crate::freqresp`]. Labels need the font of [`crate::plot::load_font`].

use std::path::Path;

use plotters::prelude::*;

use crate::freqresp::ResponsePoint;
use crate::plot::{load_font, PlotError};

/// Pixel size of each figure.
pub const SIZE_PX: (u32, u32) = (1200, 900);

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn wrap(path: &Path, r: DrawResult) -> Result<(), PlotError> {
    r.map_err(|e| PlotError::Draw { path: path.display().to_string(), message: e.to_string() })
}

/// Magnitude (dB of m/V) and phase (degrees) over a log frequency axis: the measured points
/// as circles, the model as a line. Phases are unwrapped along frequency so both read alike.
pub fn bode(
    path: &Path,
    title: &str,
    measured: &[ResponsePoint],
    model: &[ResponsePoint],
) -> Result<(), PlotError> {
    if measured.is_empty() || model.is_empty() {
        return Err(PlotError::Empty(path.display().to_string()));
    }
    let labelled = load_font().is_some();
    wrap(path, draw_bode(path, title, measured, model, labelled))
}

/// Unwrapped phases (degrees), starting within (−180, 180].
fn unwrapped(points: &[ResponsePoint]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(points.len());
    for p in points {
        let mut ph = p.phase_deg();
        if let Some(&prev) = out.last() {
            while ph - prev > 180.0 {
                ph -= 360.0;
            }
            while ph - prev < -180.0 {
                ph += 360.0;
            }
        }
        out.push(ph);
    }
    out
}

fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    crate::plot::padded_span(values, |lo, hi| ((hi - lo) * 0.08).max(1.0))
}

fn draw_bode(
    path: &Path,
    title: &str,
    measured: &[ResponsePoint],
    model: &[ResponsePoint],
    labelled: bool,
) -> DrawResult {
    let root = BitMapBackend::new(path, SIZE_PX).into_drawing_area();
    root.fill(&WHITE)?;
    let root = if labelled { root.titled(title, ("sans-serif", 24))? } else { root };
    let panels = root.split_evenly((2, 1));
    let f_lo = measured.iter().chain(model).map(|p| p.f_hz).fold(f64::INFINITY, f64::min);
    let f_hi = measured.iter().chain(model).map(|p| p.f_hz).fold(0.0, f64::max);
    let (f_lo, f_hi) = (f_lo * 0.8, f_hi * 1.25);
    // The measured phase is unwrapped against the model's at its frequency.
    let model_phase = unwrapped(model);
    let near = |f: f64| {
        model
            .iter()
            .zip(&model_phase)
            .min_by(|a, b| (a.0.f_hz - f).abs().total_cmp(&(b.0.f_hz - f).abs()))
            .map(|(_, &ph)| ph)
            .unwrap_or(0.0)
    };
    let measured_phase: Vec<f64> = measured
        .iter()
        .map(|p| {
            let reference = near(p.f_hz);
            let mut ph = p.phase_deg();
            while ph - reference > 180.0 {
                ph -= 360.0;
            }
            while ph - reference < -180.0 {
                ph += 360.0;
            }
            ph
        })
        .collect();
    let mags = |ps: &[ResponsePoint]| ps.iter().map(|p| p.magnitude_db()).collect::<Vec<_>>();
    let rows: [(&str, Vec<f64>, Vec<f64>); 2] = [
        ("magnitude (dB of m/V)", mags(measured), mags(model)),
        ("phase (degrees)", measured_phase, model_phase.clone()),
    ];
    for (area, (desc, meas, modl)) in panels.iter().zip(rows) {
        let (lo, hi) = span(meas.iter().chain(&modl).copied());
        let mut b = ChartBuilder::on(area);
        b.margin(14);
        if labelled {
            b.x_label_area_size(40).y_label_area_size(70);
        }
        let mut chart = b.build_cartesian_2d((f_lo..f_hi).log_scale(), lo..hi)?;
        let mut mesh = chart.configure_mesh();
        mesh.bold_line_style(BLACK.mix(0.12)).light_line_style(WHITE.mix(0.0));
        if labelled {
            mesh.x_desc("frequency (Hz)")
                .y_desc(desc)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style(("sans-serif", 16))
                .axis_desc_style(("sans-serif", 18));
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.draw()?;
        let line = BLUE.stroke_width(2);
        let s = chart.draw_series(LineSeries::new(
            model.iter().zip(&modl).map(|(p, &v)| (p.f_hz, v)),
            line,
        ))?;
        if labelled {
            s.label("identified model")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], line));
        }
        let dot = RED.filled();
        let s = chart.draw_series(
            measured.iter().zip(&meas).map(|(p, &v)| Circle::new((p.f_hz, v), 5, dot)),
        )?;
        if labelled {
            s.label("measured (cross spectrum)")
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, dot));
            crate::plot::legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
        }
    }
    root.present()?;
    Ok(())
}

/// Position (mm) and load pressure (bar) over time (s): measured and simulated, two panels.
/// Rows are (t_s, x_m, p_l_pa).
pub fn overlay(
    path: &Path,
    title: &str,
    measured: &[(f64, f64, f64)],
    simulated: &[(f64, f64, f64)],
) -> Result<(), PlotError> {
    if measured.is_empty() || simulated.is_empty() {
        return Err(PlotError::Empty(path.display().to_string()));
    }
    let labelled = load_font().is_some();
    wrap(path, draw_overlay(path, title, measured, simulated, labelled))
}

fn draw_overlay(
    path: &Path,
    title: &str,
    measured: &[(f64, f64, f64)],
    simulated: &[(f64, f64, f64)],
    labelled: bool,
) -> DrawResult {
    let root = BitMapBackend::new(path, SIZE_PX).into_drawing_area();
    root.fill(&WHITE)?;
    let root = if labelled { root.titled(title, ("sans-serif", 24))? } else { root };
    let panels = root.split_evenly((2, 1));
    let t1 = measured.iter().chain(simulated).map(|r| r.0).fold(1e-3, f64::max);
    type Pick = fn(&(f64, f64, f64)) -> f64;
    let rows: [(&str, Pick); 2] =
        [("position (mm)", |r| r.1 * 1e3), ("load pressure p_L (bar)", |r| r.2 * 1e-5)];
    for (area, (desc, pick)) in panels.iter().zip(rows) {
        let (lo, hi) = {
            let (lo, hi) = span(measured.iter().chain(simulated).map(pick));
            // span pads by at least 1 unit; for a few-mm trace pad by its own size instead.
            let inner = measured.iter().chain(simulated).map(pick);
            let (a, b) =
                inner.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
            if a.is_finite() && b > a {
                let pad = 0.08 * (b - a);
                (a - pad, b + pad)
            } else {
                (lo, hi)
            }
        };
        let mut b = ChartBuilder::on(area);
        b.margin(14);
        if labelled {
            b.x_label_area_size(40).y_label_area_size(80);
        }
        let mut chart = b.build_cartesian_2d(0.0..t1, lo..hi)?;
        let mut mesh = chart.configure_mesh();
        mesh.bold_line_style(BLACK.mix(0.12)).light_line_style(WHITE.mix(0.0));
        if labelled {
            mesh.x_desc("time (s)")
                .y_desc(desc)
                .label_style(("sans-serif", 16))
                .axis_desc_style(("sans-serif", 18));
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.draw()?;
        let grey = RGBColor(150, 150, 150).stroke_width(4);
        let s =
            chart.draw_series(LineSeries::new(measured.iter().map(|r| (r.0, pick(r))), grey))?;
        if labelled {
            s.label("measured")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey));
        }
        let blue = BLUE.stroke_width(1);
        let s =
            chart.draw_series(LineSeries::new(simulated.iter().map(|r| (r.0, pick(r))), blue))?;
        if labelled {
            s.label("identified model, logged command")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue));
            crate::plot::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    root.present()?;
    Ok(())
}
