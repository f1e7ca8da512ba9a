//! The supervisor: it starts every process of a deployment, follows them from their
//! heartbeats and exits, restarts the ones that may be restarted, keeps the system's safety
//! state, answers requests, and stops the system when the run completes, a process fails, on a
//! stop request or when it is interrupted.
//!
//! [`SupervisorCore`] composes the pure parts: the [`safety::SafetyMachine`] (every transition
//! with its reason, said, logged on `supervisor_events` and published at once), the
//! [`restart::RestartTracker`] of each process (backoff, budget), the [`table::ProcessTable`]
//! (heartbeats from the pid it started only, stalls). It asks its shell to spawn and signal
//! processes by their index in the deployment and is told what became of them.
//!
//! Stopping goes in two waves: every process but the first in reverse start order, then the
//! first (the simulated robot), so that the robot's side sees what a real robot would, its
//! commands stopping and its drivers' watchdogs cutting. A process that has not exited
//! `stop_timeout` after SIGTERM is killed.

pub mod deployment;
pub mod restart;
pub mod safety;
pub mod start;
pub mod table;

use shared_types::{
    AdaptiveWeights, Alarm, Command, ControlRequest, ControlResponse, ControllerKind, EventKind,
    Heartbeat, Message, ProcessKind, ProcessName, SafetyState, SupervisorEvent, SupervisorStatus,
    Topic, text_field,
};

pub use crate::host::{ExitStatus, HostEvent};
pub use deployment::{Deployment, Overrides, ProcessSpec, substitute};
pub use restart::{Decision, RestartPolicy, RestartTracker};
pub use safety::{Event, Refusal, SafetyMachine, Transition};
pub use table::{ProcessCondition, ProcessRow, ProcessTable, SILENT_FOR_RESUME_NS};

use crate::{Core, Exit, Level, MS, Nanos, Outbox, Output, Sender, Signal, Status};

/// Impostors told of by an event (each once); more are only counted.
const IMPOSTORS_TOLD: usize = 16;

/// After the supervisor's own silence, how long a resume waits for its processes' news of it:
/// two and a half of their heartbeat periods (100 ms), so that every process has said how it
/// took the silence (an exit, an alarm) before the system may run again.
pub const NEWS_AFTER_SILENCE_NS: Nanos = 250 * MS;

/// Why the run ended.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// The process that completes the run (the gateway) did so.
    Completed,
    /// SIGINT or SIGTERM to the supervisor.
    Interrupted,
    /// A stop request.
    Stopped,
    /// A fault: why.
    Failed(String),
}

/// A run's report (`processes.json`): what ran, how it ended, every process's figures. The
/// supervisor writes it and every reader reads it through this type ([`RunReport::to_json`],
/// [`RunReport::from_json`]); `schema` says which version of it a file is.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RunReport {
    /// [`RunReport::SCHEMA`] when written by this version.
    pub schema: u32,
    pub deployment: std::path::PathBuf,
    pub prefix: String,
    pub robot: std::path::PathBuf,
    pub model: std::path::PathBuf,
    pub gains: std::path::PathBuf,
    pub trajectory: std::path::PathBuf,
    pub controller: ControllerKind,
    pub mode: String,
    pub bus: String,
    pub cycles: u64,
    pub wall_s: f64,
    /// How the run ended; none in the snapshots written while it goes on (a run killed with
    /// everything it started leaves its last one).
    pub ending: Option<Ending>,
    /// Dead nodes whose resources were removed after the stop.
    pub cleaned_after_stop: Vec<String>,
    /// Files of the system left in /dev/shm after the stop (none after a clean one).
    pub leftover_files: Vec<String>,
    pub processes: Vec<ProcessRow>,
}

impl RunReport {
    /// The report of the run of `dep` that `core` supervises, `wall_s` into it; `ending`:
    /// none for a snapshot; `cleaned_after_stop`, `leftover_files`: what the stop found.
    #[must_use]
    pub fn of(
        dep: &Deployment,
        core: &SupervisorCore,
        wall_s: f64,
        ending: Option<Ending>,
        cleaned_after_stop: Vec<String>,
        leftover_files: Vec<String>,
    ) -> Self {
        Self {
            schema: Self::SCHEMA,
            deployment: dep.file.clone(),
            prefix: dep.system.prefix.clone(),
            robot: dep.system.robot.clone(),
            model: dep.system.model.clone(),
            gains: dep.system.gains.clone(),
            trajectory: dep.system.trajectory.clone(),
            controller: core.controller(),
            mode: dep.system.mode.clone(),
            bus: dep.system.bus.clone(),
            cycles: dep.cycles,
            wall_s,
            ending,
            cleaned_after_stop,
            leftover_files,
            processes: core.table().rows().to_vec(),
        }
    }
}

/// Why a `processes.json` cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("not JSON of a run's report: {0}")]
    Json(#[from] serde_json::Error),
    #[error(
        "no schema version: written before processes.json was versioned (this build reads \
         version {})",
        RunReport::SCHEMA
    )]
    Unversioned,
    #[error(
        "schema version {found}, this build reads version {}",
        RunReport::SCHEMA
    )]
    Version { found: u64 },
}

impl RunReport {
    /// The version of `processes.json` this build writes and reads. A change of a field's
    /// name, type or meaning is a new version.
    pub const SCHEMA: u32 = 1;

    /// As `processes.json` holds it.
    ///
    /// # Errors
    /// Never for a report the supervisor makes (its paths are text).
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    /// A report from the text of a `processes.json`, of this build's schema version.
    ///
    /// # Errors
    /// Not JSON, another version, or a field that is not the report's (named by serde).
    pub fn from_json(text: &str) -> Result<Self, ReportError> {
        #[derive(serde::Deserialize)]
        struct Versioned {
            schema: Option<u64>,
        }
        match serde_json::from_str::<Versioned>(text)?.schema {
            None => Err(ReportError::Unversioned),
            Some(v) if v != u64::from(Self::SCHEMA) => Err(ReportError::Version { found: v }),
            Some(_) => Ok(serde_json::from_str(text)?),
        }
    }

    /// How each process ended that did (`exit 0`, `SIGKILL`, ...), by name.
    #[must_use]
    pub fn endings(&self) -> Vec<(&str, &str)> {
        self.processes
            .iter()
            .filter_map(|p| match &p.state {
                table::ProcessCondition::Exited(how) => Some((p.name.as_str(), how.as_str())),
                _ => None,
            })
            .collect()
    }
}

/// How often the supervisor writes its table's snapshot (`processes.json`) while the run goes
/// on, and looks at the cycle latch.
pub const SNAPSHOT_EVERY_NS: Nanos = 1_000_000_000;

/// What the supervisor runs.
#[derive(Debug, Clone)]
pub struct SupervisorConfig {
    pub processes: Vec<ProcessSpec>,
    pub policy: RestartPolicy,
    pub startup_timeout_ns: Nanos,
    pub stop_timeout_ns: Nanos,
    /// A process without a heartbeat this long is stalled.
    pub stall_after_ns: Nanos,
    /// A restarted process without a first heartbeat this long after its start is stalled.
    pub restart_up_within_ns: Nanos,
    /// The status goes out at least this often.
    pub status_every_ns: Nanos,
    pub start_on_request: bool,
    pub controller: ControllerKind,
    /// The run's cycles (for the completion's reason).
    pub cycles: u64,
    /// A status older than this makes the processes it started count it gone.
    pub status_timeout_ns: Nanos,
}

impl SupervisorConfig {
    /// The supervisor of a deployment.
    #[must_use]
    pub fn of(d: &Deployment) -> Self {
        Self {
            processes: d.processes.clone(),
            policy: d.system.restart_policy(),
            startup_timeout_ns: d.system.startup_timeout_ms * MS,
            stop_timeout_ns: d.system.stop_timeout_ms * MS,
            stall_after_ns: shared_types::processes::STALLED_AFTER_NS,
            // a restart loads what a start loads, on a machine that is up: a second at most
            restart_up_within_ns: 1_000 * MS,
            // the processes it started watch it by its status (`crate::watch`)
            status_every_ns: 20 * MS,
            start_on_request: d.start_on_request,
            controller: d.controller,
            cycles: d.cycles,
            status_timeout_ns: d.system.status_timeout_ns(),
        }
    }
}

/// One process of the deployment, as the core follows it.
#[derive(Debug, Clone, Default)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent facts of one process's life"
)]
struct Process {
    /// Spawned and not seen to exit.
    running: bool,
    restarts: RestartTracker,
    /// When a dead process is due to be started again.
    restart_at: Option<Nanos>,
    /// Stopped for a controller switch: started again at once, not a failure.
    switching: bool,
    /// SIGKILL sent while stopping.
    killed: bool,
    /// Started (or tried) before: its next start is a restart, its resources cleaned first.
    started_before: bool,
}

/// Where the supervisor is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Supervising,
    /// Stopping wave `wave` (0: all but the first process, 1: the first), since `since`.
    Stopping {
        wave: u8,
        since: Nanos,
    },
    Finished,
}

/// The supervisor's core.
#[derive(Debug)]
pub struct SupervisorCore {
    config: SupervisorConfig,
    names: Vec<String>,
    processes: Vec<Process>,
    /// Every restart of the system's processes (the system's budget).
    system_restarts: RestartTracker,
    machine: SafetyMachine,
    table: ProcessTable,
    controller: ControllerKind,
    kept_weights: Option<Box<AdaptiveWeights>>,
    /// Heartbeats and weights dropped because another process than the one started under
    /// the name sent them, and the senders told of (a bounded list; beyond it only counted).
    impostor_messages: u64,
    impostors_told: Vec<Sender>,
    events: u64,
    last_status: Option<Nanos>,
    /// After its own silence: until then a resume waits for the processes' news of it.
    news_after_silence_until: Option<Nanos>,
    phase: Phase,
    ending: Option<Ending>,
    /// The cycle latch found removed or replaced (said once).
    latch_lost: bool,
    /// Other processes seen publishing on its status service (said once each).
    foreign_status_publishers: Vec<Sender>,
    /// When the next snapshot of the table is due.
    snapshot_at: Nanos,
    started: Nanos,
    finished: Option<Nanos>,
    out: Outbox,
}

impl SupervisorCore {
    /// A supervisor that starts every process of `config` now.
    #[must_use]
    pub fn new(config: SupervisorConfig, now: Nanos) -> Self {
        let names: Vec<String> = config
            .processes
            .iter()
            .map(|p| p.name.to_string())
            .collect();
        let n = names.len();
        let mut core = Self {
            table: ProcessTable::new(&names, config.stall_after_ns),
            names,
            processes: vec![Process::default(); n],
            system_restarts: RestartTracker::default(),
            machine: SafetyMachine::new(config.start_on_request),
            controller: config.controller,
            kept_weights: None,
            impostor_messages: 0,
            impostors_told: Vec::with_capacity(IMPOSTORS_TOLD),
            events: 0,
            last_status: None,
            news_after_silence_until: None,
            phase: Phase::Supervising,
            ending: None,
            latch_lost: false,
            foreign_status_publishers: Vec::with_capacity(IMPOSTORS_TOLD),
            snapshot_at: now + SNAPSHOT_EVERY_NS,
            started: now,
            finished: None,
            out: Outbox::with_capacity(2 * n + 8),
            config,
        };
        let reason = core.machine.reason().to_owned();
        core.event(EventKind::State, None, &reason, now);
        for i in 0..n {
            core.out.push(Output::Spawn(i));
        }
        core
    }

    /// Process `index` as it is to be started now (a controller switch changes arguments).
    #[must_use]
    pub fn process(&self, index: usize) -> &ProcessSpec {
        &self.config.processes[index]
    }

    #[must_use]
    pub fn process_count(&self) -> usize {
        self.config.processes.len()
    }

    #[must_use]
    pub fn safety_state(&self) -> SafetyState {
        self.machine.state()
    }

    #[must_use]
    pub fn table(&self) -> &ProcessTable {
        &self.table
    }

    /// The system's cycle: the newest the gateway's heartbeat said (0 before one). A process
    /// started now is told it; the status carries it.
    #[must_use]
    pub fn system_cycle(&self) -> u64 {
        let gateway = ProcessName::of(ProcessKind::Gateway).to_string();
        self.table
            .rows()
            .iter()
            .find(|r| r.name == gateway)
            .map_or(0, |r| r.cycle)
    }

    #[must_use]
    pub fn controller(&self) -> ControllerKind {
        self.controller
    }

    /// Why the run ended, once it has.
    #[must_use]
    pub fn ending(&self) -> Option<&Ending> {
        self.ending.as_ref()
    }

    /// How long the run took (to now while it lasts).
    #[must_use]
    pub fn wall_ns(&self, now: Nanos) -> Nanos {
        self.finished.unwrap_or(now).saturating_sub(self.started)
    }

    /// Whether every process has exited after the stop.
    #[must_use]
    pub fn is_finished(&self) -> bool {
        self.phase == Phase::Finished
    }

    /// An entry of the event log, published on `supervisor_events`: `kind`, about
    /// `process`, in the state the system is in now, with its particulars.
    fn event(&mut self, kind: EventKind, process: Option<ProcessName>, detail: &str, now: Nanos) {
        self.events += 1;
        let e = SupervisorEvent::new(
            self.events,
            now,
            kind,
            process,
            self.machine.state(),
            detail,
        );
        self.out.publish(Message::SupervisorEvent(e));
    }

    /// An event, said in its words too.
    fn say(
        &mut self,
        level: Level,
        kind: EventKind,
        process: Option<ProcessName>,
        detail: &str,
        now: Nanos,
    ) {
        self.event(kind, process, detail, now);
        let words = SupervisorEvent::words_of(Ok(kind), process, Ok(self.machine.state()), detail);
        self.out.log(level, &words);
    }

    fn publish_status(&mut self, now: Nanos) {
        self.last_status = Some(now);
        let (processes, process_count) = self.table.statuses(now);
        self.out
            .publish(Message::SupervisorStatus(std::sync::Arc::new(
                SupervisorStatus {
                    cycle: self.system_cycle(),
                    time_ns: now,
                    safety_state: self.machine.state().code(),
                    reason: text_field(self.machine.reason()),
                    controller: self.controller.code(),
                    events: self.events,
                    process_count,
                    processes,
                },
            )));
        self.out.push(Output::StatusPublished);
    }

    /// Takes an event of the safety machine: a transition is said, logged and published at
    /// once (the muscle nodes act on it).
    fn take(&mut self, event: Event, now: Nanos) -> Result<(), Refusal> {
        if let Some(t) = self.machine.on(event)? {
            let level = if t.to == SafetyState::Fault {
                Level::Error
            } else {
                Level::Info
            };
            self.say(level, EventKind::State, None, &t.reason, now);
            self.publish_status(now);
        }
        Ok(())
    }

    /// Its own silence: when its status has been silent beyond the time its processes wait
    /// for it (the supervisor was stopped or starved), they have taken it for gone (their
    /// nodes passive, the high level exiting). The system is safe-stopped, and a resume waits
    /// until their news of it (exits, alarms) has come: the processes are not carried on as
    /// if nothing had happened.
    fn check_own_silence(&mut self, now: Nanos) {
        let Some(last) = self.last_status else { return };
        let silent = now.saturating_sub(last);
        if self.phase != Phase::Supervising || silent <= self.config.status_timeout_ns {
            return;
        }
        let text = format!(
            "the supervisor's status was silent for {} ms (its processes wait {} ms for it)",
            silent / MS,
            self.config.status_timeout_ns / MS
        );
        self.say(Level::Warn, EventKind::Silent, None, &text, now);
        self.news_after_silence_until = Some(now + NEWS_AFTER_SILENCE_NS);
        let _ = self.take(Event::Silent { ms: silent / MS }, now);
        self.publish_status(now);
    }

    /// How long a restarted process has to come up (none while the system is starting: its
    /// startup timeout holds then).
    fn come_up_within(&self) -> Option<Nanos> {
        (self.machine.state() != SafetyState::Init).then_some(self.config.restart_up_within_ns)
    }

    /// Why a resume cannot be taken now, if it cannot.
    fn resume_blocked(&self, now: Nanos) -> Option<String> {
        let news = self.news_after_silence_until.filter(|&t| now < t).map(|t| {
            format!(
                "the supervisor was silent: its processes' news is awaited for {} ms more",
                (t - now).div_ceil(MS)
            )
        });
        match (news, self.table.resume_blocked(now)) {
            (Some(a), Some(b)) => Some(format!("{a}; {b}")),
            (a, b) => a.or(b),
        }
    }

    /// The run ends: the safety machine's transition, then the stop.
    fn end(&mut self, ending: Ending, now: Nanos) {
        if self.ending.is_some() {
            return;
        }
        let event = match &ending {
            Ending::Completed => Some(Event::Completed {
                cycles: self.config.cycles,
            }),
            Ending::Failed(why) => Some(Event::Failed(why.clone())),
            Ending::Interrupted | Ending::Stopped => None,
        };
        if let Some(e) = event {
            let _ = self.take(e, now);
        }
        self.ending = Some(ending);
        self.begin_wave(0, now);
    }

    fn wave(&self, wave: u8) -> Vec<usize> {
        let n = self.processes.len();
        if wave == 0 {
            (1..n).rev().collect()
        } else {
            (0..n.min(1)).collect()
        }
    }

    fn begin_wave(&mut self, wave: u8, now: Nanos) {
        self.phase = Phase::Stopping { wave, since: now };
        for i in self.wave(wave) {
            let p = &mut self.processes[i];
            p.restart_at = None;
            if p.running {
                self.out.push(Output::Signal(i, Signal::Term));
            }
        }
        self.check_wave(now);
    }

    /// The stop goes on once every process of the wave has exited.
    fn check_wave(&mut self, now: Nanos) {
        let Phase::Stopping { wave, .. } = self.phase else {
            return;
        };
        if self.wave(wave).iter().any(|&i| self.processes[i].running) {
            return;
        }
        if wave == 0 {
            self.begin_wave(1, now);
        } else {
            self.phase = Phase::Finished;
            self.finished = Some(now);
            let exit = match &self.ending {
                Some(Ending::Failed(why)) => Exit::Failed(why.clone()),
                _ => Exit::Done,
            };
            self.out.push(Output::Exit(exit));
        }
    }

    /// Whether process `index`, to be started now ([`Output::Spawn`]), was started before: a
    /// restart, which the shell begins by removing what dead processes left (their shared
    /// memory, sockets and files), and says in [`Self::handle_spawned`]'s `cleaned`.
    #[must_use]
    pub fn cleans_before_spawn(&self, index: usize) -> bool {
        self.processes.get(index).is_some_and(|p| p.started_before)
    }

    /// Whether the table's snapshot (`processes.json`) and the shell's look at what it holds
    /// for the system (the cycle latch, [`Self::handle_latch`]) are due now: once every
    /// [`SNAPSHOT_EVERY_NS`]; true once per period.
    pub fn snapshot_due(&mut self, now: Nanos) -> bool {
        if now < self.snapshot_at {
            return false;
        }
        // a late look is not made up for: the next one a period after it
        let next = self.snapshot_at.saturating_add(SNAPSHOT_EVERY_NS);
        self.snapshot_at = if next > now {
            next
        } else {
            now.saturating_add(SNAPSHOT_EVERY_NS)
        };
        true
    }

    /// What the shell found of the cycle latch: one removed or replaced while the system runs
    /// is a fault (a process restarted now would not hear the system), said once.
    pub fn handle_latch(&mut self, still_there: bool, now: Nanos) {
        if !still_there && !std::mem::replace(&mut self.latch_lost, true) {
            self.handle_fault(
                "the cycle latch was removed or replaced while the system ran: a process restarted now would not hear it".into(),
                now,
            );
        }
    }

    /// The processes that hold a publisher on the supervisor's status service, as the
    /// transport lists them (`own`: this supervisor's pid). Another one (a process that made
    /// the service first, with room for itself) is said once per pid: what it publishes is no
    /// status of this supervisor's, and every process refuses it (`crate::watch`).
    pub fn handle_status_publishers(&mut self, publishers: &[Sender], own: u32, now: Nanos) {
        for &p in publishers {
            if p.is(own)
                || self.foreign_status_publishers.contains(&p)
                || self.foreign_status_publishers.len() >= IMPOSTORS_TOLD
            {
                continue;
            }
            self.foreign_status_publishers.push(p);
            self.say(
                Level::Warn,
                EventKind::ForeignPublisher,
                None,
                &format!("{p} publishes on the supervisor's status service: every process refuses its statuses"),
                now,
            );
        }
    }

    /// Process `index` was started as `pid`; `cleaned`: how many dead nodes' resources the
    /// shell removed first (it says their names).
    pub fn handle_spawned(&mut self, index: usize, pid: u32, cleaned: u32, now: Nanos) {
        self.check_own_silence(now);
        let Some(name) = self.names.get(index).cloned() else {
            return;
        };
        self.processes[index].started_before = true;
        let restart =
            self.processes[index].restarts.recent() > 0 || self.processes[index].switching;
        self.processes[index].running = true;
        self.processes[index].switching = false;
        self.table.on_spawn(&name, pid, now);
        // the new pid goes out at once: the gateway takes a node's commands, and everyone
        // the status's pids, only from the process listed
        self.publish_status(now);
        if restart {
            let detail = format!(
                "pid {pid}; stale resources of {} removed",
                match cleaned {
                    0 => "no node".to_owned(),
                    1 => "1 dead node".to_owned(),
                    n => format!("{n} dead nodes"),
                }
            );
            let process = Some(self.config.processes[index].name);
            self.say(Level::Info, EventKind::Restarted, process, &detail, now);
        }
        if self.phase != Phase::Supervising {
            // started while stopping (a restart in flight): stopped with its wave
            if self.processes[index].running {
                self.out.push(Output::Signal(index, Signal::Term));
            }
        }
    }

    /// Process `index` could not be started (`errno`: the system's error number): a fault of
    /// that process, handled by its policy (at the start: the start failed).
    pub fn handle_spawn_failed(&mut self, index: usize, errno: i32, now: Nanos) {
        self.check_own_silence(now);
        let Some(name) = self.names.get(index).cloned() else {
            return;
        };
        self.processes[index].started_before = true;
        let why = format!(
            "cannot start {name} ({}): {}",
            self.config.processes[index].binary(),
            std::io::Error::from_raw_os_error(errno)
        );
        if self.machine.state() == SafetyState::Init || !self.config.processes[index].restart {
            self.table.on_exit(&name, why.clone());
            self.end(Ending::Failed(why), now);
        } else {
            self.on_death(index, &name, why, now);
        }
    }

    /// A restartable process died (or could not be started): restarted after its backoff, or
    /// its budget is spent.
    fn on_death(&mut self, index: usize, name: &str, how: String, now: Nanos) {
        let policy = self.config.policy;
        let decision = match self.processes[index].restarts.on_death(&policy, now) {
            Decision::RestartAt(t) => {
                if self.system_restarts.on_system_restart(&policy, now) == Decision::Escalate {
                    self.table.on_exit(name, how.clone());
                    self.end(
                        Ending::Failed(format!(
                            "{name} died ({how}) after {} restarts of the system's processes within {} s: the system's restart budget spent",
                            policy.system_budget,
                            policy.window_ns / 1_000_000_000
                        )),
                        now,
                    );
                    return;
                }
                Decision::RestartAt(t)
            }
            d @ Decision::Escalate => d,
        };
        match decision {
            Decision::RestartAt(t) => {
                let detail = format!(
                    "({how}): restart {} in {} ms",
                    self.processes[index].restarts.recent(),
                    (t - now) / MS
                );
                let process = Some(self.config.processes[index].name);
                self.say(Level::Warn, EventKind::Died, process, &detail, now);
                self.table.on_restart_scheduled(name, how);
                self.processes[index].restart_at = Some(t);
            }
            Decision::Escalate => {
                self.table.on_exit(name, how.clone());
                self.end(
                    Ending::Failed(format!(
                        "{name} died ({how}) after {} restarts within {} s: restart budget spent",
                        policy.budget,
                        policy.window_ns / 1_000_000_000
                    )),
                    now,
                );
            }
        }
    }

    /// Process `index` exited.
    pub fn handle_exit(&mut self, index: usize, status: ExitStatus, now: Nanos) {
        self.check_own_silence(now);
        let Some(name) = self.names.get(index).cloned() else {
            return;
        };
        let p = &mut self.processes[index];
        if !p.running {
            return;
        }
        p.running = false;
        let how = status.to_string();
        if self.phase != Phase::Supervising {
            self.table.on_exit(&name, how);
            self.check_wave(now);
            return;
        }
        let spec = &self.config.processes[index];
        let supervised = matches!(
            self.machine.state(),
            SafetyState::Ready | SafetyState::Running | SafetyState::SafeStop
        );
        if self.processes[index].switching {
            // replaced by a controller switch: started again at once with its new law
            self.table.on_restart_scheduled(&name, how);
            self.processes[index].restart_at = Some(now);
        } else if spec.completes_run && status.success() {
            self.table.on_exit(&name, how);
            self.end(Ending::Completed, now);
        } else if spec.restart && supervised {
            self.on_death(index, &name, how, now);
        } else {
            self.table.on_exit(&name, how.clone());
            self.end(
                Ending::Failed(format!("{name} exited unexpectedly ({how})")),
                now,
            );
        }
    }

    /// A fault the shell found in what it holds for the system (e.g. its cycle latch gone):
    /// the system faults and stops.
    pub fn handle_fault(&mut self, why: String, now: Nanos) {
        self.end(Ending::Failed(why), now);
    }

    /// A heartbeat with the process that published it: taken only from the process the
    /// supervisor started under the heartbeat's name (whatever pid the heartbeat says of
    /// itself); another's is dropped and told as an event, once per sender.
    pub fn handle_heartbeat_from(&mut self, beat: &Heartbeat, sender: Sender, now: Nanos) {
        if let Some(pid) = self.table.pid_of(beat.name())
            && !sender.is(pid)
        {
            self.impostor("a heartbeat", beat.name(), pid, sender, now);
            return;
        }
        self.handle_heartbeat(beat, now);
    }

    /// The controller's weights with the process that published them: kept only when the
    /// controller the supervisor started sent them (a restarted controller is handed what the
    /// last one learnt, nobody else's).
    pub fn handle_weights_from(&mut self, weights: &AdaptiveWeights, sender: Sender, now: Nanos) {
        let name = ProcessKind::Controller.binary();
        let pid = self.table.pid_of(name).unwrap_or(0);
        if !sender.is(pid) {
            self.impostor("adaptive weights", name, pid, sender, now);
            return;
        }
        self.handle_weights(weights);
    }

    /// Messages dropped because they did not come from the process started under their name.
    #[must_use]
    pub fn impostor_messages(&self) -> u64 {
        self.impostor_messages
    }

    fn impostor(&mut self, what: &str, name: &str, pid: u32, sender: Sender, now: Nanos) {
        self.check_own_silence(now);
        self.impostor_messages += 1;
        if self.impostors_told.contains(&sender) || self.impostors_told.len() >= IMPOSTORS_TOLD {
            return;
        }
        self.impostors_told.push(sender);
        let text = format!(
            "{what} for {name} from {sender}, not the process started as {name} (pid {pid}): ignored"
        );
        let process = ProcessName::parse(name);
        self.say(Level::Warn, EventKind::Impostor, process, &text, now);
    }

    /// A heartbeat: the table follows it; an alarm in it is a safe stop.
    pub fn handle_heartbeat(&mut self, beat: &Heartbeat, now: Nanos) {
        self.check_own_silence(now);
        if !self.table.on_heartbeat(beat, now) {
            return;
        }
        // the process that completes the run has run its cycles: the run is complete now,
        // before its exit (what follows, e.g. the muscle nodes' alarms at the silence of the
        // cycle it ended, is no news of the run)
        if beat.cycles_run >= self.config.cycles
            && self
                .config
                .processes
                .iter()
                .any(|p| p.completes_run && ProcessName::parse(beat.name()) == Some(p.name))
        {
            self.end(Ending::Completed, now);
            return;
        }
        let alarm = beat.alarm().unwrap_or(Alarm::InvalidInputs);
        if alarm != Alarm::None {
            let _ = self.take(
                Event::Alarm {
                    process: beat.name().to_owned(),
                    what: alarm.name(),
                },
                now,
            );
        }
        self.check_all_up(now);
    }

    fn check_all_up(&mut self, now: Nanos) {
        if self.machine.state() == SafetyState::Init && self.table.not_up().is_empty() {
            let _ = self.take(
                Event::AllUp {
                    processes: self.names.len(),
                    after_ms: now.saturating_sub(self.started) / MS,
                },
                now,
            );
        }
    }

    /// The controller's adaptive weights: the newest is kept for a restarted controller.
    pub fn handle_weights(&mut self, weights: &AdaptiveWeights) {
        **self
            .kept_weights
            .get_or_insert_with(|| Box::new(AdaptiveWeights::empty())) = *weights;
    }

    /// SIGINT or SIGTERM to the supervisor: the system is stopped (a Ctrl-C in the terminal
    /// reaches the children too, and their exits are then no failures).
    pub fn handle_interrupt(&mut self, now: Nanos) {
        self.end(Ending::Interrupted, now);
    }

    /// A request with the process that sent it: the operator's (any process of the user but
    /// the system's own) is answered by `handle_request`; one from a process the supervisor
    /// started is refused (no process of the system commands it: a muscle node asking for a
    /// resume is a fault of that node, not an operator's wish).
    pub fn handle_request_from(
        &mut self,
        request: &ControlRequest,
        sender: Sender,
        now: Nanos,
    ) -> ControlResponse {
        if let Sender::Pid(pid) = sender
            && let Some(name) = self.table.name_of_pid(pid)
        {
            let text = format!(
                "refused: {name} (pid {pid}) is a process of the system; only an operator commands it"
            );
            let process = ProcessName::parse(name);
            self.say(Level::Warn, EventKind::FromProcess, process, &text, now);
            return ControlResponse {
                accepted: false,
                safety_state: self.machine.state().code(),
                text: text_field(&text),
            };
        }
        self.handle_request(request, now)
    }

    /// A safe stop asked for by signal (`SIGUSR1`: the operator's path that needs no slot of
    /// the request port), sent by the process `from` (0: the kernel could not say). Taken as
    /// the request is, and said; one from a process of the system is refused, as its requests
    /// are.
    pub fn handle_safe_stop_signal(&mut self, from: u32, now: Nanos) {
        if let Some(name) = self.table.name_of_pid(from) {
            let text = format!(
                "a safe stop by signal from {name} (pid {from}) refused: a process of the system; only an operator commands it"
            );
            let process = ProcessName::parse(name);
            self.say(Level::Warn, EventKind::FromProcess, process, &text, now);
            return;
        }
        let request = ControlRequest::new(Command::SafeStop, None);
        let answer = self.handle_request(&request, now);
        let text = format!(
            "a safe stop by signal from pid {from}: {}",
            if answer.accepted { "taken" } else { "refused" }
        );
        self.say(Level::Warn, EventKind::SafeStopSignal, None, &text, now);
    }

    /// A request on `supervisor_control`, answered at once.
    pub fn handle_request(&mut self, request: &ControlRequest, now: Nanos) -> ControlResponse {
        self.check_own_silence(now);
        let answer = match request.command() {
            Err(e) => Err(Refusal(e.to_string())),
            Ok(Command::Stop) => self
                .take(Event::StopRequest, now)
                .map(|()| "stopping the system".to_owned()),
            Ok(Command::SafeStop) => self
                .take(Event::SafeStopRequest, now)
                .map(|()| "safe stop: every muscle at its pretension".to_owned()),
            Ok(Command::Resume) => {
                let blocked = self.resume_blocked(now);
                self.take(Event::ResumeRequest { blocked }, now)
                    .map(|()| "resumed".to_owned())
            }
            Ok(Command::SwitchController) => match request.controller() {
                Ok(to) => self.switch_controller(to),
                Err(e) => Err(Refusal(e.to_string())),
            },
            Ok(Command::Start) => self
                .take(Event::StartRequest, now)
                .map(|()| "the run starts".to_owned()),
        };
        let (accepted, text) = match answer {
            Ok(t) => (true, t),
            Err(Refusal(t)) => (false, t),
        };
        let kind = if accepted {
            EventKind::RequestAccepted
        } else {
            EventKind::RequestRefused
        };
        self.event(kind, None, &text, now);
        if self.machine.state() == SafetyState::Done && self.ending.is_none() {
            self.end(Ending::Stopped, now);
        }
        ControlResponse {
            accepted,
            safety_state: self.machine.state().code(),
            text: text_field(&text),
        }
    }

    /// A controller switch (in a safe stop): the controller process is stopped and started
    /// again with the new law; the muscle nodes take their law from the status while
    /// safe-stopped, and every process is started with it from then on.
    fn switch_controller(&mut self, to: ControllerKind) -> Result<String, Refusal> {
        let state = self.machine.state();
        if state != SafetyState::SafeStop {
            return Err(Refusal(format!(
                "a controller switch needs a safe stop first (the system is {state})"
            )));
        }
        if to == self.controller {
            return Err(Refusal(format!("{to} is already running")));
        }
        for (i, p) in self.config.processes.iter_mut().enumerate() {
            let Some(c) = &mut p.controller else {
                continue;
            };
            *c = to;
            if p.name.kind == ProcessKind::Controller && self.processes[i].running {
                self.processes[i].switching = true;
                self.out.push(Output::Signal(i, Signal::Term));
            }
        }
        self.controller = to;
        Ok(format!(
            "switching to {to}: resume when the controller is up"
        ))
    }

    fn timeouts(&self) -> impl Iterator<Item = Nanos> + '_ {
        let status = self.last_status.map(|t| t + self.config.status_every_ns);
        let startup = (self.machine.state() == SafetyState::Init
            && self.phase == Phase::Supervising)
            // beyond the timeout, as the check in `handle_timeout` has it: a timeout it asks
            // for is one it acts on (no wake-up at a time at which nothing is due)
            .then_some(self.started + self.config.startup_timeout_ns + 1);
        let stall = self.table.next_stall(self.come_up_within());
        let stop = match self.phase {
            Phase::Stopping { since, .. } => Some(since + self.config.stop_timeout_ns),
            _ => None,
        };
        self.processes
            .iter()
            .filter_map(|p| p.restart_at)
            .chain(status)
            .chain(startup)
            .chain(stall.filter(|_| self.phase == Phase::Supervising))
            .chain(stop)
            .chain(core::iter::once(self.snapshot_at))
    }
}

impl Core for SupervisorCore {
    fn inputs(&self) -> &'static [Topic] {
        &[Topic::Heartbeat, Topic::AdaptiveWeights]
    }

    fn outputs(&self) -> &'static [Topic] {
        &[
            Topic::SupervisorStatus,
            Topic::SupervisorEvents,
            Topic::WeightsCheckpoint,
        ]
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        match message {
            Message::Heartbeat(b) => self.handle_heartbeat(b, now),
            Message::AdaptiveWeights(w) => self.handle_weights(w),
            _ => {}
        }
    }

    fn handle_message_from(&mut self, message: &Message, sender: Sender, now: Nanos) {
        match message {
            Message::Heartbeat(b) => self.handle_heartbeat_from(b, sender, now),
            Message::AdaptiveWeights(w) => self.handle_weights_from(w, sender, now),
            _ => {}
        }
    }

    fn handle_timeout(&mut self, now: Nanos) {
        self.check_own_silence(now);
        if self.phase != Phase::Finished && self.snapshot_due(now) {
            self.out.push(Output::Look);
        }
        // the status goes out while a process may watch it, the stop included
        if self.phase != Phase::Finished
            && self
                .last_status
                .is_some_and(|t| now.saturating_sub(t) >= self.config.status_every_ns)
        {
            if let Some(w) = &self.kept_weights
                && self.phase == Phase::Supervising
            {
                self.out.publish(Message::WeightsCheckpoint(w.clone()));
            }
            self.publish_status(now);
        }
        match self.phase {
            Phase::Finished => {}
            Phase::Stopping { wave, since } => {
                if now >= since + self.config.stop_timeout_ns {
                    let stop_ms = self.config.stop_timeout_ns / MS;
                    for i in self.wave(wave) {
                        let p = &mut self.processes[i];
                        if p.running && !p.killed {
                            p.killed = true;
                            let text = format!(
                                "{} did not stop within {stop_ms} ms: killed",
                                self.names[i]
                            );
                            self.out.log(Level::Warn, text);
                            self.out.push(Output::Signal(i, Signal::Kill));
                        }
                    }
                }
            }
            Phase::Supervising => {
                if self.machine.state() == SafetyState::Init
                    && now.saturating_sub(self.started) > self.config.startup_timeout_ns
                {
                    let why = format!(
                        "no heartbeat within {} ms from: {}",
                        self.config.startup_timeout_ns / MS,
                        self.table.not_up().join(", ")
                    );
                    self.end(Ending::Failed(why), now);
                    return;
                }
                for s in self.table.update(now, self.come_up_within()) {
                    let detail = if self
                        .table
                        .rows()
                        .iter()
                        .any(|r| r.name == s && r.last_beat_ns.is_none())
                    {
                        format!(
                            "no heartbeat within {} ms of its restart",
                            self.config.restart_up_within_ns / MS
                        )
                    } else {
                        format!("no heartbeat for {} ms", self.config.stall_after_ns / MS)
                    };
                    let process = ProcessName::parse(&s);
                    self.say(Level::Warn, EventKind::Stalled, process, &detail, now);
                    // the cycle itself stopped: it cannot go on from where it stood (the
                    // drivers have cut, the arm has sagged, the references have moved on)
                    if process.is_some_and(|n| n.kind == ProcessKind::Gateway) {
                        self.end(
                            Ending::Failed(format!("{s} stalled: {detail}: the cycle stopped")),
                            now,
                        );
                        return;
                    }
                    // what it should be doing is not done: the system is not carried on
                    let _ = self.take(
                        Event::Alarm {
                            process: s,
                            what: "stalled (no heartbeat)",
                        },
                        now,
                    );
                }
                for i in 0..self.processes.len() {
                    if self.processes[i].restart_at.is_some_and(|t| now >= t) {
                        self.processes[i].restart_at = None;
                        self.out.push(Output::Spawn(i));
                    }
                }
                if self.last_status.is_none() {
                    self.publish_status(now);
                }
            }
        }
    }

    fn handle_host(&mut self, event: &HostEvent, now: Nanos) {
        match event {
            HostEvent::Spawned {
                index,
                pid,
                cleaned,
            } => self.handle_spawned(*index, *pid, *cleaned, now),
            HostEvent::SpawnFailed { index, errno } => {
                self.handle_spawn_failed(*index, *errno, now);
            }
            HostEvent::Exited { index, status } => self.handle_exit(*index, *status, now),
            HostEvent::Request { request, sender } => {
                let answer = self.handle_request_from(request, *sender, now);
                self.out.push(Output::Answer(answer));
            }
            HostEvent::SafeStopSignal { from } => self.handle_safe_stop_signal(*from, now),
            HostEvent::Latch { still_there } => self.handle_latch(*still_there, now),
            HostEvent::StatusPublisher { publisher, own } => {
                self.handle_status_publishers(&[*publisher], *own, now);
            }
            // the tunnel's
            HostEvent::Answered(_) | HostEvent::Mirrored { .. } => {}
        }
    }

    /// SIGINT or SIGTERM: the system is stopped ([`Self::handle_interrupt`]); the supervisor
    /// ends when its processes have.
    fn handle_terminate(&mut self, now: Nanos) {
        self.handle_interrupt(now);
    }

    fn ends_at_terminate(&self) -> bool {
        false
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        if self.phase == Phase::Finished {
            return None;
        }
        // the first status at once
        if self.last_status.is_none() {
            return Some(self.started);
        }
        self.timeouts().min()
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }

    fn status(&self) -> Status {
        Status::default()
    }
}

#[cfg(test)]
mod tests;
