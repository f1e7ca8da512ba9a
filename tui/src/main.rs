//! `anthrob-tui`: the terminal dashboard. Attaches to the system of `--prefix` over iceoryx2
//! when its nodes appear, releases its ports when they are gone (so a supervisor starting
//! under that prefix finds no foreign node), and redraws at a steady rate.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use crossterm::event::{self, Event, KeyEventKind};
use exit_status::OrBadInput as _;
use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use runtime::{Runtime, monotonic_ns};
use shared_types::{
    BusStatus, ControlRequest, ControlResponse, Heartbeat, JointState, LinkState, LinkStatus,
    MuscleCommand, MuscleReferences, MuscleSensors, Reference, RemoteRequest, RemoteResponse,
    SupervisorEvent, SupervisorStatus, TopicOf,
};
use tui::model::SelfStats;
use tui::{Action, Model, Msg, MuscleInfo};

#[derive(Debug, Parser)]
#[command(
    name = "anthrob-tui",
    version,
    about = "The terminal dashboard: processes, control, muscles, bus, supervisor"
)]
struct Args {
    /// The system's iceoryx2 prefix (as given to the supervisor).
    #[arg(long, default_value_t = runtime::user::default_prefix(), value_parser = runtime::args::prefix)]
    prefix: String,
    /// The robot description, for muscle names and limits.
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Redraws per second.
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// On exit, write the dashboard's own figures (frames, seconds, CPU seconds) here.
    #[arg(long)]
    stats: Option<PathBuf>,
}

type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// A request on its way through the tunnel: sent again every 200 ms until its answer (the
/// robot's tunnel answers a repeated one once), given up after 2 s.
struct RemotePending {
    request: RemoteRequest,
    requests: iceoryx2::port::publisher::Publisher<ipc::Service, RemoteRequest, ()>,
    responses: Sub<RemoteResponse>,
    next_send: Instant,
    until: Instant,
}
type ControlClient = Client<ipc::Service, ControlRequest, (), ControlResponse, ()>;
type ControlPending = PendingResponse<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// The dashboard's ports on a running system (fields drop in order: ports before the node).
struct Ports {
    pending: Option<ControlPending>,
    client: Option<ControlClient>,
    beats: Sub<Heartbeat>,
    sensors: Sub<MuscleSensors>,
    commands: Sub<MuscleCommand>,
    references: Sub<MuscleReferences>,
    reference: Sub<Reference>,
    estimate: Sub<JointState>,
    status: Sub<SupervisorStatus>,
    events: Sub<SupervisorEvent>,
    bus: Sub<BusStatus>,
    link: Sub<LinkStatus>,
    /// A request through this host's tunnel to the robot's supervisor (a remote host).
    remote: Option<RemotePending>,
    rt: Runtime,
    /// When something last arrived.
    last_rx: Instant,
}

fn sub<T: core::fmt::Debug + Copy + ZeroCopySend + 'static>(
    rt: &Runtime,
    topic: TopicOf<T>,
) -> anyhow::Result<Sub<T>> {
    rt.subscriber(topic)
        .with_context(|| format!("subscribing to `{}`", topic.spec().name))
}

impl Ports {
    fn open(prefix: &str) -> anyhow::Result<Self> {
        let rt = Runtime::new(&format!("tui-{}", std::process::id()), prefix)?;
        Ok(Self {
            pending: None,
            client: None,
            beats: sub(&rt, shared_types::HEARTBEAT)?,
            sensors: sub(&rt, shared_types::MUSCLE_SENSORS)?,
            commands: sub(&rt, shared_types::MUSCLE_COMMANDS)?,
            references: sub(&rt, shared_types::MUSCLE_REFERENCES)?,
            reference: sub(&rt, shared_types::REFERENCE)?,
            estimate: sub(&rt, shared_types::JOINT_STATE)?,
            status: sub(&rt, shared_types::SUPERVISOR_STATUS)?,
            events: sub(&rt, shared_types::SUPERVISOR_EVENTS)?,
            bus: sub(&rt, shared_types::BUS_STATUS)?,
            link: sub(&rt, shared_types::LINK_STATUS)?,
            remote: None,
            rt,
            last_rx: Instant::now(),
        })
    }

    /// Everything waiting, into the model (sensors: only the newest matters).
    fn drain(&mut self, model: &mut Model, now: u64) -> usize {
        fn each<T: core::fmt::Debug + Copy + ZeroCopySend>(
            s: &Sub<T>,
            mut f: impl FnMut(T),
        ) -> usize {
            let mut n = 0;
            // a receive error (a publisher gone mid-way) ends this round; the next one retries
            while let Ok(Some(sample)) = s.receive() {
                f(*sample);
                n += 1;
            }
            n
        }
        let mut n = each(&self.beats, |b| model.apply(Msg::Heartbeat(b), now));
        let mut newest = None;
        n += each(&self.sensors, |s| newest = Some(s));
        if let Some(s) = newest {
            model.apply(Msg::Sensors(s), now);
        }
        n += each(&self.commands, |c| model.apply(Msg::Command(c), now));
        n += each(&self.references, |r| model.apply(Msg::References(r), now));
        n += each(&self.reference, |r| model.apply(Msg::Reference(r), now));
        n += each(&self.estimate, |e| model.apply(Msg::Estimate(e), now));
        n += each(&self.status, |s| model.apply(Msg::Status(s), now));
        n += each(&self.events, |e| model.apply(Msg::Event(e), now));
        n += each(&self.bus, |b| model.apply(Msg::Bus(b), now));
        n += each(&self.link, |l| model.apply(Msg::Link(l), now));
        if let Some(r) = &mut self.remote {
            let mut answer = None;
            while let Ok(Some(a)) = r.responses.receive() {
                if a.id == r.request.id && a.host == r.request.host {
                    answer = Some(a.control_response());
                }
            }
            if let Some(a) = answer {
                model.apply(Msg::Response(a), now);
                self.remote = None;
            } else if Instant::now() >= r.until {
                model.apply(Msg::CommandFailed("the robot's tunnel did not answer"), now);
                self.remote = None;
            } else if Instant::now() >= r.next_send {
                let _ = r.requests.send_copy(r.request);
                r.next_send += Duration::from_millis(200);
            }
        }
        if let Some(p) = &self.pending {
            match p.receive() {
                Ok(Some(r)) => {
                    model.apply(Msg::Response(*r.payload()), now);
                    self.pending = None;
                }
                Ok(None) => {}
                Err(_) => {
                    model.apply(Msg::CommandFailed("the answer could not be read"), now);
                    self.pending = None;
                }
            }
        }
        if n > 0 {
            self.last_rx = Instant::now();
        }
        n
    }

    /// The request through this host's tunnel (no supervisor here; a link to one up).
    fn send_through_tunnel(
        &mut self,
        request: ControlRequest,
        link: Option<&LinkStatus>,
    ) -> Result<(), &'static str> {
        let Some(link) = link else {
            return Err("no supervisor serves commands on this system");
        };
        if link.state() != Ok(LinkState::Up) {
            return Err("the link to the robot is lost: the request cannot reach it");
        }
        let remote = RemoteRequest {
            id: runtime::unix_ns(),
            host: link.host,
            command: request.command,
            controller: request.controller,
        };
        let requests = self
            .rt
            .publisher(shared_types::REMOTE_REQUESTS)
            .map_err(|_| "cannot open the tunnel's requests")?;
        let responses = self
            .rt
            .subscriber(shared_types::REMOTE_RESPONSES)
            .map_err(|_| "cannot open the tunnel's answers")?;
        requests
            .send_copy(remote)
            .map_err(|_| "the request could not be sent")?;
        let now = Instant::now();
        self.remote = Some(RemotePending {
            request: remote,
            requests,
            responses,
            next_send: now + Duration::from_millis(200),
            until: now + Duration::from_secs(2),
        });
        Ok(())
    }

    fn send(
        &mut self,
        request: ControlRequest,
        link: Option<&LinkStatus>,
    ) -> Result<(), &'static str> {
        if self.client.is_none() {
            self.client = Some(
                self.rt
                    .client(shared_types::SUPERVISOR_CONTROL)
                    .map_err(|_| "cannot open the supervisor_control service")?,
            );
        }
        let client = self.client.as_ref().ok_or("no client")?;
        let pending = client
            .send_copy(request)
            .map_err(|_| "the request could not be sent")?;
        if pending.number_of_server_connections() == 0 {
            return self.send_through_tunnel(request, link);
        }
        self.pending = Some(pending);
        Ok(())
    }
}

/// Whether a node of the system (not a dashboard) is alive under `prefix`.
fn system_present(config: &Config) -> bool {
    let mut present = false;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| !d.name().to_string().starts_with("tui-"))
        {
            present = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    present
}

/// Whether process `pid` exists and is not a zombie (a killed child its parent has not reaped
/// yet is dead all the same).
fn process_exists(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        // "pid (comm) S ...": the state follows the last ')'
        stat.rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X")
    })
}

fn cpu_seconds() -> f64 {
    use nix::sys::resource::{UsageWho, getrusage};
    getrusage(UsageWho::RUSAGE_SELF).map_or(0.0, |u| {
        let t = |v: nix::sys::time::TimeVal| v.tv_sec() as f64 + v.tv_usec() as f64 / 1e6;
        t(u.user_time()) + t(u.system_time())
    })
}

fn muscles(robot: Option<&PathBuf>) -> anyhow::Result<Vec<MuscleInfo>> {
    let Some(path) = robot else {
        return Ok(Vec::new());
    };
    let robot = robot_description::Robot::from_file(path)
        .with_context(|| format!("robot description {}", path.display()))
        .bad_input()?;
    Ok(robot
        .muscles
        .iter()
        .map(|m| MuscleInfo {
            name: m.name.clone(),
            force_min_n: m.force_min_n,
            force_max_n: m.force_max_n,
            supply_voltage_v: m.motor.supply_voltage_v,
        })
        .collect())
}

fn main() -> std::process::ExitCode {
    exit_status::exit(
        "anthrob-tui",
        dashboard().map(|()| std::process::ExitCode::SUCCESS),
    )
}

fn dashboard() -> anyhow::Result<()> {
    let args: Args = exit_status::parse();
    if !(args.fps.is_finite() && (1.0..=60.0).contains(&args.fps)) {
        exit_status::bail_input!("--fps {}: between 1 and 60", args.fps);
    }
    let config = runtime::system_config(&args.prefix)?;
    let mut model = Model::new(&args.prefix, muscles(args.robot.as_ref())?);
    let mut terminal = ratatui::init();
    let result = run(&args, &config, &mut model, &mut terminal);
    ratatui::restore();
    let (frames, seconds, cpu) = result?;
    let summary = format!(
        "frames {frames} seconds {seconds:.3} cpu_seconds {cpu:.3} redraw_hz {:.2} cpu_percent {:.2}\n",
        frames as f64 / seconds.max(1e-9),
        100.0 * cpu / seconds.max(1e-9)
    );
    if let Some(path) = &args.stats {
        std::fs::write(path, &summary).with_context(|| path.display().to_string())?;
    }
    eprint!("anthrob-tui: {summary}");
    Ok(())
}

/// The loop: ports, keys, redraws. Returns frames drawn, seconds, CPU seconds.
fn run(
    args: &Args,
    config: &Config,
    model: &mut Model,
    terminal: &mut ratatui::DefaultTerminal,
) -> anyhow::Result<(u64, f64, f64)> {
    let period = Duration::from_secs_f64(1.0 / args.fps);
    let started = Instant::now();
    let cpu_at_start = cpu_seconds();
    let mut ports: Option<Ports> = None;
    let mut next_draw = Instant::now();
    let mut last_presence: Option<Instant> = None;
    let mut last_pids = Instant::now();
    let mut frames = 0u64;
    // the figures shown in the footer, over the last second
    let mut window = (Instant::now(), cpu_seconds(), 0u64);
    loop {
        if last_presence.is_none_or(|t| t.elapsed() >= Duration::from_millis(100)) {
            last_presence = Some(Instant::now());
            let present = system_present(config);
            match (&ports, present) {
                (None, true) => {
                    // a node error (the system half up) is retried on the next check
                    if let Ok(p) = Ports::open(&args.prefix) {
                        ports = Some(p);
                        model.apply(Msg::Attached, monotonic_ns());
                    }
                }
                (Some(_), false) => {
                    ports = None;
                    model.apply(Msg::Detached, monotonic_ns());
                    runtime::remove_management_file_if_alone(&args.prefix);
                }
                (Some(p), true) if p.last_rx.elapsed() > Duration::from_secs(2) => {
                    // nothing for 2 s from a system that is there: open the ports anew (its
                    // services may have been re-created under them)
                    ports = None;
                    if let Ok(p) = Ports::open(&args.prefix) {
                        ports = Some(p);
                    }
                }
                _ => {}
            }
        }
        if let Some(p) = &mut ports {
            p.drain(model, monotonic_ns());
        }
        if last_pids.elapsed() >= Duration::from_millis(500) {
            last_pids = Instant::now();
            let gone: Vec<u32> = model.pids().filter(|pid| !process_exists(*pid)).collect();
            for pid in gone {
                model.apply(Msg::PidGone(pid), monotonic_ns());
            }
        }
        model.tick(monotonic_ns());
        if Instant::now() >= next_draw {
            let dt = window.0.elapsed().as_secs_f64();
            if dt >= 1.0 {
                let cpu = cpu_seconds();
                model.self_stats = SelfStats {
                    redraw_hz: (frames - window.2) as f64 / dt,
                    cpu_percent: 100.0 * (cpu - window.1) / dt,
                };
                window = (Instant::now(), cpu, frames);
            }
            terminal.draw(|f| tui::render(model, f))?;
            frames += 1;
            next_draw += period;
            if next_draw < Instant::now() {
                next_draw = Instant::now() + period;
            }
        }
        let timeout = next_draw
            .saturating_duration_since(Instant::now())
            .min(Duration::from_millis(10));
        if event::poll(timeout)? {
            match event::read()? {
                Event::Key(k) if k.kind == KeyEventKind::Press => match model.key(k) {
                    Some(Action::Quit) => break,
                    Some(Action::Send(request)) => {
                        let sent = ports.as_mut().map_or(Err("no system attached"), |p| {
                            p.send(request, model.link_status())
                        });
                        if let Err(why) = sent {
                            model.apply(Msg::CommandFailed(why), monotonic_ns());
                        }
                    }
                    None => {}
                },
                Event::Resize(..) => next_draw = Instant::now(),
                _ => {}
            }
            // a key shows at once
            next_draw = next_draw.min(Instant::now() + Duration::from_millis(5));
        }
    }
    drop(ports);
    Ok((
        frames,
        started.elapsed().as_secs_f64(),
        cpu_seconds() - cpu_at_start,
    ))
}
