//! Attaching a tap to one instance: wait for the daemon's services, subscribe, receive.
//!
//! Uses [`services`] so the QoS is exactly the daemon's. The tap only ever opens existing
//! services (it waits until the daemon, or another process of the instance, created them),
//! takes each sample by copy and returns it at once, and never publishes.

use std::io;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::telemetry::services::{
    self, port_err, IpcError, IpcOptions, ServiceNames, StatusService, TelemetryService,
};
use crate::telemetry::{StatusSample, TelemetrySample};

use super::gaps::GapCounter;

/// Poll period of the receive loops: the subscriber buffer holds 2 s, so this is about
/// latency of the output, not about losing samples.
pub const POLL: Duration = Duration::from_millis(2);
/// How often the loops look whether the publisher is still there.
const PUBLISHER_CHECK: Duration = Duration::from_millis(100);

/// Errors of a running tap.
#[derive(Debug, thiserror::Error)]
pub enum TapError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Io(#[from] io::Error),
}

/// A flag set by SIGINT, SIGTERM and SIGHUP, so every mode detaches cleanly (ports dropped,
/// terminal restored) instead of dying mid-write.
pub fn stop_flag() -> io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in
        [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGHUP]
    {
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// A tap attached to one instance's telemetry (and, once it exists, status) service.
pub struct Tap {
    node: Node<ipc::Service>,
    names: ServiceNames,
    telemetry_service: TelemetryService,
    telemetry: Subscriber<ipc::Service, TelemetrySample, ()>,
    status: Option<(StatusService, Subscriber<ipc::Service, StatusSample, ()>)>,
    last_status: Option<StatusSample>,
    last_status_try: Option<Instant>,
    /// Lost samples and restarts, from the cycle counter.
    pub gaps: GapCounter,
}

/// Whether the service `name` exists under the node's root.
fn exists(node: &Node<ipc::Service>, name: &str) -> Result<bool, IpcError> {
    let sn = ServiceName::new(name)
        .map_err(|e| IpcError::Service { service: name.into(), reason: format!("{e:?}") })?;
    <ipc::Service as iceoryx2::service::Service>::does_exist(
        &sn,
        node.config(),
        MessagingPattern::PublishSubscribe,
    )
    .map_err(|e| IpcError::Service { service: name.into(), reason: format!("{e:?}") })
}

impl Tap {
    /// Attaches to `names`' telemetry, waiting (polling every 100 ms) for the service to
    /// appear; `note` gets one message when it has to wait. `history`: past samples wanted at
    /// connect (at most [`services::TELEMETRY_HISTORY`]). `None`: `give_up` said so while
    /// waiting (a signal, the deadline, the terminal gone).
    pub fn attach(
        names: &ServiceNames,
        opts: &IpcOptions,
        history: usize,
        mut give_up: impl FnMut() -> bool,
        mut note: impl FnMut(&str),
    ) -> Result<Option<Self>, IpcError> {
        let node = services::create_node("ehs-tap", opts)?;
        let mut told = false;
        while !exists(&node, &names.telemetry)? {
            if !told {
                let root = opts.root_path.as_deref().unwrap_or(services::default_root());
                note(&format!(
                    "waiting for {} under {} (is ehsd running with [telemetry] enabled and the same instance and root?)",
                    names.telemetry,
                    root.display()
                ));
                told = true;
            }
            if give_up() {
                return Ok(None);
            }
            let _ = node.wait(Duration::from_millis(100));
        }
        let telemetry_service = services::telemetry_service(&node, names)?;
        let telemetry = telemetry_service
            .subscriber_builder()
            .history_request(history.min(services::TELEMETRY_HISTORY))
            .create()
            .map_err(|e| port_err(&names.telemetry, e))?;
        let mut tap = Self {
            node,
            names: names.clone(),
            telemetry_service,
            telemetry,
            status: None,
            last_status: None,
            last_status_try: None,
            gaps: GapCounter::default(),
        };
        tap.attach_status()?;
        Ok(Some(tap))
    }

    /// Subscribes to the status service once it exists (tried at most once a second).
    fn attach_status(&mut self) -> Result<(), IpcError> {
        if self.status.is_some()
            || self.last_status_try.is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return Ok(());
        }
        self.last_status_try = Some(Instant::now());
        if exists(&self.node, &self.names.status)? {
            let svc = services::status_service(&self.node, &self.names)?;
            let sub =
                svc.subscriber_builder().create().map_err(|e| port_err(&self.names.status, e))?;
            self.status = Some((svc, sub));
        }
        Ok(())
    }

    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// The next telemetry sample, if one is waiting (copied out; the shared-memory sample is
    /// returned at once). Counts gaps.
    pub fn receive(&mut self) -> Result<Option<TelemetrySample>, IpcError> {
        match self.telemetry.receive() {
            Ok(Some(s)) => {
                let s = *s;
                self.gaps.observe(s.cycle);
                Ok(Some(s))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(port_err(&self.names.telemetry, e)),
        }
    }

    /// Drains the status subscriber and returns the newest status seen so far.
    pub fn status(&mut self) -> Result<Option<StatusSample>, IpcError> {
        self.attach_status()?;
        if let Some((_, sub)) = &self.status {
            loop {
                match sub.receive() {
                    Ok(Some(s)) => self.last_status = Some(*s),
                    Ok(None) => break,
                    Err(e) => return Err(port_err(&self.names.status, e)),
                }
            }
        }
        Ok(self.last_status)
    }

    /// Publishers connected to the telemetry service (0: the daemon is not running).
    pub fn publishers(&self) -> usize {
        self.telemetry_service.dynamic_config().number_of_publishers()
    }

    /// Sleeps `d` (returns early on a signal).
    pub fn wait(&self, d: Duration) {
        let _ = self.node.wait(d);
    }
}

/// Why [`drive`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The sample callback said it is done.
    Done,
    /// SIGINT/SIGTERM/SIGHUP.
    Signal,
    /// `deadline` passed.
    Deadline,
    /// The publisher went away after samples had arrived, and its samples are drained.
    DaemonGone,
}

/// Where [`drive`] delivers samples.
pub trait Sink {
    /// One received sample; `Break` ends [`drive`] with [`End::Done`].
    fn sample(&mut self, s: &TelemetrySample) -> io::Result<ControlFlow<()>>;
    /// The subscriber is drained for now (flush output here).
    fn drained(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// A closure as a [`Sink`].
pub struct FnSink<F>(pub F);

impl<F: FnMut(&TelemetrySample) -> io::Result<ControlFlow<()>>> Sink for FnSink<F> {
    fn sample(&mut self, s: &TelemetrySample) -> io::Result<ControlFlow<()>> {
        (self.0)(s)
    }
}

/// Receives into `sink` until it breaks, `stop` is set, `deadline` passes or the daemon goes.
pub fn drive(
    tap: &mut Tap,
    stop: &AtomicBool,
    deadline: Option<Instant>,
    sink: &mut dyn Sink,
) -> Result<End, TapError> {
    let mut last_check = Instant::now();
    loop {
        while let Some(s) = tap.receive()? {
            if sink.sample(&s)?.is_break() {
                sink.drained()?;
                return Ok(End::Done);
            }
        }
        sink.drained()?;
        if stop.load(Ordering::Relaxed) {
            return Ok(End::Signal);
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(End::Deadline);
        }
        if last_check.elapsed() >= PUBLISHER_CHECK {
            last_check = Instant::now();
            if tap.gaps.received > 0 && tap.publishers() == 0 && tap.drained()? {
                return Ok(End::DaemonGone);
            }
        }
        tap.wait(POLL);
    }
}

impl Tap {
    /// True if nothing is left to receive.
    fn drained(&self) -> Result<bool, IpcError> {
        self.telemetry.has_samples().map(|has| !has).map_err(|e| port_err(&self.names.telemetry, e))
    }
}
