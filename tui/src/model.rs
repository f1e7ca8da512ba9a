//! The dashboard's state: everything it shows, built from the messages it receives and the
//! clock. Pure: no IO, times come in as arguments (CLOCK_MONOTONIC nanoseconds).
//!
//! Process states come from two sources. Heartbeats alone (every process sends one every
//! 100 ms): alive while the newest is under [`STALL_AFTER_NS`] old, stalled after that, dead
//! after [`DEAD_AFTER_NS`] or as soon as its pid is gone. When the supervisor publishes its
//! status, its view (state, pid, restarts, heartbeat age) is preferred while it is fresh.

use std::collections::VecDeque;

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use shared_types::{
    BusStatus, Command, ControlRequest, ControlResponse, ControllerKind, EventKind, Heartbeat,
    JointState, LinkState, LinkStatus, MAX_MUSCLES, MAX_PROCESSES, MuscleCommand, MuscleReferences,
    MuscleSensors, ProcessState, Reference, SafetyState, SupervisorEvent, SupervisorStatus,
    field_text,
};

/// The name of a safety state's code (`unknown` for a code that is none).
#[must_use]
pub fn safety_name(code: u8) -> &'static str {
    SafetyState::try_from(code).map_or("unknown", SafetyState::name)
}

/// The name of a controller's code (`?` for a code that is none).
#[must_use]
pub fn controller_name(code: u8) -> &'static str {
    ControllerKind::try_from(code).map_or("?", ControllerKind::name)
}

/// A process whose newest heartbeat is older than this is stalled, as the supervisor says
/// (heartbeats come every 100 ms).
pub const STALL_AFTER_NS: u64 = shared_types::processes::STALLED_AFTER_NS;
/// ... and dead after this (also when its pid is gone).
pub const DEAD_AFTER_NS: u64 = 3_000_000_000;
/// The supervisor's status is used while it is younger than this (it comes every 100 ms).
pub const STATUS_FRESH_NS: u64 = 1_000_000_000;
/// A command without an answer after this is reported as unanswered.
pub const ANSWER_TIMEOUT_NS: u64 = 2_000_000_000;
/// How much joint-error history the control view keeps and charts.
pub const HISTORY_S: f64 = 10.0;
/// Most rows of the process table (garbage names cannot grow it without bound).
pub const MAX_ROWS: usize = 64;
/// Most lines of the event log.
pub const MAX_EVENTS: usize = 200;
/// Most samples of joint-error history (200 Hz for [`HISTORY_S`]).
const MAX_HISTORY: usize = 2_100;

/// The dashboard's views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    Processes,
    Control,
    Muscles,
    Bus,
    Supervisor,
}

impl Tab {
    pub const ALL: [Tab; 5] = [
        Tab::Processes,
        Tab::Control,
        Tab::Muscles,
        Tab::Bus,
        Tab::Supervisor,
    ];

    #[must_use]
    pub fn title(self) -> &'static str {
        match self {
            Tab::Processes => "Processes",
            Tab::Control => "Control",
            Tab::Muscles => "Muscles",
            Tab::Bus => "Bus",
            Tab::Supervisor => "Supervisor",
        }
    }

    #[must_use]
    pub fn index(self) -> usize {
        Tab::ALL.iter().position(|t| *t == self).unwrap_or(0)
    }

    #[must_use]
    pub fn next(self) -> Tab {
        Tab::ALL[(self.index() + 1) % Tab::ALL.len()]
    }

    #[must_use]
    pub fn prev(self) -> Tab {
        Tab::ALL[(self.index() + Tab::ALL.len() - 1) % Tab::ALL.len()]
    }
}

/// A process's state as the dashboard shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcState {
    Starting,
    Alive,
    Stalled,
    Dead,
    Restarting,
    Finished,
}

impl ProcState {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            ProcState::Starting => "starting",
            ProcState::Alive => "alive",
            ProcState::Stalled => "stalled",
            ProcState::Dead => "dead",
            ProcState::Restarting => "restarting",
            ProcState::Finished => "finished",
        }
    }

    /// From a process state's code in the supervisor's status (a code that is none: dead).
    #[must_use]
    pub fn from_supervisor(state: u8) -> ProcState {
        match ProcessState::try_from(state) {
            Ok(ProcessState::Starting) => ProcState::Starting,
            Ok(ProcessState::Alive) => ProcState::Alive,
            Ok(ProcessState::Stalled) => ProcState::Stalled,
            Ok(ProcessState::Restarting) => ProcState::Restarting,
            Ok(ProcessState::Finished) => ProcState::Finished,
            Ok(ProcessState::Dead) | Err(_) => ProcState::Dead,
        }
    }
}

/// One row of the process table.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessRow {
    pub name: String,
    pub pid: u32,
    pub state: ProcState,
    pub restarts: u32,
    /// Since the newest heartbeat (`None`: none yet).
    pub heartbeat_age_ms: Option<u64>,
    /// Cycles per second over the last second (`None` until measured).
    pub cycle_rate_hz: Option<f64>,
    pub cycle: u64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    pub deadline_misses: u64,
    pub late_inputs: u64,
    /// CPU use over the last second, percent of one core.
    pub cpu_percent: Option<f64>,
    last_beat_ns: Option<u64>,
    pid_gone: bool,
    /// (time, cycles run, CPU ns) at the start of the rate window.
    window: Option<(u64, u64, u64)>,
    /// The supervisor's view: (state, restarts, heartbeat age ms, pid).
    supervised: Option<(u8, u32, u32, u32)>,
}

impl ProcessRow {
    fn new(name: String) -> Self {
        Self {
            name,
            pid: 0,
            state: ProcState::Starting,
            restarts: 0,
            heartbeat_age_ms: None,
            cycle_rate_hz: None,
            cycle: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            deadline_misses: 0,
            late_inputs: 0,
            cpu_percent: None,
            last_beat_ns: None,
            pid_gone: false,
            window: None,
            supervised: None,
        }
    }
}

/// A muscle's name and limits (from the robot description, when the dashboard has it).
#[derive(Debug, Clone, PartialEq)]
pub struct MuscleInfo {
    pub name: String,
    pub force_min_n: f64,
    pub force_max_n: f64,
    pub supply_voltage_v: f64,
}

/// A line of the event log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    pub time_ns: u64,
    /// True for the supervisor's events, false for what the dashboard saw itself.
    pub from_supervisor: bool,
    pub weight: Weight,
    pub text: String,
}

/// How much a line of the event log weighs (its colour): decided from what it is, never from
/// its words.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Weight {
    Plain,
    /// Something to look at: a restart, a stall, a safe stop, a refusal.
    Notice,
    /// Something broke: a death, a fault.
    Alarm,
}

impl Weight {
    /// An event of the supervisor's, by its kind and the state after it.
    #[must_use]
    pub fn of_event(e: &SupervisorEvent) -> Self {
        match e.kind() {
            Ok(EventKind::State) => Self::of_state(e.safety_state),
            Ok(EventKind::Died) => Self::Alarm,
            Ok(EventKind::RequestAccepted) => Self::Plain,
            Ok(
                EventKind::Restarted
                | EventKind::Stalled
                | EventKind::Impostor
                | EventKind::ForeignPublisher
                | EventKind::RequestRefused
                | EventKind::FromProcess
                | EventKind::SafeStopSignal
                | EventKind::Silent,
            )
            | Err(_) => Self::Notice,
        }
    }

    /// The system entering the safety state `code`.
    #[must_use]
    pub fn of_state(code: u8) -> Self {
        match SafetyState::try_from(code) {
            Ok(SafetyState::Fault) => Self::Alarm,
            Ok(SafetyState::SafeStop) | Err(_) => Self::Notice,
            Ok(_) => Self::Plain,
        }
    }

    /// A process entering `state`, as the dashboard sees it.
    #[must_use]
    pub fn of_process(state: ProcState) -> Self {
        match state {
            ProcState::Dead => Self::Alarm,
            ProcState::Stalled | ProcState::Restarting => Self::Notice,
            ProcState::Starting | ProcState::Alive | ProcState::Finished => Self::Plain,
        }
    }
}

/// The joint error of one high-level cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorSample {
    pub cycle: u64,
    /// |Delta q|, rad.
    pub norm: f64,
    pub components: [f64; 4],
}

/// A command sent to the supervisor, waiting for its answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pending {
    pub request: ControlRequest,
    pub sent_ns: u64,
}

/// The answer to the newest command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    pub accepted: bool,
    pub text: String,
    pub time_ns: u64,
}

/// What the dashboard measures of itself (the shell sets it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SelfStats {
    pub redraw_hz: f64,
    pub cpu_percent: f64,
}

/// Everything the dashboard receives or notices. (Messages are moved in once each and never
/// stored as `Msg`: the size of the largest variant, the supervisor's status, costs nothing.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Msg {
    Heartbeat(Heartbeat),
    Sensors(MuscleSensors),
    Command(MuscleCommand),
    References(MuscleReferences),
    Reference(Reference),
    Estimate(JointState),
    Status(SupervisorStatus),
    Event(SupervisorEvent),
    Bus(BusStatus),
    /// This host's link to the robot (a remote host's tunnel).
    Link(LinkStatus),
    Response(ControlResponse),
    /// The command could not be sent (no supervisor serving commands); the shell's reason.
    CommandFailed(&'static str),
    /// `/proc/<pid>` is gone.
    PidGone(u32),
    /// The system's nodes appeared (the dashboard attached its ports).
    Attached,
    /// No node of the system is left (the dashboard released its ports).
    Detached,
}

/// How the link to the robot looks from a remote host.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkView {
    Up {
        host: String,
    },
    /// Lost this long ago, the how-manieth time.
    Lost {
        for_s: f64,
        losses: u32,
    },
    /// The robot's tunnel not heard yet.
    Waiting,
    /// This host's tunnel says nothing: the link's state is not known.
    TunnelSilent,
}

/// A link status older than this: the tunnel that said it is silent (it says one every
/// 100 ms).
pub const LINK_FRESH_NS: u64 = 1_000_000_000;

/// What a key asks the shell to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    Quit,
    Send(ControlRequest),
}

/// The dashboard's state.
#[derive(Debug, Clone)]
pub struct Model {
    pub prefix: String,
    pub tab: Tab,
    pub help: bool,
    /// `c` was pressed: the next digit picks the controller.
    pub choosing_controller: bool,
    /// The system's nodes are there and the dashboard's ports attached.
    pub attached: bool,
    pub now_ns: u64,
    pub muscles: Vec<MuscleInfo>,
    pub self_stats: SelfStats,
    rows: Vec<ProcessRow>,
    sensors: Option<MuscleSensors>,
    voltages: [Option<f64>; MAX_MUSCLES],
    references: Option<MuscleReferences>,
    reference: Option<Reference>,
    estimate: Option<JointState>,
    history: VecDeque<ErrorSample>,
    bus: Option<BusStatus>,
    /// (time, frames) at the start of the frame-rate window, and the rate.
    bus_window: Option<(u64, u64)>,
    bus_fps: Option<f64>,
    status: Option<(SupervisorStatus, u64)>,
    /// The link to the robot and when it was said (on a remote host only).
    link: Option<(LinkStatus, u64)>,
    events: VecDeque<LogLine>,
    last_seq: Option<u64>,
    pending: Option<Pending>,
    answer: Option<Answer>,
}

/// Text safe to put on a terminal: control characters become `?`.
#[must_use]
pub fn printable(text: &str) -> String {
    text.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// A command's name.
#[must_use]
pub fn command_name(request: &ControlRequest) -> String {
    match request.command() {
        Ok(Command::Start) => "start".into(),
        Ok(Command::Stop) => "stop".into(),
        Ok(Command::SafeStop) => "safe stop".into(),
        Ok(Command::Resume) => "resume".into(),
        Ok(Command::SwitchController) => {
            format!("switch to {}", controller_name(request.controller))
        }
        Err(_) => "?".into(),
    }
}

/// The order processes are listed in: as the deployment starts them, muscle nodes by number.
fn sort_key(name: &str) -> (u8, u64, String) {
    use shared_types::{ProcessKind, ProcessName};
    let process = ProcessName::parse(name);
    let rank = match process.map(|p| p.kind) {
        _ if name == "supervisor" => 0,
        Some(ProcessKind::Sim) => 1,
        Some(ProcessKind::Planner) => 2,
        Some(ProcessKind::Observer) => 3,
        Some(ProcessKind::Controller) => 4,
        Some(ProcessKind::MuscleNode) => 5,
        Some(ProcessKind::Gateway) => 6,
        None => 7,
    };
    let number = process.and_then(|p| p.muscle).map_or(0, u64::from);
    (rank, number, name.to_owned())
}

impl Model {
    #[must_use]
    pub fn new(prefix: &str, muscles: Vec<MuscleInfo>) -> Self {
        Self {
            prefix: prefix.to_owned(),
            tab: Tab::Processes,
            help: false,
            choosing_controller: false,
            attached: false,
            now_ns: 0,
            muscles,
            self_stats: SelfStats::default(),
            rows: Vec::new(),
            sensors: None,
            voltages: [None; MAX_MUSCLES],
            references: None,
            reference: None,
            estimate: None,
            history: VecDeque::with_capacity(MAX_HISTORY),
            bus: None,
            bus_window: None,
            bus_fps: None,
            status: None,
            link: None,
            events: VecDeque::with_capacity(MAX_EVENTS),
            last_seq: None,
            pending: None,
            answer: None,
        }
    }

    // ---- what the views read

    #[must_use]
    pub fn rows(&self) -> &[ProcessRow] {
        &self.rows
    }

    #[must_use]
    pub fn sensors(&self) -> Option<&MuscleSensors> {
        self.sensors.as_ref()
    }

    #[must_use]
    pub fn voltage(&self, muscle: usize) -> Option<f64> {
        self.voltages.get(muscle).copied().flatten()
    }

    #[must_use]
    pub fn references(&self) -> Option<&MuscleReferences> {
        self.references.as_ref()
    }

    #[must_use]
    pub fn reference(&self) -> Option<&Reference> {
        self.reference.as_ref()
    }

    #[must_use]
    pub fn estimate(&self) -> Option<&JointState> {
        self.estimate.as_ref()
    }

    #[must_use]
    pub fn history(&self) -> &VecDeque<ErrorSample> {
        &self.history
    }

    #[must_use]
    pub fn bus(&self) -> Option<&BusStatus> {
        self.bus.as_ref()
    }

    #[must_use]
    pub fn bus_fps(&self) -> Option<f64> {
        self.bus_fps
    }

    /// The link to the robot, on a remote host: what its tunnel says, or that the tunnel
    /// itself is silent.
    #[must_use]
    pub fn link(&self) -> Option<LinkView> {
        let (l, at) = self.link.as_ref()?;
        if self.now_ns.saturating_sub(*at) >= LINK_FRESH_NS {
            return Some(LinkView::TunnelSilent);
        }
        let host = printable(l.host());
        Some(match l.state() {
            Ok(LinkState::Up) => LinkView::Up { host },
            Ok(LinkState::Lost) => LinkView::Lost {
                // the tunnel runs on this host: the same clock
                for_s: self.now_ns.saturating_sub(l.since_ns) as f64 / 1e9,
                losses: l.losses,
            },
            Ok(LinkState::Waiting) | Err(_) => LinkView::Waiting,
        })
    }

    /// This host's link to the robot as its tunnel said it last, while that is fresh.
    #[must_use]
    pub fn link_status(&self) -> Option<&LinkStatus> {
        self.link
            .as_ref()
            .filter(|(_, at)| self.now_ns.saturating_sub(*at) < LINK_FRESH_NS)
            .map(|(l, _)| l)
    }

    /// The supervisor's status while fresh.
    #[must_use]
    pub fn status(&self) -> Option<&SupervisorStatus> {
        self.status
            .as_ref()
            .filter(|(_, at)| self.now_ns.saturating_sub(*at) < STATUS_FRESH_NS)
            .map(|(s, _)| s)
    }

    /// Whether the supervisor's status ever arrived.
    #[must_use]
    pub fn status_seen(&self) -> bool {
        self.status.is_some()
    }

    #[must_use]
    pub fn events(&self) -> &VecDeque<LogLine> {
        &self.events
    }

    #[must_use]
    pub fn pending(&self) -> Option<&Pending> {
        self.pending.as_ref()
    }

    #[must_use]
    pub fn answer(&self) -> Option<&Answer> {
        self.answer.as_ref()
    }

    /// The controller in use: the supervisor's word if fresh, else the newest references'.
    #[must_use]
    pub fn controller(&self) -> Option<&'static str> {
        let index = self
            .status()
            .map(|s| s.controller)
            .or(self.references.map(|r| r.controller))?;
        Some(controller_name(index))
    }

    /// Processes whose pid the shell should check (known, not already gone); none on a remote
    /// host (a link to the robot: the pids are the robot's host's).
    pub fn pids(&self) -> impl Iterator<Item = u32> + '_ {
        let here = self.link.is_none();
        self.rows
            .iter()
            .filter(move |r| here && r.pid != 0 && !r.pid_gone)
            .map(|r| r.pid)
    }

    /// True when nothing of a system is to be seen: no node, or nothing alive.
    #[must_use]
    pub fn waiting(&self) -> bool {
        !self.attached
            || (self.status().is_none()
                && !self
                    .rows
                    .iter()
                    .any(|r| matches!(r.state, ProcState::Alive | ProcState::Stalled)))
    }

    // ---- updates

    fn log(&mut self, time_ns: u64, from_supervisor: bool, weight: Weight, text: String) {
        if self.events.len() == MAX_EVENTS {
            self.events.pop_front();
        }
        self.events.push_back(LogLine {
            time_ns,
            from_supervisor,
            weight,
            text,
        });
    }

    fn row_mut(&mut self, name: &str) -> Option<&mut ProcessRow> {
        if let Some(i) = self.rows.iter().position(|r| r.name == name) {
            return Some(&mut self.rows[i]);
        }
        if self.rows.len() >= MAX_ROWS {
            return None;
        }
        let key = sort_key(name);
        let at = self
            .rows
            .iter()
            .position(|r| sort_key(&r.name) > key)
            .unwrap_or(self.rows.len());
        self.rows.insert(at, ProcessRow::new(name.to_owned()));
        Some(&mut self.rows[at])
    }

    /// Takes one message received at `now_ns`.
    pub fn apply(&mut self, msg: Msg, now_ns: u64) {
        self.now_ns = self.now_ns.max(now_ns);
        match msg {
            Msg::Heartbeat(b) => self.on_heartbeat(&b, now_ns),
            Msg::Sensors(s) => self.sensors = Some(s),
            Msg::Command(c) => {
                if let Some(v) = self.voltages.get_mut(usize::from(c.muscle)) {
                    *v = Some(c.voltage_v);
                }
            }
            Msg::References(r) => self.on_references(&r),
            Msg::Reference(r) => self.reference = Some(r),
            Msg::Estimate(e) => self.estimate = Some(e),
            Msg::Status(s) => self.on_status(&s, now_ns),
            Msg::Event(e) => {
                if self.last_seq.is_none_or(|s| e.seq > s) {
                    self.last_seq = Some(e.seq);
                    self.log(e.time_ns, true, Weight::of_event(&e), printable(&e.words()));
                }
            }
            Msg::Bus(b) => self.on_bus(b, now_ns),
            Msg::Link(l) => self.link = Some((l, now_ns)),
            Msg::Response(r) => {
                let what = self
                    .pending
                    .take()
                    .map_or_else(|| "command".to_owned(), |p| command_name(&p.request));
                let text = format!(
                    "{what}: {} ({}){}",
                    if r.accepted { "accepted" } else { "refused" },
                    safety_name(r.safety_state),
                    match printable(field_text(&r.text)) {
                        t if t.is_empty() => String::new(),
                        t => format!(": {t}"),
                    }
                );
                let weight = if r.accepted {
                    Weight::Plain
                } else {
                    Weight::Notice
                };
                self.log(now_ns, false, weight, text.clone());
                self.answer = Some(Answer {
                    accepted: r.accepted,
                    text,
                    time_ns: now_ns,
                });
            }
            Msg::CommandFailed(why) => {
                let what = self
                    .pending
                    .take()
                    .map_or_else(|| "command".to_owned(), |p| command_name(&p.request));
                let text = format!("{what}: not sent ({why})");
                self.log(now_ns, false, Weight::Notice, text.clone());
                self.answer = Some(Answer {
                    accepted: false,
                    text,
                    time_ns: now_ns,
                });
            }
            Msg::PidGone(pid) => {
                for r in &mut self.rows {
                    if r.pid == pid {
                        r.pid_gone = true;
                    }
                }
                self.update_states(now_ns);
            }
            Msg::Attached => {
                if !self.attached {
                    self.attached = true;
                    self.clear_system();
                    self.log(
                        now_ns,
                        false,
                        Weight::Plain,
                        "system found: dashboard attached".into(),
                    );
                }
            }
            Msg::Detached => {
                if self.attached {
                    self.attached = false;
                    for r in &mut self.rows {
                        if r.pid != 0 {
                            r.pid_gone = true;
                        }
                    }
                    self.update_states(now_ns);
                    self.log(
                        now_ns,
                        false,
                        Weight::Notice,
                        "no process of the system left: waiting for the system".into(),
                    );
                }
            }
        }
    }

    /// Forgets the previous run (a new system attached).
    fn clear_system(&mut self) {
        self.rows.clear();
        self.sensors = None;
        self.voltages = [None; MAX_MUSCLES];
        self.references = None;
        self.reference = None;
        self.estimate = None;
        self.history.clear();
        self.bus = None;
        self.bus_window = None;
        self.bus_fps = None;
        self.status = None;
        self.last_seq = None;
    }

    fn on_heartbeat(&mut self, b: &Heartbeat, now_ns: u64) {
        let name = printable(b.name());
        let name = if name.is_empty() { "?".into() } else { name };
        let mut restarted = None;
        let Some(r) = self.row_mut(&name) else {
            return;
        };
        if r.pid != b.pid {
            if r.pid != 0 {
                r.restarts += 1;
                restarted = Some(r.pid);
            }
            r.pid = b.pid;
            r.pid_gone = false;
            r.window = None;
            r.cycle_rate_hz = None;
            r.cpu_percent = None;
        }
        r.last_beat_ns = Some(now_ns);
        r.cycle = b.cycle;
        r.deadline_misses = b.deadline_misses;
        r.late_inputs = b.late_inputs;
        r.latency_p50_us = b.latency_p50_ns as f64 / 1e3;
        r.latency_p99_us = b.latency_p99_ns as f64 / 1e3;
        r.latency_max_us = b.latency_max_ns as f64 / 1e3;
        match r.window {
            None => r.window = Some((now_ns, b.cycles_run, b.cpu_time_ns)),
            Some((t0, c0, cpu0)) if now_ns >= t0 + 1_000_000_000 => {
                let dt = (now_ns - t0) as f64 / 1e9;
                r.cycle_rate_hz = Some(b.cycles_run.saturating_sub(c0) as f64 / dt);
                r.cpu_percent = Some(b.cpu_time_ns.saturating_sub(cpu0) as f64 / 1e7 / dt);
                r.window = Some((now_ns, b.cycles_run, b.cpu_time_ns));
            }
            Some(_) => {}
        }
        let pid = b.pid;
        if let Some(old) = restarted {
            self.log(
                now_ns,
                false,
                Weight::Notice,
                format!("{name} restarted (pid {old} -> {pid})"),
            );
        }
        self.update_states(now_ns);
    }

    fn on_references(&mut self, r: &MuscleReferences) {
        if self.history.back().is_some_and(|s| r.cycle < s.cycle) {
            // the system restarted: cycles count from 0 again
            self.history.clear();
        }
        if self.history.len() == MAX_HISTORY {
            self.history.pop_front();
        }
        let e = r.joint_error;
        self.history.push_back(ErrorSample {
            cycle: r.cycle,
            norm: e.iter().map(|x| x * x).sum::<f64>().sqrt(),
            components: e,
        });
        let oldest = r.cycle.saturating_sub((HISTORY_S * 1000.0) as u64);
        while self.history.front().is_some_and(|s| s.cycle < oldest) {
            self.history.pop_front();
        }
        self.references = Some(*r);
    }

    fn on_bus(&mut self, b: BusStatus, now_ns: u64) {
        let frames = b.frames_sent.saturating_add(b.frames_received);
        match self.bus_window {
            Some((t0, f0)) if now_ns >= t0 + 1_000_000_000 && frames >= f0 => {
                self.bus_fps = Some((frames - f0) as f64 / ((now_ns - t0) as f64 / 1e9));
                self.bus_window = Some((now_ns, frames));
            }
            Some((_, f0)) if frames >= f0 => {}
            _ => self.bus_window = Some((now_ns, frames)),
        }
        self.bus = Some(b);
    }

    fn on_status(&mut self, s: &SupervisorStatus, now_ns: u64) {
        let before = self.status().map(|p| (p.safety_state, p.controller));
        let count = usize::from(s.process_count).min(MAX_PROCESSES);
        for p in &s.processes[..count] {
            let name = printable(field_text(&p.name));
            if let Some(r) = self.row_mut(&name) {
                r.supervised = Some((p.state, p.restarts, p.heartbeat_age_ms, p.pid));
            }
        }
        self.status = Some((*s, now_ns));
        let after = (s.safety_state, s.controller);
        if before.is_some_and(|b| b.0 != after.0) {
            self.log(
                now_ns,
                false,
                Weight::of_state(after.0),
                format!(
                    "safety state {} -> {}",
                    safety_name(before.map_or(0, |b| b.0)),
                    safety_name(after.0)
                ),
            );
        }
        self.update_states(now_ns);
    }

    /// Derives every row's state at `now_ns`; logs the changes.
    fn update_states(&mut self, now_ns: u64) {
        let supervised = self.status().is_some();
        let mut changes = Vec::new();
        for r in &mut self.rows {
            let age = r.last_beat_ns.map(|t| now_ns.saturating_sub(t));
            let (state, age_ms) = match r.supervised {
                Some((state, restarts, age_ms, pid)) if supervised => {
                    r.restarts = restarts;
                    if pid != 0 {
                        r.pid = pid;
                    }
                    (
                        ProcState::from_supervisor(state),
                        (age_ms != u32::MAX).then_some(u64::from(age_ms)),
                    )
                }
                _ => {
                    let state = match age {
                        _ if r.pid_gone => ProcState::Dead,
                        None => ProcState::Starting,
                        Some(a) if a < STALL_AFTER_NS => ProcState::Alive,
                        Some(a) if a < DEAD_AFTER_NS => ProcState::Stalled,
                        Some(_) => ProcState::Dead,
                    };
                    (state, age.map(|a| a / 1_000_000))
                }
            };
            r.heartbeat_age_ms = age_ms;
            if r.state != state {
                if r.last_beat_ns.is_some() || r.supervised.is_some() {
                    changes.push((
                        Weight::of_process(state),
                        format!("{}: {} -> {}", r.name, r.state.name(), state.name()),
                    ));
                }
                r.state = state;
            }
        }
        for (weight, c) in changes {
            self.log(now_ns, false, weight, c);
        }
    }

    /// The clock moved on: ages, states, unanswered commands.
    pub fn tick(&mut self, now_ns: u64) {
        self.now_ns = self.now_ns.max(now_ns);
        self.update_states(self.now_ns);
        if let Some(p) = self.pending
            && self.now_ns.saturating_sub(p.sent_ns) > ANSWER_TIMEOUT_NS
        {
            self.pending = None;
            let text = format!(
                "{}: no answer from the supervisor within {} s",
                command_name(&p.request),
                ANSWER_TIMEOUT_NS / 1_000_000_000
            );
            self.log(self.now_ns, false, Weight::Notice, text.clone());
            self.answer = Some(Answer {
                accepted: false,
                text,
                time_ns: self.now_ns,
            });
        }
    }

    fn send(&mut self, command: Command, controller: Option<ControllerKind>) -> Action {
        let request = ControlRequest::new(command, controller);
        self.pending = Some(Pending {
            request,
            sent_ns: self.now_ns,
        });
        Action::Send(request)
    }

    /// A key press; what the shell must do about it.
    pub fn key(&mut self, key: KeyEvent) -> Option<Action> {
        if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
            return Some(Action::Quit);
        }
        if self.choosing_controller {
            self.choosing_controller = false;
            return match key.code {
                KeyCode::Char(c @ '1'..='9') => ControllerKind::ALL
                    .get(usize::from(c as u8 - b'1'))
                    .map(|&k| self.send(Command::SwitchController, Some(k))),
                _ => None,
            };
        }
        if self.help {
            // any key closes the help; q still quits
            self.help = false;
            return (key.code == KeyCode::Char('q')).then_some(Action::Quit);
        }
        match key.code {
            KeyCode::Char('q') => Some(Action::Quit),
            KeyCode::Char('?' | 'h') | KeyCode::F(1) => {
                self.help = true;
                None
            }
            KeyCode::Tab | KeyCode::Right => {
                self.tab = self.tab.next();
                None
            }
            KeyCode::BackTab | KeyCode::Left => {
                self.tab = self.tab.prev();
                None
            }
            KeyCode::Char(c @ '1'..='5') => {
                self.tab = Tab::ALL[usize::from(c as u8 - b'1')];
                None
            }
            KeyCode::Char('s') => Some(self.send(Command::Start, None)),
            KeyCode::Char('x') => Some(self.send(Command::Stop, None)),
            KeyCode::Char(' ' | 'e') => Some(self.send(Command::SafeStop, None)),
            KeyCode::Char('r') => Some(self.send(Command::Resume, None)),
            KeyCode::Char('c') => {
                self.choosing_controller = true;
                None
            }
            _ => None,
        }
    }
}
