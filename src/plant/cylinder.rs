//! The two-chamber valve-controlled cylinder: right-hand side and analytic Jacobian.
//!
//! States: x1 (m), x2 (m/s), p_A, p_B (Pa), and with a servo-valve lag the spool x_v (m) and its
//! velocity (m/s). Equations (docs/control.md, "The two-chamber plant"):
//!
//! ```text
//! m ẋ2  = A_p (p_A − p_B) − K x1 − b x2 − F_friction(x2) + F_stop(x1, x2) − F_L
//! ṗ_A   = β_c φ(p_A)/V_A · (Q_A − A_p x2 − C_tl (p_A − p_B) − Q_relief(p_A)),  V_A = V_0 + A_p x1
//! ṗ_B   = β_c φ(p_B)/V_B · (Q_B + A_p x2 + C_tl (p_A − p_B) − Q_relief(p_B)),  V_B = V_0 − A_p x1
//! ẍ_v   = ω_v² (K_sv u − x_v) − 2 ζ ω_v ẋ_v          (or x_v = K_sv u: the ideal valve)
//! ```
//!
//! Q_A, Q_B: the four lands of a critically lapped valve, each an orifice C_d w |x_v| √(2Δp/ρ),
//! x_v ≥ 0: supply → A and B → return; x_v < 0: supply → B and A → return. β_c = 2 β_e V_0/V_t
//! makes ṗ_L = ṗ_A − ṗ_B equal eq. (1) at mid-stroke with p_A + p_B = p_s + p_r.

use super::eq1::ORIFICE_LAMINAR_PA;
use crate::load::LoadSegment;
use crate::params::PlantParams;

/// Width of the cavitation knee (Pa): the oil's effective bulk modulus falls as
/// 1 − 0.999·exp(−(p − p_cav)/width) near the floor, so a pressure cannot be driven through it
/// (about 1 at 1 bar above the floor: no effect at working pressures).
pub const CAVITATION_WIDTH_PA: f64 = 2.0e4;
/// What is left of the bulk modulus at the cavitation floor.
const CAVITATION_PHI_MIN: f64 = 1.0e-3;
/// The chamber relief valves crack this fraction below `relief_pa` and pass their rated flow at
/// it: twice the valve's full-opening flow at that drop (the valve's flow plus the piston's).
pub const RELIEF_OVERRIDE: f64 = 0.02;
pub use crate::params::FRICTION_SMOOTHING_MPS;

/// d/dd of the regularised root d/√(|d| + δ) (the orifice law of eq. (1)'s plant), from d and
/// 1/√(|d| + δ): (|d|/2 + δ)/(|d| + δ)^{3/2}.
#[inline(always)]
fn root_slope(d: f64, inv: f64) -> f64 {
    (0.5 * d.abs() + ORIFICE_LAMINAR_PA) * inv * inv * inv
}

/// Constant groups of the two-chamber model, computed once per parameter set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cylinder {
    inv_m: f64,
    ap: f64,
    k: f64,
    b: f64,
    ctl: f64,
    /// C_d w / √ρ; a land passes kf·|x_v|·√(2Δp).
    kf: f64,
    ps: f64,
    pr: f64,
    ksv: f64,
    xv_max: f64,
    /// Chamber bulk modulus β_c = 2 β_e V_0 / V_t (Pa) and mid-stroke volume V_0 (m³).
    beta_c: f64,
    v0: f64,
    /// Smallest chamber volume used (m³), a guard far beyond any end-stop penetration.
    v_guard: f64,
    p_cav: f64,
    relief: f64,
    p_crack: f64,
    k_relief: f64,
    coulomb: f64,
    stribeck: f64,
    /// 1/v_s (s/m), 0 for no Stribeck term.
    inv_vs: f64,
    stop_k: f64,
    stop_c: f64,
    x_min: f64,
    x_max: f64,
    /// ω_v (rad/s) and ζ of the spool lag.
    valve: Option<(f64, f64)>,
}

/// The derivative of the four piston states, their Jacobian and its column for x_v.
#[derive(Clone, Copy, Debug, Default)]
pub struct Core {
    pub f: [f64; 4],
    pub jac: [[f64; 4]; 4],
    pub d_xv: [f64; 4],
}

impl Cylinder {
    pub fn of(p: &PlantParams) -> Self {
        let v0 = p.v0_m3();
        let relief = p.relief_or_supply_pa();
        let kf = p.cd * p.w_m / p.oil_density_kgpm3.sqrt();
        let p_crack = relief * (1.0 - RELIEF_OVERRIDE);
        let rated = 2.0 * kf * p.xv_max_m * (2.0 * (relief - p.pr_pa)).sqrt();
        Self {
            inv_m: 1.0 / p.m_kg,
            ap: p.ap_m2,
            k: p.k_npm,
            b: p.b_nspm,
            ctl: p.ctl_m3ps_pa,
            kf,
            ps: p.ps_pa,
            pr: p.pr_pa,
            ksv: p.ksv_mpv,
            xv_max: p.xv_max_m,
            beta_c: 2.0 * p.beta_e_pa * v0 / p.vt_m3,
            v0,
            v_guard: 0.1 * p.dead_volume_or_default_m3(),
            p_cav: p.cavitation_pa,
            relief,
            p_crack,
            k_relief: rated / (relief - p_crack),
            coulomb: p.coulomb_n,
            stribeck: p.stribeck_n,
            inv_vs: if p.stribeck_velocity_mps > 0.0 { 1.0 / p.stribeck_velocity_mps } else { 0.0 },
            stop_k: p.stop_stiffness_npm,
            stop_c: p.stop_damping_nspm,
            x_min: p.stroke_min_m,
            x_max: p.stroke_max_m,
            valve: p.valve_natural_hz.map(|f| (std::f64::consts::TAU * f, p.valve_damping)),
        }
    }

    pub fn has_valve_dynamics(&self) -> bool {
        self.valve.is_some()
    }

    pub fn supply_pa(&self) -> f64 {
        self.ps
    }

    pub fn relief_pa(&self) -> f64 {
        self.relief
    }

    pub fn cavitation_pa(&self) -> f64 {
        self.p_cav
    }

    /// The spool position the command asks for, within its stroke (m).
    #[inline]
    pub fn spool_demand_m(&self, u_v: f64) -> f64 {
        (self.ksv * u_v).clamp(-self.xv_max, self.xv_max)
    }

    /// The chambers' pressures at rest for a load pressure p_L: p_A + p_B = p_s + p_r as with
    /// eq. (1)'s matched valve, within the oil's bounds.
    pub fn chambers_for_load_pressure(&self, p_l_pa: f64) -> (f64, f64) {
        let mean = 0.5 * (self.ps + self.pr);
        let clamp = |p: f64| p.clamp(self.p_cav, self.relief);
        (clamp(mean + 0.5 * p_l_pa), clamp(mean - 0.5 * p_l_pa))
    }

    /// The two open lands for a spool position: (drop into A, drop out of B) as arguments of
    /// `root`, with the sign each flow takes. x_v ≥ 0: supply → A, B → return; x_v < 0:
    /// A → return, supply → B.
    #[inline(always)]
    fn land_drops(&self, xv: f64, pa: f64, pb: f64) -> (f64, f64) {
        if xv >= 0.0 {
            (2.0 * (self.ps - pa), 2.0 * (pb - self.pr))
        } else {
            (2.0 * (pa - self.pr), 2.0 * (self.ps - pb))
        }
    }

    /// φ(p): the share of the bulk modulus left near the cavitation floor, and dφ/dp.
    #[inline]
    fn phi(&self, p: f64) -> (f64, f64) {
        let over = p - self.p_cav;
        if over > 40.0 * CAVITATION_WIDTH_PA {
            (1.0, 0.0)
        } else if over <= 0.0 {
            (CAVITATION_PHI_MIN, 0.0)
        } else {
            let e = (1.0 - CAVITATION_PHI_MIN) * (-over / CAVITATION_WIDTH_PA).exp();
            (1.0 - e, e / CAVITATION_WIDTH_PA)
        }
    }

    /// Relief flow out of a chamber (m³/s) and its derivative.
    #[inline]
    fn relief_flow(&self, p: f64) -> (f64, f64) {
        if p > self.p_crack {
            (self.k_relief * (p - self.p_crack), self.k_relief)
        } else {
            (0.0, 0.0)
        }
    }

    /// Friction force opposing the velocity (N) and its derivative.
    #[inline]
    fn friction(&self, v: f64) -> (f64, f64) {
        if self.coulomb == 0.0 && self.stribeck == 0.0 {
            return (0.0, 0.0);
        }
        let th = (v / FRICTION_SMOOTHING_MPS).tanh();
        let (g, dg) = if self.inv_vs > 0.0 {
            let r = v * self.inv_vs;
            let g = (-r * r).exp();
            (g, -2.0 * r * self.inv_vs * g)
        } else {
            (0.0, 0.0)
        };
        let level = self.coulomb + self.stribeck * g;
        (level * th, level * (1.0 - th * th) / FRICTION_SMOOTHING_MPS + self.stribeck * dg * th)
    }

    /// End-stop force on the piston (N, positive pushes towards +x1) and its derivatives by x1,
    /// x2. A contact pushes, never pulls: the damping stops acting once the piston leaves.
    #[inline]
    fn stop(&self, x1: f64, x2: f64) -> (f64, f64, f64) {
        if x1 > self.x_max {
            let f = self.stop_k * (x1 - self.x_max) + self.stop_c * x2;
            if f > 0.0 {
                return (-f, -self.stop_k, -self.stop_c);
            }
        } else if x1 < self.x_min {
            let f = self.stop_k * (self.x_min - x1) - self.stop_c * x2;
            if f > 0.0 {
                return (f, -self.stop_k, -self.stop_c);
            }
        }
        (0.0, 0.0, 0.0)
    }

    /// Derivative of [x1, x2, p_A, p_B] at spool position xv (already within its stroke) and
    /// load force f_l; the Jacobian too when `with_jac` (inlined, so the constant argument drops
    /// the Jacobian's arithmetic from the plain evaluations).
    #[inline(always)]
    pub fn core(&self, y: &[f64], xv: f64, f_l: f64, with_jac: bool) -> Core {
        let (x1, x2, pa, pb) = (y[0], y[1], y[2], y[3]);
        // Net flows into A and B: Q_A = kf·x_v·root(dA), Q_B = −kf·x_v·root(dB) for either sign
        // of x_v (the drops' own signs follow the land, `land_drops`).
        let (da, db) = self.land_drops(xv, pa, pb);
        let (va_raw, vb_raw) = (self.v0 + self.ap * x1, self.v0 - self.ap * x1);
        let (va, vb) = (va_raw.max(self.v_guard), vb_raw.max(self.v_guard));
        // The two roots d/√(|d| + δ) and the two volumes' reciprocals from one division: the
        // divider is this function's bottleneck.
        let (sa, sb) =
            ((da.abs() + ORIFICE_LAMINAR_PA).sqrt(), (db.abs() + ORIFICE_LAMINAR_PA).sqrt());
        let (sab, vab) = (sa * sb, va * vb);
        let inv = 1.0 / (sab * vab);
        let (inva, invb) = (sb * vab * inv, sa * vab * inv);
        let (inv_va, inv_vb) = (vb * sab * inv, va * sab * inv);
        let (ra, rb) = (da * inva, db * invb);
        let cx = self.kf * xv;
        let (qa, qb) = (cx * ra, -cx * rb);
        let (rela, drela) = self.relief_flow(pa);
        let (relb, drelb) = self.relief_flow(pb);
        let leak = self.ctl * (pa - pb);
        let na = qa - self.ap * x2 - leak - rela;
        let nb = qb + self.ap * x2 + leak - relb;
        let (phia, dphia) = self.phi(pa);
        let (phib, dphib) = self.phi(pb);
        let (ca, cb) = (self.beta_c * phia * inv_va, self.beta_c * phib * inv_vb);
        let (ff, dff) = self.friction(x2);
        let (fs, dfs_x1, dfs_x2) = self.stop(x1, x2);
        let mut out = Core {
            f: [
                x2,
                (self.ap * (pa - pb) - self.k * x1 - self.b * x2 - ff + fs - f_l) * self.inv_m,
                ca * na,
                cb * nb,
            ],
            ..Core::default()
        };
        if with_jac {
            // dQ_A/dp_A and dQ_B/dp_B: both drops fall as their chamber's pressure rises
            // towards the land's upstream side, whichever way the spool is open.
            let sign = if xv >= 0.0 { -2.0 } else { 2.0 };
            let dqa_pa = cx * sign * root_slope(da, inva);
            let dqb_pb = -cx * -sign * root_slope(db, invb);
            let im = self.inv_m;
            let dva = if va_raw > self.v_guard { self.ap * inv_va } else { 0.0 };
            let dvb = if vb_raw > self.v_guard { self.ap * inv_vb } else { 0.0 };
            out.jac = [
                [0.0, 1.0, 0.0, 0.0],
                [
                    (-self.k + dfs_x1) * im,
                    (-self.b - dff + dfs_x2) * im,
                    self.ap * im,
                    -self.ap * im,
                ],
                [
                    -ca * na * dva,
                    -ca * self.ap,
                    ca * (dqa_pa - self.ctl - drela) + na * self.beta_c * dphia * inv_va,
                    ca * self.ctl,
                ],
                [
                    cb * nb * dvb,
                    cb * self.ap,
                    cb * self.ctl,
                    cb * (dqb_pb - self.ctl - drelb) + nb * self.beta_c * dphib * inv_vb,
                ],
            ];
            out.d_xv = [0.0, 0.0, ca * self.kf * ra, -cb * self.kf * rb];
        }
        out
    }

    /// Positive between the stops, negative in contact (the contact force's kink).
    #[inline]
    pub fn stop_switch(&self, x1: f64) -> f64 {
        (self.x_max - x1) * (x1 - self.x_min)
    }

    /// ∂ẋ2/∂t from the load's rate (the only explicit time dependence).
    #[inline]
    pub fn accel_rate(&self, load_rate_n_per_s: f64) -> f64 {
        -load_rate_n_per_s * self.inv_m
    }

    /// Bring pressures into [p_cav, relief] (the knee and the reliefs keep them there up to the
    /// integrator's error; this makes the bound exact). Returns whether one moved.
    #[inline]
    pub fn project_pressures(&self, y: &mut [f64]) -> bool {
        let mut moved = false;
        for p in &mut y[2..4] {
            let c = p.clamp(self.p_cav, self.relief);
            moved |= c != *p;
            *p = c;
        }
        moved
    }

    /// The rate (s⁻¹) that sets the explicit step's stability limit h ≤ 3/rate: an estimate of
    /// |λ|max of the piston's Jacobian, raised where the eigenvalues lie near the imaginary axis
    /// (Dormand–Prince reaches 3.3 along the negative real axis but only 2.6 at a damping ratio
    /// of 0.1). Checked against the true eigenvalues along trajectories of the envelope's
    /// cylinders (`tests::the_explicit_step_is_stable_where_it_is_taken`; docs/control.md, "Plant
    /// integration"). Terms: the pressure block's largest eigenvalue s (orifice slopes, leakage,
    /// relief, knee), the oil-mass and stop-mass oscillator ω, the mechanical damping; the
    /// oscillator's eigenvalues are −s/2 ± √(s²/4 − ω²), within s when overdamped and of
    /// modulus ω with damping ratio ζ = s/(2ω) when not.
    #[inline]
    pub fn piston_stiffness(j: &[[f64; 4]; 4]) -> f64 {
        let (s, omega) = Self::piston_rates(j);
        // Below ζ = 0.5 the step is shortened by up to 1.5× as the poles near the axis.
        let light = (0.5 - 0.5 * s / omega.max(f64::MIN_POSITIVE)).max(0.0);
        s.max(omega * (1.0 + light)) + j[1][1].abs()
    }

    /// The pressure block's largest eigenvalue modulus s and the oscillator's ω (s⁻¹).
    #[inline]
    pub(crate) fn piston_rates(j: &[[f64; 4]; 4]) -> (f64, f64) {
        let (a, b, c, d) = (j[2][2], j[2][3], j[3][2], j[3][3]);
        let s = 0.5 * (a + d).abs() + (0.25 * (a - d) * (a - d) + (b * c).abs()).sqrt();
        let omega2 = (j[1][2] * j[2][1]).abs() + (j[1][3] * j[3][1]).abs() + j[1][0].abs();
        (s, omega2.sqrt())
    }
}

/// The plant with the paper's ideal valve (x_v = K_sv u): four states.
pub struct IdealValve<'a> {
    pub cyl: &'a Cylinder,
    pub load: LoadSegment<'a>,
    pub xv_m: f64,
}

impl super::stepper::System<4> for IdealValve<'_> {
    #[inline(always)]
    fn eval(&self, t: f64, y: &[f64; 4], f: &mut [f64; 4], jac: Option<&mut [[f64; 4]; 4]>) {
        let fl = self.load.force_n(t);
        let c = self.cyl.core(y, self.xv_m, fl, jac.is_some());
        *f = c.f;
        if let Some(j) = jac {
            *j = c.jac;
        }
    }

    #[inline]
    fn dfdt(&self, t: f64, _y: &[f64; 4]) -> [f64; 4] {
        let (_, rate) = self.load.force_and_rate(t);
        [0.0, self.cyl.accel_rate(rate), 0.0, 0.0]
    }

    #[inline]
    fn project(&self, y: &mut [f64; 4]) -> bool {
        self.cyl.project_pressures(y)
    }

    #[inline]
    fn stiffness(&self, jac: &[[f64; 4]; 4]) -> f64 {
        Cylinder::piston_stiffness(jac)
    }

    /// The piston meets a stop.
    #[inline]
    fn switch(&self, y: &[f64; 4]) -> f64 {
        self.cyl.stop_switch(y[0])
    }
}

/// The plant with a second-order servo valve: six states, the spool's position and velocity
/// last. The spool stops at ±x_vmax.
pub struct LaggingValve<'a> {
    pub cyl: &'a Cylinder,
    pub load: LoadSegment<'a>,
    /// K_sv·u (m), not clamped: the spool's stroke limit is its own.
    pub xv_demand_m: f64,
}

impl super::stepper::System<6> for LaggingValve<'_> {
    #[inline(always)]
    fn eval(&self, t: f64, y: &[f64; 6], f: &mut [f64; 6], jac: Option<&mut [[f64; 6]; 6]>) {
        let fl = self.load.force_n(t);
        let (w, z) = self.cyl.valve.unwrap_or((1.0, 1.0));
        let lim = self.cyl.xv_max;
        let xs = y[4].clamp(-lim, lim);
        let c = self.cyl.core(y, xs, fl, jac.is_some());
        f[..4].copy_from_slice(&c.f);
        f[4] = y[5];
        f[5] = w * w * (self.xv_demand_m - y[4]) - 2.0 * z * w * y[5];
        if let Some(j) = jac {
            let inside = if y[4].abs() < lim { 1.0 } else { 0.0 };
            *j = [[0.0; 6]; 6];
            for ((row, piston), d_xv) in j.iter_mut().zip(&c.jac).zip(c.d_xv) {
                row[..4].copy_from_slice(piston);
                row[4] = d_xv * inside;
            }
            j[4][5] = 1.0;
            j[5][4] = -w * w;
            j[5][5] = -2.0 * z * w;
        }
    }

    #[inline]
    fn dfdt(&self, t: f64, _y: &[f64; 6]) -> [f64; 6] {
        let (_, rate) = self.load.force_and_rate(t);
        [0.0, self.cyl.accel_rate(rate), 0.0, 0.0, 0.0, 0.0]
    }

    #[inline]
    fn project(&self, y: &mut [f64; 6]) -> bool {
        let mut moved = self.cyl.project_pressures(y);
        let lim = self.cyl.xv_max;
        if y[4].abs() > lim || (y[4].abs() == lim && y[5] * y[4] > 0.0) {
            y[4] = y[4].clamp(-lim, lim);
            if y[5] * y[4] > 0.0 {
                y[5] = 0.0;
            }
            moved = true;
        }
        moved
    }

    /// The spool crossing centre swaps the open lands; the piston meets a stop.
    #[inline]
    fn switch(&self, y: &[f64; 6]) -> f64 {
        y[4] * self.cyl.stop_switch(y[0])
    }

    #[inline]
    fn stiffness(&self, jac: &[[f64; 6]; 6]) -> f64 {
        let piston: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| jac[i][j]));
        // The spool: |λ| of ẍ + 2ζω ẋ + ω² x is at most ω·(ζ + √(ζ² + 1)) ≤ ω + 2ζω.
        let spool = jac[5][4].abs().sqrt() + jac[5][5].abs();
        Cylinder::piston_stiffness(&piston) + spool
    }
}
