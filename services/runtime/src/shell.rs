//! The one lifecycle of a process shell: the node and its heartbeat ([`Shell`]), the ports of
//! a core's topics ([`Ports`]), a process woken by its inbox ([`serve`], on the one driver:
//! [`crate::driver`]) and the exit summary. A `main.rs` parses its arguments, loads its files,
//! builds its core and hands it to this; the muscle nodes run on the same driver with the
//! cycle latch's wake; the gateway and the sim keep a loop of their own, with the same pieces.

use std::io::Write as _;
use std::time::Duration;

use cores::{Core, Exit, Level, Log, Sender, Status, Supervision};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::ipc;
use shared_types::{Message, Topic};

use crate::{Beacon, Depth, Runtime, RuntimeError, monotonic_ns};

/// The environment variable the supervisor starts its children with: its pid and how they
/// watch it ([`SupervisorLink`]). A process that has it watches the supervisor
/// (`cores::watch`) and ends when it is gone.
pub const SUPERVISOR_ENV: &str = "ANTHROB_SUPERVISOR";

/// The supervisor a process was started by: its pid (its death is seen at once, as the
/// process's re-parenting; its statuses are the ones its process publishes) and how long its
/// status may be silent (a hang).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorLink {
    pub supervision: Supervision,
}

/// A malformed [`SUPERVISOR_ENV`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "{SUPERVISOR_ENV}={text:?}: {why} (expected `pid=<n> status_timeout_ms=<n> [system_cycle=<n>]`)"
)]
pub struct SupervisorEnvError {
    text: String,
    why: String,
}

impl SupervisorLink {
    /// The value of [`SUPERVISOR_ENV`] for the supervisor `pid`.
    #[must_use]
    pub fn to_env(&self) -> String {
        format!(
            "pid={} status_timeout_ms={} system_cycle={}",
            self.pid(),
            self.supervision.status_timeout_ns / cores::MS,
            self.supervision.system_cycle
        )
    }

    /// Reads a value of [`SUPERVISOR_ENV`].
    pub fn parse(text: &str) -> Result<Self, SupervisorEnvError> {
        let error = |why: String| SupervisorEnvError {
            text: text.to_owned(),
            why,
        };
        let (mut pid, mut timeout_ms, mut system_cycle) = (None, None, None);
        for field in text.split_whitespace() {
            let (key, value) = field
                .split_once('=')
                .ok_or_else(|| error(format!("`{field}` is not key=value")))?;
            let slot = match key {
                "pid" => &mut pid,
                "status_timeout_ms" => &mut timeout_ms,
                "system_cycle" => &mut system_cycle,
                _ => return Err(error(format!("unknown key `{key}`"))),
            };
            let number: u64 = value
                .parse()
                .map_err(|_| error(format!("`{key}` is not a whole number")))?;
            if slot.replace(number).is_some() {
                return Err(error(format!("`{key}` given twice")));
            }
        }
        let pid = pid.ok_or_else(|| error("no `pid`".into()))?;
        let pid = u32::try_from(pid)
            .ok()
            .filter(|&p| p > 1)
            .ok_or_else(|| error(format!("{pid} is not a supervisor's pid")))?;
        let timeout_ms = timeout_ms.ok_or_else(|| error("no `status_timeout_ms`".into()))?;
        let status_timeout_ns = timeout_ms
            .checked_mul(cores::MS)
            .filter(|&t| t >= cores::watch::MIN_STATUS_TIMEOUT_NS)
            .ok_or_else(|| {
                error(format!(
                    "a status timeout of {timeout_ms} ms (at least {} ms)",
                    cores::watch::MIN_STATUS_TIMEOUT_NS / cores::MS
                ))
            })?;
        Ok(Self {
            supervision: Supervision {
                status_timeout_ns,
                supervisor_pid: pid,
                system_cycle: system_cycle.unwrap_or(0),
            },
        })
    }

    /// The supervisor's pid.
    #[must_use]
    pub fn pid(&self) -> u32 {
        self.supervision.supervisor_pid
    }

    /// The link this process was started with, if a supervisor started it.
    pub fn from_env() -> Result<Option<Self>, SupervisorEnvError> {
        std::env::var_os(SUPERVISOR_ENV)
            .map(|v| Self::parse(&v.to_string_lossy()))
            .transpose()
    }

    /// Whether the supervisor is gone: this process was re-parented (to init or a subreaper).
    #[must_use]
    pub fn is_gone(&self) -> bool {
        std::os::unix::process::parent_id() != self.pid()
    }

    /// The link another process was started with, if a supervisor started it (and its
    /// environment is readable: the same user, or root).
    #[must_use]
    pub fn of_process(pid: u32) -> Option<Self> {
        let environ = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
        let key = format!("{SUPERVISOR_ENV}=");
        environ
            .split(|&b| b == 0)
            .find_map(|v| v.strip_prefix(key.as_bytes()))
            .and_then(|v| Self::parse(&String::from_utf8_lossy(v)).ok())
    }
}

/// The parent of process `pid` (`/proc/<pid>/stat`), none when it is gone or a zombie.
#[must_use]
pub fn parent_of(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `pid (comm) state ppid ...`: the name may hold spaces and parentheses
    let mut rest = stat.get(stat.rfind(')')? + 1..)?.split_whitespace();
    let state = rest.next()?;
    if state == "Z" || state == "X" {
        return None;
    }
    rest.next()?.parse().ok()
}

/// Whether process `pid` is in its exit (the kernel's PF_EXITING in `/proc/<pid>/stat`): its
/// memory, and with it its environment, may already be gone while it is not yet a zombie.
/// False when it is gone.
#[must_use]
pub fn exiting(pid: u32) -> bool {
    const PF_EXITING: u64 = 0x4;
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // `pid (comm) state ppid pgrp session tty_nr tpgid flags ...`
    stat.rfind(')')
        .and_then(|i| stat.get(i + 1..))
        .and_then(|rest| rest.split_whitespace().nth(6))
        .and_then(|f| f.parse::<u64>().ok())
        .is_some_and(|flags| flags & PF_EXITING != 0)
}

/// The supervisor of process `pid` if it is gone: `pid` is a remain of a run whose supervisor
/// died (it ends on its own, `cores::watch`). None for a process with its supervisor, one
/// that no supervisor started, and one that is gone.
#[must_use]
pub fn orphaned(pid: u32) -> Option<SupervisorLink> {
    let link = SupervisorLink::of_process(pid)?;
    (parent_of(pid)? != link.pid()).then_some(link)
}

/// The environment variable that switches the journal off (`off`) or on (`on`, the default):
/// without it a run cannot be replayed, and its 1 kHz path publishes a little less.
pub const JOURNAL_ENV: &str = "ANTHROB_JOURNAL";

/// Whether the journal is on, from [`JOURNAL_ENV`].
fn journal_on() -> Result<bool, StartError> {
    match std::env::var(JOURNAL_ENV).as_deref() {
        Err(_) | Ok("on") => Ok(true),
        Ok("off") => Ok(false),
        Ok(other) => Err(StartError::Journal(other.to_owned())),
    }
}

/// Why a process could not start its shell.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("{JOURNAL_ENV}={0:?}: expected `on` or `off`")]
    Journal(String),
    #[error(transparent)]
    Supervisor(#[from] SupervisorEnvError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error(transparent)]
    Claim(#[from] crate::claim::ClaimError),
}

impl StartError {
    /// As a binary's error: the environment's values are its user's input (exit 2), the
    /// shared memory and a name already taken are not (exit 1).
    #[must_use]
    pub fn into_exit(self) -> anyhow::Error {
        match self {
            Self::Journal(_) | Self::Supervisor(_) => exit_status::bad_input(self),
            Self::Runtime(_) | Self::Claim(_) => anyhow::Error::new(self),
        }
    }
}

/// How this process watches its supervisor, if one started it (for a core's configuration).
pub fn supervision() -> Result<Option<Supervision>, SupervisorEnvError> {
    Ok(SupervisorLink::from_env()?.map(|l| l.supervision))
}

/// A process's heartbeat period.
pub const HEARTBEAT_PERIOD: Duration =
    Duration::from_nanos(shared_types::processes::HEARTBEAT_PERIOD_NS);

/// The longest an idle loop sleeps before it looks again (for SIGTERM).
pub const IDLE: Duration = Duration::from_millis(10);

/// Whether a process sends heartbeats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Beats {
    /// Every [`HEARTBEAT_PERIOD`], and at once when its alarm changes.
    Periodic,
    /// None (the supervisor: its status is its sign of life).
    None,
}

/// A running process: its node, its heartbeat, its name.
#[derive(Debug)]
pub struct Shell {
    pub rt: Runtime,
    pub beacon: Beacon,
    name: String,
    supervisor: Option<SupervisorLink>,
    /// Its death was seen (and told).
    supervisor_gone: bool,
    /// Its identity on the system, held while it lives.
    _claim: crate::claim::Claim,
    /// Its log lines for recorders (`log`).
    log: Publisher<ipc::Service, shared_types::LogLine, ()>,
    /// What its core was handed, for recorders (`journal`): a replay's script.
    pub journal: cores::journal::Journal,
    journal_out: Option<Publisher<ipc::Service, shared_types::JournalBatch, ()>>,
    /// Its start (kept while it lives: a sample goes with its publisher's memory); a
    /// visitor has none.
    _start: Option<Publisher<ipc::Service, shared_types::ProcessStart, ()>>,
    /// When it started (CLOCK_MONOTONIC): the time a core that takes one is made with.
    started_ns: u64,
}

static LOGGING: std::sync::Once = std::sync::Once::new();

/// The process's log lines go through `tracing`, each with its UTC time and level: info to
/// stdout, warnings and errors to stderr. Other crates' lines (Zenoh's, in the tunnel) only
/// when they are errors. Set up once, by the first line said (or here).
pub fn init_logging() {
    use tracing_subscriber::filter::{LevelFilter, Targets};
    use tracing_subscriber::fmt::writer::MakeWriterExt as _;
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    LOGGING.call_once(|| {
        let writer = std::io::stderr
            .with_max_level(tracing::Level::WARN)
            .or_else(std::io::stdout);
        let ours = Targets::new()
            .with_target(
                module_path!().split("::").next().unwrap_or("runtime"),
                LevelFilter::TRACE,
            )
            .with_default(LevelFilter::ERROR);
        // another subscriber set before (a test's) keeps its place
        let _ = tracing_subscriber::fmt()
            .with_writer(writer)
            .with_ansi(false)
            .with_target(false)
            .finish()
            .with(ours)
            .try_init();
    });
}

/// Says a line with the process's name; a closed pipe or a full disk loses the line, never
/// the process.
pub fn say(name: &str, log: &Log) {
    init_logging();
    match log.level {
        Level::Info => tracing::info!("{name}: {}", log.text),
        Level::Warn => tracing::warn!("{name}: {}", log.text),
        Level::Error => tracing::error!("{name}: {}", log.text),
    }
}

/// A log line of process `name` for recorders (the `log` topic), said now.
#[must_use]
pub fn log_line(name: &str, log: &Log) -> shared_types::LogLine {
    shared_types::LogLine {
        time_ns: crate::monotonic_ns(),
        level: log.level.code(),
        name: shared_types::text_field(name),
        text: shared_types::text_field(&log.text),
    }
}

impl Shell {
    /// The process `name` of the system `prefix`: its node (with the real-time settings of
    /// `ANTHROB_RT` applied), its heartbeat and its supervisor (of [`SUPERVISOR_ENV`]).
    pub fn start(name: &str, prefix: &str) -> Result<Self, StartError> {
        // one process per identity: a second `name` on this system is refused before it
        // opens anything
        let claim = crate::claim::Claim::take(prefix, name)?;
        Self::start_claimed(claim, name, prefix, Beats::Periodic)
    }

    /// [`Self::start`] for a process that took its identity claim before (the supervisor: a
    /// second one is refused before it makes its run's folder), with its heartbeats or none.
    pub fn start_claimed(
        claim: crate::claim::Claim,
        name: &str,
        prefix: &str,
        beats: Beats,
    ) -> Result<Self, StartError> {
        Self::open(claim, name, prefix, beats, false)
    }

    /// The shell of a visitor of the system `prefix` (the recorder, the tunnel: `tool-*`, not
    /// one of its processes): no journal, no start for a replay to build from, its heartbeats
    /// or none (the robot's tunnel beats: a remote host hears its link by it); its log lines
    /// published as a process's are.
    pub fn visit(
        claim: crate::claim::Claim,
        name: &str,
        prefix: &str,
        beats: Beats,
    ) -> Result<Self, StartError> {
        Self::open(claim, name, prefix, beats, true)
    }

    fn open(
        claim: crate::claim::Claim,
        name: &str,
        prefix: &str,
        beats: Beats,
        visitor: bool,
    ) -> Result<Self, StartError> {
        let supervisor = if visitor {
            None
        } else {
            SupervisorLink::from_env()?
        };
        let journal_on = !visitor && journal_on()?;
        let rt = Runtime::new(name, prefix)?;
        let beacon = match beats {
            Beats::Periodic => Beacon::new(&rt, name, HEARTBEAT_PERIOD)?,
            Beats::None => Beacon::silent(name),
        };
        let log = rt.publisher(shared_types::LOG)?;
        let journal_out = if visitor {
            None
        } else {
            Some(rt.publisher(shared_types::JOURNAL)?)
        };
        init_logging();
        let started_ns = monotonic_ns();
        let pid = std::process::id();
        // what a replay builds its core from: the command line and the supervisor's link
        let args: Vec<String> = std::env::args().skip(1).collect();
        let start = shared_types::ProcessStart::new(
            name,
            pid,
            started_ns,
            supervisor.map(|l| shared_types::StartedBy {
                status_timeout_ns: l.supervision.status_timeout_ns,
                supervisor_pid: l.supervision.supervisor_pid,
                system_cycle: l.supervision.system_cycle,
            }),
            &args,
        );
        let start_out = if visitor {
            None
        } else {
            let out = rt.publisher(shared_types::PROCESS_STARTS)?;
            let _ = out.send_copy(start);
            Some(out)
        };
        Ok(Self {
            rt,
            beacon,
            name: name.to_owned(),
            supervisor,
            supervisor_gone: false,
            _claim: claim,
            log,
            journal: {
                let mut j = cores::journal::Journal::new(name, pid);
                j.set_on(journal_on);
                j
            },
            journal_out,
            _start: start_out,
            started_ns,
        })
    }

    /// What it started with beyond its command line (what its core is built with; a replay
    /// reads the same from its `ProcessStart`).
    #[must_use]
    pub fn started(&self) -> cores::journal::Started {
        cores::journal::Started {
            pid: std::process::id(),
            time_ns: self.started_ns,
            supervision: self.supervisor.map(|l| l.supervision),
        }
    }

    /// Publishes the journal's full batches (after the cycle's outputs: off its path). A batch
    /// that cannot be published is lost, never the process; its number shows the gap.
    pub fn publish_journal(&mut self) {
        while let Some(batch) = self.journal.poll_batch() {
            if let Some(out) = &self.journal_out {
                let _ = out.send_copy(batch);
            }
        }
    }

    /// True once, when the supervisor that started this process is first seen gone (a
    /// re-parenting: one system call, for every wake-up); the core is then told
    /// (`Core::handle_supervisor_gone`).
    pub fn supervisor_died(&mut self) -> bool {
        if self.supervisor_gone || !self.supervisor.is_some_and(|l| l.is_gone()) {
            return false;
        }
        self.supervisor_gone = true;
        true
    }

    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    /// False once the process was asked to terminate (SIGINT, SIGTERM).
    #[must_use]
    pub fn keep_running(&self) -> bool {
        self.rt.keep_running()
    }

    /// A log line, with the process's name: said, and published for recorders (a line that
    /// cannot be published is lost, never the process).
    pub fn say(&self, log: &Log) {
        say(&self.name, log);
        let _ = self.log.send_copy(log_line(&self.name, log));
    }

    /// A line of text on stdout.
    pub fn print(&self, text: &str) {
        let _ = writeln!(std::io::stdout().lock(), "{text}");
    }

    /// Publishes the rest of the journal (the core is done: nothing more is written to it).
    /// A shell that lingers before its end flushes first, so that recorders drain the last
    /// batch while its publisher is still there (a batch not yet taken when the process ends
    /// is lost with it).
    pub fn flush_journal(&mut self) {
        for batch in self.journal.flush() {
            if let Some(out) = &self.journal_out {
                let _ = out.send_copy(batch);
            }
        }
    }

    /// The last heartbeat, with the final figures, the rest of the journal, and the core's
    /// summary lines.
    pub fn finish(&mut self, status: &Status, summary: &[String]) {
        self.beacon.publish(status);
        self.flush_journal();
        let lost = self.journal.lost_batches();
        if lost > 0 {
            self.print(&format!(
                "{}: {lost} journal batches dropped before they were published (more than {} filled between two wake-ups): a replay stops at the first",
                self.name,
                cores::journal::READY_BATCHES
            ));
        }
        for line in summary {
            self.print(line);
        }
    }
}

macro_rules! any_port {
    ($($variant:ident / $message:ident ($ty:ty) = $topic:ident, $wrap:expr;)*) => {
        /// A subscriber of any topic of the system's messages (with the allocation its
        /// messages are received into, for the ones behind an `Arc`).
        #[allow(clippy::large_enum_variant, reason = "one per topic, made once")]
        enum AnySubscriber {
            $($variant(crate::SubscriberWithSenders<$ty>, Keep<$ty>),)*
        }

        /// A publisher on any topic of the system's messages.
        #[allow(clippy::large_enum_variant, reason = "one per topic, made once")]
        enum AnyPublisher {
            $($variant(Publisher<ipc::Service, $ty, ()>),)*
        }

        fn subscriber(
            rt: &Runtime,
            topic: Topic,
            depth: Depth,
        ) -> Result<Option<AnySubscriber>, RuntimeError> {
            Ok(Some(match topic {
                $(Topic::$variant => AnySubscriber::$variant(
                    crate::SubscriberWithSenders::open(rt, shared_types::$topic, depth)?,
                    Keep(None),
                ),)*
            }))
        }

        fn publisher(rt: &Runtime, topic: Topic) -> Result<Option<AnyPublisher>, RuntimeError> {
            Ok(Some(match topic {
                $(Topic::$variant => AnyPublisher::$variant(rt.publisher(shared_types::$topic)?),)*
            }))
        }

        impl AnySubscriber {
            /// The next message and who published it.
            fn receive(&mut self) -> Result<Option<(Message, Sender)>, String> {
                match self {
                    $(Self::$variant(s, keep) => Ok(s
                        .receive()
                        .map_err(|e| e.to_string())?
                        .map(|(m, sender)| (($wrap)(keep, *m), sender))),)*
                }
            }
        }

        impl AnyPublisher {
            /// Publishes `message` if it is of this publisher's topic.
            fn publish(&self, message: &Message) -> Result<bool, String> {
                match (self, message) {
                    $((Self::$variant(p), Message::$message(m)) => {
                        p.send_copy(deref(m)).map_err(|e| format!("{e:?}"))?;
                        Ok(true)
                    })*
                    _ => Ok(false),
                }
            }
        }
    };
}

/// The allocation a topic's messages behind an `Arc` are received into: filled again while
/// the core that took the last one has let go of it (`shared_types::refill`).
struct Keep<T>(Option<std::sync::Arc<T>>);

impl<T: Copy> Keep<T> {
    fn wrap(&mut self, value: T) -> std::sync::Arc<T> {
        if let Some(slot) = &mut self.0 {
            shared_types::refill(slot, value)
        } else {
            let a = std::sync::Arc::new(value);
            self.0 = Some(std::sync::Arc::clone(&a));
            a
        }
    }
}

/// A message's payload by value (boxed ones unboxed).
trait Payload<T: Copy> {
    fn value(&self) -> T;
}

impl<T: Copy> Payload<T> for T {
    fn value(&self) -> T {
        *self
    }
}

impl<T: Copy> Payload<T> for Box<T> {
    fn value(&self) -> T {
        **self
    }
}

impl<T: Copy> Payload<T> for std::sync::Arc<T> {
    fn value(&self) -> T {
        **self
    }
}

fn deref<T: Copy, P: Payload<T>>(p: &P) -> T {
    p.value()
}

// Topic variant (payload type) = topic constant, how a received sample becomes a message
any_port! {
    MuscleSensors / MuscleSensors(shared_types::MuscleSensors) = MUSCLE_SENSORS, |k: &mut Keep<_>, m| Message::MuscleSensors(k.wrap(m));
    Mocap / Mocap(shared_types::MocapFrame) = MOCAP, |_: &mut Keep<_>, m| Message::Mocap(m);
    JointState / JointState(shared_types::JointState) = JOINT_STATE, |_: &mut Keep<_>, m| Message::JointState(m);
    Reference / Reference(shared_types::Reference) = REFERENCE, |_: &mut Keep<_>, m| Message::Reference(m);
    MuscleReferences / MuscleReferences(shared_types::MuscleReferences) = MUSCLE_REFERENCES, |k: &mut Keep<_>, m| Message::MuscleReferences(k.wrap(m));
    MuscleCommands / MuscleCommand(shared_types::MuscleCommand) = MUSCLE_COMMANDS, |_: &mut Keep<_>, m| Message::MuscleCommand(m);
    Heartbeat / Heartbeat(shared_types::Heartbeat) = HEARTBEAT, |_: &mut Keep<_>, m| Message::Heartbeat(m);
    SupervisorStatus / SupervisorStatus(shared_types::SupervisorStatus) = SUPERVISOR_STATUS, |k: &mut Keep<_>, m| Message::SupervisorStatus(k.wrap(m));
    SupervisorEvents / SupervisorEvent(shared_types::SupervisorEvent) = SUPERVISOR_EVENTS, |_: &mut Keep<_>, m| Message::SupervisorEvent(m);
    Faults / Fault(shared_types::FaultRequest) = FAULTS, |_: &mut Keep<_>, m| Message::Fault(m);
    DriverStatus / DriverStatus(shared_types::DriverStatus) = DRIVER_STATUS, |_: &mut Keep<_>, m| Message::DriverStatus(m);
    AdaptiveWeights / AdaptiveWeights(shared_types::AdaptiveWeights) = ADAPTIVE_WEIGHTS, |_: &mut Keep<_>, m| Message::AdaptiveWeights(Box::new(m));
    WeightsCheckpoint / WeightsCheckpoint(shared_types::AdaptiveWeights) = WEIGHTS_CHECKPOINT, |_: &mut Keep<_>, m| Message::WeightsCheckpoint(Box::new(m));
    BusStatus / BusStatus(shared_types::BusStatus) = BUS_STATUS, |_: &mut Keep<_>, m| Message::BusStatus(m);
    Truth / Truth(shared_types::Truth) = TRUTH, |k: &mut Keep<_>, m| Message::Truth(k.wrap(m));
    RecorderProgress / RecorderProgress(shared_types::RecorderProgress) = RECORDER_PROGRESS, |_: &mut Keep<_>, m| Message::RecorderProgress(m);
    Log / Log(shared_types::LogLine) = LOG, |_: &mut Keep<_>, m| Message::Log(Box::new(m));
    Journal / Journal(shared_types::JournalBatch) = JOURNAL, |_: &mut Keep<_>, m| Message::Journal(Box::new(m));
    ProcessStarts / ProcessStart(shared_types::ProcessStart) = PROCESS_STARTS, |_: &mut Keep<_>, m| Message::ProcessStart(Box::new(m));
    CycleTimes / CycleTimes(shared_types::CycleTimes) = CYCLE_TIMES, |k: &mut Keep<_>, m| Message::CycleTimes(k.wrap(m));
    LengthSamples / LengthSample(shared_types::LengthSample) = LENGTH_SAMPLES, |k: &mut Keep<_>, m| Message::LengthSample(k.wrap(m));
    LinkStatus / LinkStatus(shared_types::LinkStatus) = LINK_STATUS, |_: &mut Keep<_>, m| Message::LinkStatus(m);
    RemoteRequests / RemoteRequest(shared_types::RemoteRequest) = REMOTE_REQUESTS, |_: &mut Keep<_>, m| Message::RemoteRequest(m);
    RemoteResponses / RemoteResponse(shared_types::RemoteResponse) = REMOTE_RESPONSES, |_: &mut Keep<_>, m| Message::RemoteResponse(Box::new(m));
    CanBus / CanFrame(shared_types::CanFrame) = CAN_BUS, |_: &mut Keep<_>, m| Message::CanFrame(m);
}

/// Every message of some topics, from one runtime's services to another's: the tunnel's
/// copies between the system's topics and the link's ([`crate::ServiceRoot`]). A message
/// that cannot be published is counted, never the copier's end.
pub struct Mirror {
    pairs: Vec<(Topic, AnySubscriber, AnyPublisher)>,
    moved: u64,
    lost: u64,
}

impl core::fmt::Debug for Mirror {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Mirror")
            .field(
                "topics",
                &self.pairs.iter().map(|(t, ..)| t).collect::<Vec<_>>(),
            )
            .field("moved", &self.moved)
            .finish_non_exhaustive()
    }
}

impl Mirror {
    /// Copies of `topics` from `from`'s services to `to`'s (every sample: subscribed at a
    /// recorder's depth).
    ///
    /// # Errors
    /// A port cannot be had, or a topic is the emulated bus's (its frames are no message).
    pub fn open(from: &Runtime, to: &Runtime, topics: &[Topic]) -> Result<Self, RuntimeError> {
        let mut pairs = Vec::with_capacity(topics.len());
        for &t in topics {
            let (Some(s), Some(p)) = (subscriber(from, t, Depth::Recorder)?, publisher(to, t)?)
            else {
                return Err(service_error(t, "the bus's frames are not mirrored".into()));
            };
            pairs.push((t, s, p));
        }
        Ok(Self {
            pairs,
            moved: 0,
            lost: 0,
        })
    }

    /// Moves every message waiting, each shown to `seen` first; how many it moved.
    ///
    /// # Errors
    /// A subscription cannot be read.
    pub fn pump(&mut self, mut seen: impl FnMut(&Message)) -> Result<usize, RuntimeError> {
        let mut n = 0;
        for (topic, s, p) in &mut self.pairs {
            while let Some((m, _)) = s.receive().map_err(|e| service_error(*topic, e))? {
                seen(&m);
                match p.publish(&m) {
                    Ok(true) => n += 1,
                    _ => self.lost += 1,
                }
            }
        }
        self.moved += n as u64;
        Ok(n)
    }

    /// Messages moved so far.
    #[must_use]
    pub fn moved(&self) -> u64 {
        self.moved
    }

    /// Messages that could not be published on the far side so far.
    #[must_use]
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

/// The ports of a core: a subscriber per topic it takes, a publisher per topic it publishes.
pub struct Ports {
    inputs: Vec<(Topic, Option<AnySubscriber>)>,
    outputs: Vec<AnyPublisher>,
}

impl core::fmt::Debug for Ports {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Ports")
            .field(
                "inputs",
                &self.inputs.iter().map(|(t, _)| t).collect::<Vec<_>>(),
            )
            .finish_non_exhaustive()
    }
}

fn service_error(topic: Topic, message: String) -> RuntimeError {
    RuntimeError::Service {
        service: topic.spec().name.to_owned(),
        message,
    }
}

impl Ports {
    /// Subscriptions to `topics` only, buffering as `depth` says (a recorder, a watcher: it
    /// publishes nothing).
    pub fn subscribing(rt: &Runtime, topics: &[Topic], depth: Depth) -> Result<Self, RuntimeError> {
        let mut inputs = Vec::new();
        for &t in topics {
            inputs.push((t, subscriber(rt, t, depth)?));
        }
        Ok(Self {
            inputs,
            outputs: Vec::new(),
        })
    }

    /// Opens the ports of `core`'s topics.
    pub fn of(rt: &Runtime, core: &dyn Core) -> Result<Self, RuntimeError> {
        Self::open(rt, core.inputs(), core.outputs(), Depth::Control)
    }

    /// Subscriptions to `inputs`, buffering as `depth` says, and publishers on `outputs`
    /// (before the core that uses them is made).
    pub fn open(
        rt: &Runtime,
        inputs: &[Topic],
        outputs: &[Topic],
        depth: Depth,
    ) -> Result<Self, RuntimeError> {
        let mut ports = Self::subscribing(rt, inputs, depth)?;
        for &t in outputs {
            ports.outputs.extend(publisher(rt, t)?);
        }
        Ok(ports)
    }

    /// Closes the subscriptions the core no longer takes.
    pub fn close_unused<C: Core + ?Sized>(&mut self, core: &C) {
        for (topic, sub) in &mut self.inputs {
            if sub.is_some() && !core.takes(*topic) {
                *sub = None;
            }
        }
    }

    /// The next message waiting on `topic`, with who published it (none: none waits, or the
    /// topic is not subscribed).
    ///
    /// # Errors
    /// The subscription cannot be read.
    pub fn next(&mut self, topic: Topic) -> Result<Option<(Message, Sender)>, RuntimeError> {
        for (t, sub) in &mut self.inputs {
            if *t == topic
                && let Some(s) = sub.as_mut()
            {
                return s.receive().map_err(|e| service_error(topic, e));
            }
        }
        Ok(None)
    }

    /// Publishes a message on its topic.
    pub fn publish(&self, message: &Message) -> Result<(), RuntimeError> {
        for p in &self.outputs {
            if p.publish(message)
                .map_err(|e| service_error(message.topic(), e))?
            {
                return Ok(());
            }
        }
        Err(service_error(
            message.topic(),
            "the core publishes on a topic it did not declare".into(),
        ))
    }
}

/// The exit code of a core's ending: 0 when done, 1 when it failed (said on stderr).
#[must_use]
pub fn exit_code(shell: &Shell, exit: &Exit) -> std::process::ExitCode {
    exit_status(shell, exit).into()
}

/// The exit status of a core's end: done, or failed with its reason said; interrupted when a
/// SIGINT or SIGTERM ended it before its end.
#[must_use]
pub fn exit_status(shell: &Shell, exit: &Exit) -> exit_status::ExitStatus {
    match exit {
        Exit::Done => exit_status::ExitStatus::Done,
        Exit::Failed(why) => {
            shell.say(&Log {
                level: Level::Error,
                text: why.clone(),
            });
            if shell.keep_running() {
                exit_status::ExitStatus::Failed
            } else {
                exit_status::ExitStatus::Interrupted
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_running_process_is_not_exiting_and_a_gone_one_neither() {
        assert!(!exiting(std::process::id()));
        assert!(parent_of(std::process::id()).is_some());
        // no such process (pid_max is at most 2^22)
        assert!(!exiting(u32::MAX - 1));
        assert_eq!(parent_of(u32::MAX - 1), None);
    }

    #[test]
    fn the_supervisor_link_round_trips_through_its_variable() {
        let link = SupervisorLink {
            supervision: Supervision {
                status_timeout_ns: 250 * cores::MS,
                supervisor_pid: 4242,
                system_cycle: 1234,
            },
        };
        assert_eq!(
            link.to_env(),
            "pid=4242 status_timeout_ms=250 system_cycle=1234"
        );
        assert_eq!(SupervisorLink::parse(&link.to_env()), Ok(link));
        // the order of the fields does not matter, spaces neither; no cycle: the first
        assert_eq!(
            SupervisorLink::parse("  system_cycle=1234 status_timeout_ms=250   pid=4242 "),
            Ok(link)
        );
        assert_eq!(
            SupervisorLink::parse("status_timeout_ms=250 pid=4242")
                .map(|l| l.supervision.system_cycle),
            Ok(0)
        );
    }

    #[test]
    fn a_malformed_supervisor_variable_is_refused_with_its_reason() {
        for (text, why) in [
            ("", "no `pid`"),
            ("4242", "`4242` is not key=value"),
            ("pid=4242", "no `status_timeout_ms`"),
            ("pid=x status_timeout_ms=250", "`pid` is not a whole number"),
            (
                "pid=-3 status_timeout_ms=250",
                "`pid` is not a whole number",
            ),
            ("pid=1 status_timeout_ms=250", "1 is not a supervisor's pid"),
            (
                "pid=99999999999 status_timeout_ms=250",
                "is not a supervisor's pid",
            ),
            ("pid=7 pid=8 status_timeout_ms=250", "`pid` given twice"),
            (
                "pid=7 status_timeout_ms=10",
                "a status timeout of 10 ms (at least 60 ms)",
            ),
            (
                "pid=7 status_timeout_ms=99999999999999999",
                "at least 60 ms",
            ),
            (
                "pid=7 status_timeout_ms=250 colour=red",
                "unknown key `colour`",
            ),
        ] {
            let e = SupervisorLink::parse(text).expect_err(text).to_string();
            assert!(
                e.contains(why) && e.contains(SUPERVISOR_ENV),
                "{text:?}: {e}"
            );
        }
    }

    #[test]
    fn a_process_is_an_orphan_when_its_supervisor_is_not_its_parent() {
        let me = std::process::id();
        assert_eq!(parent_of(me), Some(std::os::unix::process::parent_id()));
        assert_eq!(parent_of(u32::MAX), None, "no such process");
        // a child started with a link to a supervisor that is not its parent (this test's
        // process is): an orphan; started with a link to its parent: none
        let child = |supervisor: u32| {
            std::process::Command::new("sleep")
                .arg("5")
                .env(
                    SUPERVISOR_ENV,
                    SupervisorLink {
                        supervision: Supervision::by(supervisor),
                    }
                    .to_env(),
                )
                .spawn()
                .unwrap()
        };
        let mut orphan = child(me + 1);
        let mut watched = child(me);
        let read = |pid| {
            // the environment is the child's once it has exec'd
            let t = std::time::Instant::now();
            while SupervisorLink::of_process(pid).is_none() && t.elapsed().as_secs() < 5 {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
        };
        read(orphan.id());
        read(watched.id());
        assert_eq!(orphaned(orphan.id()).map(|l| l.pid()), Some(me + 1));
        assert_eq!(orphaned(watched.id()), None);
        assert_eq!(orphaned(me), None, "started by no supervisor");
        for c in [&mut orphan, &mut watched] {
            c.kill().unwrap();
            c.wait().unwrap();
        }
        assert_eq!(orphaned(orphan.id()), None, "gone");
    }

    #[test]
    fn a_supervisor_that_is_not_the_parent_is_gone() {
        let parent = std::os::unix::process::parent_id();
        let link = |pid| SupervisorLink {
            supervision: Supervision::by(pid),
        };
        assert!(!link(parent).is_gone());
        assert!(link(parent + 1).is_gone());
    }
}
