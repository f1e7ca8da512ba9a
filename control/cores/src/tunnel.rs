//! The tunnel's decisions (`services/tunnel`): what may leave the robot's host, which remote
//! requests reach its supervisor, and whether a remote host's link to the robot is up.
//!
//! The tunnel carries only the `anthrob/link/` services between hosts. On the robot's host it
//! copies the topics its configuration lets leave onto them, and takes remote requests from
//! them; on a remote host it copies them back onto the system's topics, so that dashboards and
//! recorders run there unchanged. Nothing that comes over the link is published on a service
//! of the robot's system: a remote request reaches the supervisor only through
//! [`RequestRelay`], by the supervisor's own request port.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use config_file::FileError;
use serde::Deserialize;
use shared_types::{
    Command, ControlResponse, Heartbeat, LinkState, LinkStatus, Message, RemoteRequest,
    RemoteResponse, Topic, field_text, text_field,
};

use crate::{Core, HostEvent, Level, Log, MS, Nanos, Outbox, Output, Status};

/// The name of the robot's tunnel (its node and its heartbeat): a visitor of the system.
pub const ROBOT_TUNNEL: &str = "tool-tunnel";

/// How often the robot's tunnel beats (its heartbeat is what tells a remote host its link is
/// up): as every process does.
pub const HEARTBEAT_EVERY_NS: Nanos = shared_types::processes::HEARTBEAT_PERIOD_NS;

/// A remote host takes its link as lost when the robot's tunnel has been silent this long
/// (five of its heartbeats).
pub const LOST_AFTER_NS: Nanos = 5 * HEARTBEAT_EVERY_NS;

/// How often the tunnel looks for services that appeared or went (both hosts').
pub const DISCOVER_EVERY_NS: Nanos = 100 * MS;

/// How long the supervisor has to answer a request from a remote host.
pub const ANSWER_WITHIN_NS: Nanos = 2_000 * MS;

/// Keep-alive messages per lease: a link is declared dead after a lease without any.
pub const KEEP_ALIVES_PER_LEASE: u32 = 4;

/// How the robot's tunnel retries a remote host it cannot reach: the first retry after
/// 250 ms, doubling, at most every second; never giving up.
pub const RETRY_FIRST_MS: u64 = 250;
pub const RETRY_MAX_MS: u64 = 1_000;

/// How often a remote host's tunnel says the state of its link.
pub const STATUS_EVERY_NS: Nanos = 100 * MS;

/// Requests waiting for the supervisor beyond the one it has (more are refused as busy).
pub const QUEUED_REQUESTS: usize = 8;

/// Answers kept to answer a request sent again.
pub const ANSWERS_KEPT: usize = 16;

/// A remote request is taken only within this of the robot's wall clock (its id is the time
/// it was made, `RemoteRequest::id`): a request kept and sent again later is refused, as is
/// one from a host whose clock is this far off.
pub const FRESH_WITHIN_NS: Nanos = 30_000 * MS;

/// The name in the robot's certificate (`tunnel certs`), and its files' stem.
pub const ROBOT_CERTIFICATE_NAME: &str = "robot";

/// The topics that leave the robot's host unless the configuration says otherwise: what the
/// dashboard shows and a recorder keeps, without the 1 kHz sensors, commands and bus.
pub const DEFAULT_TOPICS: [Topic; 12] = [
    Topic::Heartbeat,
    Topic::SupervisorStatus,
    Topic::SupervisorEvents,
    Topic::BusStatus,
    Topic::DriverStatus,
    Topic::JointState,
    Topic::Reference,
    Topic::MuscleReferences,
    Topic::AdaptiveWeights,
    Topic::Log,
    Topic::ProcessStarts,
    Topic::CycleTimes,
];

/// Topics that never leave: the bus's frames (no message), the link's own services, a
/// recorder's progress (a robot must never wait for a remote recorder).
const NEVER_LEAVE: [Topic; 5] = [
    Topic::CanBus,
    Topic::LinkStatus,
    Topic::RemoteRequests,
    Topic::RemoteResponses,
    Topic::RecorderProgress,
];

/// The tunnel's configuration file (`deploy/tunnel.toml`): the same file on both hosts.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TunnelFile {
    robot: RobotSection,
    remote: RemoteSection,
    #[serde(default)]
    zenoh: ZenohSection,
    tls: Option<TlsSection>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TlsSection {
    folder: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotSection {
    connect: Vec<String>,
    topics: Option<Vec<String>>,
    #[serde(default)]
    commands: Vec<String>,
    #[serde(default)]
    hosts: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RemoteSection {
    name: String,
    listen: Vec<String>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ZenohSection {
    config: Option<PathBuf>,
    lease_ms: Option<u64>,
}

/// The tunnel between the robot's host and the remote ones, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct TunnelConfig {
    /// The Zenoh endpoints of the remote hosts, which the robot's tunnel connects to (it
    /// listens on none).
    pub connect: Vec<String>,
    /// What leaves the robot's host (the heartbeats always do: they tell a remote host its
    /// link is up).
    pub topics: Vec<Topic>,
    /// The requests remote hosts may make.
    pub commands: Vec<Command>,
    /// The remote hosts that may make them (as each names itself in `remote.name`).
    pub hosts: Vec<String>,
    /// The remote host's name.
    pub remote_name: String,
    /// Where the remote host's tunnel listens.
    pub listen: Vec<String>,
    /// A Zenoh configuration file loaded first (TLS, authentication), relative paths from
    /// the tunnel file's folder.
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh's lease: a link silent this long is closed (and retried).
    pub lease_ms: u64,
    /// The folder of the lab's certificates (`tunnel certs` makes them), relative paths from
    /// the tunnel file's folder: mutual TLS on every endpoint, and on the robot's side only
    /// the hosts of `hosts` (their certificates' names) linked when commands are allowed.
    /// None: a plain link, which carries no commands.
    pub tls: Option<PathBuf>,
}

/// The files of mutual TLS for one host, in the tunnel file's `[tls]` folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The lab's authority: what every certificate is checked against (`ca.pem`).
    pub authority: PathBuf,
    /// Its key, which signs the hosts' certificates (`ca.key`: keep it off the hosts).
    pub authority_key: PathBuf,
    /// The host's certificate (`NAME.pem`) and its key (`NAME.key`).
    pub certificate: PathBuf,
    pub key: PathBuf,
}

fn invalid(file: &Path, field: &str, reason: impl Into<String>) -> FileError {
    FileError::invalid(file, field, reason)
}

fn endpoints(file: &Path, field: &str, list: Vec<String>) -> Result<Vec<String>, FileError> {
    if list.is_empty() {
        return Err(invalid(
            file,
            field,
            "at least one endpoint (e.g. \"tcp/192.168.1.20:7447\")",
        ));
    }
    for e in &list {
        let Some((proto, address)) = e.split_once('/') else {
            return Err(invalid(
                file,
                field,
                format!("`{e}` is no endpoint (protocol/address, e.g. \"tcp/192.168.1.20:7447\")"),
            ));
        };
        if !matches!(proto, "tcp" | "udp" | "tls" | "quic") || address.is_empty() {
            return Err(invalid(
                file,
                field,
                format!("`{e}`: tcp, udp, tls or quic with an address"),
            ));
        }
    }
    Ok(list)
}

/// The host part of an endpoint (`tls/192.168.1.20:7447` -> `192.168.1.20`, `tls/[::1]:7447`
/// -> `::1`, `tls/lab.local:7447` -> `lab.local`).
fn endpoint_host(endpoint: &str) -> &str {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let address = address.split_once('#').map_or(address, |(a, _)| a);
    if let Some(rest) = address.strip_prefix('[') {
        return rest.split_once(']').map_or(rest, |(h, _)| h);
    }
    address.rsplit_once(':').map_or(address, |(h, _)| h)
}

fn host_name(file: &Path, field: &str, name: &str) -> Result<String, FileError> {
    if name.is_empty()
        || name.len() > 31
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
    {
        return Err(invalid(
            file,
            field,
            format!("`{name}`: 1 to 31 letters, digits, `-`, `_` or `.`"),
        ));
    }
    Ok(name.to_owned())
}

impl TunnelConfig {
    /// The link's policy as Zenoh settings (key, JSON5 value) over whatever the file's own
    /// Zenoh configuration says, for the robot's side (`robot`) or a remote host's: a peer
    /// with no scouting (a tunnel meets only the hosts its file names); the robot connects
    /// and listens on nothing, a remote host listens and connects to nothing; the lease and
    /// its keep-alives; the robot starts whether or not a remote host is there and keeps
    /// trying.
    #[must_use]
    pub fn zenoh_settings(&self, robot: bool) -> Vec<(&'static str, String)> {
        let (connect, listen) = if robot {
            (json5_list(&self.connect), "[]".to_owned())
        } else {
            ("[]".to_owned(), json5_list(&self.listen))
        };
        let mut settings = vec![
            ("mode", "\"peer\"".to_owned()),
            ("scouting/multicast/enabled", "false".to_owned()),
            ("scouting/gossip/enabled", "false".to_owned()),
            ("transport/link/tx/lease", self.lease_ms.to_string()),
            (
                "transport/link/tx/keep_alive",
                KEEP_ALIVES_PER_LEASE.to_string(),
            ),
            ("connect/endpoints", connect),
            ("listen/endpoints", listen),
            ("connect/timeout_ms", "-1".to_owned()),
            ("connect/exit_on_failure", "false".to_owned()),
            (
                "connect/retry",
                format!(
                    "{{period_init_ms: {RETRY_FIRST_MS}, period_max_ms: {RETRY_MAX_MS}, period_increase_factor: 2}}"
                ),
            ),
        ];
        if let Some(files) = self.tls_files(if robot {
            ROBOT_CERTIFICATE_NAME
        } else {
            &self.remote_name
        }) {
            let one = |p: &Path| json5_string(&p.display().to_string());
            settings.push((
                "transport/link/tls/root_ca_certificate",
                one(&files.authority),
            ));
            settings.push(("transport/link/tls/enable_mtls", "true".to_owned()));
            settings.push((
                "transport/link/tls/verify_name_on_connect",
                "true".to_owned(),
            ));
            let (cert, key) = if robot {
                (
                    "transport/link/tls/connect_certificate",
                    "transport/link/tls/connect_private_key",
                )
            } else {
                (
                    "transport/link/tls/listen_certificate",
                    "transport/link/tls/listen_private_key",
                )
            };
            settings.push((cert, one(&files.certificate)));
            settings.push((key, one(&files.key)));
            if robot && !self.commands.is_empty() {
                // only the hosts that may command: by the names their certificates carry
                settings.push((
                    "access_control",
                    format!(
                        "{{enabled: true, default_permission: \"deny\", rules: [{{id: \"named-hosts\", permission: \"allow\", flows: [\"ingress\", \"egress\"], messages: [\"put\", \"delete\", \"declare_subscriber\", \"query\", \"reply\", \"declare_queryable\", \"liveliness_token\", \"liveliness_query\", \"declare_liveliness_subscriber\"], key_exprs: [\"**\"]}}], subjects: [{{id: \"hosts\", cert_common_names: {}}}], policies: [{{rules: [\"named-hosts\"], subjects: [\"hosts\"]}}]}}",
                        json5_list(&self.hosts)
                    ),
                ));
            }
        }
        settings
    }

    /// The files of mutual TLS for `host` (the robot's: [`ROBOT_CERTIFICATE_NAME`]); none
    /// without `[tls]`.
    #[must_use]
    pub fn tls_files(&self, host: &str) -> Option<TlsFiles> {
        let folder = self.tls.as_ref()?;
        Some(TlsFiles {
            authority: folder.join("ca.pem"),
            authority_key: folder.join("ca.key"),
            certificate: folder.join(format!("{host}.pem")),
            key: folder.join(format!("{host}.key")),
        })
    }

    /// What the remote host's certificate must name: the hosts the robot connects to (each
    /// `robot.connect` endpoint's address, checked when the robot connects), and its name.
    #[must_use]
    pub fn remote_certificate_names(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .connect
            .iter()
            .map(|e| endpoint_host(e).to_owned())
            .collect();
        names.push(self.remote_name.clone());
        names.sort();
        names.dedup();
        names
    }

    /// Reads and checks a tunnel file.
    ///
    /// # Errors
    /// The file cannot be read, is not a tunnel file, or a value is wrong (named).
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = config_file::read(path)?;
        Self::parse(&text, path)
    }

    /// Checks a tunnel file's text; `path` names it in errors.
    ///
    /// # Errors
    /// Not a tunnel file, or a value is wrong (named).
    pub fn parse(text: &str, path: &Path) -> Result<Self, FileError> {
        let file: TunnelFile = config_file::parse(text, path)?;
        let connect = endpoints(path, "robot.connect", file.robot.connect)?;
        let listen = endpoints(path, "remote.listen", file.remote.listen)?;
        let mut topics = vec![Topic::Heartbeat];
        match file.robot.topics {
            None => topics.extend(DEFAULT_TOPICS),
            Some(names) => {
                for name in names {
                    let Some(t) = Topic::ALL.into_iter().find(|t| t.spec().name == name) else {
                        let known: Vec<&str> = Topic::ALL
                            .iter()
                            .filter(|t| !NEVER_LEAVE.contains(t))
                            .map(|t| t.spec().name)
                            .collect();
                        return Err(invalid(
                            path,
                            "robot.topics",
                            format!("no topic `{name}` (one of {})", known.join(", ")),
                        ));
                    };
                    if NEVER_LEAVE.contains(&t) {
                        return Err(invalid(
                            path,
                            "robot.topics",
                            format!("`{name}` never leaves the robot's host"),
                        ));
                    }
                    topics.push(t);
                }
            }
        }
        topics.sort_unstable();
        topics.dedup();
        let mut commands = Vec::new();
        for name in &file.robot.commands {
            let c = Command::from_name(name)
                .map_err(|e| invalid(path, "robot.commands", e.to_string()))?;
            if !commands.contains(&c) {
                commands.push(c);
            }
        }
        let mut hosts = Vec::new();
        for h in &file.robot.hosts {
            hosts.push(host_name(path, "robot.hosts", h)?);
        }
        if !commands.is_empty() && hosts.is_empty() {
            return Err(invalid(
                path,
                "robot.hosts",
                "commands are allowed, but from no host: name the hosts that may send them",
            ));
        }
        let remote_name = host_name(path, "remote.name", &file.remote.name)?;
        let lease_ms = file.zenoh.lease_ms.unwrap_or(1_000);
        if !(100..=60_000).contains(&lease_ms) {
            return Err(invalid(path, "zenoh.lease_ms", "from 100 to 60000 ms"));
        }
        let beside = |p: PathBuf| {
            if p.is_relative() {
                path.parent().unwrap_or(Path::new("")).join(p)
            } else {
                p
            }
        };
        let zenoh_config = file.zenoh.config.map(beside);
        let tls = file.tls.map(|t| beside(t.folder));
        match &tls {
            Some(_) => {
                for (field, list) in [("robot.connect", &connect), ("remote.listen", &listen)] {
                    if let Some(e) = list.iter().find(|e| !e.starts_with("tls/")) {
                        return Err(invalid(
                            path,
                            field,
                            format!("`{e}`: with [tls] every endpoint is tls/ADDRESS:PORT"),
                        ));
                    }
                }
            }
            None if !commands.is_empty() => {
                return Err(invalid(
                    path,
                    "tls",
                    "commands from remote hosts go only over mutual TLS: give [tls] folder (the certificates `tunnel certs` makes), or allow none (watching only)",
                ));
            }
            None => {}
        }
        Ok(Self {
            connect,
            topics,
            commands,
            hosts,
            remote_name,
            listen,
            zenoh_config,
            lease_ms,
            tls,
        })
    }
}

/// What the relay asks its shell to do.
#[derive(Debug, Clone, PartialEq)]
pub enum RelayOutput {
    /// Hand the supervisor this request (then [`RequestRelay::handle_answer`]).
    Forward(shared_types::ControlRequest),
    /// Publish this answer for the remote hosts.
    Respond(Box<RemoteResponse>),
    Log(Log),
}

/// The robot's tunnel's rule for remote requests: a request of a kind the configuration
/// allows, from a host it names, goes to the supervisor, one at a time, in order; any other
/// is refused with why. A request sent again (same host and id: the sender repeats it until
/// it hears an answer) is answered again, never done twice.
#[derive(Debug)]
pub struct RequestRelay {
    commands: Vec<Command>,
    hosts: Vec<String>,
    in_flight: Option<RemoteRequest>,
    queue: VecDeque<RemoteRequest>,
    answered: VecDeque<RemoteResponse>,
    /// The newest request taken from each host (its id: when it was made).
    newest: Vec<(String, u64)>,
    out: VecDeque<RelayOutput>,
}

fn same(a: &RemoteRequest, b: &RemoteRequest) -> bool {
    a.id == b.id && a.host == b.host
}

impl RequestRelay {
    #[must_use]
    pub fn new(config: &TunnelConfig) -> Self {
        Self {
            commands: config.commands.clone(),
            hosts: config.hosts.clone(),
            in_flight: None,
            queue: VecDeque::with_capacity(QUEUED_REQUESTS),
            answered: VecDeque::with_capacity(ANSWERS_KEPT),
            newest: Vec::new(),
            out: VecDeque::new(),
        }
    }

    fn answer(&mut self, request: &RemoteRequest, response: &ControlResponse) {
        let r = RemoteResponse {
            id: request.id,
            host: request.host,
            accepted: response.accepted,
            safety_state: response.safety_state,
            text: response.text,
        };
        if self.answered.len() == ANSWERS_KEPT {
            self.answered.pop_front();
        }
        self.answered.push_back(r);
        self.out.push_back(RelayOutput::Respond(Box::new(r)));
    }

    fn refuse(&mut self, request: &RemoteRequest, why: &str) {
        self.out.push_back(RelayOutput::Log(Log {
            level: Level::Warn,
            text: format!(
                "remote request {} from `{}` refused: {why}",
                request.id,
                printable(request.host())
            ),
        }));
        let response = ControlResponse {
            accepted: false,
            safety_state: u8::MAX,
            text: text_field(&format!("the robot's tunnel: {why}")),
        };
        self.answer(request, &response);
    }

    fn next(&mut self) {
        if self.in_flight.is_some() {
            return;
        }
        if let Some(r) = self.queue.pop_front() {
            self.out.push_back(RelayOutput::Log(Log {
                level: Level::Info,
                text: format!(
                    "remote request {} from `{}`: {}",
                    r.id,
                    r.host(),
                    Command::try_from(r.command).map_or("?", Command::name)
                ),
            }));
            self.out
                .push_back(RelayOutput::Forward(r.control_request()));
            self.in_flight = Some(r);
        }
    }

    /// A request from a remote host, at `unix_ns` on the robot's wall clock: taken only when
    /// it is fresh (made within [`FRESH_WITHIN_NS`] of now, and after the newest taken from
    /// its host); a request sent again (the same id) is answered again.
    pub fn handle_request(&mut self, request: &RemoteRequest, unix_ns: u64) {
        if let Some(a) = self
            .answered
            .iter()
            .find(|a| a.id == request.id && a.host == request.host)
        {
            let again = *a;
            self.out.push_back(RelayOutput::Respond(Box::new(again)));
            return;
        }
        if self.in_flight.as_ref().is_some_and(|f| same(f, request))
            || self.queue.iter().any(|q| same(q, request))
        {
            return;
        }
        let host = field_text(&request.host);
        if !self.hosts.iter().any(|h| h == host) {
            return self.refuse(request, "this host may not command the robot");
        }
        let Ok(command) = Command::try_from(request.command) else {
            return self.refuse(request, "no such command");
        };
        if !self.commands.contains(&command) {
            return self.refuse(
                request,
                &format!("`{}` is not allowed from remote hosts", command.name()),
            );
        }
        if request.id.abs_diff(unix_ns) > FRESH_WITHIN_NS {
            return self.refuse(
                request,
                &format!(
                    "made {:.0} s from the robot's time (a request kept and sent again, or a clock that is off): refused",
                    (i128::from(request.id) - i128::from(unix_ns)) as f64 / 1e9
                ),
            );
        }
        let newest = self.newest.iter().position(|(h, _)| h == host);
        if newest.is_some_and(|i| request.id <= self.newest[i].1) {
            return self.refuse(
                request,
                "older than a request already taken from this host (a request sent again later): refused",
            );
        }
        if self.queue.len() == QUEUED_REQUESTS {
            return self.refuse(request, "too many requests waiting");
        }
        match newest {
            Some(i) => self.newest[i].1 = request.id,
            None => self.newest.push((host.to_owned(), request.id)),
        }
        self.queue.push_back(*request);
        self.next();
    }

    /// The supervisor's answer to the request forwarded last, or why there is none.
    pub fn handle_answer(&mut self, answer: Result<ControlResponse, String>) {
        let Some(r) = self.in_flight.take() else {
            return;
        };
        match answer {
            Ok(response) => self.answer(&r, &response),
            Err(why) => {
                let response = ControlResponse {
                    accepted: false,
                    safety_state: u8::MAX,
                    text: text_field(&format!("no answer from the supervisor: {why}")),
                };
                self.answer(&r, &response);
            }
        }
        self.next();
    }

    /// What to do next.
    pub fn poll_output(&mut self) -> Option<RelayOutput> {
        self.out.pop_front()
    }
}

/// The robot's side of the tunnel as a core: remote requests come in on `remote_requests`
/// (from the link), the relay's rule decides, the allowed ones go to the supervisor
/// (`Output::Ask`) and their answers (`HostEvent::Answered`) out on `remote_responses`; the
/// messages its host copied out (`HostEvent::Mirrored`) are its count of work.
#[derive(Debug)]
pub struct RobotTunnel {
    relay: RequestRelay,
    /// The wall clock (ns since the Unix epoch) minus the monotonic clock it is handed.
    wall_offset_ns: i128,
    mirrored: u64,
    out: Outbox,
}

impl RobotTunnel {
    /// The robot's tunnel; `wall_offset_ns`: the wall clock minus the monotonic one (what a
    /// request's freshness is judged by).
    #[must_use]
    pub fn new(config: &TunnelConfig, wall_offset_ns: i128) -> Self {
        Self {
            relay: RequestRelay::new(config),
            wall_offset_ns,
            mirrored: 0,
            out: Outbox::with_capacity(QUEUED_REQUESTS + 4),
        }
    }

    fn take_relay(&mut self) {
        while let Some(o) = self.relay.poll_output() {
            match o {
                RelayOutput::Forward(r) => self.out.push(Output::Ask(r)),
                RelayOutput::Respond(r) => self.out.publish(Message::RemoteResponse(r)),
                RelayOutput::Log(l) => self.out.push(Output::Log(l)),
            }
        }
    }
}

impl Core for RobotTunnel {
    fn inputs(&self) -> &'static [Topic] {
        &[Topic::RemoteRequests]
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::RemoteResponses]
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        if let Message::RemoteRequest(r) = message {
            let unix_ns =
                u64::try_from((i128::from(now) + self.wall_offset_ns).max(0)).unwrap_or(u64::MAX);
            self.relay.handle_request(r, unix_ns);
            self.take_relay();
        }
    }

    fn handle_host(&mut self, event: &HostEvent, _now: Nanos) {
        match *event {
            HostEvent::Answered(answer) => {
                self.relay.handle_answer(answer.map_err(|u| u.to_string()));
                self.take_relay();
            }
            HostEvent::Mirrored { count } => self.mirrored += u64::from(count),
            _ => {}
        }
    }

    fn handle_timeout(&mut self, _now: Nanos) {}

    fn poll_timeout(&self) -> Option<Nanos> {
        None
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }

    fn status(&self) -> Status {
        Status {
            cycles_run: self.mirrored,
            ..Status::default()
        }
    }
}

/// A JSON5 list of strings.
fn json5_list(v: &[String]) -> String {
    let quoted: Vec<String> = v.iter().map(|s| json5_string(s)).collect();
    format!("[{}]", quoted.join(","))
}

/// A JSON5 string.
fn json5_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// Text that came over the network, made safe to print (control characters replaced).
fn printable(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// A remote host's view of its link: up while the robot's tunnel is heard, lost when it has
/// been silent for [`LOST_AFTER_NS`], back when it is heard again; said on every change and
/// every [`STATUS_EVERY_NS`] ([`LinkStatus`] on this host only).
#[derive(Debug)]
pub struct LinkWatch {
    host: [u8; 32],
    state: LinkState,
    since: Nanos,
    last_heard: Option<Nanos>,
    losses: u32,
    mirrored: u64,
    next_status: Nanos,
    out: Outbox,
}

impl LinkWatch {
    /// The watch of host `name`, started at `now`.
    #[must_use]
    pub fn new(name: &str, now: Nanos) -> Self {
        Self {
            host: text_field(name),
            state: LinkState::Waiting,
            since: now,
            last_heard: None,
            losses: 0,
            mirrored: 0,
            next_status: now,
            out: Outbox::with_capacity(4),
        }
    }

    #[must_use]
    pub fn state(&self) -> LinkState {
        self.state
    }

    fn enter(&mut self, state: LinkState, now: Nanos) {
        if state == self.state {
            return;
        }
        let was = self.state;
        self.state = state;
        self.since = now;
        let text = match state {
            LinkState::Up if was == LinkState::Lost => "the link to the robot is back".to_owned(),
            LinkState::Up => "the link to the robot is up".to_owned(),
            LinkState::Lost => {
                self.losses += 1;
                format!(
                    "the link to the robot is lost: nothing heard for {} ms",
                    LOST_AFTER_NS / MS
                )
            }
            LinkState::Waiting => "waiting for the robot".to_owned(),
        };
        let level = if state == LinkState::Lost {
            Level::Warn
        } else {
            Level::Info
        };
        self.out.log(level, text);
        self.publish(now);
    }

    fn publish(&mut self, now: Nanos) {
        let last_heard_ms = self.last_heard.map_or(u32::MAX, |t| {
            u32::try_from(now.saturating_sub(t) / MS).unwrap_or(u32::MAX - 1)
        });
        self.out.publish(Message::LinkStatus(LinkStatus {
            time_ns: now,
            state: self.state.code(),
            since_ns: self.since,
            last_heard_ms,
            losses: self.losses,
            host: self.host,
            mirrored: self.mirrored,
        }));
        self.next_status = now + STATUS_EVERY_NS;
    }

    fn heard(&mut self, beat: &Heartbeat, now: Nanos) {
        if beat.name() == ROBOT_TUNNEL {
            self.last_heard = Some(now);
            self.enter(LinkState::Up, now);
        }
    }
}

impl Core for LinkWatch {
    fn inputs(&self) -> &'static [Topic] {
        &[Topic::Heartbeat]
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::LinkStatus]
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        if let Message::Heartbeat(b) = message {
            self.heard(b, now);
        }
    }

    fn handle_host(&mut self, event: &HostEvent, _now: Nanos) {
        if let HostEvent::Mirrored { count } = *event {
            self.mirrored += u64::from(count);
        }
    }

    fn handle_timeout(&mut self, now: Nanos) {
        if self.state == LinkState::Up && self.last_heard.is_some_and(|t| now >= t + LOST_AFTER_NS)
        {
            self.enter(LinkState::Lost, now);
        }
        if now >= self.next_status {
            self.publish(now);
        }
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        let lost = match (self.state, self.last_heard) {
            (LinkState::Up, Some(t)) => t + LOST_AFTER_NS,
            _ => Nanos::MAX,
        };
        Some(self.next_status.min(lost))
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }

    fn status(&self) -> Status {
        Status::default()
    }
}

#[cfg(test)]
mod tests;
