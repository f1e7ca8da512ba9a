//! `can-gateway`: owns the 1 kHz cycle ([`cores::gateway::GatewayCore`]). This shell is the
//! 1 kHz path's: it sleeps to the cycle's absolute deadlines, waits for the sensor frames in
//! its inbox on a high-resolution timer, and for the commands on the cycle latch; the core
//! decides what each cycle does.

use std::time::Duration;

use can_bus::{AnyBus, BusChoice, CanTransport};
use can_codec::COMMAND_ID;
use clap::Parser;
use cores::e2e::E2eConfig;
use cores::gateway::{CodecConfig, GatewayConfig, GatewayCore, Phase, Start};
use cores::sim::DriverBoards;
use cores::{Core as _, Exit, Mode, Output};
use exit_status::OrBadInput as _;
use robot_description::Robot;
use runtime::args::{ModeArg, SystemArgs, WakeArg};
use runtime::{CycleLatch, Doorbell, Inbox, PublisherOf, Shell, monotonic_ns, shell};
use shared_types::{
    BUS_STATUS, HEARTBEAT, MUSCLE_COMMANDS, MUSCLE_SENSORS, Message, ProcessKind,
    SUPERVISOR_STATUS, WAKE_GATEWAY, WAKE_MUSCLES, WAKE_PLANNER, WAKE_SIM, system_processes,
};

/// `--start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum StartArg {
    /// Cycle 0 as soon as every process is up.
    Auto,
    /// When the supervisor's status says running (it waits in ready for a start request).
    OnRequest,
}

#[derive(Debug, Parser)]
#[command(
    name = "can-gateway",
    version,
    about = "The CAN gateway: SYNC, sensors to MuscleSensors, commands to the bus"
)]
struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// The CAN bus: `emulated` (over iceoryx2, no kernel CAN needed) or `socketcan:IFACE`
    /// (a kernel CAN FD interface: a real adapter such as can0, or vcan0).
    #[arg(long, default_value = "emulated")]
    bus: BusChoice,
    /// Cycles to run (then exit).
    #[arg(long)]
    cycles: u64,
    /// lockstep: each cycle waits for every input (reproducible whatever the load); realtime:
    /// the wall clock at 1 kHz, sensors until 0.3 ms and commands until 0.8 ms into the
    /// cycle, then the missing-command rule; misses are counted.
    #[arg(long, value_enum, default_value = "lockstep")]
    mode: ModeArg,
    /// A bus silent this long (ms) is a lost link: reported, commanding stopped (lockstep:
    /// the SYNC repeated) until frames come again.
    #[arg(long, default_value_t = 500)]
    bus_silence_ms: u64,
    /// When cycle 0 starts.
    #[arg(long, value_enum, default_value = "auto")]
    start: StartArg,
    /// Real time: the supervision of the bus's sensor cycles over a window (a cycle without
    /// all its sensor frames is an error); beyond `max_errors` an alarm, until the window holds
    /// at most `recover_max_errors` (the deployment's `[supervision] sensors`).
    #[arg(long, default_value_t = E2eConfig::SENSORS)]
    sensor_supervision: E2eConfig,
    /// Real time: the same for the muscle nodes' commands (a cycle with one missing at the
    /// deadline is an error; the deployment's `[supervision] commands`).
    #[arg(long, default_value_t = E2eConfig::COMMANDS)]
    command_supervision: E2eConfig,
    /// How the muscle nodes and the gateway wake each other: futex (the system's cycle latch,
    /// one wake-up for all nodes, one from the last node) or event (iceoryx2 events, a
    /// notification per listener). The muscle nodes must use the same.
    #[arg(long, value_enum, default_value = "futex")]
    wake: WakeArg,
}

const BUS_ENDPOINT: u32 = 1;

/// What the gateway's outputs go to.
struct Io<'a> {
    bus: AnyBus,
    sensors: PublisherOf<shared_types::MuscleSensors>,
    bus_status: PublisherOf<shared_types::BusStatus>,
    latch: &'a CycleLatch,
    futex: bool,
    ring_sim: Doorbell,
    ring_muscles: Doorbell,
    ring_planner: Doorbell,
    /// When the cycle's sensors went out (the latency runs from there to the command frame).
    published_ns: u64,
    /// How late the gateway woke for the cycle's deadline.
    tick_late_ns: u64,
    /// The cycles' times, for recorders (published when full, after the command frame).
    times: shared_types::CycleTimes,
    times_out: PublisherOf<shared_types::CycleTimes>,
}

impl Io<'_> {
    /// The cycle's command frame went out: its latency.
    fn command_sent(&mut self, core: &GatewayCore, shell: &mut Shell) {
        let latency_ns = monotonic_ns().saturating_sub(self.published_ns);
        let complete = core.commands_were_complete();
        if complete {
            shell.beacon.record_latency(latency_ns);
        }
        let full = self.times.push(shared_types::CycleTime {
            // the cycle the frame finished (the core is at the next one)
            cycle: core.status().cycle,
            tick_late_ns: self.tick_late_ns,
            latency_ns,
            complete,
        });
        if full {
            self.publish_times();
        }
    }

    /// The cycle times so far (a batch that cannot go out is lost: its number shows it).
    fn publish_times(&mut self) {
        if self.times.count > 0 {
            let _ = self.times_out.send_copy(self.times);
            self.times.next();
        }
    }

    /// Carries out what the core says, in order; its end, if it says so.
    fn carry_out(
        &mut self,
        core: &mut GatewayCore,
        shell: &mut Shell,
    ) -> anyhow::Result<Option<Exit>> {
        while let Some(o) = core.poll_output() {
            match o {
                Output::Send(f) => {
                    if let Err(e) = self.bus.send(&f) {
                        core.handle_send_error(&f, &e.to_string(), monotonic_ns());
                        continue;
                    }
                    if f.id == COMMAND_ID {
                        self.command_sent(core, shell);
                    }
                    self.ring_sim.ring();
                }
                Output::Publish(Message::MuscleSensors(s)) => {
                    if self.futex {
                        self.latch.open_commands(s.cycle);
                    }
                    self.sensors.send_copy(*s)?;
                    self.published_ns = monotonic_ns();
                    if self.futex {
                        self.latch.ring_muscles();
                    } else {
                        self.ring_muscles.ring();
                    }
                    // the observer needs the planner's reference of the cycle too: the
                    // planner rings it (a ring from here would only wake it early)
                    self.ring_planner.ring();
                }
                Output::Publish(Message::BusStatus(mut b)) => {
                    let t = self.bus.stats();
                    b.foreign = t.foreign;
                    b.kernel_drops = t.kernel_drops;
                    self.bus_status.send_copy(b)?;
                }
                Output::Log(l) => shell.say(&l),
                Output::Exit(e) => return Ok(Some(e)),
                _ => {}
            }
        }
        Ok(None)
    }
}

/// A lockstep wait with nothing to time: how long before looking again.
const LOCKSTEP_WAIT: Duration = Duration::from_millis(1);

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    let robot = Robot::from_file(&args.system.robot).bad_input()?;
    let mode: Mode = args.mode.into();
    let m = robot.muscle_count();
    let (_, bus_load) = can_codec::bus_load(
        m,
        robot.elbow.is_some(),
        can_codec::BusRates {
            arbitration_bps: 1e6,
            data_bps: 5e6,
        },
        robot.driver.cycle_s,
    );
    let mut config = GatewayConfig::new(
        CodecConfig {
            muscle_count: m,
            has_elbow: robot.elbow.is_some(),
            encoder_step_rad: DriverBoards::encoder_step_of(&robot),
            hold_cycles: 3,
        },
        mode,
        args.cycles,
        robot.driver.cycle_ns(),
        system_processes(m)
            .filter(|p| p.kind != ProcessKind::Gateway)
            .collect(),
    );
    config.start = match args.start {
        StartArg::Auto => Start::Auto,
        StartArg::OnRequest => Start::OnRequest,
    };
    config.bus_silence_ns = args.bus_silence_ms * 1_000_000;
    config.sensor_stream = args.sensor_supervision;
    config.command_stream = args.command_supervision;
    config.bus_load_percent = 100.0 * bus_load;
    config.supervision = shell::supervision().bad_input()?;
    let mut shell = Shell::start("can-gateway", &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let mut core = GatewayCore::new(config, monotonic_ns());
    let futex = args.wake == WakeArg::Futex;
    let wake = Inbox::open(&shell.rt, WAKE_GATEWAY)?;
    let latch = CycleLatch::for_process(
        &args.system.prefix,
        runtime::shell::supervision().bad_input()?.is_some(),
    )?;
    let ring_sim = Doorbell::open(&shell.rt, WAKE_SIM)?;
    let ring_muscles = Doorbell::open(&shell.rt, WAKE_MUSCLES)?;
    let ring_planner = Doorbell::open(&shell.rt, WAKE_PLANNER)?;
    // a muscle's command is taken only from its node: who sent it is the transport's record
    let mut commands = shell.rt.subscriber_with_senders(MUSCLE_COMMANDS)?;
    let mut io = Io {
        bus: AnyBus::open(&args.bus, &shell.rt, BUS_ENDPOINT)?,
        sensors: shell.rt.publisher(MUSCLE_SENSORS)?,
        bus_status: shell.rt.publisher(BUS_STATUS)?,
        latch: &latch,
        futex,
        ring_sim,
        ring_muscles,
        ring_planner,
        published_ns: 0,
        tick_late_ns: 0,
        times: shared_types::CycleTimes::new(std::process::id()),
        times_out: shell.rt.publisher(shared_types::CYCLE_TIMES)?,
    };
    let mut beats = Some(shell.rt.subscriber(HEARTBEAT)?);
    // a status is the supervisor's only if its process published it: the transport's record
    let mut supervisor = Some(shell.rt.subscriber_with_senders(SUPERVISOR_STATUS)?);
    // lockstep: a recorder's progress (the cycles do not run ahead of the recording)
    let recorder = if cores::Core::takes(&core, shared_types::Topic::RecorderProgress) {
        Some(shell.rt.subscriber(shared_types::RECORDER_PROGRESS)?)
    } else {
        None
    };
    // the supervisor's statuses are looked for only when it has published one (the latch
    // counts them): no receive on the 1 kHz path that finds nothing
    let mut statuses = latch.status_generation().wrapping_sub(1);
    let exit = loop {
        if !shell.keep_running() {
            break core.handle_terminate();
        }
        // wait for what the phase waits for
        let now = monotonic_ns();
        let due = core.poll_timeout();
        let left = |cap: Duration| {
            due.map_or(cap, |t| {
                Duration::from_nanos(t.saturating_sub(now)).min(cap)
            })
        };
        match core.phase() {
            Phase::Gathering | Phase::WaitingForStart => {
                std::thread::sleep(Duration::from_millis(2));
            }
            Phase::WaitingForRecorder { .. } => {
                std::thread::sleep(left(Duration::from_micros(200)));
            }
            Phase::Idle { at } | Phase::RetryCommand { at } => {
                runtime::sleep_until(at);
                if mode == Mode::Realtime && matches!(core.phase(), Phase::Idle { .. }) {
                    io.tick_late_ns = monotonic_ns().saturating_sub(at);
                    shell.beacon.record_jitter(io.tick_late_ns);
                }
            }
            // to the deadline on a high-resolution timer (the socket's timeout would end it
            // milliseconds late), idle on the socket's
            Phase::Sensors { .. } => match mode {
                Mode::Realtime => {
                    wake.wait_precise(left(Duration::MAX));
                }
                Mode::Lockstep => {
                    wake.wait(left(LOCKSTEP_WAIT));
                }
            },
            Phase::Commands { .. } => {
                let k = core.cycle();
                let cap = if mode == Mode::Realtime {
                    Duration::MAX
                } else {
                    LOCKSTEP_WAIT
                };
                if !futex {
                    wake.wait_precise(left(cap));
                } else if latch.commands_in(k, m) {
                    // every node has said so, yet a command is missing (a restarted node's
                    // that its subscriber did not see): look again shortly rather than spin
                    std::thread::sleep(left(cap).min(Duration::from_micros(50)));
                } else {
                    let _ = latch.wait_commands(k, m, left(cap));
                }
            }
            Phase::Done => break Exit::Done,
        }
        // hand the core what came
        let now = monotonic_ns();
        if shell.supervisor_died() {
            cores::Core::handle_supervisor_gone(&mut core, now);
        }
        if let Some(b) = &beats {
            while let Some(h) = b.receive()? {
                core.handle_heartbeat(&h, now);
            }
        }
        if let Some(r) = &recorder {
            while let Some(p) = r.receive()? {
                core.handle_recorder_progress(&p, now);
            }
        }
        let published = latch.status_generation();
        if let Some(s) = &mut supervisor
            && published != statuses
        {
            statuses = published;
            while let Some((st, sender)) = s.receive()? {
                core.handle_supervisor_status_from(&st, sender, now);
            }
        }
        if !cores::Core::takes(&core, shared_types::Topic::Heartbeat) {
            beats = None;
        }
        if !cores::Core::takes(&core, shared_types::Topic::SupervisorStatus) {
            supervisor = None;
        }
        match core.phase() {
            Phase::Sensors { .. } => loop {
                match io.bus.receive() {
                    Ok(Some(f)) => core.handle_frame(&f, now),
                    Ok(None) => break,
                    Err(e) => {
                        core.handle_receive_error(&e.to_string(), now);
                        break;
                    }
                }
            },
            Phase::Commands { .. } => {
                // with the latch, the commands are received when it says they are all in (or
                // at the deadline), and only until they are complete: no receive that finds
                // nothing
                let k = core.cycle();
                let at_deadline = due.is_some_and(|t| now >= t);
                if !futex || at_deadline || latch.commands_in(k, m) {
                    while matches!(core.phase(), Phase::Commands { .. }) {
                        let Some((c, sender)) = commands.receive()? else {
                            break;
                        };
                        core.handle_command_from(&c, sender, now);
                    }
                }
            }
            _ => {}
        }
        // what the inputs caused first (a failed send is told before the timer moves on)
        if let Some(e) = io.carry_out(&mut core, &mut shell)? {
            break e;
        }
        if core.poll_timeout().is_some_and(|t| now >= t) {
            core.handle_timeout(now);
            if let Some(e) = io.carry_out(&mut core, &mut shell)? {
                break e;
            }
        }
        shell.beacon.tick(&core.status());
    };
    if mode == Mode::Realtime {
        let us = |ns: u64| ns as f64 / 1e3;
        let (latency, jitter) = (shell.beacon.latency(), shell.beacon.jitter());
        shell.print(&format!(
            "gateway (realtime): cycle latency sensors -> last command p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; tick jitter p50 {:.0} us, p99 {:.0} us, max {:.0} us; {} deadlines skipped, {} cycles with late sensors",
            us(latency.quantile_ns(0.5)),
            us(latency.quantile_ns(0.99)),
            us(latency.quantile_ns(0.999)),
            us(latency.max_ns()),
            us(jitter.quantile_ns(0.5)),
            us(jitter.quantile_ns(0.99)),
            us(jitter.max_ns()),
            core.status().deadline_misses,
            core.late_sensors()
        ));
    }
    io.publish_times();
    // the last command frame must reach the sim before the system is stopped
    std::thread::sleep(Duration::from_millis(50));
    let summary = core.summary(io.bus.stats().into());
    shell.finish(&core.status(), &summary);
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit("can-gateway", run())
}
