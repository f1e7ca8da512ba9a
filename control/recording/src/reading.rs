//! Reading a recording back: what it holds, its messages in order, a truncated one (the run
//! killed) up to where it ends.

use std::collections::BTreeMap;

use mcap::read::{LinearReader, Options};
use serde_json::Value;
use shared_types::Message;
use shared_types::json::{self, JsonError};

use crate::{FORMAT_VERSION, PROFILE, RECORDER_METADATA, RUN_METADATA, topic_of};

/// Why a file is not a recording that can be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("not an MCAP file (it does not start with MCAP's magic bytes)")]
    NotMcap,
    #[error("an MCAP file, but not a recording of this system (profile `{0}`, not `{PROFILE}`)")]
    OtherProfile(String),
    #[error("a recording of format version {0}; this version reads format {FORMAT_VERSION} only")]
    Version(String),
    #[error("the recording has no header or no run metadata: {0}")]
    Damaged(String),
}

/// Why one recorded message cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum MessageError {
    #[error("not JSON: {0}")]
    NotJson(#[from] serde_json::Error),
    #[error(transparent)]
    Json(#[from] JsonError),
}

/// One recorded message.
#[derive(Debug, Clone)]
pub struct RecordedMessage {
    pub channel: String,
    /// The system's cycle time, ns.
    pub log_time_ns: u64,
    /// The wall clock when the recorder took it, ns since the Unix epoch.
    pub publish_time_ns: u64,
    pub data: Vec<u8>,
}

impl RecordedMessage {
    /// The message as JSON.
    ///
    /// # Errors
    /// It is not JSON.
    pub fn json(&self) -> Result<Value, MessageError> {
        Ok(serde_json::from_slice(&self.data)?)
    }

    /// The system's message it is (`None`: a channel of no process core's, the bus's).
    ///
    /// # Errors
    /// It is not the JSON of its topic's message.
    pub fn message(&self) -> Result<Option<Message>, MessageError> {
        let Some(topic) = topic_of(&self.channel).filter(|t| *t != shared_types::Topic::CanBus)
        else {
            return Ok(None);
        };
        Ok(Some(json::read_message(topic, &self.json()?)?))
    }
}

/// A recording opened: its metadata, attachments and message counts.
#[derive(Debug)]
pub struct Reading<'a> {
    bytes: &'a [u8],
    pub profile: String,
    /// The `run` and `recorder` metadata (the recorder's: none when the run was killed).
    pub run: BTreeMap<String, String>,
    pub recorder: Option<BTreeMap<String, String>>,
    /// The attachments: name and bytes.
    pub attachments: Vec<(String, Vec<u8>)>,
    /// Messages per channel.
    pub counts: BTreeMap<String, u64>,
    /// Where and why it ends before its end (a run killed while recording).
    pub truncated: Option<String>,
}

impl<'a> Reading<'a> {
    /// Opens a recording held in `bytes`.
    ///
    /// # Errors
    /// It is not MCAP, not this system's, of another format version, or has no header.
    pub fn open(bytes: &'a [u8]) -> Result<Self, ReadError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(ReadError::NotMcap);
        }
        let mut r = Self {
            bytes,
            profile: String::new(),
            run: BTreeMap::new(),
            recorder: None,
            attachments: Vec::new(),
            counts: BTreeMap::new(),
            truncated: None,
        };
        let mut header = false;
        let reader = LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into())
            .map_err(|e| ReadError::Damaged(e.to_string()))?;
        for record in reader {
            match record {
                Ok(mcap::records::Record::Header(h)) => {
                    header = true;
                    r.profile = h.profile;
                }
                Ok(mcap::records::Record::Metadata(m)) if m.name == RUN_METADATA => {
                    r.run = m.metadata;
                }
                Ok(mcap::records::Record::Metadata(m)) if m.name == RECORDER_METADATA => {
                    r.recorder = Some(m.metadata);
                }
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    r.attachments.push((header.name, data.into_owned()));
                }
                Ok(_) => {}
                Err(e) => {
                    r.truncated = Some(e.to_string());
                    break;
                }
            }
        }
        if !header {
            return Err(ReadError::Damaged("no header record".into()));
        }
        if r.profile != PROFILE {
            return Err(ReadError::OtherProfile(r.profile));
        }
        let Some(version) = r.run.get("format_version") else {
            return Err(ReadError::Damaged("no run metadata".into()));
        };
        if version.split('.').next() != FORMAT_VERSION.split('.').next() {
            return Err(ReadError::Version(version.clone()));
        }
        let mut counts = BTreeMap::new();
        let stream = r.stream();
        for m in stream {
            match m {
                Ok(m) => *counts.entry(m.channel).or_insert(0u64) += 1,
                Err(e) => {
                    r.truncated.get_or_insert(e);
                    break;
                }
            }
        }
        r.counts = counts;
        Ok(r)
    }

    /// Messages in all.
    #[must_use]
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// Its messages in the order they were recorded, up to where it ends (an error, once,
    /// where a truncated or damaged recording stops).
    ///
    /// Read with the sans-IO reader of the `mcap` crate and a bound on every record's length
    /// ([`record_length_limit`]): `mcap::MessageStream` sets none for the records inside a
    /// chunk, so a damaged length there (a chunk's or a message's) made it reserve what the
    /// file said, up to exabytes, and abort.
    pub fn stream(&self) -> impl Iterator<Item = Result<RecordedMessage, String>> + 'a {
        let mut records = Some(BoundedRecords::new(self.bytes));
        let mut topics: BTreeMap<u16, String> = BTreeMap::new();
        std::iter::from_fn(move || {
            loop {
                let r = records.as_mut()?;
                let failed = match r.next()? {
                    Ok(mcap::records::Record::Channel(c)) => {
                        topics.insert(c.id, c.topic);
                        continue;
                    }
                    Ok(mcap::records::Record::Message { header, data }) => {
                        match topics.get(&header.channel_id) {
                            Some(topic) => {
                                return Some(Ok(RecordedMessage {
                                    channel: topic.clone(),
                                    log_time_ns: header.log_time,
                                    publish_time_ns: header.publish_time,
                                    data: data.into_owned(),
                                }));
                            }
                            None => format!(
                                "a message on channel {} before that channel's record",
                                header.channel_id
                            ),
                        }
                    }
                    Ok(_) => continue,
                    Err(e) => e.to_string(),
                };
                records = None;
                return Some(Err(failed));
            }
        })
    }
}

/// The longest record the reader takes: the file's length, or 16 MiB for a small file (a
/// chunk's records are compressed, so one of them may be longer than the file; none of this
/// system's messages is near 16 MiB).
#[must_use]
pub fn record_length_limit(file_len: usize) -> usize {
    file_len.max(16 << 20)
}

/// Every record of an MCAP file, a chunk's unpacked in its place, each no longer than
/// [`record_length_limit`].
struct BoundedRecords<'a> {
    buf: &'a [u8],
    reader: mcap::sans_io::linear_reader::LinearReader,
}

impl<'a> BoundedRecords<'a> {
    fn new(buf: &'a [u8]) -> Self {
        use mcap::sans_io::linear_reader::{LinearReader as SansIo, LinearReaderOptions};
        Self {
            buf,
            reader: SansIo::new_with_options(
                LinearReaderOptions::default()
                    .with_skip_end_magic(true)
                    .with_record_length_limit(record_length_limit(buf.len())),
            ),
        }
    }
}

impl Iterator for BoundedRecords<'_> {
    type Item = mcap::McapResult<mcap::records::Record<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        use mcap::sans_io::linear_reader::LinearReadEvent;
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let len = need.min(self.buf.len());
                    self.reader.insert(len).copy_from_slice(&self.buf[..len]);
                    self.reader.notify_read(len);
                    self.buf = &self.buf[len..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(
                        mcap::parse_record(opcode, data).map(mcap::records::Record::into_owned),
                    );
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}
