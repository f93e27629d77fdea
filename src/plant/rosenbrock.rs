//! An L-stable Rosenbrock method of order 4 with an embedded order-3 error estimate and step-size
//! estimate, for small stiff systems with an analytic Jacobian (Hairer & Wanner, "Solving ODEs II",
//! Section IV.7, the L-stable coefficient set of their code ROS4).
//!
//! Why this method (docs/control.md, "Plant integration"): the two-chamber plant is stiff where it
//! matters — the orifice law near a closed pressure drop, the relief valves, the end stops, the
//! cavitation floor — with eigenvalues up to ~10⁷ s⁻¹, while the small signals need fourth-order
//! accuracy at sub-steps of a few hundred µs. A linearly implicit method needs one LU of the N×N
//! iteration matrix per step and no Newton iteration, so its cost is fixed and small (N ≤ 6).
//!
//! No allocation: every array lives on the stack.

use super::stepper::System;

// The L-stable ROS4 coefficients (Hairer & Wanner), in the form
//   (I/(hγ) − J) k_i = f(t + α_i h, y + Σ a_ij k_j) + Σ (c_ij/h) k_j + h γ_i ∂f/∂t,
//   y₁ = y + Σ m_i k_i,  error = Σ e_i k_i.
// Stage 4 reuses the function value of stage 3.
const GAMMA: f64 = 0.572_82;
const A21: f64 = 2.0;
const A31: f64 = 1.867_943_637_803_922;
const A32: f64 = 0.234_444_971_139_915_6;
const C21: f64 = -7.137_615_036_412_31;
const C31: f64 = 2.580_708_087_951_457;
const C32: f64 = 0.651_595_007_644_797_5;
const C41: f64 = -2.137_148_994_382_534;
const C42: f64 = -0.321_466_969_123_762_6;
const C43: f64 = -0.694_974_250_178_177_9;
const M: [f64; 4] =
    [2.255_570_073_418_735, 0.287_049_326_218_679_2, 0.435_317_943_184_018, 1.093_502_252_409_163];
const E: [f64; 4] = [
    -0.281_543_193_214_115_5,
    -0.072_761_991_249_389_2,
    -0.108_219_620_149_531_1,
    -1.093_502_252_409_163,
];
const ALPHA2: f64 = 1.145_64;
const ALPHA3: f64 = 0.655_216_863_815_59;
const GAMMAS: [f64; 4] =
    [0.572_82, -1.769_193_891_319_233, 0.759_263_343_792_048_2, -0.104_902_108_710_045];

/// LU factorisation in place, the diagonal holding the pivots' reciprocals so that solving needs
/// no division. Without pivoting: I/(hγ) − J of this plant has a diagonal ≥ 1/(hγ) and couplings
/// of opposite signs (mechanics ↔ pressures), which only grow the later pivots; a pivot below
/// 10⁻⁶ of 1/(hγ) says otherwise, and the caller then halves the step. (Partial pivoting's row
/// swaps on unknown indices cost three times the whole factorisation here.)
// Index loops: the textbook form of the factorisation and the substitutions.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn lu<const N: usize>(a: &mut [[f64; N]; N], scale: f64) -> bool {
    for k in 0..N {
        let p = a[k][k];
        if p.abs() <= 1e-6 * scale || !p.is_finite() {
            return false;
        }
        let inv = 1.0 / p;
        a[k][k] = inv;
        for i in k + 1..N {
            let l = a[i][k] * inv;
            a[i][k] = l;
            for j in k + 1..N {
                a[i][j] -= l * a[k][j];
            }
        }
    }
    true
}

/// Solve LU x = b in place (b becomes x).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn solve<const N: usize>(a: &[[f64; N]; N], b: &mut [f64; N]) {
    for i in 1..N {
        let mut s = b[i];
        for j in 0..i {
            s -= a[i][j] * b[j];
        }
        b[i] = s;
    }
    for i in (0..N).rev() {
        let mut s = b[i];
        for j in i + 1..N {
            s -= a[i][j] * b[j];
        }
        b[i] = s * a[i][i];
    }
}

/// y + Σ w_j k_j.
#[inline(always)]
fn combine<const N: usize>(y: &[f64; N], terms: &[(f64, &[f64; N])]) -> [f64; N] {
    let mut out = *y;
    for (w, k) in terms {
        for i in 0..N {
            out[i] += w * k[i];
        }
    }
    out
}

/// One Rosenbrock step of size h from (t, y), with f(t, y) and ∂f/∂y given: the new state and
/// the scaled error norm (≤ 1: acceptable), or None when the iteration matrix is singular.
#[inline(always)]
pub fn try_step<const N: usize, S: System<N>>(
    sys: &S,
    t: f64,
    y: &[f64; N],
    f0: &[f64; N],
    jac: &[[f64; N]; N],
    h: f64,
    inv_atol: &[f64; N],
) -> Option<([f64; N], f64)> {
    let dfdt = sys.dfdt(t, y);
    // G = I/(hγ) − J.
    let d = 1.0 / (h * GAMMA);
    let mut g = *jac;
    for (i, row) in g.iter_mut().enumerate() {
        for v in row.iter_mut() {
            *v = -*v;
        }
        row[i] += d;
    }
    if !lu(&mut g, d) {
        return None;
    }
    let inv_h = 1.0 / h;
    let rhs = |f: &[f64; N], gamma_i: f64, terms: &[(f64, &[f64; N])]| {
        let mut r = *f;
        let hg = h * gamma_i;
        for i in 0..N {
            r[i] += hg * dfdt[i];
        }
        for (c, k) in terms {
            let w = c * inv_h;
            for i in 0..N {
                r[i] += w * k[i];
            }
        }
        r
    };
    let mut f = [0.0; N];
    let mut k1 = rhs(f0, GAMMAS[0], &[]);
    solve(&g, &mut k1);
    sys.eval(t + ALPHA2 * h, &combine(y, &[(A21, &k1)]), &mut f, None);
    let mut k2 = rhs(&f, GAMMAS[1], &[(C21, &k1)]);
    solve(&g, &mut k2);
    sys.eval(t + ALPHA3 * h, &combine(y, &[(A31, &k1), (A32, &k2)]), &mut f, None);
    let mut k3 = rhs(&f, GAMMAS[2], &[(C31, &k1), (C32, &k2)]);
    solve(&g, &mut k3);
    let mut k4 = rhs(&f, GAMMAS[3], &[(C41, &k1), (C42, &k2), (C43, &k3)]);
    solve(&g, &mut k4);
    let mut y1 = *y;
    let mut err = 0.0f64;
    for i in 0..N {
        y1[i] += M[0] * k1[i] + M[1] * k2[i] + M[2] * k3[i] + M[3] * k4[i];
        let e = E[0] * k1[i] + E[1] * k2[i] + E[2] * k3[i] + E[3] * k4[i];
        err = err.max(e.abs() * inv_atol[i]);
    }
    if !err.is_finite() {
        return None;
    }
    Some((y1, err))
}
