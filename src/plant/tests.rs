use super::cylinder::Cylinder;
use super::stepper::System;
use super::*;
use crate::params::{Uncertainty, BAR};
use std::f64::consts::TAU;

fn nominal(x0: State) -> Plant {
    Plant::new(PlantParams::nominal(), Load::None, x0)
}

#[test]
fn at_rest_stays_at_rest() {
    let mut p = nominal(State::zeros());
    for _ in 0..1000 {
        p.step(0.0, 1e-3);
    }
    assert_eq!(p.state(), State::zeros());
    let (pa, pb) = p.chamber_pressures_pa();
    assert_eq!(pa, pb);
}

/// A spread of states over every regime of the model: both spool directions, near the supply and
/// return pressures, over the relief's cracking pressure, at the cavitation knee, in contact with
/// either stop, with friction.
fn regimes() -> Vec<(PlantParams, [f64; 6], f64)> {
    let n = PlantParams::nominal();
    let rough = PlantParams {
        coulomb_n: 40.0,
        stribeck_n: 20.0,
        stribeck_velocity_mps: 0.01,
        valve_natural_hz: Some(150.0),
        ..n
    };
    vec![
        (n, [0.01, 0.05, 60.0e5, 40.0e5, 0.0, 0.0], 30.0),
        (n, [-0.03, -0.2, 30.0e5, 70.0e5, 0.0, 0.0], -200.0),
        (n, [0.02, 0.0, 99.9e5, 2.05e5, 0.0, 0.0], 1612.0),
        (n, [0.02, 0.0, 99.5e5, 0.1e5, 0.0, 0.0], -800.0),
        (n, [0.1205, 0.3, 98.5e5, 0.05e5, 0.0, 0.0], 1000.0),
        (n, [-0.1203, -0.1, 3.0e5, 99.0e5, 0.0, 0.0], -1000.0),
        (rough, [0.0, 0.002, 52.0e5, 50.0e5, 1e-4, 0.3], 10.0),
        (rough, [0.05, -0.00005, 45.0e5, 55.0e5, -2e-4, -0.1], -40.0),
    ]
}

#[test]
fn jacobian_matches_finite_differences() {
    for (params, mut y, u) in regimes() {
        if params.valve_natural_hz.is_none() {
            y[4] = (params.ksv_mpv * u).clamp(-params.xv_max_m, params.xv_max_m) * 0.99;
        }
        let cyl = Cylinder::of(&params);
        let load = Load::Sine { amplitude_n: 300.0, frequency_hz: 2.0 };
        let seg = load.segment(0.1, 1e-3);
        let sys = cylinder::LaggingValve { cyl: &cyl, load: seg, xv_demand_m: params.ksv_mpv * u };
        let (mut f, mut jac) = ([0.0; 6], [[0.0; 6]; 6]);
        sys.eval(2e-4, &y, &mut f, Some(&mut jac));
        let scale = [1e-6, 1e-7, 10.0, 10.0, 1e-8, 1e-5];
        for j in 0..6 {
            let (mut yp, mut ym) = (y, y);
            yp[j] += scale[j];
            ym[j] -= scale[j];
            let (mut fp, mut fm) = ([0.0; 6], [0.0; 6]);
            sys.eval(2e-4, &yp, &mut fp, None);
            sys.eval(2e-4, &ym, &mut fm, None);
            for i in 0..6 {
                let numeric = (fp[i] - fm[i]) / (2.0 * scale[j]);
                let tol = 1e-4 * numeric.abs().max(jac[i][j].abs()) + 1e-6 * (f[i].abs() + 1.0);
                assert!(
                    (numeric - jac[i][j]).abs() <= tol,
                    "state {y:?} u {u}: d f{i}/d y{j}: analytic {} numeric {numeric}",
                    jac[i][j]
                );
            }
        }
    }
}

#[test]
fn at_mid_stroke_the_derivative_is_eq1() {
    // With x1 = 0 and p_A + p_B = p_s + p_r the two chambers give eq. (1)'s ṗ_L exactly.
    let params = PlantParams::nominal().with_uncertainty(&Uncertainty::paper());
    let cyl = Cylinder::of(&params);
    for (u, pl, v) in [(3.0, 12.0e5, 0.01), (-40.0, -30.0e5, -0.2), (0.5, 80.0e5, 0.0)] {
        let (pa, pb) = cyl.chambers_for_load_pressure(pl);
        let c = cyl.core(&[0.0, v, pa, pb], cyl.spool_demand_m(u), 100.0, false);
        let d = eq1::derivative(&params, &State::new(0.0, v, pl), u, 100.0);
        assert!((c.f[1] - d[1]).abs() < 1e-9 * d[1].abs().max(1.0), "{} {}", c.f[1], d[1]);
        let dpl = c.f[2] - c.f[3];
        assert!((dpl - d[2]).abs() < 1e-9 * d[2].abs(), "ṗ_L {dpl} against eq. (1) {}", d[2]);
        // …and the sum p_A + p_B holds still.
        assert!((c.f[2] + c.f[3]).abs() < 1e-9 * d[2].abs(), "sum {}", c.f[2] + c.f[3]);
    }
}

/// 50 ms of the paper's uncertain plant under a varying command and the 500 N sine load.
fn small_signal_run(mut p: Plant) -> Plant {
    for k in 0..50 {
        let u = 3.0 * (k as f64 * 0.2).sin() + 1.0;
        p.step(u, 1e-3);
    }
    p
}

fn uncertain(x0: State, valve_natural_hz: Option<f64>) -> Plant {
    let params = PlantParams {
        valve_natural_hz,
        ..PlantParams::nominal().with_uncertainty(&Uncertainty::paper())
    };
    Plant::new(params, Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 }, x0)
}

#[test]
fn small_signals_are_as_accurate_as_the_rk4_plant() {
    // The check, against a 1 µs reference: ≤ 1 nm and ≤ 100 Pa after 50 ms, with the
    // paper's ideal valve and with a spool lag (whose centre crossings are kinks of the flow).
    let x0 = State::new(0.02, 0.0, 0.0);
    for valve in [None, Some(80.0), Some(250.0)] {
        let reference = small_signal_run(
            uncertain(x0, valve).with_max_substep(1e-6).with_tolerance_scale(1e-3),
        );
        let p = small_signal_run(uncertain(x0, valve));
        let (ex, ep) = (
            (p.position_m() - reference.position_m()).abs(),
            (p.load_pressure_pa() - reference.load_pressure_pa()).abs(),
        );
        assert!(ex < 1e-9, "valve {valve:?}: position error {ex} m");
        assert!(ep < 100.0, "valve {valve:?}: load pressure error {ep} Pa");
        let s = p.stats();
        assert!(s.forced == 0 && s.implicit == 0, "{s:?}");
        assert_eq!(s.kinks > 0, valve.is_some(), "{s:?}");
    }
}

#[test]
fn stepping_allocates_nothing() {
    // ehs-plant and the daemon's sim bus step the plant inside their real-time loops.
    let mut p = uncertain(State::new(0.02, 0.0, 0.0), Some(150.0));
    assert_no_alloc::reset_violation_count();
    assert_no_alloc::assert_no_alloc(|| {
        for k in 0..200 {
            p.step(if k < 100 { 3.0 } else { 1612.0 }, 1e-3);
        }
    });
    assert_eq!(assert_no_alloc::violation_count(), 0);
}

#[test]
fn small_strokes_follow_eq1() {
    // Around mid-stroke (|x1| ≤ 0.1 mm, volumes within 0.1 % of V_0) the two-chamber plant and
    // eq. (1) agree to the volume change: the model reduces to eq. (1).
    let params = PlantParams::nominal().with_uncertainty(&Uncertainty::paper());
    let load = Load::Sine { amplitude_n: 1.0, frequency_hz: 5.0 };
    let mut two = Plant::new(params, load.clone(), State::zeros());
    let mut one = Eq1Plant::new(params, load, State::zeros());
    let (mut max_x, mut max_dx, mut max_dp, mut max_p) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for k in 0..200 {
        let u = 5e-4 * (k as f64 * 0.07).sin();
        two.step(u, 1e-3);
        one.step(u, 1e-3);
        max_x = max_x.max(one.x[0].abs());
        max_p = max_p.max(one.x[2].abs());
        max_dx = max_dx.max((two.position_m() - one.x[0]).abs());
        max_dp = max_dp.max((two.load_pressure_pa() - one.x[2]).abs());
    }
    assert!(max_x > 1e-5 && max_x < 1e-4, "stroke {max_x} m");
    assert!(max_dx < 2e-3 * max_x, "position differs by {max_dx} m of {max_x} m");
    assert!(max_dp < 2e-3 * max_p, "p_L differs by {max_dp} Pa of {max_p} Pa");
}

#[test]
fn constant_opening_gives_the_flow_equation_velocity() {
    // As for eq. (1): with K = 0 the piston settles at v = K_q u / (1 + C_tl b/A_p²), up to the
    // change of √(p_s − p_L) and of the chamber volumes along the way.
    let params = PlantParams { k_npm: 0.0, ..PlantParams::nominal() };
    let mut p = Plant::new(params, Load::None, State::zeros());
    let u = 2.0;
    for _ in 0..200 {
        p.step(u, 1e-3);
    }
    let kq = params.velocity_gain_mps_per_v() * u;
    let with_leak = kq / (1.0 + params.ctl_m3ps_pa * params.b_nspm / params.ap_m2.powi(2));
    let v = p.velocity_mps();
    assert!((v - with_leak).abs() < 0.005 * with_leak, "v = {v}, predicted {with_leak}");
}

/// Full opening from rest into the + stop: the check of the issue at every 0.1 ms.
fn slam(params: PlantParams, u: f64, duration_s: f64, mut each: impl FnMut(&Plant)) -> Plant {
    let mut p = Plant::new(params, Load::None, State::new(0.02, 0.0, 0.0));
    for _ in 0..(duration_s / 1e-4).round() as usize {
        p.step(u, 1e-4);
        each(&p);
    }
    p
}

#[test]
fn a_full_opening_slam_into_the_stop_stays_physical() {
    for params in [
        PlantParams::nominal(),
        PlantParams::nominal().with_uncertainty(&Uncertainty::paper()),
        PlantParams { valve_natural_hz: Some(100.0), coulomb_n: 50.0, ..PlantParams::nominal() },
        PlantParams { m_kg: 60.0, dead_volume_m3: Some(1e-6), ..PlantParams::nominal() },
    ] {
        let cyl = Cylinder::of(&params);
        let relief = cyl.relief_pa();
        let u_max = params.u_max_v();
        for u in [u_max, -u_max] {
            // The net force on the piston is at most A_p·relief, so over one stroke from rest it
            // can gain at most that times the stroke: a bound on kinetic plus contact energy.
            let stroke = params.stroke_max_m - params.stroke_min_m;
            let e_max = params.ap_m2 * relief * stroke + 0.5 * params.k_npm * stroke * stroke;
            // A stop penetrated by at most what that energy (or the static force) can push.
            let depth = (2.0 * e_max / params.stop_stiffness_npm).sqrt()
                + params.ap_m2 * relief / params.stop_stiffness_npm;
            let mut seen_stop = false;
            slam(params, u, 0.3, |p| {
                let (pa, pb) = p.chamber_pressures_pa();
                assert!(p.is_finite(), "{params:?}");
                assert!((0.0..=relief).contains(&pa) && (0.0..=relief).contains(&pb), "{pa} {pb}");
                let x = p.position_m();
                assert!(
                    x <= params.stroke_max_m + depth && x >= params.stroke_min_m - depth,
                    "x1 = {x} (depth {depth})"
                );
                let over = (x - params.stroke_max_m).max(params.stroke_min_m - x).max(0.0);
                let e = 0.5 * params.m_kg * p.velocity_mps().powi(2)
                    + 0.5 * params.stop_stiffness_npm * over * over;
                assert!(e <= e_max, "energy {e} J > {e_max} J at t = {}", p.t_s);
                assert!(p.spool_m().abs() <= params.xv_max_m);
                seen_stop |= over > 0.0;
            });
            assert!(seen_stop, "the slam reaches the stop");
        }
    }
}

#[test]
fn large_signals_converge_to_a_reference() {
    // The measurement: a constant full opening from rest for 50 ms, where RK4 at 125 µs
    // gave p_L = −726 MPa. Against a 1 µs-capped, tighter reference.
    let params = PlantParams::nominal();
    let run = |p: Plant| {
        let mut p = p;
        for _ in 0..50 {
            p.step(params.u_max_v(), 1e-3);
        }
        p
    };
    let x0 = State::new(0.02, 0.0, 0.0);
    let reference =
        run(Plant::new(params, Load::None, x0).with_max_substep(1e-6).with_tolerance_scale(1e-3));
    let p = run(Plant::new(params, Load::None, x0));
    let (x, v, pl) = (p.position_m(), p.velocity_mps(), p.load_pressure_pa());
    assert!((x - reference.position_m()).abs() < 1e-6, "{x} vs {}", reference.position_m());
    assert!((v - reference.velocity_mps()).abs() < 1e-3, "{v} vs {}", reference.velocity_mps());
    assert!(
        (pl - reference.load_pressure_pa()).abs() < 0.01 * BAR,
        "{pl} vs {}",
        reference.load_pressure_pa()
    );
}

/// |R(z)| of the Dormand–Prince 5(4) step (its fifth-order solution) on y' = λy, z = hλ.
fn dopri_growth(z: nalgebra::Complex<f64>) -> f64 {
    let mut r = nalgebra::Complex::new(1.0 / 600.0, 0.0);
    for c in [1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        r = r * z + c;
    }
    r.norm()
}

/// The largest growth per step of the explicit step at its stability limit h = 3/stiffness over
/// the Jacobian's decaying eigenvalues with damping ratio ≥ `min_zeta` (the nearly undamped ones
/// are stable for no explicit step; the error control alone governs there).
fn explicit_growth_at_limit<const N: usize>(
    jac: &[[f64; N]; N],
    stiffness: f64,
    min_zeta: f64,
) -> f64 {
    let m = nalgebra::DMatrix::from_fn(N, N, |i, j| jac[i][j]);
    let h = crate::plant::stepper::EXPLICIT_STABILITY / stiffness;
    m.complex_eigenvalues()
        .iter()
        .filter(|l| l.re < -min_zeta * l.norm())
        .map(|l| dopri_growth(l * h))
        .fold(0.0, f64::max)
}

/// Cylinders across the campaign's envelope, ideal and lagging valves, with friction.
fn envelope_plants() -> Vec<PlantParams> {
    let n = PlantParams::nominal();
    let u = n.with_uncertainty(&Uncertainty::paper());
    let with =
        |m_kg: f64, leak: f64, ps_bar: f64, valve: Option<f64>, coulomb_n: f64| PlantParams {
            m_kg,
            ctl_m3ps_pa: n.ctl_m3ps_pa * leak,
            ps_pa: ps_bar * BAR,
            valve_natural_hz: valve,
            coulomb_n,
            ..n
        };
    vec![
        n,
        u,
        with(60.0, 0.01, 70.0, Some(80.0), 20.0),
        with(1.7, 0.01, 210.0, None, 0.0),
        with(1.7, 1.0, 210.0, Some(400.0), 50.0),
        with(20.0, 0.1, 150.0, Some(250.0), 0.0),
        with(5.0, 0.03, 100.0, None, 30.0),
    ]
}

#[test]
fn the_explicit_step_is_stable_where_it_is_taken() {
    // Along small and large signals (a slow sine of 1 % of the valve, then ±50 % every 50 ms into
    // the stops), the step the stiffness estimate allows keeps every decaying mode with damping
    // ratio ≥ 0.02 inside Dormand–Prince's stability region. A plain |λ| bound (ω alone for the
    // oscillator) does not: checked below on the same states.
    let (mut worst, mut worst_plain) = (0.0f64, 0.0f64);
    for params in envelope_plants() {
        let cyl = Cylinder::of(&params);
        let load = Load::Sine { amplitude_n: 0.3 * params.ap_m2 * params.ps_pa, frequency_hz: 1.0 };
        let mut p = Plant::new(params, load.clone(), State::new(0.02, 0.0, 0.0));
        for k in 0..400u32 {
            let u = if k < 200 {
                0.01 * params.u_max_v() * (TAU * 5.0 * k as f64 * 1e-3).sin()
            } else if (k / 50) % 2 == 0 {
                0.5 * params.u_max_v()
            } else {
                -0.5 * params.u_max_v()
            };
            p.step(u, 1e-3);
            let seg = load.segment(p.t_s, 1e-3);
            if params.valve_natural_hz.is_some() {
                let sys = cylinder::LaggingValve {
                    cyl: &cyl,
                    load: seg,
                    xv_demand_m: params.ksv_mpv * u,
                };
                let (mut f, mut jac) = ([0.0; 6], [[0.0; 6]; 6]);
                sys.eval(0.0, &p.y, &mut f, Some(&mut jac));
                worst = worst.max(explicit_growth_at_limit(&jac, sys.stiffness(&jac), 0.02));
            } else {
                let y4 = [p.y[0], p.y[1], p.y[2], p.y[3]];
                let sys = cylinder::IdealValve { cyl: &cyl, load: seg, xv_m: p.y[4] };
                let (mut f, mut j4) = ([0.0; 4], [[0.0; 4]; 4]);
                sys.eval(0.0, &y4, &mut f, Some(&mut j4));
                worst = worst.max(explicit_growth_at_limit(&j4, sys.stiffness(&j4), 0.02));
                // The same states with the oscillator's modulus alone.
                let (s, omega) = Cylinder::piston_rates(&j4);
                let plain = s.max(omega) + j4[1][1].abs();
                worst_plain = worst_plain.max(explicit_growth_at_limit(&j4, plain, 0.02));
            }
        }
    }
    assert!(worst <= 1.0 + 1e-9, "growth {worst} per step at the estimated limit");
    assert!(worst_plain > 1.0 + 1e-6, "the plain bound was expected to miss ({worst_plain})");
}
