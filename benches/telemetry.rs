//! Publish cost of one TelemetrySample (loan_uninit + write_payload + send) at the daemon's
//! 1 kHz pace, with 0, 1 and 3 subscribers draining every 5 ms on their own threads (like
//! ehs-logger). Prints p50/p99/p99.9/max per case as a Markdown table (docs/BENCHMARKS.md).
//! Not criterion: the tail (p99) is the number that matters for a 1 kHz loop.
//!
//! `cargo bench --bench telemetry` (env `TELEMETRY_BENCH_SAMPLES`, default 5000 per case).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use ehsd::histogram::LogHistogram;
use ehsd::rt::{monotonic_now, sleep_until};
use ehsd::telemetry::services::{self, IpcOptions, ServiceNames, TELEMETRY_BUFFER};
use ehsd::telemetry::TelemetrySample;
use iceoryx2::port::update_connections::UpdateConnections;

fn case(subscribers: usize, samples: usize) -> (LogHistogram, u64) {
    let dir = tempfile::tempdir().unwrap();
    let opts = IpcOptions { root_path: Some(dir.path().to_path_buf()) };
    let names = ServiceNames::new(&format!("bench{}-{subscribers}", std::process::id())).unwrap();
    let node = services::create_node("bench-pub", &opts).unwrap();
    let svc = services::telemetry_service(&node, &names).unwrap();
    let publisher = svc.publisher_builder().create().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(Barrier::new(subscribers + 1));
    let threads: Vec<_> = (0..subscribers)
        .map(|k| {
            let (opts, names, stop, ready) =
                (opts.clone(), names.clone(), stop.clone(), ready.clone());
            std::thread::spawn(move || {
                let node = services::create_node(&format!("bench-sub{k}"), &opts).unwrap();
                let svc = services::telemetry_service(&node, &names).unwrap();
                let sub = svc.subscriber_builder().buffer_size(TELEMETRY_BUFFER).create().unwrap();
                ready.wait();
                let mut got = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    while let Ok(Some(_)) = sub.receive() {
                        got += 1;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                while let Ok(Some(_)) = sub.receive() {
                    got += 1;
                }
                got
            })
        })
        .collect();
    ready.wait();
    publisher.update_connections().unwrap();
    let mut hist = LogHistogram::new();
    let mut deadline = monotonic_now();
    let warmup = 500;
    for c in 0..(warmup + samples) as u64 {
        deadline += 1_000_000;
        sleep_until(deadline);
        let s = TelemetrySample {
            cycle: c,
            time_ns: monotonic_now(),
            rho: c as f64,
            ..Default::default()
        };
        let t0 = Instant::now();
        let loan = publisher.loan_uninit().unwrap();
        let loan = loan.write_payload(s);
        loan.send().unwrap();
        let dt = t0.elapsed().as_nanos() as u64;
        if c >= warmup as u64 {
            hist.record(dt);
        }
    }
    std::thread::sleep(Duration::from_millis(20));
    stop.store(true, Ordering::Relaxed);
    let received: u64 = threads.into_iter().map(|t| t.join().unwrap()).sum();
    (hist, received)
}

fn main() {
    let samples: usize =
        std::env::var("TELEMETRY_BENCH_SAMPLES").ok().and_then(|v| v.parse().ok()).unwrap_or(5000);
    println!("| subscribers | samples | p50 (µs) | p99 (µs) | p99.9 (µs) | max (µs) | received by all subscribers |");
    println!("|---|---|---|---|---|---|---|");
    for subs in [0, 1, 3] {
        let (h, got) = case(subs, samples);
        let s = h.summary_us();
        println!(
            "| {subs} | {} | {:.2} | {:.2} | {:.2} | {:.1} | {got} of {} |",
            s.count,
            s.p50_us,
            s.p99_us,
            s.p999_us,
            s.max_us,
            (samples + 500) * subs
        );
    }
}
