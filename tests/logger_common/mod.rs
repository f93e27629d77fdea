//! Shared by the ehs-logger integration tests: a tempdir with an iceoryx2 root and a log
//! folder, a unique instance, the config file, and running/stopping the real binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use ehsd::logger::read::{read_mcap, LogContents};
use ehsd::telemetry::TelemetrySample;
use serde_json::Value;

pub const LOGGER: &str = env!("CARGO_BIN_EXE_ehs-logger");
pub const EHSD: &str = env!("CARGO_BIN_EXE_ehsd");

pub struct Setup {
    pub dir: tempfile::TempDir,
    pub instance: String,
    pub config: PathBuf,
}

impl Setup {
    /// A fresh root and log folder; `logger_toml` goes into `[logger]`.
    pub fn new(tag: &str, logger_toml: &str) -> Self {
        Self::with_daemon(tag, logger_toml, "")
    }

    /// Like [`Setup::new`], with more sections (`[bus]`, `[rt]`, ...) for a real ehsd.
    pub fn with_daemon(tag: &str, logger_toml: &str, daemon_toml: &str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let instance = format!("l{}-{tag}", std::process::id());
        let config = dir.path().join("ehsd.toml");
        let toml = format!(
            "{daemon_toml}\n[telemetry]\ninstance = \"{instance}\"\nroot_path = \"{}\"\n\n[logger]\ndir = \"{}\"\n{logger_toml}\n",
            dir.path().join("iox").display(),
            dir.path().join("log").display()
        );
        std::fs::write(&config, toml).unwrap();
        Self { dir, instance, config }
    }

    pub fn root(&self) -> PathBuf {
        self.dir.path().join("iox")
    }

    pub fn log_dir(&self) -> PathBuf {
        self.dir.path().join("log")
    }

    /// Files in the log folder with extension `ext`, sorted by name (= start order).
    pub fn files(&self, ext: &str) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(self.log_dir())
            .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        v.retain(|p| p.file_name().unwrap().to_str().unwrap().ends_with(&format!(".{ext}")));
        v.sort();
        v
    }

    /// Starts the logger with `args` after `--config`, and waits until it has opened its
    /// `n`-th MCAP (or CSV) file, i.e. it is subscribed.
    /// ehsd on this setup's config for `secs`, stdout and stderr piped.
    pub fn start_ehsd(&self, secs: f64) -> Child {
        Command::new(EHSD)
            .arg("--config")
            .arg(&self.config)
            .args(["--duration", &secs.to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ehsd starts")
    }

    pub fn start_logger(&self, args: &[&str], files_before: usize, ext: &str) -> Child {
        let child = Command::new(LOGGER)
            .arg("--config")
            .arg(&self.config)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ehs-logger starts");
        let t0 = Instant::now();
        while self.files(ext).len() <= files_before {
            assert!(t0.elapsed() < Duration::from_secs(10), "ehs-logger opened no file");
            std::thread::sleep(Duration::from_millis(5));
        }
        child
    }
}

pub fn sigterm(child: &Child) {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
}

/// Waits for the logger and returns its exit code and its JSON summary line.
pub fn finish(child: Child) -> (i32, Value, Output) {
    let o = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let line = stdout.lines().last().unwrap_or("");
    let v = serde_json::from_str(line).unwrap_or_else(|e| {
        panic!("summary line {line:?}: {e}; stderr: {}", String::from_utf8_lossy(&o.stderr))
    });
    (o.status.code().expect("exited, not killed"), v, o)
}

/// A synthetic sample with values of every kind (tiny, huge, negative, integers).
pub fn synth(c: u64, time_ns: u64) -> TelemetrySample {
    let x = c as f64;
    let mut s = TelemetrySample {
        cycle: c,
        time_ns,
        yd_m: (x * 1e-3).sin() * 0.01,
        yd_dot_mps: (x * 1e-3).cos() * 1e-2 / 3.0,
        x1_m: 0.02 + x * 1e-9,
        x3_pa: x * 1234.567891,
        e_m: (x * 0.37).cos() * 1e-5 / 7.0,
        rho: 1.0 / (1.0 + x),
        z3: -1e-300 * x,
        u_v: -x * 1e-7,
        u_raw_v: 1e300 / (1.0 + x),
        latency_ns: (c * 7 % 100_000) as u32,
        version: 1,
        fault_bits: (c % 3) as u16,
        state: 2,
        flags: (c % 64) as u8,
        ..Default::default()
    };
    s.rejects[(c % 7) as usize] = c as u32;
    s
}

/// Reads an MCAP log.
pub fn read(p: &Path) -> LogContents {
    read_mcap(p).unwrap()
}

/// The cycles of a log, in file order.
pub fn cycles(l: &LogContents) -> Vec<u64> {
    l.telemetry.iter().map(|(_, d)| d.cycle).collect()
}

/// Lets the logger drain what was just published, SIGTERMs it, checks it exited 0 and
/// returns its summary.
pub fn stop(child: Child) -> Value {
    std::thread::sleep(Duration::from_millis(30));
    sigterm(&child);
    let (code, sum, o) = finish(child);
    assert_eq!(code, 0, "{sum}; stderr: {}", String::from_utf8_lossy(&o.stderr));
    sum
}
