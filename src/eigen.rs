//! Eigenvalues of a small real matrix, for the spectral radii of the sampled loops
//! (src/analysis.rs): balancing, reduction to Hessenberg form by stabilised elimination, then
//! Francis double-shift QR on the Hessenberg form alone (EISPACK's `balanc`, `elmhes`, `hqr`,
//! as in Numerical Recipes §11.5–11.6).
//!
//! Why not a crate: nalgebra's `Schur` accumulates the orthogonal factor Q, which a radius does
//! not need, and its bounded form (`Schur::try_new`) is the only one that cannot hang; its sweeps
//! also failed to deflate on a design's loop (tests/data/schur-no-deflation.txt). faer bounds its
//! iterations but is slower still on these 14–16-state loops. Measured on 128 loops of three
//! designs, per loop: nalgebra `Schur::try_new` 20.3 µs, faer 0.23 31.6 µs, this 12.9 µs
//! (`cargo bench --bench design -- spectral_radius` and the campaign: docs/BENCHMARKS.md).

use nalgebra::{Complex, DMatrix};

/// QR iterations allowed per eigenvalue (exceptional shifts after 10 and 20, as EISPACK).
const ITERATIONS_PER_EIGENVALUE: usize = 30;

/// The eigenvalues of `a` (any order), or `None` if one did not converge within
/// [`ITERATIONS_PER_EIGENVALUE`] iterations or an entry is not finite.
pub fn eigenvalues(a: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    assert!(a.is_square(), "eigenvalues of a {}x{} matrix", a.nrows(), a.ncols());
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut h = a.clone();
    balance(&mut h);
    hessenberg(&mut h);
    hqr(&mut h)
}

/// Largest eigenvalue magnitude (`f64::INFINITY` when [`eigenvalues`] gives none).
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    eigenvalues(a).map_or(f64::INFINITY, |l| l.iter().map(|l| l.norm()).fold(0.0, f64::max))
}

/// Diagonal similarity by powers of 2 (exact) making each row and column norm alike, so that
/// the eigenvalues are computed to the accuracy of the matrix's norm, not of its largest entry.
fn balance(a: &mut DMatrix<f64>) {
    const RADIX: f64 = 2.0;
    let n = a.nrows();
    let mut converged = false;
    while !converged {
        converged = true;
        for i in 0..n {
            let (mut c, mut r) = (0.0, 0.0);
            for j in (0..n).filter(|&j| j != i) {
                c += a[(j, i)].abs();
                r += a[(i, j)].abs();
            }
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            while c < r / RADIX {
                f *= RADIX;
                c *= RADIX * RADIX;
            }
            while c > r * RADIX {
                f /= RADIX;
                c /= RADIX * RADIX;
            }
            if (c + r) / f < 0.95 * s {
                converged = false;
                for j in 0..n {
                    a[(i, j)] /= f;
                    a[(j, i)] *= f;
                }
            }
        }
    }
}

/// Upper Hessenberg form by Gaussian elimination with partial pivoting (a similarity; the
/// multipliers are not kept, the entries below the subdiagonal are left at zero).
fn hessenberg(a: &mut DMatrix<f64>) {
    hessenberg_carrying(a, &mut DMatrix::zeros(a.nrows(), 0));
}

/// [`hessenberg`], T⁻¹ A T = H, with the row operations of T⁻¹ applied to `b` as well
/// (b ← T⁻¹ b). T leaves the first coordinate alone (e1ᵀ T = e1ᵀ): every elimination and swap
/// acts on rows and columns 1.., so x = T y has x[0] = y[0].
pub fn hessenberg_carrying(a: &mut DMatrix<f64>, b: &mut DMatrix<f64>) {
    let n = a.nrows();
    assert!(a.is_square() && b.nrows() == n, "{}x{} with {} rows", n, a.ncols(), b.nrows());
    for m in 1..n.saturating_sub(1) {
        let (mut pivot, mut i) = (0.0f64, m);
        for j in m..n {
            if a[(j, m - 1)].abs() > pivot.abs() {
                pivot = a[(j, m - 1)];
                i = j;
            }
        }
        if i != m {
            a.swap_rows(i, m);
            a.swap_columns(i, m);
            b.swap_rows(i, m);
        }
        if pivot == 0.0 {
            continue;
        }
        for i in m + 1..n {
            let y = a[(i, m - 1)] / pivot;
            if y == 0.0 {
                continue;
            }
            a[(i, m - 1)] = 0.0;
            for j in m..n {
                a[(i, j)] -= y * a[(m, j)];
            }
            for j in 0..b.ncols() {
                b[(i, j)] -= y * b[(m, j)];
            }
            for j in 0..n {
                a[(j, m)] += y * a[(j, i)];
            }
        }
    }
}

/// Eigenvalues of an upper Hessenberg matrix (destroyed): Francis double-shift QR, deflating
/// one real eigenvalue or a 2 × 2 block at a time from the bottom.
fn hqr(a: &mut DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    let n = a.nrows();
    let mut out = Vec::with_capacity(n);
    let mut norm = 0.0;
    for i in 0..n {
        for j in i.saturating_sub(1)..n {
            norm += a[(i, j)].abs();
        }
    }
    let real = |x: f64| Complex::new(x, 0.0);
    // The active block is rows/columns l..=nn; `shift` is the exceptional shifts' total.
    let mut nn = n as isize - 1;
    let mut shift = 0.0;
    while nn >= 0 {
        let top = nn as usize;
        let mut its = 0;
        loop {
            // Look for a negligible subdiagonal entry: the block starts below it.
            let mut l = top;
            while l >= 1 {
                let mut s = a[(l - 1, l - 1)].abs() + a[(l, l)].abs();
                if s == 0.0 {
                    s = norm;
                }
                if a[(l, l - 1)].abs() + s == s {
                    a[(l, l - 1)] = 0.0;
                    break;
                }
                l -= 1;
            }
            let mut x = a[(top, top)];
            if l == top {
                out.push(real(x + shift));
                nn -= 1;
                break;
            }
            let mut y = a[(top - 1, top - 1)];
            let mut w = a[(top, top - 1)] * a[(top - 1, top)];
            if l == top - 1 {
                // A 2 × 2 block: its two roots.
                let p = 0.5 * (y - x);
                let q = p * p + w;
                let z = q.abs().sqrt();
                x += shift;
                if q >= 0.0 {
                    let z = p + z.copysign(p);
                    out.push(real(x + z));
                    out.push(real(if z != 0.0 { x - w / z } else { x + z }));
                } else {
                    out.push(Complex::new(x + p, z));
                    out.push(Complex::new(x + p, -z));
                }
                nn -= 2;
                break;
            }
            if its == ITERATIONS_PER_EIGENVALUE {
                return None;
            }
            if its == 10 || its == 20 {
                // Exceptional shift: breaks the cycles the standard shifts can fall into.
                shift += x;
                for i in 0..=top {
                    a[(i, i)] -= x;
                }
                let s = a[(top, top - 1)].abs() + a[(top - 1, top - 2)].abs();
                x = 0.75 * s;
                y = x;
                w = -0.4375 * s * s;
            }
            its += 1;
            // Form the shift and look for two consecutive small subdiagonal entries.
            let (mut p, mut q, mut r);
            let mut m = top - 2;
            loop {
                let z = a[(m, m)];
                let (r0, s0) = (x - z, y - z);
                p = (r0 * s0 - w) / a[(m + 1, m)] + a[(m, m + 1)];
                q = a[(m + 1, m + 1)] - z - r0 - s0;
                r = a[(m + 2, m + 1)];
                let s = p.abs() + q.abs() + r.abs();
                p /= s;
                q /= s;
                r /= s;
                if m == l {
                    break;
                }
                let u = a[(m, m - 1)].abs() * (q.abs() + r.abs());
                let v = p.abs() * (a[(m - 1, m - 1)].abs() + z.abs() + a[(m + 1, m + 1)].abs());
                if u + v == v {
                    break;
                }
                m -= 1;
            }
            for i in m + 2..=top {
                a[(i, i - 2)] = 0.0;
                if i != m + 2 {
                    a[(i, i - 3)] = 0.0;
                }
            }
            // The double QR step on rows l..=nn, columns m..=nn: chase the bulge down.
            for k in m..top {
                let last = k == top - 1;
                if k != m {
                    p = a[(k, k - 1)];
                    q = a[(k + 1, k - 1)];
                    r = if last { 0.0 } else { a[(k + 2, k - 1)] };
                    x = p.abs() + q.abs() + r.abs();
                    if x != 0.0 {
                        p /= x;
                        q /= x;
                        r /= x;
                    }
                }
                let s = (p * p + q * q + r * r).sqrt().copysign(p);
                if s == 0.0 {
                    continue;
                }
                if k == m {
                    if l != m {
                        a[(k, k - 1)] = -a[(k, k - 1)];
                    }
                } else {
                    a[(k, k - 1)] = -s * x;
                }
                p += s;
                x = p / s;
                y = q / s;
                let z = r / s;
                q /= p;
                r /= p;
                for j in k..=top {
                    let mut p = a[(k, j)] + q * a[(k + 1, j)];
                    if !last {
                        p += r * a[(k + 2, j)];
                        a[(k + 2, j)] -= p * z;
                    }
                    a[(k + 1, j)] -= p * y;
                    a[(k, j)] -= p * x;
                }
                for i in l..=top.min(k + 3) {
                    let mut p = x * a[(i, k)] + y * a[(i, k + 1)];
                    if !last {
                        p += z * a[(i, k + 2)];
                        a[(i, k + 2)] -= p * r;
                    }
                    a[(i, k + 1)] -= p * q;
                    a[(i, k)] -= p;
                }
            }
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted(mut l: Vec<Complex<f64>>) -> Vec<Complex<f64>> {
        l.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
        l
    }

    /// S·D·S⁻¹ for a block-diagonal D of known eigenvalues and a dense, well-conditioned S.
    fn similar(d: &DMatrix<f64>) -> DMatrix<f64> {
        let n = d.nrows();
        let s = DMatrix::from_fn(n, n, |r, c| {
            if r == c {
                3.0
            } else {
                ((r * 7 + c * 3) % 5) as f64 * 0.2 - 0.4
            }
        });
        &s * d * s.clone().try_inverse().unwrap()
    }

    #[test]
    fn known_real_and_complex_eigenvalues_are_found() {
        // Three rotations of radius 0.99, 0.5 and 1.2 and four real eigenvalues, one negative.
        let mut d = DMatrix::zeros(10, 10);
        for (k, (r, th)) in [(0.99f64, 0.05f64), (0.5, 2.0), (1.2, 0.7)].iter().enumerate() {
            let i = 2 * k;
            d[(i, i)] = r * th.cos();
            d[(i + 1, i + 1)] = r * th.cos();
            d[(i, i + 1)] = -r * th.sin();
            d[(i + 1, i)] = r * th.sin();
        }
        for (k, v) in [0.9, -0.3, 0.0, 0.999].iter().enumerate() {
            d[(6 + k, 6 + k)] = *v;
        }
        let got = sorted(eigenvalues(&similar(&d)).unwrap());
        let mut want = vec![];
        for (r, th) in [(0.99f64, 0.05f64), (0.5, 2.0), (1.2, 0.7)] {
            want.push(Complex::from_polar(r, th));
            want.push(Complex::from_polar(r, -th));
        }
        want.extend([0.9, -0.3, 0.0, 0.999].map(|v| Complex::new(v, 0.0)));
        let want = sorted(want);
        assert_eq!(got.len(), 10);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).norm() < 1e-12, "{g} against {w}");
        }
        assert!((spectral_radius(&similar(&d)) - 1.2).abs() < 1e-12);
    }

    #[test]
    fn a_badly_scaled_companion_matrix_gives_its_polynomial_s_roots() {
        // (z − 0.5)(z − 0.99)(z + 0.8)(z² − 1.6z + 0.89), rows and columns scaled by 10^±4 as a
        // loop's states in SI would be: balancing undoes the scaling.
        let roots = [
            Complex::new(0.5, 0.0),
            Complex::new(0.99, 0.0),
            Complex::new(-0.8, 0.0),
            Complex::new(0.8, 0.5),
            Complex::new(0.8, -0.5),
        ];
        let mut coeff = vec![Complex::new(1.0, 0.0)];
        for r in roots {
            let mut next = vec![Complex::new(0.0, 0.0); coeff.len() + 1];
            for (i, c) in coeff.iter().enumerate() {
                next[i] += c;
                next[i + 1] -= c * r;
            }
            coeff = next;
        }
        let n = roots.len();
        let mut a = DMatrix::zeros(n, n);
        for c in 0..n {
            a[(0, c)] = -coeff[c + 1].re;
        }
        for r in 1..n {
            a[(r, r - 1)] = 1.0;
        }
        let scale = [1e4, 1.0, 1e-4, 1e2, 1e-2];
        let scaled = DMatrix::from_fn(n, n, |r, c| a[(r, c)] * scale[r] / scale[c]);
        let got = sorted(eigenvalues(&scaled).unwrap());
        for (g, w) in got.iter().zip(&sorted(roots.to_vec())) {
            assert!((g - w).norm() < 1e-10, "{g} against {w}");
        }
    }

    #[test]
    fn a_matrix_that_is_not_finite_has_no_eigenvalues() {
        let mut a = DMatrix::identity(4, 4);
        a[(1, 2)] = f64::NAN;
        assert!(eigenvalues(&a).is_none());
        assert_eq!(spectral_radius(&a), f64::INFINITY);
    }

    #[test]
    fn the_smallest_matrices_and_a_triangular_one() {
        assert_eq!(
            eigenvalues(&DMatrix::from_element(1, 1, -0.7)).unwrap(),
            vec![Complex::new(-0.7, 0.0)]
        );
        let a = DMatrix::from_row_slice(2, 2, &[0.0, -1.0, 1.0, 0.0]);
        assert!((spectral_radius(&a) - 1.0).abs() < 1e-15);
        // An upper triangular (defective: a Jordan block at 0.6) matrix: its diagonal.
        let t = DMatrix::from_row_slice(3, 3, &[0.6, 1.0, 5.0, 0.0, 0.6, 2.0, 0.0, 0.0, -0.2]);
        let got = sorted(eigenvalues(&t).unwrap());
        assert!((got[0].re + 0.2).abs() < 1e-12 && (got[2].re - 0.6).abs() < 1e-7);
    }
}
