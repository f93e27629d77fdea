//! Prescribed performance: the performance function rho(t) (Definition 1), the error
//! transform T / T⁻¹ (eq. 7, 9) and the attenuation r (eq. 14).
//!
//! Everything here is pure arithmetic, safe to call from the 1 kHz loop.

use serde::{Deserialize, Serialize};

/// rho(t) = (rho0 − rho_inf) e^{−λt} + rho_inf (Definition 1). Dimensionless.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerformanceFunction {
    pub rho0: f64,
    pub rho_inf: f64,
    /// Decay rate λ (1/s).
    pub lambda_per_s: f64,
}

impl PerformanceFunction {
    /// The paper's Section 4 values: rho(0) = 0.95, rho(∞) = 0.03, λ = 0.3.
    pub const PAPER: Self = Self { rho0: 0.95, rho_inf: 0.03, lambda_per_s: 0.3 };

    /// Definition 1 requires 0 < rho_inf < rho0 < 1 and λ > 0.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.rho_inf > 0.0 && self.rho_inf < self.rho0 && self.rho0 < 1.0;
        if !ok || !self.rho0.is_finite() {
            return Err(format!(
                "need 0 < rho_inf < rho0 < 1 (Definition 1), got rho0 = {}, rho_inf = {}",
                self.rho0, self.rho_inf
            ));
        }
        if !(self.lambda_per_s > 0.0 && self.lambda_per_s.is_finite()) {
            return Err(format!("lambda_per_s must be positive, got {}", self.lambda_per_s));
        }
        Ok(())
    }

    /// rho(t).
    #[inline]
    pub fn rho(&self, t_s: f64) -> f64 {
        (self.rho0 - self.rho_inf) * (-self.lambda_per_s * t_s).exp() + self.rho_inf
    }

    /// d rho / dt (1/s).
    #[inline]
    pub fn rho_dot(&self, t_s: f64) -> f64 {
        self.rho_and_rate(t_s).1
    }

    /// (rho(t), d rho/dt) from one exponential: what the controller needs each sample.
    #[inline]
    pub fn rho_and_rate(&self, t_s: f64) -> (f64, f64) {
        let decay = (self.rho0 - self.rho_inf) * (-self.lambda_per_s * t_s).exp();
        (decay + self.rho_inf, -self.lambda_per_s * decay)
    }
}

/// Error bounds e_min < 0 < e_max of eq. (5) (m). The envelope on e is rho(t)·[e_min, e_max].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorBounds {
    pub e_min_m: f64,
    pub e_max_m: f64,
}

/// Fraction of (e_max − e_min) kept between a clamped e/rho and a bound, so that z1 and r stay
/// finite (|z1| ≤ about 14, r ≤ about 10⁶/rho) when the error reaches its envelope.
pub const ENVELOPE_CLAMP_FRACTION: f64 = 1.0e-6;

/// The transformed error and the attenuation of one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Transformed {
    /// z1 = T⁻¹(e/rho) (eq. 7).
    pub z1: f64,
    /// r = ∂T⁻¹/∂(e/rho) · 1/rho (eq. 14), in 1/m.
    pub r_per_m: f64,
    /// e/rho reached (or passed) a bound and was clamped: an envelope violation.
    pub violated: bool,
}

impl ErrorBounds {
    /// The paper's bounds: e_min = x1min − ydmax = −100 mm, e_max = x1max − ydmin = 100 mm (eq. 5).
    pub const PAPER: Self = Self { e_min_m: -0.1, e_max_m: 0.1 };

    pub fn validate(&self) -> Result<(), String> {
        if !(self.e_min_m < 0.0
            && self.e_max_m > 0.0
            && self.e_max_m.is_finite()
            && self.e_min_m.is_finite())
        {
            return Err(format!(
                "need e_min_m < 0 < e_max_m (eq. 5), got e_min_m = {}, e_max_m = {}",
                self.e_min_m, self.e_max_m
            ));
        }
        Ok(())
    }

    /// T(z1) = e_min e_max (e^{z1} − 1)/(e_min e^{z1} − e_max) (eq. 9), evaluated without
    /// overflow for large |z1| and without cancellation near z1 = 0.
    pub fn t(&self, z1: f64) -> f64 {
        let (lo, hi) = (self.e_min_m, self.e_max_m);
        if z1 <= 0.0 {
            lo * hi * z1.exp_m1() / (lo * z1.exp() - hi)
        } else {
            // Divide numerator and denominator by e^{z1}.
            let em = (-z1).exp();
            lo * hi * (-(-z1).exp_m1()) / (lo - hi * em)
        }
    }

    /// T⁻¹(ξ) = ln(e_max (e_min − ξ) / (e_min (e_max − ξ))) (eq. 7) for ξ strictly inside
    /// (e_min, e_max), written as ln(1 − ξ/e_min) − ln(1 − ξ/e_max) so that it is exact near 0.
    #[inline]
    pub fn t_inv(&self, xi: f64) -> f64 {
        (-xi / self.e_min_m).ln_1p() - (-xi / self.e_max_m).ln_1p()
    }

    /// z1 and r for the error e (m) at rho; clamps e/rho just inside the bounds (and flags it).
    pub fn transform(&self, e_m: f64, rho: f64) -> Transformed {
        let (lo, hi) = (self.e_min_m, self.e_max_m);
        let margin = ENVELOPE_CLAMP_FRACTION * (hi - lo);
        let raw = e_m / rho;
        // NaN compares false: treat it as a violation at the upper bound rather than propagate.
        let inside = raw > lo + margin && raw < hi - margin;
        let xi = if inside {
            raw
        } else if raw <= lo + margin {
            lo + margin
        } else {
            hi - margin
        };
        Transformed {
            z1: self.t_inv(xi),
            r_per_m: (hi - lo) / ((hi - xi) * (xi - lo) * rho),
            violated: !inside,
        }
    }

    /// The lower bound of eq. (14): r ≥ 4/(e_max − e_min)/rho ≥ 4/(e_max − e_min).
    pub fn r_lower_bound(&self) -> f64 {
        4.0 / (self.e_max_m - self.e_min_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const B: ErrorBounds = ErrorBounds::PAPER;

    #[test]
    fn rho_meets_definition_1() {
        let f = PerformanceFunction::PAPER;
        f.validate().unwrap();
        assert!((f.rho(0.0) - 0.95).abs() < 1e-15);
        assert!((f.rho(1e3) - 0.03).abs() < 1e-15);
        let mut last = f.rho(0.0);
        for k in 1..2000 {
            let r = f.rho(k as f64 * 0.01);
            assert!(r < last && r > f.rho_inf);
            last = r;
        }
        // rho_dot is the derivative of rho.
        let (t, h) = (2.0, 1e-6);
        let fd = (f.rho(t + h) - f.rho(t - h)) / (2.0 * h);
        assert!((fd - f.rho_dot(t)).abs() < 1e-9);
        assert!(PerformanceFunction { rho0: 1.2, ..f }.validate().is_err());
        assert!(PerformanceFunction { rho_inf: 0.0, ..f }.validate().is_err());
    }

    #[test]
    fn t_has_theorem_1_limits() {
        assert_eq!(B.t(0.0), 0.0);
        assert!((B.t(800.0) - B.e_max_m).abs() < 1e-15);
        assert!((B.t(-800.0) - B.e_min_m).abs() < 1e-15);
        assert!(B.t(1e308).is_finite() && B.t(-1e308).is_finite());
    }

    #[test]
    fn t_inv_is_exact_near_zero() {
        // For small ξ, T⁻¹(ξ) ≈ ξ (1/|e_min| + 1/e_max); relative error must stay at round-off.
        let slope = 1.0 / -B.e_min_m + 1.0 / B.e_max_m;
        for xi in [1e-15, 1e-12, 1e-9, -1e-9] {
            let z = B.t_inv(xi);
            assert!(((z / (xi * slope)) - 1.0).abs() < 1e-6, "xi {xi}: z {z}");
        }
    }

    #[test]
    fn transform_clamps_and_flags_violations() {
        for e in [0.2, -0.2, 1e9, f64::INFINITY, f64::NAN] {
            let tr = B.transform(e, 0.5);
            assert!(tr.violated, "e = {e}");
            assert!(tr.z1.is_finite() && tr.r_per_m.is_finite() && tr.r_per_m > 0.0);
        }
        let tr = B.transform(0.001, 0.5);
        assert!(!tr.violated);
    }

    proptest! {
        #[test]
        fn round_trip(xi in -0.0999f64..0.0999) {
            let back = B.t(B.t_inv(xi));
            prop_assert!((back - xi).abs() <= 1e-15 + 1e-12 * xi.abs(), "xi {} back {}", xi, back);
        }

        #[test]
        fn t_is_monotonic_and_bounded(a in -30.0f64..30.0, d in 1e-6f64..5.0) {
            let (ta, tb) = (B.t(a), B.t(a + d));
            prop_assert!(tb > ta);
            prop_assert!(ta > B.e_min_m && tb < B.e_max_m);
        }

        #[test]
        fn asymmetric_bounds_round_trip(lo in -1.0f64..-1e-3, hi in 1e-3f64..1.0, w in 0.001f64..0.999) {
            let b = ErrorBounds { e_min_m: lo, e_max_m: hi };
            let xi = lo + w * (hi - lo);
            prop_assert!((b.t(b.t_inv(xi)) - xi).abs() < 1e-12 * (hi - lo));
        }

        #[test]
        fn r_respects_eq_14_bound(e in -1.0f64..1.0, rho in 0.01f64..0.99) {
            let tr = B.transform(e, rho);
            prop_assert!(tr.r_per_m >= B.r_lower_bound() / rho * (1.0 - 1e-12));
            prop_assert!(tr.r_per_m >= B.r_lower_bound());
        }

        #[test]
        fn r_is_the_derivative_of_z1(e in -0.02f64..0.02, rho in 0.3f64..0.9) {
            let h = 1e-7;
            let fd = (B.transform(e + h, rho).z1 - B.transform(e - h, rho).z1) / (2.0 * h);
            let r = B.transform(e, rho).r_per_m;
            prop_assert!((fd - r).abs() < 1e-5 * r, "fd {} r {}", fd, r);
        }
    }
}
