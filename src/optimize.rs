//! Derivative-free minimisation for the small fits of identification (a handful of parameters,
//! a cost that is cheap, smooth and has no analytic gradient): argmin's Nelder–Mead, behind a
//! closure over a fixed-size parameter array. Deterministic; it allocates (never on the RT
//! thread).

use argmin::core::{CostFunction, Error, Executor, State};
use argmin::solver::neldermead::NelderMead;

/// A closure over `[f64; N]` as argmin's cost function over `Vec<f64>`.
struct Cost<F, const N: usize>(F);

impl<F: Fn(&[f64; N]) -> f64, const N: usize> CostFunction for Cost<F, N> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, p: &Vec<f64>) -> Result<f64, Error> {
        Ok((self.0)(&array(p)))
    }
}

fn array<const N: usize>(p: &[f64]) -> [f64; N] {
    p.try_into().expect("argmin keeps the parameter's length")
}

/// The minimum of `f` found from `x0` with an initial simplex of `x0` and `x0 + step_i e_i`:
/// (argument, value). Stops after `max_iters` iterations (one to N + 2 evaluations each) or
/// when the standard deviation of the simplex's values falls below `sd_tol`.
pub fn nelder_mead<const N: usize>(
    f: impl Fn(&[f64; N]) -> f64,
    x0: [f64; N],
    step: [f64; N],
    sd_tol: f64,
    max_iters: u64,
) -> ([f64; N], f64) {
    let simplex: Vec<Vec<f64>> = std::iter::once(x0.to_vec())
        .chain((0..N).map(|i| {
            let mut p = x0.to_vec();
            p[i] += step[i];
            p
        }))
        .collect();
    let solver = NelderMead::new(simplex).with_sd_tolerance(sd_tol.max(0.0)).expect("tol ≥ 0");
    let result = Executor::new(Cost::<_, N>(f), solver)
        .configure(|s| s.max_iters(max_iters))
        .run()
        .expect("the cost function never fails");
    let state = result.state();
    let best = state.get_best_param().expect("Nelder–Mead evaluates its simplex");
    (array(best), state.get_best_cost())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rosenbrocks_valley_is_followed_to_its_minimum() {
        let f = |x: &[f64; 2]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let (x, v) = nelder_mead(f, [-1.2, 1.0], [0.5, 0.5], 1e-14, 5000);
        assert!((x[0] - 1.0).abs() < 1e-4 && (x[1] - 1.0).abs() < 1e-4, "{x:?}");
        assert!(v < 1e-8, "{v}");
    }

    #[test]
    fn a_four_parameter_quadratic_is_solved_and_the_budget_is_kept() {
        let t = [3.0, -2.0, 0.5, 7.0];
        let f = |x: &[f64; 4]| {
            x.iter().zip(&t).enumerate().map(|(i, (a, b))| (i + 1) as f64 * (a - b).powi(2)).sum()
        };
        let (x, _) = nelder_mead(f, [0.0; 4], [1.0; 4], 1e-16, 4000);
        for (a, b) in x.iter().zip(&t) {
            assert!((a - b).abs() < 1e-5, "{x:?}");
        }
        // A budget of 5 iterations stops early, short of the minimum.
        let (x, _) = nelder_mead(f, [0.0; 4], [1.0; 4], 1e-16, 5);
        assert!((x[3] - 7.0).abs() > 1.0, "{x:?}");
    }
}
