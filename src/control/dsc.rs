//! The first-order dynamic-surface filter τ α̇ + α = β, α(0) = β(0) (eq. 12), discretised
//! exactly for a zero-order-held input.

/// Dynamic-surface filter state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DscFilter {
    /// Time constant τ (s).
    pub tau_s: f64,
    /// Filter output α; `None` until the first sample sets α(0) = β(0).
    alpha: Option<f64>,
}

impl DscFilter {
    pub fn new(tau_s: f64) -> Self {
        Self { tau_s, alpha: None }
    }

    /// α for this sample (β itself on the first sample, eq. 12).
    #[inline]
    pub fn output(&self, beta: f64) -> f64 {
        self.alpha.unwrap_or(beta)
    }

    /// Advance one sample of dt with β held: α ← β + (α − β) e^{−dt/τ}. Exact for a ZOH input,
    /// so it stays stable and correct for any τ/dt, unlike a forward-Euler step.
    #[inline]
    pub fn advance(&mut self, beta: f64, dt_s: f64) {
        let a = self.output(beta);
        self.alpha = Some(beta + (a - beta) * (-dt_s / self.tau_s).exp());
    }

    pub fn reset(&mut self) {
        self.alpha = None;
    }

    /// Keep α within ±limit (anti-windup: the surface of a clamped virtual control).
    #[inline]
    pub fn clamp_state(&mut self, limit: f64) {
        if let Some(a) = self.alpha.as_mut() {
            *a = a.clamp(-limit, limit);
        }
    }

    /// The filter output α, if set (for a linearisation of the loop, src/analysis.rs).
    pub fn state(&self) -> Option<f64> {
        self.alpha
    }

    /// Set α (a linearisation's perturbed state, or an anti-windup back-calculation).
    pub fn set_state(&mut self, alpha: f64) {
        self.alpha = Some(alpha);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_beta() {
        let f = DscFilter::new(1e-3);
        assert_eq!(f.output(4.2), 4.2);
    }

    #[test]
    fn step_response_is_the_exact_exponential() {
        // One sample of 1 ms with τ = 1 ms reaches 1 − e⁻¹ of a unit step, for any split of dt.
        let mut f = DscFilter::new(1e-3);
        f.advance(0.0, 1e-3); // α(0) = 0
        f.advance(1.0, 1e-3);
        assert!((f.output(1.0) - (1.0 - (-1.0f64).exp())).abs() < 1e-15);
        let mut g = DscFilter::new(1e-3);
        g.advance(0.0, 1e-3);
        for _ in 0..10 {
            g.advance(1.0, 1e-4);
        }
        assert!((g.output(1.0) - f.output(1.0)).abs() < 1e-14);
    }

    #[test]
    fn stable_even_when_tau_is_below_the_sample_period() {
        let mut f = DscFilter::new(1e-5);
        f.advance(1.0, 1e-3);
        for _ in 0..100 {
            f.advance(0.0, 1e-3);
            assert!(f.output(0.0).abs() <= 1.0);
        }
        assert!(f.output(0.0).abs() < 1e-12);
    }
}
