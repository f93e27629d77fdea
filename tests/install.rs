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
    // Each axis its own services and bus (issue 14, point 5), the supervisor heartbeat required,
    // and every unit of the axis after its interface's bring-up.
    let c2 = ehsd::config::AxisConfig::from_file(&tmp.path().join("etc/ehsd/axis2.toml")).unwrap();
    assert_eq!((c.telemetry.instance.as_str(), c2.telemetry.instance.as_str()), ("axis1", "axis2"));
    assert_eq!(c2.bus.interface, "vcan1");
    assert_eq!(c.telemetry.supervisor_timeout_ms, Some(500.0));
    for u in ["ehsd", "ehs-supervisor", "ehs-plant"] {
        let d = tmp.path().join(format!("etc/systemd/system/{u}@axis2.service.d/ehsd-can.conf"));
        let d = std::fs::read_to_string(&d).unwrap();
        assert!(d.contains("Requires=ehsd-can@vcan1.service"), "{u}: {d}");
        assert!(d.contains("After=ehsd-can@vcan1.service"), "{u}: {d}");
    }
    let plant2 = std::fs::read_to_string(tmp.path().join("etc/ehsd/axis2.plant")).unwrap();
    assert!(plant2.contains("--can vcan1"), "{plant2}");
    let can = std::fs::read_to_string(tmp.path().join("etc/ehsd/can-vcan1.conf")).unwrap();
    assert!(can.contains("BITRATE=1000000"), "{can}");
    assert!(files.iter().any(|f| f == "/usr/local/lib/ehsd/can-up"), "{files:#?}");
    assert!(files.iter().any(|f| f == "/etc/systemd/system/ehsd-can@.service"), "{files:#?}");
    // The installed docs: every relative link of every page resolves to an installed page.
    let docs = tmp.path().join("usr/local/share/doc/ehsd");
    assert!(docs.join("operations.md").exists(), "{files:#?}");
    for page in std::fs::read_dir(&docs).unwrap() {
        let page = page.unwrap().path();
        let text = std::fs::read_to_string(&page).unwrap();
        for link in text.split("](").skip(1) {
            let target = link.split([')', '#']).next().unwrap();
            if target.ends_with(".md") && !target.contains("://") && !target.contains('/') {
                assert!(
                    docs.join(target).exists(),
                    "{}: link to {target} not installed",
                    page.display()
                );
            }
        }
    }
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

/// Two axes never share a bus or an instance: a plain `--can IF` with two axes, two axes mapped
/// to one interface and (on real CAN) an axis without a mapping are refused, each naming it.
#[test]
fn install_gives_each_axis_its_own_interface_and_instance() {
    let from = bin_dir();
    let from = from.to_str().unwrap();
    let run = |extra: &[&str]| {
        let tmp = tempfile::tempdir().unwrap();
        let mut a = vec!["--root", tmp.path().to_str().unwrap(), "--from", from, "--allow-missing"];
        a.extend_from_slice(extra);
        let (ok, out) = tool("install", &a);
        (tmp, ok, out)
    };
    let (_t, ok, out) = run(&["--axis", "x", "--axis", "y", "--can", "can0"]);
    assert!(!ok && out.contains("--can can0 with 2 axes"), "{out}");
    let (_t, ok, out) = run(&["--axis", "x", "--axis", "y", "--can", "x=can0", "--can", "y=can0"]);
    assert!(!ok && out.contains("axes x and y both on can0"), "{out}");
    let (_t, ok, out) = run(&["--axis", "x", "--axis", "y", "--can", "x=can0"]);
    assert!(!ok && out.contains("axis y: which CAN interface?"), "{out}");
    let (_t, ok, out) = run(&["--axis", "x", "--can", "z=can0"]);
    assert!(!ok && out.contains("no --axis z"), "{out}");
    let (_t, ok, out) = run(&["--axis", "x", "--bitrate", "fast"]);
    assert!(!ok && out.contains("--bitrate 'fast'"), "{out}");

    let (t, ok, out) = run(&[
        "--axis",
        "x",
        "--axis",
        "y",
        "--can",
        "x=can0",
        "--can",
        "y=can1",
        "--bitrate",
        "500000",
    ]);
    assert!(ok, "{out}");
    for (axis, iface) in [("x", "can0"), ("y", "can1")] {
        let c =
            ehsd::config::AxisConfig::from_file(&t.path().join(format!("etc/ehsd/{axis}.toml")))
                .unwrap();
        assert_eq!((c.telemetry.instance.as_str(), c.bus.interface.as_str()), (axis, iface));
        assert_eq!(c.bus.kind, ehsd::config::BusKind::Can);
        let conf =
            std::fs::read_to_string(t.path().join(format!("etc/ehsd/can-{iface}.conf"))).unwrap();
        assert!(conf.contains("BITRATE=500000"), "{conf}");
    }

    // A --config without [bus] interface or [telemetry] gets both, and stays a valid config.
    let cfg = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(cfg.path(), "[bus]\nkind = \"can\"\n[log]\nlevel = \"info\"\n").unwrap();
    let (t, ok, out) =
        run(&["--axis", "x", "--config", cfg.path().to_str().unwrap(), "--can", "can3"]);
    assert!(ok, "{out}");
    let c = ehsd::config::AxisConfig::from_file(&t.path().join("etc/ehsd/x.toml")).unwrap();
    assert_eq!((c.telemetry.instance.as_str(), c.bus.interface.as_str()), ("x", "can3"));
    assert_eq!(c.telemetry.supervisor_timeout_ms, None, "a given config is not changed otherwise");
}
