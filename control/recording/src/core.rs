//! The recorder's decisions: it records everything it is handed, drains its subscriptions on
//! its own period (each drain counted per topic, a full buffer's seen; how far it has recorded
//! published after each: a lockstep gateway does not run ahead of it; `run.log` flushed every
//! 100 ms), and ends when the run has ended (the supervisor's `done`, then the processes' last
//! words), when the supervisor is gone, or at the first write that fails (a full disk stops the
//! recorder, never the control).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use cores::{Core, Exit, Level, MS, Nanos, Outbox, Output, Status};
use shared_types::{CanFrame, LinkState, Message, RecorderProgress, SafetyState, Topic};

use crate::{RecordError, Recording, RecordingStats};

/// Every topic a process core publishes, the recorders' progress among them (a lockstep
/// gateway's input); the recorder takes the bus's frames too ([`RECORDER_INPUTS`]).
pub const RECORDED_TOPICS: [Topic; 24] = [
    Topic::MuscleSensors,
    Topic::Mocap,
    Topic::JointState,
    Topic::Reference,
    Topic::MuscleReferences,
    Topic::MuscleCommands,
    Topic::Heartbeat,
    Topic::SupervisorStatus,
    Topic::SupervisorEvents,
    Topic::Faults,
    Topic::DriverStatus,
    Topic::AdaptiveWeights,
    Topic::WeightsCheckpoint,
    Topic::BusStatus,
    Topic::Truth,
    Topic::Log,
    Topic::Journal,
    Topic::ProcessStarts,
    Topic::CycleTimes,
    Topic::LengthSamples,
    Topic::LinkStatus,
    Topic::RemoteRequests,
    Topic::RemoteResponses,
    Topic::RecorderProgress,
];

/// What the recorder subscribes to: every recorded topic and the emulated bus's frames.
pub const RECORDER_INPUTS: [Topic; 25] = {
    let mut inputs = [Topic::CanBus; 25];
    let mut i = 0;
    while i < RECORDED_TOPICS.len() {
        inputs[i] = RECORDED_TOPICS[i];
        i += 1;
    }
    inputs
};

/// How often it drains its subscriptions (a recorder's buffers hold 64 samples and more:
/// 64 ms of a 1 kHz topic).
pub const DRAIN_EVERY_NS: Nanos = MS;
/// How often `run.log` is flushed: a killed run keeps its lines but the last ones.
pub const RUN_LOG_FLUSH_NS: Nanos = 100 * MS;

/// After the supervisor's `done`, the processes' last heartbeats and summaries still come.
pub const AFTER_DONE_NS: Nanos = 500 * MS;
/// A supervisor silent this long after it was heard is gone (its status comes every 20 ms).
/// On a remote host, the supervisor's silence while the link to the robot is lost is the
/// link's: the recorder marks the gap and waits for the link to come back.
pub const SUPERVISOR_SILENT_NS: Nanos = 2_000 * MS;

/// Why the recorder ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RecorderEnd {
    /// The run ended (the supervisor said `done`).
    RunDone,
    /// The supervisor went silent (it died, or was killed) before saying `done`.
    SupervisorGone,
    /// The recording could not be written.
    Failed(String),
}

impl core::fmt::Display for RecorderEnd {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::RunDone => f.write_str("the run is done"),
            Self::SupervisorGone => f.write_str("the supervisor is gone"),
            Self::Failed(why) => f.write_str(why),
        }
    }
}

/// How a recorder ended, in words (none yet: it was stopped).
#[must_use]
pub fn ended_text(end: Option<&RecorderEnd>) -> String {
    end.map_or_else(|| "stopped".to_owned(), ToString::to_string)
}

/// A line of `run.log` for a process's log line or a supervisor's event (other messages have
/// none): the wall-clock time (RFC 3339, from the message's monotonic time and the offset
/// between the clocks), the level, who said it, what.
#[must_use]
pub fn run_log_line(m: &Message, wall_offset_ns: i128) -> Option<String> {
    let (time_ns, level, name, text) = match m {
        Message::Log(l) => (
            l.time_ns,
            l.level().map_or("?", |v| v.name()),
            l.name(),
            std::borrow::Cow::Borrowed(l.text()),
        ),
        Message::SupervisorEvent(e) => (
            e.time_ns,
            "event",
            "supervisor",
            std::borrow::Cow::Owned(e.words()),
        ),
        _ => return None,
    };
    let wall =
        time::OffsetDateTime::from_unix_timestamp_nanos(i128::from(time_ns) + wall_offset_ns)
            .ok()
            .and_then(|t| {
                t.format(&time::format_description::well_known::Rfc3339)
                    .ok()
            })
            .unwrap_or_else(|| format!("monotonic {time_ns} ns"));
    Some(format!("{wall} {level:<5} {name}: {text}"))
}

/// The recorder's core: a recording and the rules for ending it.
pub struct RecorderCore<W: Write + Seek> {
    recording: Option<Recording<W>>,
    /// The wall clock minus the monotonic one (the shell's, at its start).
    wall_offset_ns: i128,
    last_status: Option<Nanos>,
    done_at: Option<Nanos>,
    /// A remote host's link to the robot is lost (its tunnel says so).
    link_lost: bool,
    end: Option<RecorderEnd>,
    status: Status,
    out: Outbox,
    /// Samples of each topic taken since the last drain ended.
    drained: [usize; Topic::ALL.len()],
    /// When the next drain ends (none yet: at the first wake-up).
    next_drain: Option<Nanos>,
    /// The processes' log lines and the supervisor's events as text (a line that cannot be
    /// written is lost, never the recording).
    run_log: Option<Box<dyn Write>>,
    run_log_flush_at: Nanos,
    /// Its process, named in the progress it publishes (none: it publishes none).
    progress_pid: Option<u32>,
}

impl<W: Write + Seek> core::fmt::Debug for RecorderCore<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecorderCore")
            .field("end", &self.end)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek> RecorderCore<W> {
    /// A recorder writing `recording`; `wall_offset_ns` turns the shell's monotonic time into
    /// the wall clock (the messages' publish times).
    #[must_use]
    pub fn new(recording: Recording<W>, wall_offset_ns: i128) -> Self {
        Self {
            recording: Some(recording),
            wall_offset_ns,
            last_status: None,
            done_at: None,
            link_lost: false,
            end: None,
            status: Status::default(),
            out: Outbox::with_capacity(4),
            drained: [0; Topic::ALL.len()],
            next_drain: None,
            run_log: None,
            run_log_flush_at: 0,
            progress_pid: None,
        }
    }

    /// With the processes' log lines and the supervisor's events written to `log` as text.
    #[must_use]
    pub fn with_run_log(mut self, log: Box<dyn Write>) -> Self {
        self.run_log = Some(log);
        self
    }

    /// Publishing after each drain how far it has recorded, as process `pid`.
    #[must_use]
    pub fn publishing_progress(mut self, pid: u32) -> Self {
        self.progress_pid = Some(pid);
        self
    }

    /// When its end is due if nothing more comes (the run's `done` and its last words, the
    /// supervisor's silence); none while the link is lost or nothing was heard.
    #[must_use]
    pub fn ends_at(&self) -> Option<Nanos> {
        if self.end.is_some() {
            return None;
        }
        match (self.done_at, self.last_status) {
            (Some(d), _) => Some(d + AFTER_DONE_NS),
            (None, Some(_)) if self.link_lost => None,
            (None, Some(s)) => Some(s + SUPERVISOR_SILENT_NS),
            (None, None) => None,
        }
    }

    /// A drain ends: what each topic gave (as many as its buffer holds: it was full), the
    /// progress, and `run.log` flushed when due.
    fn end_drain(&mut self, now: Nanos) {
        if let Some(r) = &mut self.recording {
            for t in RECORDER_INPUTS {
                r.end_drain(t, self.drained[t as usize]);
            }
        }
        self.drained.fill(0);
        if let Some(pid) = self.progress_pid
            && self.recording.is_some()
        {
            self.out.push(Output::Publish(Message::RecorderProgress(
                RecorderProgress {
                    cycle: self.status.cycle,
                    pid,
                },
            )));
        }
        if now >= self.run_log_flush_at {
            if let Some(log) = &mut self.run_log {
                let _ = log.flush();
            }
            self.run_log_flush_at = now + RUN_LOG_FLUSH_NS;
        }
        self.next_drain = Some(now + DRAIN_EVERY_NS);
    }

    /// Why it ended (none: it records).
    #[must_use]
    pub fn end(&self) -> Option<&RecorderEnd> {
        self.end.as_ref()
    }

    /// What it holds so far.
    #[must_use]
    pub fn stats(&self) -> Option<&RecordingStats> {
        self.recording.as_ref().map(Recording::stats)
    }

    fn wall(&self, now: Nanos) -> u64 {
        u64::try_from(i128::from(now) + self.wall_offset_ns).unwrap_or(0)
    }

    fn failed(&mut self, e: &RecordError) {
        // the file is left as it is: what was written before opens as a truncated recording
        self.recording = None;
        let text = e.to_string();
        self.out
            .log(Level::Error, format!("{text}: the recorder stops"));
        self.out.push(Output::Exit(Exit::Failed(text.clone())));
        self.end = Some(RecorderEnd::Failed(text));
    }

    fn link_changed(&mut self, lost: bool, now: Nanos) {
        if lost == self.link_lost {
            return;
        }
        self.link_lost = lost;
        let wall = self.wall(now);
        if let Some(r) = &mut self.recording {
            r.note_link(lost, wall);
        }
        if lost {
            self.out.log(
                Level::Warn,
                "the link to the robot is lost: the recording has a gap until it is back",
            );
        } else {
            // the supervisor's silence is counted again from here
            self.last_status = self.last_status.map(|_| now);
            self.out.log(Level::Info, "the link to the robot is back");
        }
    }

    fn ending(&mut self, why: RecorderEnd) {
        if self.end.is_none() {
            self.out.push(Output::Exit(Exit::Done));
            self.end = Some(why);
        }
    }

    /// A frame of the emulated bus.
    fn handle_can_frame(&mut self, f: &CanFrame, now: Nanos) {
        let wall = self.wall(now);
        if let Some(r) = &mut self.recording
            && let Err(e) = r.record_frame(f, wall)
        {
            self.failed(&e);
        }
    }

    /// Ends the recording with the run's files attached; `None` if it failed before.
    ///
    /// # Errors
    /// The end of the recording cannot be written.
    pub fn finish(
        self,
        files: &[(String, Vec<u8>)],
        extra: &BTreeMap<String, String>,
    ) -> Option<Result<RecordingStats, RecordError>> {
        let mut extra = extra.clone();
        extra.insert("ended".to_owned(), ended_text(self.end.as_ref()));
        self.recording.map(|r| r.finish(files, &extra))
    }
}

impl<W: Write + Seek> Core for RecorderCore<W> {
    fn inputs(&self) -> &'static [Topic] {
        &RECORDER_INPUTS
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::RecorderProgress]
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        self.drained[message.topic() as usize] += 1;
        if let Some(log) = &mut self.run_log
            && let Some(line) = run_log_line(message, self.wall_offset_ns)
        {
            let _ = writeln!(log, "{line}");
        }
        if let Message::CanFrame(f) = message {
            self.handle_can_frame(f, now);
            return;
        }
        let wall = self.wall(now);
        if let Some(r) = &mut self.recording
            && let Err(e) = r.record(message, wall)
        {
            self.failed(&e);
            return;
        }
        if let Some(c) = message.cycle() {
            self.status.cycle = self.status.cycle.max(c);
        }
        self.status.cycles_run += 1;
        if let Message::SupervisorStatus(s) = message {
            self.last_status = Some(now);
            if s.safety_state() == Ok(SafetyState::Done) {
                self.done_at.get_or_insert(now);
            }
        }
        if let Message::LinkStatus(l) = message {
            self.link_changed(l.state() == Ok(LinkState::Lost), now);
        }
    }

    fn handle_timeout(&mut self, now: Nanos) {
        if self.next_drain.is_none_or(|t| now >= t) {
            self.end_drain(now);
        }
        if self.done_at.is_some_and(|t| now >= t + AFTER_DONE_NS) {
            self.ending(RecorderEnd::RunDone);
        } else if !self.link_lost
            && self
                .last_status
                .is_some_and(|t| now >= t + SUPERVISOR_SILENT_NS)
        {
            self.ending(RecorderEnd::SupervisorGone);
        }
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        if self.end.is_some() {
            return None;
        }
        let drain = self.next_drain.unwrap_or(0);
        Some(self.ends_at().map_or(drain, |e| e.min(drain)))
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }

    fn status(&self) -> Status {
        self.status
    }
}

#[cfg(test)]
mod tests;
