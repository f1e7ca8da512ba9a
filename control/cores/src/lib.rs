//! The decisions of every process of the system, as state machines with no IO, no clock and
//! no threads: one core per process kind.
//!
//! | core | process |
//! |---|---|
//! | [`sim::SimCore`] | `sim`: the plant, its driver boards and their own clock, the world's faults |
//! | [`gateway::GatewayCore`] | `can-gateway`: the cycle, its deadlines, the link, the codec |
//! | [`muscle_node::MuscleNodeCore`] | `muscle-node`: input guard, reference schedule, force law, alarms |
//! | [`observer::ObserverCore`] | `observer`: the camera-frame check, the estimate, its alarm |
//! | [`planner::PlannerCore`] | `planner`: the reference of every cycle |
//! | [`controller::ControllerCore`] | `controller`: the high level, the weights' take-over |
//! | [`supervisor::SupervisorCore`] | `supervisor`: safety machine, restarts, process table, stop |
//!
//! Every core has the same shape (that of quinn-proto): inputs go in through `handle_*`
//! (a message, a bus frame, a timer, a process event) with the time as an argument; outputs
//! come out of [`Core::poll_output`] (messages to publish, frames to send, processes to spawn
//! or signal, log lines, the end), and [`Core::poll_timeout`] says when the core wants
//! [`Core::handle_timeout`] next. Work waits for the shell's `poll_output`: a shell hands
//! over everything it has received, then polls, so that the order in which it drained its
//! inputs does not matter. The process shells (`services/*`) feed their core from iceoryx2
//! and a CAN bus on the wall clock; the experiment and the deterministic simulation feed the
//! very same cores in one process on simulated time.

pub mod controller;
pub mod driver;
pub mod e2e;
pub mod gateway;
pub mod heartbeat;
pub mod host;
pub mod journal;
pub mod muscle_node;
pub mod observer;
pub mod planner;
pub mod queue;
pub mod sim;
pub mod supervisor;
pub mod tracking;
pub mod tunnel;
pub mod watch;

use std::collections::VecDeque;

use can_codec::Frame;
pub use shared_types::Message;
use shared_types::{Alarm, Topic};

pub use heartbeat::Heartbeats;
pub use host::{ExitStatus, HostEvent, Unanswered};
pub use queue::{CycleQueue, Cycled};
pub use watch::{Lost, Supervision, SupervisorWatch};

/// Nanoseconds on the system's monotonic clock (CLOCK_MONOTONIC in a process, the simulated
/// clock in a simulation).
pub type Nanos = u64;

/// One millisecond.
pub const MS: Nanos = 1_000_000;

/// How the system runs its cycles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Each cycle waits for every input: reproducible whatever the machine's load (and
    /// bit-identical to the in-process experiment).
    Lockstep,
    /// The wall clock at the cycle's rate, with deadlines; a late input is counted and ridden
    /// through, never waited for.
    Realtime,
}

impl Mode {
    /// The command-line spelling.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }

    /// The mode of a command-line spelling.
    #[must_use]
    pub fn from_name(s: &str) -> Option<Self> {
        [Self::Lockstep, Self::Realtime]
            .into_iter()
            .find(|m| m.name() == s)
    }
}

/// How a log line weighs (the list that crosses processes in a log line).
pub use shared_types::LogLevel as Level;

/// A line for the log (stdout for info, stderr for the rest, with the process's name).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Log {
    pub level: Level,
    pub text: String,
}

/// How a process ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Exit {
    /// Its work is done (the gateway's cycles, a stop).
    Done,
    /// It cannot go on.
    Failed(String),
}

/// A signal the supervisor sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Asks the process to stop.
    Term,
    /// Kills it.
    Kill,
}

/// What a core asks its shell to do, in order.
#[derive(Debug, Clone, PartialEq)]
#[allow(
    clippy::large_enum_variant,
    reason = "a message of the 1 kHz path by value: a box would be an allocation per cycle"
)]
pub enum Output {
    /// Publish a message on its topic.
    Publish(Message),
    /// Put a frame on the CAN bus.
    Send(Frame),
    /// Say something.
    Log(Log),
    /// The supervisor: start process `index` of the deployment (its arguments may have
    /// changed: `SupervisorCore::process`).
    Spawn(usize),
    /// The supervisor: send a signal to process `index`.
    Signal(usize, Signal),
    /// The supervisor: the status was published (the cycle latch counts it).
    StatusPublished,
    /// The supervisor: the answer to the oldest request not yet answered
    /// (`HostEvent::Request`).
    Answer(shared_types::ControlResponse),
    /// The supervisor: look at what the host holds for the system (the cycle latch, the
    /// status service's publishers: told back as `HostEvent`s) and write the process table's
    /// snapshot.
    Look,
    /// The tunnel: hand this request on to the supervisor; its answer comes back as
    /// `HostEvent::Answered`.
    Ask(shared_types::ControlRequest),
    /// A figure of its own timing for the process's heartbeat (a core that measures its own,
    /// [`Core::measures_latency`]: the gateway's cycle).
    Measured(Measured),
    /// The process ends.
    Exit(Exit),
}

/// A timing figure a core measured from the times it was given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measured {
    /// One cycle's latency.
    Latency(Nanos),
    /// How late one wake-up for an absolute deadline was.
    TickLate(Nanos),
}

/// What only a bus transport knows: for the bus status and the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TransportCounts {
    /// Frames that are not standard-id CAN FD data frames, skipped.
    pub foreign: u64,
    /// Frames the kernel dropped (receive queue full).
    pub kernel_drops: u64,
    pub receive_buffer_bytes: u64,
}

/// One of the [`TransportCounts`] (how a journal names it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransportCount {
    Foreign = 0,
    KernelDrops = 1,
    ReceiveBufferBytes = 2,
}

impl TransportCount {
    pub const ALL: [Self; 3] = [Self::Foreign, Self::KernelDrops, Self::ReceiveBufferBytes];

    /// Its code in a journal entry.
    #[must_use]
    pub fn code(self) -> u8 {
        self as u8
    }

    #[must_use]
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code)).copied()
    }
}

impl TransportCounts {
    #[must_use]
    pub fn get(&self, which: TransportCount) -> u64 {
        match which {
            TransportCount::Foreign => self.foreign,
            TransportCount::KernelDrops => self.kernel_drops,
            TransportCount::ReceiveBufferBytes => self.receive_buffer_bytes,
        }
    }

    pub fn set(&mut self, which: TransportCount, value: u64) {
        match which {
            TransportCount::Foreign => self.foreign = value,
            TransportCount::KernelDrops => self.kernel_drops = value,
            TransportCount::ReceiveBufferBytes => self.receive_buffer_bytes = value,
        }
    }
}

impl Output {
    /// A log line.
    #[must_use]
    pub fn log(level: Level, text: impl Into<String>) -> Self {
        Self::Log(Log {
            level,
            text: text.into(),
        })
    }
}

/// What a process's heartbeat says of its core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// The newest cycle it worked on.
    pub cycle: u64,
    pub cycles_run: u64,
    /// Cycles run on late or missing inputs.
    pub late_inputs: u64,
    /// Inputs rejected (NaN, out of range, a cycle that does not advance, a bad code).
    pub rejected_inputs: u64,
    /// Deadlines skipped (the gateway).
    pub deadline_misses: u64,
    pub alarm: Alarm,
    /// The law it runs (`Heartbeat::law`).
    pub law: u8,
}

impl Default for Status {
    fn default() -> Self {
        Self {
            cycle: 0,
            cycles_run: 0,
            late_inputs: 0,
            rejected_inputs: 0,
            deadline_misses: 0,
            alarm: Alarm::None,
            law: shared_types::NO_LAW,
        }
    }
}

/// The outputs waiting for the shell, with room allocated once.
#[derive(Debug, Clone)]
pub struct Outbox {
    queue: VecDeque<Output>,
}

impl Outbox {
    /// Room for `capacity` outputs (more are kept too, at the cost of an allocation).
    #[must_use]
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            queue: VecDeque::with_capacity(capacity),
        }
    }

    pub fn push(&mut self, o: Output) {
        self.queue.push_back(o);
    }

    pub fn publish(&mut self, m: Message) {
        self.queue.push_back(Output::Publish(m));
    }

    pub fn log(&mut self, level: Level, text: impl Into<String>) {
        self.queue.push_back(Output::log(level, text));
    }

    pub fn pop(&mut self) -> Option<Output> {
        self.queue.pop_front()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

/// Who published a message, as the transport tells it (iceoryx2: the process whose node
/// created the sample's publisher; a simulation: the simulated process). Not what the
/// message says of itself: a payload can be written by anyone, the transport's record only by
/// the process that opened the port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// The process with this pid.
    Pid(u32),
    /// The transport could not say (a publisher gone before it was looked up).
    Unknown,
}

impl Sender {
    /// Whether it is the process `pid`.
    #[must_use]
    pub fn is(self, pid: u32) -> bool {
        self == Self::Pid(pid)
    }
}

impl core::fmt::Display for Sender {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Pid(p) => write!(f, "pid {p}"),
            Self::Unknown => f.write_str("an unknown process"),
        }
    }
}

/// A process core: the shape every core has (see the crate documentation).
pub trait Core {
    /// The topics it takes, in the order a shell drains them.
    fn inputs(&self) -> &'static [Topic];

    /// The topics it publishes.
    fn outputs(&self) -> &'static [Topic];

    /// Whether it still takes `topic` (one of its inputs): a shell may close a subscription
    /// it no longer needs (the controller's checkpoints after its first second). Once false,
    /// false for good.
    fn takes(&self, topic: Topic) -> bool {
        self.inputs().contains(&topic)
    }

    /// Its inputs received right before each `poll_output`, and only while [`Core::wants`]
    /// says so, rather than all at the wake-up (a muscle node's references: only on the
    /// cycles that use them, for the sample it works on next).
    fn polled_inputs(&self) -> &'static [Topic] {
        &[]
    }

    /// Whether it wants the messages of `topic` (one of [`Core::polled_inputs`]) before its
    /// next poll.
    fn wants(&self, topic: Topic) -> bool {
        let _ = topic;
        true
    }

    /// The topic without whose next message it cannot go on, if any (lockstep: a muscle
    /// node's references): its shell tells the publisher, and looks once more.
    fn waits_for(&self) -> Option<Topic> {
        None
    }

    /// A message of one of its topics.
    fn handle_message(&mut self, message: &Message, now: Nanos);

    /// A message of one of its topics, with who published it: a core that checks senders
    /// (the gateway's commands, the supervisor's heartbeats and weights) takes only what the
    /// process it expects sent; the others ignore the sender. In one process (the experiment)
    /// there is no sender to check and `handle_message` is used.
    fn handle_message_from(&mut self, message: &Message, sender: Sender, now: Nanos) {
        let _ = sender;
        self.handle_message(message, now);
    }

    /// A frame from the CAN bus.
    fn handle_frame(&mut self, frame: &Frame, now: Nanos) {
        let _ = (frame, now);
    }

    /// A frame it asked to send could not be sent.
    fn handle_send_error(&mut self, frame: &Frame, error: &str, now: Nanos) {
        let _ = (frame, error, now);
    }

    /// The bus could not be read.
    fn handle_receive_error(&mut self, error: &str, now: Nanos) {
        let _ = (error, now);
    }

    /// Its timer (`poll_timeout`) has come, or passed.
    fn handle_timeout(&mut self, now: Nanos);

    /// The supervisor that started it has died (its shell saw the process re-parented): what
    /// the core does when the supervisor is lost starts now (`crate::watch`). A core that does
    /// not watch the supervisor ignores it.
    fn handle_supervisor_gone(&mut self, now: Nanos) {
        let _ = now;
    }

    /// The output it gave last (a message, a frame) was carried out at `now`: published, or
    /// queued on the bus. A core that times its outputs (the gateway's cycle latency) reads
    /// it; the others ignore it.
    fn handle_carried_out(&mut self, now: Nanos) {
        let _ = now;
    }

    /// Its bus transport's counts changed (a process on the CAN bus).
    fn handle_transport_counts(&mut self, counts: &TransportCounts, now: Nanos) {
        let _ = (counts, now);
    }

    /// The process is asked to end (SIGTERM, SIGINT): an [`Output::Exit`] it gives now says
    /// how it ended (none: done), after what it gives before it.
    fn handle_terminate(&mut self, now: Nanos) {
        let _ = now;
    }

    /// Its host's news ([`HostEvent`]: the processes it started, the operator's requests).
    fn handle_host(&mut self, event: &HostEvent, now: Nanos) {
        let _ = (event, now);
    }

    /// Whether a termination request ends it at once (true: the driver returns after the
    /// outputs it caused); false: it stops in its own time and says so with `Output::Exit`
    /// (the supervisor stops its processes first).
    fn ends_at_terminate(&self) -> bool {
        true
    }

    /// Whether it measures its own latency ([`Output::Measured`]); if not, its shell records
    /// the time from a wake-up to each output it carries out.
    fn measures_latency(&self) -> bool {
        false
    }

    /// When it wants `handle_timeout` next (after its outputs have been polled).
    fn poll_timeout(&self) -> Option<Nanos>;

    /// The next thing to do: the work its inputs allow is done here, in order.
    fn poll_output(&mut self) -> Option<Output>;

    /// What its heartbeat says.
    fn status(&self) -> Status;

    /// What it has to say at exit (counts of what went wrong), one line each.
    fn summary(&self) -> Vec<String> {
        Vec::new()
    }

    /// The codec's counts of the bus frames it received (the gateway, the sim's drivers).
    fn bus_counters(&self) -> Option<can_codec::Counters> {
        None
    }

    /// Whether it holds its muscle in the passive state now (a muscle node).
    fn holds_passive(&self) -> bool {
        false
    }
}

/// `[w, x, y, z]` as a quaternion, if it is a rotation: finite, of unit length within 1e-3 (a
/// camera frame's, a length sample's).
pub(crate) fn rotation(wxyz: [f64; 4]) -> Option<nalgebra::Quaternion<f64>> {
    let [w, x, y, z] = wxyz;
    let q = nalgebra::Quaternion::new(w, x, y, z);
    (q.coords.iter().all(|c| c.is_finite()) && (q.norm() - 1.0).abs() < 1e-3).then_some(q)
}

#[cfg(test)]
pub(crate) mod testing {
    use std::path::PathBuf;

    use super::{Core, Output};

    /// The workspace's `deploy/` folder.
    pub fn deploy() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy")
    }

    pub fn robot(file: &str) -> robot_description::Robot {
        robot_description::Robot::from_file(deploy().join("robots").join(file)).unwrap()
    }

    pub fn gains() -> controllers::Gains {
        controllers::Gains::from_file(deploy().join("gains/paper.toml")).unwrap()
    }

    /// Every output the core has now.
    pub fn drain(core: &mut impl Core) -> Vec<Output> {
        std::iter::from_fn(|| core.poll_output()).collect()
    }
}
