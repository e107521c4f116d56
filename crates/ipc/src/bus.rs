//! Typed ports over iceoryx2 `ipc::Service` (real shared memory).
//!
//! Every topic is a publish-subscribe service plus an event service of the same name: the
//! publisher notifies after each send, so a reader can sleep in [`Subscriber::wait`] (or attach
//! [`Subscriber::listener`] to a WaitSet) instead of polling. Every service carries a `schema`
//! attribute (versioned type name, size, alignment); a binary with another schema is refused
//! with [`IpcError::SchemaMismatch`].

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use crate::msgs::{ClientReply, ClientRequest, Message};
use crate::services;

type Ipc = ipc::Service;

/// Settings of the process's iceoryx2 node.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcSettings {
    /// iceoryx2 `global.prefix`: every shm and `/tmp/iceoryx2` file starts with it, so runs
    /// with different prefixes are fully isolated. All processes of one stack must agree.
    pub iox_prefix: String,
    /// Prefix of the service names (`<service_prefix>/low_state`, ...).
    pub service_prefix: String,
    /// iceoryx2 root path override (default `/tmp/iceoryx2/`); must be shared by all processes.
    pub root_path: Option<PathBuf>,
    /// Let iceoryx2 catch SIGINT/SIGTERM (then `Bus::node().wait()` reports them).
    pub handle_signals: bool,
    /// Retries of a service open racing another process's creation or a dead-node cleanup
    /// (iceoryx2 #1578), 10 ms apart.
    pub open_retries: u32,
}

impl Default for IpcSettings {
    fn default() -> Self {
        Self {
            iox_prefix: "kairos_".into(),
            service_prefix: "kairos".into(),
            root_path: None,
            handle_signals: true,
            open_retries: 50,
        }
    }
}

impl IpcSettings {
    pub fn validate(&self) -> Result<(), IpcError> {
        let bad = |field: &'static str, reason: &str| {
            Err(IpcError::Settings {
                field,
                reason: reason.into(),
            })
        };
        if self.iox_prefix.is_empty() || self.iox_prefix.len() > 64 {
            return bad("iox_prefix", "must be 1..=64 bytes");
        }
        if !self
            .iox_prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
        {
            return bad(
                "iox_prefix",
                "only ASCII letters, digits, '_', '-', '.' allowed",
            );
        }
        if self.service_prefix.is_empty()
            || self.service_prefix.len() > 128
            || self.service_prefix.starts_with('/')
        {
            return bad(
                "service_prefix",
                "must be 1..=128 bytes and not start with '/'",
            );
        }
        if let Some(p) = &self.root_path {
            if !p.is_absolute() {
                return bad("root_path", "must be absolute");
            }
        }
        Ok(())
    }

    /// Settings with a prefix unique to this process and call, for tests running in parallel.
    pub fn unique_for_test(tag: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let tag: String = tag
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(16)
            .collect();
        Self {
            iox_prefix: format!("t{}_{n}_{tag}_", std::process::id()),
            ..Default::default()
        }
    }

    /// The iceoryx2 config these settings describe.
    pub fn iox_config(&self) -> Result<Config, IpcError> {
        self.validate()?;
        let mut cfg = Config::default();
        cfg.global.prefix =
            FileName::new(self.iox_prefix.as_bytes()).map_err(|e| IpcError::Settings {
                field: "iox_prefix",
                reason: format!("{e:?}"),
            })?;
        if let Some(p) = &self.root_path {
            let mut s = p.to_string_lossy().into_owned();
            if !s.ends_with('/') {
                s.push('/');
            }
            let path = Path::new(s.as_bytes()).map_err(|e| IpcError::Settings {
                field: "root_path",
                reason: format!("{e:?}"),
            })?;
            cfg.global.set_root_path(&path);
        }
        Ok(cfg)
    }
}

/// Errors of the IPC layer; each names the service or setting involved.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
pub enum IpcError {
    #[error("ipc settings: {field}: {reason}")]
    Settings { field: &'static str, reason: String },
    #[error("iceoryx2 node `{name}`: creation failed: {reason}")]
    Node { name: String, reason: String },
    #[error(
        "service `{service}`: schema mismatch: this binary speaks `{expected}`, the existing service \
         was created by a different build (stale binary? rebuild and restart all processes)"
    )]
    SchemaMismatch { service: String, expected: String },
    #[error("service `{service}` does not exist (is its owner process running?)")]
    NotFound { service: String },
    #[error("service `{service}`: {op} failed: {reason}")]
    Service {
        service: String,
        op: &'static str,
        reason: String,
    },
    #[error("service `{service}`: no server connected (is the daemon running?)")]
    NoServer { service: String },
    #[error("service `{service}`: no reply within {timeout_ms} ms (is the daemon running?)")]
    Timeout { service: String, timeout_ms: u64 },
}

enum OpenClass {
    Schema,
    NotFound,
    Retry,
    Other,
}

// iceoryx2 has one open/create error enum per messaging pattern; classify by variant name.
fn classify(debug: &str) -> OpenClass {
    if debug.contains("IncompatibleTypes")
        || debug.contains("IncompatibleAttributes")
        || debug.contains("IncompatibleRequestType")
        || debug.contains("IncompatibleResponseType")
        || debug.contains("IncompatibleMessagingPattern")
    {
        OpenClass::Schema
    } else if debug.contains("DoesNotExist") {
        OpenClass::NotFound
    } else if [
        "ServiceInCorruptedState",
        "IsMarkedForDestruction",
        "SystemInFlux",
        "HangsInCreation",
        "IsBeingCreatedByAnotherInstance",
    ]
    .iter()
    .any(|s| debug.contains(s))
    {
        OpenClass::Retry
    } else {
        OpenClass::Other
    }
}

/// Counts of nodes under one prefix.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeCounts {
    pub alive: usize,
    pub dead: usize,
    pub inaccessible: usize,
    pub undefined: usize,
}

/// Result of a dead-node cleanup.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub dead_found: usize,
    pub removed: usize,
    pub failed: usize,
}

/// Counts the nodes (alive, dead, ...) visible under `settings`' prefix.
pub fn count_nodes(settings: &IpcSettings) -> Result<NodeCounts, IpcError> {
    let cfg = settings.iox_config()?;
    let mut c = NodeCounts::default();
    Node::<Ipc>::list(&cfg, |s| {
        match s {
            NodeState::Alive(_) => c.alive += 1,
            NodeState::Dead(_) => c.dead += 1,
            NodeState::Inaccessible(_) => c.inaccessible += 1,
            NodeState::Undefined(_) => c.undefined += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::Service {
        service: "<nodes>".into(),
        op: "list",
        reason: format!("{e:?}"),
    })?;
    Ok(c)
}

/// Removes the resources of dead nodes (processes killed without cleanup) under `settings`'
/// prefix. Creating a node does the same implicitly; call this from a supervisor or at start.
pub fn cleanup_dead_nodes(settings: &IpcSettings) -> Result<CleanupReport, IpcError> {
    let cfg = settings.iox_config()?;
    let mut dead = Vec::new();
    Node::<Ipc>::list(&cfg, |s| {
        if let NodeState::Dead(v) = s {
            dead.push(v);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::Service {
        service: "<nodes>".into(),
        op: "list",
        reason: format!("{e:?}"),
    })?;
    let mut r = CleanupReport {
        dead_found: dead.len(),
        ..Default::default()
    };
    for v in dead {
        let id = *v.id();
        match v.try_remove_stale_resources() {
            Ok(()) => r.removed += 1,
            Err(e) => {
                tracing::warn!(node = ?id, error = ?e, "ipc: could not remove a dead node's resources");
                r.failed += 1;
            }
        }
    }
    Ok(r)
}

/// Removes the per-prefix `global_mgmt` file iceoryx2 leaves in `/dev/shm` (ipc-rt.md §1.6).
/// Call it at test teardown after every node of the prefix is gone.
pub fn remove_prefix_leftovers(settings: &IpcSettings) -> usize {
    let mut n = 0;
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.starts_with(&settings.iox_prefix)
                && name.ends_with("global_mgmt")
                && std::fs::remove_file(e.path()).is_ok()
            {
                n += 1;
            }
        }
    }
    n
}

/// Files under `/dev/shm` and the iceoryx2 root path that belong to `settings`' prefix.
pub fn prefix_files(settings: &IpcSettings) -> Vec<PathBuf> {
    fn walk(dir: &std::path::Path, prefix: &str, out: &mut Vec<PathBuf>) {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() {
                    walk(&p, prefix, out);
                } else if e.file_name().to_string_lossy().starts_with(prefix) {
                    out.push(p);
                }
            }
        }
    }
    let mut out = Vec::new();
    walk(
        std::path::Path::new("/dev/shm"),
        &settings.iox_prefix,
        &mut out,
    );
    let root = settings
        .root_path
        .clone()
        .unwrap_or_else(|| PathBuf::from("/tmp/iceoryx2"));
    walk(&root, &settings.iox_prefix, &mut out);
    out
}

/// One process's iceoryx2 node and the factory of its typed ports. Ports are `!Send`: create
/// them on the thread that uses them.
pub struct Bus {
    node: Node<Ipc>,
    settings: IpcSettings,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("node", self.node.name())
            .field("settings", &self.settings)
            .finish()
    }
}

impl Bus {
    /// Creates the node `name`; this also removes resources of dead nodes under the prefix.
    pub fn new(name: &str, settings: &IpcSettings) -> Result<Self, IpcError> {
        let cfg = settings.iox_config()?;
        let err = |reason: String| IpcError::Node {
            name: name.into(),
            reason,
        };
        let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
        let mode = if settings.handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .signal_handling_mode(mode)
            .create::<Ipc>()
            .map_err(|e| err(format!("{e:?}")))?;
        Ok(Self {
            node,
            settings: settings.clone(),
        })
    }

    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    pub fn settings(&self) -> &IpcSettings {
        &self.settings
    }

    /// Full name of a service.
    pub fn service_name(&self, name: &str) -> String {
        services::full_name(&self.settings.service_prefix, name)
    }

    fn iox_name(&self, full: &str) -> Result<ServiceName, IpcError> {
        ServiceName::new(full).map_err(|e| IpcError::Service {
            service: full.into(),
            op: "name",
            reason: format!("{e:?}"),
        })
    }

    fn with_retries<R, E: std::fmt::Debug>(
        &self,
        service: &str,
        expected: &str,
        op: &'static str,
        mut f: impl FnMut() -> Result<R, E>,
    ) -> Result<R, IpcError> {
        let mut tries = 0;
        loop {
            match f() {
                Ok(r) => return Ok(r),
                Err(e) => {
                    let d = format!("{e:?}");
                    match classify(&d) {
                        OpenClass::Schema => {
                            return Err(IpcError::SchemaMismatch {
                                service: service.into(),
                                expected: expected.into(),
                            });
                        }
                        OpenClass::NotFound => {
                            return Err(IpcError::NotFound {
                                service: service.into(),
                            });
                        }
                        OpenClass::Retry if tries < self.settings.open_retries => {
                            tries += 1;
                            std::thread::sleep(Duration::from_millis(10));
                        }
                        _ => {
                            return Err(IpcError::Service {
                                service: service.into(),
                                op,
                                reason: d,
                            });
                        }
                    }
                }
            }
        }
    }

    fn verifier(&self, service: &str, schema: &str) -> Result<AttributeVerifier, IpcError> {
        let err = |reason: String| IpcError::Service {
            service: service.into(),
            op: "attributes",
            reason,
        };
        let key = services::SCHEMA_KEY
            .try_into()
            .map_err(|e| err(format!("{e:?}")))?;
        let val = schema.try_into().map_err(|e| err(format!("{e:?}")))?;
        AttributeVerifier::new()
            .require(&key, &val)
            .map_err(|e| err(format!("{e:?}")))
    }

    fn pubsub<T: Message>(
        &self,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>,
        ),
        IpcError,
    > {
        let full = self.service_name(T::SERVICE);
        let schema = services::schema_of::<T>();
        let name = self.iox_name(&full)?;
        let verifier = self.verifier(&full, &schema)?;
        let factory = self.with_retries(&full, &schema, "open_or_create", || {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .subscriber_max_buffer_size(T::BUFFER)
                .history_size(0)
                .max_publishers(2)
                .max_subscribers(8)
                .max_nodes(16)
                .enable_safe_overflow(true)
                .open_or_create_with_attributes(&verifier)
        })?;
        Ok((full, factory))
    }

    fn event(
        &self,
        full: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, IpcError> {
        let name = self.iox_name(full)?;
        self.with_retries(full, "event", "event open_or_create", || {
            self.node.service_builder(&name).event().open_or_create()
        })
    }

    /// Publisher of `T` on its service (created on first use, opened otherwise).
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, IpcError> {
        let (full, f) = self.pubsub::<T>()?;
        let e = |op: &'static str, r: String| IpcError::Service {
            service: full.clone(),
            op,
            reason: r,
        };
        let port = f
            .publisher_builder()
            .create()
            .map_err(|x| e("publisher", format!("{x:?}")))?;
        let notifier = self
            .event(&full)?
            .notifier_builder()
            .create()
            .map_err(|x| e("notifier", format!("{x:?}")))?;
        Ok(Publisher {
            port,
            notifier,
            seq: 0,
            service: full,
        })
    }

    /// Subscriber of `T` on its service (created on first use, opened otherwise).
    pub fn subscriber<T: Message>(&self) -> Result<Subscriber<T>, IpcError> {
        let (full, f) = self.pubsub::<T>()?;
        let e = |op: &'static str, r: String| IpcError::Service {
            service: full.clone(),
            op,
            reason: r,
        };
        let port = f
            .subscriber_builder()
            .create()
            .map_err(|x| e("subscriber", format!("{x:?}")))?;
        let listener = self
            .event(&full)?
            .listener_builder()
            .create()
            .map_err(|x| e("listener", format!("{x:?}")))?;
        Ok(Subscriber {
            port,
            listener,
            last_seq: 0,
            gaps: 0,
            service: full,
        })
    }

    fn reqres(
        &self,
        create: bool,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::request_response::PortFactory<
                Ipc,
                ClientRequest,
                (),
                ClientReply,
                (),
            >,
        ),
        IpcError,
    > {
        let full = self.service_name(services::CLIENT);
        let schema = format!(
            "{}|{}",
            services::schema_of::<ClientRequest>(),
            services::schema_of::<ClientReply>()
        );
        let name = self.iox_name(&full)?;
        let verifier = self.verifier(&full, &schema)?;
        let f = self.with_retries(&full, &schema, "request_response open", || {
            let b = self
                .node
                .service_builder(&name)
                .request_response::<ClientRequest, ClientReply>();
            if create {
                b.open_or_create_with_attributes(&verifier)
                    .map_err(|e| format!("{e:?}"))
            } else {
                b.open_with_attributes(&verifier)
                    .map_err(|e| format!("{e:?}"))
            }
        })?;
        Ok((full, f))
    }

    /// The daemon's side of the client service.
    pub fn request_server(&self) -> Result<RequestServer, IpcError> {
        let (full, f) = self.reqres(true)?;
        let port = f.server_builder().create().map_err(|x| IpcError::Service {
            service: full.clone(),
            op: "server",
            reason: format!("{x:?}"),
        })?;
        Ok(RequestServer {
            port,
            service: full,
            seq: 0,
        })
    }

    /// The client's side; fails with `NotFound` when no daemon ever created the service.
    pub fn request_client(&self) -> Result<RequestClient, IpcError> {
        let (full, f) = self.reqres(false)?;
        let port = f.client_builder().create().map_err(|x| IpcError::Service {
            service: full.clone(),
            op: "client",
            reason: format!("{x:?}"),
        })?;
        Ok(RequestClient {
            port,
            service: full,
            seq: 0,
        })
    }
}

/// Typed publisher: stamps the header (sequence, stamp, schema), sends, notifies.
pub struct Publisher<T: Message> {
    port: iceoryx2::port::publisher::Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    seq: u64,
    service: String,
}

impl<T: Message> Publisher<T> {
    /// Publishes a copy of `msg` with header `seq` (next), `stamp_ns`, `schema`. Returns the
    /// sequence number used. Allocation-free unless it fails.
    pub fn publish(&mut self, msg: &T, stamp_ns: u64) -> Result<u64, IpcError> {
        let mut m = *msg;
        self.seq += 1;
        *m.header_mut() = crate::msgs::Header {
            seq: self.seq,
            stamp_ns,
            schema: T::VERSION,
            _reserved: 0,
        };
        let sample = self
            .port
            .loan_uninit()
            .map_err(|e| self.err("loan", format!("{e:?}")))?;
        sample
            .write_payload(m)
            .send()
            .map_err(|e| self.err("send", format!("{e:?}")))?;
        self.notifier
            .notify()
            .map_err(|e| self.err("notify", format!("{e:?}")))?;
        Ok(self.seq)
    }

    /// Publishes stamped with the monotonic clock now.
    pub fn publish_now(&mut self, msg: &T) -> Result<u64, IpcError> {
        self.publish(msg, kairos_rt::monotonic_ns())
    }

    /// Sequence number of the last published sample (0 = none).
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    #[cold]
    fn err(&self, op: &'static str, reason: String) -> IpcError {
        IpcError::Service {
            service: self.service.clone(),
            op,
            reason,
        }
    }
}

/// Typed subscriber with newest-sample receive, gap counting and event wait.
pub struct Subscriber<T: Message> {
    port: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    last_seq: u64,
    gaps: u64,
    service: String,
}

impl<T: Message> Subscriber<T> {
    /// The oldest buffered sample, if any.
    pub fn receive(&mut self) -> Result<Option<T>, IpcError> {
        match self.port.receive() {
            Ok(Some(s)) => {
                let m = *s.payload();
                self.track(&m);
                Ok(Some(m))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(IpcError::Service {
                service: self.service.clone(),
                op: "receive",
                reason: format!("{e:?}"),
            }),
        }
    }

    /// Drains the buffer and returns the newest sample, if any arrived since the last call.
    pub fn receive_newest(&mut self) -> Result<Option<T>, IpcError> {
        let mut newest = None;
        while let Some(m) = self.receive()? {
            newest = Some(m);
        }
        Ok(newest)
    }

    /// Waits up to `timeout` for a publisher's notification; true if one arrived. Samples may
    /// already be buffered: call `receive*` first, wait only when nothing is there.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        let n = self
            .listener
            .timed_wait(|_| {}, timeout)
            .map_err(|e| IpcError::Service {
                service: self.service.clone(),
                op: "wait",
                reason: format!("{e:?}"),
            })?;
        Ok(n > 0)
    }

    /// Receives the newest sample, waiting up to `timeout` if none is buffered.
    pub fn receive_newest_within(&mut self, timeout: Duration) -> Result<Option<T>, IpcError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(m) = self.receive_newest()? {
                return Ok(Some(m));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.wait(deadline - now)?;
        }
    }

    /// The event listener, to attach to an iceoryx2 WaitSet (e.g. with a deadline).
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Samples skipped between received ones (publisher sequence gaps; buffer overflow).
    pub fn gaps(&self) -> u64 {
        self.gaps
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    fn track(&mut self, m: &T) {
        let s = m.header().seq;
        if s > self.last_seq + 1 && self.last_seq != 0 {
            self.gaps += s - self.last_seq - 1;
        }
        // A restarted publisher starts again at 1.
        self.last_seq = s;
    }
}

/// The daemon's request server.
pub struct RequestServer {
    port: iceoryx2::port::server::Server<Ipc, ClientRequest, (), ClientReply, ()>,
    service: String,
    seq: u64,
}

impl RequestServer {
    /// Answers every pending request with `handle`; returns how many were answered.
    pub fn poll(
        &mut self,
        mut handle: impl FnMut(&ClientRequest) -> ClientReply,
    ) -> Result<usize, IpcError> {
        let mut n = 0;
        loop {
            let req = self.port.receive().map_err(|e| IpcError::Service {
                service: self.service.clone(),
                op: "server receive",
                reason: format!("{e:?}"),
            })?;
            let Some(active) = req else { return Ok(n) };
            let mut reply = handle(active.payload());
            self.seq += 1;
            reply.header = crate::msgs::Header {
                seq: self.seq,
                stamp_ns: kairos_rt::monotonic_ns(),
                schema: <ClientReply as Message>::VERSION,
                _reserved: 0,
            };
            // A client that went away is not an error of the server.
            if let Err(e) = active.send_copy(reply) {
                tracing::debug!(error = ?e, "ipc: reply not delivered");
            }
            n += 1;
        }
    }
}

/// The client's request port.
pub struct RequestClient {
    port: iceoryx2::port::client::Client<Ipc, ClientRequest, (), ClientReply, ()>,
    service: String,
    seq: u64,
}

impl RequestClient {
    /// Sends `req` and waits up to `timeout` for the reply.
    pub fn request(
        &mut self,
        req: &ClientRequest,
        timeout: Duration,
    ) -> Result<ClientReply, IpcError> {
        let mut r = *req;
        self.seq += 1;
        r.header = crate::msgs::Header {
            seq: self.seq,
            stamp_ns: kairos_rt::monotonic_ns(),
            schema: <ClientRequest as Message>::VERSION,
            _reserved: 0,
        };
        let e = |op: &'static str, x: String| IpcError::Service {
            service: self.service.clone(),
            op,
            reason: x,
        };
        let pending = self
            .port
            .send_copy(r)
            .map_err(|x| e("request send", format!("{x:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Err(IpcError::NoServer {
                service: self.service.clone(),
            });
        }
        let t0 = Instant::now();
        loop {
            if let Some(resp) = pending
                .receive()
                .map_err(|x| e("response receive", format!("{x:?}")))?
            {
                return Ok(*resp.payload());
            }
            if t0.elapsed() >= timeout {
                return Err(IpcError::Timeout {
                    service: self.service.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}
