//! Shared by the IPC tests of ehs-ctl and ehs-supervisor: a unique instance and iceoryx2 root
//! per test, and a fake daemon's command server on its own thread (ports are not `Send`).
#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use ehsd::telemetry::services::{self, IpcOptions, ServiceNames};
use ehsd::telemetry::{CommandRequest, CommandResponse};

/// A unique instance name for this test in this process.
pub fn unique(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!("t{}-{}-{tag}", std::process::id() % 100_000, N.fetch_add(1, Ordering::Relaxed))
}

pub fn opts(dir: &Path) -> IpcOptions {
    IpcOptions { root_path: Some(dir.to_path_buf()) }
}

/// How the fake daemon answers.
#[derive(Clone, Copy)]
#[allow(clippy::large_enum_variant)] // a test's answer, copied a few times
pub enum Answer {
    /// With this response (its `cycle` is set to the request's sequence number).
    With(CommandResponse),
    /// Never: the daemon is hung.
    Never,
}

/// A command server on its own thread, recording every request.
pub struct FakeDaemon {
    pub requests: mpsc::Receiver<CommandRequest>,
    answer: Arc<Mutex<Answer>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakeDaemon {
    pub fn start(dir: &Path, instance: &str, answer: Answer) -> Self {
        let (tx, rx) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::channel();
        let answer = Arc::new(Mutex::new(answer));
        let stop = Arc::new(AtomicBool::new(false));
        let (a, s, o, inst) = (answer.clone(), stop.clone(), opts(dir), instance.to_owned());
        let thread = std::thread::spawn(move || {
            let names = ServiceNames::new(&inst).unwrap();
            let node = services::create_node("fake-ehsd", &o).unwrap();
            let svc = services::command_service(&node, &names).unwrap();
            let server = svc.server_builder().create().unwrap();
            ready_tx.send(()).unwrap();
            let mut held = Vec::new();
            let mut seq = 0u64;
            while !s.load(Ordering::Relaxed) {
                while let Ok(Some(req)) = server.receive() {
                    seq += 1;
                    let _ = tx.send(*req.payload());
                    match *a.lock().unwrap() {
                        Answer::With(mut r) => {
                            r.cycle = seq;
                            let _ = req.send_copy(r);
                        }
                        // Keep it active and unanswered, like a stopped daemon would.
                        Answer::Never => held.push(req),
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        ready_rx.recv_timeout(Duration::from_secs(5)).expect("fake daemon did not start");
        Self { requests: rx, answer, stop, thread: Some(thread) }
    }

    pub fn set_answer(&self, a: Answer) {
        *self.answer.lock().unwrap() = a;
    }

    /// The next request, within `timeout`.
    pub fn next_request(&self, timeout: Duration) -> Option<CommandRequest> {
        self.requests.recv_timeout(timeout).ok()
    }
}

impl Drop for FakeDaemon {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs a binary with a deadline; kills it if it overstays.
pub fn run_with_timeout(cmd: &mut Command, timeout: Duration) -> Output {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn");
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > timeout {
            let _ = child.kill();
            panic!("{cmd:?} did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.wait_with_output().unwrap()
}

/// SIGTERM, then the output (killed after 5 s).
pub fn terminate(mut child: Child) -> Output {
    signal(&child, nix::sys::signal::Signal::SIGTERM);
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(5) {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.wait_with_output().unwrap()
}

/// Sends `sig` to a child we spawned.
pub fn signal(child: &Child, sig: nix::sys::signal::Signal) {
    let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), sig);
}

/// The JSON lines of a text (others skipped).
pub fn json_lines(text: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(text).lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}
