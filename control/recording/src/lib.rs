//! A run's recording: every message that crossed the system's shared memory in one MCAP
//! file, the format ROS 2 records by default and Foxglove, PlotJuggler and the `mcap` tools
//! open.
//!
//! - One channel per topic (`/muscle_sensors`, `/truth`, ...; the emulated bus's frames raw on
//!   `/can_bus` and their headers decoded on `/can_bus/decoded`), messages as JSON with a JSON
//!   Schema per type (`shared_types::json`: exact, so that a replay reads the recorded bits
//!   back). JSON because the viewers decode it with no generated code and any language reads
//!   it; zstd chunks take most of its size back.
//! - A message's log time is the system's cycle time (its cycle times the cycle; a message
//!   without a cycle gets the newest cycle recorded), its publish time the wall clock when the
//!   recorder took it.
//! - The run's files are attachments with their SHA-256; the run's facts (version, mode,
//!   prefix, cycle) and the recorder's own counts (messages per topic, gaps in the cycled
//!   streams, drains that found a buffer full) are metadata records.
//!
//! [`Recording`] writes to any `Write + Seek` (the recorder's file, a test's buffer);
//! [`RecorderCore`] decides what the recorder process does; [`Reading`] reads a recording
//! back, a truncated one (the run killed) up to where it ends.

mod core;
mod reading;
pub mod replay;
mod writing;

pub use crate::core::{
    AFTER_DONE_NS, DRAIN_EVERY_NS, RECORDED_TOPICS, RECORDER_INPUTS, RUN_LOG_FLUSH_NS,
    RecorderCore, RecorderEnd, SUPERVISOR_SILENT_NS, ended_text, run_log_line,
};
pub use reading::{ReadError, Reading, RecordedMessage};
pub use writing::{
    BUS_FULL_DRAINS, LinkGap, RecordError, Recording, RecordingStats, RunInfo, StreamGaps,
};

use shared_types::Topic;

/// The MCAP profile of the recordings.
pub const PROFILE: &str = "anthrob";
/// The messages' encoding and their schemas'.
pub const MESSAGE_ENCODING: &str = "json";
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The decoded headers of the emulated bus's frames.
pub const CAN_DECODED_CHANNEL: &str = "/can_bus/decoded";
/// The metadata records.
pub const RUN_METADATA: &str = "run";
pub const RECORDER_METADATA: &str = "recorder";
/// The recording's format version (a reader refuses another major version). 2: heartbeats
/// numbered, the supervisor's status and a process's start with the system's cycle, a muscle
/// command's journal key with its muscle, the recorders' progress recorded. 3: the
/// supervisor's events as values (kind, process, state) with their particulars.
pub const FORMAT_VERSION: &str = "4";

/// The channel of a topic: `/` and its service's name.
#[must_use]
pub fn channel_of(topic: Topic) -> String {
    format!("/{}", topic.spec().name)
}

/// The topic of a channel, if it is one of the system's.
#[must_use]
pub fn topic_of(channel: &str) -> Option<Topic> {
    let name = channel.strip_prefix('/')?;
    Topic::ALL.into_iter().find(|t| t.spec().name == name)
}
