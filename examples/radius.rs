use ehsd::analysis::{gain_margin, spectral_radius};
use ehsd::control::PpcGains;
use ehsd::params::*;
fn main() {
    let a: Vec<f64> = std::env::args().skip(1).map(|s| s.parse().unwrap()).collect();
    let mut g = PpcGains::PAPER;
    if a.len() >= 6 {
        g.k1 = a[0];
        g.k2 = a[1];
        g.k3 = a[2];
        g.gamma = a[3];
        g.tau1_s = a[4];
        g.tau2_s = a[4];
        g.compensation = a[5];
    }
    let dt = if a.len() >= 7 { a[6] } else { 1e-3 };
    let n = PlantParams::nominal();
    let u = n.with_uncertainty(&Uncertainty::paper());
    for rho in [0.95, 0.5, 0.2, 0.1, 0.05, 0.03] {
        println!(
            "| {rho} | {:.4} | {:.4} | {:.2} | {:.2} |",
            spectral_radius(g, n, n, rho, dt),
            spectral_radius(g, u, n, rho, dt),
            gain_margin(g, n, n, rho, dt),
            gain_margin(g, u, n, rho, dt)
        );
    }
}
