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

    // The two-chamber plant beyond eq. (1) (docs/control.md, "The two-chamber plant"). The
    // defaults are the paper's ideal cylinder: they change nothing for its small signals. The
    // controller's `[model]` reads only the fields above.
    /// Natural frequency of the servo valve's spool (Hz), a second-order lag from K_sv·u to
    /// x_v. None: the paper's ideal valve, x_v = K_sv·u (Hypothesis 1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub valve_natural_hz: Option<f64>,
    /// Damping ratio ζ of the spool's second-order lag (–); unused without `valve_natural_hz`.
    pub valve_damping: f64,
    /// End stops of the piston (m): a stiff, damped contact at each end of the stroke. x1 = 0 is
    /// mid-stroke, where eq. (1) holds. The defaults (±0.12 m) lie beyond the paper's ±55.8 mm
    /// demand and beyond the daemon's default position limits (±0.1 m), so that a runaway in
    /// simulation still trips them before it meets a stop.
    pub stroke_min_m: f64,
    pub stroke_max_m: f64,
    /// Oil left in a chamber with the piston at its end stop (ports, lines to the valve), m³.
    /// None: V_t/2, eq. (1)'s chamber volume (docs/control.md, "V_0").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dead_volume_m3: Option<f64>,
    /// Contact stiffness (N/m) and damping (N·s/m) of the end stops.
    pub stop_stiffness_npm: f64,
    pub stop_damping_nspm: f64,
    /// Coulomb friction F_c (N), opposing the velocity.
    pub coulomb_n: f64,
    /// Stribeck friction: extra break-away force F_s (N) above F_c that fades with speed as
    /// exp(−(v/v_s)²); `stribeck_velocity_mps` v_s = 0 means none.
    pub stribeck_n: f64,
    pub stribeck_velocity_mps: f64,
    /// Cracking pressure of the chamber relief valves (Pa). None: p_s, the pump's relief valve
    /// (the paper's Figure 1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relief_pa: Option<f64>,
    /// Lowest chamber pressure (Pa, on the same scale as p_s and p_r: absolute by default), where
    /// the oil cavitates.
    pub cavitation_pa: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self::nominal()
    }
}

/// Velocity scale of the dry friction's tanh (m/s): friction is smooth through v = 0 (a
/// stuck piston creeps at ~F/(F_c/v) instead of chattering).
pub const FRICTION_SMOOTHING_MPS: f64 = 1.0e-4;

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
            valve_natural_hz: None,
            valve_damping: 0.7,
            stroke_min_m: -0.12,
            stroke_max_m: 0.12,
            dead_volume_m3: None,
            stop_stiffness_npm: 1.0e8,
            stop_damping_nspm: 2.0e4,
            coulomb_n: 0.0,
            stribeck_n: 0.0,
            stribeck_velocity_mps: 0.0,
            relief_pa: None,
            cavitation_pa: 0.0,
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

    /// No-load piston speed at full valve opening, K_q·u_max (m/s): faster than this no
    /// reference can be followed.
    pub fn max_speed_mps(&self) -> f64 {
        self.velocity_gain_mps_per_v() * self.u_max_v()
    }

    /// Coulomb + Stribeck friction (N) at velocity `v_mps`, opposing it: the plant's dry
    /// friction law, smooth through v = 0 over [`FRICTION_SMOOTHING_MPS`] (viscous b is apart).
    pub fn dry_friction_n(&self, v_mps: f64) -> f64 {
        if self.coulomb_n == 0.0 && self.stribeck_n == 0.0 {
            return 0.0;
        }
        let stribeck = if self.stribeck_velocity_mps > 0.0 {
            let r = v_mps / self.stribeck_velocity_mps;
            self.stribeck_n * (-r * r).exp()
        } else {
            0.0
        };
        (self.coulomb_n + stribeck) * (v_mps / FRICTION_SMOOTHING_MPS).tanh()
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

    /// Relief pressure of the chambers (Pa): `relief_pa`, or p_s.
    pub fn relief_or_supply_pa(&self) -> f64 {
        self.relief_pa.unwrap_or(self.ps_pa)
    }

    /// Dead volume of each chamber at its end stop (m³): `dead_volume_m3`, or V_t/2.
    pub fn dead_volume_or_default_m3(&self) -> f64 {
        self.dead_volume_m3.unwrap_or(0.5 * self.vt_m3)
    }

    /// Chamber volume at mid-stroke V_0 (m³): the dead volume plus the piston area times the
    /// longer half of the stroke, so neither chamber empties before its stop (docs/control.md,
    /// "V_0").
    pub fn v0_m3(&self) -> f64 {
        self.dead_volume_or_default_m3() + self.ap_m2 * self.stroke_max_m.max(-self.stroke_min_m)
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
        let optional_positive = [
            ("valve_natural_hz", self.valve_natural_hz),
            ("dead_volume_m3", self.dead_volume_m3),
            ("relief_pa", self.relief_pa),
        ];
        for (name, v) in optional_positive {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    return Err(format!("{name} must be a positive finite number, got {v}"));
                }
            }
        }
        for (name, v) in
            [("valve_damping", self.valve_damping), ("stop_stiffness_npm", self.stop_stiffness_npm)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive finite number, got {v}"));
            }
        }
        for (name, v) in [
            ("stop_damping_nspm", self.stop_damping_nspm),
            ("coulomb_n", self.coulomb_n),
            ("stribeck_n", self.stribeck_n),
            ("stribeck_velocity_mps", self.stribeck_velocity_mps),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a non-negative finite number, got {v}"));
            }
        }
        if !(self.stroke_min_m.is_finite() && self.stroke_min_m < 0.0) {
            return Err(format!(
                "stroke_min_m must be a finite number below 0 (mid-stroke), got {}",
                self.stroke_min_m
            ));
        }
        if !(self.stroke_max_m.is_finite() && self.stroke_max_m > 0.0) {
            return Err(format!(
                "stroke_max_m must be a finite number above 0 (mid-stroke), got {}",
                self.stroke_max_m
            ));
        }
        if self.stribeck_n > 0.0 && self.stribeck_velocity_mps == 0.0 {
            return Err("stribeck_velocity_mps must be positive when stribeck_n is set".into());
        }
        let relief = self.relief_or_supply_pa();
        if relief <= self.pr_pa {
            return Err(format!("relief_pa ({relief}) must be above pr_pa ({})", self.pr_pa));
        }
        if !(self.cavitation_pa.is_finite() && self.cavitation_pa <= self.pr_pa) {
            return Err(format!(
                "cavitation_pa must be finite and at most pr_pa ({}), got {}",
                self.pr_pa, self.cavitation_pa
            ));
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
        for (toml_text, field) in [
            ("valve_natural_hz = -3.0", "valve_natural_hz"),
            ("valve_damping = 0.0", "valve_damping"),
            ("stroke_min_m = 0.01", "stroke_min_m"),
            ("stroke_max_m = -0.01", "stroke_max_m"),
            ("dead_volume_m3 = 0.0", "dead_volume_m3"),
            ("coulomb_n = -1.0", "coulomb_n"),
            ("stribeck_n = 5.0", "stribeck_velocity_mps"),
            ("relief_pa = 1.0e5", "relief_pa"),
            ("cavitation_pa = 3.0e5", "cavitation_pa"),
        ] {
            let p: PlantParams = toml::from_str(toml_text).unwrap();
            let e = p.validate().unwrap_err();
            assert!(e.contains(field), "{toml_text}: {e}");
        }
    }

    #[test]
    fn old_files_read_as_the_ideal_paper_cylinder() {
        let p: PlantParams = toml::from_str("m_kg = 1.739\n").unwrap();
        assert_eq!(p, PlantParams::nominal());
        assert_eq!(p.valve_natural_hz, None);
        assert_eq!(p.relief_or_supply_pa(), p.ps_pa);
        assert_eq!((p.coulomb_n, p.stribeck_n), (0.0, 0.0));
        // V_0 leaves the dead volume V_t/2 at either stop of the ±0.12 m stroke.
        let v0 = p.v0_m3();
        assert!((v0 - p.ap_m2 * 0.12 - 0.5 * p.vt_m3).abs() < 1e-15);
        let with_valve: PlantParams =
            toml::from_str("valve_natural_hz = 200.0\nrelief_pa = 1.2e7\n").unwrap();
        assert_eq!(with_valve.valve_natural_hz, Some(200.0));
        assert_eq!(with_valve.relief_or_supply_pa(), 1.2e7);
        with_valve.validate().unwrap();
    }
}
