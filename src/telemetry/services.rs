//! Service names, node creation and QoS shared by every ehsd process, so the daemon, logger,
//! supervisor, taps and ehs-ctl open exactly the same services.
//!
//! Names: `ehsd/<instance>/<service>`; the instance comes from `[telemetry] instance` (one per
//! axis; tests use unique ones so parallel runs never collide).

use std::path::Path;

use iceoryx2::prelude::*;

use super::command::{CommandRecord, CommandRequest, CommandResponse};
use super::sample::TelemetrySample;
use super::status::{StatusSample, SupervisorHeartbeat};

/// Telemetry subscriber buffer: 2 s at 1 kHz, so a logger that stalls for a disk flush
/// loses nothing (safe overflow drops the oldest, which the cycle counter reveals as a gap).
pub const TELEMETRY_BUFFER: usize = 2048;
/// History a late subscriber receives at connect (taps get a screenful at once).
pub const TELEMETRY_HISTORY: usize = 1000;
/// Subscribers per instance: logger, supervisor and this many taps.
pub const MAX_SUBSCRIBERS: usize = 16;
/// Status and heartbeat buffers (10 Hz services).
pub const STATUS_BUFFER: usize = 64;
/// Nodes per service: the subscribers and a few more (daemon, supervisor, ehs-ctl).
pub const MAX_NODES: usize = MAX_SUBSCRIBERS + 4;

/// Settings of a publish-subscribe service, all set explicitly so that they do not depend on
/// iceoryx2's own config file (docs/telemetry.md, "Services", lists them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// A full subscriber buffer drops its oldest sample; the publisher never waits.
    pub safe_overflow: bool,
    pub subscriber_max_buffer_size: usize,
    /// Samples a late subscriber receives at connect.
    pub history_size: usize,
    /// Samples one subscriber may hold at a time.
    pub subscriber_max_borrowed_samples: usize,
    pub max_subscribers: usize,
    pub max_publishers: usize,
    pub max_nodes: usize,
}

/// Per-cycle telemetry: 2 s of buffer, 1 s of history, one publisher (the daemon).
pub const TELEMETRY_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    subscriber_max_buffer_size: TELEMETRY_BUFFER,
    history_size: TELEMETRY_HISTORY,
    subscriber_max_borrowed_samples: 4,
    max_subscribers: MAX_SUBSCRIBERS,
    max_publishers: 1,
    max_nodes: MAX_NODES,
};

/// The daemon's 10 Hz status: a late subscriber gets the latest sample at once.
pub const STATUS_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    subscriber_max_buffer_size: STATUS_BUFFER,
    history_size: 1,
    subscriber_max_borrowed_samples: 2,
    max_subscribers: MAX_SUBSCRIBERS,
    max_publishers: 1,
    max_nodes: MAX_NODES,
};

/// Commands the daemon acted on (`CommandRecord`): a late subscriber (a restarted logger) gets
/// the last 64 at connect.
pub const COMMAND_LOG_QOS: PubSubQos = PubSubQos {
    safe_overflow: true,
    subscriber_max_buffer_size: STATUS_BUFFER,
    history_size: STATUS_BUFFER,
    subscriber_max_borrowed_samples: 2,
    max_subscribers: MAX_SUBSCRIBERS,
    max_publishers: 1,
    max_nodes: MAX_NODES,
};

/// The supervisor's heartbeat, as the status but with room for two publishers (ehs-supervisor
/// is the only one among the ehsd tools).
pub const HEARTBEAT_QOS: PubSubQos = PubSubQos { max_publishers: 2, ..STATUS_QOS };

/// Settings of the command service (request-response), all set explicitly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandQos {
    pub max_servers: usize,
    pub max_clients: usize,
    pub max_active_requests_per_client: usize,
    pub max_loaned_requests: usize,
    pub max_response_buffer_size: usize,
    pub max_borrowed_responses_per_pending_response: usize,
    pub safe_overflow_for_requests: bool,
    pub safe_overflow_for_responses: bool,
    pub max_nodes: usize,
}

/// One server (the daemon), a client per tool; a command is answered before the next is sent.
pub const COMMAND_QOS: CommandQos = CommandQos {
    max_servers: 1,
    max_clients: MAX_SUBSCRIBERS,
    max_active_requests_per_client: 2,
    max_loaned_requests: 2,
    max_response_buffer_size: 2,
    max_borrowed_responses_per_pending_response: 2,
    safe_overflow_for_requests: true,
    safe_overflow_for_responses: true,
    max_nodes: MAX_NODES,
};

/// Errors of the iceoryx2 layer, with the service it concerns.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("telemetry.instance {0:?}: {1}")]
    Name(String, String),
    #[error("iceoryx2 node: {0}")]
    Node(String),
    #[error("iceoryx2 service {service}: {reason}")]
    Service { service: String, reason: String },
    #[error("iceoryx2 port on {service}: {reason}")]
    Port { service: String, reason: String },
}

/// The service names of one instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    pub instance: String,
    /// Per-cycle [`TelemetrySample`] (publish-subscribe).
    pub telemetry: String,
    /// 10 Hz [`StatusSample`] (publish-subscribe).
    pub status: String,
    /// Operator and supervisor commands ([`CommandRequest`] → [`CommandResponse`]).
    pub command: String,
    /// The supervisor's 10 Hz [`SupervisorHeartbeat`] (publish-subscribe).
    pub supervisor: String,
    /// Every command the daemon acted on, [`CommandRecord`] (publish-subscribe).
    pub command_log: String,
}

/// Valid instance names: 1–32 of `[A-Za-z0-9_-]` (they become part of file names).
pub fn validate_instance(instance: &str) -> Result<(), String> {
    if instance.is_empty() || instance.len() > 32 {
        return Err("must be 1 to 32 characters".into());
    }
    if let Some(c) =
        instance.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        return Err(format!("character {c:?} not allowed (use A-Z a-z 0-9 _ -)"));
    }
    Ok(())
}

impl ServiceNames {
    pub fn new(instance: &str) -> Result<Self, IpcError> {
        validate_instance(instance).map_err(|r| IpcError::Name(instance.into(), r))?;
        let n = |s: &str| format!("ehsd/{instance}/{s}");
        Ok(Self {
            instance: instance.into(),
            telemetry: n("telemetry"),
            status: n("status"),
            command: n("command"),
            supervisor: n("supervisor"),
            command_log: n("command_log"),
        })
    }
}

/// Where iceoryx2 keeps its files, and the node's own settings.
#[derive(Debug, Clone, Default)]
pub struct IpcOptions {
    /// iceoryx2 root directory (default `/tmp/iceoryx2/`). Under systemd with `PrivateTmp=`,
    /// every unit must point at the same shared directory (docs/operations.md).
    pub root_path: Option<std::path::PathBuf>,
}

/// The iceoryx2 config for `opts`: iceoryx2's global one (its config file, e.g.
/// `/etc/iceoryx2/iceoryx2.toml` written by tools/install, or its defaults), with the root
/// path replaced if `opts` names one.
pub fn ipc_config(opts: &IpcOptions) -> Result<Config, IpcError> {
    quiet_iceoryx2_logs(); // loading the global config logs at Info
    let mut cfg = Config::global_config().clone();
    if let Some(root) = &opts.root_path {
        let mut s = root.to_string_lossy().into_owned();
        if !s.ends_with('/') {
            s.push('/');
        }
        let p = iceoryx2::prelude::Path::new(s.as_bytes())
            .map_err(|e| IpcError::Node(format!("root_path {}: {e:?}", root.display())))?;
        cfg.global.set_root_path(&p);
    }
    Ok(cfg)
}

/// The iceoryx2 root the processes of `opts` meet under: the replaced root, else the one of
/// iceoryx2's global config file (`/etc/iceoryx2/iceoryx2.toml` on an installed rig), else
/// iceoryx2's default. What error messages name, so an operator sees where a tool looked.
pub fn effective_root(opts: &IpcOptions) -> std::path::PathBuf {
    match ipc_config(opts) {
        Ok(cfg) => std::path::PathBuf::from(cfg.global.root_path().to_string()),
        Err(_) => opts.root_path.clone().unwrap_or_else(|| default_root().to_path_buf()),
    }
}

/// Creates a node named `name` with the signal handling left to the program (ehsd has its
/// own SIGTERM handler). Node creation also removes resources of dead nodes (a `kill -9`ed
/// process), so a restart just works.
pub fn create_node(name: &str, opts: &IpcOptions) -> Result<Node<ipc::Service>, IpcError> {
    quiet_iceoryx2_logs();
    let cfg = ipc_config(opts)?;
    let node_name =
        NodeName::new(name).map_err(|e| IpcError::Node(format!("name {name:?}: {e:?}")))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| {
            // iceoryx2 names no path: say which root it was given (telemetry.root_path or
            // EHSD_IPC_ROOT), the usual cause being one that is not a writable directory.
            let root = opts.root_path.as_ref().map_or_else(
                || "iceoryx2's default root".to_string(),
                |r| {
                    format!(
                        "root {} (telemetry.root_path or {})",
                        r.display(),
                        super::config::ROOT_ENV
                    )
                },
            );
            IpcError::Node(format!("{e:?} under {root}"))
        })?;
    Ok(node)
}

/// iceoryx2 logs to stdout at Info by default (including a warning that no config file was
/// found); ehsd's stdout carries its JSON status. Only errors get through, unless
/// `IOX2_LOG_LEVEL` says otherwise.
fn quiet_iceoryx2_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

fn service_name(s: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(s)
        .map_err(|e| IpcError::Service { service: s.into(), reason: format!("{e:?}") })
}

fn service_err(service: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Service { service: service.into(), reason: format!("{e:?}") }
}

/// Port-creation error with its service.
pub fn port_err(service: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Port { service: service.into(), reason: format!("{e:?}") }
}

/// Telemetry pub-sub service type.
pub type TelemetryService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    TelemetrySample,
    (),
>;
/// Status pub-sub service type.
pub type StatusService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, StatusSample, ()>;
/// Command log pub-sub service type.
pub type CommandLogService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    CommandRecord,
    (),
>;
/// Supervisor heartbeat pub-sub service type.
pub type HeartbeatService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    SupervisorHeartbeat,
    (),
>;
/// Command request-response service type.
pub type CommandService = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    CommandRequest,
    (),
    CommandResponse,
    (),
>;

/// A publish-subscribe builder with every setting of `qos`.
fn pub_sub<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
    qos: &PubSubQos,
) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<T, (), ipc::Service>, IpcError> {
    Ok(node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(qos.safe_overflow)
        .history_size(qos.history_size)
        .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
        .subscriber_max_borrowed_samples(qos.subscriber_max_borrowed_samples)
        .max_subscribers(qos.max_subscribers)
        .max_publishers(qos.max_publishers)
        .max_nodes(qos.max_nodes))
}

/// Opens (or creates) the per-cycle telemetry service. Safe overflow: a slow subscriber
/// loses its oldest samples; the publisher never waits.
pub fn telemetry_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<TelemetryService, IpcError> {
    pub_sub::<TelemetrySample>(node, &names.telemetry, &TELEMETRY_QOS)?
        .open_or_create()
        .map_err(|e| service_err(&names.telemetry, e))
}

/// Opens (or creates) the 10 Hz status service.
pub fn status_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<StatusService, IpcError> {
    pub_sub::<StatusSample>(node, &names.status, &STATUS_QOS)?
        .open_or_create()
        .map_err(|e| service_err(&names.status, e))
}

/// Opens (or creates) the supervisor heartbeat service.
pub fn heartbeat_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<HeartbeatService, IpcError> {
    pub_sub::<SupervisorHeartbeat>(node, &names.supervisor, &HEARTBEAT_QOS)?
        .open_or_create()
        .map_err(|e| service_err(&names.supervisor, e))
}

/// Opens (or creates) the command log service.
pub fn command_log_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<CommandLogService, IpcError> {
    pub_sub::<CommandRecord>(node, &names.command_log, &COMMAND_LOG_QOS)?
        .open_or_create()
        .map_err(|e| service_err(&names.command_log, e))
}

/// Opens (or creates) the command service: one server (the daemon), a few clients.
pub fn command_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<CommandService, IpcError> {
    let q = &COMMAND_QOS;
    node.service_builder(&service_name(&names.command)?)
        .request_response::<CommandRequest, CommandResponse>()
        .max_servers(q.max_servers)
        .max_clients(q.max_clients)
        .max_active_requests_per_client(q.max_active_requests_per_client)
        .max_loaned_requests(q.max_loaned_requests)
        .max_response_buffer_size(q.max_response_buffer_size)
        .max_borrowed_responses_per_pending_response(q.max_borrowed_responses_per_pending_response)
        .enable_safe_overflow_for_requests(q.safe_overflow_for_requests)
        .enable_safe_overflow_for_responses(q.safe_overflow_for_responses)
        .max_nodes(q.max_nodes)
        .open_or_create()
        .map_err(|e| service_err(&names.command, e))
}

/// Default root of iceoryx2's files, for messages and docs.
pub fn default_root() -> &'static Path {
    Path::new("/tmp/iceoryx2")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_names_are_checked() {
        assert!(ServiceNames::new("axis1").is_ok());
        assert_eq!(ServiceNames::new("x_2").unwrap().telemetry, "ehsd/x_2/telemetry");
        for bad in ["", "a/b", "a b", "ä", &"x".repeat(33)] {
            let e = ServiceNames::new(bad).unwrap_err().to_string();
            assert!(e.contains("telemetry.instance"), "{bad:?}: {e}");
        }
    }
}
