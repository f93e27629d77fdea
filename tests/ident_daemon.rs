//! The commissioning path on the daemon's sim bus (issue 10, item 4): the real ehsd runs the
//! identification experiment on a cylinder whose truth is only in `[sim.plant]`, the real
//! ehs-logger records it, and ehs-ident fits the plant from the MCAP file alone.

mod logger_common;

use std::process::{Command, Stdio};

use logger_common::*;
use serde_json::Value;

const EHSD: &str = env!("CARGO_BIN_EXE_ehsd");
const IDENT: &str = env!("CARGO_BIN_EXE_ehs-ident");

/// The truth (6 kg, C_d 0.7) is hidden from the controller's [model] (the paper's 1.739 kg,
/// C_d 0.62); the experiment's controller and reference are `ehs-ident experiment`'s.
const BENCH: &str = r#"
[bus]
kind = "sim"
[rt]
policy = "best_effort"
[safety]
start_enabled = true
max_missed_periods = 0
[sim]
initial_position_m = 0.0
[sim.plant]
m_kg = 6.0
cd = 0.7
"#;

#[test]
fn a_daemon_run_logged_by_ehs_logger_identifies_the_hidden_cylinder() {
    let daemon = ehsd::commission::experiment_config(BENCH).unwrap();
    let setup = Setup::with_daemon("ident", "flush_ms = 200", &daemon);
    let logger = setup.start_logger(&[], 0, "mcap");
    let o = Command::new(EHSD)
        .arg("--config")
        .arg(&setup.config)
        .args(["--duration", "12"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .expect("ehsd runs");
    assert!(o.status.success(), "ehsd: {}", String::from_utf8_lossy(&o.stderr));
    stop(logger);
    let files = setup.files("mcap");
    assert_eq!(files.len(), 1, "{files:?}");
    let model = setup.log_dir().join("model.toml");
    let o = Command::new(IDENT)
        .arg(&files[0])
        .arg("--config")
        .arg(&setup.config)
        .arg("--out")
        .arg(&model)
        .arg("--json")
        .arg("--plots")
        .arg(setup.log_dir().join("plots"))
        .output()
        .expect("ehs-ident runs");
    assert!(o.status.success(), "ehs-ident: {}", String::from_utf8_lossy(&o.stderr));
    // The report's PNGs: real images of the figure's size with something drawn on them.
    for name in ["bode.png", "overlay.png"] {
        let png = std::fs::read(setup.log_dir().join("plots").join(name)).expect(name);
        assert_eq!(&png[1..4], b"PNG", "{name}");
        let dim = |at: usize| u32::from_be_bytes(png[at..at + 4].try_into().unwrap());
        assert_eq!((dim(16), dim(20)), ehsd::ident_plot::SIZE_PX, "{name}: IHDR width, height");
        assert!(
            png.len() > 20_000,
            "{name}: {} bytes, a blank figure compresses to less",
            png.len()
        );
    }
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    let m = r["m_kg"]["value"].as_f64().unwrap();
    assert!((m / 6.0 - 1.0).abs() <= 0.2, "moving mass {m} kg, truth 6 kg: {r}");
    // The flow gain C_d w K_sv / √ρ of the truth: C_d 0.7, the paper's w, K_sv, ρ.
    let p = ehsd::params::PlantParams::nominal();
    let truth = 0.7 * p.w_m * p.ksv_mpv / p.oil_density_kgpm3.sqrt();
    let kq = r["flow_gain"]["value"].as_f64().unwrap();
    assert!((kq / truth - 1.0).abs() <= 0.1, "flow gain {kq:e}, truth {truth:e}: {r}");
    // Every enabled sample, in stretches between missed periods (a loaded host's stalls split
    // the 12 s run: its longest stretch was 2 s under load 8, 2026-12-17).
    assert!(r["samples"].as_u64().unwrap() >= 8000, "{r}");
    // The written [model] is a valid model section the daemon reads, with the fitted mass.
    let text = std::fs::read_to_string(&model).unwrap();
    // With gains designed for it: the fixed default gains may be refused for another cylinder
    // (the sampled-loop margin check of the config).
    let c = ehsd::config::AxisConfig::from_toml(&format!(
        "[reference]\nkind = \"hold_present\"\n[controller]\ndesign = \"auto\"\n{text}"
    ))
    .unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert!((c.model.m_kg - m).abs() < 1e-9 && (c.model.cd - 0.7).abs() < 0.07, "{text}");

    // Refused with the reason: a run with nothing moving.
    let still = Setup::with_daemon(
        "ident-still",
        "flush_ms = 200",
        "[bus]\nkind = \"sim\"\n[rt]\npolicy = \"best_effort\"\n[safety]\nstart_enabled = true\n\
         max_missed_periods = 0\n[reference]\nkind = \"hold_present\"\n",
    );
    let logger = still.start_logger(&[], 0, "mcap");
    let o = Command::new(EHSD)
        .arg("--config")
        .arg(&still.config)
        .args(["--duration", "4"])
        .output()
        .expect("ehsd runs");
    assert!(o.status.success());
    stop(logger);
    let o = Command::new(IDENT)
        .arg(&still.files("mcap")[0])
        .arg("--config")
        .arg(&still.config)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("too little excitation"), "{err}");
}
