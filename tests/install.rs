//! tools/install and tools/uninstall into a temporary root: the tree, idempotence, removal.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_ehsd")).parent().unwrap().to_path_buf()
}

fn tool(name: &str, args: &[&str]) -> (bool, String) {
    let o = Command::new(repo().join("tools").join(name)).args(args).output().expect("run tool");
    let mut s = String::from_utf8_lossy(&o.stdout).into_owned();
    s.push_str(&String::from_utf8_lossy(&o.stderr));
    (o.status.success(), s)
}

/// Every file and symlink under `root`, as absolute paths inside it.
fn tree(root: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let t = e.file_type().unwrap();
            if t.is_dir() {
                stack.push(e.path());
            } else {
                out.push(format!("/{}", e.path().strip_prefix(root).unwrap().display()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn install_twice_then_uninstall() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_str().unwrap();
    let from = bin_dir();
    let args = [
        "--root",
        root,
        "--from",
        from.to_str().unwrap(),
        "--axis",
        "axis1",
        "--axis",
        "axis2",
        "--sim",
        "--enable",
        "--allow-missing",
    ];
    let (ok, out) = tool("install", &args);
    assert!(ok, "install failed:\n{out}");
    let files = tree(tmp.path());
    for f in [
        "/usr/local/bin/ehsd",
        "/usr/local/bin/ehs-plant",
        "/etc/systemd/system/ehsd@.service",
        "/etc/systemd/system/ehs-logger@.service",
        "/etc/systemd/system/ehs-supervisor@.service",
        "/etc/systemd/system/ehs-plant@.service",
        "/etc/systemd/system/ehsd-rig@.target",
        "/etc/systemd/system/multi-user.target.wants/ehsd-rig@axis1.target",
        "/etc/systemd/system/ehsd-rig@axis2.target.wants/ehs-plant@axis2.service",
        "/etc/ehsd/axis1.toml",
        "/etc/ehsd/axis2.toml",
        "/etc/ehsd/axis1.plant",
        "/etc/ehsd/ehsd.dbc",
        "/etc/iceoryx2/iceoryx2.toml",
        "/usr/lib/sysusers.d/ehsd.conf",
        "/usr/lib/tmpfiles.d/ehsd.conf",
    ] {
        assert!(files.iter().any(|x| x == f), "{f} not installed; tree:\n{files:#?}\n{out}");
    }
    // Whatever ehs-logger / ehs-supervisor binaries exist are installed with the others.
    for b in ["ehs-logger", "ehs-supervisor"] {
        if from.join(b).exists() {
            assert!(files.contains(&format!("/usr/local/bin/{b}")), "{b}");
        }
    }
    let passwd = std::fs::read_to_string(tmp.path().join("etc/passwd")).unwrap();
    assert!(passwd.lines().any(|l| l.starts_with("ehsd:")), "{passwd}");
    // The axis config is a valid ehsd config on SocketCAN.
    let cfg = tmp.path().join("etc/ehsd/axis1.toml");
    let c = ehsd::config::AxisConfig::from_file(&cfg).unwrap();
    assert_eq!(c.bus.kind, ehsd::config::BusKind::Can);
    assert_eq!(c.bus.interface, "vcan0");
    // The enable link points at the template, as systemctl enable would make it.
    let link = std::fs::read_link(
        tmp.path().join("etc/systemd/system/multi-user.target.wants/ehsd-rig@axis1.target"),
    )
    .unwrap();
    assert_eq!(link, Path::new("/etc/systemd/system/ehsd-rig@.target"));

    // Idempotent: the same tree, nothing changed, an edited config kept.
    std::fs::write(&cfg, "[bus]\nkind = \"can\"\ninterface = \"can7\"\n").unwrap();
    let (ok, out2) = tool("install", &args);
    assert!(ok, "second install failed:\n{out2}");
    assert!(out2.contains("nothing to do"), "{out2}");
    assert_eq!(tree(tmp.path()), files);
    assert!(std::fs::read_to_string(&cfg).unwrap().contains("can7"));

    let (ok, out3) = tool("uninstall", &["--root", root]);
    assert!(ok, "uninstall failed:\n{out3}");
    let left = tree(tmp.path());
    let ours = |f: &&String| f.contains("ehs") || f.contains("iceoryx2") || f.contains("rig@");
    let still: Vec<&String> = left.iter().filter(ours).collect();
    assert!(still.is_empty(), "left after uninstall: {still:?}");
    let passwd = std::fs::read_to_string(tmp.path().join("etc/passwd")).unwrap();
    assert!(!passwd.contains("ehsd:"), "{passwd}");
    let (ok, out4) = tool("uninstall", &["--root", root]);
    assert!(ok && out4.contains("nothing to do"), "{out4}");
}

#[test]
fn install_refuses_without_the_binaries() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tempfile::tempdir().unwrap();
    let (ok, out) = tool(
        "install",
        &["--root", tmp.path().to_str().unwrap(), "--from", empty.path().to_str().unwrap()],
    );
    assert!(!ok, "{out}");
    assert!(out.contains("not built"), "{out}");
}
