use ehsd::control::*;
use ehsd::estimator::*;
use ehsd::load::*;
use ehsd::params::*;
use ehsd::plant::*;
use ehsd::sim::*;
use std::f64::consts::PI;

fn paper(high: bool) -> impl FnMut(f64) -> Demand {
    let f = if high { [1.6, 0.8, 0.4] } else { [0.8, 0.4, 0.2] };
    move |t| {
        let mut d = Demand::default();
        for w in f.iter().map(|x| x * PI) {
            d.yd_m += 0.025 * (w * t).sin();
            d.yd_dot_mps += 0.025 * w * (w * t).cos();
            d.yd_ddot_mps2 -= 0.025 * w * w * (w * t).sin();
        }
        d
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let get = |k: &str, def: f64| args.iter().position(|a| a == k).map(|i| args[i + 1].parse().unwrap()).unwrap_or(def);
    let mut g = PpcGains::PAPER;
    g.k1 = get("--k1", g.k1);
    g.k2 = get("--k2", g.k2);
    g.k3 = get("--k3", g.k3);
    g.tau1_s = get("--tau1", g.tau1_s);
    g.tau2_s = get("--tau2", g.tau2_s);
    g.gamma = get("--gamma", g.gamma);
    g.rho.rho_inf = get("--rhoinf", g.rho.rho_inf);
    g.compensation = get("--comp", 0.0);
    let dt = get("--dt", 1e-3);
    let delay = get("--delay", 1.0) as u32;
    let dur = get("--dur", 20.0);
    let ps = get("--ps", 100.0) * BAR;
    let pi_only = args.iter().any(|a| a == "--pi");
    let ppc_only = args.iter().any(|a| a == "--ppc");
    let quant = !args.iter().any(|a| a == "--noquant");
    let ideal = args.iter().any(|a| a == "--ideal"); // true state feedback
    for unc in [false, true] {
        for high in [false, true] {
            for kind in ["ppc", "pi"] {
                if (pi_only && kind == "ppc") || (ppc_only && kind == "pi") { continue; }
                let model = PlantParams { ps_pa: ps, xv_max_m: get("--umax", 1612.2449) * 4.9e-6, ..PlantParams::nominal() };
                let truth = if unc { model.with_uncertainty(&Uncertainty::paper()) } else { model };
                let load = if unc { Load::from_spec(&LoadSpec::paper()).unwrap() } else { Load::None };
                let mut plant = Plant::new(truth, load, State::new(0.02, 0.0, 0.0));
                let mut est = Estimator::new(model, EstimatorTuning { delay_samples: delay, ..Default::default() }, dt);
                let _ = quant; let mut sensors = Bus::new(ehsd::can::Codec::new(ehsd::can::CanProtocol { valve_full_scale_v: get("--fs", 1612.0), ..Default::default() }).unwrap(), SensorNoise::default());
                let timing = Timing { dt_s: dt, delay_samples: delay };
                let m = if ideal {
                    ideal_run(&mut plant, kind, g, model, dt, dur, paper(high))
                } else if kind == "ppc" {
                    let mut c = PpcDsc::new(g, model);
                    let mut rows = Vec::new();
                    let m = run(&mut plant, &mut c, &mut est, &mut sensors, timing, dur, paper(high), |r| rows.push(*r));
                    if let Some(i) = args.iter().position(|a| a == "--csv") {
                        use std::io::Write;
                        let mut f = std::fs::File::create(format!("{}-{}-{}.csv", args[i+1], if high {"high"} else {"low"}, if unc {"unc"} else {"nom"})).unwrap();
                        writeln!(f, "t,yd,x1,x2,x3,u,e,rho,elo,ehi").unwrap();
                        for r in rows.iter().step_by(10) { writeln!(f, "{},{},{},{},{},{},{},{},{},{}", r.t_s, r.yd_m, r.x1_m, r.x2_mps, r.x3_pa, r.u_v, r.e_m, r.rho, r.e_lo_m, r.e_hi_m).unwrap(); }
                    }
                    m
                } else {
                    let mut c = Pi::new(PiGains::PAPER, &model);
                    run(&mut plant, &mut c, &mut est, &mut sensors, timing, dur, paper(high), |_| {})
                };
                println!("{:4} {:5} {:9} steady {:9.4} mm rms {:8.4} mm umax {:6.2} sat {:5.3} viol {:6} div {} dur {}",
                    kind, if high {"high"} else {"low"}, if unc {"uncertain"} else {"nominal"},
                    m.steady_max_error_m * 1e3, m.rms_error_m * 1e3, m.max_abs_u_v, m.saturated_fraction, m.envelope_violations, m.diverged, m.duration_s);
            }
        }
    }
}

fn ideal_run(plant: &mut Plant, kind: &str, g: PpcGains, model: PlantParams, dt: f64, dur: f64, mut dem: impl FnMut(f64) -> Demand) -> Metrics {
    let mut ppc = PpcDsc::new(g, model);
    let mut pi = Pi::new(PiGains::PAPER, &model);
    let n = (dur / dt).round() as u64;
    let mut steady: f64 = 0.0; let mut umax: f64 = 0.0; let mut viol = 0;
    for k in 0..n {
        let t = k as f64 * dt;
        let m = Measurement { x1_m: plant.x[0], x2_mps: plant.x[1], x3_pa: plant.x[2], ..Default::default() };
        let d = dem(t);
        let c = if kind == "ppc" { ppc.step(&m, &d, dt) } else { pi.step(&m, &d, dt) };
        let e = plant.x[0] - d.yd_m;
        if t > dur - 5.0 { steady = steady.max(e.abs()); }
        umax = umax.max(c.u_v.abs());
        if kind == "ppc" { let s = ppc.signals(); if e <= s.e_lo_m || e >= s.e_hi_m { viol += 1; } }
        plant.step(c.u_v, dt);
        if !plant.x[0].is_finite() || plant.x[0].abs() > 10.0 { return Metrics { diverged: true, steady_max_error_m: f64::INFINITY, duration_s: t, ..Default::default() }; }
    }
    Metrics { steady_max_error_m: steady, max_abs_u_v: umax, envelope_violations: viol, duration_s: dur, ..Default::default() }
}
