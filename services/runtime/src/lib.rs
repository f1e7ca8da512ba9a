//! What every process shell of the system shares.
//!
//! - [`Runtime`]: the process's iceoryx2 node, under a system prefix (so that test systems and
//!   real ones never meet), and its ports, opened from the service specs of `shared-types`
//!   with their limits.
//! - [`Deadlines`]: sleeping to absolute deadlines on CLOCK_MONOTONIC (`clock_nanosleep` with
//!   TIMER_ABSTIME), which neither drifts nor rounds like a relative sleep.
//! - [`LoopStats`]: a latency histogram with no allocation after construction (p50, p99,
//!   p99.9, max).
//!
//! The cores the shells run are pure; this crate is the IO they need.

pub mod args;
pub mod bus_key;
pub mod claim;
pub mod control;
pub mod driver;
pub mod file_writer;
pub mod host_watch;
pub mod latch;
pub mod realtime;
pub mod run_folder;
pub mod safe_stop;
pub mod senders;
pub mod shell;
pub mod stats;
pub mod user;

use core::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use shared_types::{Pattern, RequestResponse, ServiceSpec, TopicOf, Wake};

pub use file_writer::BackgroundWriter;
pub use latch::{CycleLatch, LatchError};
pub use realtime::RealtimeSettings;
pub use senders::{ServerWithSenders, SubscriberWithSenders};

/// A publish-subscribe service held without a port ([`Runtime::service`]).
pub type PubSubService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
pub use shell::{Mirror, Ports, Shell};
pub use stats::LoopStats;

/// A publisher of messages `T` in the system's shared memory (iceoryx2).
pub type PublisherOf<T> = Publisher<ipc::Service, T, ()>;

/// A subscriber of messages `T` in the system's shared memory (iceoryx2).
pub type SubscriberOf<T> = Subscriber<ipc::Service, T, ()>;

/// Why the runtime could not set something up (each names what it was doing).
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("invalid system prefix `{0}` (letters, digits, `_`, `-`, at most 32 characters)")]
    Prefix(String),
    #[error("invalid name `{0}`")]
    Name(String),
    #[error("cannot create the iceoryx2 node `{name}`: {message}")]
    Node { name: String, message: String },
    #[error("service `{service}`: {message}")]
    Service { service: String, message: String },
    #[error("{0}")]
    Realtime(String),
    #[error("service `{0}` is not a {1:?} service")]
    Pattern(String, Pattern),
    #[error(transparent)]
    Foreign(#[from] user::ForeignError),
    #[error(
        "service `{service}` exists with {limit} {found}, not the system's {asked}: made by another process (refused)"
    )]
    Limits {
        service: String,
        limit: &'static str,
        found: usize,
        asked: usize,
    },
}

/// The first of a service's static limits (`(limit, found, asked)`) that differs from what its
/// spec asks: iceoryx2 opens a service whose limits are larger than asked, so a process that
/// made a service first with room for a second publisher could publish beside the system's
/// own. A service the system did not make as its spec says is refused, naming the limit.
pub fn check_limits(
    spec: &ServiceSpec,
    limits: &[(&'static str, usize, usize)],
) -> Result<(), RuntimeError> {
    match limits.iter().find(|(_, found, asked)| found != asked) {
        Some(&(limit, found, asked)) => Err(RuntimeError::Limits {
            service: spec.name.to_owned(),
            limit,
            found,
            asked,
        }),
        None => Ok(()),
    }
}

/// Where a runtime's services are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServiceRoot {
    /// The system's services (`anthrob/<topic>`), with the limits of their specs.
    System,
    /// The tunnel's copies of the system's topics (`anthrob/link/<topic>`): what the link
    /// carries between hosts. Each has room for the tunnel's own two ports and one copier
    /// on each side ([`link_spec`]).
    Link,
}

/// The spec of a topic's copy under [`ServiceRoot::Link`]: the topic's name and buffer, room
/// for two publishers and two subscribers (the tunnel's ports and the copier's).
#[must_use]
pub const fn link_spec(spec: &ServiceSpec) -> ServiceSpec {
    ServiceSpec {
        name: spec.name,
        pattern: spec.pattern,
        max_publishers: 2,
        max_subscribers: 2,
        max_nodes: 4,
        buffer: spec.buffer,
        recorder_buffer: spec.recorder_buffer,
    }
}

/// How deep a subscriber's buffer is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Depth {
    /// As the control's processes take a topic (`ServiceSpec::buffer`): the newest matter.
    Control,
    /// As a recorder takes it (`ServiceSpec::recorder_buffer`): every sample matters.
    Recorder,
}

impl Depth {
    /// The samples a subscriber of `spec` buffers.
    #[must_use]
    pub const fn of(self, spec: &ServiceSpec) -> usize {
        match self {
            Self::Control => spec.buffer,
            Self::Recorder => spec.recorder_buffer,
        }
    }
}

/// A process's node and its ports.
pub struct Runtime {
    node: Node<ipc::Service>,
    prefix: String,
    name: String,
    root: ServiceRoot,
}

impl Debug for Runtime {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Runtime")
            .field("prefix", &self.prefix)
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// Restricts what this process creates from now on (iceoryx2's shared memory, sockets and
/// files, results) to its owner: umask 077.
pub fn owner_only() {
    let _previous = nix::sys::stat::umask(nix::sys::stat::Mode::from_bits_truncate(0o077));
}

pub use shared_types::valid_prefix;

impl Runtime {
    /// The node `name` of the system `prefix` (files in /dev/shm and /tmp start with
    /// `anthrob_<prefix>_`).
    pub fn new(name: &str, prefix: &str) -> Result<Self, RuntimeError> {
        Self::new_at(name, prefix, ServiceRoot::System)
    }

    /// The node `name` of the system `prefix`, its ports on the services under `root`.
    pub fn new_at(name: &str, prefix: &str, root: ServiceRoot) -> Result<Self, RuntimeError> {
        if !valid_prefix(prefix) {
            return Err(RuntimeError::Prefix(prefix.to_owned()));
        }
        // iceoryx2's own warnings (no config file: defaults are used, which is intended) would
        // go to stderr of every process; errors still do. IOX2_LOG_LEVEL overrides.
        set_log_level_from_env_or(LogLevel::Error);
        // shared memory, sockets and files of the system are its owner's only: another user of
        // the machine can neither read the robot's state nor command it
        owner_only();
        // real-time settings from the supervisor: what cannot be applied is said once, here
        let rt = realtime::from_env().map_err(RuntimeError::Realtime)?;
        for w in realtime::apply(&rt) {
            eprintln!("{name}: warning: {w}");
        }
        let config = system_config(prefix)?;
        make_management_segment(&config)?;
        let node_name = NodeName::new(name).map_err(|_| RuntimeError::Name(name.to_owned()))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::Node {
                name: name.to_owned(),
                message: format!("{e:?}"),
            })?;
        restrict_management_file(prefix);
        Ok(Self {
            node,
            prefix: prefix.to_owned(),
            name: name.to_owned(),
            root,
        })
    }

    #[must_use]
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    #[must_use]
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Where its services are.
    #[must_use]
    pub fn root(&self) -> ServiceRoot {
        self.root
    }

    pub(crate) fn service_name(&self, spec: &ServiceSpec) -> Result<ServiceName, RuntimeError> {
        let root = match self.root {
            ServiceRoot::System => "anthrob",
            ServiceRoot::Link => "anthrob/link",
        };
        ServiceName::new(&format!("{root}/{}", spec.name))
            .map_err(|_| RuntimeError::Name(spec.name.to_owned()))
    }

    pub(crate) fn err(spec: &ServiceSpec, e: impl Debug) -> RuntimeError {
        RuntimeError::Service {
            service: spec.name.to_owned(),
            message: format!("{e:?}"),
        }
    }

    pub(crate) fn pub_sub<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &ServiceSpec,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        RuntimeError,
    > {
        if spec.pattern != Pattern::PublishSubscribe {
            return Err(RuntimeError::Pattern(
                spec.name.to_owned(),
                Pattern::PublishSubscribe,
            ));
        }
        let linked = link_spec(spec);
        let spec = match self.root {
            ServiceRoot::System => spec,
            ServiceRoot::Link => &linked,
        };
        let factory = self
            .node
            .service_builder(&self.service_name(spec)?)
            .publish_subscribe::<T>()
            .max_publishers(spec.max_publishers)
            .max_subscribers(spec.max_subscribers)
            .max_nodes(spec.max_nodes)
            .subscriber_max_buffer_size(spec.recorder_buffer.max(spec.buffer))
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| Self::err(spec, e))?;
        let c = factory.static_config();
        check_limits(
            spec,
            &[
                ("max_publishers", c.max_publishers(), spec.max_publishers),
                ("max_subscribers", c.max_subscribers(), spec.max_subscribers),
                ("max_nodes", c.max_nodes(), spec.max_nodes),
                (
                    "subscriber_max_buffer_size",
                    c.subscriber_max_buffer_size(),
                    spec.recorder_buffer.max(spec.buffer),
                ),
                ("history_size", c.history_size(), 0),
                ("safe_overflow", usize::from(c.has_safe_overflow()), 1),
            ],
        )?;
        Ok(factory)
    }

    /// The service of `topic` with its spec's limits, without a port: kept while the value
    /// lives (so that what else opens it, such as the tunnel, finds those limits).
    pub fn service<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: TopicOf<T>,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        RuntimeError,
    > {
        self.pub_sub::<T>(topic.spec())
    }

    /// A publisher on `topic`.
    pub fn publisher<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: TopicOf<T>,
    ) -> Result<Publisher<ipc::Service, T, ()>, RuntimeError> {
        let spec = topic.spec();
        self.pub_sub::<T>(spec)?
            .publisher_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    /// A subscriber of `topic`.
    pub fn subscriber<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: TopicOf<T>,
    ) -> Result<Subscriber<ipc::Service, T, ()>, RuntimeError> {
        self.subscriber_of_depth(topic, Depth::Control)
    }

    /// A subscriber of `topic` buffering as `depth` says.
    pub fn subscriber_of_depth<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: TopicOf<T>,
        depth: Depth,
    ) -> Result<Subscriber<ipc::Service, T, ()>, RuntimeError> {
        let spec = topic.spec();
        self.pub_sub::<T>(spec)?
            .subscriber_builder()
            .buffer_size(depth.of(spec))
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    /// A subscriber of `topic` that says who published each sample
    /// ([`SubscriberWithSenders`]).
    pub fn subscriber_with_senders<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: TopicOf<T>,
    ) -> Result<SubscriberWithSenders<T>, RuntimeError> {
        SubscriberWithSenders::open(self, topic, Depth::Control)
    }

    fn request_response<
        Q: Debug + Copy + ZeroCopySend + 'static,
        R: Debug + Copy + ZeroCopySend + 'static,
    >(
        &self,
        spec: &ServiceSpec,
    ) -> Result<
        iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, Q, (), R, ()>,
        RuntimeError,
    > {
        if spec.pattern != Pattern::RequestResponse {
            return Err(RuntimeError::Pattern(
                spec.name.to_owned(),
                Pattern::RequestResponse,
            ));
        }
        let factory = self
            .node
            .service_builder(&self.service_name(spec)?)
            .request_response::<Q, R>()
            .max_clients(spec.max_publishers)
            .max_servers(spec.max_subscribers)
            .max_nodes(spec.max_nodes)
            .max_active_requests_per_client(spec.buffer)
            .max_response_buffer_size(spec.buffer)
            .open_or_create()
            .map_err(|e| Self::err(spec, e))?;
        let c = factory.static_config();
        check_limits(
            spec,
            &[
                ("max_clients", c.max_clients(), spec.max_publishers),
                ("max_servers", c.max_servers(), spec.max_subscribers),
                ("max_nodes", c.max_nodes(), spec.max_nodes),
                (
                    "max_active_requests_per_client",
                    c.max_active_requests_per_client(),
                    spec.buffer,
                ),
                (
                    "max_response_buffer_size",
                    c.max_response_buffer_size(),
                    spec.buffer,
                ),
            ],
        )?;
        Ok(factory)
    }

    /// A client of a request-response service (e.g. `supervisor_control`).
    pub fn client<
        Q: Debug + Copy + ZeroCopySend + 'static,
        R: Debug + Copy + ZeroCopySend + 'static,
    >(
        &self,
        service: RequestResponse<Q, R>,
    ) -> Result<iceoryx2::port::client::Client<ipc::Service, Q, (), R, ()>, RuntimeError> {
        let spec = &service.spec;
        self.request_response::<Q, R>(spec)?
            .client_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    /// The server of a request-response service.
    pub fn server<
        Q: Debug + Copy + ZeroCopySend + 'static,
        R: Debug + Copy + ZeroCopySend + 'static,
    >(
        &self,
        service: RequestResponse<Q, R>,
    ) -> Result<iceoryx2::port::server::Server<ipc::Service, Q, (), R, ()>, RuntimeError> {
        let spec = &service.spec;
        self.request_response::<Q, R>(spec)?
            .server_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    /// The server of a request-response service that says who sent each request
    /// ([`ServerWithSenders`]).
    pub fn server_with_senders<
        Q: Debug + Copy + ZeroCopySend + 'static,
        R: Debug + Copy + ZeroCopySend + 'static,
    >(
        &self,
        service: RequestResponse<Q, R>,
    ) -> Result<ServerWithSenders<Q, R>, RuntimeError> {
        let spec = &service.spec;
        ServerWithSenders::open(self.request_response::<Q, R>(spec)?, spec)
    }

    fn event(
        &self,
        spec: &ServiceSpec,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, RuntimeError>
    {
        if spec.pattern != Pattern::Event {
            return Err(RuntimeError::Pattern(spec.name.to_owned(), Pattern::Event));
        }
        let factory = self
            .node
            .service_builder(&self.service_name(spec)?)
            .event()
            .max_notifiers(spec.max_publishers)
            .max_listeners(spec.max_subscribers)
            .max_nodes(spec.max_nodes)
            .open_or_create()
            .map_err(|e| Self::err(spec, e))?;
        let c = factory.static_config();
        check_limits(
            spec,
            &[
                ("max_notifiers", c.max_notifiers(), spec.max_publishers),
                ("max_listeners", c.max_listeners(), spec.max_subscribers),
                ("max_nodes", c.max_nodes(), spec.max_nodes),
            ],
        )?;
        Ok(factory)
    }

    pub fn notifier(&self, wake: Wake) -> Result<Notifier<ipc::Service>, RuntimeError> {
        let spec = &wake.spec;
        self.event(spec)?
            .notifier_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    pub fn listener(&self, wake: Wake) -> Result<Listener<ipc::Service>, RuntimeError> {
        let spec = &wake.spec;
        self.event(spec)?
            .listener_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    /// False once the process was asked to terminate (SIGINT, SIGTERM).
    #[must_use]
    pub fn keep_running(&self) -> bool {
        self.node.wait(Duration::ZERO).is_ok()
    }
}

/// The iceoryx2 configuration of the system `prefix`: its files in /dev/shm start with
/// `anthrob_<prefix>_`, its node and service files are in the user's own folder
/// ([`user::iceoryx2_root`], made owner-only if missing, refused naming its owner if it is
/// another user's).
pub fn system_config(prefix: &str) -> Result<Config, RuntimeError> {
    if !valid_prefix(prefix) {
        return Err(RuntimeError::Prefix(prefix.to_owned()));
    }
    let root = user::iceoryx2_root();
    user::own_folder("iceoryx2's folder", &root)?;
    let mut config = Config::default();
    let file_prefix = format!("anthrob_{prefix}_");
    config.global.prefix = FileName::new(file_prefix.as_bytes())
        .map_err(|_| RuntimeError::Prefix(prefix.to_owned()))?;
    let root = iceoryx2::prelude::Path::new(root.as_os_str().as_encoded_bytes())
        .map_err(|_| RuntimeError::Prefix(prefix.to_owned()))?;
    config.global.set_root_path(&root);
    Ok(config)
}

/// A node whose process is alive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AliveNode {
    pub name: String,
    /// Its process (none when iceoryx2 cannot tell).
    pub pid: Option<u32>,
}

/// The nodes of a system, after removing the resources of its dead ones.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeCensus {
    /// Names of the dead nodes whose stale resources were removed.
    pub removed: Vec<String>,
    /// The nodes whose processes are alive.
    pub alive: Vec<AliveNode>,
    /// Dead nodes whose resources could not be removed, with the reason.
    pub failed: Vec<String>,
    /// Services whose dead creators left them unfinished, removed ([`abandoned_service`]).
    pub removed_services: Vec<String>,
}

/// Lists the nodes of the system `prefix` and removes the shared memory, sockets and files of
/// those whose process died without cleaning up (kill -9, a crash): iceoryx2's dead-node
/// cleanup.
pub fn clean_dead_nodes(prefix: &str) -> Result<NodeCensus, RuntimeError> {
    use iceoryx2::node::{NodeState, NodeView};
    set_log_level_from_env_or(LogLevel::Error);
    let config = system_config(prefix)?;
    let cleans_in_its_folder = make_global_config(&config);
    let mut census = NodeCensus::default();
    let label = |d: &Option<iceoryx2::node::NodeDetails>| {
        d.as_ref()
            .map_or_else(|| "?".to_owned(), |d| d.name().to_string())
    };
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Alive(view) => {
                census.alive.push(AliveNode {
                    name: label(view.details()),
                    pid: view
                        .id()
                        .pid::<ipc::Service>()
                        .ok()
                        .and_then(|p| u32::try_from(p.value()).ok()),
                });
            }
            NodeState::Dead(view) => {
                let name = label(view.details());
                // what it had begun and not finished (its details, its tags) iceoryx2 does not
                // see, and its folder cannot go while they are in it
                remove_unfinished(
                    &user::iceoryx2_root()
                        .join("nodes")
                        .join(view.id().value().to_string()),
                    prefix,
                );
                match view.try_remove_stale_resources() {
                    Ok(()) => census.removed.push(name),
                    Err(e) if !cleans_in_its_folder => census.failed.push(format!(
                        "{name}: {e:?} (iceoryx2 cleans a node without details in its default folder: this process set up another configuration before)"
                    )),
                    Err(e) => census.failed.push(format!("{name}: {e:?}")),
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| RuntimeError::Node {
        name: "node list".into(),
        message: format!("{e:?}"),
    })?;
    remove_abandoned_services(prefix, &mut census);
    remove_abandoned_node_folders();
    Ok(census)
}

/// Makes `config` iceoryx2's global configuration in this process, if no other was set up
/// before; whether it is. iceoryx2 0.10 removes a dead node whose details it cannot read (one
/// killed while it started) with its global configuration, not the one the nodes were listed
/// with (`remove_stale_resources_impl` falls back to `Config::global_config()`), so it looks
/// for it in its default folder and fails, and its files stay in the user's folder for good.
/// iceoryx2 sets its global configuration up only from a file: written to the user's own
/// folder, read, and removed at once.
fn make_global_config(config: &Config) -> bool {
    let path = user::iceoryx2_root().join(format!("config-{}.toml", std::process::id()));
    let written = toml::to_string(config)
        .ok()
        .is_some_and(|text| std::fs::write(&path, text).is_ok());
    let global = written
        .then(|| {
            iceoryx2::prelude::FilePath::new(path.as_os_str().as_encoded_bytes())
                .ok()
                .and_then(|p| Config::setup_global_config_from_file(&p).ok())
        })
        .flatten();
    let _ = std::fs::remove_file(&path);
    global.is_some_and(|g| g == config)
}

/// How long iceoryx2 may take to set a service up, with margin: an unfinished static config
/// older than this is abandoned even while other nodes live.
const SERVICE_SET_UP_WITHIN: std::time::Duration = std::time::Duration::from_secs(1);

/// Whether a service's static config file is one its creator left unfinished when it died:
/// iceoryx2 writes it owner read-write and makes it owner read-only once the service is set
/// up, and every later open of an unfinished one fails ("hangs in creation"). One still
/// read-write is abandoned when no node of the system is alive (nobody can be creating it),
/// or once it is older than [`SERVICE_SET_UP_WITHIN`].
#[must_use]
pub fn abandoned_service(mode: u32, age: std::time::Duration, any_node_alive: bool) -> bool {
    unfinished(mode) && (!any_node_alive || age > SERVICE_SET_UP_WITHIN)
}

/// Whether iceoryx2's file of `mode` is one it has not finished: still owner read-write.
fn unfinished(mode: u32) -> bool {
    mode & 0o777 == 0o600
}

/// How long ago a file was last written (zero where the clock cannot say).
fn age(meta: &std::fs::Metadata) -> std::time::Duration {
    meta.modified()
        .ok()
        .and_then(|t| t.elapsed().ok())
        .unwrap_or_default()
}

/// Removes the empty folders that nodes killed as they were made left in the user's iceoryx2
/// folder (iceoryx2 makes a node's folder owner-only and opens it to the group once the node
/// is set up; an unfinished one it never lists, so never removes). A folder is the node's id,
/// of no prefix: only those older than [`SERVICE_SET_UP_WITHIN`] go, whoever's system they
/// were.
fn remove_abandoned_node_folders() {
    use std::os::unix::fs::PermissionsExt as _;
    let Ok(entries) = std::fs::read_dir(user::iceoryx2_root().join("nodes")) else {
        return;
    };
    for e in entries.flatten() {
        let numeric = e
            .file_name()
            .to_string_lossy()
            .bytes()
            .all(|b| b.is_ascii_digit());
        if let Ok(meta) = e.metadata()
            && numeric
            && meta.is_dir()
            && meta.permissions().mode() & 0o777 == 0o700
            && age(&meta) > SERVICE_SET_UP_WITHIN
        {
            // only an empty one: `remove_dir` refuses the others
            let _ = std::fs::remove_dir(e.path());
        }
    }
}

/// Removes the files of `prefix` in a dead node's folder that it left unfinished (iceoryx2's
/// owner read-write): nobody is alive to finish them.
fn remove_unfinished(dir: &std::path::Path, prefix: &str) {
    use std::os::unix::fs::PermissionsExt as _;
    let start = format!("anthrob_{prefix}_");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        if e.file_name().to_string_lossy().starts_with(&start)
            && let Ok(meta) = e.metadata()
            && meta.is_file()
            && unfinished(meta.permissions().mode())
        {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Removes the static configs of `prefix`'s services that dead creators left unfinished
/// ([`abandoned_service`]); each is said in the census as removed, or as failed.
fn remove_abandoned_services(prefix: &str, census: &mut NodeCensus) {
    use std::os::unix::fs::PermissionsExt as _;
    let start = format!("anthrob_{prefix}_");
    let Ok(dir) = std::fs::read_dir(user::iceoryx2_root().join("services")) else {
        return;
    };
    let any_alive = !census.alive.is_empty();
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(&start) && name.ends_with(".service")) {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        if meta.is_file() && abandoned_service(meta.permissions().mode(), age(&meta), any_alive) {
            match std::fs::remove_file(e.path()) {
                Ok(()) => census.removed_services.push(name),
                Err(err) => census
                    .failed
                    .push(format!("the unfinished service {name}: {err}")),
            }
        }
    }
}

/// The files of the system `prefix` in /dev/shm, iceoryx2's management file aside (it stays
/// by design while the prefix is in use): after a clean stop, none.
#[must_use]
pub fn leftovers(prefix: &str) -> Vec<String> {
    let start = format!("anthrob_{prefix}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&start) && !n.ends_with(".global_mgmt"))
                .collect()
        })
        .unwrap_or_default()
}

/// The type iceoryx2's management segment holds, as its name carries it.
const MANAGEMENT_STATE_TYPE: &str = "iceoryx2::node::global_management_segment::State";

/// The management segment's contents as iceoryx2 lays them out (`GlobalManagementSegment`'s
/// state: the counter that numbers its nodes).
#[derive(Debug, Default, iceoryx2::prelude::ZeroCopySend)]
#[repr(C)]
struct ManagementState {
    node_counter: iceoryx2_bb_concurrency::atomic::AtomicU32,
}

/// Makes iceoryx2's management segment of the system (if it is not there yet) with the
/// owner's permissions only. iceoryx2 makes it for "global access", readable and writable by
/// everyone, whatever the umask, and a chmod after it leaves a moment in which another user
/// could open it and keep it; one made here, with iceoryx2's name, layout and version, is one
/// iceoryx2 opens as its own (`iceoryx2-cal`'s persistent dynamic storage, as it uses it).
///
/// # Errors
/// It cannot be made or opened (another user's, of another iceoryx2 version).
fn make_management_segment(config: &Config) -> Result<(), RuntimeError> {
    use iceoryx2::prelude::SemanticString as _;
    use iceoryx2_cal::dynamic_storage::{DynamicStorage, DynamicStorageBuilder};
    use iceoryx2_cal::named_concept::{
        NamedConceptBuilder, NamedConceptConfiguration, NamedConceptMgmt,
    };
    type Storage = iceoryx2_cal::dynamic_storage::recommended::PersistentIpc<ManagementState>;
    let failed = |what: &str| RuntimeError::Node {
        name: "management segment".to_owned(),
        message: what.to_owned(),
    };
    let version = iceoryx2_bb_elementary::package_version::PackageVersion::get();
    let mut suffix = config.global.node.global_mgmt_suffix;
    suffix
        .insert_bytes(
            0,
            format!(
                ".{}_{}_{}",
                version.major(),
                version.minor(),
                version.patch()
            )
            .as_bytes(),
        )
        .map_err(|e| failed(&format!("{e:?}")))?;
    let mut storage_config = <Storage as NamedConceptMgmt>::Configuration::default()
        .prefix(&config.global.prefix)
        .suffix(&suffix)
        .path_hint(config.global.root_path());
    // the segment's name carries its type's: iceoryx2's
    #[allow(unsafe_code)]
    // SAFETY: `ManagementState` is laid out as iceoryx2's `State` (`#[repr(C)]`, one
    // `AtomicU32`), so the segment holds what the name says; the test checks that iceoryx2
    // opens this one and makes no other
    unsafe {
        <Storage as DynamicStorage<ManagementState>>::__internal_set_type_name_in_config(
            &mut storage_config,
            MANAGEMENT_STATE_TYPE,
        );
    }
    let name = FileName::new(b"node").map_err(|e| failed(&format!("{e:?}")))?;
    <Storage as DynamicStorage<ManagementState>>::Builder::new(&name)
        .has_ownership(false)
        .config(&storage_config)
        .timeout(config.global.creation_timeout)
        .enable_global_access(false)
        .initializer(|_, _| true)
        .open_or_create()
        .map(drop)
        .map_err(|e| failed(&format!("{e:?}")))
}

/// A management segment made before this build made its own (by iceoryx2, mode 666) is made
/// its owner's only.
fn restrict_management_file(prefix: &str) {
    use std::os::unix::fs::PermissionsExt as _;
    let start = format!("anthrob_{prefix}_");
    if let Ok(d) = std::fs::read_dir("/dev/shm") {
        for e in d.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(&start)
                && name.ends_with(".global_mgmt")
                && e.metadata()
                    .is_ok_and(|m| m.permissions().mode() & 0o077 != 0)
            {
                let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// Removes the management file of the system `prefix` if nothing else of it is left in
/// /dev/shm (whoever stops last tidies up; a live node keeps it).
pub fn remove_management_file_if_alone(prefix: &str) {
    let start = format!("anthrob_{prefix}_");
    if let Ok(d) = std::fs::read_dir("/dev/shm") {
        let files: Vec<_> = d
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&start))
            .collect();
        if let [only] = files.as_slice()
            && only.file_name().to_string_lossy().ends_with(".global_mgmt")
        {
            let _ = std::fs::remove_file(only.path());
        }
    }
}

/// Nanoseconds on CLOCK_MONOTONIC.
#[must_use]
pub fn monotonic_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_MONOTONIC).map_or(0, |t| {
        (t.tv_sec() as u64) * 1_000_000_000 + t.tv_nsec() as u64
    })
}

/// The wall clock now (UTC, ns since 1970).
#[must_use]
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The wall clock (UTC, ns since 1970) minus CLOCK_MONOTONIC, now: what turns a message's
/// monotonic time into the wall clock's.
#[must_use]
pub fn wall_offset_ns() -> i128 {
    i128::from(unix_ns()) - i128::from(monotonic_ns())
}

/// Sleeps until `deadline_ns` on CLOCK_MONOTONIC (absolute: neither drifts nor rounds like a
/// relative sleep); not at all if it has passed. An interrupted sleep (a signal) wakes early.
pub fn sleep_until(deadline_ns: u64) {
    if monotonic_ns() >= deadline_ns {
        return;
    }
    let secs = i64::try_from(deadline_ns / 1_000_000_000).unwrap_or(i64::MAX);
    let ts = TimeSpec::new(
        secs,
        i64::try_from(deadline_ns % 1_000_000_000).unwrap_or(0),
    );
    let _ = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &ts,
    );
}

/// A periodic schedule of absolute deadlines.
#[derive(Debug, Clone, Copy)]
pub struct Deadlines {
    next_ns: u64,
    period_ns: u64,
    misses: u64,
}

impl Deadlines {
    /// Deadlines every `period` starting one period from now.
    #[must_use]
    pub fn new(period: Duration) -> Self {
        let period_ns = period.as_nanos() as u64;
        Self {
            next_ns: monotonic_ns() + period_ns,
            period_ns,
            misses: 0,
        }
    }

    /// Sleeps until the next deadline (not at all if it has passed) and schedules the one after.
    /// Returns how late the wake-up was, in nanoseconds. A deadline found already passed by
    /// more than a period counts as missed, and the schedule skips ahead rather than bursting.
    pub fn wait(&mut self) -> u64 {
        let target = self.next_ns;
        let now = monotonic_ns();
        if now < target {
            let secs = i64::try_from(target / 1_000_000_000).unwrap_or(i64::MAX);
            let ts = TimeSpec::new(secs, i64::try_from(target % 1_000_000_000).unwrap_or(0));
            // an interrupted sleep (a signal) just wakes early; the caller checks keep_running
            let _ = clock_nanosleep(
                ClockId::CLOCK_MONOTONIC,
                ClockNanosleepFlags::TIMER_ABSTIME,
                &ts,
            );
        }
        let woke = monotonic_ns();
        let late = woke.saturating_sub(target);
        if late > self.period_ns {
            self.misses += late / self.period_ns;
            self.next_ns = target + (late / self.period_ns + 1) * self.period_ns;
        } else {
            self.next_ns = target + self.period_ns;
        }
        late
    }

    /// Deadlines skipped because the loop woke more than a period late.
    #[must_use]
    pub fn misses(&self) -> u64 {
        self.misses
    }
}

#[cfg(test)]
mod tests;

/// Where a process waits to be woken: the listener of its wake-up service (`WAKE_*` of
/// shared-types). Block on it with a timeout (a missed wake-up then costs at most that), then
/// drain the subscribers.
pub struct Inbox {
    listener: Listener<ipc::Service>,
}

/// Waits until `fd` is readable or `timeout` has passed, with the timeout on a high-resolution
/// timer. iceoryx2's own timed wait puts the timeout on the socket (`SO_RCVTIMEO`), which the
/// kernel keeps in scheduler ticks: on a 250 Hz kernel a 50 us timeout returned 4-8 ms late
/// (`cargo run --release -p runtime --example inbox_timeout`).
#[allow(unsafe_code)]
fn poll_readable(listener: &Listener<ipc::Service>, timeout: Duration) {
    use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
    use nix::poll::{PollFd, PollFlags, ppoll};
    use std::os::fd::BorrowedFd;
    // SAFETY: the descriptor is the listener's socket, open for as long as the listener lives,
    // and the borrow ends with this function while the listener is borrowed for all of it
    let fd = unsafe { BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    let ts = TimeSpec::from_duration(timeout);
    // an interrupted wait (a signal) just returns early; the caller checks keep_running
    let _ = ppoll(&mut fds, Some(ts), None);
}

impl Debug for Inbox {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Inbox").finish_non_exhaustive()
    }
}

impl Inbox {
    /// Listens on the wake-up service `wake` (e.g. `shared_types::WAKE_GATEWAY`).
    pub fn open(runtime: &Runtime, wake: Wake) -> Result<Self, RuntimeError> {
        Ok(Self {
            listener: runtime.listener(wake)?,
        })
    }

    /// Blocks until a notification or about `timeout`, then consumes every pending
    /// notification. True if there was one. A zero timeout only looks.
    ///
    /// For idle loops: the timeout is the socket's (`SO_RCVTIMEO`), which the kernel keeps in
    /// scheduler ticks, so it can end several milliseconds late (4-8 ms for anything under
    /// 4 ms on a 250 Hz kernel), but it costs nothing when a notification comes first. For a
    /// deadline use [`Inbox::wait_precise`].
    pub fn wait(&self, timeout: Duration) -> bool {
        let mut woken = false;
        // a timed wait collects every notification pending when it returns (one syscall less
        // per wake-up than a wait and a drain). iceoryx2's timed wait blocks without end for a
        // timeout that is zero in the socket's microseconds: a zero timeout only looks, and a
        // shorter one than 1 us waits 1 us
        if timeout.is_zero() {
            let _ = self.listener.try_wait(|_| woken = true);
        } else {
            let _ = self
                .listener
                .timed_wait(|_| woken = true, timeout.max(Duration::from_micros(1)));
        }
        woken
    }

    /// Like [`Inbox::wait`], with the timeout on a high-resolution timer: it ends as late as a
    /// sleep would. The price is the timer's: cancelling it when a notification comes first
    /// reprograms the CPU's timer device, a VM exit of a few microseconds here (BENCHMARKS.md),
    /// so this is for waits that end at a deadline, not for idle loops.
    pub fn wait_precise(&self, timeout: Duration) -> bool {
        let mut woken = false;
        // look first: when the notification is already there this is the only syscall
        let _ = self.listener.try_wait(|_| woken = true);
        if woken || timeout.is_zero() {
            return woken;
        }
        poll_readable(&self.listener, timeout);
        let _ = self.listener.try_wait(|_| woken = true);
        woken
    }

    /// Waits until `until` (CLOCK_MONOTONIC, ns) at most: precisely when it is a deadline
    /// ([`Inbox::wait_precise`]), else as [`Inbox::wait`] does. Whether it was woken.
    pub fn wait_until(&self, until: u64, deadline: bool) -> bool {
        let left = Duration::from_nanos(until.saturating_sub(monotonic_ns()));
        if deadline {
            self.wait_precise(left)
        } else {
            self.wait(left)
        }
    }
}

/// Rings another kind of process's [`Inbox`] after publishing what it waits for. One
/// notification is one syscall per listener of that service, so every process rings only the
/// inboxes of the processes that consume what it published.
pub struct Doorbell {
    notifier: Notifier<ipc::Service>,
}

impl Debug for Doorbell {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Doorbell").finish_non_exhaustive()
    }
}

impl Doorbell {
    pub fn open(runtime: &Runtime, wake: Wake) -> Result<Self, RuntimeError> {
        Ok(Self {
            notifier: runtime.notifier(wake)?,
        })
    }

    /// Wakes every process waiting in the inbox.
    pub fn ring(&self) {
        // a failed notification only delays the listeners until their timeout
        let _ = self.notifier.notify();
    }
}

/// CPU time of this process (user + system), in ns.
#[must_use]
pub fn cpu_time_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_PROCESS_CPUTIME_ID).map_or(0, |t| {
        (t.tv_sec() as u64) * 1_000_000_000 + t.tv_nsec() as u64
    })
}

/// A process's heartbeat: the core's figures on its schedule ([`cores::Heartbeats`]) with the
/// wall clock's added (the loop's latency, the tick jitter, the CPU time).
pub struct Beacon {
    /// None: a process that sends no heartbeat (the supervisor: its status is its sign of
    /// life).
    publisher: Option<Publisher<ipc::Service, shared_types::Heartbeat, ()>>,
    schedule: cores::Heartbeats,
    latency: LoopStats,
    jitter: LoopStats,
}

impl Debug for Beacon {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Beacon").finish_non_exhaustive()
    }
}

impl Beacon {
    /// The heartbeats of process `name`, every `period`.
    pub fn new(runtime: &Runtime, name: &str, period: Duration) -> Result<Self, RuntimeError> {
        Ok(Self {
            publisher: Some(runtime.publisher(shared_types::HEARTBEAT)?),
            schedule: cores::Heartbeats::new(
                name,
                std::process::id(),
                u64::try_from(period.as_nanos()).unwrap_or(u64::MAX),
            ),
            latency: LoopStats::new(),
            jitter: LoopStats::new(),
        })
    }

    /// No heartbeats (the figures are still kept).
    #[must_use]
    pub fn silent(name: &str) -> Self {
        Self {
            publisher: None,
            schedule: cores::Heartbeats::new(name, std::process::id(), u64::MAX),
            latency: LoopStats::new(),
            jitter: LoopStats::new(),
        }
    }

    /// Records one cycle's latency (from the wake-up that brought its input to its output).
    pub fn record_latency(&mut self, ns: u64) {
        self.latency.record(ns);
    }

    /// Records how late one wake-up for an absolute deadline was (the gateway's tick).
    pub fn record_jitter(&mut self, ns: u64) {
        self.jitter.record(ns);
    }

    /// The latency statistics so far.
    #[must_use]
    pub fn latency(&self) -> &LoopStats {
        &self.latency
    }

    /// The tick jitter statistics so far.
    #[must_use]
    pub fn jitter(&self) -> &LoopStats {
        &self.jitter
    }

    /// When the next heartbeat is due (never, for a silent one).
    #[must_use]
    pub fn next_due(&self) -> u64 {
        if self.publisher.is_none() {
            return u64::MAX;
        }
        self.schedule.next_due()
    }

    /// Publishes the core's status if a heartbeat is due (a period passed, the alarm changed).
    pub fn tick(&mut self, status: &cores::Status) {
        if self.publisher.is_none() {
            return;
        }
        let now = monotonic_ns();
        if let Some(beat) = self.schedule.poll(status, now) {
            let beat = *beat;
            self.send(beat);
        }
    }

    /// Publishes now (the last heartbeat before exit, with the final figures).
    pub fn publish(&mut self, status: &cores::Status) {
        let beat = *self.schedule.beat_now(status, monotonic_ns());
        self.send(beat);
    }

    fn send(&mut self, mut beat: shared_types::Heartbeat) {
        let Some(publisher) = &self.publisher else {
            return;
        };
        let (l, j) = (&self.latency, &self.jitter);
        beat.latency_p50_ns = l.quantile_ns(0.5);
        beat.latency_p99_ns = l.quantile_ns(0.99);
        beat.latency_p999_ns = l.quantile_ns(0.999);
        beat.latency_max_ns = l.max_ns();
        beat.jitter_p50_ns = j.quantile_ns(0.5);
        beat.jitter_p99_ns = j.quantile_ns(0.99);
        beat.jitter_p999_ns = j.quantile_ns(0.999);
        beat.jitter_max_ns = j.max_ns();
        beat.cpu_time_ns = cpu_time_ns();
        // a lost heartbeat is seen as a late one by whoever watches
        let _ = publisher.send_copy(beat);
    }
}
