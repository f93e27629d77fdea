use ehsd::control::*;
use ehsd::estimator::*;
use ehsd::load::Load;
use ehsd::params::*;
use ehsd::plant::*;
use ehsd::reference::*;
use rand::{Rng, SeedableRng};
fn main() {
    let args: Vec<f64> = std::env::args().skip(1).map(|s| s.parse().unwrap()).collect();
    let (jit, comp) = (args[0], args[1]);
    let model = PlantParams::nominal();
    for unc in [false, true] {
        let truth = if unc { model.with_uncertainty(&Uncertainty::paper()) } else { model };
        let load =
            if unc { Load::Sine { amplitude_n: 500.0, frequency_hz: 1.0 } } else { Load::None };
        let mut plant = Plant::new(truth, load, State::new(0.02, 0.0, 0.0));
        let g = PpcGains { compensation: comp, ..PpcGains::default() };
        let mut c = PpcDsc::new(g, model);
        let mut est = Estimator::new(model, EstimatorTuning::default(), 1e-3);
        let r = Reference::new(&ReferenceSpec {
            blend_s: 0.0,
            ..ReferenceSpec::new(Waveform::PaperLow {})
        })
        .unwrap();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let mut last = plant.sensors();
        let mut maxe: f64 = 0.0;
        let mut div = false;
        for k in 0..20000 {
            let now = plant.sensors();
            let m = est.estimate(&SensorSample {
                position_m: last.position_m,
                p_a_pa: last.p_a_pa,
                p_b_pa: last.p_b_pa,
            });
            let d = r.sample(k as f64 * 1e-3);
            let cmd = c.step(&m, &d, 1e-3);
            let u = cmd.u_v;
            est.applied(u, cmd.friction_n);
            last = now;
            let dt = 1e-3 * (1.0 + jit * (2.0 * rng.random::<f64>() - 1.0));
            plant.step(u, dt);
            if k > 15000 {
                maxe = maxe.max((plant.position_m() - d.yd_m).abs());
            }
            if !plant.is_finite() || plant.at_end_stop() {
                div = true;
                println!("diverged at {k}");
                break;
            }
        }
        println!("jitter {jit} comp {comp} unc {unc}: steady {:.4} mm div {div}", maxe * 1e3);
    }
}
