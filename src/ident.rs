//! Plant identification from a closed-loop run (issue 10): the physical parameters of eq. (1)
//! fitted to measured position, load pressure and applied valve command.
//!
//! Equation error, linear in the parameters, after one zero-phase low-pass applied to every
//! signal and regressor alike (a linear filter commutes with the linear-in-parameters
//! equations, so the fit is unbiased by it; it only removes the sensor noise that numerical
//! differentiation would amplify):
//!
//! - load flow (eq. 1, third row): `A_p ẋ = k_q·φ(u_v, p_L) − C_tl p_L − (V_t/4β_e) ṗ_L`, with
//!   `φ = u_v √(p_s − p_r − sgn(u_v) p_L)` and `u_v` the spool's response to the command (valve
//!   natural frequency, damping and the loop's delay chosen by the smallest residual over a grid);
//! - force balance (second row): `A_p p_L = m ẍ + b ẋ + K x + F_c sgn(ẋ) + F_0`, on the rows
//!   where the piston slides, its mass then corrected for the pressure's ripple between
//!   samples ([`crate::freqresp::intersample_mass_kg`]).
//!
//! `A_p`, `V_t`, `p_s`, `p_r` come from a base model (datasheet geometry, the supply's gauge);
//! everything else is fitted. β_e comes from a second fit of the load-flow equation in the band
//! above the cut-off (see [`fit_bulk_modulus`]): below it the compressibility flow is a share
//! (ω/ω_h)² of the piston flow, too small to separate from the flow law's own error. Standard deviations are those of least squares with white
//! residuals: optimistic for coloured ones, a lower bound. Pure computation: no I/O.

use std::f64::consts::TAU;

use nalgebra::{Complex, DMatrix, DVector};

use crate::params::PlantParams;

/// One logged run, sampled every `dt_s`.
#[derive(Clone, Debug, Default)]
pub struct Record {
    pub dt_s: f64,
    /// Measured piston position (m).
    pub x_m: Vec<f64>,
    /// Measured load pressure p_A − p_B (Pa).
    pub p_l_pa: Vec<f64>,
    /// Valve command applied in each sample (model V, after saturation).
    pub u_v: Vec<f64>,
    /// Where a new stretch starts (the samples before it are not the previous period: a
    /// stall of the host, a disable). Derivatives and filters never reach across one.
    pub breaks: Vec<usize>,
}

impl Record {
    /// The stretches `[start, end)` between `breaks`.
    pub fn stretches(&self) -> Vec<std::ops::Range<usize>> {
        self.segments()
    }

    /// The samples `range` as a record of their own (breaks inside it kept).
    pub fn slice(&self, range: std::ops::Range<usize>) -> Record {
        Record {
            dt_s: self.dt_s,
            x_m: self.x_m[range.clone()].to_vec(),
            p_l_pa: self.p_l_pa[range.clone()].to_vec(),
            u_v: self.u_v[range.clone()].to_vec(),
            breaks: self
                .breaks
                .iter()
                .filter(|b| range.contains(b))
                .map(|b| b - range.start)
                .collect(),
        }
    }

    fn segments(&self) -> Vec<std::ops::Range<usize>> {
        let mut edges: Vec<usize> =
            self.breaks.iter().copied().filter(|&b| b > 0 && b < self.x_m.len()).collect();
        edges.sort_unstable();
        edges.dedup();
        let mut out = Vec::new();
        let mut start = 0;
        for e in edges.into_iter().chain(std::iter::once(self.x_m.len())) {
            out.push(start..e);
            start = e;
        }
        out
    }
}

/// One stretch, filtered and differentiated, with the rows the fit uses (filter ends trimmed).
struct Segment {
    range: std::ops::Range<usize>,
    x: Vec<f64>,
    p: Vec<f64>,
    v: Vec<f64>,
    a: Vec<f64>,
    pdot: Vec<f64>,
    /// The Coulomb regressor tanh(ẋ/v_s), taken before the low-pass and then filtered like
    /// every other regressor.
    coulomb: Vec<f64>,
    /// Rows where the piston slides: no sample within `STICK_WINDOW_S` slower than
    /// `STICK_SPEED_MPS` (a stuck piston's friction is anything up to the break-away force).
    sliding: Vec<bool>,
    rows: std::ops::Range<usize>,
}

impl Record {
    /// The enabled samples of a log (ehs-logger's MCAP, decoded): measured position, load
    /// pressure and applied command, with a break wherever the periods are not consecutive.
    /// `None` if no sample was enabled.
    pub fn from_log(samples: &[crate::logger::json::Decoded], dt_s: f64) -> Option<Self> {
        use crate::telemetry::codes::DaemonState;
        use crate::telemetry::sample::field_index;
        let [x, p, u, st, period] = ["x1_meas_m", "p_l_pa", "u_v", "state", "period"]
            .map(|n| field_index(n).expect("a telemetry field"));
        // Consecutive periods, not cycles: a stall of the host skips periods (the plant moved
        // on with the held command) but not cycle numbers.
        let enabled = f64::from(DaemonState::Enabled as u8);
        let mut r = Record { dt_s, ..Record::default() };
        let mut last_period: Option<f64> = None;
        for smp in samples.iter().filter(|smp| smp.values[st] == enabled) {
            let pd = smp.values[period];
            if let (Some(l), Some(&x0), Some(&p0), Some(&u0)) =
                (last_period, r.x_m.last(), r.p_l_pa.last(), r.u_v.last())
            {
                let missed = pd - l - 1.0;
                if missed > 0.0 && missed <= MAX_FILLED_PERIODS as f64 {
                    // A short stall: the valve held u0 (exactly known), position and pressure
                    // are interpolated between the samples around it; far below the 60 Hz
                    // the fit looks at, the error of that is small. A loaded host stalls every
                    // few tens of ms, and breaking there left no stretch long enough to fit.
                    let n = missed as usize;
                    for k in 1..=n {
                        let f = k as f64 / (n + 1) as f64;
                        r.x_m.push(x0 + f * (smp.values[x] - x0));
                        r.p_l_pa.push(p0 + f * (smp.values[p] - p0));
                        r.u_v.push(u0);
                    }
                } else if pd != l + 1.0 {
                    r.breaks.push(r.x_m.len());
                }
            }
            last_period = Some(pd);
            r.x_m.push(smp.values[x]);
            r.p_l_pa.push(smp.values[p]);
            r.u_v.push(smp.values[u]);
        }
        (!r.x_m.is_empty()).then_some(r)
    }
}

/// Missed periods up to this many are bridged in a [`Record`] (interpolated), longer stalls
/// break it into stretches.
pub const MAX_FILLED_PERIODS: usize = 3;

/// What the fit found, each with its standard deviation.
#[derive(Clone, Debug, PartialEq)]
pub struct Identified {
    /// The base model with the fitted parameters written in.
    pub model: PlantParams,
    /// Flow gain C_d w K_sv / √ρ (m³/s per V per √Pa) and its standard deviation.
    pub flow_gain: (f64, f64),
    /// The bulk modulus from the high band of the load-flow equation ([`fit_bulk_modulus`]),
    /// written into `model` when [`Identified::beta_observable`] holds; `None` when the fit
    /// gave no positive value (the base β_e is then kept).
    pub beta_e_pa: Option<(f64, f64)>,
    /// Whether the run excited the compressibility flow enough for β_e (its share of the
    /// high-band piston flow at least [`MIN_COMPRESSIBILITY_SHARE`] and β_e's standard deviation
    /// at most 20 %): if not, `model` keeps the base β_e.
    pub beta_observable: bool,
    /// RMS of (V_t/4β_e)·ṗ_L over RMS of A_p·ẋ in the high band (above `cutoff_hz`).
    pub compressibility_share: f64,
    /// 1 − R² of the high-band flow equation.
    pub beta_misfit: f64,
    /// The high band's whole fit (its own valve lag and delay).
    pub high_band: BulkModulusFit,
    pub ctl_m3ps_pa: (f64, f64),
    pub m_kg: (f64, f64),
    pub b_nspm: (f64, f64),
    pub k_npm: (f64, f64),
    pub coulomb_n: (f64, f64),
    /// Constant force (N) the fit attributes to a load or an offset of the pressure sensors.
    pub offset_n: f64,
    /// The valve written into `model`: the high band's fit where it ran, else the time-domain
    /// grid's. `None`: the ideal valve fitted best.
    pub valve_natural_hz: Option<f64>,
    pub valve_damping: f64,
    /// Samples between the logged command and the flow it makes.
    pub delay_samples: usize,
    /// 1 − R² of the flow and force equations (0 = perfect).
    pub flow_misfit: f64,
    pub force_misfit: f64,
    /// Share of samples with the command at the valve's rail.
    pub saturated_fraction: f64,
}

/// Tuning of the fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IdentOptions {
    /// Cut-off of the zero-phase low-pass (Hz).
    pub cutoff_hz: f64,
    /// Seconds dropped at each end (filter transients).
    pub trim_s: f64,
    /// Velocity below which Coulomb friction is taken as smoothly switching (m/s).
    pub stiction_velocity_mps: f64,
    /// The experiment's excitation frequencies (Hz), where β_e's response is measured.
    pub excitation_hz: &'static [f64],
    /// The loop's delay from command to logged position (samples) when the bus fixes it
    /// (`AxisConfig::known_loop_delay_samples`); `None`: fitted. Below the valve's natural
    /// frequency its lag is nearly a delay of 2ζ/ω_v, so with both free a valve can come out
    /// 30–45 % off with the delay a quarter sample off (measured on the commissioning campaign's
    /// cylinders #4 and #9, docs/commissioning.md).
    pub delay_samples: Option<f64>,
}

impl Default for IdentOptions {
    fn default() -> Self {
        Self {
            cutoff_hz: 60.0,
            trim_s: 0.3,
            stiction_velocity_mps: 1e-3,
            excitation_hz: &EXPERIMENT_HZ,
            delay_samples: None,
        }
    }
}

/// Valve natural frequencies tried (Hz); `None` is the ideal valve.
const VALVE_GRID_HZ: [Option<f64>; 12] = [
    None,
    Some(40.0),
    Some(60.0),
    Some(80.0),
    Some(100.0),
    Some(130.0),
    Some(160.0),
    Some(200.0),
    Some(250.0),
    Some(320.0),
    Some(400.0),
    Some(500.0),
];
/// Cut-off (Hz) of the velocity whose sign the Coulomb regressor takes: above the motion's
/// band, below the sensor noise's.
const SIGN_CUTOFF_HZ: f64 = 200.0;
/// The force balance leaves out a row when any sample within `STICK_WINDOW_S` of it is slower
/// than `STICK_SPEED_MPS`: a reversal, where the piston may stick (the window is the 60 Hz
/// low-pass's reach).
const STICK_SPEED_MPS: f64 = 2e-3;
const STICK_WINDOW_S: f64 = 0.01;
/// Refits of the frequency domain for the intersample mass, and the change of mass (relative)
/// that ends them.
const INTERSAMPLE_ITERATIONS: usize = 4;
const INTERSAMPLE_TOLERANCE: f64 = 0.005;
const DAMPING_GRID: [f64; 3] = [0.5, 0.7, 1.0];
const MAX_DELAY: usize = 3;
/// The frequency-domain fit's leakage within e^±this of the time-domain fit's.
const LEAKAGE_RANGE: f64 = 1.0;
/// How many valve frequencies of the grid start a refinement of the β_e fit.
const REFINED_STARTS: usize = 3;
/// A valve whose period 1/f_v is shorter than this many loop periods is reported as the
/// ideal valve: the sampled loop cannot tell them apart.
const IDEAL_VALVE_PERIODS: f64 = 1.0;

/// Why a run cannot be identified.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentError {
    #[error("too short: {0:.2} s of data, at least 2 s needed")]
    TooShort(f64),
    #[error("signals of different lengths (x {x}, p_L {p}, u {u})")]
    Lengths { x: usize, p: usize, u: usize },
    #[error("not finite: sample {0} holds NaN or infinity")]
    NotFinite(usize),
    #[error(
        "saturated: the command is at the valve's rail in {0:.1} % of the samples (at most 2 %): \
         lower the excitation amplitude"
    )]
    Saturated(f64),
    #[error(
        "too little excitation: the piston moved {0:.3} mm RMS (at least 0.2 mm): raise the \
         excitation amplitude"
    )]
    TooLittleMotion(f64),
    #[error(
        "too little excitation for {what}: its standard deviation is {rel:.0} % of its value \
         (at most 20 %): add higher frequencies or steps to the excitation"
    )]
    Unidentifiable { what: &'static str, rel: f64 },
    #[error(
        "the model does not explain the data ({what} equation misfit {misfit:.2}, at most 0.3): \
         sensor noise too high, a load acting during the run, or the wrong base geometry"
    )]
    Misfit { what: &'static str, misfit: f64 },
}

/// Fits the plant to `r`. `base` gives A_p, V_t, p_s, p_r and the valve's stroke, K_sv, w and
/// ρ (the flow gain is written back through C_d).
pub fn identify(
    r: &Record,
    base: &PlantParams,
    opts: &IdentOptions,
) -> Result<Identified, IdentError> {
    let n = r.x_m.len();
    if r.p_l_pa.len() != n || r.u_v.len() != n {
        return Err(IdentError::Lengths { x: n, p: r.p_l_pa.len(), u: r.u_v.len() });
    }
    if (n as f64) * r.dt_s < 2.0 {
        return Err(IdentError::TooShort(n as f64 * r.dt_s));
    }
    if let Some(k) =
        (0..n).find(|&k| !(r.x_m[k].is_finite() && r.p_l_pa[k].is_finite() && r.u_v[k].is_finite()))
    {
        return Err(IdentError::NotFinite(k));
    }
    let u_rail = base.xv_max_m / base.ksv_mpv;
    let sat = r.u_v.iter().filter(|u| u.abs() >= 0.98 * u_rail).count() as f64 / n as f64;
    if sat > 0.02 {
        return Err(IdentError::Saturated(100.0 * sat));
    }
    let mean = r.x_m.iter().sum::<f64>() / n as f64;
    let rms = (r.x_m.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    if rms < 2e-4 {
        return Err(IdentError::TooLittleMotion(rms * 1e3));
    }

    let dt = r.dt_s;
    let lp = |v: &[f64]| filtfilt(v, opts.cutoff_hz, dt);
    let trim = ((opts.trim_s / dt).round() as usize).max(3);
    let segs: Vec<Segment> = r
        .segments()
        .into_iter()
        .filter(|g| g.len() > 2 * trim + 100)
        .map(|g| {
            let x = lp(&r.x_m[g.clone()]);
            let p = lp(&r.p_l_pa[g.clone()]);
            let v = derivative(&x, dt);
            let a = derivative(&v, dt);
            let pdot = derivative(&p, dt);
            let v_sign = sign_velocity(&r.x_m[g.clone()], dt);
            let coulomb = lp(&coulomb_shape(&v_sign, opts));
            let rows = trim..g.len() - trim;
            let w = (STICK_WINDOW_S / dt).round() as usize;
            let slow: Vec<bool> = v_sign.iter().map(|v| v.abs() < STICK_SPEED_MPS).collect();
            let sliding = (0..slow.len())
                .map(|k| !slow[k.saturating_sub(w)..(k + w + 1).min(slow.len())].contains(&true))
                .collect();
            Segment { range: g, x, p, v, a, pdot, coulomb, sliding, rows }
        })
        .collect();
    let used: usize = segs.iter().map(|g| g.rows.len()).sum();
    if (used as f64) * dt < 1.0 {
        return Err(IdentError::TooShort(used as f64 * dt));
    }
    // Every row of every stretch, through `f(segment, index in it)`.
    let stack = |f: &dyn Fn(&Segment, usize) -> f64| -> Vec<f64> {
        segs.iter()
            .flat_map(|g| g.rows.clone().map(move |k| (g, k)))
            .map(|(g, k)| f(g, k))
            .collect()
    };

    // Load flow: the valve model (lag, delay) with the smallest residual.
    let drop = base.supply_drop_pa();
    let target = stack(&|g, k| base.ap_m2 * g.v[k]);
    let minus_p = stack(&|g, k| -g.p[k]);
    let minus_pdot = stack(&|g, k| -g.pdot[k]);
    let mut best: Option<(f64, Fit, Option<f64>, f64, usize)> = None;
    for &f_hz in &VALVE_GRID_HZ {
        let zetas: &[f64] = if f_hz.is_some() { &DAMPING_GRID } else { &[0.7] };
        for &zeta in zetas {
            let spools: Vec<Vec<f64>> = segs
                .iter()
                .map(|g| valve_response(&r.u_v[g.range.clone()], f_hz, zeta, dt))
                .collect();
            let known = opts.delay_samples.map(|d| d.round() as usize);
            for d in (0..=MAX_DELAY).filter(|d| known.is_none_or(|k| k == *d)) {
                let phis: Vec<Vec<f64>> = segs
                    .iter()
                    .zip(&spools)
                    .map(|(g, spool)| {
                        let raw_p = &r.p_l_pa[g.range.clone()];
                        let phi: Vec<f64> = (0..spool.len())
                            .map(|k| {
                                let u = spool[k.saturating_sub(d)];
                                u * (drop - u.signum() * raw_p[k]).max(0.0).sqrt()
                            })
                            .collect();
                        lp(&phi)
                    })
                    .collect();
                let phi_col: Vec<f64> = segs
                    .iter()
                    .zip(&phis)
                    .flat_map(|(g, phi)| g.rows.clone().map(move |k| phi[k]))
                    .collect();
                let fit = least_squares(&[phi_col, minus_p.clone(), minus_pdot.clone()], &target);
                if best.as_ref().is_none_or(|b| fit.rss < b.0) {
                    best = Some((fit.rss, fit, f_hz, zeta, d));
                }
            }
        }
    }
    let (_, flow, valve_hz, zeta, delay) = best.expect("the grid is not empty");

    // Force balance, on the rows where the piston slides.
    let sliding = |f: &dyn Fn(&Segment, usize) -> f64| -> Vec<f64> {
        segs.iter()
            .flat_map(|g| g.rows.clone().filter(|&k| g.sliding[k]).map(move |k| (g, k)))
            .map(|(g, k)| f(g, k))
            .collect()
    };
    let cols = [
        sliding(&|g, k| g.a[k]),
        sliding(&|g, k| g.v[k]),
        sliding(&|g, k| g.x[k]),
        sliding(&|g, k| g.coulomb[k]),
        sliding(&|_, _| 1.0),
    ];
    let target = sliding(&|g, k| base.ap_m2 * g.p[k]);
    let force = least_squares(&cols, &target);

    for (what, fit) in [("flow", &flow), ("force", &force)] {
        if fit.misfit > 0.3 {
            return Err(IdentError::Misfit { what, misfit: fit.misfit });
        }
    }
    let rel = |(value, sd): (f64, f64)| if value > 0.0 { sd / value } else { f64::INFINITY };
    let kq = flow.param(0);
    let ctl = flow.param(1);
    // flow.param(2), the low band's V_t/4β_e, is not used: see fit_bulk_modulus.
    let sampled_mass = force.param(0);
    for (what, p) in [("the flow gain", kq), ("the moving mass", sampled_mass)] {
        if rel(p) > 0.2 {
            return Err(IdentError::Unidentifiable { what, rel: 100.0 * rel(p) });
        }
    }
    let mut partial = *base;
    partial.cd = kq.0 * base.oil_density_kgpm3.sqrt() / (base.w_m * base.ksv_mpv);
    partial.ctl_m3ps_pa = ctl.0.max(0.0);
    partial.b_nspm = force.param(1).0.max(0.0);
    partial.k_npm = force.param(2).0.max(0.0);
    partial.coulomb_n = force.param(3).0.max(0.0);
    // A value at the grid's edge is a bound, not an estimate.
    let inside = |b: f64| b > 1.01 * BETA_GRID_PA.0 && b < 0.99 * BETA_GRID_PA.1;
    let observable = |hb: &BulkModulusFit| {
        hb.beta_e_pa.is_some_and(|b| rel(b) <= MAX_BETA_SPREAD && inside(b.0))
            && hb.compressibility_share >= MIN_COMPRESSIBILITY_SHARE
    };
    // The valve: the frequency-domain fit's where it ran, continuous and seen directly in the
    // 80–305 Hz band (measured: 90 Hz read as 90.2 there and as 200 Hz on the time-domain grid
    // of a 40 kg tight cylinder; an ideal valve as ideal there, as 500 Hz on the grid).
    let valve_of = |hb: &BulkModulusFit| match hb.beta_e_pa {
        Some(_) => (hb.valve_natural_hz, hb.valve_damping),
        None => (valve_hz, zeta),
    };
    // The sampled pressure misses the force of its ripple between samples
    // (`freqresp::intersample_mass_kg`), which depends on the valve and β_e that the
    // frequency-domain fit finds from the mass: iterate to a mass and a valve that agree, from
    // the ideal valve's correction, the largest (from none, a light cylinder with an ideal valve
    // and a free delay settled at its uncorrected mass, 22 % low, with a 220 Hz valve).
    let ideal = PlantParams { valve_natural_hz: None, ..partial };
    partial.m_kg = sampled_mass.0 + crate::freqresp::intersample_mass_kg(&ideal, dt);
    let mut hb = fit_bulk_modulus(r, &partial, kq.0, opts);
    for _ in 0..INTERSAMPLE_ITERATIONS {
        let (valve_natural_hz, valve_damping) = valve_of(&hb);
        let beta_e_pa =
            if observable(&hb) { hb.beta_e_pa.expect("seen").0 } else { base.beta_e_pa };
        let seen = PlantParams { valve_natural_hz, valve_damping, beta_e_pa, ..partial };
        let m = sampled_mass.0 + crate::freqresp::intersample_mass_kg(&seen, dt);
        if (m - partial.m_kg).abs() <= INTERSAMPLE_TOLERANCE * m {
            break;
        }
        partial.m_kg = m;
        hb = fit_bulk_modulus(r, &partial, kq.0, opts);
    }
    let m = (partial.m_kg, sampled_mass.1);
    let beta = hb.beta_e_pa;
    let beta_observable = observable(&hb);

    let (valve_hz, zeta) = valve_of(&hb);
    let mut model = partial;
    model.valve_natural_hz = valve_hz;
    model.valve_damping = zeta;
    if beta_observable {
        model.beta_e_pa = beta.expect("observable").0;
    }
    Ok(Identified {
        model,
        flow_gain: kq,
        beta_e_pa: beta,
        beta_observable,
        compressibility_share: hb.compressibility_share,
        beta_misfit: hb.misfit,
        high_band: hb.clone(),
        ctl_m3ps_pa: ctl,
        m_kg: m,
        b_nspm: force.param(1),
        k_npm: force.param(2),
        coulomb_n: force.param(3),
        offset_n: -force.param(4).0,
        valve_natural_hz: valve_hz,
        valve_damping: zeta,
        delay_samples: delay,
        flow_misfit: flow.misfit,
        force_misfit: force.misfit,
        saturated_fraction: sat,
    })
}

/// Largest spread of β_e (relative) for it to be taken from a run: the issue's ±30 %. The
/// spread is wide by construction (β_e's profile over a free valve, damping and delay, even
/// where the delay is known); 20 % left the commissioning campaign's #15 and #17 at the base
/// with estimates of +4 and −3 % and spreads of 24 and 28 % (docs/commissioning.md).
pub const MAX_BETA_SPREAD: f64 = 0.3;

/// Least sensitivity of the model's high-band response to β_e for β_e to be taken from a run:
/// the RMS change of ln H over the excitation above `cutoff_hz` when β_e doubles. Below it,
/// the leakage C_tl (whose pressure pole C_tl·4β_e/V_t may lie above Nyquist) hides the
/// compressibility flow.
pub const MIN_COMPRESSIBILITY_SHARE: f64 = 0.05;

/// The excitation frequencies of `commission::EXPERIMENT` (Hz): where the measured response
/// is taken for β_e (a test in `commission` checks that the two agree).
pub const EXPERIMENT_HZ: [f64; 10] = [1.0, 2.3, 4.7, 9.1, 15.0, 25.0, 80.0, 125.0, 195.0, 305.0];

/// What the frequency-domain fit for β_e gave.
#[derive(Clone, Debug, PartialEq)]
pub struct BulkModulusFit {
    /// β_e (Pa) and its spread (half the range of β_e within one standard deviation of the
    /// least cost, from its profile).
    pub beta_e_pa: Option<(f64, f64)>,
    /// RMS change of ln H at the excitation above the cut-off when β_e doubles.
    pub compressibility_share: f64,
    /// RMS of |ln(H_measured / H_model)| at the excitation frequencies (0 = perfect).
    pub misfit: f64,
    /// The valve lag, damping and delay fitted with it (`None`: ideal).
    pub valve_natural_hz: Option<f64>,
    pub valve_damping: f64,
    /// Samples from the logged command to the flow (whole and fractional).
    pub delay_samples: f64,
}

/// The range of the β_e grid (Pa).
const BETA_GRID_PA: (f64, f64) = (1e8, 1e10);

/// β_e grid (Pa), log-spaced over [`BETA_GRID_PA`], 40 points a decade.
fn beta_grid() -> impl Iterator<Item = f64> {
    (0..=80).map(|i| BETA_GRID_PA.0 * 10f64.powf(i as f64 / 40.0))
}

/// β_e from the command → position response at the excitation frequencies, an output-error
/// fit in the frequency domain: the measured cross-spectral response
/// ([`crate::freqresp::measured_response`]) against the linearised eq. (1)
/// ([`crate::freqresp::linear_response`]) with everything but β_e, the valve's lag and the
/// delay fixed at the time-domain fit's values, and the Coulomb friction that fit found as a
/// measured force input (`F_c tanh(ẋ/v_s)` per command, through
/// [`crate::freqresp::force_response`]; left out, the model missed the response of a light
/// cylinder with 2 % friction by 0.20 RMS in ln H, with it 0.02); those are chosen by the least
/// Σ |ln(H_measured/H_model)|² over grids.
///
/// Why not the load-flow equation in the time domain: with the paper's leakage the pressure
/// pole C_tl·4β_e/V_t (about 6000 rad/s) lies above Nyquist, so the pressure answers each held
/// command within the sample and sampled pressures cannot tell C_tl·p_L from
/// (V_t/4β_e)·ṗ_L (tried: −40 % and +110 % on known plants). The position, filtered by the
/// mass, carries it: above the loop's bandwidth x/u depends on β_e through the term
/// (V_t/4β_e)·m·s³/A_p, tens of percent at 100–300 Hz (`commission::EXPERIMENT`'s components).
pub fn fit_bulk_modulus(
    r: &Record,
    model: &PlantParams,
    flow_gain: f64,
    opts: &IdentOptions,
) -> BulkModulusFit {
    let fr = ResponseFit::new(r, model, flow_gain, opts);
    let cost = |m: &PlantParams, delay: f64| fr.cost(m, delay);
    // Quarter samples, or the delay the bus fixes.
    let delays: Vec<f64> = match opts.delay_samples {
        Some(d) => vec![d],
        None => (0..=4 * MAX_DELAY).map(|d4| d4 as f64 / 4.0).collect(),
    };
    // The best grid point of each valve frequency, best first.
    let mut starts: Vec<(f64, PlantParams, f64)> = Vec::new();
    for &f_hz in &VALVE_GRID_HZ {
        let zetas: &[f64] = if f_hz.is_some() { &DAMPING_GRID } else { &[0.7] };
        let mut best: Option<(f64, PlantParams, f64)> = None;
        for &zeta in zetas {
            for &delay in &delays {
                for beta in beta_grid() {
                    let m = PlantParams {
                        beta_e_pa: beta,
                        valve_natural_hz: f_hz,
                        valve_damping: zeta,
                        ..*model
                    };
                    let c = cost(&m, delay);
                    if best.as_ref().is_none_or(|b| c < b.0) {
                        best = Some((c, m, delay));
                    }
                }
            }
        }
        starts.extend(best);
    }
    starts.sort_by(|a, b| a.0.total_cmp(&b.0));
    if fr.points() == 0 || starts.is_empty() {
        return BulkModulusFit {
            beta_e_pa: None,
            compressibility_share: 0.0,
            misfit: f64::INFINITY,
            valve_natural_hz: model.valve_natural_hz,
            valve_damping: model.valve_damping,
            delay_samples: 0.0,
        };
    }
    // The grid's best point starts a continuous refinement of β_e, the valve and the delay:
    // between grid steps (130, 160 Hz, ...) β_e compensated the valve (measured: a 150 Hz valve
    // read as 160 Hz with β_e 0.30 GPa for 1.05). The valve enters as its time constant 1/ω_v,
    // 0 = ideal, so the search passes through the ideal valve.
    // The delay is fixed where the bus fixes it (`opts.delay_samples`), here and in the spread.
    // y = [ln β_e, 1/ω_v (ms), ζ_v, delay, ln(C_tl/C_tl of the time-domain fit)]: the
    // leakage is free here too (a nuisance), its pressure pole seen directly in the pressure's
    // response (measured: the time-domain fit's C_tl 2.3 % low moved a 7.6 kg cylinder's β_e
    // −46 %, its valve +36 %).
    let at = |y: &[f64; 5]| -> (PlantParams, f64) {
        let tau_s = y[1].abs() * 1e-3;
        let m = PlantParams {
            beta_e_pa: y[0].exp().clamp(BETA_GRID_PA.0, BETA_GRID_PA.1),
            valve_natural_hz: (TAU * tau_s > IDEAL_VALVE_PERIODS * r.dt_s)
                .then(|| 1.0 / (TAU * tau_s)),
            valve_damping: y[2].clamp(DAMPING_GRID[0], 2.0 * DAMPING_GRID[2]),
            ctl_m3ps_pa: model.ctl_m3ps_pa * y[4].clamp(-LEAKAGE_RANGE, LEAKAGE_RANGE).exp(),
            ..*model
        };
        (m, opts.delay_samples.unwrap_or(y[3].clamp(0.0, MAX_DELAY as f64)))
    };
    let cost_y = |y: &[f64; 5]| {
        let (m, d) = at(y);
        cost(&m, d)
    };
    // From the best grid points of the REFINED_STARTS best valves: the cost can have two
    // basins, a slow valve with a stiff oil and a fast valve with a soft one (measured: a 3.3 kg
    // cylinder with a 212 Hz valve refined from the grid's best to 0.37 GPa and 330 Hz, cost
    // 31.5, beside 0.99 GPa and 209 Hz at 29.4).
    let refined: Vec<([f64; 5], f64)> = starts
        .iter()
        .take(REFINED_STARTS)
        .map(|(_, m0, delay0)| {
            let y0 = [
                m0.beta_e_pa.ln(),
                m0.valve_natural_hz.map_or(0.0, |f| 1e3 / (TAU * f)),
                m0.valve_damping,
                *delay0,
                0.0,
            ];
            crate::optimize::nelder_mead(cost_y, y0, [0.2, 0.1, 0.1, 0.25, 0.1], 1e-12, 1000)
        })
        .collect();
    let (y, c) = *refined.iter().min_by(|a, b| a.1.total_cmp(&b.1)).expect("a start");
    let (m, delay) = at(&y);
    // Spread: one standard deviation of β_e from its profile (the best cost over valve,
    // damping, delay and leakage, from each refined basin: one basin alone read a 134 Hz
    // valve as 183 Hz with β_e −46 % and a spread of 0, beside a basin at +2 % and 134 Hz of
    // nearly the same cost), over the grid's points within a factor 4 of the estimate. The
    // points are weighted by their variance, so the cost is a χ²; at the misfit's own scale,
    // c/(n − 5) per degree of freedom (n real residuals, 5 parameters), one standard deviation
    // is where the profile rises by that much.
    let threshold = c * (1.0 + 1.0 / (2 * fr.points()).saturating_sub(5).max(1) as f64);
    let mut profile: Vec<(f64, f64)> = beta_grid()
        .filter(|b| (b / m.beta_e_pa).ln().abs() <= 4f64.ln())
        .map(|b| {
            let at_b = |z: &[f64; 4]| {
                let (m, d) = at(&[b.ln(), z[0], z[1], z[2], z[3]]);
                cost(&m, d)
            };
            let best = refined
                .iter()
                .map(|(yr, _)| {
                    let z0 = [yr[1], yr[2], yr[3], yr[4]];
                    crate::optimize::nelder_mead(at_b, z0, [0.1, 0.1, 0.25, 0.1], 1e-12, 300).1
                })
                .fold(f64::INFINITY, f64::min);
            (b.ln(), best)
        })
        .collect();
    profile.push((m.beta_e_pa.ln(), c));
    profile.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (lo, hi) = profile_interval(&profile, threshold);
    // Sensitivity: ln H change above the cut-off when β_e doubles.
    let sens = fr.difference(
        &m,
        &PlantParams { beta_e_pa: 2.0 * m.beta_e_pa, ..m },
        delay,
        opts.cutoff_hz,
    );
    BulkModulusFit {
        beta_e_pa: Some((m.beta_e_pa, 0.5 * (hi.exp() - lo.exp()))),
        compressibility_share: sens,
        misfit: fr.misfit(&m, delay),
        valve_natural_hz: m.valve_natural_hz,
        valve_damping: m.valve_damping,
        delay_samples: delay,
    }
}

/// The range of ln β_e whose profile cost is within `threshold`, from `profile` (ln β_e, cost)
/// sorted by ln β_e: from the lowest to the highest point within, each end interpolated
/// linearly to where the cost crosses `threshold` towards its outer neighbour.
fn profile_interval(profile: &[(f64, f64)], threshold: f64) -> (f64, f64) {
    let inside: Vec<usize> = (0..profile.len()).filter(|&i| profile[i].1 <= threshold).collect();
    let (Some(&first), Some(&last)) = (inside.first(), inside.last()) else {
        return (0.0, 0.0);
    };
    let cross = |i: usize, j: usize| {
        let ((x0, c0), (x1, c1)) = (profile[i], profile[j]);
        x0 + (x1 - x0) * ((threshold - c0) / (c1 - c0)).clamp(0.0, 1.0)
    };
    let lo = if first > 0 { cross(first, first - 1) } else { profile[first].0 };
    let hi = if last + 1 < profile.len() { cross(last, last + 1) } else { profile[last].0 };
    (lo, hi)
}

/// The measured command → position and command → load pressure responses of a run, and what
/// the linear model needs beside the plant's parameters to be compared with them (the
/// frequency-domain fit's cost).
#[derive(Clone, Debug)]
struct ResponseFit {
    /// Command → position at the experiment's frequencies.
    measured: Vec<crate::freqresp::ResponsePoint>,
    /// Command → load pressure at those above the cut-off.
    measured_p: Vec<crate::freqresp::ResponsePoint>,
    /// The Coulomb friction's force per command at each point of `measured`, `measured_p`.
    friction_x: Vec<Complex<f64>>,
    friction_p: Vec<Complex<f64>>,
    /// Each point's weight in the cost (1/variance of ln H).
    weight_x: Vec<f64>,
    weight_p: Vec<f64>,
    /// The flow per volt at the run's pressures (m³/s/V).
    kqv: f64,
    /// The valve's mean flow-pressure coefficient over the run (m³/s/Pa).
    kc: f64,
    dt_s: f64,
}

impl ResponseFit {
    fn new(r: &Record, model: &PlantParams, flow_gain: f64, opts: &IdentOptions) -> Self {
        let freqs: Vec<f64> =
            opts.excitation_hz.iter().copied().filter(|f| *f < 0.45 / r.dt_s).collect();
        let measured = crate::freqresp::measured_response(r, &freqs);
        // The pressure's response where the compressibility flow shows: above the cut-off.
        // Below it the pressure is the small force of the spring, damping and friction.
        let high: Vec<f64> = freqs.iter().copied().filter(|f| *f > opts.cutoff_hz).collect();
        let measured_p = crate::freqresp::response_to_command(r, &r.p_l_pa, &high);
        // The Coulomb friction the time-domain fit found, as the force it puts on the piston
        // per command at each frequency (measured): the linear model then sees it as an input.
        let by_f = if model.coulomb_n > 0.0 {
            let mut friction = vec![0.0; r.x_m.len()];
            for g in r.stretches().into_iter().filter(|g| g.len() > 2) {
                let shape = coulomb_shape(&sign_velocity(&r.x_m[g.clone()], r.dt_s), opts);
                for (f, c) in friction[g].iter_mut().zip(shape) {
                    *f = model.coulomb_n * c;
                }
            }
            crate::freqresp::response_to_command(r, &friction, &freqs)
        } else {
            Vec::new()
        };
        let at = |pts: &[crate::freqresp::ResponsePoint]| -> Vec<Complex<f64>> {
            pts.iter()
                .map(|pt| {
                    by_f.iter().find(|q| q.f_hz == pt.f_hz).map_or(Complex::default(), |q| q.h)
                })
                .collect()
        };
        let (friction_x, friction_p) = (at(&measured), at(&measured_p));
        // The flow gain at the run's pressures, k_q · mean √(p_s − p_r − sgn(u) p_L), and the
        // valve's flow-pressure coefficient ∂Q_L/∂p_L = k_q |u| / (2 √(p_s − p_r − sgn(u) p_L))
        // averaged over the run: the open valve damps the hydraulic resonance like a leak
        // (left out, the 80 Hz response of a 51 kg cylinder near its 70 Hz resonance was missed
        // by 0.34 in ln|H| and its β_e taken as unobservable; with it, 1.050 GPa for 1.050).
        let drop = model.supply_drop_pa();
        let n = r.u_v.len().max(1) as f64;
        let (root, slope) = r.u_v.iter().zip(&r.p_l_pa).fold((0.0, 0.0), |(a, b), (u, p)| {
            let q = (drop - u.signum() * p).max(0.01 * drop).sqrt();
            (a + q / n, b + u.abs() / (2.0 * q * n))
        });
        let mut fit = Self {
            measured,
            measured_p,
            friction_x,
            friction_p,
            weight_x: Vec::new(),
            weight_p: Vec::new(),
            kqv: flow_gain * root,
            kc: flow_gain * slope,
            dt_s: r.dt_s,
        };
        fit.weigh(r, model, &freqs, &high);
        fit
    }

    /// Each point's weight, the inverse of its variance in ln H: the scatter of the response
    /// over [`RESPONSE_SEGMENTS`] parts of the run (the noise), the friction input's share of
    /// the model's response times [`FRICTION_INPUT_ERROR`] (a smooth tanh for a piston that
    /// sticks: a 3.3 kg cylinder with 1.7 % friction moved 15–25 % less at 195–305 Hz than the
    /// model with it, its pressure within 5 %), and [`RESPONSE_FLOOR`] for the linearisation.
    fn weigh(&mut self, r: &Record, model: &PlantParams, freqs: &[f64], high: &[f64]) {
        use crate::freqresp::{force_pressure_response, force_response, response_to_command};
        let m = self.with_valve_leak(model);
        let parts: Vec<Record> = (0..RESPONSE_SEGMENTS)
            .map(|i| {
                r.slice(
                    i * r.x_m.len() / RESPONSE_SEGMENTS..(i + 1) * r.x_m.len() / RESPONSE_SEGMENTS,
                )
            })
            .collect();
        let scatter =
            |whole: &[crate::freqresp::ResponsePoint], y: fn(&Record) -> &[f64], fs: &[f64]| {
                let by_part: Vec<Vec<crate::freqresp::ResponsePoint>> =
                    parts.iter().map(|q| response_to_command(q, y(q), fs)).collect();
                whole
                    .iter()
                    .map(|pt| {
                        let d: Vec<f64> = by_part
                            .iter()
                            .filter_map(|v| v.iter().find(|q| q.f_hz == pt.f_hz))
                            .map(|q| (q.h / pt.h).ln().norm_sqr())
                            .collect();
                        let k = d.len() as f64;
                        // The variance of the whole run's mean of k parts; none resolved: large.
                        if k >= 2.0 {
                            d.iter().sum::<f64>() / (k * (k - 1.0))
                        } else {
                            1.0
                        }
                    })
                    .collect::<Vec<f64>>()
            };
        let sx = scatter(&self.measured, |q| &q.x_m, freqs);
        let sp = scatter(&self.measured_p, |q| &q.p_l_pa, high);
        let weight = |var: f64, share: f64| {
            1.0 / (var + (FRICTION_INPUT_ERROR * share).powi(2) + RESPONSE_FLOOR.powi(2))
        };
        let weights = |pts: &[crate::freqresp::ResponsePoint],
                       var: &[f64],
                       friction: &[Complex<f64>],
                       response: fn(&PlantParams, f64) -> Complex<f64>| {
            pts.iter()
                .zip(var)
                .zip(friction)
                .map(|((pt, v), fu)| weight(*v, (fu * response(&m, pt.f_hz)).norm() / pt.h.norm()))
                .collect()
        };
        self.weight_x = weights(&self.measured, &sx, &self.friction_x, force_response);
        self.weight_p = weights(&self.measured_p, &sp, &self.friction_p, force_pressure_response);
    }

    /// `m` with the valve's flow-pressure coefficient added to its leakage: the linearisation's.
    fn with_valve_leak(&self, m: &PlantParams) -> PlantParams {
        PlantParams { ctl_m3ps_pa: m.ctl_m3ps_pa + self.kc, ..*m }
    }

    /// How many points (position and pressure) the cost sums.
    fn points(&self) -> usize {
        self.measured.len() + self.measured_p.len()
    }

    /// Σ |ln(H_measured/H_model)|² over the measured points for plant `m` and `delay` samples.
    fn cost(&self, m: &PlantParams, delay: f64) -> f64 {
        let (x, p) = self.model(m, delay);
        let ln = |meas: &[crate::freqresp::ResponsePoint], model: Vec<Complex<f64>>, w: &[f64]| {
            meas.iter()
                .zip(model)
                .zip(w)
                .map(|((pt, h), w)| w * (pt.h / h).ln().norm_sqr())
                .sum::<f64>()
        };
        ln(&self.measured, x, &self.weight_x) + ln(&self.measured_p, p, &self.weight_p)
    }

    /// RMS of |ln(H_measured/H_model)| over the points (unweighted).
    fn misfit(&self, m: &PlantParams, delay: f64) -> f64 {
        let (x, p) = self.model(m, delay);
        let pts = self.measured.iter().zip(x).chain(self.measured_p.iter().zip(p));
        let e: Vec<f64> = pts.map(|(pt, h)| (pt.h / h).ln().norm_sqr()).collect();
        (e.iter().sum::<f64>() / e.len().max(1) as f64).sqrt()
    }

    /// RMS of ln(H_b/H_a) over the points above the cut-off (both outputs): how much the
    /// measured responses can tell plant `b` from plant `a`.
    fn difference(&self, a: &PlantParams, b: &PlantParams, delay: f64, cutoff_hz: f64) -> f64 {
        let ((xa, pa), (xb, pb)) = (self.model(a, delay), self.model(b, delay));
        let high = |pt: &&crate::freqresp::ResponsePoint| pt.f_hz > cutoff_hz;
        let x = self.measured.iter().zip(xa.iter().zip(&xb)).filter(|(pt, _)| high(pt));
        let p = self.measured_p.iter().zip(pa.iter().zip(&pb));
        let d: Vec<f64> = x.chain(p).map(|(_, (a, b))| (b / a).ln().norm_sqr()).collect();
        (d.iter().sum::<f64>() / d.len().max(1) as f64).sqrt()
    }

    /// The linear model's responses at the measured points: position and pressure.
    fn model(&self, m: &PlantParams, delay: f64) -> (Vec<Complex<f64>>, Vec<Complex<f64>>) {
        use crate::freqresp::{force_pressure_response, force_response};
        use crate::freqresp::{linear_response, pressure_response};
        let m = &self.with_valve_leak(m);
        let x = self.measured.iter().zip(&self.friction_x).map(|(pt, fu)| {
            linear_response(m, self.kqv, delay, self.dt_s, pt.f_hz)
                + force_response(m, pt.f_hz) * fu
        });
        let p = self.measured_p.iter().zip(&self.friction_p).map(|(pt, fu)| {
            pressure_response(m, self.kqv, delay, self.dt_s, pt.f_hz)
                + force_pressure_response(m, pt.f_hz) * fu
        });
        (x.collect(), p.collect())
    }
}

/// Parts of the run whose scatter gives each response point's noise.
const RESPONSE_SEGMENTS: usize = 5;
/// Relative error of the friction input's response (its share of a point's variance).
const FRICTION_INPUT_ERROR: f64 = 0.5;
/// The linear model's own error in ln H at any point (its least standard deviation).
const RESPONSE_FLOOR: f64 = 0.01;

/// A least-squares fit: parameters, their standard deviations, residual.
#[derive(Clone, Debug)]
struct Fit {
    theta: DVector<f64>,
    sd: DVector<f64>,
    rss: f64,
    misfit: f64,
}

impl Fit {
    fn param(&self, i: usize) -> (f64, f64) {
        (self.theta[i], self.sd[i])
    }
}

/// `target ≈ Σ θ_j cols[j]`, columns scaled to unit norm for conditioning.
fn least_squares(cols: &[Vec<f64>], target: &[f64]) -> Fit {
    let (n, p) = (target.len(), cols.len());
    let scale: Vec<f64> = cols
        .iter()
        .map(|c| c.iter().map(|v| v * v).sum::<f64>().sqrt().max(f64::MIN_POSITIVE))
        .collect();
    let x = DMatrix::from_fn(n, p, |i, j| cols[j][i] / scale[j]);
    let y = DVector::from_column_slice(target);
    let xtx = x.transpose() * &x;
    let xty = x.transpose() * &y;
    let inv =
        xtx.clone().try_inverse().unwrap_or_else(|| DMatrix::from_element(p, p, f64::INFINITY));
    let theta_s = &inv * xty;
    let resid = &y - &x * &theta_s;
    let rss = resid.norm_squared();
    let mean = y.mean();
    let tss = y.iter().map(|v| (v - mean).powi(2)).sum::<f64>().max(f64::MIN_POSITIVE);
    let sigma2 = rss / (n.saturating_sub(p).max(1)) as f64;
    let theta = DVector::from_fn(p, |j, _| theta_s[j] / scale[j]);
    let sd = DVector::from_fn(p, |j, _| (sigma2 * inv[(j, j)]).max(0.0).sqrt() / scale[j]);
    Fit { theta, sd, rss, misfit: rss / tss }
}

/// The spool position in command units: a second-order lag of natural frequency `f_hz` and
/// damping `zeta` driven by the command held over each sample (`None`: the ideal valve).
fn valve_response(u: &[f64], f_hz: Option<f64>, zeta: f64, dt: f64) -> Vec<f64> {
    let Some(f) = f_hz else { return u.to_vec() };
    let w = 2.0 * std::f64::consts::PI * f;
    const SUB: usize = 20;
    let h = dt / SUB as f64;
    let (mut y, mut yd) = (u.first().copied().unwrap_or(0.0), 0.0);
    let mut out = Vec::with_capacity(u.len());
    for &uk in u {
        out.push(y);
        for _ in 0..SUB {
            // Semi-implicit Euler: stable for w·h < 2, here w·h ≤ 0.16.
            yd += h * (w * w * (uk - y) - 2.0 * zeta * w * yd);
            y += h * yd;
        }
    }
    out
}

/// The velocity whose sign the Coulomb friction takes (m/s): `x` filtered at `SIGN_CUTOFF_HZ`,
/// differentiated.
fn sign_velocity(x: &[f64], dt: f64) -> Vec<f64> {
    derivative(&filtfilt(x, SIGN_CUTOFF_HZ, dt), dt)
}

/// The Coulomb friction's shape `tanh(ẋ/v_s)` at each velocity (× F_c: the force).
fn coulomb_shape(v: &[f64], opts: &IdentOptions) -> Vec<f64> {
    v.iter().map(|v| (v / opts.stiction_velocity_mps).tanh()).collect()
}

/// Central differences (one-sided at the ends).
fn derivative(v: &[f64], dt: f64) -> Vec<f64> {
    let n = v.len();
    (0..n)
        .map(|k| match k {
            0 => (v[1] - v[0]) / dt,
            k if k == n - 1 => (v[k] - v[k - 1]) / dt,
            k => (v[k + 1] - v[k - 1]) / (2.0 * dt),
        })
        .collect()
}

/// Zero-phase second-order Butterworth low-pass (forward, then backward), started at rest on
/// the first and last values.
fn filtfilt(v: &[f64], cutoff_hz: f64, dt: f64) -> Vec<f64> {
    let k = (std::f64::consts::PI * cutoff_hz * dt).tan();
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let norm = 1.0 / (1.0 + k / q + k * k);
    let b0 = k * k * norm;
    let (b1, b2) = (2.0 * b0, b0);
    let a1 = 2.0 * (k * k - 1.0) * norm;
    let a2 = (1.0 - k / q + k * k) * norm;
    let pass = |input: &mut dyn Iterator<Item = f64>, first: f64| -> Vec<f64> {
        let (mut x1, mut x2, mut y1, mut y2) = (first, first, first, first);
        input
            .map(|x0| {
                let y0 = b0 * x0 + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
                (x2, x1, y2, y1) = (x1, x0, y1, y0);
                y0
            })
            .collect()
    };
    let Some(&first) = v.first() else { return Vec::new() };
    let fwd = pass(&mut v.iter().copied(), first);
    let last = *fwd.last().unwrap_or(&first);
    let mut back = pass(&mut fwd.iter().rev().copied(), last);
    back.reverse();
    back
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filtfilt_passes_slow_and_removes_fast_without_delay() {
        let dt = 1e-3;
        let slow: Vec<f64> =
            (0..4000).map(|k| (std::f64::consts::TAU * 2.0 * k as f64 * dt).sin()).collect();
        let fast: Vec<f64> = (0..4000)
            .map(|k| slow[k] + 0.5 * (std::f64::consts::TAU * 400.0 * k as f64 * dt).sin())
            .collect();
        let y = filtfilt(&fast, 60.0, dt);
        let err = (500..3500).map(|k| (y[k] - slow[k]).abs()).fold(0.0, f64::max);
        assert!(err < 0.01, "zero phase, 400 Hz removed: {err}");
    }

    #[test]
    fn least_squares_recovers_a_linear_model() {
        let a: Vec<f64> = (0..500).map(|k| (k as f64 * 0.1).sin()).collect();
        let b: Vec<f64> = (0..500).map(|k| (k as f64 * 0.037).cos() * 1e6).collect();
        let y: Vec<f64> = (0..500).map(|k| 3.0 * a[k] - 2e-6 * b[k]).collect();
        let f = least_squares(&[a, b], &y);
        assert!((f.theta[0] - 3.0).abs() < 1e-9 && (f.theta[1] + 2e-6).abs() < 1e-15, "{f:?}");
        assert!(f.misfit < 1e-12);
    }

    #[test]
    fn a_bad_run_is_refused_with_its_reason() {
        let base = PlantParams::nominal();
        let n = 5000;
        let still = Record {
            dt_s: 1e-3,
            x_m: vec![0.01; n],
            p_l_pa: vec![0.0; n],
            u_v: vec![0.0; n],
            breaks: Vec::new(),
        };
        assert!(matches!(
            identify(&still, &base, &IdentOptions::default()),
            Err(IdentError::TooLittleMotion(_))
        ));
        let rail = base.xv_max_m / base.ksv_mpv;
        let saturated = Record { u_v: vec![rail; n], ..still.clone() };
        let e = identify(&saturated, &base, &IdentOptions::default()).unwrap_err();
        assert!(matches!(e, IdentError::Saturated(p) if p > 99.0), "{e}");
        let short = Record {
            x_m: vec![0.0; 100],
            p_l_pa: vec![0.0; 100],
            u_v: vec![0.0; 100],
            dt_s: 1e-3,
            breaks: Vec::new(),
        };
        assert!(matches!(
            identify(&short, &base, &IdentOptions::default()),
            Err(IdentError::TooShort(_))
        ));
    }
}
