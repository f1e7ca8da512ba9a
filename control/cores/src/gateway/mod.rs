//! The CAN gateway: it owns the 1 kHz cycle.
//!
//! [`GatewayCore`] is the cycle as a state machine over time: it waits until every process of
//! the system has sent its first heartbeat (a subscriber that connects late would silently
//! miss the first camera frames), and with `Start::OnRequest` until the supervisor says
//! running; then, per cycle k:
//!
//! 1. SYNC(k) on the bus;
//! 2. the sensor frames of k ([`codec::CycleCodec`] decodes them; lockstep: all of them, the
//!    SYNC repeated while the bus is silent; real time: until the sensor deadline, then what
//!    is missing is marked invalid and the cycle counted late) -> `MuscleSensors[k]`;
//! 3. the muscle nodes' `MuscleCommand[k]` (lockstep: all; real time: until the command
//!    deadline, then the missing-command rule) -> the command frame (lockstep: retried until
//!    it is sent; real time: withheld while the link is lost, [`link::LinkMonitor`]);
//! 4. every 100 cycles a `BusStatus`; then the next cycle (lockstep: at once; real time: on
//!    the next absolute deadline, skipping the ones more than a period past).
//!
//! After its cycles it ends ([`Exit::Done`]).

pub mod codec;
pub mod link;

use std::sync::Arc;

use can_codec::{COMMAND_ID, Frame};
use shared_types::{
    Alarm, BusStatus, CycleTime, CycleTimes, Heartbeat, MAX_MUSCLES, Message, MuscleCommand,
    MuscleSensors, ProcessKind, ProcessName, RecorderProgress, SafetyState, SupervisorStatus,
    Topic,
};

pub use codec::{CodecConfig, CycleCodec, GatewayStats};
pub use link::{LinkEvent, LinkMonitor, LinkStats};

use crate::MS;
pub use crate::TransportCounts;
use crate::e2e::{E2eConfig, E2eState, E2eWindow, Reception};
use crate::watch::{GATEWAY_LAST_NS, HOLD_NS};
use crate::{
    Core, Exit, Level, Measured, Mode, Nanos, Outbox, Output, Sender, Status, Supervision,
    SupervisorWatch,
};

/// When cycle 0 starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// As soon as every process is up.
    Auto,
    /// When the supervisor's status says running (it waits in ready for a start request).
    OnRequest,
}

/// What the gateway runs.
#[derive(Debug, Clone, PartialEq)]
pub struct GatewayConfig {
    pub codec: CodecConfig,
    pub mode: Mode,
    pub start: Start,
    /// Cycles to run, then end.
    pub cycles: u64,
    /// The cycle's period (the robot's driver cycle).
    pub period_ns: Nanos,
    /// Real time: how far into the cycle the sensors are waited for.
    pub sensor_deadline_ns: Nanos,
    /// Real time: how far into the cycle the commands are waited for.
    pub command_deadline_ns: Nanos,
    /// A bus silent this long is a lost link.
    pub bus_silence_ns: Nanos,
    /// How long the processes have to send their first heartbeat.
    pub startup_timeout_ns: Nanos,
    /// Whose first heartbeat cycle 0 waits for.
    pub expected: Vec<ProcessName>,
    /// The layout's computed bus load at the cycle's rate, percent (for the bus status).
    pub bus_load_percent: f64,
    /// Started by a supervisor (how it watches it): it ends once the supervisor is gone,
    /// after the muscle nodes held their muscles ([`crate::watch`]).
    pub supervision: Option<Supervision>,
    /// Real time: the supervision of the bus's sensor cycles (a cycle without all its sensor
    /// frames at the deadline is an error) and of the nodes' commands (a cycle with one
    /// missing at the deadline); beyond their bounds an alarm.
    pub sensor_stream: E2eConfig,
    pub command_stream: E2eConfig,
    /// The process's pid (its cycle times name it).
    pub pid: u32,
}

impl GatewayConfig {
    /// The shipped cycle: sensors until 0.3 ms, commands until 0.8 ms into a 1 ms cycle; the
    /// processes get 60 s for their first heartbeat.
    #[must_use]
    pub fn new(
        codec: CodecConfig,
        mode: Mode,
        cycles: u64,
        period_ns: Nanos,
        expected: Vec<ProcessName>,
    ) -> Self {
        Self {
            codec,
            mode,
            start: Start::Auto,
            cycles,
            period_ns,
            sensor_deadline_ns: period_ns * 3 / 10,
            command_deadline_ns: period_ns * 8 / 10,
            bus_silence_ns: BUS_SILENCE_MS * crate::MS,
            startup_timeout_ns: 60_000 * crate::MS,
            expected,
            bus_load_percent: 0.0,
            supervision: None,
            sensor_stream: E2eConfig::SENSORS,
            command_stream: E2eConfig::COMMANDS,
            pid: 0,
        }
    }
}

/// Cycles a missing command is covered by the muscle's last valid one (then 0 V).
pub const HOLD_CYCLES: u32 = 3;

/// A bus silent this long is a lost link, unless the process is told otherwise
/// (`can-gateway --bus-silence-ms`).
pub const BUS_SILENCE_MS: u64 = 500;

/// Two forged frames (their MAC does not hold) within this many cycles raise
/// [`Alarm::ForgedFrames`]; it stands until as many cycles pass without one. One alone is
/// said, not alarmed: a corruption that passes the CRC (one in 65536) fails the MAC too.
pub const FORGERY_WINDOW_CYCLES: u64 = 1000;

/// The forged frames the gateway has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Forgeries {
    /// The codec's count of them when last looked at.
    counted: u64,
    /// The cycles of the last two.
    cycles: [Option<u64>; 2],
}

impl Forgeries {
    /// The last one within the window of `cycle`.
    fn recent(&self, cycle: u64) -> bool {
        self.cycles[1].is_some_and(|c| cycle.saturating_sub(c) < FORGERY_WINDOW_CYCLES)
    }

    /// The last two within the window of each other, the last within the window of `cycle`.
    fn alarm(&self, cycle: u64) -> bool {
        matches!(self.cycles, [Some(a), Some(b)] if b - a < FORGERY_WINDOW_CYCLES)
            && self.recent(cycle)
    }
}

impl CodecConfig {
    /// The codec of `robot`'s bus: its muscles, its elbow, its encoders' step, and
    /// [`HOLD_CYCLES`].
    #[must_use]
    pub fn of(robot: &robot_description::Robot) -> Self {
        Self {
            muscle_count: robot.muscle_count(),
            has_elbow: robot.elbow.is_some(),
            encoder_step_rad: crate::sim::DriverBoards::encoder_step_of(robot),
            hold_cycles: HOLD_CYCLES,
            bus_secret: can_codec::BusSecret::PUBLIC,
        }
    }
}

/// Where the cycle is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for every process's first heartbeat.
    Gathering,
    /// Waiting for the supervisor's running.
    WaitingForStart,
    /// The next cycle starts at `at` (lockstep: now).
    Idle { at: Nanos },
    /// SYNC sent at `started`; collecting the sensor frames.
    Sensors { started: Nanos },
    /// Sensors published; collecting the commands of the cycle that started at `started`.
    Commands { started: Nanos },
    /// Lockstep: the command frame could not be sent; it is sent again at `at`.
    RetryCommand { at: Nanos },
    /// Lockstep: the next cycle waits for a recorder that is more than
    /// [`RECORDER_LAG_CYCLES`] behind (since `since`).
    WaitingForRecorder { since: Nanos },
    /// Its cycles are run (or it cannot go on).
    Done,
}

/// Lockstep: how many cycles the gateway may run ahead of a recorder it hears (the busiest
/// service, the bus's frames, holds 512 in a subscriber: some 20 cycles).
pub const RECORDER_LAG_CYCLES: u64 = 8;
/// A recorder not heard from for this long is not waited for (it ended or hangs).
pub const RECORDER_SILENT_NS: Nanos = 1_000 * MS;

/// Which output it gave last, for its timing when it is carried out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Given {
    Sensors,
    Command,
    Other,
}

/// The gateway's core.
#[derive(Debug, Clone)]
pub struct GatewayCore {
    config: GatewayConfig,
    codec: CycleCodec,
    link: LinkMonitor,
    phase: Phase,
    created: Nanos,
    waiting_for: Vec<ProcessName>,
    /// The cycle in work (or the next to begin while idle).
    cycle: u64,
    /// Real time: the next absolute deadline.
    next_deadline: Nanos,
    /// The command frame of the cycle, kept for a lockstep retry.
    command: Option<Frame>,
    retry_ns: Nanos,
    frames_sent: u64,
    frames_received: u64,
    late_sensors: u64,
    /// Cycles whose commands were all in (for the shell's latency).
    complete_commands: bool,
    /// Real time: the bus's sensor cycles and the nodes' commands over their windows.
    sensor_stream: E2eWindow,
    command_stream: E2eWindow,
    watch: SupervisorWatch,
    /// Supervised: each muscle node's pid as the supervisor's status lists it (0: none yet);
    /// a command for a muscle is taken only from its node.
    node_pids: [u32; MAX_MUSCLES],
    /// Commands dropped because another process sent them, and the last such sender told.
    foreign_commands: u64,
    foreign_told: Option<Sender>,
    /// Lockstep: the newest progress of a recorder (its cycle, when heard), and whether its
    /// silence was told.
    recorder: Option<(u64, Nanos)>,
    recorder_silence_told: bool,
    /// The cycle's sensors are the next output (made when polled).
    sensors_pending: bool,
    /// Where the published sensors live (filled again each cycle, see `refill`).
    sensors_slot: Arc<MuscleSensors>,
    /// Its last output, and when the cycle's sensors went out (the latency runs from there
    /// to the command frame).
    given: Given,
    sensors_out_ns: Nanos,
    /// Real time: how late it woke for the cycle's deadline.
    tick_late_ns: Nanos,
    /// The cycles' times, published when full and at its end (in a slot filled again).
    times: CycleTimes,
    times_slot: Arc<CycleTimes>,
    transport: TransportCounts,
    /// The frames on the bus whose MAC did not hold.
    forgeries: Forgeries,
    status: Status,
    out: Outbox,
}

impl GatewayCore {
    #[must_use]
    pub fn new(config: GatewayConfig, now: Nanos) -> Self {
        let silence = std::time::Duration::from_nanos(config.bus_silence_ns);
        let codec = CycleCodec::new(config.codec);
        let codec_empty = codec.sensors();
        let mut core = Self {
            sensors_slot: Arc::new(*codec_empty),
            codec,
            link: LinkMonitor::new(silence, now),
            phase: Phase::Gathering,
            created: now,
            waiting_for: config.expected.clone(),
            cycle: 0,
            next_deadline: now,
            command: None,
            retry_ns: (config.bus_silence_ns / 10).max(crate::MS),
            frames_sent: 0,
            frames_received: 0,
            late_sensors: 0,
            complete_commands: false,
            sensor_stream: E2eWindow::new(config.sensor_stream),
            command_stream: E2eWindow::new(config.command_stream),
            watch: SupervisorWatch::new(config.supervision),
            node_pids: [0; MAX_MUSCLES],
            foreign_commands: 0,
            foreign_told: None,
            recorder: None,
            recorder_silence_told: false,
            sensors_pending: false,
            given: Given::Other,
            sensors_out_ns: now,
            tick_late_ns: 0,
            times: CycleTimes::new(config.pid),
            times_slot: Arc::new(CycleTimes::new(config.pid)),
            transport: TransportCounts::default(),
            forgeries: Forgeries::default(),
            status: Status::default(),
            out: Outbox::with_capacity(16),
            config,
        };
        if core.waiting_for.is_empty() {
            core.all_up(now);
        }
        core
    }

    #[must_use]
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The cycle in work.
    #[must_use]
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    #[must_use]
    pub fn config(&self) -> &GatewayConfig {
        &self.config
    }

    /// The cycle's codec (its counts).
    #[must_use]
    pub fn codec(&self) -> &CycleCodec {
        &self.codec
    }

    #[must_use]
    pub fn link(&self) -> &LinkMonitor {
        &self.link
    }

    /// Whether the commands of the last command frame were all in.
    #[must_use]
    pub fn commands_were_complete(&self) -> bool {
        self.complete_commands
    }

    /// Cycles whose sensors were not complete at the deadline.
    #[must_use]
    pub fn late_sensors(&self) -> u64 {
        self.late_sensors
    }

    /// The processes whose first heartbeat it still waits for.
    #[must_use]
    pub fn waiting_for(&self) -> &[ProcessName] {
        &self.waiting_for
    }

    /// A heartbeat: while gathering, one process more is up.
    pub fn handle_heartbeat(&mut self, beat: &Heartbeat, now: Nanos) {
        if self.phase != Phase::Gathering {
            return;
        }
        let Some(p) = ProcessName::parse(beat.name()) else {
            return;
        };
        self.waiting_for.retain(|w| *w != p);
        if self.waiting_for.is_empty() {
            self.all_up(now);
        }
    }

    /// The supervisor's status: its running starts cycle 0 when the start is on request.
    pub fn handle_supervisor_status(&mut self, status: &SupervisorStatus, now: Nanos) {
        if !self.watch.take(status.time_ns, now) {
            return;
        }
        let listed = usize::from(status.process_count).min(status.processes.len());
        for p in &status.processes[..listed] {
            if let Some(ProcessName {
                kind: ProcessKind::MuscleNode,
                muscle: Some(i),
            }) = ProcessName::parse(p.name())
                && let Some(pid) = self.node_pids.get_mut(usize::from(i))
            {
                *pid = p.pid;
            }
        }
        if self.phase == Phase::WaitingForStart && status.safety_state() == Ok(SafetyState::Running)
        {
            self.start(now);
        }
    }

    /// The supervisor's status, with the process that published it: taken only from the
    /// supervisor's process ([`SupervisorWatch::takes_status_from`]), which alone names the
    /// muscle nodes whose commands are taken.
    pub fn handle_supervisor_status_from(
        &mut self,
        status: &SupervisorStatus,
        sender: Sender,
        now: Nanos,
    ) {
        if self.watch.takes_status_from(sender, &mut self.out) {
            self.handle_supervisor_status(status, now);
        }
    }

    /// A command, with the process that sent it: supervised, a command for a muscle is taken
    /// only from the muscle's node as the supervisor started it (its status's pid); any other
    /// sender's is dropped, counted as a rejected input, and told once per sender.
    pub fn handle_command_from(&mut self, command: &MuscleCommand, sender: Sender, now: Nanos) {
        if self.config.supervision.is_some() {
            let own = self
                .node_pids
                .get(usize::from(command.muscle))
                .copied()
                .unwrap_or(0);
            if own == 0 || !sender.is(own) {
                self.foreign_commands += 1;
                self.status.rejected_inputs += 1;
                if self.foreign_told != Some(sender) {
                    self.foreign_told = Some(sender);
                    self.out.log(
                        Level::Warn,
                        format!(
                            "a command for muscle {} from {sender}, not its node (pid {own}): dropped",
                            command.muscle
                        ),
                    );
                }
                return;
            }
        }
        self.handle_command(command, now);
    }

    /// Commands dropped because they did not come from their muscle's node.
    #[must_use]
    pub fn foreign_commands(&self) -> u64 {
        self.foreign_commands
    }

    /// A muscle node's command (in one process: no sender to check).
    pub fn handle_command(&mut self, command: &MuscleCommand, now: Nanos) {
        self.codec.on_command(command);
        if matches!(self.phase, Phase::Commands { .. }) && self.codec.commands_complete() {
            self.finish_cycle(now);
        }
    }

    /// A recorder's progress (lockstep: the cycles wait for it; real time: ignored).
    pub fn handle_recorder_progress(&mut self, p: &RecorderProgress, now: Nanos) {
        if self.config.mode != Mode::Lockstep {
            return;
        }
        // a recorder reports the newest sensors it took: none of a cycle not yet begun (a
        // progress far ahead would let the cycles run past every recorder, or wrap)
        if p.cycle > self.cycle {
            self.status.rejected_inputs += 1;
            return;
        }
        self.recorder = Some((self.recorder.map_or(p.cycle, |(c, _)| c.max(p.cycle)), now));
        self.recorder_silence_told = false;
        if matches!(self.phase, Phase::WaitingForRecorder { .. }) && !self.behind_recorder(now) {
            self.begin(now);
        }
    }

    /// Lockstep: a recorder heard within [`RECORDER_SILENT_NS`] is more than
    /// [`RECORDER_LAG_CYCLES`] behind the next cycle.
    fn behind_recorder(&self, now: Nanos) -> bool {
        self.config.mode == Mode::Lockstep
            && self.recorder.is_some_and(|(c, heard)| {
                now < heard.saturating_add(RECORDER_SILENT_NS)
                    && self.cycle > c.saturating_add(RECORDER_LAG_CYCLES)
            })
    }

    fn all_up(&mut self, now: Nanos) {
        match self.config.start {
            Start::Auto => self.start(now),
            Start::OnRequest => self.phase = Phase::WaitingForStart,
        }
    }

    fn start(&mut self, now: Nanos) {
        if self.config.cycles == 0 {
            self.end(Exit::Done);
            return;
        }
        self.cycle = 0;
        self.phase = match self.config.mode {
            Mode::Lockstep => Phase::Idle { at: now },
            Mode::Realtime => {
                // deadlines every period, the first one period from now
                self.next_deadline = now + self.config.period_ns;
                Phase::Idle {
                    at: self.next_deadline,
                }
            }
        };
        if self.config.mode == Mode::Lockstep {
            self.begin(now);
        }
    }

    /// The cycle's sensors as a message (in the slot's allocation when free).
    fn sensors_message(&mut self) -> Message {
        Message::MuscleSensors(shared_types::refill(
            &mut self.sensors_slot,
            *self.codec.sensors(),
        ))
    }

    /// Queues an output after the pending sensors, if any (the order of outputs is kept).
    fn emit(&mut self, o: Output) {
        if std::mem::take(&mut self.sensors_pending) {
            let m = self.sensors_message();
            self.out.publish(m);
        }
        self.out.push(o);
    }

    /// Its end: the cycle times so far, then the exit.
    fn end(&mut self, exit: Exit) {
        self.publish_times();
        self.phase = Phase::Done;
        self.emit(Output::Exit(exit));
    }

    /// The cycle times so far, if any (a batch that cannot go out is lost: its number shows).
    fn publish_times(&mut self) {
        if self.times.count > 0 {
            let m = Message::CycleTimes(shared_types::refill(&mut self.times_slot, self.times));
            self.emit(Output::Publish(m));
            self.times.next();
        }
    }

    fn send(&mut self, frame: Frame) {
        self.frames_sent += 1;
        self.emit(Output::Send(frame));
    }

    fn say(&mut self, event: Option<LinkEvent>) {
        if let Some(e) = event {
            // both ends of an outage go to the operator's error stream, together
            self.emit(Output::log(Level::Warn, e.to_string()));
        }
    }

    /// Begins the cycle `self.cycle`: its SYNC.
    fn begin(&mut self, now: Nanos) {
        let frame = self.codec.begin_cycle(self.cycle);
        self.send(frame);
        self.link.sync_sent(false, now);
        self.phase = Phase::Sensors { started: now };
    }

    fn publish_sensors(&mut self, started: Nanos) {
        let complete = self.codec.sensors_complete();
        if !complete {
            self.late_sensors += 1;
            self.status.late_inputs += 1;
        }
        if self.config.mode == Mode::Realtime {
            self.sensor_stream.record(if complete {
                Reception::Valid
            } else {
                Reception::Lost
            });
            self.judge_streams();
        }
        // the cycle's sensors are made when polled (a few hundred bytes moved once, not
        // through the queue), unless something waits before them
        if self.out.is_empty() {
            self.sensors_pending = true;
        } else {
            let m = self.sensors_message();
            self.out.publish(m);
        }
        self.phase = Phase::Commands { started };
    }

    fn finish_cycle(&mut self, now: Nanos) {
        let k = self.cycle;
        // stopped or starved within the cycle for longer than the hold: its commands and
        // holds were made before what happened meanwhile (a safe stop among it), so its frame
        // commands no muscle (a shorter delay is what the hold allows: the frame goes, late)
        let late_cycles = match self.phase {
            Phase::Commands { started } if self.config.mode == Mode::Realtime => {
                now.saturating_sub(started) / self.config.period_ns
            }
            _ => 0,
        };
        self.complete_commands = self.codec.commands_complete();
        if self.config.mode == Mode::Realtime {
            self.command_stream.record(if self.complete_commands {
                Reception::Valid
            } else {
                Reception::Lost
            });
            self.judge_streams();
        } else {
            // lockstep supervises no stream, but a forger on its bus is as real
            self.status.alarm = if self.forgeries.alarm(k) {
                Alarm::ForgedFrames
            } else {
                Alarm::None
            };
        }
        let frame = if late_cycles > u64::from(self.codec.hold_cycles()) {
            self.codec.stale_frame(late_cycles)
        } else {
            self.codec.command_frame()
        };
        match self.config.mode {
            Mode::Realtime => {
                if self.link.commanding() {
                    self.send(frame);
                } else {
                    self.link.command_withheld();
                }
            }
            Mode::Lockstep => {
                self.command = Some(frame);
                self.send(frame);
            }
        }
        if k % 100 == 99 {
            let status = self.bus_status(k, now, self.transport);
            self.emit(Output::Publish(Message::BusStatus(status)));
        }
        self.status.cycle = k;
        self.status.cycles_run = k + 1;
        self.cycle = k + 1;
        self.phase = match self.config.mode {
            // the next cycle begins once the shell has sent the command frame (a failed send
            // is retried first)
            Mode::Lockstep => Phase::Idle { at: now },
            Mode::Realtime => Phase::Idle {
                at: self.next_deadline,
            },
        };
    }

    /// Frames on the bus whose MAC did not hold (the codec's count), as they come: the cycles
    /// of the last two, said the first time after a quiet window.
    fn watch_forgeries(&mut self) {
        let mac = self.codec.bus_counters().mac;
        if mac <= self.forgeries.counted {
            return;
        }
        let quiet = !self.forgeries.recent(self.cycle);
        self.forgeries.counted = mac;
        self.forgeries.cycles = [self.forgeries.cycles[1], Some(self.cycle)];
        if quiet {
            self.out.log(
                Level::Warn,
                format!(
                    "frames forged on the bus at cycle {}: their MAC does not hold under the run's key ({mac} so far)",
                    self.cycle
                ),
            );
        }
    }

    /// The alarm of its streams' supervision: forged frames first (another sender on the
    /// bus), then the sensors' (without them the nodes' commands cannot be on time either);
    /// none once all are clear again.
    fn judge_streams(&mut self) {
        self.status.alarm = if self.forgeries.alarm(self.cycle) {
            Alarm::ForgedFrames
        } else if self.sensor_stream.state() == E2eState::Invalid {
            Alarm::SensorFramesMissing
        } else if self.command_stream.state() == E2eState::Invalid {
            Alarm::CommandsMissing
        } else {
            Alarm::None
        };
    }

    /// The supervision of the bus's sensor cycles and of the nodes' commands.
    #[must_use]
    pub fn streams(&self) -> (&E2eWindow, &E2eWindow) {
        (&self.sensor_stream, &self.command_stream)
    }

    /// The bus status of now, with the transport's counts `transport`.
    #[must_use]
    pub fn bus_status(&self, cycle: u64, now: Nanos, transport: TransportCounts) -> BusStatus {
        let c = self.codec.bus_counters();
        BusStatus {
            cycle,
            time_ns: now,
            frames_sent: self.frames_sent,
            frames_received: self.frames_received,
            accepted: c.accepted,
            rejected_length: c.length,
            rejected_crc: c.crc,
            rejected_unknown: c.unknown,
            rejected_repeated: c.repeated,
            rejected_stale: c.stale,
            rejected_malformed: c.malformed,
            rejected_future: c.future,
            rejected_sequence: c.sequence,
            rejected_mac: c.mac,
            lost: c.lost,
            foreign: transport.foreign,
            kernel_drops: transport.kernel_drops,
            outages: self.link.stats().outages,
            missing_commands: self.codec.stats().missing_commands,
            bus_load_percent: self.config.bus_load_percent,
        }
    }

    /// The summary lines at exit: the cycles, and one machine-readable line of the codec's
    /// rejections by reason, the transport's and the link's counts.
    #[must_use]
    pub fn summary_with(&self, transport: TransportCounts) -> [String; 2] {
        let s = self.codec.stats();
        let c = self.codec.bus_counters();
        let l = self.link.stats();
        [
            format!(
                "gateway: {} cycles, {} missing commands, {} rejected frames",
                s.cycles,
                s.missing_commands,
                c.rejected()
            ),
            format!(
                "gateway-bus: accepted={} length={} crc={} mac={} unknown={} repeated={} stale={} future={} sequence={} malformed={} lost={} foreign={} kernel_drops={} receive_buffer_bytes={} send_errors={} receive_errors={} outages={} sync_repeats={} withheld_commands={}",
                c.accepted,
                c.length,
                c.crc,
                c.mac,
                c.unknown,
                c.repeated,
                c.stale,
                c.future,
                c.sequence,
                c.malformed,
                c.lost,
                transport.foreign,
                transport.kernel_drops,
                transport.receive_buffer_bytes,
                l.send_errors,
                l.receive_errors,
                l.outages,
                l.sync_repeats,
                l.withheld_commands
            ),
        ]
    }

    /// Real time: the deadline of the next cycle has come (`now`, maybe late). One found more
    /// than a period past counts as missed with every one it skips, and the schedule moves on
    /// rather than bursting.
    fn next_realtime_deadline(&mut self, now: Nanos) {
        let target = self.next_deadline;
        let period = self.config.period_ns;
        let late = now.saturating_sub(target);
        if late > period {
            self.status.deadline_misses += late / period;
            self.codec.missed_cycles(late / period);
            self.next_deadline = target + (late / period + 1) * period;
        } else {
            self.next_deadline = target + period;
        }
    }
}

impl Core for GatewayCore {
    /// The supervisor's status before the commands: a restarted node's first command is
    /// taken when its pid came in the same wake-up.
    fn inputs(&self) -> &'static [Topic] {
        &[
            Topic::Heartbeat,
            Topic::SupervisorStatus,
            Topic::RecorderProgress,
            Topic::MuscleCommands,
        ]
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::MuscleSensors, Topic::BusStatus, Topic::CycleTimes]
    }

    /// Heartbeats while it gathers the system, the supervisor's status until a start on
    /// request, the commands always.
    fn takes(&self, topic: Topic) -> bool {
        match topic {
            Topic::MuscleCommands => true,
            Topic::Heartbeat => self.phase == Phase::Gathering,
            Topic::SupervisorStatus => {
                self.config.supervision.is_some()
                    || (self.config.start == Start::OnRequest
                        && matches!(self.phase, Phase::Gathering | Phase::WaitingForStart))
            }
            Topic::RecorderProgress => self.config.mode == Mode::Lockstep,
            _ => false,
        }
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        match message {
            Message::MuscleCommand(c) => self.handle_command(c, now),
            Message::Heartbeat(b) => self.handle_heartbeat(b, now),
            Message::SupervisorStatus(s) => self.handle_supervisor_status(s, now),
            Message::RecorderProgress(p) => self.handle_recorder_progress(p, now),
            _ => {}
        }
    }

    fn handle_message_from(&mut self, message: &Message, sender: Sender, now: Nanos) {
        match message {
            Message::MuscleCommand(c) => self.handle_command_from(c, sender, now),
            Message::SupervisorStatus(s) => self.handle_supervisor_status_from(s, sender, now),
            m => self.handle_message(m, now),
        }
    }

    /// A frame from the bus (valid or not, the bus is alive); the sensor frames of the cycle
    /// fill its sensors, everything else is rejected and counted by the codec.
    fn handle_frame(&mut self, frame: &Frame, now: Nanos) {
        self.frames_received += 1;
        let e = self.link.frame_received(self.cycle, now);
        self.say(e);
        self.codec.on_bus_frame(frame);
        self.watch_forgeries();
        if let Phase::Sensors { started } = self.phase
            && self.codec.sensors_complete()
        {
            self.publish_sensors(started);
        }
    }

    fn handle_send_error(&mut self, frame: &Frame, error: &str, now: Nanos) {
        self.frames_sent = self.frames_sent.saturating_sub(1);
        let e = self.link.send_failed(self.cycle, error, now);
        self.say(e);
        if self.config.mode == Mode::Lockstep
            && frame.id == COMMAND_ID
            && matches!(self.phase, Phase::Idle { .. })
        {
            self.phase = Phase::RetryCommand {
                at: now + self.retry_ns,
            };
        }
    }

    fn handle_receive_error(&mut self, error: &str, now: Nanos) {
        let e = self.link.receive_failed(self.cycle, error, now);
        self.say(e);
    }

    fn handle_timeout(&mut self, now: Nanos) {
        if self.phase != Phase::Done
            && let Some(lost) = self.watch.lost_since(now)
            && now >= lost + HOLD_NS + GATEWAY_LAST_NS
        {
            let why = format!(
                "{}: the cycle stopped at {} after the muscles were held for {} ms",
                self.watch.lost(now).unwrap_or(crate::Lost::Died),
                self.cycle,
                HOLD_NS / crate::MS
            );
            self.end(Exit::Failed(why));
            return;
        }
        match self.phase {
            Phase::Gathering => {
                if now.saturating_sub(self.created) >= self.config.startup_timeout_ns {
                    let names: Vec<String> =
                        self.waiting_for.iter().map(ToString::to_string).collect();
                    let why = format!(
                        "no heartbeat within {} s from: {}",
                        self.config.startup_timeout_ns / 1_000_000_000,
                        names.join(", ")
                    );
                    self.end(Exit::Failed(why));
                }
            }
            Phase::Idle { at } if now >= at => {
                let realtime = self.config.mode == Mode::Realtime;
                if realtime {
                    self.tick_late_ns = now - at;
                }
                if self.cycle >= self.config.cycles {
                    self.end(Exit::Done);
                    return;
                }
                if realtime {
                    self.next_realtime_deadline(now);
                }
                if self.behind_recorder(now) {
                    self.phase = Phase::WaitingForRecorder { since: now };
                    return;
                }
                self.begin(now);
                if realtime {
                    self.emit(Output::Measured(Measured::TickLate(self.tick_late_ns)));
                }
            }
            Phase::WaitingForRecorder { .. } if !self.behind_recorder(now) => {
                if !std::mem::replace(&mut self.recorder_silence_told, true) {
                    self.emit(Output::log(
                        Level::Warn,
                        format!(
                            "the recorder has been silent for {} ms at cycle {}: the run goes on without waiting for it",
                            RECORDER_SILENT_NS / MS,
                            self.cycle
                        ),
                    ));
                }
                self.begin(now);
            }
            Phase::Sensors { started } => match self.config.mode {
                Mode::Realtime => {
                    if now >= started + self.config.sensor_deadline_ns {
                        if !self.codec.sensors_complete() {
                            let e = self.link.check_silence(self.cycle, now);
                            self.say(e);
                        }
                        self.publish_sensors(started);
                    }
                }
                Mode::Lockstep => {
                    let (repeat, e) = self.link.sync_overdue(self.cycle, now);
                    self.say(e);
                    if repeat {
                        let frame = self.codec.repeat_sync();
                        self.send(frame);
                        self.link.sync_sent(true, now);
                    }
                }
            },
            Phase::Commands { started } => {
                if self.config.mode == Mode::Realtime
                    && now >= started + self.config.command_deadline_ns
                {
                    self.finish_cycle(now);
                }
            }
            Phase::RetryCommand { at } if now >= at => {
                self.phase = Phase::Idle { at: now };
                if let Some(f) = self.command {
                    self.send(f);
                }
            }
            Phase::Idle { .. }
            | Phase::RetryCommand { .. }
            | Phase::WaitingForRecorder { .. }
            | Phase::WaitingForStart
            | Phase::Done => {}
        }
    }

    fn handle_supervisor_gone(&mut self, now: Nanos) {
        self.watch.died(now);
    }

    /// The cycle's sensors out: the latency's start; its command frame out: the cycle's
    /// time (its latency counted only when every command was in).
    fn handle_carried_out(&mut self, now: Nanos) {
        match std::mem::replace(&mut self.given, Given::Other) {
            Given::Sensors => self.sensors_out_ns = now,
            Given::Command => {
                let latency_ns = now.saturating_sub(self.sensors_out_ns);
                let complete = self.complete_commands;
                if complete {
                    self.emit(Output::Measured(Measured::Latency(latency_ns)));
                }
                let full = self.times.push(CycleTime {
                    // the cycle the frame finished (the core is at the next one)
                    cycle: self.status.cycle,
                    tick_late_ns: self.tick_late_ns,
                    latency_ns,
                    complete,
                });
                if full {
                    self.publish_times();
                }
            }
            Given::Other => {}
        }
    }

    fn handle_transport_counts(&mut self, counts: &TransportCounts, _now: Nanos) {
        self.transport = *counts;
    }

    /// Done only with its cycles run (the run completed); before, a failure that says where
    /// it was stopped, so that nobody takes the ending for a completed run.
    fn handle_terminate(&mut self, _now: Nanos) {
        if self.phase == Phase::Done {
            return;
        }
        let exit = if self.cycle >= self.config.cycles {
            Exit::Done
        } else {
            Exit::Failed(format!(
                "terminated at cycle {} of its {}: the run did not complete",
                self.cycle, self.config.cycles
            ))
        };
        self.end(exit);
    }

    fn measures_latency(&self) -> bool {
        true
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        let end = self.watch.end_at(HOLD_NS + GATEWAY_LAST_NS);
        let phase = match self.phase {
            Phase::Gathering => Some(self.created + self.config.startup_timeout_ns),
            Phase::Idle { at } | Phase::RetryCommand { at } => Some(at),
            Phase::Sensors { started } => Some(match self.config.mode {
                Mode::Realtime => started + self.config.sensor_deadline_ns,
                Mode::Lockstep => self.link.silence_deadline(),
            }),
            Phase::Commands { started } => (self.config.mode == Mode::Realtime)
                .then_some(started + self.config.command_deadline_ns),
            Phase::WaitingForRecorder { .. } => {
                self.recorder.map(|(_, heard)| heard + RECORDER_SILENT_NS)
            }
            Phase::WaitingForStart => None,
            Phase::Done => return None,
        };
        match (phase, end) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    fn poll_output(&mut self) -> Option<Output> {
        let o = if std::mem::take(&mut self.sensors_pending) {
            Some(Output::Publish(self.sensors_message()))
        } else {
            self.out.pop()
        };
        self.given = match &o {
            Some(Output::Publish(Message::MuscleSensors(_))) => Given::Sensors,
            Some(Output::Send(f)) if f.id == COMMAND_ID => Given::Command,
            _ => Given::Other,
        };
        o
    }

    fn status(&self) -> Status {
        Status {
            rejected_inputs: self.status.rejected_inputs + self.watch.refused(),
            ..self.status
        }
    }

    fn bus_counters(&self) -> Option<can_codec::Counters> {
        Some(*self.codec.bus_counters())
    }

    fn summary(&self) -> Vec<String> {
        self.summary_with(self.transport).to_vec()
    }
}

#[cfg(test)]
mod tests;
