//! The simulated host and robot: every process's core on one simulated clock, the shared
//! memory's topics with their buffers, the CAN wire, the supervisor's children, and the faults.
//!
//! Time advances from event to event (a process woken by an input or its timer, a process
//! started, a fault). A process runs its core atomically at its wake-up, one turn of the
//! processes' driver (`driven`: its messages topic by topic, its polled inputs only while it
//! wants them, its outputs when its computation ends); what it publishes
//! arrives at each subscriber a few microseconds later (the latencies drawn from the seed),
//! into a buffer of the topic's depth that drops its oldest sample when full (safe overflow);
//! a frame takes its time on the wire. The supervisor's core starts, signals and reaps the
//! processes as the real one does; a process it starts gets a fresh core.
//!
//! Here: the world, its scheduler and its processes' runs; `transport` (the topics and the
//! wire), `supervisor` (the supervisor's core and its children), `faults` (the scenario's
//! injections), `checks` (the invariants, every millisecond).

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::rc::Rc;

use can_codec::{COMMAND_ID, Frame, SYNC_ID};
use cores::controller::{ControllerConfig, ControllerCore};
use cores::driver::{Driver, Next};
use cores::gateway::{CodecConfig, GatewayConfig, GatewayCore};
use cores::muscle_node::{MuscleNodeConfig, MuscleNodeCore, REFERENCE_TIMEOUT_MS};
use cores::observer::{MOCAP_TIMEOUT_MS, ObserverConfig, ObserverCore};
use cores::planner::PlannerCore;
use cores::sim::{SimConfig, SimCore};
use cores::supervisor::{ExitStatus, SupervisorConfig, SupervisorCore};
use cores::{Core, Exit, Heartbeats, MS, Mode, Nanos, Sender};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use shared_types::{
    Alarm, Command, ControlRequest, ControllerKind, FaultKind, FaultRequest, Message, ProcessKind,
    ProcessName, SafetyState, Topic,
};

use crate::schedule::{Fault, Injection, Scenario, SensorFault, TopicFault, WireFault};
use crate::{Blueprint, Options, Outcome, Violation};

mod checks;
mod driven;
mod faults;
mod supervisor;
mod transport;

/// The bounds the checks hold the system to.
pub mod bounds {
    use cores::{MS, Nanos};

    /// Within this of an alarm the system is safe-stopped or faulted and every muscle at its
    /// pretension or its driver at 0 V.
    pub const ALARM_TO_SAFE_NS: Nanos = 100 * MS;
    /// Nothing commands the arm once the supervisor has been gone this long.
    pub const SUPERVISOR_GONE_NS: Nanos = 1_000 * MS;
    /// Within this of the supervisor's death every muscle is at its pretension or its driver
    /// at 0 V (its children see the death at their next wake, 10 ms at most); for a hung
    /// supervisor, this beyond the deployment's status timeout.
    pub const SUPERVISOR_LOST_TO_PASSIVE_NS: Nanos = 20 * MS;
    /// While running, the joint error may be beyond the safety bound for at most this long
    /// (the tracking monitor's reaction).
    pub const TRACKING_NS: Nanos = 50 * MS;
    /// An alarm raised, or a process died, less than this before a resume is still in flight
    /// to the supervisor (its heartbeat, its 2 ms poll).
    pub const IN_FLIGHT_NS: Nanos = 3 * MS;
    /// How long a muscle whose node ended goes on with its last command: the gateway's hold
    /// (3 cycles) and the driver's watchdog (3 cycles), with a cycle to spare.
    pub const HOLD_AND_WATCHDOG_NS: Nanos = 8 * MS;
    /// A stream that loses half its samples or more is safe-stopped within this: the window's
    /// bound (some 20 cycles at that loss; all of them lost: the nodes' 100 ms of silence), the
    /// alarm's way to the supervisor, its safe stop.
    pub const DEGRADED_TO_SAFE_NS: Nanos = 150 * MS;
}

/// The delayed frames to the robot a world remembers (a delay lasts 20 ms at most: some 20
/// cycles of a command frame and its SYNC).
const DELAYED_KEPT: usize = 64;

/// What a process gets.
#[derive(Debug, Clone)]
enum Input {
    /// A message (shared by its subscribers: one copy per publication) and who sent it.
    Message(Rc<Message>, Sender),
    /// A frame from the wire; `injected`: one the faults made (it must be rejected).
    Frame(Frame, bool),
}

/// A process's core: the robot's typed (its truth is the checks'), the others behind the
/// trait (so that a test may hand in a broken one).
enum Slot {
    Sim(Box<SimCore>),
    Other(Box<dyn Core>),
}

impl Slot {
    fn core(&mut self) -> &mut dyn Core {
        match self {
            Self::Sim(s) => s.as_mut(),
            Self::Other(c) => c.as_mut(),
        }
    }

    fn view(&self) -> &dyn Core {
        match self {
            Self::Sim(s) => s.as_ref(),
            Self::Other(c) => c.as_ref(),
        }
    }
}

struct Process {
    name: ProcessName,
    slot: Option<Slot>,
    pid: u32,
    beats: Heartbeats,
    hung_until: Nanos,
    busy_until: Nanos,
    /// Inputs in the order they become available (time, order of sending).
    inbox: VecDeque<(Nanos, u64, Input)>,
    /// Messages of each topic in the inbox (its subscriber buffer's fill).
    held: [usize; Topic::ALL.len()],
    /// A SIGTERM to carry out when the process next runs.
    terminating: bool,
    /// When its alarm was raised (none standing: `None`).
    alarm_since: Option<Nanos>,
    /// Deaths to come as soon as it is up (a restart loop).
    kills_left: u32,
    /// When it was stopped (SIGSTOP), for as long as it is.
    hung_from: Nanos,
    /// When it last ended.
    ended_ns: Option<Nanos>,
    /// Whether it held its muscle passive when it last ran.
    passive: bool,
    /// The earliest run already scheduled for its timer (none: `Nanos::MAX`).
    wake_at: Nanos,
    /// Its core's driver (the one loop every process runs), made with the core.
    driver: Option<Driver>,
    /// Its shell has seen the supervisor's death (re-parented) and told its core.
    told_supervisor_died: bool,
    /// The end of the last stop of it looked at (for the stall rule of the muscle nodes).
    stop_seen_until: Nanos,
    /// A muscle node that slept through a stall ending then: it tracks only after a resume.
    slept_until: Option<Nanos>,
    /// The cycles it had run when it was stopped (none: it has nothing to go on from).
    cycles_at_stop: u64,
    /// The newest status of the supervisor's it was handed: its time and safety state (what
    /// the process knows of the system's state).
    told: Option<(Nanos, SafetyState)>,
    /// When it was handed the first status of a stop (since the last of the system running).
    told_stop_at: Option<Nanos>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum What {
    Run(usize),
    Kill(usize),
    RunSupervisor,
    Start(usize),
    Inject(usize),
    Check,
}

/// The world's randomness: latencies, fault draws.
struct Dice(ChaCha8Rng);

impl Dice {
    fn between(&mut self, lo: Nanos, hi: Nanos) -> Nanos {
        if hi <= lo {
            lo
        } else {
            self.0.random_range(lo..hi)
        }
    }

    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.0.random_bool(p.min(1.0))
    }
}

/// A fault active on a topic or the wire.
#[derive(Debug, Clone, Copy)]
struct Active<F> {
    fault: F,
    rate: f64,
    until: Nanos,
}

/// The whole system, simulated.
#[allow(missing_debug_implementations, reason = "a run's state, never printed")]
pub struct World<'a> {
    bp: &'a Blueprint,
    options: &'a Options,
    scenario: &'a Scenario,
    now: Nanos,
    seq: u64,
    dice: Dice,
    events: BinaryHeap<Reverse<(Nanos, u64, What)>>,
    procs: Vec<Process>,
    supervisor: Option<SupervisorCore>,
    /// The supervisor's driver (the one loop), made with its core.
    sup_driver: Option<Driver>,
    /// The supervisor's core is in its turn (taken out of the world while it runs).
    sup_running: bool,
    /// The process in its turn (its core taken out of the world while it runs), with the
    /// topics it was subscribed to when it woke (what others publish meanwhile reaches it).
    running: Option<(usize, [bool; Topic::ALL.len()])>,
    /// Its host's events to tell it next (what it started).
    sup_host: VecDeque<cores::HostEvent>,
    /// The command of the request it was handed last, until it answers it.
    sup_request: Option<Command>,
    sup_inbox: VecDeque<(Nanos, u64, SupInput)>,
    sup_hung_until: Nanos,
    /// When the supervisor died or stopped (hung), for the check of its absence.
    sup_gone_since: Option<Nanos>,
    /// When the supervisor died (its children see it at their next wake).
    sup_died_at: Option<Nanos>,
    sup_finished: bool,
    sup_wake_at: Nanos,
    topic_faults: Vec<(Topic, Active<TopicFault>)>,
    wire_faults: Vec<Active<WireFault>>,
    /// The frames to the robot the wire delayed: when each was sent, and by how much (the
    /// newest [`DELAYED_KEPT`]).
    delayed_to_robot: VecDeque<(Nanos, Nanos)>,
    /// Frames seen on the wire, for replays, and when each reaches its receiver (a copy of one
    /// that never does, or does later than the copy, is, bit for bit, the original early or
    /// late).
    wire_history: VecDeque<(Frame, Option<Nanos>)>,
    next_pid: u32,
    /// When the first resume after a safe stop is tried, and then every 150 ms.
    resume_at: Option<Nanos>,
    tracking_bad_since: Option<Nanos>,
    /// A stream losing half its samples or more: from when until when (the fault's span).
    degraded: Option<(Nanos, Nanos)>,
    /// A process an impostor covers for, until when.
    impostor: Option<(usize, Nanos)>,
    /// The supervisor's newest status (what an impostor forges from).
    last_status: Option<std::sync::Arc<shared_types::SupervisorStatus>>,
    outcome: Outcome,
}

enum SupInput {
    Message(Rc<Message>, Sender),
    Exit(usize, ExitStatus),
    Request(ControlRequest),
}

const SIM: usize = 0;

/// Every process's heartbeat period.
const HEARTBEAT_PERIOD_NS: Nanos = shared_types::processes::HEARTBEAT_PERIOD_NS;

/// The supervisor's pid in the simulation (the processes' count up from 1001).
const SUPERVISOR_PID: u32 = 1000;
/// The impostor's: a process of the same user that the supervisor did not start.
const IMPOSTOR_PID: u32 = 4242;

/// How far ahead a forged message's cycle is.
const FORGED_AHEAD: u64 = 1 << 31;

impl<'a> World<'a> {
    #[must_use]
    pub fn new(bp: &'a Blueprint, scenario: &'a Scenario, options: &'a Options) -> Self {
        let procs = bp
            .supervisor
            .processes
            .iter()
            .map(|p| Process {
                name: p.name,
                slot: None,
                pid: 0,
                beats: Heartbeats::new(&p.name.to_string(), 0, HEARTBEAT_PERIOD_NS),
                hung_until: 0,
                busy_until: 0,
                inbox: VecDeque::with_capacity(64),
                held: [0; Topic::ALL.len()],
                terminating: false,
                alarm_since: None,
                kills_left: 0,
                hung_from: 0,
                ended_ns: None,
                passive: false,
                wake_at: Nanos::MAX,
                driver: None,
                told_supervisor_died: false,
                stop_seen_until: 0,
                slept_until: None,
                cycles_at_stop: 0,
                told: None,
                told_stop_at: None,
            })
            .collect();
        let mut w = Self {
            bp,
            options,
            scenario,
            now: 0,
            seq: 0,
            dice: Dice(ChaCha8Rng::seed_from_u64(scenario.seed)),
            events: BinaryHeap::with_capacity(256),
            procs,
            supervisor: None,
            sup_driver: None,
            sup_running: false,
            running: None,
            sup_host: VecDeque::new(),
            sup_request: None,
            sup_inbox: VecDeque::new(),
            sup_hung_until: 0,
            sup_gone_since: None,
            sup_died_at: None,
            sup_finished: false,
            sup_wake_at: Nanos::MAX,
            topic_faults: Vec::new(),
            wire_faults: Vec::new(),
            delayed_to_robot: VecDeque::with_capacity(DELAYED_KEPT),
            wire_history: VecDeque::with_capacity(64),
            next_pid: 1000,
            resume_at: None,
            tracking_bad_since: None,
            degraded: None,
            impostor: None,
            last_status: None,
            outcome: Outcome::new(scenario),
        };
        let mut config = SupervisorConfig {
            processes: bp.supervisor.processes.clone(),
            ..bp.supervisor.clone()
        };
        config.start_on_request = false;
        let sup = SupervisorCore::new(config, 0);
        w.sup_driver = Some(Driver::new(&sup));
        w.supervisor = Some(sup);
        w.wake_supervisor(0);
        for (i, _) in scenario.injections.iter().enumerate() {
            w.at(scenario.injections[i].at_ns, What::Inject(i));
        }
        w.at(MS, What::Check);
        w
    }

    /// A run of process `p` at `t`, unless one is scheduled before it.
    fn wake(&mut self, p: usize, t: Nanos) {
        let proc = &mut self.procs[p];
        if proc.wake_at <= self.now || t < proc.wake_at {
            proc.wake_at = t;
            self.at(t, What::Run(p));
        }
    }

    fn at(&mut self, t: Nanos, what: What) {
        self.seq += 1;
        self.events.push(Reverse((t, self.seq, what)));
    }

    fn note(&mut self, text: impl FnOnce() -> String) {
        if self.options.trace {
            let line = format!("{:>10.3} ms  {}", self.now as f64 / 1e6, text());
            self.outcome.trace.push(line);
        }
    }

    fn violation(&mut self, invariant: &'static str, detail: String) {
        // one of each kind is enough to tell
        if self
            .outcome
            .violations
            .iter()
            .any(|v| v.invariant == invariant)
        {
            return;
        }
        self.note(|| format!("VIOLATION {invariant}: {detail}"));
        self.outcome.violations.push(Violation {
            at_ns: self.now,
            invariant,
            detail,
        });
    }

    /// Runs the scenario to its end (or the system's).
    #[must_use]
    pub fn run(mut self) -> Outcome {
        while let Some(Reverse((t, _, what))) = self.events.pop() {
            if t > self.scenario.duration_ns {
                break;
            }
            self.now = t;
            match what {
                What::Run(p) => self.run_process(p),
                What::Kill(p) => self.end(p, ExitStatus::Signal(9)),
                What::RunSupervisor => self.run_supervisor(),
                What::Start(p) => self.start(p),
                What::Inject(i) => {
                    let inj = self.scenario.injections[i].clone();
                    self.inject(&inj);
                }
                What::Check => {
                    self.check();
                    if !self.sup_finished || self.procs.iter().any(|p| p.slot.is_some()) {
                        self.at(t + MS, What::Check);
                    }
                }
            }
        }
        self.outcome.simulated_ns = self.now;
        self.outcome
    }

    // ----- processes -----

    fn make(&self, p: usize) -> Slot {
        let bp = self.bp;
        let spec = &bp.supervisor.processes[p];
        let controller = spec.controller.unwrap_or(ControllerKind::AdJfmf);
        let d = &bp.robot;
        let m = d.muscle_count();
        let every = bp.gains.schedule.high_level_every_cycles;
        let name = self.procs[p].name;
        let supervision = cores::Supervision {
            status_timeout_ns: bp.supervisor.status_timeout_ns,
            supervisor_pid: SUPERVISOR_PID,
            // what the supervisor tells a process it starts
            system_cycle: self
                .supervisor
                .as_ref()
                .map_or(0, cores::supervisor::SupervisorCore::system_cycle),
        };
        let core: Box<dyn Core> = match name.kind {
            ProcessKind::Sim => {
                let config = SimConfig {
                    supervision: Some(supervision),
                    ..SimConfig::new(true)
                };
                return Slot::Sim(Box::new(
                    SimCore::new(&bp.plant, config).expect("the blueprint's plant builds"),
                ));
            }
            ProcessKind::Gateway => {
                // the world's forgers have no key: the public one is as good as any here
                let codec = CodecConfig::of(d);
                let expected = shared_types::system_processes(m)
                    .filter(|q| q.kind != ProcessKind::Gateway)
                    .collect();
                let mut config = GatewayConfig::new(
                    codec,
                    Mode::Realtime,
                    1_000_000,
                    d.driver.cycle_ns(),
                    expected,
                );
                config.supervision = Some(supervision);
                config.sensor_stream = bp.streams.sensors;
                config.command_stream = bp.streams.commands;
                Box::new(GatewayCore::new(config, self.now))
            }
            ProcessKind::Planner => Box::new(
                PlannerCore::new(bp.trajectory.clone(), d.elbow.is_some(), d.driver.cycle_s)
                    .supervised(Some(supervision)),
            ),
            ProcessKind::Observer => Box::new(ObserverCore::new(
                ObserverConfig::new(
                    d,
                    &bp.gains,
                    MOCAP_TIMEOUT_MS as f64 / 1e3,
                    Some(supervision),
                ),
                &bp.gains,
            )),
            ProcessKind::Controller => {
                let high = controllers::HighLevel::new(controller, d, bp.model.clone(), &bp.gains)
                    .expect("the blueprint's model fits its robot");
                let mut config =
                    ControllerConfig::new(m, every, d.driver.cycle_s, self.procs[p].pid);
                config.supervision = Some(supervision);
                config.max_joint_error_rad = bp.gains.safety.max_joint_error_rad;
                Box::new(ControllerCore::new(high, config, self.now))
            }
            ProcessKind::MuscleNode => {
                let i = usize::from(name.muscle.unwrap_or(0));
                let mut config =
                    MuscleNodeConfig::new(d, &bp.gains, i, Mode::Realtime, REFERENCE_TIMEOUT_MS);
                config.supervision = Some(supervision);
                config.guard.sensors = bp.streams.sensors;
                Box::new(MuscleNodeCore::new(config, d, &bp.gains, controller))
            }
        };
        Slot::Other(match &self.options.wrap {
            Some(wrap) => wrap(name, core),
            None => core,
        })
    }

    fn start(&mut self, p: usize) {
        let slot = self.make(p);
        let name = self.procs[p].name.to_string();
        let proc = &mut self.procs[p];
        proc.beats = Heartbeats::new(&name, proc.pid, HEARTBEAT_PERIOD_NS);
        proc.driver = Some(Driver::new(slot.view()));
        proc.slot = Some(slot);
        proc.slept_until = None;
        proc.inbox.clear();
        proc.held = [0; Topic::ALL.len()];
        proc.terminating = false;
        proc.alarm_since = None;
        proc.ended_ns = None;
        proc.told = None;
        proc.told_stop_at = None;
        let pid = self.procs[p].pid;
        self.note(|| format!("{name} started (pid {pid})"));
        self.wake(p, self.now);
        if self.procs[p].kills_left > 0 {
            self.procs[p].kills_left -= 1;
            // the restart loop's next kill, once it is up
            let t = self.now + self.dice.between(5 * MS, 30 * MS);
            self.at(t, What::Kill(p));
        }
    }

    /// The process ends now; the supervisor hears of it at its next poll.
    fn end(&mut self, p: usize, status: ExitStatus) {
        let proc = &mut self.procs[p];
        if proc.slot.take().is_none() {
            return;
        }
        proc.inbox.clear();
        proc.held = [0; Topic::ALL.len()];
        proc.alarm_since = None;
        proc.ended_ns = Some(self.now);
        // killed while stopped: the stop ends with the process (its replacement runs at once,
        // and never slept through it)
        proc.hung_until = proc.hung_until.min(self.now);
        proc.stop_seen_until = proc.stop_seen_until.max(proc.hung_until);
        proc.slept_until = None;
        let name = proc.name;
        self.note(|| format!("{name} ended ({status})"));
        let t = self.now + self.dice.between(0, 2 * MS);
        self.sup_send(t, SupInput::Exit(p, status));
    }

    fn run_process(&mut self, p: usize) {
        let now = self.now;
        let proc = &mut self.procs[p];
        if proc.wake_at <= now {
            proc.wake_at = Nanos::MAX;
        }
        let Some(slot) = &proc.slot else {
            return;
        };
        let ready = now.max(proc.hung_until).max(proc.busy_until);
        if ready > now {
            self.wake(p, ready);
            return;
        }
        // nothing to do: no input that wakes it, no timer, no heartbeat due (another run
        // was scheduled)
        let told = self.sup_died_at.is_some() && !proc.told_supervisor_died;
        let input_at = proc.waking_input_at(slot.view());
        let due = proc.terminating
            || told
            || input_at <= now
            || slot.view().poll_timeout().is_some_and(|t| t <= now)
            || proc.beats.next_due() <= now;
        if !due {
            let next = slot
                .view()
                .poll_timeout()
                .unwrap_or(Nanos::MAX)
                .min(proc.beats.next_due())
                .min(input_at);
            if next < Nanos::MAX {
                self.wake(p, next);
            }
            return;
        }
        let compute = self.dice.between(3_000, 25_000)
            + if self.dice.chance(0.002) {
                self.dice.between(100_000, 1_000_000)
            } else {
                0
            };
        let out_at = now + compute;
        self.procs[p].busy_until = out_at;
        // the process's turn of the one driver, over the simulated IO
        let (Some(mut slot), Some(mut driver)) =
            (self.procs[p].slot.take(), self.procs[p].driver.take())
        else {
            return;
        };
        let mut subscriptions = [false; Topic::ALL.len()];
        for &t in slot.view().inputs() {
            subscriptions[t as usize] = driven::subscribed(slot.view(), t);
        }
        self.running = Some((p, subscriptions));
        let ignore_senders = self.options.ignore_senders;
        let mut io = driven::ProcessIo::new(self, p, out_at);
        let next = {
            let mut unchecked;
            let core: &mut dyn Core = if ignore_senders {
                unchecked = driven::Unchecked(slot.core());
                &mut unchecked
            } else {
                slot.core()
            };
            let Ok(exit) = driver.handle_wake(core, &mut io);
            if let Some(e) = exit {
                Next::Exit(e)
            } else {
                let Ok(next) = driver.poll_wait(core, &mut io);
                next
            }
        };
        self.running = None;
        let status = slot.view().status();
        let proc = &mut self.procs[p];
        proc.slot = Some(slot);
        proc.driver = Some(driver);
        match next {
            Next::Exit(e) => {
                // the shell's last heartbeat, with the final figures
                let beat = *proc.beats.beat_now(&status, out_at);
                self.publish(Some(p), out_at, Message::Heartbeat(beat));
                let status = match e {
                    Exit::Done => ExitStatus::Code(0),
                    Exit::Failed(_) => ExitStatus::Code(1),
                };
                self.end(p, status);
            }
            Next::Wait { until, .. } => {
                let next = until.min(self.procs[p].waking_input_at_slot()).max(out_at);
                if next < Nanos::MAX {
                    self.wake(p, next);
                }
            }
            Next::Now => self.wake(p, out_at),
        }
    }
}

/// Frames of the command and SYNC ids, for the trace.
#[must_use]
pub fn frame_kind(f: &Frame) -> &'static str {
    match f.id {
        SYNC_ID => "SYNC",
        COMMAND_ID => "COMMAND",
        _ => "SENSORS",
    }
}

/// A state in which the muscle nodes hold their muscles passive.
fn stopping(state: SafetyState) -> bool {
    matches!(
        state,
        SafetyState::SafeStop | SafetyState::Fault | SafetyState::Done
    )
}
