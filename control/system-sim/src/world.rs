//! The simulated host and robot: every process's core on one simulated clock, the shared
//! memory's topics with their buffers, the CAN wire, the supervisor's children, and the faults.
//!
//! Time advances from event to event (a process woken by an input or its timer, a process
//! started, a fault). A process runs its core atomically at its wake-up; what it publishes
//! arrives at each subscriber a few microseconds later (the latencies drawn from the seed),
//! into a buffer of the topic's depth that drops its oldest sample when full (safe overflow);
//! a frame takes its time on the wire. The supervisor's core starts, signals and reaps the
//! processes as the real one does; a process it starts gets a fresh core.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::rc::Rc;

use can_codec::{COMMAND_ID, Frame, SYNC_ID};
use cores::controller::{ControllerConfig, ControllerCore};
use cores::gateway::{CodecConfig, GatewayConfig, GatewayCore};
use cores::muscle_node::{MuscleNodeConfig, MuscleNodeCore};
use cores::observer::{ObserverConfig, ObserverCore};
use cores::planner::PlannerCore;
use cores::sim::{DriverBoards, SimConfig, SimCore};
use cores::supervisor::{ExitStatus, SupervisorConfig, SupervisorCore};
use cores::{Core, Exit, Heartbeats, MS, Mode, Nanos, Output, Sender, Signal};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use shared_types::{
    Alarm, Command, ControlRequest, ControllerKind, FaultKind, FaultRequest, Message, ProcessKind,
    ProcessName, SafetyState, Topic,
};

use crate::schedule::{Fault, Injection, Scenario, SensorFault, TopicFault, WireFault};
use crate::{Blueprint, Options, Outcome, Violation};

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

impl<'a> World<'a> {
    #[must_use]
    pub fn new(bp: &'a Blueprint, scenario: &'a Scenario, options: &'a Options) -> Self {
        let procs = bp
            .supervisor
            .processes
            .iter()
            .map(|p| Process {
                name: ProcessName::parse(&p.name).expect("the deployment's names are processes"),
                slot: None,
                pid: 0,
                beats: Heartbeats::new(&p.name, 0, HEARTBEAT_PERIOD_NS),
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
            sup_inbox: VecDeque::new(),
            sup_hung_until: 0,
            sup_gone_since: None,
            sup_died_at: None,
            sup_finished: false,
            sup_wake_at: Nanos::MAX,
            topic_faults: Vec::new(),
            wire_faults: Vec::new(),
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
        w.supervisor = Some(SupervisorCore::new(config, 0));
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
                let codec = CodecConfig {
                    muscle_count: m,
                    has_elbow: d.elbow.is_some(),
                    encoder_step_rad: DriverBoards::encoder_step_of(d),
                    hold_cycles: 3,
                };
                let expected = shared_types::system_processes(m)
                    .filter(|q| q.kind != ProcessKind::Gateway)
                    .collect();
                let mut config = GatewayConfig::new(codec, Mode::Realtime, 1_000_000, MS, expected);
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
                ObserverConfig::new(d, &bp.gains, 0.5, Some(supervision)),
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
                let mut config = MuscleNodeConfig::new(d, &bp.gains, i, Mode::Realtime, 500);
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

    fn deliver(&mut self, p: usize, at: Nanos, input: Input) {
        self.seq += 1;
        let seq = self.seq;
        let proc = &mut self.procs[p];
        if proc.slot.is_none() {
            return;
        }
        // the topic's buffer: its oldest sample is lost when it is full
        if let Input::Message(m, _) = &input {
            let topic = m.topic();
            let depth = topic.spec().buffer;
            if proc.held[topic as usize] >= depth
                && let Some(oldest) = proc
                    .inbox
                    .iter()
                    .position(|(_, _, i)| matches!(i, Input::Message(x, _) if x.topic() == topic))
            {
                proc.inbox.remove(oldest);
                proc.held[topic as usize] -= 1;
                self.outcome.overflows += 1;
            }
            proc.held[topic as usize] += 1;
        }
        let pos = proc
            .inbox
            .iter()
            .rposition(|(t, _, _)| *t <= at)
            .map_or(0, |i| i + 1);
        proc.inbox.insert(pos, (at, seq, input));
        self.wake(p, at);
    }

    fn sup_send(&mut self, at: Nanos, input: SupInput) {
        if self.supervisor.is_none() {
            return;
        }
        self.seq += 1;
        let pos = self
            .sup_inbox
            .iter()
            .rposition(|(t, _, _)| *t <= at)
            .map_or(0, |i| i + 1);
        self.sup_inbox.insert(pos, (at, self.seq, input));
        self.wake_supervisor(at);
    }

    fn wake_supervisor(&mut self, t: Nanos) {
        if self.sup_wake_at <= self.now || t < self.sup_wake_at {
            self.sup_wake_at = t;
            self.at(t, What::RunSupervisor);
        }
    }

    /// A message published by process `from` (the supervisor: `None`) at `at`.
    fn publish(&mut self, from: Option<usize>, at: Nanos, m: Message) {
        let sender = Sender::Pid(from.map_or(SUPERVISOR_PID, |p| self.procs[p].pid));
        self.impersonate(from, at, &m);
        self.publish_from(from, sender, at, m);
    }

    /// What the impostor of a stopped process sends, at each cycle's sensors: for a muscle
    /// node a command of that cycle at the supply voltage, every 100 cycles a heartbeat in its
    /// name with its pid, and every 50 the supervisor's newest status with the other safety
    /// state and itself as the process it covers for (all it can forge: the payload, not the
    /// transport's record).
    fn impersonate(&mut self, from: Option<usize>, at: Nanos, m: &Message) {
        let Some((p, until)) = self.impostor else {
            return;
        };
        let Message::MuscleSensors(s) = m else {
            return;
        };
        if at >= until || from.is_none_or(|g| self.procs[g].name.kind != ProcessKind::Gateway) {
            return;
        }
        let name = self.procs[p].name;
        let forged = Sender::Pid(IMPOSTOR_PID);
        if let Some(muscle) = name.muscle {
            let command = shared_types::MuscleCommand {
                cycle: s.cycle,
                muscle,
                voltage_v: self.bp.robot.muscles[usize::from(muscle)]
                    .motor
                    .supply_voltage_v,
            };
            self.outcome.impostor_messages += 1;
            self.publish_from(None, forged, at, Message::MuscleCommand(command));
        }
        if s.cycle % 50 == 25
            && let Some(real) = &self.last_status
        {
            let mut status = **real;
            status.time_ns = at;
            status.safety_state = if real.safety_state() == Ok(SafetyState::Running) {
                SafetyState::SafeStop.code()
            } else {
                SafetyState::Running.code()
            };
            let listed = usize::from(status.process_count).min(status.processes.len());
            for q in &mut status.processes[..listed] {
                if ProcessName::parse(q.name()) == Some(name) {
                    q.pid = IMPOSTOR_PID;
                }
            }
            self.outcome.impostor_messages += 1;
            let m = Message::SupervisorStatus(std::sync::Arc::new(status));
            self.publish_from(None, forged, at, m);
        }
        if s.cycle % 100 == 0 {
            let mut beat = shared_types::Heartbeat::new(&name.to_string(), self.procs[p].pid);
            beat.cycle = s.cycle;
            beat.cycles_run = s.cycle;
            self.outcome.impostor_messages += 1;
            self.publish_from(None, forged, at, Message::Heartbeat(beat));
        }
    }

    /// A message sent by `sender` (its receivers: everyone but process `from`).
    fn publish_from(&mut self, from: Option<usize>, sender: Sender, at: Nanos, m: Message) {
        let topic = m.topic();
        // what a process publishes of a cycle far ahead, it took from a forged message
        if let (Some(p), Some(c)) = (from, m.cycle())
            && c >= FORGED_AHEAD / 2
        {
            let who = self.procs[p].name;
            self.violation(
                "a message forged with a cycle far ahead is taken by nobody",
                format!("{who} published {topic:?} of cycle {c}"),
            );
        }
        let shared = Rc::new(m);
        let fault = self
            .topic_faults
            .iter()
            .find(|(t, f)| *t == topic && at < f.until)
            .map(|(_, f)| *f);
        for q in 0..self.procs.len() {
            if Some(q) == from {
                continue;
            }
            let Some(slot) = &self.procs[q].slot else {
                continue;
            };
            if !slot.view().takes(topic) {
                continue;
            }
            let mut t = at + self.dice.between(2_000, 25_000);
            let mut copies = 1;
            let mut forged = None;
            if let Some(f) = fault
                && self.dice.chance(f.rate)
            {
                match f.fault {
                    TopicFault::Lost => copies = 0,
                    TopicFault::Late(d) => t += d,
                    TopicFault::Doubled => copies = 2,
                    TopicFault::Reordered(d) => t += self.dice.between(0, d),
                    TopicFault::FutureCycle => forged = ahead(&shared),
                }
            }
            if let Some(f) = forged {
                self.outcome.forged_messages += 1;
                self.deliver(q, t, Input::Message(Rc::new(f), sender));
            }
            for _ in 0..copies {
                self.deliver(q, t, Input::Message(Rc::clone(&shared), sender));
            }
        }
        if matches!(topic, Topic::Heartbeat | Topic::AdaptiveWeights) {
            let t = at + self.dice.between(2_000, 25_000);
            self.sup_send(t, SupInput::Message(Rc::clone(&shared), sender));
        }
    }

    /// A frame sent by the gateway (to the robot) or the robot (to the gateway).
    fn send_frame(&mut self, from: usize, at: Nanos, frame: Frame) {
        let Some(to) = (if from == SIM {
            self.procs
                .iter()
                .position(|p| p.name.kind == ProcessKind::Gateway)
        } else {
            Some(SIM)
        }) else {
            return;
        };
        if self.wire_history.len() >= 50 {
            self.wire_history.pop_front();
        }
        // a frame's time on the wire at 1 / 5 Mbit/s
        let mut t = at + self.dice.between(15_000, 60_000);
        let fault = self.wire_faults.iter().find(|f| at < f.until).copied();
        let mut genuine = Some(frame);
        // an injected frame (rejected by the receiver) or, a replay of one that never reached
        // it, the original late (taken or not by the receiver's rules for late frames)
        let mut extra: Option<(Frame, usize)> = None;
        if let Some(f) = fault
            && self.dice.chance(f.rate)
        {
            match f.fault {
                WireFault::Corrupted(bits) => {
                    genuine = None;
                    extra = Some((self.corrupt(&frame, bits), usize::MAX));
                }
                WireFault::Dropped => genuine = None,
                WireFault::Delayed(d) => t += d,
                // a replay of a frame of an earlier cycle (a copy of one of this cycle that
                // overtakes the original is the original, as far as anyone can tell; so is
                // a copy of one that was lost on the way)
                WireFault::Replayed => {
                    let current = frame.header().map_or(0, |h| h.0);
                    let older: Vec<usize> = (0..self.wire_history.len())
                        .filter(|&i| {
                            self.wire_history[i]
                                .0
                                .header()
                                .is_some_and(|h| h.0 < current)
                        })
                        .collect();
                    if !older.is_empty() {
                        let i = older[self.dice.between(0, older.len() as Nanos) as usize];
                        extra = Some((self.wire_history[i].0, i));
                    }
                }
                // a counter within the delta before the original is a gap of lost frames to
                // any receiver: the forged ones jump beyond it
                WireFault::WrongCounter => {
                    if let Some((cycle, alive)) = frame.header() {
                        let jump = self
                            .dice
                            .between(u64::from(can_codec::MAX_COUNTER_DELTA) + 1, 256)
                            as u8;
                        extra = frame
                            .forged(cycle, alive.wrapping_add(jump))
                            .map(|f| (f, usize::MAX));
                    }
                }
                WireFault::FutureCycle => {
                    if let Some((cycle, alive)) = frame.header() {
                        let ahead = self
                            .dice
                            .between(u64::from(can_codec::SYNC_WINDOW) + 1, 0xFFFF_FF00)
                            as u32;
                        extra = frame
                            .forged(cycle.wrapping_add(ahead), alive.wrapping_add(1))
                            .map(|f| (f, usize::MAX));
                    }
                }
            }
        }
        self.wire_history
            .push_back((frame, genuine.is_some().then_some(t)));
        if let Some(f) = genuine {
            self.deliver(to, t, Input::Frame(f, false));
        }
        // `of`: the frame in the history it copies (none: forged or corrupted)
        if let Some((f, of)) = extra {
            let t2 = t + self.dice.between(0, 100_000);
            let injected = match self.wire_history.get_mut(of) {
                Some((_, reaches)) if reaches.is_none_or(|r| r > t2) => {
                    *reaches = Some(t2);
                    false
                }
                _ => true,
            };
            if injected {
                self.outcome.frames_injected += 1;
            }
            self.deliver(to, t2, Input::Frame(f, injected));
        }
    }

    /// `bits` bit flips within the frame's length, drawn until its CRC no longer matches (a
    /// corruption the CRC cannot see, one in 65536, is out of what the codec can reject).
    fn corrupt(&mut self, frame: &Frame, bits: u8) -> Frame {
        loop {
            let mut f = *frame;
            let n = usize::from(f.len.max(1)) * 8;
            for _ in 0..bits.max(1) {
                let b = self.dice.between(0, n as Nanos) as usize;
                f.data[b / 8] ^= 1 << (b % 8);
            }
            if f != *frame && !f.crc_matches() {
                return f;
            }
        }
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
        // nothing to do: no input, no timer, no heartbeat due (another run was scheduled)
        let told = self.sup_died_at.is_some() && !proc.told_supervisor_died;
        let due = proc.terminating
            || told
            || proc.inbox.front().is_some_and(|(t, _, _)| *t <= now)
            || slot.view().poll_timeout().is_some_and(|t| t <= now)
            || proc.beats.next_due() <= now;
        if !due {
            let next = slot
                .view()
                .poll_timeout()
                .unwrap_or(Nanos::MAX)
                .min(proc.beats.next_due())
                .min(proc.inbox.front().map_or(Nanos::MAX, |(t, _, _)| *t));
            if next < Nanos::MAX {
                self.wake(p, next);
            }
            return;
        }
        if proc.terminating {
            // a SIGTERM: the last heartbeat, then a clean exit
            let status = proc.slot.as_ref().map(|s| s.view().status());
            if let Some(s) = status {
                let beat = *self.procs[p].beats.beat_now(&s, now);
                self.publish(Some(p), now, Message::Heartbeat(beat));
            }
            self.end(p, ExitStatus::Code(0));
            return;
        }
        // the supervisor's death, as its shell sees it (re-parented) when it wakes
        if told {
            self.procs[p].told_supervisor_died = true;
            if let Some(slot) = self.procs[p].slot.as_mut() {
                slot.core().handle_supervisor_gone(now);
            }
        }
        // what has come: messages and frames
        while self.procs[p]
            .inbox
            .front()
            .is_some_and(|(t, _, _)| *t <= now)
        {
            let Some((_, _, input)) = self.procs[p].inbox.pop_front() else {
                break;
            };
            let Some(slot) = self.procs[p].slot.as_mut() else {
                return;
            };
            match input {
                Input::Message(m, sender) => {
                    self.procs[p].held[m.topic() as usize] -= 1;
                    if let Message::SupervisorStatus(s) = &*m
                        && sender == Sender::Pid(SUPERVISOR_PID)
                        && let Ok(state) = s.safety_state()
                        && self.procs[p].told.is_none_or(|(t, _)| s.time_ns >= t)
                    {
                        let proc = &mut self.procs[p];
                        proc.told = Some((s.time_ns, state));
                        proc.told_stop_at = if stopping(state) {
                            proc.told_stop_at.or(Some(now))
                        } else {
                            None
                        };
                    }
                    let Some(slot) = self.procs[p].slot.as_mut() else {
                        return;
                    };
                    if self.options.ignore_senders {
                        slot.core().handle_message(&m, now);
                    } else {
                        let forged_status = matches!(*m, Message::SupervisorStatus(_))
                            && sender == Sender::Pid(IMPOSTOR_PID);
                        let before = forged_status.then(|| slot.view().status().rejected_inputs);
                        slot.core().handle_message_from(&m, sender, now);
                        if before.is_some_and(|b| slot.view().status().rejected_inputs <= b) {
                            let name = self.procs[p].name;
                            self.violation(
                                "a status the supervisor did not publish is taken by nobody",
                                format!("{name} took a supervisor status from pid {IMPOSTOR_PID}"),
                            );
                        }
                    }
                }
                Input::Frame(f, injected) => {
                    let before = slot.view().bus_counters().map_or(0, |c| c.accepted);
                    slot.core().handle_frame(&f, now);
                    let after = slot.view().bus_counters().map_or(0, |c| c.accepted);
                    if injected {
                        if after > before {
                            let name = self.procs[p].name;
                            self.violation(
                                "every corrupted, stale or replayed frame is rejected",
                                format!(
                                    "{name} accepted an injected frame (id {:#x}, header {:?})",
                                    f.id,
                                    f.header()
                                ),
                            );
                        } else {
                            self.outcome.frames_rejected += 1;
                        }
                    }
                }
            }
        }
        let Some(slot) = self.procs[p].slot.as_mut() else {
            return;
        };
        if slot.view().poll_timeout().is_some_and(|t| t <= now) {
            slot.core().handle_timeout(now);
        }
        let compute = self.dice.between(3_000, 25_000)
            + if self.dice.chance(0.002) {
                self.dice.between(100_000, 1_000_000)
            } else {
                0
            };
        let out_at = now + compute;
        self.procs[p].busy_until = out_at;
        loop {
            let Some(slot) = self.procs[p].slot.as_mut() else {
                return;
            };
            let Some(o) = slot.core().poll_output() else {
                break;
            };
            match o {
                Output::Publish(m) => self.publish(Some(p), out_at, m),
                Output::Send(f) => self.send_frame(p, out_at, f),
                Output::Log(l) => {
                    let name = self.procs[p].name;
                    self.note(|| format!("{name}: {}", l.text));
                }
                Output::Exit(e) => {
                    let status = match e {
                        Exit::Done => ExitStatus::Code(0),
                        Exit::Failed(_) => ExitStatus::Code(1),
                    };
                    self.end(p, status);
                    return;
                }
                Output::Spawn(_)
                | Output::Signal(..)
                | Output::StatusPublished
                | Output::Answer(_)
                | Output::Look
                | Output::Measured(_) => {}
            }
        }
        let Some(slot) = self.procs[p].slot.as_ref() else {
            return;
        };
        let status = slot.view().status();
        let timer = slot.view().poll_timeout();
        let passive = slot.view().holds_passive();
        if let Some(beat) = self.procs[p].beats.poll(&status, now).copied() {
            self.publish(Some(p), out_at, Message::Heartbeat(beat));
        }
        let proc = &mut self.procs[p];
        proc.passive = passive;
        if status.alarm == Alarm::None {
            proc.alarm_since = None;
        } else {
            proc.alarm_since.get_or_insert(now);
        }
        let next = timer
            .unwrap_or(Nanos::MAX)
            .min(proc.beats.next_due())
            .min(proc.inbox.front().map_or(Nanos::MAX, |(t, _, _)| *t))
            .max(out_at);
        if next < Nanos::MAX {
            self.wake(p, next);
        }
    }

    fn run_supervisor(&mut self) {
        let now = self.now;
        if self.sup_wake_at <= now {
            self.sup_wake_at = Nanos::MAX;
        }
        if self.supervisor.is_none() {
            return;
        }
        if self.sup_hung_until > now {
            let t = self.sup_hung_until;
            self.wake_supervisor(t);
            return;
        }
        while self.sup_inbox.front().is_some_and(|(t, _, _)| *t <= now) {
            let Some((_, _, input)) = self.sup_inbox.pop_front() else {
                break;
            };
            let Some(sup) = self.supervisor.as_mut() else {
                return;
            };
            match input {
                SupInput::Message(m, _) if self.options.ignore_senders => {
                    sup.handle_message(&m, now);
                }
                SupInput::Message(m, sender) => sup.handle_message_from(&m, sender, now),
                SupInput::Exit(i, status) => sup.handle_exit(i, status, now),
                SupInput::Request(r) => {
                    let command = r.command();
                    let answer = sup.handle_request(&r, now);
                    if command == Ok(Command::Resume) && answer.accepted {
                        self.check_resume();
                        for p in &mut self.procs {
                            p.slept_until = None;
                        }
                    }
                }
            }
        }
        let Some(sup) = self.supervisor.as_mut() else {
            return;
        };
        if sup.poll_timeout().is_some_and(|t| t <= now) {
            sup.handle_timeout(now);
        }
        let out_at = now + self.dice.between(5_000, 40_000);
        loop {
            let Some(sup) = self.supervisor.as_mut() else {
                return;
            };
            let Some(o) = sup.poll_output() else { break };
            match o {
                Output::Spawn(i) => {
                    self.next_pid += 1;
                    let pid = self.next_pid;
                    self.procs[i].pid = pid;
                    if let Some(sup) = self.supervisor.as_mut() {
                        sup.handle_spawned(i, pid, 0, now);
                    }
                    let t = out_at + self.dice.between(MS, 10 * MS);
                    self.at(t, What::Start(i));
                }
                Output::Signal(i, Signal::Term) => {
                    self.procs[i].terminating = true;
                    let t = out_at + self.dice.between(50_000, 3 * MS);
                    self.wake(i, t);
                }
                Output::Signal(i, Signal::Kill) => self.end(i, ExitStatus::Signal(9)),
                Output::Publish(m) => {
                    if let Message::SupervisorStatus(s) = &m
                        && let Ok(state) = s.safety_state()
                    {
                        self.outcome.last_state = Some(state);
                        self.last_status = Some(std::sync::Arc::clone(s));
                    }
                    self.publish(None, out_at, m);
                }
                Output::Log(l) => self.note(|| format!("supervisor: {}", l.text)),
                Output::Exit(_) => {
                    self.sup_finished = true;
                    self.note(|| "the supervisor stopped the system".to_owned());
                }
                // the simulated host holds no latch file, no status service and no snapshot
                // file; its requests are answered where they are handed over
                Output::Send(_)
                | Output::StatusPublished
                | Output::Measured(_)
                | Output::Answer(_)
                | Output::Look => {}
            }
        }
        let next = self
            .supervisor
            .as_ref()
            .and_then(SupervisorCore::poll_timeout)
            .unwrap_or(Nanos::MAX)
            .min(self.sup_inbox.front().map_or(Nanos::MAX, |(t, _, _)| *t));
        if next < Nanos::MAX {
            self.wake_supervisor(next.max(now + 1));
        }
    }

    // ----- faults -----

    fn process_index(&self, name: ProcessName) -> Option<usize> {
        self.procs.iter().position(|p| p.name == name)
    }

    fn inject(&mut self, inj: &Injection) {
        let now = self.now;
        self.note(|| format!("FAULT {}", inj.fault));
        // half the frames of the wire, or of the muscles' sensors, lost
        let degrading = match &inj.fault {
            Fault::Wire {
                fault: WireFault::Dropped,
                rate,
                for_ns,
            }
            | Fault::Topic {
                topic: Topic::MuscleSensors,
                fault: TopicFault::Lost,
                rate,
                for_ns,
            } if *rate >= 0.5 => Some(*for_ns),
            _ => None,
        };
        if let Some(d) = degrading {
            // a frame or message takes the first fault active on its wire or topic: this one
            // is in force once those injected before it have ended
            let before = match &inj.fault {
                Fault::Wire { .. } => self
                    .wire_faults
                    .iter()
                    .map(|f| f.until)
                    .filter(|&u| u > now)
                    .max(),
                _ => self
                    .topic_faults
                    .iter()
                    .filter(|(t, _)| *t == Topic::MuscleSensors)
                    .map(|(_, f)| f.until)
                    .filter(|&u| u > now)
                    .max(),
            };
            let from = before.map_or(now, |u| u.max(now));
            self.degraded = (from < now + d).then_some((from, now + d));
        }
        match &inj.fault {
            Fault::Crash(p) => {
                if let Some(i) = self.process_index(*p) {
                    self.end(i, ExitStatus::Signal(9));
                }
            }
            Fault::Hang(p, d) => {
                if let Some(i) = self.process_index(*p) {
                    self.hang(i, now + d);
                }
            }
            Fault::Impostor(p, d) => {
                if let Some(i) = self.process_index(*p) {
                    self.hang(i, now + d);
                    self.impostor = Some((i, now + d));
                }
            }
            Fault::RestartLoop(p, n) => {
                if let Some(i) = self.process_index(*p) {
                    self.procs[i].kills_left = *n;
                    self.end(i, ExitStatus::Signal(9));
                }
            }
            Fault::SupervisorDeath => {
                self.supervisor = None;
                self.sup_inbox.clear();
                self.sup_gone_since.get_or_insert(now);
                self.sup_died_at.get_or_insert(now);
                // its children see it at their next wake (at most the shell's idle wait)
                for i in 0..self.procs.len() {
                    let t = now + self.dice.between(0, 10 * MS);
                    self.wake(i, t);
                }
            }
            Fault::SupervisorHang(d) => {
                self.sup_hung_until = self.sup_hung_until.max(now + d);
            }
            Fault::Topic {
                topic,
                fault,
                rate,
                for_ns,
            } => self.topic_faults.push((
                *topic,
                Active {
                    fault: *fault,
                    rate: *rate,
                    until: now + for_ns,
                },
            )),
            Fault::Wire {
                fault,
                rate,
                for_ns,
            } => self.wire_faults.push(Active {
                fault: *fault,
                rate: *rate,
                until: now + for_ns,
            }),
            Fault::Sensor {
                muscle,
                fault,
                for_ns,
            } => {
                let (kind, param) = match fault {
                    SensorFault::Nan => (FaultKind::SensorNan, 0.0),
                    SensorFault::Range(f) => (FaultKind::SensorRange, *f),
                    SensorFault::Stuck => (FaultKind::SensorStuck, 0.0),
                };
                self.world_fault(FaultRequest {
                    kind: kind.code(),
                    muscle: *muscle,
                    rate: 0.0,
                    param,
                    duration_ms: (*for_ns / MS) as u32,
                    seed: 1,
                });
            }
            Fault::CameraDropout(d) => self.world_fault(FaultRequest {
                kind: FaultKind::MocapDropout.code(),
                muscle: 0,
                rate: 0.0,
                param: 0.0,
                duration_ms: (*d / MS) as u32,
                seed: 1,
            }),
            Fault::HostStall(d) => {
                for i in 1..self.procs.len() {
                    self.hang(i, now + d);
                }
                self.sup_hung_until = self.sup_hung_until.max(now + d);
            }
            Fault::SafeStopRequest => {
                self.sup_send(
                    now,
                    SupInput::Request(ControlRequest::new(Command::SafeStop, None)),
                );
            }
        }
    }

    fn hang(&mut self, p: usize, until: Nanos) {
        let proc = &mut self.procs[p];
        if proc.hung_until <= self.now {
            proc.hung_from = self.now;
            proc.cycles_at_stop = proc
                .slot
                .as_ref()
                .map_or(0, |s| s.view().status().cycles_run);
        }
        proc.hung_until = proc.hung_until.max(until);
    }

    /// A fault of the robot's world, as the fault tool asks for it.
    fn world_fault(&mut self, r: FaultRequest) {
        if let Some(Slot::Sim(s)) = self.procs[SIM].slot.as_mut() {
            s.handle_fault(&r, self.now);
            while s.poll_output().is_some() {}
        }
    }

    // ----- checks -----

    fn sim(&self) -> Option<&SimCore> {
        match self.procs[SIM].slot.as_ref() {
            Some(Slot::Sim(s)) => Some(s),
            _ => None,
        }
    }

    fn supervisor_gone(&self) -> bool {
        self.supervisor.is_none() || self.sup_hung_until > self.now
    }

    fn safety_state(&self) -> Option<SafetyState> {
        self.supervisor.as_ref().map(SupervisorCore::safety_state)
    }

    /// Every millisecond: the invariants.
    fn check(&mut self) {
        let now = self.now;
        if self.supervisor_gone() {
            self.sup_gone_since.get_or_insert(now);
        } else {
            self.sup_gone_since = None;
        }
        let bp = self.bp;
        let Some(sim) = self.sim() else { return };
        let plant = sim.plant();
        let truth = *plant.true_state();
        let m = bp.robot.muscle_count();
        let cut: Vec<bool> = (0..m)
            .map(|i| plant.driver_state(i) == actuator::DriverState::Cut)
            .collect();
        for i in 0..m {
            let supply = bp.robot.muscles[i].motor.supply_voltage_v;
            let f = truth.sensor_force_n[i];
            let max = bp.robot.muscles[i].force_max_n;
            if f > max {
                let name = bp.robot.muscles[i].name.clone();
                self.violation(
                    "no true muscle force above force_max_n",
                    format!("muscle `{name}` at {f:.1} N, beyond {max:.0} N"),
                );
            }
            if truth.applied_voltage_v[i].abs() > supply + 1e-9 {
                self.violation(
                    "no voltage beyond the supply",
                    format!("{:.2} V on muscle {i}", truth.applied_voltage_v[i]),
                );
            }
        }
        // a muscle whose node is stopped or gone is commanded by nobody: after the gateway's
        // hold and the driver's watchdog it gets 0 V (a voltage then came from someone else);
        // the hold counts the gateway's cycles, so it runs from when the gateway last went on
        let gateway_on = self
            .procs
            .iter()
            .find(|p| p.name.kind == ProcessKind::Gateway)
            .map_or(0, |g| {
                if g.hung_until > now {
                    now
                } else {
                    g.hung_until
                }
            });
        let driven: Vec<String> = self
            .procs
            .iter()
            .filter_map(|p| {
                let i = usize::from(p.name.muscle?);
                let silent_since = match &p.slot {
                    Some(_) if p.hung_until > now => p.hung_from,
                    Some(_) => return None,
                    None => p.ended_ns?,
                };
                let v = truth.applied_voltage_v.get(i).copied().unwrap_or(0.0);
                let since = silent_since.max(gateway_on);
                (now.saturating_sub(since) > bounds::HOLD_AND_WATCHDOG_NS && v != 0.0)
                    .then(|| format!("muscle {i} at {v:.2} V, {} silent", p.name))
            })
            .collect();
        if !driven.is_empty() {
            self.violation(
                "a muscle whose node is stopped or gone gets 0 V after the hold",
                driven.join(", "),
            );
        }
        // an alarm: within its bound a safe stop or fault (or no supervisor), every muscle
        // passive or cut
        let first_alarm = self
            .procs
            .iter()
            .filter(|p| p.slot.is_some())
            .filter_map(|p| p.alarm_since.map(|t| (t, p.name)))
            .min();
        if let Some((t0, who)) = first_alarm
            && now.saturating_sub(t0) > bounds::ALARM_TO_SAFE_NS
        {
            let state = self.safety_state();
            let stopped = self.supervisor_gone()
                || matches!(
                    state,
                    Some(SafetyState::SafeStop | SafetyState::Fault | SafetyState::Done)
                );
            if !stopped {
                self.violation(
                    "an alarm is a safe stop within its bound",
                    format!(
                        "{who}'s alarm since {:.1} ms, the system still {}",
                        t0 as f64 / 1e6,
                        state.map_or("?", SafetyState::name)
                    ),
                );
            }
            // the safe stop goes out from a supervisor that runs (one stopped meanwhile acts
            // when it goes on; one gone is the supervisor's loss, below), and reaches a node
            // by a status: each node's bound runs from when it could know
            let awake_since = t0.max(self.sup_hung_until);
            let loose: Vec<usize> = if self.supervisor_gone() {
                Vec::new()
            } else {
                (0..m)
                    .filter(|&i| {
                        !cut[i]
                            && !self.node_passive(i)
                            && now.saturating_sub(self.node_knows_since(i).max(awake_since))
                                > bounds::ALARM_TO_SAFE_NS
                    })
                    .collect()
            };
            if !loose.is_empty() {
                self.violation(
                    "after an alarm every muscle is at its pretension or at 0 V",
                    format!(
                        "{who}'s alarm since {:.1} ms; muscles {loose:?} neither passive nor cut",
                        t0 as f64 / 1e6
                    ),
                );
            }
        }
        // the supervisor gone: nothing commands the arm beyond the bound
        if let Some(t0) = self.sup_gone_since
            && now.saturating_sub(t0) > bounds::SUPERVISOR_GONE_NS
        {
            let commanded: Vec<usize> = (0..m).filter(|&i| !cut[i]).collect();
            if !commanded.is_empty() {
                self.violation(
                    "nothing commands the arm when the supervisor is gone",
                    format!(
                        "the supervisor gone since {:.1} ms; drivers {commanded:?} not cut",
                        t0 as f64 / 1e6
                    ),
                );
            }
        }
        // the supervisor lost: every muscle passive or cut within the bound
        let lost_at = match (self.sup_died_at, self.sup_gone_since) {
            (Some(t), _) => Some(t),
            (None, Some(t)) => Some(t + bp.supervisor.status_timeout_ns),
            (None, None) => None,
        };
        if let Some(t0) = lost_at
            && now.saturating_sub(t0) > bounds::SUPERVISOR_LOST_TO_PASSIVE_NS
        {
            let loose: Vec<usize> = (0..m)
                .filter(|&i| !cut[i] && !self.node_passive(i))
                .collect();
            if !loose.is_empty() {
                self.violation(
                    "after the supervisor's loss every muscle is at its pretension or at 0 V",
                    format!(
                        "the supervisor lost at {:.1} ms; muscles {loose:?} neither passive nor cut",
                        t0 as f64 / 1e6
                    ),
                );
            }
        }
        // a process stopped beyond the stall bound, seen by an awake supervisor: the system
        // is not running (what it should do is not done)
        if !self.supervisor_gone() && self.safety_state() == Some(SafetyState::Running) {
            // alive: its last heartbeat is before its stop; restarted: its start is
            let stall = bp
                .supervisor
                .stall_after_ns
                .max(bp.supervisor.restart_up_within_ns);
            let stalled: Vec<String> = self
                .procs
                .iter()
                .filter(|p| {
                    p.slot.is_some()
                        && p.hung_until > now
                        && now > p.hung_from.max(self.sup_hung_until) + stall + bounds::IN_FLIGHT_NS
                })
                .map(|p| p.name.to_string())
                .collect();
            if !stalled.is_empty() {
                self.violation(
                    "a process stopped beyond the stall bound safe-stops the system",
                    format!("{} stopped, the system running", stalled.join(", ")),
                );
            }
        }
        // a message forged with a cycle far ahead is taken by nobody (no process's cycle
        // follows it)
        let taken: Vec<String> = self
            .procs
            .iter()
            .filter_map(|p| {
                let s = p.slot.as_ref()?;
                (s.view().status().cycle >= FORGED_AHEAD / 2)
                    .then(|| format!("{} at cycle {}", p.name, s.view().status().cycle))
            })
            .collect();
        if !taken.is_empty() {
            self.violation(
                "a message forged with a cycle far ahead is taken by nobody",
                taken.join(", "),
            );
        }
        // a stream that loses half its samples is no longer run on: beyond the window's bound
        // an alarm (the sensor stream's supervision), the safe stop
        if let Some((t0, until)) = self.degraded
            && now >= t0 + bounds::DEGRADED_TO_SAFE_NS
            && self.degraded.take().is_some()
            && now < until
            && !self.supervisor_gone()
            && self.sup_hung_until < t0
            && self.safety_state() == Some(SafetyState::Running)
        {
            self.violation(
                "a stream that loses half its samples is a safe stop",
                format!(
                    "degraded since {:.1} ms, the system still running",
                    t0 as f64 / 1e6
                ),
            );
        }
        // a muscle node that slept through a stall (stopped beyond its bound) goes on from
        // there only after a resume: passive until then
        let slept_bound = (cores::muscle_node::STALL_BOUND_MS + 2) * MS;
        let mut carried_on = Vec::new();
        for p in &mut self.procs {
            if p.name.kind != ProcessKind::MuscleNode || p.slot.is_none() {
                continue;
            }
            if p.hung_until <= now && p.hung_until > p.stop_seen_until {
                p.stop_seen_until = p.hung_until;
                if p.hung_until - p.hung_from > slept_bound && p.cycles_at_stop > 0 {
                    p.slept_until = Some(p.hung_until);
                }
            }
            if let (Some(t), Some(s)) = (p.slept_until, &p.slot)
                && now > t + bounds::IN_FLIGHT_NS
                && !s.view().holds_passive()
            {
                carried_on.push(format!(
                    "{} (stopped {:.1} ms until {:.1} ms)",
                    p.name,
                    (t - p.hung_from) as f64 / 1e6,
                    t as f64 / 1e6
                ));
                p.slept_until = None;
            }
        }
        if !carried_on.is_empty() {
            self.violation(
                "a muscle node that slept through a stall tracks only after a resume",
                carried_on.join(", "),
            );
        }
        // running: the joint error within the safety bound (or a safe stop soon)
        if !self.supervisor_gone()
            && self.safety_state() == Some(SafetyState::Running)
            && let Some(k) = self.gateway_cycle()
        {
            let r = bp
                .trajectory
                .sample(k as f64 * bp.robot.driver.cycle_s)
                .restricted(bp.robot.elbow.is_some());
            let e = skeleton::joint_error(&truth.alpha, &r.alpha).norm();
            if e.is_finite() && e <= bp.gains.safety.max_joint_error_rad {
                self.tracking_bad_since = None;
            } else {
                let since = *self.tracking_bad_since.get_or_insert(now);
                if now - since > bounds::TRACKING_NS {
                    self.violation(
                        "while running the joint error stays within the safety bound",
                        format!(
                            "{e:.3} rad beyond {} rad since {:.1} ms",
                            bp.gains.safety.max_joint_error_rad,
                            since as f64 / 1e6
                        ),
                    );
                }
            }
        } else {
            self.tracking_bad_since = None;
        }
        self.outcome.max_force_n = self.outcome.max_force_n.max(
            truth.sensor_force_n[..m]
                .iter()
                .copied()
                .fold(0.0, f64::max),
        );
        // the operator: after a safe stop a resume is tried every 150 ms
        match self.safety_state() {
            Some(SafetyState::SafeStop) => {
                let t = *self.resume_at.get_or_insert(now + 150 * MS);
                if now >= t {
                    self.resume_at = Some(now + 150 * MS);
                    self.outcome.resumes_tried += 1;
                    self.sup_send(
                        now,
                        SupInput::Request(ControlRequest::new(Command::Resume, None)),
                    );
                }
            }
            _ => self.resume_at = None,
        }
        if self.options.trace && now.is_multiple_of(10 * MS) {
            let state = self.safety_state().map_or("gone", SafetyState::name);
            let cut_n = cut.iter().filter(|c| **c).count();
            let max_f = truth.sensor_force_n[..m]
                .iter()
                .copied()
                .fold(0.0, f64::max);
            let k = self.gateway_cycle();
            // who stands in alarm, and the gateway's cycles with late sensors so far
            let alarms: Vec<String> = self
                .procs
                .iter()
                .filter_map(|p| {
                    let st = p.slot.as_ref()?.view().status();
                    (st.alarm != Alarm::None).then(|| format!("{} {}", p.name, st.alarm.name()))
                })
                .collect();
            let late = self
                .procs
                .iter()
                .find(|p| p.name.kind == ProcessKind::Gateway)
                .and_then(|p| p.slot.as_ref())
                .map(|s| s.view().status().late_inputs);
            self.note(|| {
                format!(
                    "state {state}, cycle {k:?}, drivers cut {cut_n}, largest force {max_f:.1} N, gateway's late sensor cycles {late:?}, alarms [{}]",
                    alarms.join(", ")
                )
            });
        }
    }

    fn gateway_cycle(&self) -> Option<u64> {
        self.procs
            .iter()
            .find(|p| p.name.kind == ProcessKind::Gateway)
            .and_then(|p| p.slot.as_ref())
            .map(|s| s.view().status().cycle)
    }

    /// Since when the node of muscle `muscle` can know of a stop: the stop reaches a node only
    /// by a status (those on the way may be lost or late), so from when it was handed one;
    /// one that has heard none for the status timeout holds passive by the supervisor's
    /// loss. A node that has heard nothing since its start holds passive until it does (0).
    fn node_knows_since(&self, muscle: usize) -> Nanos {
        let Some(p) = self
            .procs
            .iter()
            .find(|p| p.name == ProcessName::muscle_node(muscle as u8))
        else {
            return 0;
        };
        match (p.told_stop_at, p.told) {
            (Some(t), _) => t,
            (None, Some((t, _))) => t + self.bp.supervisor.status_timeout_ns,
            (None, None) => 0,
        }
    }

    /// Whether muscle `muscle` is held passive: by its node now, or by the last command of a
    /// node that held it passive and ended since (the gateway repeats it for its hold cycles,
    /// then the driver's watchdog cuts).
    fn node_passive(&self, muscle: usize) -> bool {
        self.procs
            .iter()
            .find(|p| p.name == ProcessName::muscle_node(muscle as u8))
            .is_some_and(|p| match &p.slot {
                // a stopped node's last command stands (the gateway holds it, the driver's
                // watchdog then cuts): it is passive if it was when it stopped
                Some(s) => s.view().holds_passive(),
                None => {
                    p.passive
                        && p.ended_ns
                            .is_some_and(|t| self.now - t <= bounds::HOLD_AND_WATCHDOG_NS)
                }
            })
    }

    /// A resume was taken: every process must be up and no alarm stand (what was raised,
    /// died or stalled within the bounds of its news reaching the supervisor is not yet
    /// known to it).
    fn check_resume(&mut self) {
        let now = self.now;
        // stopped longer than a resume allows silence (its last heartbeat came before it
        // stopped, at most in flight for a while)
        let stall = cores::supervisor::SILENT_FOR_RESUME_NS + bounds::IN_FLIGHT_NS;
        let mut why = Vec::new();
        for p in &self.procs {
            match &p.slot {
                None => {
                    if p.ended_ns.is_none_or(|t| now - t > bounds::IN_FLIGHT_NS) {
                        why.push(format!("{} is not running", p.name));
                    }
                }
                Some(_) if p.hung_until > now && now - p.hung_from > stall => {
                    why.push(format!("{} is stopped", p.name));
                }
                Some(_) => {
                    if let Some(t) = p.alarm_since
                        && now.saturating_sub(t) > bounds::IN_FLIGHT_NS
                    {
                        why.push(format!("{} has an alarm", p.name));
                    }
                }
            }
        }
        let what = why.join(", ");
        self.note(|| {
            if what.is_empty() {
                "resume accepted".to_owned()
            } else {
                format!("resume accepted while {what}")
            }
        });
        if !why.is_empty() {
            self.violation(
                "a resume is taken only when every process is up and no alarm stands",
                what,
            );
        }
    }
}

/// A well-formed copy of `m` whose cycle is far ahead (none for a message without a cycle).
/// How far ahead a forged message's cycle is.
const FORGED_AHEAD: u64 = 1 << 31;

fn ahead(m: &Message) -> Option<Message> {
    const AHEAD: u64 = FORGED_AHEAD;
    Some(match m {
        Message::MuscleSensors(s) => {
            let mut v = **s;
            v.cycle += AHEAD;
            Message::MuscleSensors(std::sync::Arc::new(v))
        }
        Message::MuscleReferences(r) => {
            let mut v = **r;
            v.cycle += AHEAD;
            Message::MuscleReferences(std::sync::Arc::new(v))
        }
        Message::Mocap(x) => Message::Mocap(shared_types::MocapFrame {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::JointState(x) => Message::JointState(shared_types::JointState {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::Reference(x) => Message::Reference(shared_types::Reference {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::MuscleCommand(x) => Message::MuscleCommand(shared_types::MuscleCommand {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::LengthSample(s) => {
            let mut v = **s;
            v.cycle += AHEAD;
            v.reading_cycle += AHEAD;
            Message::LengthSample(std::sync::Arc::new(v))
        }
        _ => return None,
    })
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
