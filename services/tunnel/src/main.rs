//! `tunnel`: the system beyond the robot's host, over iceoryx2's Zenoh tunnel
//! (`iceoryx2-link` with the tunnel backend and the Zenoh carrier).
//!
//! `tunnel robot` runs on the robot's host: it copies the topics the tunnel file lets leave
//! onto the `anthrob/link/` services, which alone the tunnel carries; it takes the remote
//! hosts' requests from there and hands the ones its core allows to the supervisor
//! (`cores::tunnel::RequestRelay`); it connects to the remote hosts the file names and
//! listens on nothing. `tunnel remote` runs on a remote host: it listens where the file says,
//! copies the link's services back onto the system's topics (so that `anthrob-tui`,
//! `recorder` and `anthrob ctl` run there unchanged) and says whether the link is up
//! (`cores::tunnel::LinkWatch`, topic `link_status`). Neither is a process of the system: a
//! visitor, started by the launcher (`deploy/launch.sh --tunnel`, `deploy/remote.sh`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, anyhow};
use clap::{Parser, Subcommand};
use cores::tunnel::{
    ANSWER_WITHIN_NS, DISCOVER_EVERY_NS, HEARTBEAT_EVERY_NS, LinkWatch, ROBOT_TUNNEL, RelayOutput,
    RequestRelay, TunnelConfig,
};
use cores::{Core, Output, Status};
use exit_status::OrBadInput as _;
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use runtime::control::{Commander, Pending};
use runtime::{Beacon, Mirror, Runtime, ServiceRoot, monotonic_ns};
use shared_types::{LINK_STATUS, Message, REMOTE_REQUESTS, REMOTE_RESPONSES};
use zenoh::Wait as _;

#[derive(Debug, Parser)]
#[command(
    name = "tunnel",
    version,
    about = "The system beyond the robot's host: iceoryx2 over Zenoh, what may leave, remote requests"
)]
struct Args {
    #[command(subcommand)]
    side: Side,
}

#[derive(Debug, Subcommand)]
enum Side {
    /// On the robot's host: what may leave goes out; allowed requests from named hosts reach
    /// the supervisor.
    Robot(SideArgs),
    /// On a remote host: the robot's topics here, for dashboards, recorders and `anthrob ctl`;
    /// the link's state on `link_status`.
    Remote(SideArgs),
}

#[derive(Debug, clap::Args)]
struct SideArgs {
    /// The system's prefix on this host (the hosts' prefixes may differ).
    #[arg(long, default_value_t = runtime::user::default_prefix(), value_parser = runtime::args::prefix)]
    prefix: String,
    /// The tunnel file: endpoints, what leaves, who may command (the same on both hosts).
    #[arg(long, default_value = "deploy/tunnel.toml")]
    config: PathBuf,
    /// How often it moves what waits (ms).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=1000))]
    poll_ms: u64,
}

type ZenohTunnel = Link<ipc::Service, Tunnel<ZenohCarrier>>;

/// The Zenoh session of one side: the file's own Zenoh configuration, if it names one, under
/// the link's policy (`TunnelConfig::zenoh_settings`).
fn zenoh_config(config: &TunnelConfig, robot: bool) -> anyhow::Result<zenoh::Config> {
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
    Ok(z)
}

/// The tunnel over `session`: the `anthrob/link/` services only.
fn open_tunnel(prefix: &str, session: &zenoh::Session) -> anyhow::Result<ZenohTunnel> {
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

/// Finds new services every [`DISCOVER_EVERY_NS`], moves what waits; what fails is said once
/// per kind and retried.
struct Spin {
    tunnel: ZenohTunnel,
    next_discovery: u64,
    said: Option<String>,
}

impl Spin {
    fn run(&mut self, name: &str) {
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
        if problem.is_some() && problem != self.said {
            if let Some(p) = &problem {
                runtime::shell::say(
                    name,
                    &cores::Log {
                        level: cores::Level::Warn,
                        text: format!("the tunnel: {p} (retried)"),
                    },
                );
            }
            self.said = problem;
        }
    }
}

fn info(text: &str) {
    runtime::shell::say(
        ROBOT_TUNNEL,
        &cores::Log {
            level: cores::Level::Info,
            text: text.to_owned(),
        },
    );
}

fn robot(args: &SideArgs, config: &TunnelConfig) -> anyhow::Result<()> {
    let _claim = runtime::claim::Claim::take(&args.prefix, ROBOT_TUNNEL)?;
    let rt = Runtime::new(ROBOT_TUNNEL, &args.prefix)?;
    let link = Runtime::new_at(
        &format!("{ROBOT_TUNNEL}-link"),
        &args.prefix,
        ServiceRoot::Link,
    )?;
    let mut mirror = Mirror::open(&rt, &link, &config.topics)?;
    let requests = rt.subscriber(REMOTE_REQUESTS)?;
    let responses = rt.publisher(REMOTE_RESPONSES)?;
    let commander = Commander::new(&args.prefix, &format!("{ROBOT_TUNNEL}-command"))?;
    let mut beacon = Beacon::new(&rt, ROBOT_TUNNEL, Duration::from_nanos(HEARTBEAT_EVERY_NS))?;
    let session = zenoh::open(zenoh_config(config, true)?)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))
        .bad_input()?;
    let mut spin = Spin {
        tunnel: open_tunnel(&args.prefix, &session)?,
        next_discovery: 0,
        said: None,
    };
    let mut relay = RequestRelay::new(config);
    let mut pending: Option<Pending> = None;
    let topics: Vec<&str> = config.topics.iter().map(|t| t.spec().name).collect();
    info(&format!(
        "the robot's side of system `{}`: to {} ({}); requests {} from {}",
        args.prefix,
        config.connect.join(", "),
        topics.join(", "),
        if config.commands.is_empty() {
            "none".to_owned()
        } else {
            config
                .commands
                .iter()
                .map(|c| c.name())
                .collect::<Vec<_>>()
                .join(", ")
        },
        if config.hosts.is_empty() {
            "no host".to_owned()
        } else {
            config.hosts.join(", ")
        },
    ));
    let period = Duration::from_millis(args.poll_ms);
    let mut status = Status::default();
    while rt.keep_running() {
        let n = mirror.pump(|_| {})?;
        status.cycles_run += n as u64;
        while let Ok(Some(r)) = requests.receive() {
            relay.handle_request(&r);
        }
        if let Some(answer) = pending.as_ref().and_then(Pending::poll) {
            pending = None;
            relay.handle_answer(answer.map_err(|e| e.to_string()));
        }
        while let Some(o) = relay.poll_output() {
            match o {
                RelayOutput::Forward(request) => {
                    match commander.begin(request, Duration::from_nanos(ANSWER_WITHIN_NS)) {
                        Ok(p) => pending = Some(p),
                        Err(e) => relay.handle_answer(Err(e.to_string())),
                    }
                }
                RelayOutput::Respond(r) => {
                    let _ = responses.send_copy(*r);
                }
                RelayOutput::Log(l) => runtime::shell::say(ROBOT_TUNNEL, &l),
            }
        }
        spin.run(ROBOT_TUNNEL);
        beacon.tick(&status);
        std::thread::sleep(period);
    }
    info(&format!(
        "stopped: {} messages out, {} lost",
        mirror.moved(),
        mirror.lost()
    ));
    Ok(())
}

fn remote(args: &SideArgs, config: &TunnelConfig) -> anyhow::Result<()> {
    let name = format!("{ROBOT_TUNNEL}-remote");
    let _claim = runtime::claim::Claim::take(&args.prefix, &name)?;
    let rt = Runtime::new(&name, &args.prefix)?;
    let link = Runtime::new_at(&format!("{name}-link"), &args.prefix, ServiceRoot::Link)?;
    let mut mirror = Mirror::open(&link, &rt, &config.topics)?;
    let statuses = rt.publisher(LINK_STATUS)?;
    // the requests' services with their limits before the tunnel makes them with its own
    let _requests = rt.service(REMOTE_REQUESTS)?;
    let _responses = rt.service(REMOTE_RESPONSES)?;
    let session = zenoh::open(zenoh_config(config, false)?)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))
        .bad_input()?;
    let mut spin = Spin {
        tunnel: open_tunnel(&args.prefix, &session)?,
        next_discovery: 0,
        said: None,
    };
    let mut watch = LinkWatch::new(&config.remote_name, monotonic_ns());
    runtime::shell::say(
        &name,
        &cores::Log {
            level: cores::Level::Info,
            text: format!(
                "the remote side `{}` of system `{}`: listening on {}",
                config.remote_name,
                args.prefix,
                config.listen.join(", ")
            ),
        },
    );
    let period = Duration::from_millis(args.poll_ms);
    while rt.keep_running() {
        spin.run(&name);
        let now = monotonic_ns();
        let n = mirror.pump(|m| {
            if let Message::Heartbeat(_) = m {
                watch.handle_message(m, now);
            }
        })?;
        watch.handle_mirrored(n);
        if watch.poll_timeout().is_some_and(|t| now >= t) {
            watch.handle_timeout(now);
        }
        while let Some(o) = watch.poll_output() {
            match o {
                Output::Publish(Message::LinkStatus(s)) => {
                    let _ = statuses.send_copy(s);
                }
                Output::Log(l) => runtime::shell::say(&name, &l),
                _ => {}
            }
        }
        std::thread::sleep(period);
    }
    Ok(())
}

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    runtime::shell::init_logging();
    let (side, robot_side) = match &args.side {
        Side::Robot(a) => (a, true),
        Side::Remote(a) => (a, false),
    };
    let config = TunnelConfig::load(&side.config)
        .bad_input()
        .context("the tunnel file")?;
    let ran = if robot_side {
        robot(side, &config)
    } else {
        remote(side, &config)
    };
    // its nodes are gone: the system's management file too, if no one else is left
    runtime::remove_management_file_if_alone(&side.prefix);
    ran.map(|()| std::process::ExitCode::SUCCESS)
}

fn main() -> std::process::ExitCode {
    exit_status::exit("tunnel", run())
}
