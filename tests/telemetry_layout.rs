//! The layouts that docs/telemetry.md and the Python client are generated from
//! (`ehsd::telemetry::layout`) are the ones iceoryx2 records for the services: type name, size
//! and alignment of every payload, and the QoS of each service as documented.

use ehsd::telemetry::layout::{layouts, Layout};
use ehsd::telemetry::services::{
    self, IpcOptions, PubSubQos, ServiceNames, COMMAND_QOS, HEARTBEAT_QOS, STATUS_QOS,
    TELEMETRY_QOS,
};
use iceoryx2::prelude::PortFactory;
use iceoryx2::service::static_config::message_type_details::{MessageTypeDetails, TypeDetail};
use iceoryx2::service::static_config::publish_subscribe::StaticConfig as PubSubConfig;

fn layout(rust: &str) -> Layout {
    layouts().into_iter().find(|l| l.rust == rust).unwrap()
}

fn same(what: &str, d: &TypeDetail, l: &Layout) {
    assert_eq!(
        (d.type_name().to_string(), d.size(), d.alignment()),
        (l.type_name.to_owned(), l.size, l.align),
        "{what}"
    );
}

/// No user header: iceoryx2's `()`, which other languages must declare the same way.
fn no_user_header(what: &str, m: &MessageTypeDetails) {
    let h = &m.user_header;
    assert_eq!((h.type_name().to_string(), h.size(), h.alignment()), ("()".into(), 0, 1), "{what}");
}

/// Payload type, user header and QoS of a publish-subscribe service.
fn pub_sub(what: &str, c: &PubSubConfig, l: &Layout, q: &PubSubQos) {
    same(what, &c.message_type_details().payload, l);
    no_user_header(what, c.message_type_details());
    let got = PubSubQos {
        safe_overflow: c.has_safe_overflow(),
        subscriber_max_buffer_size: c.subscriber_max_buffer_size(),
        history_size: c.history_size(),
        subscriber_max_borrowed_samples: c.subscriber_max_borrowed_samples(),
        max_subscribers: c.max_subscribers(),
        max_publishers: c.max_publishers(),
        max_nodes: c.max_nodes(),
    };
    assert_eq!(&got, q, "{what}");
}

#[test]
fn iceoryx2_records_the_documented_types_and_qos() {
    let dir = tempfile::tempdir().unwrap();
    let opts = IpcOptions { root_path: Some(dir.path().to_path_buf()) };
    let names = ServiceNames::new(&format!("layout{}", std::process::id())).unwrap();
    let node = services::create_node("layout-test", &opts).unwrap();

    let t = services::telemetry_service(&node, &names).unwrap();
    pub_sub("telemetry", t.static_config(), &layout("TelemetrySample"), &TELEMETRY_QOS);
    let s = services::status_service(&node, &names).unwrap();
    pub_sub("status", s.static_config(), &layout("StatusSample"), &STATUS_QOS);
    let h = services::heartbeat_service(&node, &names).unwrap();
    pub_sub("heartbeat", h.static_config(), &layout("SupervisorHeartbeat"), &HEARTBEAT_QOS);

    let c = services::command_service(&node, &names).unwrap();
    let sc = c.static_config();
    same("request", &sc.request_message_type_details().payload, &layout("CommandRequest"));
    same("response", &sc.response_message_type_details().payload, &layout("CommandResponse"));
    no_user_header("request", sc.request_message_type_details());
    no_user_header("response", sc.response_message_type_details());
    let q = &COMMAND_QOS;
    assert_eq!(
        (
            sc.max_servers(),
            sc.max_clients(),
            sc.max_active_requests_per_client(),
            sc.max_loaned_requests(),
            sc.max_response_buffer_size(),
            sc.max_borrowed_responses_per_pending_response(),
            sc.has_safe_overflow_for_requests(),
            sc.has_safe_overflow_for_responses(),
            sc.max_nodes(),
        ),
        (
            q.max_servers,
            q.max_clients,
            q.max_active_requests_per_client,
            q.max_loaned_requests,
            q.max_response_buffer_size,
            q.max_borrowed_responses_per_pending_response,
            q.safe_overflow_for_requests,
            q.safe_overflow_for_responses,
            q.max_nodes,
        )
    );
}
