//! Integration tests of ehsd::rt and ehsd::can_socket on the real kernel.
//!
//! No timing asserts: only orderings that cannot flake (never early, grid spacing, counts
//! that a deliberate overrun forces). The host has no CAN; the vcan0 round trip runs only
//! where vcan0 exists (the team's qemu VM).

use std::io::Write;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::thread;

use ehsd::can_socket::{CanBus, CanBusError, RawFrame, SendOutcome, CAN_EFF_FLAG};
use ehsd::rt::{self, Periodic, RtConfig, RtError, RtPolicy, SchedPolicy};

// Counts allocations made inside `assert_no_alloc` (warn mode), in debug and release builds.
#[global_allocator]
static ALLOC: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

const MS: u64 = 1_000_000;

/// mlockall is process-wide: tests that lock or unlock memory take this so one test's
/// munlockall cannot land between another's mlockall and its VmLck check.
static MLOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn mlock_guard() -> std::sync::MutexGuard<'static, ()> {
    MLOCK.lock().unwrap_or_else(|p| p.into_inner())
}

fn on_thread<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    thread::spawn(f).join().expect("test thread panicked")
}

fn is_root() -> bool {
    rt::RtEnv::probe().euid == 0
}

#[test]
fn periodic_deadlines_lie_on_the_grid() {
    let period = MS / 2;
    let mut p = Periodic::new(period);
    let first = p.next_deadline_ns();
    let ticks: Vec<_> = (0..6).map(|_| p.next()).collect();
    let mut prev: Option<rt::Tick> = None;
    for t in &ticks {
        assert!(t.woke_ns >= t.deadline_ns, "woke before its deadline: {t:?}");
        assert_eq!(t.latency_ns, t.woke_ns - t.deadline_ns);
        assert_eq!(t.deadline_ns, first + t.cycle * period, "off the grid: {t:?}");
        if let Some(q) = prev {
            assert!(t.deadline_ns > q.deadline_ns);
            // Consecutive ticks are one period apart plus any skipped periods.
            assert_eq!(t.deadline_ns - q.deadline_ns, period * (1 + t.missed));
            assert_eq!(t.cycle, q.cycle + 1 + t.missed);
        }
        prev = Some(*t);
    }
    assert_eq!(p.missed_total(), ticks.iter().map(|t| t.missed).sum::<u64>());
}

#[test]
fn periodic_counts_a_forced_overrun() {
    let period = MS;
    let mut p = Periodic::new(period);
    let t0 = p.next();
    // Busy past the next three deadlines (D0+1p .. D0+3p) and half a period more.
    let busy_until = t0.deadline_ns + 3 * period + period / 2;
    while rt::monotonic_now() < busy_until {
        std::hint::spin_loop();
    }
    let overruns_before = p.overruns();
    let t = p.next();
    assert!(t.missed >= 3, "expected >= 3 missed deadlines, got {t:?}");
    assert_eq!(p.overruns(), overruns_before + 1);
    assert!(p.missed_total() >= 3);
    assert!(t.deadline_ns > busy_until, "skipped to a past deadline: {t:?}");
    assert_eq!(t.cycle, t0.cycle + 1 + t.missed);
    assert_eq!((t.deadline_ns - t0.deadline_ns) % period, 0, "phase lost");
}

#[test]
fn sleep_until_never_returns_early() {
    let now = rt::monotonic_now();
    for d in [now.saturating_sub(MS), now, now + 1, now + 50_000, now + 300_000, now + 2 * MS] {
        rt::sleep_until(d);
        assert!(rt::monotonic_now() >= d);
    }
}

#[test]
fn poll_readable_on_a_pipe() {
    use std::os::fd::AsFd;
    let (reader, mut writer) = std::io::pipe().unwrap();
    // Nothing written: false, and only once the deadline has passed.
    let deadline = rt::monotonic_now() + 2 * MS;
    assert!(!rt::poll_readable_until(reader.as_fd(), deadline).unwrap());
    assert!(rt::monotonic_now() >= deadline);
    // Past deadline, nothing there: false at once.
    assert!(!rt::poll_readable_until(reader.as_fd(), 0).unwrap());

    writer.write_all(b"x").unwrap();
    assert!(rt::poll_readable_until(reader.as_fd(), rt::monotonic_now() + 1_000 * MS).unwrap());
    // Data already queued is reported even with a deadline in the past.
    assert!(rt::poll_readable_until(reader.as_fd(), 0).unwrap());

    // Data written from another thread while waiting wakes the wait.
    let (reader2, mut writer2) = std::io::pipe().unwrap();
    let h = thread::spawn(move || {
        thread::sleep(std::time::Duration::from_millis(5));
        writer2.write_all(b"y").unwrap();
        writer2
    });
    assert!(rt::poll_readable_until(reader2.as_fd(), rt::monotonic_now() + 10_000 * MS).unwrap());
    drop(h.join().unwrap());
}

#[test]
fn set_fifo_reports_fifo_or_names_the_reason() {
    on_thread(|| match rt::set_fifo(10) {
        Ok(s) => {
            assert_eq!(s.policy, SchedPolicy::Fifo);
            assert_eq!(s.priority, 10);
            assert_eq!(rt::current_sched().unwrap(), s);
            let back = rt::set_normal().unwrap();
            assert_eq!(back.policy, SchedPolicy::Other);
            assert_eq!(back.priority, 0);
        }
        Err(e) => {
            eprintln!("set_fifo refused, diagnosed as: {e}");
            assert!(!is_root(), "root must get SCHED_FIFO here (platform notes): {e}");
            assert!(
                matches!(
                    e,
                    RtError::NoRtPermission { .. }
                        | RtError::RtRuntimeZero
                        | RtError::CgroupNoRtBudget { .. }
                        | RtError::RtDeniedByPolicy { .. }
                ),
                "undiagnosed failure: {e:?}"
            );
        }
    });
}

#[test]
fn set_fifo_rejects_out_of_range_priorities() {
    on_thread(|| {
        assert!(matches!(rt::set_fifo(0), Err(RtError::InvalidPriority { requested: 0, .. })));
        assert!(matches!(rt::set_fifo(100), Err(RtError::InvalidPriority { requested: 100, .. })));
        assert_eq!(rt::current_sched().unwrap().policy, SchedPolicy::Other);
    });
}

#[test]
fn affinity_pins_and_reports() {
    on_thread(|| {
        let allowed = rt::current_affinity().unwrap();
        assert!(!allowed.is_empty());
        let last = *allowed.last().unwrap();
        assert_eq!(rt::set_affinity(&[last]).unwrap(), vec![last]);
        assert_eq!(rt::current_affinity().unwrap(), vec![last]);
        match rt::set_affinity(&[100_000]) {
            Err(RtError::Affinity { cpus, allowed: a, .. }) => {
                assert_eq!(cpus, vec![100_000]);
                assert_eq!(a, vec![last]);
            }
            other => panic!("expected Affinity error, got {other:?}"),
        }
        assert!(matches!(rt::set_affinity(&[]), Err(RtError::Affinity { .. })));
    });
}

#[test]
fn lock_memory_locks_pages() {
    let _g = mlock_guard();
    match rt::lock_memory() {
        Ok(()) => {
            assert!(rt::locked_memory_kib().unwrap() > 0, "VmLck is 0 after mlockall");
            rt::unlock_memory().unwrap();
        }
        Err(e) => {
            assert!(!is_root(), "root must be able to mlockall: {e}");
            assert!(matches!(e, RtError::MemlockLimit { .. } | RtError::MemlockDenied), "{e:?}");
        }
    }
}

#[test]
fn cpu_dma_latency_writes_a_binary_zero_and_holds() {
    // A missing device degrades to None.
    assert!(rt::CpuDmaLatency::request_at(Path::new("/nonexistent/cpu_dma_latency"), 0)
        .unwrap()
        .is_none());

    // The request is a 4-byte native-endian s32.
    let dir = std::env::temp_dir().join(format!("ehsd-rt-dma-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("cpu_dma_latency");
    std::fs::write(&f, b"").unwrap();
    let g = rt::CpuDmaLatency::request_at(&f, 0).unwrap().expect("regular file opens");
    assert_eq!(g.target_us(), 0);
    assert_eq!(std::fs::read(&f).unwrap(), 0i32.to_ne_bytes());
    drop(g);
    std::fs::remove_dir_all(&dir).unwrap();

    if Path::new(rt::CPU_DMA_LATENCY_PATH).exists() && is_root() {
        let g = rt::CpuDmaLatency::request(0).unwrap().expect("device exists");
        assert_eq!(rt::current_cpu_dma_latency_us().unwrap(), 0, "QoS target not 0 while held");
        drop(g);
    }
}

#[test]
fn setup_best_effort_and_require() {
    let _g = mlock_guard();
    let root = is_root();
    // Best effort with an impossible CPU: runs, and says what is missing.
    let report = on_thread(|| {
        let cfg = RtConfig { cpus: vec![4000], fifo_priority: Some(5), ..RtConfig::default() };
        let s = rt::setup_current_thread(&cfg).expect("best effort never fails on settings");
        let r = s.report().clone();
        rt::set_normal().unwrap();
        r
    });
    eprintln!("best-effort report: {report:?}");
    assert!(report.degraded.iter().any(|d| d.starts_with("CPU affinity")), "{report:?}");
    if root {
        assert_eq!(report.policy, SchedPolicy::Fifo);
        assert_eq!(report.priority, 5);
        assert!(report.memory_locked);
        assert!(report.is_realtime());
        assert_eq!(report.cpu_dma_latency_held, Path::new(rt::CPU_DMA_LATENCY_PATH).exists());
    }
    rt::unlock_memory().unwrap();

    // Require: the same impossible CPU is an error naming it.
    let err = on_thread(|| {
        // Only affinity asked for, so the failure cannot come from an earlier step.
        let cfg = RtConfig {
            policy: RtPolicy::Require,
            cpus: vec![4000],
            lock_memory: false,
            fifo_priority: None,
            cpu_dma_latency: false,
            ..RtConfig::default()
        };
        rt::setup_current_thread(&cfg).map(|s| s.report().clone())
    });
    rt::unlock_memory().unwrap();
    match err {
        Err(RtError::Affinity { cpus, .. }) => assert_eq!(cpus, vec![4000]),
        other => panic!("expected Affinity error, got {other:?}"),
    }

    // Require with achievable settings succeeds as root, pinned where asked.
    if root {
        let r = on_thread(|| {
            let cpu = *rt::current_affinity().unwrap().first().unwrap();
            let cfg =
                RtConfig { policy: RtPolicy::Require, cpus: vec![cpu], ..RtConfig::default() };
            let s = rt::setup_current_thread(&cfg).unwrap();
            let r = s.report().clone();
            rt::set_normal().unwrap();
            (r, cpu)
        });
        rt::unlock_memory().unwrap();
        assert_eq!(r.0.affinity, vec![r.1]);
        assert!(r.0.degraded.iter().all(|d| d.starts_with("cpu_dma_latency")), "{:?}", r.0);
        assert_eq!(r.0.policy, SchedPolicy::Fifo);
    }
}

#[test]
fn rt_config_parses_from_toml() {
    let cfg: RtConfig =
        toml::from_str("policy = \"require\"\nfifo_priority = 70\ncpus = [1]\n").unwrap();
    assert_eq!(cfg.policy, RtPolicy::Require);
    assert_eq!(cfg.fifo_priority, Some(70));
    assert_eq!(cfg.cpus, vec![1]);
    assert!(cfg.lock_memory, "unspecified fields keep defaults");
    assert!(toml::from_str::<RtConfig>("polcy = \"require\"\n").is_err(), "typos are rejected");
}

#[test]
fn sigterm_sets_the_shutdown_flag() {
    // The only test that raises a signal: a second SIGTERM would exit the test process.
    let flag = rt::install_shutdown_handler().unwrap();
    assert!(std::ptr::eq(flag, rt::install_shutdown_handler().unwrap()), "idempotent, same flag");
    assert!(!flag.load(Ordering::SeqCst));
    signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
    assert!(flag.load(Ordering::SeqCst));
    assert!(rt::shutdown_requested());
}

#[test]
fn hot_path_calls_do_not_allocate() {
    use std::os::fd::AsFd;
    let (reader, _writer) = std::io::pipe().unwrap();
    let mut p = Periodic::new(100_000);
    assert_no_alloc::reset_violation_count();
    assert_no_alloc::assert_no_alloc(|| {
        for _ in 0..5 {
            let t = p.next();
            std::hint::black_box(t);
        }
        p.plan(rt::monotonic_now() + 10 * MS);
        rt::sleep_until(rt::monotonic_now() + 10_000);
        let r = rt::poll_readable_until(reader.as_fd(), rt::monotonic_now() + 20_000);
        assert!(matches!(r, Ok(false)));
        std::hint::black_box(rt::shutdown_requested());
    });
    assert_eq!(assert_no_alloc::violation_count(), 0, "hot-path rt calls allocated");
    // The checker itself works: an allocation inside is counted.
    assert_no_alloc::assert_no_alloc(|| std::hint::black_box(Vec::<u8>::with_capacity(16)));
    assert!(assert_no_alloc::violation_count() > 0);
}

#[test]
fn can_open_errors_are_clear() {
    match CanBus::open("ehsdnosuch0") {
        Err(e @ CanBusError::NoDevice { .. }) => assert_eq!(
            e.to_string(),
            "interface ehsdnosuch0 not found: the kernel has no CAN/vcan support or the link is down"
        ),
        other => panic!("expected NoDevice, got {other:?}"),
    }
    match CanBus::open("vcan0") {
        Ok(_) => eprintln!("vcan0 exists: the round-trip test covers it"),
        Err(e) => assert!(
            matches!(e, CanBusError::NoDevice { .. } | CanBusError::NoCanSupport),
            "unclear error opening vcan0: {e:?}"
        ),
    }
}

#[test]
fn vcan0_round_trip_when_present() {
    let Ok(mut tx) = CanBus::open("vcan0") else {
        eprintln!("skipped: no vcan0 on this kernel");
        return;
    };
    let mut rx = CanBus::open("vcan0").unwrap();
    let ext = 0x18FF_0001 | CAN_EFF_FLAG;
    rx.set_filters(&[0x181, ext]).unwrap();
    assert!(rx.set_recv_buffer_bytes(64 * 1024).unwrap() > 0);
    assert_eq!(rx.recv_raw().unwrap(), None, "non-blocking read of an empty queue");

    let a = RawFrame { id: 0x181, len: 3, data: [1, 2, 3, 0, 0, 0, 0, 0] };
    let filtered = RawFrame { id: 0x182, len: 1, data: [9; 8] };
    let b = RawFrame { id: ext, len: 8, data: [7; 8] };
    for f in [&a, &filtered, &b] {
        assert_eq!(tx.send_raw(f).unwrap(), SendOutcome::Sent);
    }
    let mut got = Vec::new();
    let deadline = rt::monotonic_now() + 1_000 * MS;
    while got.len() < 2 && rx.wait_readable_until(deadline).unwrap() {
        while let Some(f) = rx.recv_raw().unwrap() {
            got.push(f);
        }
    }
    assert_eq!(got, vec![a, b]);
    assert!(
        !rx.wait_readable_until(rt::monotonic_now() + 5 * MS).unwrap(),
        "filtered frame leaked"
    );
    assert_eq!(tx.stats().tx_frames, 3);
    assert_eq!(rx.stats().rx_frames, 2);
    assert!(tx.send_raw(&RawFrame { id: 0x1, len: 9, data: [0; 8] }).is_err());
}
