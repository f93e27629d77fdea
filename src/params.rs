//! Physical parameters of the valve-controlled cylinder of eq. (1), in SI units.
//!
//! The paper (Section 4) gives the nominal values in mixed units (bar, mm, cm²); they are converted
//! here once. Where the paper is silent (supply pressure) or inconsistent (valve range), the choice
//! and its reason are in `docs/control.md`.

use serde::{Deserialize, Serialize};

/// One bar in pascal.
pub const BAR: f64 = 1.0e5;

/// Parameters of eq. (1). Field suffixes give the SI unit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// Discharge coefficient C_d (–).
    pub cd: f64,
    /// Area gradient of the valve w (m).
    pub w_m: f64,
    /// Effective bulk modulus β_e (Pa).
    pub beta_e_pa: f64,
    /// Oil density ρ (kg/m³). Not to be confused with the performance function rho(t).
    pub oil_density_kgpm3: f64,
    /// Load spring constant K (N/m).
    pub k_npm: f64,
    /// Viscous damping b (N·s/m).
    pub b_nspm: f64,
    /// Total leakage coefficient C_tl (m³/(s·Pa)).
    pub ctl_m3ps_pa: f64,
    /// Valve gain K_sv (m of spool per V of command).
    pub ksv_mpv: f64,
    /// Piston area A_p (m²).
    pub ap_m2: f64,
    /// Half volume of the cylinder V_t (m³).
    pub vt_m3: f64,
    /// Moving mass m (kg).
    pub m_kg: f64,
    /// Supply pressure p_s (Pa). Not given by the paper; see docs/control.md.
    pub ps_pa: f64,
    /// Return (tank) pressure p_r (Pa).
    pub pr_pa: f64,
    /// Spool stroke x_vmax (m); the command range is |u| ≤ x_vmax/K_sv (docs/control.md,
    /// "Valve range").
    pub xv_max_m: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self::nominal()
    }
}

impl PlantParams {
    /// The paper's nominal values (Section 4) with this project's supply pressure.
    pub fn nominal() -> Self {
        Self {
            cd: 0.62,
            w_m: 0.024,
            beta_e_pa: 7000.0 * BAR,
            oil_density_kgpm3: 850.0,
            k_npm: 1000.0,
            b_nspm: 100.0,
            ctl_m3ps_pa: 2.5e-11,
            ksv_mpv: 4.9e-6,
            ap_m2: 2.01e-4,
            vt_m3: 1.74e-5,
            m_kg: 1.739,
            ps_pa: DEFAULT_SUPPLY_PA,
            pr_pa: 2.0 * BAR,
            xv_max_m: 7.9e-3,
        }
    }

    /// These parameters with the relative deviations of `d` applied (p → p·(1 + Δ)).
    pub fn with_uncertainty(&self, d: &Uncertainty) -> Self {
        Self {
            cd: self.cd * (1.0 + d.cd),
            beta_e_pa: self.beta_e_pa * (1.0 + d.beta_e),
            k_npm: self.k_npm * (1.0 + d.k),
            b_nspm: self.b_nspm * (1.0 + d.b),
            oil_density_kgpm3: self.oil_density_kgpm3 * (1.0 + d.oil_density),
            ctl_m3ps_pa: self.ctl_m3ps_pa * (1.0 + d.ctl),
            ..*self
        }
    }

    /// Command range u_max = x_vmax/K_sv (V), about 1612 V for the paper's valve.
    pub fn u_max_v(&self) -> f64 {
        self.xv_max_m / self.ksv_mpv
    }

    /// Usable pressure drop across the valve at zero load, p_s − p_r (Pa).
    pub fn supply_drop_pa(&self) -> f64 {
        self.ps_pa - self.pr_pa
    }

    /// Nominal no-load velocity gain K_q = C_d w K_sv √((p_s − p_r)/ρ) / A_p, in (m/s)/V.
    /// The PI baseline's gains are expressed through it (docs/control.md, "PI units").
    pub fn velocity_gain_mps_per_v(&self) -> f64 {
        self.cd * self.w_m * self.ksv_mpv * (self.supply_drop_pa() / self.oil_density_kgpm3).sqrt()
            / self.ap_m2
    }

    /// Hydraulic natural frequency ω_h = √(4 β_e A_p² / (V_t m)) in rad/s (about 1.9e3 nominal).
    pub fn hydraulic_natural_frequency_radps(&self) -> f64 {
        (4.0 * self.beta_e_pa * self.ap_m2 * self.ap_m2 / (self.vt_m3 * self.m_kg)).sqrt()
    }

    /// Check that every parameter is finite and physically meaningful; names the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("cd", self.cd),
            ("w_m", self.w_m),
            ("beta_e_pa", self.beta_e_pa),
            ("oil_density_kgpm3", self.oil_density_kgpm3),
            ("ksv_mpv", self.ksv_mpv),
            ("ap_m2", self.ap_m2),
            ("vt_m3", self.vt_m3),
            ("m_kg", self.m_kg),
            ("ps_pa", self.ps_pa),
            ("xv_max_m", self.xv_max_m),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive finite number, got {v}"));
            }
        }
        let non_negative = [
            ("k_npm", self.k_npm),
            ("b_nspm", self.b_nspm),
            ("ctl_m3ps_pa", self.ctl_m3ps_pa),
            ("pr_pa", self.pr_pa),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a non-negative finite number, got {v}"));
            }
        }
        if self.pr_pa >= self.ps_pa {
            return Err(format!("pr_pa ({}) must be below ps_pa ({})", self.pr_pa, self.ps_pa));
        }
        Ok(())
    }
}

/// Supply pressure chosen for this project: 100 bar (docs/control.md, "Supply pressure").
pub const DEFAULT_SUPPLY_PA: f64 = 100.0 * BAR;

/// Relative parameter deviations of Section 4.2 (ΔC_d = 0.1 C̄_d etc.), as fractions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Uncertainty {
    pub cd: f64,
    pub beta_e: f64,
    pub k: f64,
    pub b: f64,
    pub oil_density: f64,
    pub ctl: f64,
}

impl Default for Uncertainty {
    fn default() -> Self {
        Self::none()
    }
}

impl Uncertainty {
    pub const fn none() -> Self {
        Self { cd: 0.0, beta_e: 0.0, k: 0.0, b: 0.0, oil_density: 0.0, ctl: 0.0 }
    }
    /// The paper's Section 4.2 deviations.
    pub const fn paper() -> Self {
        Self { cd: 0.1, beta_e: 0.5, k: 0.5, b: 0.5, oil_density: -0.1, ctl: 0.2 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hydraulic_resonance_is_about_300_hz() {
        let f = PlantParams::nominal().hydraulic_natural_frequency_radps() / std::f64::consts::TAU;
        assert!((290.0..320.0).contains(&f), "f_h = {f} Hz");
    }

    #[test]
    fn uncertainty_applies_relative_deviations() {
        let n = PlantParams::nominal();
        let u = n.with_uncertainty(&Uncertainty::paper());
        assert!((u.cd / n.cd - 1.1).abs() < 1e-12);
        assert!((u.oil_density_kgpm3 / n.oil_density_kgpm3 - 0.9).abs() < 1e-12);
        assert!((u.beta_e_pa / n.beta_e_pa - 1.5).abs() < 1e-12);
        assert_eq!(u.ap_m2, n.ap_m2, "A_p is a known parameter (Remark 1)");
    }

    #[test]
    fn validate_names_the_bad_field() {
        let p = PlantParams { vt_m3: -1.0, ..PlantParams::nominal() };
        assert!(p.validate().unwrap_err().contains("vt_m3"));
        let p = PlantParams { pr_pa: 200.0 * BAR, ..PlantParams::nominal() };
        assert!(p.validate().unwrap_err().contains("pr_pa"));
        PlantParams::nominal().validate().unwrap();
    }
}
