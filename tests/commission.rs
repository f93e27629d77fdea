//! tools/commission end to end on the daemon's sim bus (issue 10, items 3 and 4): the truth
//! (6 kg, C_d 0.7) only in `[sim.plant]`, the controller's `[model]` the paper's; the script
//! identifies, designs and validates with the paper's low demand.

use std::path::Path;
use std::process::Command;

#[test]
fn commission_identifies_designs_and_validates_a_hidden_cylinder() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("axis.toml");
    std::fs::write(
        &cfg,
        format!(
            "[bus]\nkind = \"sim\"\n[rt]\npolicy = \"best_effort\"\n[safety]\nmax_missed_periods = 0\n\
             [reference]\nkind = \"hold_present\"\n[sim]\ninitial_position_m = 0.0\n\
             [sim.plant]\nm_kg = 6.0\ncd = 0.7\n\
             [telemetry]\ninstance = \"cm{}\"\nroot_path = \"{}\"\n",
            std::process::id(),
            dir.path().join("iox").display()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let bin = Path::new(env!("CARGO_BIN_EXE_ehsd")).parent().unwrap();
    let o = Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/commission"))
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .args(["--seconds", "10", "--validate-seconds", "15", "--paper"])
        .arg("--bin")
        .arg(bin)
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{stdout}\n{stderr}");
    let last = stdout.lines().last().unwrap_or_default();
    assert!(last.starts_with("commission: PASS"), "{stdout}");
    // The commissioned config: the identified mass, the designed PPC, the truth kept.
    let c = ehsd::config::AxisConfig::from_file(&out.join("ehsd.toml")).unwrap();
    assert!((c.model.m_kg / 6.0 - 1.0).abs() <= 0.2, "{}", c.model.m_kg);
    assert_eq!(c.controller.kind, ehsd::control::ControllerKind::Ppc);
    assert_eq!(c.sim.plant.m_kg, 6.0);
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("Validation: max |e|"), "{report}");
    // The validation's own summary: no fault, the paper's demand tracked to 0.1 mm.
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("validate-status.json")).unwrap())
            .unwrap();
    assert!(st["tracking"]["max_abs_last_5s_m"].as_f64().unwrap() <= 1e-4, "{st}");
    assert!(st["tracking"]["samples"].as_u64().unwrap() > 5000, "{st}");

    // A config whose limits leave no room for the experiment is refused before anything runs.
    let tight = dir.path().join("tight.toml");
    let text = std::fs::read_to_string(&cfg).unwrap()
        + "[limits]\nposition_min_m = -0.003\nposition_max_m = 0.003\n";
    std::fs::write(&tight, text).unwrap();
    let o = Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/commission"))
        .arg("--config")
        .arg(&tight)
        .arg("--out")
        .arg(dir.path().join("out2"))
        .arg("--bin")
        .arg(bin)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("experiment config") && stderr.contains("limits"), "{stderr}");
}
