//! Writing a recording.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{Seek, Write};

use cores::supervisor::deployment::sha256_hex;
use shared_types::json::{self, Json};
use shared_types::{CanFrame, MAX_MUSCLES, Message, Topic};

use crate::{
    CAN_DECODED_CHANNEL, FORMAT_VERSION, MESSAGE_ENCODING, PROFILE, RECORDER_METADATA,
    RUN_METADATA, SCHEMA_ENCODING, channel_of,
};

/// Why a recording could not be written (the disk is full, the file went away).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("writing the recording: {}", chain(.0))]
    Mcap(#[from] mcap::McapError),
}

/// An error and its causes, `: ` between them (the I/O error under MCAP's).
fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

/// What a run is, for the recording's `run` metadata.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunInfo {
    /// The system's prefix, mode (`realtime`, `lockstep`), the cycle in nanoseconds.
    pub prefix: String,
    pub mode: String,
    pub cycle_ns: u64,
    /// The version of the system that recorded it.
    pub version: String,
    /// Anything else worth keeping (the robot, the controller, the command line).
    pub extra: BTreeMap<String, String>,
}

/// The gaps of one cycled stream: what is missing from the recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StreamGaps {
    pub received: u64,
    /// Cycles missing between the ones received (the publisher's step learnt from the
    /// stream: every cycle, every fifth).
    pub missing: u64,
    /// Of those, before the first message of a drain that found the recorder's buffer full
    /// (the oldest were overwritten while it was away): the recorder's own losses, at most
    /// (its publisher may have skipped some of those cycles too).
    pub missing_after_full_drain: u64,
    #[serde(skip)]
    last_cycle: Option<u64>,
    #[serde(skip)]
    step: Option<u64>,
    /// Messages taken in the drain under way.
    #[serde(skip)]
    in_drain: u64,
    /// The gap before the first of them.
    #[serde(skip)]
    gap_before_drain: u64,
}

impl StreamGaps {
    fn take(&mut self, cycle: u64) {
        self.received += 1;
        self.in_drain += 1;
        let mut missing = 0;
        if let Some(last) = self.last_cycle
            && cycle > last
        {
            let d = cycle - last;
            let step = self.step.map_or(d, |s| s.min(d));
            self.step = Some(step);
            missing = (d / step).saturating_sub(1);
            self.missing += missing;
        }
        if self.in_drain == 1 {
            self.gap_before_drain = missing;
        }
        // a cycle again or back: a publisher that started anew (no gap)
        self.last_cycle = Some(cycle);
    }

    /// The drain under way ended; its recorder's buffer held `depth` samples.
    fn end_drain(&mut self, depth: usize) {
        if self.in_drain >= depth as u64 {
            self.missing_after_full_drain += self.gap_before_drain;
        }
        self.in_drain = 0;
        self.gap_before_drain = 0;
    }
}

/// What a recording holds so far.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecordingStats {
    /// Messages per channel.
    pub messages: BTreeMap<String, u64>,
    /// Per cycled stream (`/muscle_commands/3` per muscle).
    pub streams: BTreeMap<String, StreamGaps>,
    /// Drains that found a topic's buffer full (samples may have been lost before them).
    pub full_drains: BTreeMap<String, u64>,
    /// The bytes of JSON written (before compression).
    pub json_bytes: u64,
    /// A remote recorder's link to the robot: each time it was lost, and back (wall clock).
    pub link_gaps: Vec<LinkGap>,
}

/// A time the link to the robot was lost (a recording made on another host): nothing of the
/// robot was recorded between `lost_ns` and `back_ns` (wall clock, ns since the epoch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct LinkGap {
    pub lost_ns: u64,
    /// None: not back when the recording ended.
    pub back_ns: Option<u64>,
}

impl RecordingStats {
    /// Messages in all.
    #[must_use]
    pub fn total(&self) -> u64 {
        self.messages.values().sum()
    }

    /// Cycles missing from the cycled streams, and of those the recorder's own.
    #[must_use]
    pub fn missing(&self) -> (u64, u64) {
        self.streams.values().fold((0, 0), |(a, b), s| {
            (a + s.missing, b + s.missing_after_full_drain)
        })
    }
}

/// The 1 kHz and 200 Hz streams whose cycles are checked for gaps.
fn stream_of(m: &Message) -> Option<(Topic, Option<u8>, u64)> {
    Some(match m {
        Message::MuscleSensors(s) => (Topic::MuscleSensors, None, s.cycle),
        Message::JointState(s) => (Topic::JointState, None, s.cycle),
        Message::Reference(s) => (Topic::Reference, None, s.cycle),
        Message::MuscleReferences(s) => (Topic::MuscleReferences, None, s.cycle),
        Message::MuscleCommand(s) => (Topic::MuscleCommands, Some(s.muscle), s.cycle),
        Message::Truth(s) => (Topic::Truth, None, s.cycle),
        _ => return None,
    })
}

fn stream_name(topic: Topic, muscle: Option<u8>) -> String {
    match muscle {
        Some(i) => format!("{}/{i}", channel_of(topic)),
        None => channel_of(topic),
    }
}

fn frame_kind(id: u16) -> &'static str {
    match id {
        can_codec::SYNC_ID => "sync",
        can_codec::COMMAND_ID => "command",
        i if (can_codec::SENSOR_ID_BASE..can_codec::SENSOR_ID_BASE + 16).contains(&i) => "sensors",
        _ => "unknown",
    }
}

fn frame_header_schema() -> serde_json::Value {
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "anthrob.CanFrameHeader",
        "description": "a frame's header as read from its bytes (not checked as a receiver checks it)",
        "type": "object",
        "properties": {
            "sender": {"type": "integer"},
            "id": {"type": "integer"},
            "kind": {"enum": ["sync", "command", "sensors", "unknown"]},
            "cycle": {"type": ["integer", "null"]},
            "alive": {"type": ["integer", "null"]},
            "crc_ok": {"type": "boolean"},
        },
        "required": ["sender", "id", "kind", "cycle", "alive", "crc_ok"],
    })
}

/// A recording being written.
pub struct Recording<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Each topic's channel: its id and name.
    channels: BTreeMap<Topic, (u16, String)>,
    /// The name of each cycled stream seen (its key in the stats), made once.
    stream_names: BTreeMap<(Topic, Option<u8>), String>,
    decoded_channel: u16,
    cycle_ns: u64,
    newest_cycle: u64,
    sequence: u32,
    json: String,
    stats: RecordingStats,
}

impl<W: Write + Seek> core::fmt::Debug for Recording<W> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Recording")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek> Recording<W> {
    /// A recording into `w`: its header, schemas and channels, and the run's metadata.
    ///
    /// # Errors
    /// `w` cannot be written.
    pub fn new(w: W, run: &RunInfo) -> Result<Self, RecordError> {
        let options = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("anthrob {}", run.version))
            .compression(Some(mcap::Compression::Zstd))
            // a chunk is at most a few hundred milliseconds of the run: what a killed run
            // loses at the end
            .chunk_size(Some(256 * 1024));
        let mut writer = options.create(w)?;
        let mut channels = BTreeMap::new();
        for topic in Topic::ALL {
            let schema = json::schema(topic).to_string();
            let id =
                writer.add_schema(json::schema_name(topic), SCHEMA_ENCODING, schema.as_bytes())?;
            let metadata = BTreeMap::from([("service".to_owned(), topic.spec().name.to_owned())]);
            let name = channel_of(topic);
            let channel = writer.add_channel(id, &name, MESSAGE_ENCODING, &metadata)?;
            channels.insert(topic, (channel, name));
        }
        let schema = frame_header_schema().to_string();
        let id = writer.add_schema("anthrob.CanFrameHeader", SCHEMA_ENCODING, schema.as_bytes())?;
        let decoded_channel =
            writer.add_channel(id, CAN_DECODED_CHANNEL, MESSAGE_ENCODING, &BTreeMap::new())?;
        let mut metadata = run.extra.clone();
        metadata.extend([
            ("format_version".to_owned(), FORMAT_VERSION.to_owned()),
            ("version".to_owned(), run.version.clone()),
            ("prefix".to_owned(), run.prefix.clone()),
            ("mode".to_owned(), run.mode.clone()),
            ("cycle_ns".to_owned(), run.cycle_ns.to_string()),
        ]);
        writer.write_metadata(&mcap::records::Metadata {
            name: RUN_METADATA.to_owned(),
            metadata,
        })?;
        Ok(Self {
            writer,
            channels,
            stream_names: BTreeMap::new(),
            decoded_channel,
            cycle_ns: run.cycle_ns,
            newest_cycle: 0,
            sequence: 0,
            json: String::with_capacity(64 * 1024),
            stats: RecordingStats::default(),
        })
    }

    #[must_use]
    pub fn stats(&self) -> &RecordingStats {
        &self.stats
    }

    /// The log time of a message of `cycle` (none: the newest cycle recorded).
    fn log_time(&mut self, cycle: Option<u64>) -> u64 {
        if let Some(c) = cycle {
            self.newest_cycle = self.newest_cycle.max(c);
        }
        cycle
            .unwrap_or(self.newest_cycle)
            .saturating_mul(self.cycle_ns)
    }

    fn write(&mut self, channel: u16, log_time: u64, wall_ns: u64) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.stats.json_bytes += self.json.len() as u64;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: self.sequence,
                log_time,
                publish_time: wall_ns,
            },
            self.json.as_bytes(),
        )?;
        Ok(())
    }

    /// One more message on `channel` (its name is copied once, for its first).
    fn count(messages: &mut BTreeMap<String, u64>, channel: &str) {
        if let Some(n) = messages.get_mut(channel) {
            *n += 1;
        } else {
            messages.insert(channel.to_owned(), 1);
        }
    }

    /// Writes the JSON in the buffer on `topic`'s channel and counts it.
    fn write_on(&mut self, topic: Topic, log_time: u64, wall_ns: u64) -> Result<(), RecordError> {
        let channel = self.channels[&topic].0;
        self.write(channel, log_time, wall_ns)?;
        Self::count(&mut self.stats.messages, &self.channels[&topic].1);
        Ok(())
    }

    /// A message, taken at `wall_ns` (ns since the Unix epoch).
    ///
    /// # Errors
    /// The recording cannot be written.
    pub fn record(&mut self, m: &Message, wall_ns: u64) -> Result<(), RecordError> {
        let topic = m.topic();
        let log_time = self.log_time(m.cycle());
        self.json.clear();
        json::write_message(m, &mut self.json);
        self.write_on(topic, log_time, wall_ns)?;
        if let Some((t, muscle, cycle)) = stream_of(m) {
            let muscle = muscle.filter(|&i| usize::from(i) < MAX_MUSCLES);
            let name = self
                .stream_names
                .entry((t, muscle))
                .or_insert_with(|| stream_name(t, muscle));
            if let Some(gaps) = self.stats.streams.get_mut(name.as_str()) {
                gaps.take(cycle);
            } else {
                let mut gaps = StreamGaps::default();
                gaps.take(cycle);
                self.stats.streams.insert(name.clone(), gaps);
            }
        }
        Ok(())
    }

    /// A frame of the emulated bus, raw and its header decoded.
    ///
    /// # Errors
    /// The recording cannot be written.
    pub fn record_frame(&mut self, f: &CanFrame, wall_ns: u64) -> Result<(), RecordError> {
        let frame = can_codec::Frame {
            id: f.id,
            len: f.len,
            data: f.data,
        };
        let header = frame.header();
        let log_time = self.log_time(header.map(|h| u64::from(h.0)));
        self.json.clear();
        f.write_json(&mut self.json);
        self.write_on(Topic::CanBus, log_time, wall_ns)?;
        self.json.clear();
        let _ = write!(
            self.json,
            r#"{{"sender":{},"id":{},"kind":"{}","cycle":"#,
            f.sender,
            f.id,
            frame_kind(f.id)
        );
        match header {
            Some((cycle, alive)) => write!(self.json, r#"{cycle},"alive":{alive}"#),
            None => write!(self.json, r#"null,"alive":null"#),
        }
        .unwrap_or_default();
        let _ = write!(self.json, r#","crc_ok":{}}}"#, frame.crc_matches());
        self.write(self.decoded_channel, log_time, wall_ns)?;
        Self::count(&mut self.stats.messages, CAN_DECODED_CHANNEL);
        Ok(())
    }

    /// A drain of `topic`'s subscriber ended with `received` samples. A stream that took as
    /// many as the recorder's buffer holds (`ServiceSpec::recorder_buffer`, per publisher)
    /// found it full: the gap before its first sample of this drain is the recorder's.
    pub fn end_drain(&mut self, topic: Topic, received: usize) {
        // a drain that took nothing of the topic began no stream's count
        if received == 0 {
            return;
        }
        let depth = topic.spec().recorder_buffer;
        if received >= depth {
            Self::count(&mut self.stats.full_drains, &self.channels[&topic].1);
        }
        for (_, name) in self.stream_names.iter().filter(|((t, _), _)| *t == topic) {
            if let Some(s) = self.stats.streams.get_mut(name) {
                s.end_drain(depth);
            }
        }
    }

    /// The link to the robot was lost (`lost`) or is back, at `wall_ns`: the gap is marked in
    /// the recorder's metadata (`link_gaps`).
    pub fn note_link(&mut self, lost: bool, wall_ns: u64) {
        let open = self
            .stats
            .link_gaps
            .last()
            .is_some_and(|g| g.back_ns.is_none());
        match (lost, open) {
            (true, false) => self.stats.link_gaps.push(LinkGap {
                lost_ns: wall_ns,
                back_ns: None,
            }),
            (false, true) => {
                if let Some(g) = self.stats.link_gaps.last_mut() {
                    g.back_ns = Some(wall_ns);
                }
            }
            _ => {}
        }
    }

    /// Ends the recording: the run's files as attachments (name, bytes, with their SHA-256 in
    /// the recorder's metadata), the recorder's counts, the summary and its index.
    ///
    /// # Errors
    /// The recording cannot be written.
    pub fn finish(
        mut self,
        files: &[(String, Vec<u8>)],
        extra: &BTreeMap<String, String>,
    ) -> Result<RecordingStats, RecordError> {
        let log_time = self.log_time(None);
        let mut metadata = extra.clone();
        for (name, data) in files {
            self.writer.attach(&mcap::Attachment {
                log_time,
                create_time: log_time,
                name: name.clone(),
                media_type: media_type(name).to_owned(),
                data: std::borrow::Cow::Borrowed(data),
            })?;
            metadata.insert(format!("sha256.{name}"), sha256_hex(data));
        }
        metadata.insert("messages".to_owned(), self.stats.total().to_string());
        let (missing, own) = self.stats.missing();
        metadata.insert("missing_cycles".to_owned(), missing.to_string());
        metadata.insert("missing_after_full_drain".to_owned(), own.to_string());
        // the bus's frames have no cycle of their own to count gaps by: a full drain is what
        // says some may be lost (a replay of the sim reads it)
        let bus = self
            .stats
            .full_drains
            .get(&crate::channel_of(Topic::CanBus));
        metadata.insert(
            BUS_FULL_DRAINS.to_owned(),
            bus.copied().unwrap_or(0).to_string(),
        );
        metadata.insert(
            "link_gaps".to_owned(),
            self.stats.link_gaps.len().to_string(),
        );
        metadata.insert(
            "counts".to_owned(),
            serde_json::to_string(&self.stats).unwrap_or_default(),
        );
        self.writer.write_metadata(&mcap::records::Metadata {
            name: RECORDER_METADATA.to_owned(),
            metadata,
        })?;
        self.writer.finish()?;
        Ok(self.stats)
    }
}

/// The recorder's metadata key of the drains that found the bus's buffer full.
pub const BUS_FULL_DRAINS: &str = "bus_full_drains";

fn media_type(name: &str) -> &'static str {
    match name.rsplit('.').next() {
        Some("toml") => "application/toml",
        Some("json") => "application/json",
        _ => "application/octet-stream",
    }
}
