//! The `ehs-sim` binary end to end, and the shipped scenario files in config/scenarios/.

use ehsd::control::ControllerKind;
use ehsd::load::Load;
use ehsd::reference::Reference;
use ehsd::report::{GainSet, PaperCase};
use ehsd::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ehs_sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ehs-sim")).args(args).output().expect("ehs-sim runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).unwrap()
}

fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios")
}

const REQUIRED_KEYS: [&str; 11] = [
    "controller",
    "demand",
    "plant",
    "steady_max_error_m",
    "rms_error_m",
    "max_abs_u",
    "saturated_fraction",
    "envelope_violations",
    "duration_s",
    "paper_steady_error_m",
    "diverged",
];

#[test]
fn paper_json_has_eight_cases_and_ppc_beats_pi_in_each_pair() {
    let o = ehs_sim(&["paper", "--json", "--duration", "6"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 8);
    for j in &lines {
        for k in REQUIRED_KEYS {
            assert!(j.get(k).is_some(), "missing {k} in {j}");
        }
        assert_eq!(j["duration_s"].as_f64().unwrap(), 6.0);
        assert_eq!(j["diverged"], false, "{j}");
    }
    let get = |c: &str, d: &str, p: &str| {
        let hits: Vec<_> = lines
            .iter()
            .filter(|j| j["controller"] == c && j["demand"] == d && j["plant"] == p)
            .collect();
        assert_eq!(hits.len(), 1, "{c} {d} {p}");
        hits[0].clone()
    };
    for d in ["low", "high"] {
        for p in ["nominal", "uncertain"] {
            let (ppc, pi) = (get("ppc", d, p), get("pi", d, p));
            let (e_ppc, e_pi) = (
                ppc["steady_max_error_m"].as_f64().unwrap(),
                pi["steady_max_error_m"].as_f64().unwrap(),
            );
            assert!(e_ppc < e_pi, "{d}/{p}: PPC {e_ppc} m is not better than PI {e_pi} m");
        }
    }
    // The paper's own figure is carried along for comparison.
    assert_eq!(get("pi", "high", "nominal")["paper_steady_error_m"].as_f64().unwrap(), 2e-3);
    assert_eq!(get("ppc", "low", "nominal")["paper_steady_error_m"].as_f64().unwrap(), 1e-5);
}

#[test]
fn paper_table_lists_every_case_next_to_the_paper_figure() {
    let o = ehs_sim(&["paper", "--duration", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let rows: Vec<&str> =
        text.lines().filter(|l| l.starts_with("ppc ") || l.starts_with("pi ")).collect();
    assert_eq!(rows.len(), 8, "{text}");
    let row = rows
        .iter()
        .find(|l| l.contains("uncertain") && l.starts_with("pi ") && l.contains("high"))
        .unwrap();
    // paper column: PI uncertain is 5 mm; figure 9.
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cols[4], "5", "{row}");
    assert_eq!(*cols.last().unwrap(), "9", "{row}");
}

#[test]
fn paper_gains_option_selects_the_continuous_time_gains() {
    let o = ehs_sim(&["paper", "--json", "--duration", "2", "--gains", "paper"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let sampled = ehs_sim(&["paper", "--json", "--duration", "2"]);
    let ppc_err = |out: &Output| -> Vec<Option<f64>> {
        stdout(out)
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|j| j["controller"] == "ppc")
            .map(|j| {
                assert!(["paper", "sampled", "auto"].iter().any(|g| j["gains"] == *g));
                j["rms_error_m"].as_f64()
            })
            .collect()
    };
    let auto = ehs_sim(&["paper", "--json", "--duration", "2", "--gains", "auto"]);
    assert!(auto.status.success(), "{}", stderr(&auto));
    assert!(stdout(&auto)
        .lines()
        .filter(|l| l.contains("\"ppc\""))
        .all(|l| l.contains("\"auto\"")));
    let (p, s) = (ppc_err(&o), ppc_err(&sampled));
    assert_eq!(p.len(), 4);
    assert_ne!(p, s, "--gains paper ran the same gains as the default");
    assert_ne!(ppc_err(&auto), s, "--gains auto ran the same gains as the default");
    let bad = ehs_sim(&["paper", "--gains", "fast"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("sampled"), "{}", stderr(&bad));
}

#[test]
fn bad_scenario_files_exit_2_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    for (text, field) in [
        ("[plant]\nbeta = 3\n", "beta"),
        ("[timing]\ndt_s = -1.0\n", "timing.dt_s"),
        ("[controller.ppc]\nk2 = 0.0\n", "k2"),
        ("[reference]\nkind = \"sine\"\namplitude_m = 0.01\n", "frequency_hz"),
        ("duration_s = \"long\"\n", "duration_s"),
    ] {
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, text).unwrap();
        let o = ehs_sim(&["run", "--scenario", p.to_str().unwrap()]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(field), "{text}: stderr does not name {field}: {err}");
        assert!(err.contains("bad.toml"), "{err}");
        assert!(
            !err.contains("panicked") && !err.contains("Parse {") && !err.contains("backtrace"),
            "{err}"
        );
        assert!(o.stdout.is_empty());
    }
    let o = ehs_sim(&["run", "--scenario", "/nonexistent/x.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/x.toml"), "{}", stderr(&o));
}

#[test]
fn run_csv_has_the_exact_header_and_one_row_per_sample() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("trace.csv");
    let scenario = scenarios_dir().join("paper-ppc-low-nominal.toml");
    let o = ehs_sim(&[
        "run",
        "--scenario",
        scenario.to_str().unwrap(),
        "--duration",
        "0.5",
        "--csv",
        csv.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(j["duration_s"].as_f64().unwrap(), 0.5);
    assert_eq!(j["controller"], "ppc");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,yd,x1,x2,x3,u,e,rho"));
    let rows: Vec<Vec<f64>> =
        lines.map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 500, "0.5 s at dt = 1 ms");
    assert!(rows.iter().all(|r| r.len() == 8));
    // SI units: t in s, x1(0) = 20 mm = 0.02 m, e = x1 − yd, rho(0) = 0.95.
    assert_eq!(rows[0][0], 0.0);
    assert!((rows[499][0] - 0.499).abs() < 1e-9);
    assert_eq!(rows[0][2], 0.02);
    assert!((rows[0][7] - 0.95).abs() < 1e-9);
    for r in &rows {
        assert!((r[6] - (r[2] - r[1])).abs() < 1e-12, "e != x1 - yd in {r:?}");
    }
}

#[test]
fn standstill_holds_and_rho_reaches_rho_inf() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("s.csv");
    let scenario = scenarios_dir().join("standstill.toml");
    let o = ehs_sim(&[
        "run",
        "--scenario",
        scenario.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 1 + 60_000);
    let last: Vec<f64> =
        text.lines().last().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    assert!((last[7] - 0.03).abs() < 1e-6, "rho(60 s) = {}", last[7]);
    assert!((last[1] - 0.010).abs() < 1e-12, "demand held at 10 mm, got {}", last[1]);
    let j: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(j["envelope_violations"], 0);
    assert!(j["steady_max_error_m"].as_f64().unwrap() < 3e-3 * 0.1, "{j}");
}

#[test]
fn plots_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let plots = dir.path().join("figs");
    let o = ehs_sim(&["paper", "--duration", "1", "--plot-dir", plots.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut names: Vec<String> = std::fs::read_dir(&plots)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names.len(), 8, "{names:?}");
    assert_eq!(names[0], "fig03-pi-low-nominal.png");
    assert_eq!(names[7], "fig10-ppc-high-uncertain.png");
    for n in &names {
        assert_eq!(&std::fs::read(plots.join(n)).unwrap()[1..4], b"PNG", "{n}");
    }
    let png = dir.path().join("one.png");
    let scenario = scenarios_dir().join("paper-pi-low-nominal.toml");
    let o = ehs_sim(&[
        "run",
        "--scenario",
        scenario.to_str().unwrap(),
        "--duration",
        "1",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    // Without a font the plot is still drawn, unlabelled, with a warning.
    let plain = dir.path().join("plain.png");
    let o = Command::new(env!("CARGO_BIN_EXE_ehs-sim"))
        .env("EHS_SIM_FONT", "none")
        .args([
            "run",
            "--scenario",
            scenario.to_str().unwrap(),
            "--duration",
            "1",
            "--plot",
            plain.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("no TTF font"), "{}", stderr(&o));
    assert_eq!(&std::fs::read(&plain).unwrap()[1..4], b"PNG");
}

#[test]
fn help_explains_each_subcommand() {
    let o = ehs_sim(&["--help"]);
    assert!(o.status.success());
    let h = stdout(&o);
    assert!(h.contains("paper") && h.contains("run"), "{h}");
    let h = stdout(&ehs_sim(&["paper", "--help"]));
    for opt in
        ["--duration", "--gains", "--plot-dir", "--json", "sampled", "paper", "auto", "Section 4"]
    {
        assert!(h.contains(opt), "paper --help lacks {opt}: {h}");
    }
    let h = stdout(&ehs_sim(&["run", "--help"]));
    for opt in ["--scenario", "--duration", "--csv", "--plot", "--json", "t,yd,x1,x2,x3,u,e,rho"] {
        assert!(h.contains(opt), "run --help lacks {opt}: {h}");
    }
}

/// The shipped paper files must be exactly the built-in cases, so the two cannot drift.
#[test]
fn shipped_paper_files_are_the_built_in_cases() {
    let cases = PaperCase::all();
    std::thread::scope(|s| {
        for case in &cases {
            s.spawn(move || {
                let path = scenarios_dir().join(format!("{}.toml", case.name()));
                let file = Scenario::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
                let builtin = case.scenario(GainSet::Sampled, 20.0);
                // The keys a file writes are recorded (they override a design); the gains
                // they give are compared with the rest.
                let mut file = file;
                file.controller.ppc_keys = Default::default();
                assert_eq!(
                    file,
                    Scenario::paper(case.controller, case.demand, case.plant),
                    "{}",
                    path.display()
                );
                assert_eq!(file, builtin, "{}", path.display());
                let (a, b) = (file.run(|_| {}).unwrap(), builtin.run(|_| {}).unwrap());
                assert_eq!(a, b, "{}", path.display());
                assert!(!a.diverged);
                if case.controller == ControllerKind::Ppc {
                    assert_eq!(a.envelope_violations, 0, "{}", path.display());
                }
            });
        }
    });
}

#[test]
fn every_shipped_scenario_parses_and_validates() {
    let mut n = 0;
    for entry in std::fs::read_dir(scenarios_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let s = Scenario::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
        s.validate().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // validate() leaves the reference and the load to run time; check them here too.
        Reference::new(&s.reference).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        Load::from_spec(&s.load).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(s.name, path.file_stem().unwrap().to_str().unwrap(), "name = file name");
        n += 1;
    }
    assert!(n >= 10, "expected the 8 paper cases, standstill and sine-sweep, found {n}");
}

#[test]
fn design_prints_gains_the_daemon_reads_with_the_margins_analysis_computes() {
    use ehsd::analysis::{linear_gain_margin, LoopSetup};
    use ehsd::config::AxisConfig;
    use ehsd::control::design::DesignMode;
    use ehsd::params::PlantParams;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("heavy.toml");
    // A daemon config's [model] with three times the paper's moving mass.
    std::fs::write(&file, "[model]\nm_kg = 5.217\n").unwrap();
    let model = PlantParams { m_kg: 5.217, ..PlantParams::nominal() };
    for rate in ["1000", "2000", "4000"] {
        let o = ehs_sim(&["design", "--model", file.to_str().unwrap(), "--rate-hz", rate]);
        assert!(o.status.success(), "{rate} Hz: {}", stderr(&o));
        let text = stdout(&o);
        let c = AxisConfig::from_toml(&text).unwrap_or_else(|e| panic!("{rate} Hz: {e}\n{text}"));
        assert_eq!(c.loop_.rate_hz, rate.parse::<f64>().unwrap());
        assert_eq!(c.controller.design, DesignMode::Fixed);
        assert_eq!(c.controller.kind, ControllerKind::Ppc);
        // The report is the commented [design] table.
        let report: String = text
            .lines()
            .skip_while(|l| *l != "# [design]")
            .map(|l| l.strip_prefix("# ").or(l.strip_prefix('#')).unwrap_or(l))
            .collect::<Vec<_>>()
            .join("\n");
        let t: toml::Table = toml::from_str(&report).unwrap();
        let d = t["design"].as_table().unwrap();
        let printed = d["gain_margin_nominal"].as_float().unwrap();
        assert!(d["spectral_radius_max"].as_float().unwrap() < 1.0);
        assert!(d["position_bandwidth_hz"].as_float().unwrap() > 1.0);
        // Measured again from the printed numbers by src/analysis.rs, at every rho the design
        // checks: the printed margin is the smallest of them (to the bisection's resolution).
        let g = c.controller.ppc;
        let setup =
            LoopSetup { gains: g, tuning: c.estimator, truth: model, model, dt_s: c.loop_.dt_s() };
        let r = g.rho;
        let measured = [r.rho_inf, (r.rho_inf * r.rho0).sqrt(), r.rho0]
            .map(|rho| linear_gain_margin(&setup, rho))
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        assert!(printed >= 2.0, "{rate} Hz: margin {printed}");
        assert!((measured / printed - 1.0).abs() < 0.01, "{rate} Hz: {printed} vs {measured}");
    }
    // A bad model key is named.
    std::fs::write(&file, "[model]\nm_kgg = 5.0\n").unwrap();
    let o = ehs_sim(&["design", "--model", file.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("m_kgg"), "{}", stderr(&o));
}
