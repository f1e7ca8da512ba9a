//! The recorder's decisions: it records everything it is handed, and ends when the run has
//! ended (the supervisor's `done`, then the processes' last words), when the supervisor is
//! gone, or at the first write that fails (a full disk stops the recorder, never the control).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use cores::{Core, Exit, Level, MS, Nanos, Outbox, Output, Status};
use shared_types::{CanFrame, LinkState, Message, SafetyState, Topic};

use crate::{RecordError, Recording, RecordingStats};

/// Every topic a process core publishes (the bus's frames come through
/// [`RecorderCore::handle_can_frame`]), the recorders' progress among them (a lockstep
/// gateway's input).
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
            l.text(),
        ),
        Message::SupervisorEvent(e) => (e.time_ns, "event", "supervisor", e.text()),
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
        }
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
    pub fn handle_can_frame(&mut self, f: &CanFrame, now: Nanos) {
        let wall = self.wall(now);
        if let Some(r) = &mut self.recording
            && let Err(e) = r.record_frame(f, wall)
        {
            self.failed(&e);
        }
    }

    /// A drain of `topic` took `received` samples: as many as a recorder's buffer holds means
    /// the buffer was full, and samples before them may be lost (the recorder's own).
    pub fn handle_drained(&mut self, topic: Topic, received: usize) {
        if let Some(r) = &mut self.recording {
            r.end_drain(topic, received);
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
        &RECORDED_TOPICS
    }

    fn outputs(&self) -> &'static [Topic] {
        &[]
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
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
        match (self.done_at, self.last_status) {
            (Some(d), _) => Some(d + AFTER_DONE_NS),
            (None, Some(_)) if self.link_lost => None,
            (None, Some(s)) => Some(s + SUPERVISOR_SILENT_NS),
            (None, None) => None,
        }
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
