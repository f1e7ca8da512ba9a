//! Reading a recording back: what it holds, its messages in order, a truncated one (the run
//! killed) up to where it ends.

use std::collections::BTreeMap;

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
        // the records of the file itself (a chunk's left packed): the header, the metadata
        for record in BoundedRecords::new(bytes, false) {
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
                    r.truncated = Some(e);
                    break;
                }
            }
        }
        if !header {
            return Err(ReadError::Damaged(
                r.truncated.unwrap_or_else(|| "no header record".into()),
            ));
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
        let mut records = Some(BoundedRecords::new(self.bytes, true));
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
                    Err(e) => e,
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

/// Every record of an MCAP file (a chunk's unpacked in its place, or the chunk itself), each
/// no longer than [`record_length_limit`] and each length inside it within it
/// ([`lengths_fit`]) before the `mcap` crate parses it.
struct BoundedRecords<'a> {
    buf: &'a [u8],
    reader: mcap::sans_io::linear_reader::LinearReader,
}

impl<'a> BoundedRecords<'a> {
    fn new(buf: &'a [u8], unpack_chunks: bool) -> Self {
        use mcap::sans_io::linear_reader::{LinearReader as SansIo, LinearReaderOptions};
        Self {
            buf,
            reader: SansIo::new_with_options(
                LinearReaderOptions::default()
                    .with_skip_end_magic(true)
                    .with_emit_chunks(!unpack_chunks)
                    .with_record_length_limit(record_length_limit(buf.len())),
            ),
        }
    }
}

impl Iterator for BoundedRecords<'_> {
    type Item = Result<mcap::records::Record<'static>, String>;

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
                    if let Err(why) = lengths_fit(opcode, data) {
                        return Some(Err(why));
                    }
                    return Some(
                        mcap::parse_record(opcode, data)
                            .map(mcap::records::Record::into_owned)
                            .map_err(|e| e.to_string()),
                    );
                }
                Err(e) => return Some(Err(e.to_string())),
            }
        }
        None
    }
}

/// A record's body read field by field, only to see that every length in it fits.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: u64) -> Option<&'a [u8]> {
        let n = usize::try_from(n).ok().filter(|&n| n <= self.0.len())?;
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Some(head)
    }

    fn skip(&mut self, n: u64) -> Option<()> {
        self.take(n).map(|_| ())
    }

    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Option<u64> {
        self.take(8).map(|b| {
            let mut a = [0; 8];
            a.copy_from_slice(b);
            u64::from_le_bytes(a)
        })
    }

    /// A string or byte array with a u32 length.
    fn string(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(u64::from(n))
    }

    /// A map of strings to strings (its u32 length in bytes, then the entries).
    fn string_map(&mut self) -> Option<()> {
        let n = self.u32()?;
        let mut entries = Fields(self.take(u64::from(n))?);
        while !entries.0.is_empty() {
            entries.string()?;
            entries.string()?;
        }
        Some(())
    }

    /// A map or array of fixed-size entries (its u32 length in bytes).
    fn fixed(&mut self) -> Option<()> {
        let n = self.u32()?;
        self.skip(u64::from(n))
    }
}

/// Whether every length inside a record of `opcode` (its strings, maps, arrays and data)
/// lies within its body, and a chunk's unpacked size within [`record_length_limit`] of the
/// file: the `mcap` crate reserves what a length says before it reads (a string's `u32` made
/// it reserve 4 GiB of a 150 KB file), and an allocation the machine cannot back aborts.
fn lengths_fit(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut f = Fields(body);
    let fits = match opcode {
        // header: profile, library
        0x01 => f.string().and_then(|()| f.string()),
        // schema: id, name, encoding, data
        0x03 => f
            .skip(2)
            .and_then(|()| f.string())
            .and_then(|()| f.string())
            .and_then(|()| f.string()),
        // channel: id, schema id, topic, message encoding, metadata
        0x04 => f
            .skip(4)
            .and_then(|()| f.string())
            .and_then(|()| f.string())
            .and_then(|()| f.string_map()),
        // chunk: start, end, uncompressed size and crc, compression, records
        0x06 => f.skip(16).and_then(|()| f.u64()).and_then(|unpacked| {
            let limit = record_length_limit(body.len());
            (usize::try_from(unpacked).is_ok_and(|u| u <= limit))
                .then_some(())
                .and_then(|()| f.skip(4))
                .and_then(|()| f.string())
                .and_then(|()| f.u64())
                .and_then(|n| f.skip(n))
        }),
        // message index: channel, records
        0x07 => f.skip(2).and_then(|()| f.fixed()),
        // chunk index: times, offset, length, message index offsets, its length, compression
        0x08 => f
            .skip(32)
            .and_then(|()| f.fixed())
            .and_then(|()| f.skip(8))
            .and_then(|()| f.string()),
        // attachment: times, name, media type, data
        0x09 => f
            .skip(16)
            .and_then(|()| f.string())
            .and_then(|()| f.string())
            .and_then(|()| f.u64())
            .and_then(|n| f.skip(n)),
        // attachment index: offset, length, times, size, name, media type
        0x0A => f
            .skip(40)
            .and_then(|()| f.string())
            .and_then(|()| f.string()),
        // statistics: counts and times, then the per-channel counts
        0x0B => f.skip(42).and_then(|()| f.fixed()),
        // metadata: name, entries
        0x0C => f.string().and_then(|()| f.string_map()),
        // metadata index: offset, length, name
        0x0D => f.skip(16).and_then(|()| f.string()),
        // footer, message, summary offset, data end, and records of later versions: no
        // length inside that the crate reserves by
        _ => Some(()),
    };
    fits.ok_or_else(|| {
        format!(
            "record 0x{opcode:02x} of {} bytes: a length inside it reaches past its end",
            body.len()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The MCAP magic and a header record whose profile string says it is `len` bytes long.
    fn header_saying(len: u32) -> Vec<u8> {
        let mut body = len.to_le_bytes().to_vec();
        body.extend_from_slice(b"anthrob");
        body.extend_from_slice(&0u32.to_le_bytes());
        let mut b = mcap::MAGIC.to_vec();
        b.push(0x01);
        b.extend_from_slice(&(body.len() as u64).to_le_bytes());
        b.extend_from_slice(&body);
        b
    }

    #[test]
    fn a_length_inside_a_record_past_its_end_is_refused_before_it_is_reserved() {
        // found by `cargo fuzz run mcap_reading`: the crate reserved 4 GiB for this string
        let Err(ReadError::Damaged(why)) = Reading::open(&header_saying(u32::MAX)) else {
            panic!("opened");
        };
        assert!(
            why.contains("record 0x01 of 15 bytes: a length inside it reaches past its end"),
            "{why}"
        );
        // one that fits is read as a header (of another profile)
        assert!(lengths_fit(0x01, &header_saying(7)[9..]).is_ok());
        // every kind of length, one byte too long
        let string = |n: u32, s: &[u8]| [n.to_le_bytes().as_slice(), s].concat();
        assert!(lengths_fit(0x0C, &[string(2, b"ab"), string(0, b"")].concat()).is_ok());
        assert!(lengths_fit(0x0C, &[string(2, b"ab"), string(9, b"12345678")].concat()).is_err());
        let chunk = |unpacked: u64| {
            [
                [0u8; 16].as_slice(),
                &unpacked.to_le_bytes(),
                &[0; 4],
                &string(4, b"zstd"),
                &0u64.to_le_bytes(),
            ]
            .concat()
        };
        assert!(lengths_fit(0x06, &chunk(256 * 1024)).is_ok());
        assert!(
            lengths_fit(0x06, &chunk(u64::MAX)).is_err(),
            "unpacks to more than the limit"
        );
    }
}
