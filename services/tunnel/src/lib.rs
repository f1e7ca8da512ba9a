//! The tunnel's shell: its Zenoh session under the link's policy, the tunnel's node, and the
//! wake both sides run under the one driver (`TunnelWake`: it moves what waits on the link and
//! copies what may leave or come, and carries the robot side's requests to the supervisor).
//! The decisions are the cores': `cores::tunnel::RobotTunnel` (which remote requests pass) and
//! `cores::tunnel::LinkWatch` (whether the link is up).

use std::time::Duration;

use anyhow::anyhow;
use cores::tunnel::{ANSWER_WITHIN_NS, DISCOVER_EVERY_NS, ROBOT_TUNNEL, TunnelConfig};
use cores::{HostEvent, Level, Log, Nanos, Output, Unanswered};
use exit_status::OrBadInput as _;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use runtime::control::{CommandError, Commander, Pending};
use runtime::driver::Wake;
use runtime::{Mirror, monotonic_ns};

pub mod certs;

type ZenohTunnel = Link<ipc::Service, Tunnel<ZenohCarrier>>;

/// The Zenoh session of one side: the file's own Zenoh configuration, if it names one, under
/// the link's policy (`TunnelConfig::zenoh_settings`).
///
/// # Errors
/// The file's Zenoh configuration cannot be read or taken (bad input), or the session cannot
/// be opened.
pub fn zenoh_session(config: &TunnelConfig, robot: bool) -> anyhow::Result<zenoh::Session> {
    use zenoh::Wait as _;
    let name = if robot {
        cores::tunnel::ROBOT_CERTIFICATE_NAME
    } else {
        &config.remote_name
    };
    // Zenoh reads them only when it links, and says nothing of a file that is not there
    if let Some(files) = config.tls_files(name) {
        for f in [&files.authority, &files.certificate, &files.key] {
            std::fs::File::open(f)
                .map_err(|e| {
                    anyhow!(
                        "{}: {e} (the lab's certificates: `tunnel certs --config` with this tunnel file makes them; copy the folder to the remote host)",
                        f.display()
                    )
                })
                .bad_input()?;
        }
    }
    let mut z = match &config.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| anyhow!("{}: {e}", path.display()))
            .bad_input()?,
        None => zenoh::Config::default(),
    };
    for (key, value) in config.zenoh_settings(robot) {
        z.insert_json5(key, &value)
            .map_err(|e| anyhow!("the Zenoh setting {key} = {value}: {e}"))
            .bad_input()?;
    }
    zenoh::open(z)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))
        .bad_input()
}

/// The tunnel over `session`: the `anthrob/link/` services only.
///
/// # Errors
/// Its node or its carrier cannot be made.
pub fn open_tunnel(prefix: &str, session: &zenoh::Session) -> anyhow::Result<ZenohTunnel> {
    let config = runtime::system_config(prefix)?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(&format!("{ROBOT_TUNNEL}-carrier")).map_err(|e| anyhow!("{e:?}"))?)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("the tunnel's node: {e:?}"))?;
    let carrier =
        ZenohCarrier::open(session.clone()).map_err(|e| anyhow!("the Zenoh carrier: {e:?}"))?;
    Ok(Link::new(node, Tunnel::new(carrier, &config))
        .with_filter(|name: &ServiceName| name.as_str().starts_with("anthrob/link/")))
}

/// A line to say.
#[must_use]
pub fn info(text: String) -> Log {
    Log {
        level: Level::Info,
        text,
    }
}

/// What the robot's side says at its start: where it connects, what leaves, which requests
/// from whom.
#[must_use]
pub fn robot_side_words(prefix: &str, config: &TunnelConfig) -> String {
    let list = |v: Vec<&str>, none: &str| {
        if v.is_empty() {
            none.to_owned()
        } else {
            v.join(", ")
        }
    };
    format!(
        "the robot's side of system `{prefix}`: to {} ({}); requests {} from {}",
        config.connect.join(", "),
        list(
            config.topics.iter().map(|t| t.spec().name).collect(),
            "nothing"
        ),
        list(config.commands.iter().map(|c| c.name()).collect(), "none"),
        list(config.hosts.iter().map(String::as_str).collect(), "no host"),
    )
}

/// How a supervisor's missing answer is told to the core.
fn unanswered(e: &CommandError) -> Unanswered {
    match e {
        CommandError::NoSupervisor { .. } => Unanswered::NoSupervisor,
        CommandError::NoAnswer { ms, .. } | CommandError::NoAnswerOverLink { ms } => {
            Unanswered::Timeout {
                ms: u32::try_from(*ms).unwrap_or(u32::MAX),
            }
        }
        CommandError::Runtime(_) | CommandError::Send(_) | CommandError::LinkDown { .. } => {
            Unanswered::NotSent
        }
    }
}

/// Both sides' wake: every `period` it moves what waits on the link (finding new services
/// every [`DISCOVER_EVERY_NS`]) and copies between the system and the link (told to the core
/// as `HostEvent::Mirrored`); on the robot's side it hands the supervisor what the core asks
/// (`Output::Ask`) and the core its answer (`HostEvent::Answered`). What fails on the link is
/// said once per kind and retried.
pub struct TunnelWake {
    name: String,
    tunnel: ZenohTunnel,
    mirror: Mirror,
    period: Duration,
    next_discovery: Nanos,
    said: Option<String>,
    moved: u32,
    commander: Option<Commander>,
    pending: Option<Pending>,
    answered: Option<HostEvent>,
}

impl std::fmt::Debug for TunnelWake {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TunnelWake")
            .field("name", &self.name)
            .field("mirror", &self.mirror)
            .finish_non_exhaustive()
    }
}

impl TunnelWake {
    /// The wake of `name` over `tunnel`, copying with `mirror` every `period`; `commander`:
    /// the robot's side, which hands requests to the supervisor.
    #[must_use]
    pub fn new(
        name: &str,
        tunnel: ZenohTunnel,
        mirror: Mirror,
        period: Duration,
        commander: Option<Commander>,
    ) -> Self {
        Self {
            name: name.to_owned(),
            tunnel,
            mirror,
            period,
            next_discovery: 0,
            said: None,
            moved: 0,
            commander,
            pending: None,
            answered: None,
        }
    }

    /// Its mirror (its counts).
    #[must_use]
    pub fn mirror(&self) -> &Mirror {
        &self.mirror
    }

    fn move_on(&mut self) {
        let now = monotonic_ns();
        let mut problem = None;
        if now >= self.next_discovery {
            self.next_discovery = now + DISCOVER_EVERY_NS;
            if let Err(e) = self.tunnel.discover() {
                problem = Some(format!("discovering services: {e}"));
            }
        }
        if let Err(e) = self.tunnel.propagate() {
            problem = Some(format!("moving samples: {e}"));
        }
        match self.mirror.pump(|_| {}) {
            Ok(n) => {
                self.moved = self
                    .moved
                    .saturating_add(u32::try_from(n).unwrap_or(u32::MAX));
            }
            Err(e) => problem = Some(format!("copying: {e}")),
        }
        if problem.is_some() && problem != self.said {
            if let Some(p) = &problem {
                runtime::shell::say(
                    &self.name,
                    &Log {
                        level: Level::Warn,
                        text: format!("the tunnel: {p} (retried)"),
                    },
                );
            }
            self.said = problem;
        }
    }
}

impl<C: ?Sized> Wake<C> for TunnelWake {
    fn idle(&self) -> Duration {
        self.period
    }

    fn wait(&mut self, _core: &C, until: Nanos, _deadline: bool) {
        let period = u64::try_from(self.period.as_nanos()).unwrap_or(u64::MAX);
        runtime::sleep_until(until.min(monotonic_ns().saturating_add(period)));
        self.move_on();
    }

    fn host_event(&mut self, _core: &C) -> Option<HostEvent> {
        if let Some(a) = self.answered.take() {
            return Some(a);
        }
        if let Some(answer) = self.pending.as_ref().and_then(Pending::poll) {
            self.pending = None;
            return Some(HostEvent::Answered(answer.map_err(|e| unanswered(&e))));
        }
        (self.moved > 0).then(|| HostEvent::Mirrored {
            count: std::mem::take(&mut self.moved),
        })
    }

    fn carry_out(&mut self, _core: &C, output: &Output) {
        let Output::Ask(request) = output else { return };
        let Some(commander) = &self.commander else {
            self.answered = Some(HostEvent::Answered(Err(Unanswered::NotSent)));
            return;
        };
        match commander.begin(*request, Duration::from_nanos(ANSWER_WITHIN_NS)) {
            Ok(p) => self.pending = Some(p),
            Err(e) => self.answered = Some(HostEvent::Answered(Err(unanswered(&e)))),
        }
    }
}
