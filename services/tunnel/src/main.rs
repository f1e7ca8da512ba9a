//! `tunnel`: the system beyond the robot's host, over iceoryx2's Zenoh tunnel. `tunnel robot`
//! (on the robot's host) copies what the tunnel file lets leave onto the `anthrob/link/`
//! services and hands the remote requests its core allows to the supervisor; `tunnel remote`
//! copies the link back onto a remote host's topics and says whether the link is up. Both are
//! visitors, each its core (`cores::tunnel::{RobotTunnel, LinkWatch}`) on the one driver with
//! the wake of `tunnel::TunnelWake`; started by `deploy/launch.sh --tunnel`, `deploy/remote.sh`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use cores::tunnel::{LinkWatch, ROBOT_TUNNEL, RobotTunnel, TunnelConfig};
use exit_status::OrBadInput as _;
use runtime::control::Commander;
use runtime::driver::drive;
use runtime::shell::{Beats, StartError};
use runtime::{Mirror, Runtime, ServiceRoot, Shell, monotonic_ns};
use shared_types::{REMOTE_REQUESTS, REMOTE_RESPONSES};
use tunnel::{TunnelWake, info, open_tunnel, zenoh_session};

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
    /// Make the lab's certificates for mutual TLS in the tunnel file's [tls] folder: an
    /// authority, the robot's and the remote host's (copy the folder to both hosts; keep
    /// ca.key off them).
    Certs {
        /// The tunnel file (its [tls] folder, the robot's endpoints, the remote host's name).
        #[arg(long, default_value = "deploy/tunnel.toml")]
        config: PathBuf,
    },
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

fn robot(args: &SideArgs, config: &TunnelConfig) -> anyhow::Result<()> {
    let claim = runtime::claim::Claim::take(&args.prefix, ROBOT_TUNNEL)?;
    let mut shell = Shell::visit(claim, ROBOT_TUNNEL, &args.prefix, Beats::Periodic)
        .map_err(StartError::into_exit)?;
    let link = Runtime::new_at(
        &format!("{ROBOT_TUNNEL}-link"),
        &args.prefix,
        ServiceRoot::Link,
    )?;
    let mirror = Mirror::open(&shell.rt, &link, &config.topics)?;
    let commander = Commander::new(&args.prefix, &format!("{ROBOT_TUNNEL}-command"))?;
    let session = zenoh_session(config, true)?;
    let tunnel = open_tunnel(&args.prefix, &session)?;
    let period = Duration::from_millis(args.poll_ms);
    let mut wake = TunnelWake::new(ROBOT_TUNNEL, tunnel, mirror, period, Some(commander));
    shell.say(&info(tunnel::robot_side_words(&args.prefix, config)));
    let mut core = RobotTunnel::new(config, runtime::wall_offset_ns());
    drive(&mut shell, &mut core, &mut wake)?;
    let m = wake.mirror();
    shell.say(&info(format!(
        "stopped: {} messages out, {} lost",
        m.moved(),
        m.lost()
    )));
    Ok(())
}

fn remote(args: &SideArgs, config: &TunnelConfig) -> anyhow::Result<()> {
    let name = format!("{ROBOT_TUNNEL}-remote");
    let claim = runtime::claim::Claim::take(&args.prefix, &name)?;
    let mut shell =
        Shell::visit(claim, &name, &args.prefix, Beats::None).map_err(StartError::into_exit)?;
    let link = Runtime::new_at(&format!("{name}-link"), &args.prefix, ServiceRoot::Link)?;
    let mirror = Mirror::open(&link, &shell.rt, &config.topics)?;
    // the requests' services with their limits before the tunnel makes them with its own
    let _requests = shell.rt.service(REMOTE_REQUESTS)?;
    let _responses = shell.rt.service(REMOTE_RESPONSES)?;
    let session = zenoh_session(config, false)?;
    let tunnel = open_tunnel(&args.prefix, &session)?;
    let period = Duration::from_millis(args.poll_ms);
    let mut wake = TunnelWake::new(&name, tunnel, mirror, period, None);
    shell.say(&info(format!(
        "the remote side `{}` of system `{}`: listening on {}",
        config.remote_name,
        args.prefix,
        config.listen.join(", ")
    )));
    let mut core = LinkWatch::new(&config.remote_name, monotonic_ns());
    drive(&mut shell, &mut core, &mut wake)?;
    Ok(())
}

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    runtime::shell::init_logging();
    let (side, robot_side) = match &args.side {
        Side::Robot(a) => (a, true),
        Side::Remote(a) => (a, false),
        Side::Certs { config } => {
            let config = TunnelConfig::load(config).bad_input()?;
            for f in tunnel::certs::make(&config)? {
                println!("{}", f.display());
            }
            return Ok(std::process::ExitCode::SUCCESS);
        }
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
