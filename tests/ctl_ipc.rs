//! ehs-ctl against a fake daemon in the test process: the request each command line sends,
//! the printed answer and the exit codes (0 ok, 1 rejected, 2 bad arguments, 3 no daemon).

mod common;

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use common::{opts, run_with_timeout, unique, Answer, FakeDaemon};
use ehsd::reference::{ReferenceSpec, Waveform};
use ehsd::telemetry::command::SOURCE_OPERATOR;
use ehsd::telemetry::services::{self, ServiceNames};
use ehsd::telemetry::status::{STATUS_INTERLOCK, STATUS_SUPERVISOR_ALIVE};
use ehsd::telemetry::{CommandKind, CommandRequest, CommandResponse, CommandResult};

fn ctl(dir: &Path, instance: &str, args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ehs-ctl"));
    cmd.args(["--instance", instance, "--root", dir.to_str().unwrap(), "--timeout-ms", "500"])
        .args(args);
    run_with_timeout(&mut cmd, Duration::from_secs(10))
}

fn ok(message: &str) -> Answer {
    let mut r = CommandResponse::new(CommandResult::Ok, message);
    r.state = 2;
    r.controller = 1;
    r.flags = STATUS_SUPERVISOR_ALIVE;
    Answer::With(r)
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs ehs-ctl against a fake daemon answering `answer`; returns its output and the request.
fn exchange(args: &[&str], answer: Answer) -> (Output, Option<CommandRequest>) {
    let dir = tempfile::tempdir().unwrap();
    let inst = unique("ctl");
    let d = FakeDaemon::start(dir.path(), &inst, answer);
    let out = ctl(dir.path(), &inst, args);
    (out, d.next_request(Duration::from_millis(200)))
}

#[test]
fn simple_commands_send_their_kind_from_the_operator() {
    for (arg, kind) in [
        ("enable", CommandKind::Enable),
        ("disable", CommandKind::Disable),
        ("reset", CommandKind::ResetFault),
        ("reset-fault", CommandKind::ResetFault),
        ("hold", CommandKind::Hold),
        ("release", CommandKind::Release),
        ("interlock", CommandKind::Interlock),
    ] {
        let (out, req) = exchange(&[arg], ok("done"));
        let req = req.unwrap_or_else(|| panic!("{arg}: no request"));
        assert_eq!(
            (req.command_kind(), req.source, req.text_len),
            (Some(kind), SOURCE_OPERATOR, 0),
            "{arg}"
        );
        assert_eq!(out.status.code(), Some(0), "{arg}: {}", stderr(&out));
        assert!(
            stdout(&out)
                .starts_with(&format!("{}: ok: done\nstate enabled, controller pi", kind.name())),
            "{}",
            stdout(&out)
        );
    }
}

#[test]
fn status_json_carries_state_flags_and_faults() {
    let mut r = CommandResponse::new(CommandResult::Ok, "");
    r.state = 3;
    r.fault_bits = 1 << 2;
    r.flags = STATUS_INTERLOCK;
    let (out, req) = exchange(&["status", "--json"], Answer::With(r));
    assert_eq!(req.unwrap().command_kind(), Some(CommandKind::Status));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(v["command"], "status");
    assert_eq!(v["result"], "ok");
    assert_eq!(v["state"], "fault");
    assert_eq!(v["faults"], serde_json::json!(["position_limit"]));
    assert_eq!(v["flags"], serde_json::json!(["interlock"]));
    assert_eq!(v["cycle"], 1);
}

#[test]
fn a_rejected_command_exits_1_with_the_daemons_reason() {
    let r = CommandResponse::new(
        CommandResult::Rejected,
        "reset-fault: position 0.12 m still beyond limits",
    );
    let (out, _) = exchange(&["reset"], Answer::With(r));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stdout(&out)
            .contains("reset-fault: rejected: reset-fault: position 0.12 m still beyond limits"),
        "{}",
        stdout(&out)
    );
}

#[test]
fn controller_and_gains_carry_their_argument_and_table() {
    let (out, req) = exchange(&["controller", "pi"], ok("switched"));
    let req = req.unwrap();
    assert_eq!((req.command_kind(), req.arg_u32), (Some(CommandKind::SelectController), 1));
    assert_eq!(out.status.code(), Some(0));

    let (out, req) = exchange(
        &[
            "gains",
            "ppc",
            "--set",
            "k1=150",
            "--set",
            "tau1_s=0.001",
            "--set",
            "rho.rho_inf=0.0005",
        ],
        ok(""),
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let req = req.unwrap();
    assert_eq!((req.command_kind(), req.arg_u32), (Some(CommandKind::SetGains), 0));
    let t: toml::Table = toml::from_str(req.text().unwrap()).unwrap();
    assert_eq!(t["k1"].as_integer(), Some(150));
    assert_eq!(t["tau1_s"].as_float(), Some(0.001));
    assert_eq!(t["rho"]["rho_inf"].as_float(), Some(0.0005));
}

#[test]
fn references_from_flags_file_and_csv_parse_as_reference_specs() {
    let (out, req) = exchange(
        &[
            "reference",
            "--kind",
            "sine",
            "--amplitude-m",
            "0.01",
            "--frequency-hz",
            "0.5",
            "--blend-s",
            "0",
        ],
        ok("loaded"),
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let req = req.unwrap();
    assert_eq!(req.command_kind(), Some(CommandKind::LoadReference));
    let spec: ReferenceSpec = toml::from_str(req.text().unwrap()).unwrap();
    assert_eq!(
        spec.waveform,
        Waveform::Sine { amplitude_m: 0.01, frequency_hz: 0.5, phase_rad: 0.0 }
    );
    assert_eq!(spec.blend_s, 0.0);

    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("ref.toml");
    std::fs::write(&f, "[reference]\nkind = \"step\"\nheight_m = -0.02\nat_s = 1.0\n").unwrap();
    let (out, req) = exchange(&["reference", "--file", f.to_str().unwrap()], ok("loaded"));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let spec: ReferenceSpec = toml::from_str(req.unwrap().text().unwrap()).unwrap();
    assert_eq!(spec.waveform, Waveform::Step { height_m: -0.02, at_s: 1.0, rise_s: 0.0 });

    let csv = dir.path().join("p.csv");
    std::fs::write(&csv, "t,position\n0,0\n1,0.01\n").unwrap();
    let (out, req) = exchange(
        &["reference", "--csv", csv.to_str().unwrap(), "--offset-m", "0.001"],
        ok("loaded"),
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let spec: ReferenceSpec = toml::from_str(req.unwrap().text().unwrap()).unwrap();
    match spec.waveform {
        Waveform::Profile { path, .. } => assert_eq!(path, csv),
        w => panic!("{w:?}"),
    }
    assert_eq!(spec.offset_m, 0.001);
}

#[test]
fn bad_arguments_exit_2_and_send_nothing() {
    for args in [
        &["gains", "ppc", "--set", "k1"][..],
        &["gains", "ppc", "--set", "k1=fast"],
        &["gains", "ppc"],
        &["gains", "lqr", "--set", "k=1"],
        &["controller", "pid"],
        &["reference", "--amplitude-m", "0.01"],
        &["reference", "--csv", "/nonexistent/p.csv"],
        &["reference", "--kind", "sine", "--set", "amplitude_m=0.01", "--set", "amplitude_m=0.02"],
        &["fly"],
    ] {
        let (out, req) = exchange(args, ok(""));
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(req.is_none(), "{args:?} sent a request");
        assert!(!stderr(&out).is_empty());
    }
    let (out, _) = exchange(&["gains", "ppc", "--set", "k1=fast"], ok(""));
    assert!(
        stderr(&out).contains("\"k1=fast\"") && stderr(&out).contains("not a TOML value"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn no_daemon_exits_3_naming_the_service() {
    let dir = tempfile::tempdir().unwrap();
    let inst = unique("none");
    let out = ctl(dir.path(), &inst, &["status"]);
    assert_eq!(out.status.code(), Some(3));
    let e = stderr(&out);
    assert!(e.contains(&format!("ehsd/{inst}/command was not found")), "{e}");
    assert!(e.contains("is ehsd running with that instance and root?"), "{e}");

    // The service exists (a supervisor opened it) but no daemon serves it.
    let node = services::create_node("other", &opts(dir.path())).unwrap();
    let _svc = services::command_service(&node, &ServiceNames::new(&inst).unwrap()).unwrap();
    let out = ctl(dir.path(), &inst, &["enable"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(stderr(&out).contains("no ehsd serves"), "{}", stderr(&out));
}

#[test]
fn a_hung_daemon_exits_3_after_the_timeout() {
    let t0 = std::time::Instant::now();
    let (out, req) = exchange(&["disable"], Answer::Never);
    assert!(req.is_some(), "the request reached the server");
    assert_eq!(out.status.code(), Some(3));
    assert!(
        stderr(&out).contains("no response on") && stderr(&out).contains("500 ms"),
        "{}",
        stderr(&out)
    );
    assert!(t0.elapsed() >= Duration::from_millis(500));
}

#[test]
fn a_daemon_timeout_answer_exits_3() {
    let (out, _) = exchange(
        &["enable"],
        Answer::With(CommandResponse::new(CommandResult::Timeout, "loop busy")),
    );
    assert_eq!(out.status.code(), Some(3));
    assert!(stdout(&out).contains("enable: timeout: loop busy"));
}

/// Every `ehs-ctl SUBCOMMAND` the docs name exists: its `--help` exits 0 (issue 14: the docs
/// named `reset-fault`, which did not exist).
#[test]
fn every_subcommand_the_docs_name_exists() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("README.md")];
    for e in std::fs::read_dir(root.join("docs")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "md") {
            files.push(p);
        }
    }
    let mut named = std::collections::BTreeSet::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        // `ehs-ctl [--opt [value]]... word` in a code span, or at the start of a code-block line.
        for (i, _) in text.match_indices("ehs-ctl") {
            let before = text[..i].chars().last().unwrap_or('\n');
            if !matches!(before, '`' | '\n' | ' ' | '$') {
                continue;
            }
            let line_start = text[..i].rfind('\n').map_or(0, |n| n + 1);
            let in_span = before == '`';
            let at_line = text[line_start..i].trim_start_matches(['$', ' ', '\t']).is_empty()
                || text[line_start..i].trim() == "sudo";
            // `ehs-ctl` alone in its code span names the tool, not a command ("`ehs-ctl` and").
            if !(in_span || at_line) || text[i + "ehs-ctl".len()..].starts_with('`') {
                continue;
            }
            let mut words = text[i + "ehs-ctl".len()..]
                .split(|c: char| c.is_whitespace() || c == '`')
                .filter(|w| !w.is_empty());
            // Skip options; a value with '/', '.' or '=' after one is the option's (a path).
            let mut word = words.next();
            while word.is_some_and(|w| w.starts_with("--")) {
                word = words.next();
                if word.is_some_and(|v| v.contains(['/', '.', '='])) {
                    word = words.next();
                }
            }
            if let Some(w) = word.filter(|w| w.chars().all(|c| c.is_ascii_lowercase() || c == '-'))
            {
                named.insert(w.to_owned());
            }
        }
    }
    assert!(named.contains("enable") && named.contains("reset"), "{named:?}");
    for sub in &named {
        let o = Command::new(env!("CARGO_BIN_EXE_ehs-ctl"))
            .args([sub.as_str(), "--help"])
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(0),
            "`ehs-ctl {sub}` is in the docs but not a command: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}
