//! Servo-valve lead: the valve's own sampled poles cancelled and replaced by faster ones.
//!
//! A valve slower than the loop wants arrives late at the hydraulic resonance, and the design's
//! box margin then holds the gains down (docs/control.md, "Valve lead"). Between the law and
//! the valve this filter divides the command by the valve's second-order lag and multiplies it
//! by one `factor` times faster, both sampled exactly for the held command:
//!
//! ```text
//! F(z) = k · (1 + a1 z⁻¹ + a2 z⁻²) / (1 + c1 z⁻¹ + c2 z⁻²),   k = (1 + c1 + c2) / (1 + a1 + a2)
//! ```
//!
//! with z² + a1 z + a2 the valve's poles e^{sT} and z² + c1 z + c2 those of the faster lag. The
//! spool then follows the faster lag with the valve's own sampling zero left in place (an exact
//! inverse would put a pole near z = −1 and ring at the Nyquist rate). Unit DC gain; at the
//! Nyquist rate it amplifies by F(−1) (about 8 for a 92 Hz valve at 1 kHz and factor 3).
//!
//! A stable linear filter: its state stays bounded whatever the valve's rail does with its
//! output, so it needs no anti-windup of its own.

/// The faster lag's damping: the valve's own would keep a lightly damped valve's overshoot.
const FAST_DAMPING: f64 = 0.7;

/// The second-order lag ω²/(s² + 2ζωs + ω²) sampled with a held input: z² + a1 z + a2.
fn sampled_poles(omega_rad_s: f64, zeta: f64, dt_s: f64) -> (f64, f64) {
    let decay = (-zeta * omega_rad_s * dt_s).exp();
    let d = zeta * zeta - 1.0;
    let turn = if d < 0.0 {
        ((-d).sqrt() * omega_rad_s * dt_s).cos()
    } else {
        (d.sqrt() * omega_rad_s * dt_s).cosh()
    };
    (-2.0 * decay * turn, decay * decay)
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValveLead {
    k: f64,
    a: [f64; 2],
    c: [f64; 2],
    /// The last two inputs and outputs (V).
    x: [f64; 2],
    y: [f64; 2],
}

impl ValveLead {
    /// The lead for a valve of `valve_hz` and damping `valve_damping` sampled every `dt_s`,
    /// making it `factor` times faster. `None` for factor ≤ 1 (no lead).
    pub fn new(valve_hz: f64, valve_damping: f64, factor: f64, dt_s: f64) -> Option<Self> {
        if !(factor > 1.0 && valve_hz > 0.0 && dt_s > 0.0) {
            return None;
        }
        let w = std::f64::consts::TAU * valve_hz;
        let (a1, a2) = sampled_poles(w, valve_damping, dt_s);
        let (c1, c2) = sampled_poles(factor * w, FAST_DAMPING, dt_s);
        Some(Self {
            k: (1.0 + c1 + c2) / (1.0 + a1 + a2),
            a: [a1, a2],
            c: [c1, c2],
            x: [0.0; 2],
            y: [0.0; 2],
        })
    }

    /// The command for the valve this sample, from the law's `u_v` (V).
    #[inline]
    pub fn step(&mut self, u_v: f64) -> f64 {
        let y = self.k * (u_v + self.a[0] * self.x[0] + self.a[1] * self.x[1])
            - self.c[0] * self.y[0]
            - self.c[1] * self.y[1];
        self.x = [u_v, self.x[0]];
        self.y = [y, self.y[0]];
        y
    }

    /// Start from a held command `u_v` (the filter's steady state for it).
    pub fn hold(&mut self, u_v: f64) {
        self.x = [u_v; 2];
        self.y = [u_v; 2];
    }

    /// Gain at the Nyquist rate, |F(−1)|: how much the lead amplifies sample-to-sample noise.
    pub fn nyquist_gain(&self) -> f64 {
        (self.k * (1.0 - self.a[0] + self.a[1]) / (1.0 - self.c[0] + self.c[1])).abs()
    }

    /// (b0, b1, b2; c1, c2) of F(z) = (b0 + b1 z⁻¹ + b2 z⁻²)/(1 + c1 z⁻¹ + c2 z⁻²), for the
    /// linearised loop (src/analysis.rs).
    pub fn coefficients(&self) -> ([f64; 3], [f64; 2]) {
        ([self.k, self.k * self.a[0], self.k * self.a[1]], self.c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One sample of the valve's lag with the command held: 1000 RK4 sub-steps, exact to far
    /// below the tests' tolerances. State [spool, spool velocity].
    fn valve_step(x: &mut [f64; 2], u: f64, w: f64, z: f64, dt: f64) {
        let n = 1000;
        let h = dt / n as f64;
        let f = |s: [f64; 2]| [s[1], w * w * (u - s[0]) - 2.0 * z * w * s[1]];
        for _ in 0..n {
            let k1 = f(*x);
            let k2 = f([x[0] + 0.5 * h * k1[0], x[1] + 0.5 * h * k1[1]]);
            let k3 = f([x[0] + 0.5 * h * k2[0], x[1] + 0.5 * h * k2[1]]);
            let k4 = f([x[0] + h * k3[0], x[1] + h * k3[1]]);
            for i in 0..2 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
    }

    /// Step response of a valve, with and without the lead, sample by sample.
    fn step_response(valve_hz: f64, zeta: f64, lead: Option<ValveLead>, dt: f64) -> Vec<f64> {
        let w = std::f64::consts::TAU * valve_hz;
        let mut x = [0.0; 2];
        let mut lead = lead;
        (0..60)
            .map(|_| {
                let u = lead.as_mut().map_or(1.0, |l| l.step(1.0));
                valve_step(&mut x, u, w, zeta, dt);
                x[0]
            })
            .collect()
    }

    #[test]
    fn the_spool_follows_a_lag_factor_times_faster() {
        let dt = 1e-3;
        let lead = ValveLead::new(92.0, 0.7, 3.0, dt).unwrap();
        let led = step_response(92.0, 0.7, Some(lead), dt);
        let fast = step_response(3.0 * 92.0, FAST_DAMPING, None, dt);
        let slow = step_response(92.0, 0.7, None, dt);
        // The fast valve's poles with the slow valve's sampling zero: its first sample differs
        // (0.51 against 0.63), from the second on it is the fast valve's response.
        for k in 0..60 {
            let tol = if k == 0 { 0.13 } else { 0.03 };
            assert!((led[k] - fast[k]).abs() < tol, "sample {k}: {} vs {}", led[k], fast[k]);
        }
        assert!((led[59] - 1.0).abs() < 1e-9, "unit DC gain: {}", led[59]);
        // 90 % reached: the led valve in 2 samples, the bare one takes 4.
        let rise = |r: &[f64]| r.iter().position(|&v| v >= 0.9).unwrap();
        assert!(rise(&led) <= 2 && rise(&slow) >= 4, "{} {}", rise(&led), rise(&slow));
    }

    #[test]
    fn no_lead_at_factor_one_and_overdamped_valves_work() {
        assert!(ValveLead::new(92.0, 0.7, 1.0, 1e-3).is_none());
        let dt = 5e-4;
        let lead = ValveLead::new(60.0, 1.3, 2.5, dt).unwrap();
        let led = step_response(60.0, 1.3, Some(lead), dt);
        let fast = step_response(150.0, FAST_DAMPING, None, dt);
        for k in 1..60 {
            assert!((led[k] - fast[k]).abs() < 0.03, "sample {k}: {} vs {}", led[k], fast[k]);
        }
    }

    #[test]
    fn a_held_command_is_a_steady_state() {
        let mut lead = ValveLead::new(120.0, 0.7, 3.0, 1e-3).unwrap();
        lead.hold(2.5);
        for _ in 0..5 {
            assert!((lead.step(2.5) - 2.5).abs() < 1e-12);
        }
        assert!(lead.nyquist_gain() > 3.0);
    }
}
