//! The explicit Dormand–Prince 5(4) step, for where the plant is not stiff: it costs six function
//! evaluations and no linear algebra, against three evaluations, a Jacobian, an LU and four
//! triangular solves for the Rosenbrock step (docs/control.md, "Plant integration").

use super::stepper::System;

const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const B1: f64 = 35.0 / 384.0;
const B3: f64 = 500.0 / 1113.0;
const B4: f64 = 125.0 / 192.0;
const B5: f64 = -2187.0 / 6784.0;
const B6: f64 = 11.0 / 84.0;
// Fifth- minus fourth-order weights: the error estimate.
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
const C: [f64; 5] = [1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0];

#[inline(always)]
fn stage<const N: usize>(y: &[f64; N], h: f64, terms: &[(f64, &[f64; N])]) -> [f64; N] {
    let mut out = *y;
    for (w, k) in terms {
        let hw = h * w;
        for i in 0..N {
            out[i] += hw * k[i];
        }
    }
    out
}

/// One Dormand–Prince step of size h from (t, y) with f(t, y) = `k1` given: the new state, its
/// derivative (the next step's `k1`, with the Jacobian there into `jac1`) and the scaled error
/// norm (≤ 1: acceptable).
#[inline(always)]
pub fn try_step<const N: usize, S: System<N>>(
    sys: &S,
    t: f64,
    y: &[f64; N],
    k1: &[f64; N],
    h: f64,
    inv_atol: &[f64; N],
    jac1: &mut [[f64; N]; N],
) -> ([f64; N], [f64; N], f64) {
    let (mut k2, mut k3, mut k4, mut k5, mut k6, mut k7) =
        ([0.0; N], [0.0; N], [0.0; N], [0.0; N], [0.0; N], [0.0; N]);
    sys.eval(t + C[0] * h, &stage(y, h, &[(A21, k1)]), &mut k2, None);
    sys.eval(t + C[1] * h, &stage(y, h, &[(A31, k1), (A32, &k2)]), &mut k3, None);
    sys.eval(t + C[2] * h, &stage(y, h, &[(A41, k1), (A42, &k2), (A43, &k3)]), &mut k4, None);
    sys.eval(
        t + C[3] * h,
        &stage(y, h, &[(A51, k1), (A52, &k2), (A53, &k3), (A54, &k4)]),
        &mut k5,
        None,
    );
    sys.eval(
        t + C[4] * h,
        &stage(y, h, &[(A61, k1), (A62, &k2), (A63, &k3), (A64, &k4), (A65, &k5)]),
        &mut k6,
        None,
    );
    let y1 = stage(y, h, &[(B1, k1), (B3, &k3), (B4, &k4), (B5, &k5), (B6, &k6)]);
    sys.eval(t + h, &y1, &mut k7, Some(jac1));
    let mut err = 0.0f64;
    for i in 0..N {
        let e = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]);
        err = err.max(e.abs() * inv_atol[i]);
    }
    (y1, k7, err)
}
