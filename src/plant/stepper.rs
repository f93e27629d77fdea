//! Error-controlled integration of a small ODE system that is stiff only at times: explicit
//! Dormand–Prince 5(4) steps where the system's fastest rate allows them, L-stable Rosenbrock 4(3)
//! steps where it does not (the orifice near a closed pressure drop, the relief valves, the end
//! stops, the cavitation knee, a fast spool). Both control their local error against the same
//! absolute tolerance, so accuracy does not depend on which one runs; the switch only buys speed
//! (docs/control.md, "Plant integration", has the measurements).
//!
//! No allocation: every array lives on the stack.

use super::{explicit, rosenbrock};

/// Time derivative, Jacobian and projection of an N-state system y' = f(t, y).
pub trait System<const N: usize> {
    /// f(t, y), and ∂f/∂y into `jac` when given.
    fn eval(&self, t_s: f64, y: &[f64; N], f: &mut [f64; N], jac: Option<&mut [[f64; N]; N]>);
    /// ∂f/∂t at (t, y) (non-autonomous inputs such as the load force).
    fn dfdt(&self, t_s: f64, y: &[f64; N]) -> [f64; N];
    /// Put an accepted state back into the physical domain (bounds the model keeps exactly).
    /// Returns whether it changed anything.
    fn project(&self, y: &mut [f64; N]) -> bool;
    /// An upper estimate of the largest eigenvalue magnitude of ∂f/∂y (s⁻¹).
    fn stiffness(&self, jac: &[[f64; N]; N]) -> f64;
    /// A value whose sign change marks a kink of f (a valve land taking over from another):
    /// steps are ended just past it, as an error estimate does not see a kink inside a step.
    fn switch(&self, _y: &[f64; N]) -> f64 {
        1.0
    }
}

/// Counters of the integration, for tests and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Accepted explicit and implicit steps.
    pub explicit: u64,
    pub implicit: u64,
    pub rejected: u64,
    /// Steps taken at the smallest allowed step although the error test failed.
    pub forced: u64,
    /// Steps shortened to end just past a kink (`System::switch`).
    pub kinks: u64,
}

impl Stats {
    pub fn accepted(&self) -> u64 {
        self.explicit + self.implicit
    }
}

/// Smallest sub-step (s): below it a step is accepted whatever its error estimate, so that an
/// unforeseen discontinuity can never stall the loop.
pub const MIN_STEP_S: f64 = 1e-9;

/// h·|λ|max up to which an explicit step is taken (Dormand–Prince's stability region reaches
/// about 3.3 on the negative real axis, where this plant's fast eigenvalues lie).
pub const EXPLICIT_STABILITY: f64 = 3.0;

/// Below this stability-limited explicit step (s) the Rosenbrock step is cheaper.
pub const EXPLICIT_MIN_STEP_S: f64 = 50e-6;

/// Step sizes carried from one call of [`integrate`] to the next.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepMemory {
    /// The first step of a call (s): what the first step of the last call proposed. A call
    /// starts after a jump of the held input (the sampled command), so its first step meets the
    /// same transient as the last call's first step, not the smooth end of the last call.
    pub first_s: f64,
}

impl StepMemory {
    pub fn new(h_s: f64) -> Self {
        Self { first_s: h_s }
    }
}

/// Shortenings of one step to a kink before it is taken as it is.
const KINK_TRIES: u32 = 8;

/// The step-size factor 0.9·err^(−1/4) within [0.2, 5]. A quarter is the Rosenbrock step's
/// exponent (local order 4) and a conservative one for the explicit step's 5: the exponent only
/// sets how fast the step adapts, not the accuracy, and `powf` would cost as much as a step.
#[inline]
fn controller_factor(err: f64) -> f64 {
    if err <= 1.1e-3 {
        return 5.0;
    }
    (0.9 / err.sqrt().sqrt()).clamp(0.2, 5.0)
}

/// Integrate from t0 to t1 with error control (|local error_i| ≤ atol_i), never with a step
/// over `max_s`. The last step is shortened to land on t1 exactly (or stretched by up to 1 % to
/// reach it); steps shorter than `MIN_STEP_S` are accepted whatever their error.
#[allow(clippy::too_many_arguments)]
pub fn integrate<const N: usize, S: System<N>>(
    sys: &S,
    y: &mut [f64; N],
    t0: f64,
    t1: f64,
    mem: &mut StepMemory,
    max_s: f64,
    atol: &[f64; N],
    stats: &mut Stats,
) {
    let inv_atol = atol.map(|a| 1.0 / a);
    let mut t = t0;
    let mut h = mem.first_s.min(max_s);
    let mut first = true;
    // A step shortened to end at a kink: it says nothing about the step the dynamics allow.
    let mut to_kink: Option<f64> = None;
    let mut kink_tries = 0u32;
    let (mut f, mut jac, mut jac1) = ([0.0; N], [[0.0; N]; N], [[0.0; N]; N]);
    sys.eval(t, y, &mut f, Some(&mut jac));
    while t1 - t > 1e-15 * t1.abs().max(1.0) {
        let stable_explicit = EXPLICIT_STABILITY / sys.stiffness(&jac);
        let explicit = stable_explicit >= EXPLICIT_MIN_STEP_S;
        let cap = if explicit { h.min(stable_explicit) } else { h };
        let remaining = t1 - t;
        let cap = to_kink.take().map_or(cap, |k| k.min(cap));
        let last = cap >= 0.99 * remaining;
        let step = if last { remaining } else { cap };
        // f and ∂f/∂y at the end of an explicit step come with it.
        let mut f1 = None;
        let tried = if explicit {
            let (y1, f_end, err) = explicit::try_step(sys, t, y, &f, step, &inv_atol, &mut jac1);
            f1 = Some(f_end);
            Some((y1, err))
        } else {
            rosenbrock::try_step(sys, t, y, &f, &jac, step, &inv_atol)
        };
        if let Some((y1, err)) = tried {
            let (s0, s1) = (sys.switch(y), sys.switch(&y1));
            // At most KINK_TRIES shortenings per crossing: when the switch is curved, the linear
            // estimate of the crossing can fall short every time, and the step would shrink by
            // a thousandth per try for ever (seen with a lagging valve, 2026-12-17).
            if err <= 1.0 && s0 * s1 < 0.0 && step > 1e3 * MIN_STEP_S && kink_tries < KINK_TRIES {
                kink_tries += 1;
                // End this step just past the crossing (linear in the switch value): one more
                // step, and the kink lies on a step boundary.
                let theta = s0 / (s0 - s1);
                if theta < 0.999 {
                    to_kink = Some(step * (theta + 1e-3).min(1.0));
                    stats.kinks += 1;
                    continue;
                }
            }
        }
        match tried {
            Some((y1, err)) if err <= 1.0 || step <= MIN_STEP_S => {
                if explicit {
                    stats.explicit += 1;
                } else {
                    stats.implicit += 1;
                }
                if err > 1.0 {
                    stats.forced += 1;
                }
                *y = y1;
                kink_tries = 0;
                let moved = sys.project(y);
                t = if last { t1 } else { t + step };
                let proposed = (step * controller_factor(err)).clamp(MIN_STEP_S, max_s);
                if first {
                    mem.first_s = proposed;
                    first = false;
                }
                // A shortened last step says nothing about the step the dynamics allow.
                if !(last && proposed > h) {
                    h = proposed;
                }
                if t < t1 {
                    match f1 {
                        Some(f_end) if !moved => {
                            f = f_end;
                            jac = jac1;
                        }
                        _ => sys.eval(t, y, &mut f, Some(&mut jac)),
                    }
                }
            }
            Some((_, err)) => {
                stats.rejected += 1;
                h = (step * controller_factor(err).min(0.9)).max(MIN_STEP_S);
            }
            None => {
                stats.rejected += 1;
                h = (0.25 * step).max(MIN_STEP_S);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear test system y' = A y + (0, sin ωt).
    struct Linear {
        a: [[f64; 2]; 2],
        omega: f64,
    }

    impl System<2> for Linear {
        fn eval(&self, t: f64, y: &[f64; 2], f: &mut [f64; 2], jac: Option<&mut [[f64; 2]; 2]>) {
            for (fi, row) in f.iter_mut().zip(&self.a) {
                *fi = row[0] * y[0] + row[1] * y[1];
            }
            f[1] += (self.omega * t).sin();
            if let Some(j) = jac {
                *j = self.a;
            }
        }
        fn dfdt(&self, t: f64, _y: &[f64; 2]) -> [f64; 2] {
            [0.0, self.omega * (self.omega * t).cos()]
        }
        fn project(&self, _y: &mut [f64; 2]) -> bool {
            false
        }
        fn stiffness(&self, jac: &[[f64; 2]; 2]) -> f64 {
            jac.iter().map(|r| r[0].abs() + r[1].abs()).fold(0.0, f64::max)
        }
    }

    /// n fixed steps of one method (huge tolerance: every step is accepted).
    fn fixed_steps(sys: &Linear, y0: [f64; 2], t_end: f64, n: usize) -> ([f64; 2], Stats) {
        let mut y = y0;
        let h = t_end / n as f64;
        let mut stats = Stats::default();
        for k in 0..n {
            let mut mem = StepMemory::new(h);
            let (a, b) = (k as f64 * h, (k + 1) as f64 * h);
            integrate(sys, &mut y, a, b, &mut mem, h, &[1e30; 2], &mut stats);
        }
        (y, stats)
    }

    fn order_of(sys: &Linear, explicit: bool) {
        let (reference, _) = fixed_steps(sys, [1.0, 0.0], 1.0, 40_000);
        let err = |n| {
            let (y, s) = fixed_steps(sys, [1.0, 0.0], 1.0, n);
            assert_eq!(s.explicit > 0, explicit, "{s:?}");
            assert_eq!(s.implicit > 0, !explicit, "{s:?}");
            (y[0] - reference[0]).abs() + (y[1] - reference[1]).abs()
        };
        let (e1, e2, e3) = (err(40), err(80), err(160));
        let (lo, hi) = if explicit { (26.0, 40.0) } else { (12.0, 20.0) };
        for ratio in [e1 / e2, e2 / e3] {
            assert!((lo..hi).contains(&ratio), "ratio {ratio} ({e1} {e2} {e3})");
        }
    }

    #[test]
    fn the_explicit_step_is_fifth_order() {
        order_of(&Linear { a: [[-1.0, 2.0], [-2.0, -1.0]], omega: 3.0 }, true);
    }

    #[test]
    fn the_rosenbrock_step_is_fourth_order() {
        // Stiff enough (|λ| ≈ 10⁵ s⁻¹) that the explicit step would need < 50 µs.
        order_of(&Linear { a: [[-1.0e5, 2.0], [-2.0, -1.0]], omega: 3.0 }, false);
    }

    #[test]
    fn l_stable_far_beyond_the_explicit_limit() {
        // Eigenvalue −10⁸ s⁻¹ stepped at 1 ms (h|λ| = 10⁵): the stiff mode is damped out at once,
        // the slow one followed, where any explicit method would explode.
        let sys = Linear { a: [[-1.0e8, 0.0], [1.0, -1.0]], omega: 0.0 };
        let (y, stats) = fixed_steps(&sys, [1.0, 0.0], 1.0, 1000);
        assert!(y[0].abs() < 1e-12, "stiff mode {}", y[0]);
        assert!(y[1].abs() < 1e-6, "slow mode {}", y[1]);
        assert_eq!(stats.implicit, 1000);
    }

    #[test]
    fn error_control_meets_its_tolerance_and_lands_on_the_end() {
        for a in [[[-2000.0, 1.0], [0.0, -3.0]], [[-2.0e5, 1.0], [0.0, -3.0]]] {
            let sys = Linear { a, omega: 50.0 };
            let (mut y, mut mem, mut stats) = ([1.0, 1.0], StepMemory::new(0.1), Stats::default());
            integrate(&sys, &mut y, 0.0, 0.3, &mut mem, 1.0, &[1e-10; 2], &mut stats);
            let (reference, _) = fixed_steps(&sys, [1.0, 1.0], 0.3, 300_000);
            // Per-step error ≤ tolerance; a few hundred steps accumulate it to well under 1e-8.
            assert!((y[0] - reference[0]).abs() < 1e-8, "{y:?} vs {reference:?}");
            assert!((y[1] - reference[1]).abs() < 1e-8, "{y:?} vs {reference:?}");
            assert!(stats.rejected < stats.accepted() && stats.forced == 0, "{stats:?}");
        }
    }
}
