//! The gateway process's command line, how its core is built from it ([`build`]), and how it
//! is woken ([`GatewayWake`]): the process (`main.rs`) and a replay (`anthrob replay`) build
//! the same core from the same arguments. Its loop is the 1 kHz path's: it sleeps to the
//! cycle's absolute deadlines, waits for the sensor frames in its inbox on a high-resolution
//! timer, and for the commands on the cycle latch; the core decides what each cycle does.

use std::time::Duration;

use can_bus::BusChoice;
use clap::Parser;
use cores::e2e::E2eConfig;
use cores::gateway::{CodecConfig, GatewayConfig, GatewayCore, Phase, Start};
use cores::journal::Started;
use cores::{Core as _, MS, Mode, Nanos};
use robot_description::{LoadError, Robot};
use runtime::args::{ModeArg, SystemArgs, WakeArg};
use runtime::driver::{FRAMES_PER_WAKE, Wake};
use runtime::{CycleLatch, Doorbell, Inbox, LoopStats, Runtime, RuntimeError, monotonic_ns};
use shared_types::{
    Message, ProcessKind, Topic, WAKE_GATEWAY, WAKE_MUSCLES, WAKE_PLANNER, WAKE_SIM,
    system_processes,
};

/// The gateway's name among the processes.
pub const NAME: &str = "can-gateway";

/// Endpoint number of the gateway on the emulated bus.
pub const BUS_ENDPOINT: u32 = 1;

/// How long the process keeps its bus after its core ended: its last command frame is read
/// by the drivers before the system is stopped. The shell waits it after the run's last
/// words (a linger while the core still ran would let a heartbeat with the run's end go out
/// before them, and the supervisor say the run done first).
pub const END_LINGER: Duration = Duration::from_millis(50);

/// `--start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StartArg {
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
pub struct Args {
    #[command(flatten)]
    pub system: SystemArgs,
    /// The CAN bus: `emulated` (over iceoryx2, no kernel CAN needed) or `socketcan:IFACE`
    /// (a kernel CAN FD interface: a real adapter such as can0, or vcan0).
    #[arg(long, default_value = "emulated")]
    pub bus: BusChoice,
    /// Cycles to run (then exit).
    #[arg(long)]
    pub cycles: u64,
    /// lockstep: each cycle waits for every input (reproducible whatever the load); realtime:
    /// the wall clock at 1 kHz, sensors until 0.3 ms and commands until 0.8 ms into the
    /// cycle, then the missing-command rule; misses are counted.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: ModeArg,
    /// A bus silent this long (ms) is a lost link: reported, commanding stopped (lockstep:
    /// the SYNC repeated) until frames come again.
    #[arg(long, default_value_t = cores::gateway::BUS_SILENCE_MS)]
    pub bus_silence_ms: u64,
    /// When cycle 0 starts.
    #[arg(long, value_enum, default_value = "auto")]
    pub start: StartArg,
    /// Real time: the supervision of the bus's sensor cycles over a window (a cycle without
    /// all its sensor frames is an error); beyond `max_errors` an alarm, until the window holds
    /// at most `recover_max_errors` (the deployment's `[supervision] sensors`).
    #[arg(long, default_value_t = E2eConfig::SENSORS)]
    pub sensor_supervision: E2eConfig,
    /// Real time: the same for the muscle nodes' commands (a cycle with one missing at the
    /// deadline is an error; the deployment's `[supervision] commands`).
    #[arg(long, default_value_t = E2eConfig::COMMANDS)]
    pub command_supervision: E2eConfig,
    /// How the muscle nodes and the gateway wake each other: futex (the system's cycle latch,
    /// one wake-up for all nodes, one from the last node) or event (iceoryx2 events, a
    /// notification per listener). The muscle nodes must use the same.
    #[arg(long, value_enum, default_value = "futex")]
    pub wake: WakeArg,
    #[command(flatten)]
    pub key: runtime::args::BusKeyArgs,
}

/// Why the gateway's core cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(transparent)]
    File(#[from] LoadError),
    #[error(transparent)]
    BusKey(#[from] runtime::bus_key::BusKeyFileError),
}

/// The core of these arguments, started as `started` says (its pid, its start, its
/// supervision).
///
/// # Errors
/// The robot file or the bus key cannot be read.
pub fn build(args: &Args, started: &Started) -> Result<GatewayCore, BuildError> {
    let robot = Robot::from_file(&args.system.robot)?;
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
    let mut codec = CodecConfig::of(&robot);
    codec.bus_secret = args.key.secret()?;
    let mut config = GatewayConfig::new(
        codec,
        args.mode.into(),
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
    config.bus_silence_ns = args.bus_silence_ms.saturating_mul(MS);
    config.sensor_stream = args.sensor_supervision;
    config.command_stream = args.command_supervision;
    config.bus_load_percent = 100.0 * bus_load;
    config.supervision = started.supervision;
    config.pid = started.pid;
    Ok(GatewayCore::new(config, started.time_ns))
}

/// A wait of a phase with nothing precise to time: how long it sleeps before looking again.
const IDLE: Duration = Duration::from_millis(1);
/// While it waits for a recorder: how often it looks.
const RECORDER_POLL_NS: Nanos = 200_000;
/// Every node has said its command is in, yet one is missing (a restarted node's that its
/// subscriber did not see): how long before looking again, rather than spin.
const MISSING_COMMAND_POLL: Duration = Duration::from_micros(50);

/// The gateway's wake: what it waits on follows its core's phase (the deadline's sleep, the
/// sensor frames' inbox, the commands' latch), and whom it rings follows what it sent.
pub struct GatewayWake {
    inbox: Inbox,
    /// The cycle latch: the nodes' commands and the supervisor's statuses are counted there.
    latch: CycleLatch,
    /// Whether the nodes are woken by the latch (else by iceoryx2's events).
    futex: bool,
    sim: Doorbell,
    muscles: Doorbell,
    planner: Doorbell,
    /// The supervisor's statuses seen (none yet: the first wake-up looks).
    statuses: u32,
    realtime: bool,
}

impl core::fmt::Debug for GatewayWake {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("GatewayWake")
            .field("futex", &self.futex)
            .field("realtime", &self.realtime)
            .finish_non_exhaustive()
    }
}

impl GatewayWake {
    /// The wake of the gateway of `args`, on `latch`.
    ///
    /// # Errors
    /// An event service cannot be opened.
    pub fn open(rt: &Runtime, latch: CycleLatch, args: &Args) -> Result<Self, RuntimeError> {
        Ok(Self {
            inbox: Inbox::open(rt, WAKE_GATEWAY)?,
            statuses: latch.status_generation().wrapping_sub(1),
            latch,
            futex: args.wake == WakeArg::Futex,
            sim: Doorbell::open(rt, WAKE_SIM)?,
            muscles: Doorbell::open(rt, WAKE_MUSCLES)?,
            planner: Doorbell::open(rt, WAKE_PLANNER)?,
            realtime: Mode::from(args.mode) == Mode::Realtime,
        })
    }
}

fn left(until: Nanos) -> Duration {
    Duration::from_nanos(until.saturating_sub(monotonic_ns()))
}

impl Wake<GatewayCore> for GatewayWake {
    fn idle(&self) -> Duration {
        IDLE
    }

    fn wait(&mut self, core: &GatewayCore, until: Nanos, _deadline: bool) {
        match core.phase() {
            Phase::Gathering
            | Phase::WaitingForStart
            | Phase::Idle { .. }
            | Phase::RetryCommand { .. }
            | Phase::Done => runtime::sleep_until(until),
            Phase::WaitingForRecorder { .. } => {
                runtime::sleep_until(until.min(monotonic_ns() + RECORDER_POLL_NS));
            }
            // to the deadline on a high-resolution timer (the socket's timeout would end it
            // milliseconds late), idle on the socket's
            Phase::Sensors { .. } => {
                self.inbox.wait_until(until, self.realtime);
            }
            Phase::Commands { .. } => {
                let (k, m) = (core.cycle(), core.config().codec.muscle_count);
                if !self.futex {
                    self.inbox.wait_precise(left(until));
                } else if self.latch.commands_in(k, m) {
                    std::thread::sleep(left(until).min(MISSING_COMMAND_POLL));
                } else {
                    let _ = self.latch.wait_commands(k, m, left(until));
                }
            }
        }
    }

    /// The commands only while it collects them, and with the latch only once it says they
    /// are all in (or at the deadline), only as many as are missing: no receive that finds
    /// nothing. The supervisor's statuses only when it has published one (the latch counts
    /// them).
    fn budget(&mut self, core: &GatewayCore, topic: Topic) -> u32 {
        match topic {
            Topic::MuscleCommands => {
                if !matches!(core.phase(), Phase::Commands { .. }) {
                    return 0;
                }
                let (k, m) = (core.cycle(), core.config().codec.muscle_count);
                let at_deadline = || core.poll_timeout().is_some_and(|t| monotonic_ns() >= t);
                if !self.futex || self.latch.commands_in(k, m) || at_deadline() {
                    u32::try_from(core.codec().commands_missing()).unwrap_or(u32::MAX)
                } else {
                    0
                }
            }
            Topic::SupervisorStatus => self.latch.statuses_to_take(&mut self.statuses),
            _ => u32::MAX,
        }
    }

    /// The bus only while the cycle's sensor frames are collected.
    fn frame_budget(&mut self, core: &GatewayCore) -> usize {
        if matches!(core.phase(), Phase::Sensors { .. }) {
            FRAMES_PER_WAKE
        } else {
            0
        }
    }

    /// The latch takes the cycle's commands before the nodes can see its sensors.
    fn before_publish(&mut self, message: &Message) {
        if let Message::MuscleSensors(s) = message
            && self.futex
        {
            self.latch.open_commands(s.cycle);
        }
    }

    fn published(&mut self, message: &Message) {
        if let Message::MuscleSensors(_) = message {
            if self.futex {
                self.latch.ring_muscles();
            } else {
                self.muscles.ring();
            }
            // the observer needs the planner's reference of the cycle too: the planner rings
            // it (a ring from here would only wake it early)
            self.planner.ring();
        }
    }

    fn sent_frames(&mut self) {
        self.sim.ring();
    }
}

/// The line a real-time run ends with: the cycle's latency, the tick's jitter, the misses.
#[must_use]
pub fn realtime_summary(core: &GatewayCore, latency: &LoopStats, jitter: &LoopStats) -> String {
    let us = |ns: u64| ns as f64 / 1e3;
    format!(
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
    )
}
