//! External load force F_L(t) on the cylinder (eq. 1), as a rig's load channel would apply it.

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use std::path::PathBuf;

/// How the external load is described in a scenario file (`[load] kind = ...`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LoadSpec {
    /// No external load.
    #[default]
    None,
    /// F_L = amplitude·sin(2π f t); the paper's Section 4.2 load is 500 N at 1 Hz.
    Sine { amplitude_n: f64, frequency_hz: f64 },
    /// F_L = force_n for t ≥ at_s.
    Step { force_n: f64, at_s: f64 },
    /// Piecewise-linear playback of a CSV file with header `t,force` (s, N); held past the end.
    File { path: PathBuf },
}

impl LoadSpec {
    /// The paper's Section 4.2 load, F_L = F_Lmax sin(2πt) with F_Lmax = 500 N.
    pub fn paper() -> Self {
        LoadSpec::Sine { amplitude_n: 500.0, frequency_hz: 1.0 }
    }
}

/// A load ready to evaluate: file profiles are read once, at construction.
#[derive(Clone, Debug, PartialEq)]
pub enum Load {
    None,
    Sine { amplitude_n: f64, frequency_hz: f64 },
    Step { force_n: f64, at_s: f64 },
    Table { t_s: Vec<f64>, force_n: Vec<f64> },
}

impl Load {
    pub fn from_spec(spec: &LoadSpec) -> Result<Self, String> {
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!("load.{name} must be finite, got {v}"))
            }
        };
        Ok(match spec {
            LoadSpec::None => Load::None,
            LoadSpec::Sine { amplitude_n, frequency_hz } => {
                finite("amplitude_n", *amplitude_n)?;
                finite("frequency_hz", *frequency_hz)?;
                Load::Sine { amplitude_n: *amplitude_n, frequency_hz: *frequency_hz }
            }
            LoadSpec::Step { force_n, at_s } => {
                finite("force_n", *force_n)?;
                finite("at_s", *at_s)?;
                Load::Step { force_n: *force_n, at_s: *at_s }
            }
            LoadSpec::File { path } => {
                // A regular file of a bounded size: /dev/zero or a FIFO would never end.
                let bad = |why: String| format!("load.path {}: {why}", path.display());
                let meta = std::fs::metadata(path).map_err(|e| bad(e.to_string()))?;
                if !meta.is_file() {
                    return Err(bad("not a regular file".into()));
                }
                if meta.len() > crate::reference::MAX_PROFILE_BYTES {
                    return Err(bad(format!(
                        "{} bytes; a load table may have at most {} MiB",
                        meta.len(),
                        crate::reference::MAX_PROFILE_BYTES >> 20
                    )));
                }
                let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
                Self::parse_table(&text)
                    .map_err(|e| format!("load.path {}: {e}", path.display()))?
            }
        })
    }

    /// Parse `t,force` CSV text (header line required; `#` comments allowed).
    pub fn parse_table(text: &str) -> Result<Self, String> {
        let mut t_s = Vec::new();
        let mut force_n = Vec::new();
        let mut lines = text.lines().enumerate().filter(|(_, l)| {
            let l = l.trim();
            !l.is_empty() && !l.starts_with('#')
        });
        match lines.next() {
            Some((_, h)) if h.replace(' ', "") == "t,force" => {}
            Some((n, h)) => {
                return Err(format!("line {}: expected header `t,force`, got `{h}`", n + 1))
            }
            None => return Err("empty file".into()),
        }
        for (n, line) in lines {
            let mut it = line.split(',').map(|f| f.trim().parse::<f64>());
            match (it.next(), it.next(), it.next()) {
                (Some(Ok(t)), Some(Ok(f)), None) if t.is_finite() && f.is_finite() => {
                    if t_s.last().is_some_and(|&last| t <= last) {
                        return Err(format!("line {}: time {t} is not increasing", n + 1));
                    }
                    t_s.push(t);
                    force_n.push(f);
                }
                _ => return Err(format!("line {}: expected two finite numbers `t,force`", n + 1)),
            }
        }
        if t_s.is_empty() {
            return Err("no samples".into());
        }
        Ok(Load::Table { t_s, force_n })
    }

    /// F_L(t) in newtons. Allocation-free.
    pub fn force_n(&self, t_s: f64) -> f64 {
        match self {
            Load::None => 0.0,
            Load::Sine { amplitude_n, frequency_hz } => {
                amplitude_n * (TAU * frequency_hz * t_s).sin()
            }
            Load::Step { force_n, at_s } => {
                if t_s >= *at_s {
                    *force_n
                } else {
                    0.0
                }
            }
            Load::Table { t_s: ts, force_n: fs } => {
                let i = ts.partition_point(|&x| x <= t_s);
                if i == 0 {
                    fs[0]
                } else if i == ts.len() {
                    fs[i - 1]
                } else {
                    let w = (t_s - ts[i - 1]) / (ts[i] - ts[i - 1]);
                    fs[i - 1] + w * (fs[i] - fs[i - 1])
                }
            }
        }
    }
}

/// F_L on a uniform time grid t0, t0 + dt, t0 + 2 dt, … (the RK4 stages of a sample). A sine is
/// advanced by rotation instead of one `sin` per point; it is re-seeded exactly every sample,
/// so the rounding error stays at the 1e-16 level.
pub struct GridSampler<'a> {
    load: &'a Load,
    t0_s: f64,
    dt_s: f64,
    k: u32,
    /// (sin, cos) of the current point and of the step angle, for a sine load.
    rot: Option<[f64; 4]>,
}

impl Load {
    /// Sample on the grid t0 + k·dt, k = 0, 1, 2, …
    pub fn grid(&self, t0_s: f64, dt_s: f64) -> GridSampler<'_> {
        let rot = match self {
            Load::Sine { frequency_hz, .. } => {
                let (s, c) = (TAU * frequency_hz * t0_s).sin_cos();
                let (sd, cd) = (TAU * frequency_hz * dt_s).sin_cos();
                Some([s, c, sd, cd])
            }
            _ => None,
        };
        GridSampler { load: self, t0_s, dt_s, k: 0, rot }
    }
}

impl GridSampler<'_> {
    /// F_L at the next grid point (the first call gives F_L(t0)).
    #[inline]
    pub fn next_force_n(&mut self) -> f64 {
        let f = match (self.load, &mut self.rot) {
            (Load::Sine { amplitude_n, .. }, Some([s, c, sd, cd])) => {
                let f = *amplitude_n * *s;
                let (s1, c1) = (*s * *cd + *c * *sd, *c * *cd - *s * *sd);
                *s = s1;
                *c = c1;
                f
            }
            (load, _) => load.force_n(self.t0_s + f64::from(self.k) * self.dt_s),
        };
        self.k += 1;
        f
    }
}

/// F_L over one sample [t0, t0 + dt] as a function of the time τ since t0, cheap enough to be
/// evaluated at every stage of an implicit integrator (and a little beyond the interval, where
/// a Rosenbrock stage may look).
///
/// A sine is a cubic Hermite polynomial through its values and slopes at both ends: two `sin_cos`
/// per sample, error ≤ A·(ω·dt)⁴/384 (2·10⁻⁹ N for the paper's 500 N at 1 Hz and 1 ms; 0.2 N at
/// 100 Hz). A step or a table is evaluated exactly; `break_s` says where a step switches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoadSegment<'a> {
    load: &'a Load,
    t0_s: f64,
    /// Cubic F(τ) = c0 + c1 τ + c2 τ² + c3 τ³ for a sine.
    cubic: Option<[f64; 4]>,
}

impl Load {
    /// The load over [t0, t0 + dt].
    pub fn segment(&self, t0_s: f64, dt_s: f64) -> LoadSegment<'_> {
        let cubic = match self {
            Load::Sine { amplitude_n, frequency_hz } => {
                let w = TAU * frequency_hz;
                let (s0, c0) = (w * t0_s).sin_cos();
                let (s1, c1) = (w * (t0_s + dt_s)).sin_cos();
                let (f0, f1) = (amplitude_n * s0, amplitude_n * s1);
                let (d0, d1) = (amplitude_n * w * c0, amplitude_n * w * c1);
                let slope = (f1 - f0) / dt_s;
                Some([
                    f0,
                    d0,
                    (3.0 * slope - 2.0 * d0 - d1) / dt_s,
                    (d0 + d1 - 2.0 * slope) / (dt_s * dt_s),
                ])
            }
            _ => None,
        };
        LoadSegment { load: self, t0_s, cubic }
    }

    /// The instant in (t0, t1) where the load jumps, if any (a `Step` inside the interval).
    pub fn break_s(&self, t0_s: f64, t1_s: f64) -> Option<f64> {
        match self {
            Load::Step { at_s, .. } if *at_s > t0_s && *at_s < t1_s => Some(*at_s),
            _ => None,
        }
    }
}

impl LoadSegment<'_> {
    /// F_L (N) at τ seconds after the segment's start.
    #[inline]
    pub fn force_n(&self, tau_s: f64) -> f64 {
        match self.cubic {
            Some([c0, c1, c2, c3]) => c0 + tau_s * (c1 + tau_s * (c2 + tau_s * c3)),
            None => self.load.force_n(self.t0_s + tau_s),
        }
    }

    /// F_L (N) and dF_L/dt (N/s) at τ seconds after the segment's start.
    #[inline]
    pub fn force_and_rate(&self, tau_s: f64) -> (f64, f64) {
        if let Some([c0, c1, c2, c3]) = self.cubic {
            return (
                c0 + tau_s * (c1 + tau_s * (c2 + tau_s * c3)),
                c1 + tau_s * (2.0 * c2 + tau_s * 3.0 * c3),
            );
        }
        let t = self.t0_s + tau_s;
        match self.load {
            Load::None => (0.0, 0.0),
            Load::Table { t_s: ts, force_n: fs } => {
                let i = ts.partition_point(|&x| x <= t);
                let rate = if i == 0 || i == ts.len() {
                    0.0
                } else {
                    (fs[i] - fs[i - 1]) / (ts[i] - ts[i - 1])
                };
                (self.load.force_n(t), rate)
            }
            other => (other.force_n(t), 0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_load_path_must_be_a_regular_file_of_bounded_size() {
        for (path, why) in [("/dev/zero", "not a regular file"), ("/", "not a regular file")] {
            let e = Load::from_spec(&LoadSpec::File { path: path.into() }).unwrap_err();
            assert!(e.starts_with("load.path") && e.contains(why), "{path}: {e}");
        }
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.csv");
        std::fs::File::create(&big).unwrap().set_len(64 << 20).unwrap();
        let e = Load::from_spec(&LoadSpec::File { path: big }).unwrap_err();
        assert!(e.contains("at most 8 MiB"), "{e}");
    }

    #[test]
    fn paper_load_peaks_at_quarter_period() {
        let l = Load::from_spec(&LoadSpec::paper()).unwrap();
        assert!((l.force_n(0.25) - 500.0).abs() < 1e-9);
        assert!(l.force_n(0.5).abs() < 1e-9);
    }

    #[test]
    fn table_interpolates_and_holds() {
        let l = Load::parse_table("t,force\n0,0\n1,100\n2,-100\n").unwrap();
        assert_eq!(l.force_n(-1.0), 0.0);
        assert!((l.force_n(0.5) - 50.0).abs() < 1e-12);
        assert!((l.force_n(1.5) - 0.0).abs() < 1e-12);
        assert_eq!(l.force_n(9.0), -100.0);
    }

    #[test]
    fn table_errors_name_the_line() {
        assert!(Load::parse_table("t,force\n0,0\n0,1\n").unwrap_err().contains("line 3"));
        assert!(Load::parse_table("time,f\n").unwrap_err().contains("header"));
        assert!(Load::parse_table("t,force\n0,x\n").unwrap_err().contains("line 2"));
    }

    #[test]
    fn grid_sampler_matches_direct_evaluation() {
        for load in [
            Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 },
            Load::Step { force_n: 3.0, at_s: 12.0005 },
            Load::None,
        ] {
            let mut g = load.grid(12.0, 5e-5);
            for k in 0..21 {
                let direct = load.force_n(12.0 + k as f64 * 5e-5);
                let f = g.next_force_n();
                assert!((f - direct).abs() < 1e-9, "{load:?} k {k}: {f} vs {direct}");
            }
        }
    }

    #[test]
    fn segment_follows_the_load_and_its_rate() {
        let sine = Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 };
        let table = Load::parse_table("t,force\n0,0\n1,100\n2,-100\n").unwrap();
        for (load, t0, tol) in [(&sine, 12.3456, 1e-8), (&table, 0.9995, 1e-12)] {
            let seg = load.segment(t0, 1e-3);
            for k in 0..=12 {
                let tau = k as f64 * 1e-4;
                let (f, rate) = seg.force_and_rate(tau);
                assert!((f - load.force_n(t0 + tau)).abs() < tol, "{load:?} τ {tau}: {f}");
                let numeric =
                    (load.force_n(t0 + tau + 1e-7) - load.force_n(t0 + tau - 1e-7)) / 2e-7;
                if (t0 + tau - 1.0).abs() > 1e-6 {
                    assert!((rate - numeric).abs() < 1e-3, "{load:?} τ {tau}: {rate} {numeric}");
                }
            }
        }
        let step = Load::Step { force_n: 3.0, at_s: 1.0004 };
        assert_eq!(step.break_s(1.0, 1.001), Some(1.0004));
        assert_eq!(step.break_s(1.0004, 1.001), None);
        assert_eq!(step.segment(1.0, 1e-3).force_and_rate(5e-4), (3.0, 0.0));
    }

    #[test]
    fn step_switches_at_its_time() {
        let l = Load::Step { force_n: 10.0, at_s: 1.0 };
        assert_eq!(l.force_n(0.999), 0.0);
        assert_eq!(l.force_n(1.0), 10.0);
    }
}
