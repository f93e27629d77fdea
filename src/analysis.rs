//! Stability of the *sampled* closed loop: plant (eq. 1, ZOH), one-sample measurement delay,
//! estimator and controller, linearised about a standstill at a frozen rho.
//!
//! The loop is nonlinear, but about a standstill every nonlinearity is smooth except sgn(u),
//! whose effect on ḡ3 vanishes with p_L → 0. A perturbation small enough to stay linear
//! (1 nm) therefore grows or decays like λ_max^k, where λ_max is the largest closed-loop
//! eigenvalue magnitude (the spectral radius). Measuring the decay of the free response is the
//! same number a Jacobian would give, without exposing every internal state.

use crate::control::{Controller, Demand, PpcDsc, PpcGains};
use crate::estimator::{Estimator, EstimatorTuning, SensorSample};
use crate::load::Load;
use crate::params::PlantParams;
use crate::plant::{Eq1Plant, State};
use crate::ppc::PerformanceFunction;

/// Spectral radius of the sampled PPC loop at a frozen rho (rho_dot = 0), estimated from the
/// envelope of the free response over samples 3000..3500 against 3500..4000 after a small
/// perturbation of every plant state (late enough that the slowest stable mode has not masked a
/// growing one started by round-off).
/// Below 1: stable; above 1: the loop diverges (in the real loop, until saturation).
pub fn spectral_radius(
    gains: PpcGains,
    truth: PlantParams,
    model: PlantParams,
    rho: f64,
    dt_s: f64,
) -> f64 {
    let g = PpcGains { rho: PerformanceFunction { rho0: rho, rho_inf: rho, ..gains.rho }, ..gains };
    let mut controller = PpcDsc::new(g, model);
    let mut estimator = Estimator::new(model, EstimatorTuning::default(), dt_s);
    // Eq. (1) with fixed-step RK4: a linear method on a linearised loop, so the decay of a 1 nm
    // perturbation is the same at every scale (an error-controlled step would not be).
    let mut plant = Eq1Plant::new(truth, Load::None, State::new(1e-9, 1e-7, 1.0));
    let demand = Demand::default();
    let mut last = plant.sensors();
    let mut peak = [0.0f64; 2];
    for k in 0..4000 {
        let now = plant.sensors();
        let m = estimator.estimate(&SensorSample {
            position_m: last.position_m,
            p_a_pa: last.p_a_pa,
            p_b_pa: last.p_b_pa,
        });
        let u = controller.step(&m, &demand, dt_s).u_v;
        estimator.applied(u);
        last = now;
        plant.step(u, dt_s);
        // Position and velocity scaled to comparable size (1 ms of motion).
        let size = plant.x[0].abs() + plant.x[1].abs() * dt_s;
        if !size.is_finite() {
            return f64::INFINITY;
        }
        if k >= 3000 {
            let w = (k - 3000) / 500;
            peak[w] = peak[w].max(size);
        }
    }
    if peak[1] == 0.0 {
        return 0.0;
    }
    // Window-to-window growth, per sample.
    ((peak[1] / peak[0]).ln() / 500.0).exp()
}

/// Gain margin of the sampled loop at a frozen rho: the largest factor κ by which k1, k2, k3
/// can all be multiplied before the spectral radius reaches 1 (bisection over 0.05..20).
pub fn gain_margin(
    gains: PpcGains,
    truth: PlantParams,
    model: PlantParams,
    rho: f64,
    dt_s: f64,
) -> f64 {
    let scaled = |kappa: f64| PpcGains {
        k1: gains.k1 * kappa,
        k2: gains.k2 * kappa,
        k3: gains.k3 * kappa,
        ..gains
    };
    let stable = |kappa: f64| spectral_radius(scaled(kappa), truth, model, rho, dt_s) < 0.9999;
    let (mut lo, mut hi) = (0.05f64, 20.0f64);
    if !stable(lo) {
        return 0.0;
    }
    if stable(hi) {
        return hi;
    }
    for _ in 0..12 {
        let mid = (lo * hi).sqrt();
        if stable(mid) {
            lo = mid
        } else {
            hi = mid
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Uncertainty;

    #[test]
    fn paper_gains_lose_stability_as_rho_shrinks_at_1khz() {
        // r ≈ 20/rho grows as rho(t) → rho_inf: stable at rho(0), unstable at rho_inf.
        let n = PlantParams::nominal();
        let start = spectral_radius(PpcGains::PAPER, n, n, 0.95, 1e-3);
        let end = spectral_radius(PpcGains::PAPER, n, n, 0.03, 1e-3);
        assert!(start < 1.0, "paper gains at rho(0): spectral radius {start}");
        assert!(end >= 0.9999, "paper gains at rho_inf: spectral radius {end}");
        assert!(gain_margin(PpcGains::PAPER, n, n, 0.03, 1e-3) < 1.0);
    }

    #[test]
    fn paper_gains_are_stable_when_sampled_fast() {
        // The same law at 10 kHz is stable: the instability is the sampling, not the law.
        let n = PlantParams::nominal();
        let r = spectral_radius(PpcGains::PAPER, n, n, 0.03, 1e-4);
        assert!(r < 1.0, "paper gains at 10 kHz, rho_inf: spectral radius {r}");
    }

    #[test]
    fn default_gains_are_stable_for_every_rho_and_both_plants() {
        let n = PlantParams::nominal();
        let u = n.with_uncertainty(&Uncertainty::paper());
        let g = PpcGains::default();
        for truth in [n, u] {
            for rho in [g.rho.rho0, 0.5, 0.2, 0.1, 0.05, g.rho.rho_inf] {
                let r = spectral_radius(g, truth, n, rho, 1e-3);
                assert!(r < 0.995, "rho {rho}: spectral radius {r}");
            }
            // At rho_inf, where r is largest, the gains can still grow by half before the
            // sampled loop goes unstable.
            let margin = gain_margin(g, truth, n, g.rho.rho_inf, 1e-3);
            assert!(margin > 1.5, "gain margin {margin}");
        }
    }
}
