//! The systemd units of `systemd/`: `systemd-analyze verify` clean, `systemd-analyze security
//! --offline=yes` exposure within budget (ehsd ≤ 2.0, logger ≤ 1.5), and a one-line reason
//! in the unit for every setting the analyser still flags.
//!
//! Needs `systemd-analyze` (Debian package `systemd`; `tools/test` installs it). Without it the
//! tests fail and say so: an unchecked sandbox must not pass silently.

use std::path::{Path, PathBuf};
use std::process::Command;

const UNITS: [&str; 6] = [
    "ehsd@.service",
    "ehs-logger@.service",
    "ehs-supervisor@.service",
    "ehs-plant@.service",
    "ehsd-rig@.target",
    "ehsd-can@.service",
];

/// Exposure budgets (issue 5): ehsd needs CAN and RT, the logger neither.
const BUDGETS: [(&str, f64); 4] = [
    ("ehsd@.service", 2.0),
    ("ehs-logger@.service", 1.5),
    ("ehs-supervisor@.service", 1.5),
    ("ehs-plant@.service", 2.0),
];

fn units_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd")
}

fn analyze() -> &'static str {
    let ok =
        Command::new("systemd-analyze").arg("--version").output().is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "systemd-analyze not found: install the Debian package `systemd` \
         (apt-get install --no-install-recommends systemd; tools/test does it)"
    );
    "systemd-analyze"
}

/// The units copied into a temp folder with ExecStart's /usr/local/bin/ pointing at stub
/// executables there (verify checks that the command exists; what it runs is tested elsewhere).
fn staged() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    for b in ["ehsd", "ehs-logger", "ehs-supervisor", "ehs-plant", "can-up"] {
        let p = bin.join(b);
        std::fs::write(&p, "#!/bin/sh\nexit 0\n").unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    for u in UNITS {
        let text = std::fs::read_to_string(units_dir().join(u)).unwrap();
        let text = text
            .replace("/usr/local/bin/", &format!("{}/", bin.display()))
            .replace("/usr/local/lib/ehsd/", &format!("{}/", bin.display()));
        std::fs::write(dir.path().join(u), text).unwrap();
    }
    dir
}

fn run(dir: &Path, args: &[&str]) -> (bool, String) {
    let o =
        Command::new(analyze()).args(args).current_dir(dir).output().expect("run systemd-analyze");
    let mut text = String::from_utf8_lossy(&o.stdout).into_owned();
    text.push_str(&String::from_utf8_lossy(&o.stderr));
    (o.status.success(), text)
}

#[test]
fn units_verify_clean_as_templates_and_instances() {
    let dir = staged();
    // Templates (instantiated by systemd-analyze) and a real instance: the target pulls in
    // ehsd@axis1 and friends, so their dependencies resolve too.
    let mut args = vec!["verify".to_owned()];
    args.extend(UNITS.iter().map(|u| format!("./{u}")));
    args.push("./ehsd-rig@axis1.target".into());
    args.push("./ehsd@axis1.service".into());
    args.push("./ehs-plant@axis1.service".into());
    args.push("./ehsd-can@can0.service".into());
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, out) = run(dir.path(), &a);
    assert!(ok, "systemd-analyze verify failed:\n{out}");
    // Warnings (unknown keys, bad values) do not change the exit status: demand silence.
    assert!(out.trim().is_empty(), "systemd-analyze verify is not clean:\n{out}");
}

#[test]
fn verify_catches_a_broken_unit() {
    // The check above can fail: a typo and a missing binary are reported.
    let dir = staged();
    let p = dir.path().join("ehsd@.service");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replace("WatchdogSec=", "WatchdgSec=")).unwrap();
    std::fs::remove_file(dir.path().join("bin/ehsd")).unwrap();
    let (_, out) = run(dir.path(), &["verify", "./ehsd@.service"]);
    assert!(out.contains("WatchdgSec"), "{out}");
    assert!(out.contains("not executable"), "{out}");
}

/// Parses "→ Overall exposure level for ehsd@i.service: 1.4 OK".
fn exposure(out: &str) -> f64 {
    let line = out
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| panic!("no 'Overall exposure level' line in:\n{out}"));
    let after = line.rsplit_once(": ").expect("exposure line has ': '").1;
    after
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("cannot parse the exposure in {line:?}"))
}

/// The settings the analyser marks ✗ (still open), e.g. "PrivateNetwork", "SystemCallFilter".
fn open_settings(out: &str) -> Vec<String> {
    out.lines()
        .filter_map(|l| l.trim_start().strip_prefix("✗ "))
        .map(|rest| {
            let name = rest.split_whitespace().next().unwrap_or("");
            name.split(['=', '/']).next().unwrap_or("").to_owned()
        })
        .filter(|n| !n.is_empty())
        .collect()
}

#[test]
fn exposure_within_budget() {
    let dir = staged();
    let mut report = String::new();
    for (unit, budget) in BUDGETS {
        let (ok, out) = run(dir.path(), &["security", "--offline=yes", &format!("./{unit}")]);
        assert!(ok, "systemd-analyze security {unit} failed:\n{out}");
        let e = exposure(&out);
        report.push_str(&format!("{unit}: {e} (budget {budget})\n"));
        assert!(e <= budget, "{unit}: exposure {e} > {budget}:\n{out}");
    }
    eprintln!("{report}");
}

#[test]
fn every_open_setting_has_a_reason_in_the_unit() {
    let dir = staged();
    for (unit, _) in BUDGETS {
        let (_, out) = run(dir.path(), &["security", "--offline=yes", &format!("./{unit}")]);
        let text = std::fs::read_to_string(units_dir().join(unit)).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let open = open_settings(&out);
        assert!(!open.is_empty(), "{unit}: no open settings parsed from:\n{out}");
        for key in open {
            let set_at = lines.iter().position(|l| l.starts_with(&format!("{key}=")));
            let reasoned = match set_at {
                Some(i) => i > 0 && lines[i - 1].starts_with('#'),
                None => lines.iter().any(|l| l.starts_with("# Not set:") && l.contains(&key)),
            };
            assert!(
                reasoned,
                "{unit}: {key} is open ({}) without a comment line above it (or a '# Not set: {key}' line)",
                if set_at.is_some() { "set" } else { "not set" }
            );
        }
    }
}

#[test]
fn restart_policy_as_documented() {
    let read = |u: &str| std::fs::read_to_string(units_dir().join(u)).unwrap();
    let has = |t: &str, l: &str| t.lines().any(|x| x.trim() == l);
    let ehsd = read("ehsd@.service");
    assert!(has(&ehsd, "Type=notify") && has(&ehsd, "Restart=on-failure"));
    // A latched fault that ended the process is an interlock: the operator restarts it.
    assert!(has(&ehsd, "RestartPreventExitStatus=3"));
    assert!(has(&ehsd, "RemoveIPC=no") && has(&ehsd, "LimitMEMLOCK=infinity"));
    assert!(ehsd.lines().any(|l| l.starts_with("WatchdogSec=")));
    for u in ["ehs-logger@.service", "ehs-supervisor@.service"] {
        let t = read(u);
        assert!(has(&t, "Restart=on-failure"), "{u}");
        assert!(has(&t, "RemoveIPC=no"), "{u}");
    }
    // Every service runs as the rig's user, never root.
    for u in
        ["ehsd@.service", "ehs-logger@.service", "ehs-supervisor@.service", "ehs-plant@.service"]
    {
        assert!(has(&read(u), "User=ehsd"), "{u}");
    }
}
