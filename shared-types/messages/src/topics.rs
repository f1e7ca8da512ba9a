//! Every service of the system, named once, with its limits and, for a topic, the type of its
//! messages: [`TopicOf`] constants (`MUSCLE_SENSORS: TopicOf<MuscleSensors>`), the
//! request-response service [`SUPERVISOR_CONTROL`] and the wake-up events. Ports are opened
//! from these constants, so a port of the wrong type or pattern does not compile. [`Message`]
//! is any topic's message (what a process core publishes); its [`Topic`] says where it goes.
//!
//! iceoryx2's defaults (2 publishers, 8 subscribers, 20 nodes per service) are too small for
//! this graph of 17 processes plus dashboards and tools: every service sets its own.

use core::marker::PhantomData;
use std::sync::Arc;

use crate::{
    AdaptiveWeights, BusStatus, CanFrame, ControlRequest, ControlResponse, CycleTimes,
    DriverStatus, FaultRequest, Heartbeat, JointState, JournalBatch, LengthSample, LinkStatus,
    LogLine, MocapFrame, MuscleCommand, MuscleReferences, MuscleSensors, ProcessStart,
    RecorderProgress, Reference, RemoteRequest, RemoteResponse, SupervisorEvent, SupervisorStatus,
    Truth,
};

/// How a service is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    PublishSubscribe,
    Event,
    RequestResponse,
}

/// One service and its limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Below the system's prefix: `<prefix>/<name>`.
    pub name: &'static str,
    pub pattern: Pattern,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// Samples a subscriber buffers (publish-subscribe); older ones are lost when it is full
    /// (safe overflow: a slow subscriber never holds up a publisher).
    pub buffer: usize,
    /// Samples a recorder's subscriber buffers (at least `buffer`; the service's largest): a
    /// recording must hold every sample, also behind a burst (a publisher held while the
    /// others ran hands on its whole backlog at once, up to its own inputs' depth) and while
    /// the recorder itself is held.
    pub recorder_buffer: usize,
}

impl ServiceSpec {
    /// The same, with a recorder's subscriber buffering `samples`.
    const fn recorded_deeper(self, samples: usize) -> Self {
        Self {
            recorder_buffer: samples,
            ..self
        }
    }
}

/// Room for the processes that use a service plus dashboards, recorders and tests.
const SPARE_NODES: usize = 8;

/// Subscriber buffers hold 64 samples: in lockstep the gateway may run up to a high-level
/// period (5 cycles) ahead of the observer and the controller, and a sample that overflows a
/// buffer is lost, which would stall the cycle that needs it.
const fn topic(
    name: &'static str,
    publishers: usize,
    subscribers: usize,
    nodes: usize,
    buffer: usize,
) -> ServiceSpec {
    ServiceSpec {
        name,
        pattern: Pattern::PublishSubscribe,
        max_publishers: publishers,
        max_subscribers: subscribers,
        max_nodes: nodes + SPARE_NODES,
        buffer,
        recorder_buffer: buffer,
    }
}

/// A recorder held for this long keeps every sample of a 1 kHz stream that does not burst
/// (and of a burst of 64 with 256 ms more): `recorded_deeper`.
const RECORDER_SLACK_SAMPLES: usize = 256;

/// The publish-subscribe topics of the system's messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// gateway -> observer, planner, 11 muscle nodes, dashboards
    MuscleSensors,
    /// the sim's camera system -> observer
    Mocap,
    /// observer -> controller
    JointState,
    /// planner -> observer, controller
    Reference,
    /// controller -> 11 muscle nodes
    MuscleReferences,
    /// 11 muscle nodes -> gateway
    MuscleCommands,
    /// every process -> supervisor, gateway (start), dashboards
    Heartbeat,
    /// supervisor -> every process (the safety state: muscle nodes go passive in a safe stop),
    /// dashboards, tests; published on every transition and every 100 ms
    SupervisorStatus,
    /// supervisor -> dashboards
    SupervisorEvents,
    /// fault-injection tools -> the simulated robot
    Faults,
    /// the simulated robot's drivers -> tools, tests
    DriverStatus,
    /// controller -> supervisor, every 100 ms
    AdaptiveWeights,
    /// supervisor -> a (restarted) controller: the newest weights it has, every 100 ms
    WeightsCheckpoint,
    /// gateway -> dashboards
    BusStatus,
    /// the emulated CAN bus, both directions (gateway and the drivers' side)
    CanBus,
    /// the simulated robot's ground truth -> recorders, tests (no process of the control)
    Truth,
    /// a recorder -> the gateway (lockstep: it does not run ahead of the recording)
    RecorderProgress,
    /// every process's log lines -> recorders
    Log,
    /// the observer, the controller and the muscle nodes -> recorders: what each core was
    /// handed, in order (a replay's script)
    Journal,
    /// every process of the system, once at its start -> recorders: its command line
    ProcessStarts,
    /// the gateway -> recorders: each cycle's latency and tick lateness, in batches
    CycleTimes,
    /// observer -> controller (learning the muscle lengths on), recorders: at the camera's
    /// rate
    LengthSamples,
    /// a remote host's tunnel -> that host's dashboards, recorders (never on the robot's host)
    LinkStatus,
    /// remote hosts -> the robot's tunnel, over the link (`link/` services are the ones the
    /// tunnel carries)
    RemoteRequests,
    /// the robot's tunnel -> remote hosts, over the link
    RemoteResponses,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 25] = [
        Self::MuscleSensors,
        Self::Mocap,
        Self::JointState,
        Self::Reference,
        Self::MuscleReferences,
        Self::MuscleCommands,
        Self::Heartbeat,
        Self::SupervisorStatus,
        Self::SupervisorEvents,
        Self::Faults,
        Self::DriverStatus,
        Self::AdaptiveWeights,
        Self::WeightsCheckpoint,
        Self::BusStatus,
        Self::CanBus,
        Self::Truth,
        Self::RecorderProgress,
        Self::Log,
        Self::Journal,
        Self::ProcessStarts,
        Self::CycleTimes,
        Self::LengthSamples,
        Self::LinkStatus,
        Self::RemoteRequests,
        Self::RemoteResponses,
    ];

    /// The byte that stands for it in a message (its place in [`Topic::ALL`]).
    #[must_use]
    pub fn code(self) -> u8 {
        Self::ALL
            .iter()
            .position(|&t| t == self)
            .and_then(|i| u8::try_from(i).ok())
            .unwrap_or(u8::MAX)
    }

    /// The topic of a byte ([`Topic::code`]).
    #[must_use]
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code)).copied()
    }

    /// The one process of the system that publishes it, where there is one: a process the
    /// supervisor started takes it only from the process the supervisor's status lists as
    /// that (`cores::watch`). The topics with many publishers (commands, heartbeats) and the
    /// tools' (faults, requests) have none.
    #[must_use]
    pub const fn publisher(self) -> Option<crate::ProcessKind> {
        use crate::ProcessKind as K;
        match self {
            Self::MuscleSensors | Self::BusStatus => Some(K::Gateway),
            Self::Mocap | Self::DriverStatus | Self::Truth => Some(K::Sim),
            Self::Reference => Some(K::Planner),
            Self::JointState | Self::LengthSamples => Some(K::Observer),
            Self::MuscleReferences | Self::AdaptiveWeights => Some(K::Controller),
            _ => None,
        }
    }

    /// The service and its limits.
    #[must_use]
    pub const fn spec(self) -> &'static ServiceSpec {
        match self {
            Self::MuscleSensors => {
                const S: ServiceSpec =
                    topic("muscle_sensors", 1, 24, 17, 64).recorded_deeper(RECORDER_SLACK_SAMPLES);
                &S
            }
            Self::Mocap => {
                const S: ServiceSpec = topic("mocap", 1, 8, 4, 64);
                &S
            }
            Self::JointState => {
                const S: ServiceSpec =
                    topic("joint_state", 1, 8, 4, 64).recorded_deeper(64 + RECORDER_SLACK_SAMPLES);
                &S
            }
            Self::Reference => {
                const S: ServiceSpec =
                    topic("reference", 1, 8, 4, 64).recorded_deeper(64 + RECORDER_SLACK_SAMPLES);
                &S
            }
            Self::MuscleReferences => {
                const S: ServiceSpec = topic("muscle_references", 1, 24, 14, 64);
                &S
            }
            Self::MuscleCommands => {
                const S: ServiceSpec = topic("muscle_commands", 16, 8, 17, 256);
                &S
            }
            Self::Heartbeat => {
                const S: ServiceSpec = topic("heartbeat", 24, 8, 24, 64);
                &S
            }
            Self::SupervisorStatus => {
                const S: ServiceSpec =
                    topic("supervisor_status", 1, 24 + SPARE_NODES, 24, 8).recorded_deeper(64);
                &S
            }
            Self::SupervisorEvents => {
                const S: ServiceSpec = topic("supervisor_events", 1, 8, 2, 64);
                &S
            }
            Self::Faults => {
                const S: ServiceSpec = topic("faults", 4, 4, 2, 16);
                &S
            }
            Self::DriverStatus => {
                const S: ServiceSpec = topic("driver_status", 1, 8, 2, 64);
                &S
            }
            Self::AdaptiveWeights => {
                const S: ServiceSpec = topic("adaptive_weights", 2, 4, 2, 4);
                &S
            }
            Self::WeightsCheckpoint => {
                const S: ServiceSpec = topic("weights_checkpoint", 1, 4, 2, 2);
                &S
            }
            Self::BusStatus => {
                const S: ServiceSpec = topic("bus_status", 1, 8, 2, 64);
                &S
            }
            Self::CanBus => {
                // some 3 frames a millisecond from each of the gateway and the drivers: a
                // recorder's 1024 are some 300 ms of them (the sim's replay needs each one)
                const S: ServiceSpec = topic("can_bus", 4, 8, 4, 512).recorded_deeper(1024);
                &S
            }
            Self::Truth => {
                // a second of it: a recorder, a probe or a test starved for that long loses
                // none of the run's ground truth
                const S: ServiceSpec = topic("truth", 1, 8, 2, 1024);
                &S
            }
            Self::RecorderProgress => {
                const S: ServiceSpec = topic("recorder_progress", 2, 4, 3, 8);
                &S
            }
            Self::Log => {
                const S: ServiceSpec = topic("log", 24, 4, 24, 64);
                &S
            }
            Self::Journal => {
                const S: ServiceSpec = topic("journal", 24, 4, 24, 64);
                &S
            }
            Self::ProcessStarts => {
                const S: ServiceSpec = topic("process_starts", 24, 4, 24, 16);
                &S
            }
            Self::CycleTimes => {
                const S: ServiceSpec = topic("cycle_times", 1, 4, 3, 64);
                &S
            }
            Self::LengthSamples => {
                const S: ServiceSpec = topic("length_samples", 1, 8, 4, 64);
                &S
            }
            Self::LinkStatus => {
                const S: ServiceSpec = topic("link_status", 1, 8, 2, 16);
                &S
            }
            Self::RemoteRequests => {
                const S: ServiceSpec = topic("link/remote_requests", 8, 4, 8, 16);
                &S
            }
            Self::RemoteResponses => {
                const S: ServiceSpec = topic("link/remote_responses", 2, 8, 8, 16);
                &S
            }
        }
    }
}

/// A topic whose messages are `T`.
#[derive(Debug)]
pub struct TopicOf<T> {
    pub topic: Topic,
    message: PhantomData<fn() -> T>,
}

impl<T> Clone for TopicOf<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for TopicOf<T> {}

impl<T> TopicOf<T> {
    const fn new(topic: Topic) -> Self {
        Self {
            topic,
            message: PhantomData,
        }
    }

    /// The service and its limits.
    #[must_use]
    pub const fn spec(self) -> &'static ServiceSpec {
        self.topic.spec()
    }
}

pub const MUSCLE_SENSORS: TopicOf<MuscleSensors> = TopicOf::new(Topic::MuscleSensors);
pub const MOCAP: TopicOf<MocapFrame> = TopicOf::new(Topic::Mocap);
pub const JOINT_STATE: TopicOf<JointState> = TopicOf::new(Topic::JointState);
pub const REFERENCE: TopicOf<Reference> = TopicOf::new(Topic::Reference);
pub const MUSCLE_REFERENCES: TopicOf<MuscleReferences> = TopicOf::new(Topic::MuscleReferences);
pub const MUSCLE_COMMANDS: TopicOf<MuscleCommand> = TopicOf::new(Topic::MuscleCommands);
pub const HEARTBEAT: TopicOf<Heartbeat> = TopicOf::new(Topic::Heartbeat);
pub const SUPERVISOR_STATUS: TopicOf<SupervisorStatus> = TopicOf::new(Topic::SupervisorStatus);
pub const SUPERVISOR_EVENTS: TopicOf<SupervisorEvent> = TopicOf::new(Topic::SupervisorEvents);
pub const FAULTS: TopicOf<FaultRequest> = TopicOf::new(Topic::Faults);
pub const DRIVER_STATUS: TopicOf<DriverStatus> = TopicOf::new(Topic::DriverStatus);
pub const ADAPTIVE_WEIGHTS: TopicOf<AdaptiveWeights> = TopicOf::new(Topic::AdaptiveWeights);
pub const WEIGHTS_CHECKPOINT: TopicOf<AdaptiveWeights> = TopicOf::new(Topic::WeightsCheckpoint);
pub const BUS_STATUS: TopicOf<BusStatus> = TopicOf::new(Topic::BusStatus);
pub const CAN_BUS: TopicOf<CanFrame> = TopicOf::new(Topic::CanBus);
pub const TRUTH: TopicOf<Truth> = TopicOf::new(Topic::Truth);
pub const RECORDER_PROGRESS: TopicOf<RecorderProgress> = TopicOf::new(Topic::RecorderProgress);
pub const LOG: TopicOf<LogLine> = TopicOf::new(Topic::Log);
pub const JOURNAL: TopicOf<JournalBatch> = TopicOf::new(Topic::Journal);
pub const PROCESS_STARTS: TopicOf<ProcessStart> = TopicOf::new(Topic::ProcessStarts);
pub const CYCLE_TIMES: TopicOf<CycleTimes> = TopicOf::new(Topic::CycleTimes);
pub const LENGTH_SAMPLES: TopicOf<LengthSample> = TopicOf::new(Topic::LengthSamples);
pub const LINK_STATUS: TopicOf<LinkStatus> = TopicOf::new(Topic::LinkStatus);
pub const REMOTE_REQUESTS: TopicOf<RemoteRequest> = TopicOf::new(Topic::RemoteRequests);
pub const REMOTE_RESPONSES: TopicOf<RemoteResponse> = TopicOf::new(Topic::RemoteResponses);

/// A request-response service: requests `Q`, responses `R`.
#[derive(Debug)]
pub struct RequestResponse<Q, R> {
    pub spec: ServiceSpec,
    types: PhantomData<fn() -> (Q, R)>,
}

impl<Q, R> Clone for RequestResponse<Q, R> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<Q, R> Copy for RequestResponse<Q, R> {}

/// launcher, dashboards, tests -> supervisor (`max_publishers`: clients, `max_subscribers`:
/// servers)
pub const SUPERVISOR_CONTROL: RequestResponse<ControlRequest, ControlResponse> = RequestResponse {
    spec: ServiceSpec {
        name: "supervisor_control",
        pattern: Pattern::RequestResponse,
        max_publishers: 8,
        max_subscribers: 1,
        max_nodes: 2 + SPARE_NODES,
        buffer: 8,
        recorder_buffer: 8,
    },
    types: PhantomData,
};

/// A wake-up event service: one per kind of listener, so that a notification wakes only the
/// processes that wait for what was just published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    pub spec: ServiceSpec,
}

/// An event service: up to `notifiers` processes ring it; its listeners are the processes of
/// one kind (up to 16 muscle nodes) plus tools.
const fn wake(name: &'static str, notifiers: usize) -> Wake {
    Wake {
        spec: ServiceSpec {
            name,
            pattern: Pattern::Event,
            max_publishers: notifiers + SPARE_NODES,
            max_subscribers: 16 + SPARE_NODES,
            max_nodes: 16 + notifiers + SPARE_NODES,
            buffer: 0,
            recorder_buffer: 0,
        },
    }
}

/// The gateway waits here for sensor frames (the sim's driver boards ring) and commands (the
/// muscle nodes ring, with `--wake event`).
pub const WAKE_GATEWAY: Wake = wake("wake_gateway", 16);
/// The sim's driver boards wait here for SYNC and command frames (the gateway rings).
pub const WAKE_SIM: Wake = wake("wake_sim", 2);
/// The muscle nodes wait here for sensors and references with `--wake event`.
pub const WAKE_MUSCLES: Wake = wake("wake_muscles", 4);
/// The planner waits here for the cycle's sensors (the gateway rings).
pub const WAKE_PLANNER: Wake = wake("wake_planner", 2);
/// The observer waits here for sensors (gateway) and references (planner).
pub const WAKE_OBSERVER: Wake = wake("wake_observer", 4);
/// The controller waits here for estimates (observer) and references (planner).
pub const WAKE_CONTROLLER: Wake = wake("wake_controller", 4);

/// Every service of the system.
#[must_use]
pub fn services() -> Vec<ServiceSpec> {
    let mut all: Vec<ServiceSpec> = Topic::ALL.iter().map(|t| *t.spec()).collect();
    all.push(SUPERVISOR_CONTROL.spec);
    for w in [
        WAKE_GATEWAY,
        WAKE_SIM,
        WAKE_MUSCLES,
        WAKE_PLANNER,
        WAKE_OBSERVER,
        WAKE_CONTROLLER,
    ] {
        all.push(w.spec);
    }
    all
}

/// Any topic's message: what a process core publishes and takes. The large ones are behind
/// a pointer, so that a message moves as some hundred bytes: the rare ones boxed, the
/// sensors and the muscle references (every cycle, every fifth) in an [`Arc`] that their
/// publisher fills again once everyone has let go of it ([`refill`]), so that the 1 kHz path
/// allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    MuscleSensors(Arc<MuscleSensors>),
    Mocap(MocapFrame),
    JointState(JointState),
    Reference(Reference),
    MuscleReferences(Arc<MuscleReferences>),
    MuscleCommand(MuscleCommand),
    Heartbeat(Heartbeat),
    SupervisorStatus(Arc<SupervisorStatus>),
    SupervisorEvent(SupervisorEvent),
    Fault(FaultRequest),
    DriverStatus(DriverStatus),
    AdaptiveWeights(Box<AdaptiveWeights>),
    WeightsCheckpoint(Box<AdaptiveWeights>),
    BusStatus(BusStatus),
    /// Every cycle: in an [`Arc`] the simulated robot fills again.
    Truth(Arc<Truth>),
    RecorderProgress(RecorderProgress),
    Log(Box<LogLine>),
    Journal(Box<JournalBatch>),
    ProcessStart(Box<ProcessStart>),
    /// In an [`Arc`] the gateway fills again.
    CycleTimes(Arc<CycleTimes>),
    /// At the camera's rate: in an [`Arc`] the observer fills again.
    LengthSample(Arc<LengthSample>),
    LinkStatus(LinkStatus),
    RemoteRequest(RemoteRequest),
    RemoteResponse(Box<RemoteResponse>),
    /// A frame of the emulated bus, as a recorder takes it (the bus's own ends read it as
    /// frames: `can_bus`).
    CanFrame(CanFrame),
}

/// `value` in `slot`'s allocation when nobody else holds it (no allocation), else in a new
/// one; a handle to it.
pub fn refill<T: Copy>(slot: &mut Arc<T>, value: T) -> Arc<T> {
    match Arc::get_mut(slot) {
        Some(v) => *v = value,
        None => *slot = Arc::new(value),
    }
    Arc::clone(slot)
}

impl Message {
    /// The topic it is published on.
    #[must_use]
    pub fn topic(&self) -> Topic {
        match self {
            Self::MuscleSensors(_) => Topic::MuscleSensors,
            Self::Mocap(_) => Topic::Mocap,
            Self::JointState(_) => Topic::JointState,
            Self::Reference(_) => Topic::Reference,
            Self::MuscleReferences(_) => Topic::MuscleReferences,
            Self::MuscleCommand(_) => Topic::MuscleCommands,
            Self::Heartbeat(_) => Topic::Heartbeat,
            Self::SupervisorStatus(_) => Topic::SupervisorStatus,
            Self::SupervisorEvent(_) => Topic::SupervisorEvents,
            Self::Fault(_) => Topic::Faults,
            Self::DriverStatus(_) => Topic::DriverStatus,
            Self::AdaptiveWeights(_) => Topic::AdaptiveWeights,
            Self::WeightsCheckpoint(_) => Topic::WeightsCheckpoint,
            Self::BusStatus(_) => Topic::BusStatus,
            Self::Truth(_) => Topic::Truth,
            Self::RecorderProgress(_) => Topic::RecorderProgress,
            Self::Log(_) => Topic::Log,
            Self::Journal(_) => Topic::Journal,
            Self::ProcessStart(_) => Topic::ProcessStarts,
            Self::CycleTimes(_) => Topic::CycleTimes,
            Self::LengthSample(_) => Topic::LengthSamples,
            Self::LinkStatus(_) => Topic::LinkStatus,
            Self::RemoteRequest(_) => Topic::RemoteRequests,
            Self::RemoteResponse(_) => Topic::RemoteResponses,
            Self::CanFrame(_) => Topic::CanBus,
        }
    }

    /// The cycle it belongs to, for the messages of the cycle.
    #[must_use]
    pub fn cycle(&self) -> Option<u64> {
        match self {
            Self::MuscleSensors(m) => Some(m.cycle),
            Self::Mocap(m) => Some(m.cycle),
            Self::JointState(m) => Some(m.cycle),
            Self::Reference(m) => Some(m.cycle),
            Self::MuscleReferences(m) => Some(m.cycle),
            Self::MuscleCommand(m) => Some(m.cycle),
            Self::Truth(m) => Some(m.cycle),
            Self::LengthSample(m) => Some(m.cycle),
            _ => None,
        }
    }

    /// What names it among its topic's messages in a journal (`JournalEntry::key`), one
    /// message of the run each: its cycle, a muscle's command its cycle and muscle, a
    /// heartbeat its process and number, a status its time, the weights their cycle, the
    /// others their sequence or time.
    #[must_use]
    pub fn key(&self) -> u64 {
        match self {
            Self::SupervisorStatus(s) => s.key(),
            Self::AdaptiveWeights(w) | Self::WeightsCheckpoint(w) => w.cycle,
            Self::SupervisorEvent(e) => e.seq,
            Self::MuscleCommand(c) => (c.cycle << 8) | u64::from(c.muscle),
            Self::Heartbeat(h) => (u64::from(h.pid) << 32) | (h.seq & 0xFFFF_FFFF),
            Self::DriverStatus(d) => d.time_ns,
            Self::BusStatus(b) => b.time_ns,
            Self::Log(l) => l.time_ns,
            Self::Journal(j) => j.seq,
            Self::ProcessStart(p) => p.time_ns,
            Self::CycleTimes(t) => t.seq,
            Self::Fault(f) => f.seed,
            Self::RecorderProgress(p) => p.cycle,
            Self::LinkStatus(l) => l.time_ns,
            Self::RemoteRequest(r) => r.id,
            Self::RemoteResponse(r) => r.id,
            m => m.cycle().unwrap_or(0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_service_exceeds_the_iceoryx2_defaults_where_the_graph_needs_it() {
        let sensors = MUSCLE_SENSORS.spec();
        assert!(
            sensors.max_subscribers > 8 && sensors.max_nodes > 20,
            "11 muscle nodes + observer + tools"
        );
        assert!(MUSCLE_COMMANDS.spec().max_publishers >= 11);
        let names: Vec<&str> = services().iter().map(|s| s.name).collect();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "service names are unique");
        for t in Topic::ALL {
            assert_eq!(t.spec().pattern, Pattern::PublishSubscribe);
        }
    }

    #[test]
    fn a_message_moves_as_a_couple_of_hundred_bytes() {
        assert!(
            size_of::<Message>() <= 192,
            "{} bytes",
            size_of::<Message>()
        );
    }

    #[test]
    fn a_refilled_slot_is_the_same_allocation_once_everyone_let_go() {
        let mut slot = Arc::new(0u64);
        let first = refill(&mut slot, 1);
        let p = Arc::as_ptr(&first);
        drop(first);
        let second = refill(&mut slot, 2);
        assert_eq!(Arc::as_ptr(&second), p, "no allocation");
        assert_eq!(*second, 2);
        // someone holds the last one: a new allocation, the old one left alone
        let third = refill(&mut slot, 3);
        assert_eq!((*second, *third), (2, 3));
    }
}
