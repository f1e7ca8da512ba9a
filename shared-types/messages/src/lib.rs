//! Everything that crosses a process boundary.
//!
//! Every message is `#[repr(C)]`, `Copy`, `ZeroCopySend` (it lives in iceoryx2 shared memory
//! as is, no serialisation) and carries the cycle of the gateway's 1 kHz clock it belongs to.
//! Values that cross as codes are decoded by accessors into the enums of [`codes`]; every
//! service, with its limits and message type, is named once in [`topics`]; the system's
//! processes are listed once in [`processes`].
//!
//! No IO here, and no iceoryx2 runtime: only its `ZeroCopySend` trait and derive. The runtime
//! crate opens the services from these descriptions.

pub mod codes;
pub mod json;
pub mod processes;
pub mod realtime;
pub mod topics;

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

pub use codes::{
    Alarm, Command, ControllerKind, EventKind, FaultKind, JournalKind, LinkState, LogLevel, Phase,
    ProcessState, QpOutcome, SafetyState, UnknownCode, UnknownName,
};
pub use processes::{ProcessKind, ProcessName, is_visitor, system_processes};
pub use topics::*;

/// Most muscles a robot may have: the messages' fixed-size arrays, the CAN frames, the
/// robot description's check and the 1 kHz path's buffers all take this one.
pub const MAX_MUSCLES: usize = 16;

/// One muscle's sensors in a cycle, in SI units (decoded from the CAN frames).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleSensor {
    pub spindle_rad: f64,
    pub spindle_velocity_rad_s: f64,
    pub force_n: f64,
    /// Driver status bits as sent on the bus.
    pub status: u8,
    /// False when this muscle's sensor data did not arrive valid this cycle.
    pub valid: bool,
}

/// The gateway's sensor publication of cycle `cycle`: the start of every cycle.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleSensors {
    pub cycle: u64,
    pub muscle_count: u8,
    pub has_elbow: bool,
    pub elbow_rad: f64,
    pub muscles: [MuscleSensor; MAX_MUSCLES],
}

/// A motion-capture frame of the shoulder, published by the camera system (the sim) when it
/// arrives; `cycle` is the cycle it arrived in.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MocapFrame {
    pub cycle: u64,
    pub capture_time_s: f64,
    /// Shoulder orientation [w, x, y, z].
    pub shoulder_wxyz: [f64; 4],
}

/// The observer's estimate after cycle `cycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct JointState {
    pub cycle: u64,
    pub valid: bool,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    pub q_dot: [f64; 4],
    pub frame_age_s: f64,
}

/// A sample for learning the muscle lengths on (observer -> controller): a camera frame's
/// shoulder and the elbow potentiometer, with every muscle's length (spindle and the nominal
/// spring's stretch, up to the spindle's zero) at the cycle nearest the frame's exposure, as
/// the sweep samples them. Published in the cycle the frame arrived in (`cycle`), before that
/// cycle's estimate.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct LengthSample {
    pub cycle: u64,
    /// The cycle of the readings paired with the frame.
    pub reading_cycle: u64,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    pub muscle_count: u8,
    pub lengths_m: [f64; MAX_MUSCLES],
}

/// A request to the robot's supervisor from a remote host, through the tunnel
/// (`services/tunnel`): the remote side publishes it, the robot's tunnel checks it against the
/// deployment's allow-list and hands what passes to the supervisor.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct RemoteRequest {
    /// When the sender made it, in ns since the Unix epoch (the freshness the robot's tunnel
    /// checks: `cores::tunnel::FRESH_WITHIN_NS`); a request sent again keeps its id and is
    /// answered once.
    pub id: u64,
    /// The remote host, as the tunnel's configuration names it, NUL-padded.
    pub host: [u8; 32],
    /// A `Command` code.
    pub command: u8,
    /// For SWITCH_CONTROLLER: a `ControllerKind` code.
    pub controller: u8,
}

impl RemoteRequest {
    #[must_use]
    pub fn host(&self) -> &str {
        field_text(&self.host)
    }

    /// The request it asks the supervisor for.
    #[must_use]
    pub fn control_request(&self) -> ControlRequest {
        ControlRequest {
            command: self.command,
            controller: self.controller,
        }
    }
}

/// The robot's tunnel's answer to a [`RemoteRequest`]: the supervisor's, or the tunnel's
/// refusal (`accepted` false, the reason in `text`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct RemoteResponse {
    pub id: u64,
    pub host: [u8; 32],
    pub accepted: bool,
    /// The safety state after the request (`u8::MAX`: not known, the supervisor did not answer).
    pub safety_state: u8,
    pub text: [u8; 96],
}

impl RemoteResponse {
    #[must_use]
    pub fn host(&self) -> &str {
        field_text(&self.host)
    }

    #[must_use]
    pub fn text(&self) -> &str {
        field_text(&self.text)
    }

    /// The supervisor's answer in the shape of a local one.
    #[must_use]
    pub fn control_response(&self) -> ControlResponse {
        ControlResponse {
            accepted: self.accepted,
            safety_state: self.safety_state,
            text: self.text,
        }
    }
}

/// A remote host's view of its link to the robot (published by the tunnel on that host, on
/// every change and every 100 ms; never on the robot's host): whether the robot's tunnel is
/// heard, since when, how often it was lost.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct LinkStatus {
    /// Monotonic time of the remote host.
    pub time_ns: u64,
    /// A `LinkState` code.
    pub state: u8,
    /// When it entered this state.
    pub since_ns: u64,
    /// The robot's tunnel last heard this long ago (`u32::MAX`: never).
    pub last_heard_ms: u32,
    /// How many times the link was lost.
    pub losses: u32,
    /// This host's name, as the robot's tunnel knows it (what its requests carry).
    pub host: [u8; 32],
    /// Samples brought onto this host's services so far.
    pub mirrored: u64,
}

impl LinkStatus {
    /// # Errors
    /// The byte is no link state.
    pub fn state(&self) -> Result<crate::LinkState, crate::UnknownCode> {
        crate::LinkState::try_from(self.state)
    }

    #[must_use]
    pub fn host(&self) -> &str {
        field_text(&self.host)
    }
}

/// The planner's reference for cycle `cycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Reference {
    pub cycle: u64,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    pub q_dot: [f64; 4],
    pub q_ddot: [f64; 4],
    /// 0 moving, 1 holding, 2 done.
    pub phase: u8,
    pub pose: u8,
}

/// What the high level sends one muscle.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleReference {
    pub force_n: f64,
    pub lr_m_s: f64,
    pub length_rate_m_s: f64,
    pub valid: bool,
}

/// The high level's output computed at cycle `cycle`, active from `cycle + 1`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleReferences {
    pub cycle: u64,
    pub muscle_count: u8,
    /// Which controller computed it (index into cfc, dsc, ad-jf, ad-mf, ad-jfmf).
    pub controller: u8,
    /// 0 solved, 1 unreachable, 2 failed.
    pub qp_outcome: u8,
    pub joint_error: [f64; 4],
    pub joint_weight_norm: f64,
    pub muscle_weight_norm: f64,
    /// How far the demanded joint torque is inside what the muscles can make within their
    /// force bounds, N m (negative: how far out; NaN before the first step).
    pub torque_margin_nm: f64,
    pub muscles: [MuscleReference; MAX_MUSCLES],
}

/// One muscle node's command for cycle `cycle`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MuscleCommand {
    pub cycle: u64,
    pub muscle: u8,
    pub voltage_v: f64,
}

/// A CAN FD frame on the emulated bus (the same bytes a kernel CAN socket carries), with the
/// sending endpoint so that nobody receives its own frames (as on a kernel socket).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct CanFrame {
    pub sender: u32,
    pub id: u16,
    pub len: u8,
    pub data: [u8; 64],
}

/// Every process's heartbeat, every 100 ms: where it is and its loop statistics since start
/// (latency: from the wake-up that brought a cycle's input to its output published).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Heartbeat {
    /// Process name, NUL-padded.
    pub name: [u8; 32],
    pub pid: u32,
    /// Its number among its process's heartbeats, from 0 (a lost one shows).
    pub seq: u64,
    pub cycle: u64,
    pub cycles_run: u64,
    pub deadline_misses: u64,
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_max_ns: u64,
    pub latency_p999_ns: u64,
    /// Cycles the process ran on late or missing inputs (what "late" means is the process's:
    /// references for a muscle node, sensors for the gateway).
    pub late_inputs: u64,
    /// CPU time the process has used (user + system).
    pub cpu_time_ns: u64,
    /// How late the process woke for its absolute deadlines (the gateway's 1 kHz tick; zero
    /// for processes driven by their inputs).
    pub jitter_p50_ns: u64,
    pub jitter_p99_ns: u64,
    pub jitter_p999_ns: u64,
    pub jitter_max_ns: u64,
    /// Inputs rejected so far (NaN, out of range, a cycle counter that does not advance).
    pub rejected_inputs: u64,
    /// An `alarm` value: what the process can no longer do safely on its own (the supervisor
    /// safe-stops the system on one).
    pub alarm: u8,
    /// The law the process runs, an index into cfc, dsc, ad-jf, ad-mf, ad-jfmf (a muscle node:
    /// 0 for CFC's force controller, 1 for DSC's); [`NO_LAW`] for a process without one.
    pub law: u8,
}

/// The `law` of a heartbeat from a process that runs no control law.
pub const NO_LAW: u8 = u8::MAX;

impl Heartbeat {
    /// The first heartbeat of process `name` (`pid`): every figure zero.
    #[must_use]
    pub fn new(name: &str, pid: u32) -> Self {
        Self {
            name: Self::name_field(name),
            pid,
            seq: 0,
            cycle: 0,
            cycles_run: 0,
            deadline_misses: 0,
            latency_p50_ns: 0,
            latency_p99_ns: 0,
            latency_max_ns: 0,
            latency_p999_ns: 0,
            late_inputs: 0,
            cpu_time_ns: 0,
            jitter_p50_ns: 0,
            jitter_p99_ns: 0,
            jitter_p999_ns: 0,
            jitter_max_ns: 0,
            rejected_inputs: 0,
            alarm: Alarm::None.code(),
            law: NO_LAW,
        }
    }

    /// The name as text (up to the first NUL).
    #[must_use]
    pub fn name(&self) -> &str {
        field_text(&self.name)
    }

    /// A name field from text, cut at 31 bytes on a character boundary.
    #[must_use]
    pub fn name_field(name: &str) -> [u8; 32] {
        text_field(name)
    }
}

/// True for a usable system prefix: letters, digits, `_`, `-`, at most 32 characters (the
/// system's files are `anthrob_<prefix>_*`).
#[must_use]
pub fn valid_prefix(p: &str) -> bool {
    !p.is_empty()
        && p.len() <= 32
        && p.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// A fixed-size text field from `text`, NUL-padded, cut at `N - 1` bytes on a character
/// boundary.
#[must_use]
pub fn text_field<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = text.len().min(N.saturating_sub(1));
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// The text of a NUL-padded field (up to the first NUL; `?` if it is not UTF-8).
#[must_use]
pub fn field_text(field: &[u8]) -> &str {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    std::str::from_utf8(&field[..end]).unwrap_or("?")
}

/// One process in the supervisor's status.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ProcessStatus {
    pub name: [u8; 32],
    pub pid: u32,
    /// A `process_state` value.
    pub state: u8,
    pub restarts: u32,
    /// Since its last heartbeat (u32::MAX: none yet).
    pub heartbeat_age_ms: u32,
}

/// Most processes the supervisor's status lists.
pub const MAX_PROCESSES: usize = 32;

/// The supervisor's view of the system, published every 100 ms.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SupervisorStatus {
    /// CLOCK_MONOTONIC of the publication.
    pub time_ns: u64,
    /// The system's cycle: the newest the gateway's heartbeat said (a message of a cycle far
    /// beyond it is forged or wild).
    pub cycle: u64,
    /// A `safety` value, and why the system is in it.
    pub safety_state: u8,
    pub reason: [u8; 96],
    /// Index into cfc, dsc, ad-jf, ad-mf, ad-jfmf.
    pub controller: u8,
    /// Events published so far (a dashboard sees whether it missed some).
    pub events: u64,
    pub process_count: u8,
    pub processes: [ProcessStatus; MAX_PROCESSES],
}

impl SupervisorStatus {
    /// What names it in a journal (`Message::key`): its time.
    #[must_use]
    pub fn key(&self) -> u64 {
        self.time_ns
    }
}

/// Most neurons of one adaptive network (the controllers' RBF networks: up to 9 centres per
/// input, two inputs).
pub const MAX_NEURONS: usize = 81;

/// The high level's adaptive weights, published by the controller every 100 ms and kept by
/// the supervisor, which hands the newest back on `weights_checkpoint`: a restarted controller
/// continues with them instead of from zero.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct AdaptiveWeights {
    /// The high level's cycle when they were taken.
    pub cycle: u64,
    /// The controller process that learnt them (a restarted one takes only another's).
    pub pid: u32,
    /// Index into cfc, dsc, ad-jf, ad-mf, ad-jfmf (taken over only by the same controller).
    pub controller: u8,
    pub muscle_count: u8,
    pub joint_neurons: u16,
    pub muscle_neurons: u16,
    /// One network per joint, then one per muscle; the first `*_neurons` weights of each.
    pub joint: [[f64; MAX_NEURONS]; 4],
    pub muscle: [[f64; MAX_NEURONS]; MAX_MUSCLES],
}

impl AdaptiveWeights {
    /// No weights (all zero, no networks).
    #[must_use]
    pub const fn empty() -> Self {
        Self {
            cycle: 0,
            pid: 0,
            controller: 0,
            muscle_count: 0,
            joint_neurons: 0,
            muscle_neurons: 0,
            joint: [[0.0; MAX_NEURONS]; 4],
            muscle: [[0.0; MAX_NEURONS]; MAX_MUSCLES],
        }
    }
}

/// One entry of the supervisor's event log (restarts, faults, transitions): what it is as
/// values (its kind, the process it is about, the safety state after it) and its particulars
/// in words. [`SupervisorEvent::words`] says it whole, at the edge (the dashboard, a log).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SupervisorEvent {
    pub seq: u64,
    pub time_ns: u64,
    /// An [`EventKind`] code.
    pub kind: u8,
    /// The safety state after it (a [`SafetyState`] code).
    pub safety_state: u8,
    /// The process it is about ([`ProcessName::code`]; [`processes::NO_PROCESS`]: none).
    pub process: u16,
    /// Its particulars: a state's reason, how a process died, a request's answer.
    pub detail: [u8; 116],
}

/// A request to the supervisor (request-response).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct ControlRequest {
    /// A `command` value.
    pub command: u8,
    /// For SWITCH_CONTROLLER: index into cfc, dsc, ad-jf, ad-mf, ad-jfmf.
    pub controller: u8,
}

/// The supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct ControlResponse {
    pub accepted: bool,
    /// The safety state after the command.
    pub safety_state: u8,
    pub text: [u8; 96],
}

/// The gateway's bus figures, published every 100 ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct BusStatus {
    pub cycle: u64,
    pub time_ns: u64,
    pub frames_sent: u64,
    pub frames_received: u64,
    pub accepted: u64,
    pub rejected_length: u64,
    pub rejected_crc: u64,
    pub rejected_unknown: u64,
    pub rejected_repeated: u64,
    pub rejected_stale: u64,
    pub rejected_malformed: u64,
    /// SYNCs beyond the cycle window (forged or wild cycles).
    pub rejected_future: u64,
    /// Alive counters out of sequence.
    pub rejected_sequence: u64,
    /// Frames whose MAC did not hold: made without the run's bus key (forged).
    pub rejected_mac: u64,
    /// Frames the alive counters show were never received.
    pub lost: u64,
    pub foreign: u64,
    pub kernel_drops: u64,
    pub outages: u64,
    pub missing_commands: u64,
    /// The layout's computed load at 1 kHz, percent.
    pub bus_load_percent: f64,
}

/// The simulated robot's ground truth of a cycle, before it steps under the cycle's commands
/// (what no sensor reads exactly): for recordings, reports and tests. No process of the
/// control takes it; a real robot has none.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Truth {
    pub cycle: u64,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    /// Body angular velocity (humerus frame), elbow rate.
    pub q_dot: [f64; 4],
    pub muscle_count: u8,
    /// The true tendon forces (the force sensors' quantity without their noise).
    pub force_n: [f64; MAX_MUSCLES],
    /// The voltages the drivers applied in the step before.
    pub applied_voltage_v: [f64; MAX_MUSCLES],
}

impl Truth {
    /// The largest true tendon force of its muscles (NaN: none is finite).
    #[must_use]
    pub fn largest_force_n(&self) -> f64 {
        self.force_n[..usize::from(self.muscle_count).min(MAX_MUSCLES)]
            .iter()
            .copied()
            .filter(|f| f.is_finite())
            .fold(f64::NAN, f64::max)
    }
}

/// A process's log line (what it says on stdout or stderr), for recorders and dashboards.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct LogLine {
    /// CLOCK_MONOTONIC when it was said.
    pub time_ns: u64,
    /// A `log level` value.
    pub level: u8,
    pub name: [u8; 32],
    /// The line, cut at 159 bytes on a character boundary.
    pub text: [u8; 160],
}

impl LogLine {
    /// The level of the line.
    ///
    /// # Errors
    /// A byte that is no level.
    pub fn level(&self) -> Result<LogLevel, UnknownCode> {
        LogLevel::try_from(self.level)
    }

    #[must_use]
    pub fn text(&self) -> &str {
        field_text(&self.text)
    }

    #[must_use]
    pub fn name(&self) -> &str {
        field_text(&self.name)
    }
}

/// Entries in one [`JournalBatch`].
pub const JOURNAL_BATCH: usize = 64;

/// One thing a process's core was handed or asked, in the order its shell did it: what a
/// replay does again to the same core (`anthrob replay`). A message is named by its topic and
/// key ([`Message::key`]); the recording holds the message itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct JournalEntry {
    /// The time the core was given (CLOCK_MONOTONIC), ns.
    pub time_ns: u64,
    /// A message's key ([`Message::key`]).
    pub key: u64,
    /// A `journal kind` value.
    pub kind: u8,
    /// A message's topic ([`Topic::code`]).
    pub topic: u8,
    /// Who published a message, as the transport told it (its pid; 0: it could not say).
    pub sender_pid: u32,
}

impl JournalEntry {
    /// What it is.
    ///
    /// # Errors
    /// A byte that is no journal kind.
    pub fn kind(&self) -> Result<JournalKind, UnknownCode> {
        JournalKind::try_from(self.kind)
    }
}

/// A process's journal, [`JOURNAL_BATCH`] entries at a time (published when full and at the
/// process's end; `seq` counts the batches, so a lost one shows).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct JournalBatch {
    /// The process (`muscle-node-3`).
    pub name: [u8; 32],
    pub pid: u32,
    /// The batch's number in its process's journal, from 0.
    pub seq: u64,
    /// The entries used, from the start.
    pub count: u16,
    pub entries: [JournalEntry; JOURNAL_BATCH],
}

impl JournalBatch {
    /// An empty batch of process `name`.
    #[must_use]
    pub fn new(name: &str, pid: u32) -> Self {
        Self {
            name: text_field(name),
            pid,
            seq: 0,
            count: 0,
            entries: [JournalEntry::default(); JOURNAL_BATCH],
        }
    }

    #[must_use]
    pub fn name(&self) -> &str {
        field_text(&self.name)
    }

    /// The entries used.
    #[must_use]
    pub fn used(&self) -> &[JournalEntry] {
        &self.entries[..usize::from(self.count).min(JOURNAL_BATCH)]
    }
}

/// Cycles in one [`CycleTimes`].
pub const CYCLE_TIMES_BATCH: usize = 64;

/// How one cycle went in time, as the gateway measured it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct CycleTime {
    pub cycle: u64,
    /// How late the gateway woke for the cycle's deadline (0 in lockstep: no deadline).
    pub tick_late_ns: u64,
    /// From the cycle's sensors published to its command frame sent.
    pub latency_ns: u64,
    /// Every muscle's command was in when the frame went out (else the frame held the
    /// missing ones' last commands, and the latency is the deadline's).
    pub complete: bool,
}

/// The gateway's cycle times, [`CYCLE_TIMES_BATCH`] cycles at a time (published when full and
/// at its end; `seq` counts the batches, so a lost one shows): the system's cycle latency
/// for recorders, cycle by cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct CycleTimes {
    pub pid: u32,
    /// The batch's number, from 0.
    pub seq: u64,
    /// The cycles used, from the start.
    pub count: u16,
    pub cycles: [CycleTime; CYCLE_TIMES_BATCH],
}

impl CycleTimes {
    /// An empty batch of the gateway `pid`.
    #[must_use]
    pub fn new(pid: u32) -> Self {
        Self {
            pid,
            seq: 0,
            count: 0,
            cycles: [CycleTime::default(); CYCLE_TIMES_BATCH],
        }
    }

    /// The cycles used.
    #[must_use]
    pub fn used(&self) -> &[CycleTime] {
        &self.cycles[..usize::from(self.count).min(CYCLE_TIMES_BATCH)]
    }

    /// Adds a cycle, in place; true when the batch is then full (publish it, then
    /// [`CycleTimes::next`]). The cycle just added again (its command frame sent once more) is
    /// not added twice.
    pub fn push(&mut self, time: CycleTime) -> bool {
        if self.used().last().is_some_and(|t| t.cycle == time.cycle) {
            return false;
        }
        let i = usize::from(self.count);
        if let Some(slot) = self.cycles.get_mut(i) {
            *slot = time;
            self.count += 1;
        }
        usize::from(self.count) >= CYCLE_TIMES_BATCH
    }

    /// Empties it for the next batch.
    pub fn next(&mut self) {
        self.seq += 1;
        self.count = 0;
    }
}

/// What a [`ProcessStart`] says of the supervisor that started the process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StartedBy {
    pub status_timeout_ns: u64,
    pub supervisor_pid: u32,
    pub system_cycle: u64,
}

/// The bytes of a [`ProcessStart`]'s command line.
pub const MAX_ARGV_BYTES: usize = 2048;

/// A process has started: what a replay needs to build its core again (published once, by
/// its shell, before its core is handed anything).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct ProcessStart {
    /// CLOCK_MONOTONIC when it started (the time its core was made with).
    pub time_ns: u64,
    pub pid: u32,
    pub name: [u8; 32],
    /// How long the supervisor's status may be silent (0: no supervisor started it).
    pub status_timeout_ns: u64,
    /// The supervisor that started it (0: none), whose statuses alone it takes.
    pub supervisor_pid: u32,
    /// The system's cycle when it started, as that supervisor knew it.
    pub system_cycle: u64,
    /// Its arguments after the program's name, as a JSON array of strings.
    pub argv: [u8; MAX_ARGV_BYTES],
    /// The arguments did not fit (a replay cannot build it).
    pub argv_truncated: bool,
}

impl ProcessStart {
    /// The start of process `name` with these arguments (after the program's name).
    #[must_use]
    pub fn new(
        name: &str,
        pid: u32,
        time_ns: u64,
        supervisor: Option<StartedBy>,
        args: &[String],
    ) -> Self {
        let json = serde_json::to_string(args).unwrap_or_default();
        let by = supervisor.unwrap_or_default();
        Self {
            time_ns,
            pid,
            name: text_field(name),
            status_timeout_ns: by.status_timeout_ns,
            supervisor_pid: by.supervisor_pid,
            system_cycle: by.system_cycle,
            argv: text_field(&json),
            argv_truncated: json.len() >= MAX_ARGV_BYTES,
        }
    }

    #[must_use]
    pub fn name(&self) -> &str {
        field_text(&self.name)
    }

    /// Its arguments (none when they did not fit or are not a list of strings).
    #[must_use]
    pub fn args(&self) -> Option<Vec<String>> {
        if self.argv_truncated {
            return None;
        }
        serde_json::from_str(field_text(&self.argv)).ok()
    }
}

/// How far a recorder has recorded: the newest cycle of the gateway's sensors it took.
/// Published after every drain; a lockstep gateway does not run more than
/// `RECORDER_LAG_CYCLES` ahead of a recorder it hears (the recording of a lockstep run is
/// whole), a real-time one never waits for it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct RecorderProgress {
    pub cycle: u64,
    pub pid: u32,
}

/// A fault for the simulated robot to have, from now for `duration_ms`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct FaultRequest {
    /// A `fault` value.
    pub kind: u8,
    /// The muscle of a sensor fault.
    pub muscle: u8,
    /// Per frame, for the bus faults (0 to 1).
    pub rate: f64,
    /// The delay in ms (BUS_DELAY) or the force in N (SENSOR_RANGE).
    pub param: f64,
    pub duration_ms: u32,
    /// Seeds the bus faults' random draws (the same seed, the same frames hit).
    pub seed: u64,
}

/// What the simulated robot's motor drivers did, published on every change of `cut` and every
/// 100 ms (CLOCK_MONOTONIC times, comparable across processes).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct DriverStatus {
    pub time_ns: u64,
    /// Plant steps so far.
    pub steps: u64,
    /// Steps the drivers' own clock took without a command frame.
    pub steps_without_commands: u64,
    /// When the last command frame arrived.
    pub last_command_ns: u64,
    /// The drivers' clock (their steps) at the last command frame, and when the last driver
    /// was cut (0: not all are): the watchdog's time on the robot's own clock.
    pub last_command_step: u64,
    pub all_cut_step: u64,
    /// Drivers whose watchdog has cut the voltage.
    pub cut: u8,
    pub muscle_count: u8,
    /// When the last driver was cut (0: not all are).
    pub all_cut_ns: u64,
    /// The largest |voltage| applied in the last step.
    pub max_abs_voltage_v: f64,
    /// Faults active in the physical world (a bit per `fault` kind).
    pub active_faults: u32,
    /// Frames the injected bus faults hit so far.
    pub frames_faulted: u64,
    /// Frames the drivers rejected so far (CRC, repeated, stale, unknown...).
    pub rejected_frames: u64,
    /// Of those, corrupted ones (CRC, length, malformed).
    pub rejected_corrupt: u64,
}

impl Reference {
    /// Where the reference is on its trajectory.
    ///
    /// # Errors
    /// A byte that is no phase.
    pub fn phase(&self) -> Result<Phase, UnknownCode> {
        Phase::try_from(self.phase)
    }
}

impl MuscleReferences {
    /// The controller that computed them.
    ///
    /// # Errors
    /// A byte that is no controller.
    pub fn controller(&self) -> Result<ControllerKind, UnknownCode> {
        ControllerKind::try_from(self.controller)
    }

    /// How the force distribution ended.
    ///
    /// # Errors
    /// A byte that is no outcome.
    pub fn qp_outcome(&self) -> Result<QpOutcome, UnknownCode> {
        QpOutcome::try_from(self.qp_outcome)
    }
}

impl Heartbeat {
    /// The process's alarm.
    ///
    /// # Errors
    /// A byte that is no alarm.
    pub fn alarm(&self) -> Result<Alarm, UnknownCode> {
        Alarm::try_from(self.alarm)
    }
}

impl ProcessStatus {
    /// The process's state.
    ///
    /// # Errors
    /// A byte that is no process state.
    pub fn state(&self) -> Result<ProcessState, UnknownCode> {
        ProcessState::try_from(self.state)
    }

    /// The name as text.
    #[must_use]
    pub fn name(&self) -> &str {
        field_text(&self.name)
    }
}

impl SupervisorStatus {
    /// The system's safety state.
    ///
    /// # Errors
    /// A byte that is no safety state.
    pub fn safety_state(&self) -> Result<SafetyState, UnknownCode> {
        SafetyState::try_from(self.safety_state)
    }

    /// The controller the system runs.
    ///
    /// # Errors
    /// A byte that is no controller.
    pub fn controller(&self) -> Result<ControllerKind, UnknownCode> {
        ControllerKind::try_from(self.controller)
    }

    /// The processes it lists.
    #[must_use]
    pub fn processes(&self) -> &[ProcessStatus] {
        &self.processes[..usize::from(self.process_count).min(MAX_PROCESSES)]
    }

    /// The reason as text.
    #[must_use]
    pub fn reason(&self) -> &str {
        field_text(&self.reason)
    }
}

impl AdaptiveWeights {
    /// The controller that learnt them.
    ///
    /// # Errors
    /// A byte that is no controller.
    pub fn controller(&self) -> Result<ControllerKind, UnknownCode> {
        ControllerKind::try_from(self.controller)
    }
}

impl ControlRequest {
    /// A request of `command`; `controller` for a switch.
    #[must_use]
    pub fn new(command: Command, controller: Option<ControllerKind>) -> Self {
        Self {
            command: command.code(),
            controller: controller.map_or(0, ControllerKind::code),
        }
    }

    /// The command asked for.
    ///
    /// # Errors
    /// A byte that is no command.
    pub fn command(&self) -> Result<Command, UnknownCode> {
        Command::try_from(self.command)
    }

    /// The controller a switch asks for.
    ///
    /// # Errors
    /// A byte that is no controller.
    pub fn controller(&self) -> Result<ControllerKind, UnknownCode> {
        ControllerKind::try_from(self.controller)
    }
}

impl ControlResponse {
    /// The safety state after the request.
    ///
    /// # Errors
    /// A byte that is no safety state.
    pub fn safety_state(&self) -> Result<SafetyState, UnknownCode> {
        SafetyState::try_from(self.safety_state)
    }

    /// The answer as text.
    #[must_use]
    pub fn text(&self) -> &str {
        field_text(&self.text)
    }
}

impl FaultRequest {
    /// The fault asked for.
    ///
    /// # Errors
    /// A byte that is no fault.
    pub fn kind(&self) -> Result<FaultKind, UnknownCode> {
        FaultKind::try_from(self.kind)
    }
}

impl SupervisorEvent {
    /// The event `seq` at `time_ns`: `kind`, about `process`, the state after it, its
    /// particulars (cut to the field, at a character's end).
    #[must_use]
    pub fn new(
        seq: u64,
        time_ns: u64,
        kind: EventKind,
        process: Option<ProcessName>,
        state: SafetyState,
        detail: &str,
    ) -> Self {
        Self {
            seq,
            time_ns,
            kind: kind.code(),
            safety_state: state.code(),
            process: process.map_or(processes::NO_PROCESS, ProcessName::code),
            detail: text_field(detail),
        }
    }

    /// What it is.
    ///
    /// # Errors
    /// A byte that is no kind.
    pub fn kind(&self) -> Result<EventKind, UnknownCode> {
        EventKind::try_from(self.kind)
    }

    /// The safety state after it.
    ///
    /// # Errors
    /// A byte that is no state.
    pub fn safety_state(&self) -> Result<SafetyState, UnknownCode> {
        SafetyState::try_from(self.safety_state)
    }

    /// The process it is about, if any (bytes that are no process: none).
    #[must_use]
    pub fn process(&self) -> Option<ProcessName> {
        ProcessName::from_code(self.process)
    }

    /// Whether it is `kind` about `process`.
    #[must_use]
    pub fn is(&self, kind: EventKind, process: ProcessName) -> bool {
        self.kind() == Ok(kind) && self.process() == Some(process)
    }

    /// Whether it is a change to the safety state `state`.
    #[must_use]
    pub fn is_state(&self, state: SafetyState) -> bool {
        self.kind() == Ok(EventKind::State) && self.safety_state() == Ok(state)
    }

    /// Its particulars.
    #[must_use]
    pub fn detail(&self) -> &str {
        field_text(&self.detail)
    }

    /// The event said whole: `state safe-stop: <reason>`, `muscle-node-3 died (SIGKILL):
    /// restart 1 in 20 ms`, `request refused: <why>`; the particulars alone for the kinds
    /// whose particulars name their process themselves.
    #[must_use]
    pub fn words(&self) -> String {
        Self::words_of(
            self.kind(),
            self.process(),
            self.safety_state(),
            self.detail(),
        )
    }

    /// The words of an event of these values, its particulars whole (a log line is not cut
    /// to the message's field).
    #[must_use]
    pub fn words_of(
        kind: Result<EventKind, UnknownCode>,
        process: Option<ProcessName>,
        state: Result<SafetyState, UnknownCode>,
        detail: &str,
    ) -> String {
        let process = process.map_or_else(|| "a process".to_owned(), |p| p.to_string());
        match kind {
            Ok(EventKind::State) => format!(
                "state {}: {detail}",
                state.map_or("unknown", SafetyState::name)
            ),
            Ok(EventKind::Restarted) => format!("{process} restarted ({detail})"),
            Ok(EventKind::Died) => format!("{process} died {detail}"),
            Ok(EventKind::Stalled) => format!("{process} stalled: {detail}"),
            Ok(EventKind::RequestAccepted) => format!("request accepted: {detail}"),
            Ok(EventKind::RequestRefused) => format!("request refused: {detail}"),
            Ok(
                EventKind::Impostor
                | EventKind::ForeignPublisher
                | EventKind::FromProcess
                | EventKind::SafeStopSignal
                | EventKind::Silent,
            ) => detail.to_owned(),
            Err(e) => format!("({e}) {detail}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_is_values_and_says_itself_whole_at_the_edge() {
        let died = SupervisorEvent::new(
            4,
            7,
            EventKind::Died,
            Some(ProcessName::muscle_node(3)),
            SafetyState::Running,
            "(SIGKILL): restart 1 in 20 ms",
        );
        assert!(died.is(EventKind::Died, ProcessName::muscle_node(3)));
        assert!(!died.is(EventKind::Died, ProcessName::muscle_node(4)));
        assert!(!died.is_state(SafetyState::Running));
        assert_eq!(
            died.words(),
            "muscle-node-3 died (SIGKILL): restart 1 in 20 ms"
        );
        let stop = SupervisorEvent::new(
            5,
            8,
            EventKind::State,
            None,
            SafetyState::SafeStop,
            "operator request",
        );
        assert!(stop.is_state(SafetyState::SafeStop) && stop.process().is_none());
        assert_eq!(stop.words(), "state safe-stop: operator request");
        // bytes that are none of the values: said as such, never taken for one
        let mut forged = stop;
        forged.kind = 200;
        forged.safety_state = 9;
        assert!(!forged.is_state(SafetyState::SafeStop));
        assert_eq!(
            forged.words(),
            "(unknown supervisor event code 200) operator request"
        );
        forged.kind = EventKind::State.code();
        assert_eq!(forged.words(), "state unknown: operator request");
    }

    #[test]
    fn cycle_times_fill_in_place_and_say_when_full() {
        let mut t = CycleTimes::new(5);
        let time = |cycle| CycleTime {
            cycle,
            ..CycleTime::default()
        };
        for c in 0..CYCLE_TIMES_BATCH as u64 - 1 {
            assert!(!t.push(time(c)));
        }
        assert!(!t.push(time(62)), "a cycle sent again is not added twice");
        assert!(t.push(time(63)), "the 64th fills it");
        assert_eq!(t.used().len(), CYCLE_TIMES_BATCH);
        assert!(t.push(time(64)), "a full batch takes no more");
        assert_eq!(t.used()[63].cycle, 63);
        t.next();
        assert_eq!((t.seq, t.used().len()), (1, 0));
    }

    #[test]
    fn heartbeat_names_round_trip_and_truncate_safely() {
        let h = Heartbeat::new("muscle-node-10", 1);
        assert_eq!(h.name(), "muscle-node-10");
        let long = "é".repeat(40);
        let f = Heartbeat::name_field(&long);
        assert!(std::str::from_utf8(&f[..f.iter().position(|&b| b == 0).unwrap()]).is_ok());
    }

    #[test]
    fn codes_in_messages_decode_or_say_what_is_wrong() {
        let mut h = Heartbeat::new("observer", 1);
        assert_eq!(h.alarm(), Ok(Alarm::None));
        h.alarm = 200;
        assert_eq!(h.alarm().unwrap_err().to_string(), "unknown alarm code 200");
        let r = ControlRequest::new(Command::SwitchController, Some(ControllerKind::Cfc));
        assert_eq!(r.command(), Ok(Command::SwitchController));
        assert_eq!(r.controller(), Ok(ControllerKind::Cfc));
    }
}
