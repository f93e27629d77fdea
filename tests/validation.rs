//! One validation, everywhere (issue 11 item 3): what `--check-config` accepts cannot crash,
//! spin or fault the loop, and each refusal names the field. The same gain checks answer
//! `ehs-ctl gains --set` (daemon::command's tests and tests/daemon_commands.rs).

use std::process::Command;

use ehsd::config::AxisConfig;
use ehsd::control::{ControllerSpec, PiGains, PpcGains};
use ehsd::params::PlantParams;

const EHSD: &str = env!("CARGO_BIN_EXE_ehsd");

fn refused(toml: &str, names: &[&str]) {
    let e = AxisConfig::from_toml(toml).expect_err(&format!("accepted:\n{toml}"));
    for n in names {
        assert!(e.contains(n), "the error for\n{toml}\ndoes not name {n}: {e}");
    }
}

#[test]
fn pi_gains_are_checked_against_the_sampled_loop() {
    // The paper's PI gains (the default) pass, with room.
    let cfg = AxisConfig::from_toml("").unwrap();
    let margin =
        ehsd::analysis::pi_gain_margin(cfg.controller.pi, cfg.model, cfg.model, cfg.loop_.dt_s());
    assert!(margin > 3.0, "default PI margin {margin}");
    // kp = 1e12 latched pressure_limit within 20 cycles after "switched (bumpless)".
    refused("[controller.pi]\nkp_per_s = 1e12\n", &["controller.pi", "kp_per_s", "margin"]);
    // The margin scales with the gains: a gain just past it is refused, one below passes.
    let over = 150.0 * margin * 1.05;
    refused(&format!("[controller.pi]\nkp_per_s = {over}\nki_per_s2 = 10.0\n"), &["controller.pi"]);
    let under = 150.0 * margin / 1.6;
    AxisConfig::from_toml(&format!("[controller.pi]\nkp_per_s = {under}\n")).unwrap();
}

#[test]
fn the_pi_margin_grows_with_the_loop_rate() {
    let m = PlantParams::nominal();
    let g = PiGains::PAPER;
    let at = |hz: f64| ehsd::analysis::pi_gain_margin(g, m, m, 1.0 / hz);
    assert!(at(4000.0) > at(1000.0), "{} vs {}", at(4000.0), at(1000.0));
}

#[test]
fn hand_written_ppc_gains_that_set_gains_refuses_are_refused_by_the_config_too() {
    // The paper's gains: margin 0.10 at 1 kHz, pressure_limit at 16.6 s on the sim bus.
    let p = PpcGains::PAPER;
    let toml = format!("[controller.ppc]\nk1 = {}\nk2 = {}\nk3 = {}\n", p.k1, p.k2, p.k3);
    refused(&toml, &["controller.ppc", "gain margin"]);
    // And the same message as the command path.
    let spec = ControllerSpec {
        ppc: PpcGains { k1: p.k1, k2: p.k2, k3: p.k3, ..PpcGains::default() },
        ..ControllerSpec::default()
    };
    let m = PlantParams::nominal();
    let e = spec.check_ppc_margin(&m, &Default::default(), 1e-3).unwrap_err();
    assert!(AxisConfig::from_toml(&toml).unwrap_err().contains(&e), "{e}");
}

#[test]
fn numeric_keys_that_would_crash_or_spin_the_loop_are_refused() {
    refused("[rt]\nprefault_stack_bytes = 1073741824\n", &["rt.prefault_stack_bytes"]);
    refused("[loop]\npacing = \"sensor\"\nsensor_timeout_ms = 1e14\n", &["loop.sensor_timeout_ms"]);
    refused("[loop]\npacing = \"sensor\"\nsensor_timeout_ms = 0.1\n", &["loop.sensor_timeout_ms"]);
    AxisConfig::from_toml("[loop]\npacing = \"sensor\"\nsensor_timeout_ms = 50\n").unwrap();
    // rate_hz = 0 was reported as a telemetry.status_hz error.
    refused("[loop]\nrate_hz = 0\n", &["loop.rate_hz"]);
}

#[test]
fn limits_beyond_the_can_range_are_refused() {
    refused("[limits]\nposition_max_m = 1e6\n", &["limits.position_max_m", "can.position_limit_m"]);
    refused("[limits]\nposition_min_m = -1e6\n", &["limits.position_min_m"]);
    refused(
        "[limits]\npressure_max_pa = 1e12\n",
        &["limits.pressure_max_pa", "can.pressure_limit_pa"],
    );
    refused("[limits]\nsupply_max_pa = 1e12\n", &["limits.supply_max_pa"]);
}

#[test]
fn a_root_path_that_is_a_file_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("file");
    std::fs::write(&file, "x").unwrap();
    for p in [file.clone(), file.join("below")] {
        refused(
            &format!("[telemetry]\nroot_path = \"{}\"\n", p.display()),
            &["telemetry.root_path", "not a directory"],
        );
    }
    // Not there yet is fine (systemd's RuntimeDirectory creates it).
    AxisConfig::from_toml(&format!(
        "[telemetry]\nroot_path = \"{}\"\n",
        dir.path().join("new/iox2").display()
    ))
    .unwrap();
}

/// A 4 MiB prefault overflowed the loop thread's default 2 MiB stack: ehsd aborted (exit 134)
/// and under systemd restarted in a loop. The loop's stack is now sized for it.
#[test]
fn a_large_prefault_runs() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("ehsd.toml");
    let n = dir.path().file_name().unwrap().to_string_lossy().replace(['.', '/'], "");
    std::fs::write(
        &cfg,
        format!(
            "[rt]\nprefault_stack_bytes = 4194304\n[telemetry]\nenabled = false\ninstance = \"v{n}\"\nroot_path = \"{}/iox2\"\n",
            dir.path().display()
        ),
    )
    .unwrap();
    let o = Command::new(EHSD)
        .args(["--config", cfg.to_str().unwrap(), "--duration", "0.3"])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "exit {:?}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn references_the_loop_cannot_sample_or_the_cylinder_cannot_follow_are_refused() {
    let v_max = PlantParams::nominal().max_speed_mps();
    // 10 mm at 1 MHz was answered "ok".
    refused(
        "[reference]\nkind = \"sine\"\namplitude_m = 0.00001\nfrequency_hz = 1e6\n",
        &["reference", "Nyquist", "500 Hz"],
    );
    refused(
        "[reference]\nkind = \"sweep_linear\"\namplitude_m = 0.00001\nf0_hz = 1\nf1_hz = 600\nduration_s = 10\n",
        &["Nyquist"],
    );
    // The paper's valve is very large (x_vmax = 7.9 mm on a 24 mm window): its cylinder reaches
    // about 63 m/s. 50 mm at 400 Hz is 126 m/s.
    assert!((50.0..80.0).contains(&v_max), "{v_max}");
    let e = AxisConfig::from_toml(
        "[reference]\nkind = \"sine\"\namplitude_m = 0.05\nfrequency_hz = 400\n",
    )
    .unwrap_err();
    assert!(e.contains("m/s") && e.contains(&format!("{v_max:.3}")), "{e}");
    // Just below and just above the model's speed, by a ramp.
    let ramp =
        |r: f64| format!("[reference]\nkind = \"ramp\"\nrate_mps = {r}\nduration_s = 0.001\n");
    AxisConfig::from_toml(&ramp(0.9 * v_max)).unwrap();
    refused(&ramp(1.1 * v_max), &["reference", "m/s"]);
    // The paper's demands pass at 1 kHz.
    for kind in ["paper_low", "paper_high"] {
        AxisConfig::from_toml(&format!("[reference]\nkind = \"{kind}\"\n")).unwrap();
    }
}
