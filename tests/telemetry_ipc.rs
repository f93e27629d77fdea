//! The iceoryx2 services of one instance, through real shared memory, in one process: a
//! published sample arrives bit for bit, a late subscriber gets the history, a command gets
//! its response, and two instances do not see each other.

use std::time::{Duration, Instant};

use ehsd::telemetry::services::{self, IpcOptions, ServiceNames};
use ehsd::telemetry::{
    CommandKind, CommandRequest, CommandResponse, CommandResult, TelemetrySample,
};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::service::port_factory::PortFactory;

fn opts(dir: &tempfile::TempDir) -> IpcOptions {
    IpcOptions { root_path: Some(dir.path().to_path_buf()) }
}

fn unique(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

#[test]
fn samples_arrive_intact_and_late_subscribers_get_history() {
    let dir = tempfile::tempdir().unwrap();
    let o = opts(&dir);
    let names = ServiceNames::new(&unique("pub")).unwrap();
    let node = services::create_node("pub", &o).unwrap();
    let svc = services::telemetry_service(&node, &names).unwrap();
    // The payload's iceoryx2 type name is what other languages subscribe by, and the logger's
    // MCAP schema carries the same name and version.
    let payload = svc.static_config().message_type_details().payload.type_name().to_string();
    assert_eq!(payload, "ehsd.TelemetrySample.v2");
    assert_eq!(payload, ehsd::logger::json::TELEMETRY_SCHEMA_NAME);
    let publisher = svc.publisher_builder().create().unwrap();
    let early = svc.subscriber_builder().create().unwrap();
    for k in 0..10u64 {
        let mut s =
            TelemetrySample { cycle: k, rho: 0.25 * k as f64, flags: 5, ..Default::default() };
        s.rejects[2] = k as u32;
        publisher.send_copy(s).unwrap();
    }
    let late = svc.subscriber_builder().create().unwrap();
    let mut seen = Vec::new();
    while let Some(s) = early.receive().unwrap() {
        seen.push(*s);
    }
    assert_eq!(seen.len(), 10);
    for (k, s) in seen.iter().enumerate() {
        assert_eq!(
            (s.cycle, s.rho, s.rejects[2], s.flags),
            (k as u64, 0.25 * k as f64, k as u32, 5)
        );
    }
    // The late subscriber is served the history on its first receive.
    publisher.update_connections().unwrap();
    let mut late_seen = 0;
    while let Some(_s) = late.receive().unwrap() {
        late_seen += 1;
    }
    assert_eq!(late_seen, 10, "history of a late subscriber");

    // Another instance in the same root sees nothing of this one.
    let other = ServiceNames::new(&unique("other")).unwrap();
    let svc2 = services::telemetry_service(&node, &other).unwrap();
    let sub2 = svc2.subscriber_builder().create().unwrap();
    publisher.send_copy(TelemetrySample::default()).unwrap();
    assert!(sub2.receive().unwrap().is_none());
}

#[test]
fn a_command_gets_its_response() {
    let dir = tempfile::tempdir().unwrap();
    let o = opts(&dir);
    let names = ServiceNames::new(&unique("cmd")).unwrap();
    let node = services::create_node("srv", &o).unwrap();
    let svc = services::command_service(&node, &names).unwrap();
    let server = svc.server_builder().create().unwrap();
    let client = svc.client_builder().create().unwrap();
    let req =
        CommandRequest::new(CommandKind::LoadReference, 0).with_text("kind = \"sine\"").unwrap();
    let pending = client.send_copy(req).unwrap();
    let t0 = Instant::now();
    let active = loop {
        if let Some(a) = server.receive().unwrap() {
            break a;
        }
        assert!(t0.elapsed() < Duration::from_secs(2), "request not received");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(active.command_kind(), Some(CommandKind::LoadReference));
    assert_eq!(active.text().unwrap(), "kind = \"sine\"");
    let mut resp = CommandResponse::new(CommandResult::Rejected, "amplitude_m: must be positive");
    resp.cycle = 77;
    active.send_copy(resp).unwrap();
    let got = loop {
        if let Some(r) = pending.receive().unwrap() {
            break *r;
        }
        assert!(t0.elapsed() < Duration::from_secs(2), "response not received");
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(got.command_result(), Some(CommandResult::Rejected));
    assert_eq!((got.cycle, got.message()), (77, "amplitude_m: must be positive"));
}
