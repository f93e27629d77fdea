//! Position profiles from CSV (`t,position` in s, m), interpolated without allocation.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::waveform::{finite, invalid, Interpolation};
use super::{Demand, ReferenceError};

fn too_large(path: &Path, what: String) -> ReferenceError {
    let file =
        if path.as_os_str().is_empty() { String::new() } else { format!("{} ", path.display()) };
    invalid(
        "path",
        format!(
            "profile {file}is {what}: at most {} MiB and {MAX_PROFILE_ROWS} rows are read \
             (resample it, or split the test into several references)",
            MAX_PROFILE_BYTES >> 20
        ),
    )
}

/// Sampled position profile. For `Cubic`, `m` holds the spline's second derivatives at the knots.
#[derive(Clone, Debug)]
pub(crate) struct Profile {
    t: Vec<f64>,
    y: Vec<f64>,
    m: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct Row {
    t: f64,
    position: f64,
}

/// Largest profile file read (bytes). It bounds the daemon's memory and the time a
/// `reference` command spends validating (8 MiB: 0.2-0.45 s end to end on a loaded 2-core
/// host, within ehs-ctl's default 1 s deadline); a longer test is a coarser profile, or
/// several.
pub const MAX_PROFILE_BYTES: u64 = 8 << 20;
/// Most profile rows (16 min at 1 kHz).
pub const MAX_PROFILE_ROWS: usize = 1_000_000;

impl Profile {
    /// Read the CSV (header `t,position`; `#` starts a comment line; spaces trimmed), at most
    /// [`MAX_PROFILE_BYTES`] and [`MAX_PROFILE_ROWS`].
    pub(crate) fn load(path: &Path, interp: Interpolation) -> Result<Self, ReferenceError> {
        let read_err = |source| ReferenceError::ProfileRead { path: path.to_path_buf(), source };
        // Not a FIFO or a device: opening one can block the command thread for good.
        let meta = std::fs::metadata(path).map_err(|e| read_err(e.into()))?;
        if !meta.is_file() {
            return Err(invalid("path", format!("{} is not a regular file", path.display())));
        }
        let file = std::fs::File::open(path).map_err(|e| read_err(e.into()))?;
        let len = file.metadata().map_err(|e| read_err(e.into()))?.len();
        if len > MAX_PROFILE_BYTES {
            return Err(too_large(path, format!("{:.1} MiB", len as f64 / 1048576.0)));
        }
        // Read no more than the limit even if the file grows meanwhile.
        let data = std::io::Read::take(file, MAX_PROFILE_BYTES + 1);
        Self::read(data, interp).map_err(|e| match e {
            ReferenceError::ProfileRead { source, .. } => read_err(source),
            e => e,
        })
    }

    /// [`Self::load`] of a CSV text from any reader (`ProfileRead` errors name no path).
    pub(crate) fn read(
        data: impl std::io::Read,
        interp: Interpolation,
    ) -> Result<Self, ReferenceError> {
        let read_err = |source| ReferenceError::ProfileRead { path: PathBuf::new(), source };
        let mut rdr =
            csv::ReaderBuilder::new().trim(csv::Trim::All).comment(Some(b'#')).from_reader(data);
        let (mut t, mut y) = (Vec::new(), Vec::new());
        let mut rows = rdr.deserialize::<Row>();
        for row in rows.by_ref() {
            let row = row.map_err(read_err)?;
            if t.len() == MAX_PROFILE_ROWS {
                return Err(too_large(Path::new(""), format!("more than {MAX_PROFILE_ROWS} rows")));
            }
            t.push(row.t);
            y.push(row.position);
        }
        if rows.reader().position().byte() > MAX_PROFILE_BYTES {
            return Err(too_large(
                Path::new(""),
                format!("more than {} MiB", MAX_PROFILE_BYTES >> 20),
            ));
        }
        Self::from_samples(t, y, interp)
    }

    /// Validate samples: at least two, finite, strictly increasing times. Rows are counted from 1
    /// (the first data row under the header).
    pub(crate) fn from_samples(
        t: Vec<f64>,
        y: Vec<f64>,
        interp: Interpolation,
    ) -> Result<Self, ReferenceError> {
        if t.len() < 2 || t.len() != y.len() {
            return Err(invalid("path", format!("profile needs >= 2 rows, has {}", t.len())));
        }
        for i in 0..t.len() {
            finite(&format!("profile row {}: t", i + 1), t[i])?;
            finite(&format!("profile row {}: position", i + 1), y[i])?;
            if i > 0 && t[i] <= t[i - 1] {
                return Err(invalid(
                    format!("profile row {}: t", i + 1),
                    format!("times must strictly increase ({} after {})", t[i], t[i - 1]),
                ));
            }
        }
        let m = match interp {
            Interpolation::Linear => None,
            Interpolation::Cubic => Some(clamped_spline(&t, &y)),
        };
        Ok(Profile { t, y, m })
    }

    /// Rows (knots).
    pub(crate) fn len(&self) -> usize {
        self.t.len()
    }

    /// Time of the last sample, s.
    pub(crate) fn end_s(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0)
    }

    pub(crate) fn eval(&self, tau: f64) -> Demand {
        let n = self.t.len();
        if tau <= self.t[0] {
            return Demand { yd_m: self.y[0], ..Demand::default() };
        }
        if tau >= self.t[n - 1] {
            return Demand { yd_m: self.y[n - 1], ..Demand::default() };
        }
        // Segment i with t[i] <= tau < t[i+1]; 0 <= i <= n-2 by the checks above.
        let i = self.t.partition_point(|&tk| tk <= tau) - 1;
        let h = self.t[i + 1] - self.t[i];
        let slope = (self.y[i + 1] - self.y[i]) / h;
        match &self.m {
            None => Demand {
                yd_m: self.y[i] + slope * (tau - self.t[i]),
                yd_dot_mps: slope,
                yd_ddot_mps2: 0.0,
            },
            Some(m) => {
                let b = (tau - self.t[i]) / h;
                let a = 1.0 - b;
                let (mi, mj) = (m[i], m[i + 1]);
                Demand {
                    yd_m: a * self.y[i]
                        + b * self.y[i + 1]
                        + ((a * a * a - a) * mi + (b * b * b - b) * mj) * h * h / 6.0,
                    yd_dot_mps: slope - (3.0 * a * a - 1.0) * h * mi / 6.0
                        + (3.0 * b * b - 1.0) * h * mj / 6.0,
                    yd_ddot_mps2: a * mi + b * mj,
                }
            }
        }
    }
}

/// Second derivatives of the cubic spline through (t, y) with zero slope at both ends
/// (tridiagonal system, Thomas algorithm; diagonally dominant so no pivoting needed).
fn clamped_spline(t: &[f64], y: &[f64]) -> Vec<f64> {
    let n = t.len();
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let s: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
    // Row i: sub[i]·M[i-1] + diag[i]·M[i] + sup[i]·M[i+1] = rhs[i]
    let (mut sub, mut diag, mut sup, mut rhs) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    diag[0] = 2.0 * h[0];
    sup[0] = h[0];
    rhs[0] = 6.0 * s[0]; // 6·(s0 − y'(t0)) with y'(t0) = 0
    for i in 1..n - 1 {
        sub[i] = h[i - 1];
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        sup[i] = h[i];
        rhs[i] = 6.0 * (s[i] - s[i - 1]);
    }
    sub[n - 1] = h[n - 2];
    diag[n - 1] = 2.0 * h[n - 2];
    rhs[n - 1] = -6.0 * s[n - 2]; // 6·(y'(tn) − s_last) with y'(tn) = 0
    for i in 1..n {
        let f = sub[i] / diag[i - 1];
        diag[i] -= f * sup[i - 1];
        rhs[i] -= f * rhs[i - 1];
    }
    let mut m = vec![0.0; n];
    m[n - 1] = rhs[n - 1] / diag[n - 1];
    for i in (0..n - 1).rev() {
        m[i] = (rhs[i] - sup[i] * m[i + 1]) / diag[i];
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_and_texts_beyond_the_size_limits_are_refused_naming_them() {
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.csv");
        let f = std::fs::File::create(&big).unwrap();
        f.set_len(MAX_PROFILE_BYTES + 1).unwrap(); // sparse: refused before it is read
        let e = Profile::load(&big, Interpolation::Linear).unwrap_err().to_string();
        assert!(e.contains("`path`") && e.contains("big.csv is 8.0 MiB"), "{e}");
        let mut text = String::from("t,position\n");
        for k in 0..=MAX_PROFILE_ROWS {
            text.push_str(&format!("{k},0\n"));
        }
        let e = Profile::read(text.as_bytes(), Interpolation::Linear).unwrap_err().to_string();
        assert!(e.contains(&format!("more than {MAX_PROFILE_ROWS} rows")), "{e}");
        // A FIFO would block the reader until someone writes to it: refused without opening.
        let fifo = dir.path().join("fifo.csv");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(Profile::load(&fifo, Interpolation::Linear).map(|_| ()));
        });
        let e = rx.recv_timeout(std::time::Duration::from_secs(10)).expect("blocked on a FIFO");
        assert!(e.unwrap_err().to_string().contains("not a regular file"));
        let ok = "t,position\n0,0\n1,0.001\n";
        assert_eq!(Profile::read(ok.as_bytes(), Interpolation::Cubic).unwrap().len(), 2);
    }

    #[test]
    fn cubic_spline_passes_through_knots_with_zero_end_slopes() {
        let t = vec![0.0, 0.5, 1.5, 2.0];
        let y = vec![0.0, 0.01, -0.02, 0.005];
        let p = Profile::from_samples(t.clone(), y.clone(), Interpolation::Cubic).unwrap();
        for i in 1..t.len() - 1 {
            assert!((p.eval(t[i]).yd_m - y[i]).abs() < 1e-12, "knot {i}");
        }
        assert!(p.eval(1e-9).yd_dot_mps.abs() < 1e-6);
        assert!(p.eval(2.0 - 1e-9).yd_dot_mps.abs() < 1e-6);
        // Velocity and acceleration continuous across an interior knot.
        let (l, r) = (p.eval(0.5 - 1e-9), p.eval(0.5 + 1e-9));
        assert!((l.yd_dot_mps - r.yd_dot_mps).abs() < 1e-6);
        assert!((l.yd_ddot_mps2 - r.yd_ddot_mps2).abs() < 1e-6);
    }
}
