//! The client side of the command service (`ehsd/<instance>/command`), shared by ehs-ctl and
//! ehs-supervisor: open the service, send one request, collect its response without blocking
//! ([`CommandClient::send`] + [`PendingCommand::try_receive`]) or with a deadline
//! ([`CommandClient::call`]).

use std::time::{Duration, Instant};

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::request_response::RequestResponseOpenError;

use super::services::{port_err, CommandService, IpcError, ServiceNames};
use super::{CommandRequest, CommandResponse};

type RawClient = Client<ipc::Service, CommandRequest, (), CommandResponse, ()>;
type RawPending = PendingResponse<ipc::Service, CommandRequest, (), CommandResponse, ()>;

/// How long past a request's deadline a client waits for the answer: the daemon's server
/// waits 50 ms past it for the loop's reply, then answers.
pub const REPLY_GRACE: Duration = Duration::from_millis(250);

/// Why a command got no response.
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    #[error("the service {service} was not found: is ehsd running with that instance and root?")]
    NoService { service: String },
    #[error("no ehsd serves {service}: the daemon is not running (or has telemetry disabled)")]
    NoServer { service: String },
    #[error(
        "no response on {service} by the command's deadline ({timeout_ms} ms, waited {} ms more): \
         the daemon is busy or hung; it applies a command by its deadline or never, so it will \
         not act on this one now, but whether it did in time is unknown (see `ehs-ctl status`)",
        REPLY_GRACE.as_millis()
    )]
    Timeout { service: String, timeout_ms: u64 },
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Opens the command service only if it exists (the daemon or a supervisor created it), so a
/// mistyped instance is an error, not a new empty service.
pub fn open_command_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<CommandService, CallError> {
    let name = ServiceName::new(&names.command).map_err(|e| IpcError::Service {
        service: names.command.clone(),
        reason: format!("{e:?}"),
    })?;
    node.service_builder(&name)
        .request_response::<CommandRequest, CommandResponse>()
        .open()
        .map_err(|e| match e {
            RequestResponseOpenError::DoesNotExist => {
                CallError::NoService { service: names.command.clone() }
            }
            e => CallError::Ipc(IpcError::Service {
                service: names.command.clone(),
                reason: format!("{e:?}"),
            }),
        })
}

/// One client port (not `Send`: create it on the thread that uses it).
pub struct CommandClient {
    client: RawClient,
    service: String,
}

/// A request in flight.
pub struct PendingCommand {
    pending: RawPending,
}

impl PendingCommand {
    /// The response, if it has arrived.
    pub fn try_receive(&self) -> Result<Option<CommandResponse>, String> {
        self.pending.receive().map(|r| r.map(|r| *r)).map_err(|e| format!("{e:?}"))
    }
}

impl CommandClient {
    pub fn new(svc: &CommandService, names: &ServiceNames) -> Result<Self, IpcError> {
        let client = svc.client_builder().create().map_err(|e| port_err(&names.command, e))?;
        Ok(Self { client, service: names.command.clone() })
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Sends `req`; `NoServer` if no daemon serves the service.
    pub fn send(&self, req: &CommandRequest) -> Result<PendingCommand, CallError> {
        let pending = self.client.send_copy(*req).map_err(|e| IpcError::Port {
            service: self.service.clone(),
            reason: format!("send: {e:?}"),
        })?;
        if pending.number_of_server_connections() == 0 {
            return Err(CallError::NoServer { service: self.service.clone() });
        }
        Ok(PendingCommand { pending })
    }

    /// Sends `req` with its deadline `timeout` from now (unless it has one), and waits for the
    /// response until [`REPLY_GRACE`] after the deadline (polling every 0.5 ms): the daemon
    /// answers a command it has not applied by the deadline with `Timeout` ("never will").
    pub fn call(
        &self,
        req: &CommandRequest,
        timeout: Duration,
    ) -> Result<CommandResponse, CallError> {
        let t0 = Instant::now();
        let mut req = *req;
        if req.deadline_ns == 0 {
            req.deadline_ns = crate::rt::monotonic_now() + timeout.as_nanos() as u64;
        }
        let wait = Duration::from_nanos(req.deadline_ns.saturating_sub(crate::rt::monotonic_now()))
            + REPLY_GRACE;
        let pending = self.send(&req)?;
        loop {
            if let Some(r) = pending.try_receive().map_err(|reason| IpcError::Port {
                service: self.service.clone(),
                reason: format!("receive: {reason}"),
            })? {
                return Ok(r);
            }
            if t0.elapsed() >= wait {
                return Err(CallError::Timeout {
                    service: self.service.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}
