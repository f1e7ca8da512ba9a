//! A core's journal: what its shell handed it and asked of it, in order, with the times it
//! gave ([`shared_types::JournalEntry`]). With the messages themselves (the recording holds
//! them) and the command line the process started with, the journal is a script that drives a
//! new core of the same kind through the same calls: a replay (`anthrob replay`) that checks
//! every output against the recorded one.
//!
//! [`Journal`] fills a batch in place (no allocation); full batches wait for the shell
//! ([`Journal::poll_batch`]), which publishes them off the cycle's path, after its outputs.
//! Up to [`READY_BATCHES`] wait: a wake-up that hands the core a backlog (its process was
//! held while the others ran, and its buffers filled) fills several. Beyond that the oldest
//! is dropped and counted, never blocks ([`Journal::lost_batches`]): the batches' numbers
//! show the gap to the replay.

use shared_types::{JOURNAL_BATCH, JournalBatch, JournalEntry, JournalKind, Message, Topic};

use crate::{Nanos, Sender};

/// Full batches that wait for the shell: a backlog of 64 samples on each of a core's inputs
/// (their buffers' depth) is some 200 entries, which fill 4.
pub const READY_BATCHES: usize = 8;

/// Where full batch `seq` waits.
fn slot(seq: u64) -> usize {
    (seq % READY_BATCHES as u64) as usize
}

/// A process's journal being written.
#[derive(Debug, Clone)]
pub struct Journal {
    batch: JournalBatch,
    /// Full batches not yet taken: those of `oldest_ready..batch.seq`, batch `s` in slot
    /// `s % READY_BATCHES`.
    ready: [JournalBatch; READY_BATCHES],
    oldest_ready: u64,
    lost_batches: u64,
    /// Off: nothing is written (a run that will not be replayed; the journal's A/B).
    on: bool,
}

impl Journal {
    /// The journal of process `name` (pid `pid`).
    #[must_use]
    pub fn new(name: &str, pid: u32) -> Self {
        let batch = JournalBatch::new(name, pid);
        Self {
            batch,
            ready: [batch; READY_BATCHES],
            oldest_ready: batch.seq,
            lost_batches: 0,
            on: true,
        }
    }

    /// Whether it writes (on when made).
    pub fn set_on(&mut self, on: bool) {
        self.on = on;
    }

    fn push(&mut self, kind: JournalKind, key: u64, now: Nanos) {
        self.push_from(kind, u8::MAX, key, Sender::Unknown, now);
    }

    /// An entry; `topic`: a message's topic code (`u8::MAX`: none).
    fn push_from(&mut self, kind: JournalKind, topic: u8, key: u64, sender: Sender, now: Nanos) {
        if !self.on {
            return;
        }
        let i = usize::from(self.batch.count);
        self.batch.entries[i] = JournalEntry {
            time_ns: now,
            key,
            kind: kind.code(),
            topic,
            sender_pid: match sender {
                Sender::Pid(p) => p,
                Sender::Unknown => 0,
            },
        };
        self.batch.count += 1;
        if usize::from(self.batch.count) == JOURNAL_BATCH {
            if self.waiting() == READY_BATCHES as u64 {
                self.oldest_ready += 1;
                self.lost_batches += 1;
            }
            self.ready[slot(self.batch.seq)] = self.batch;
            self.batch.seq += 1;
            self.batch.count = 0;
        }
    }

    /// The core was handed `message`, published by `sender`, at `now`.
    pub fn message(&mut self, message: &Message, sender: Sender, now: Nanos) {
        self.push_from(
            JournalKind::Message,
            message.topic().code(),
            message.key(),
            sender,
            now,
        );
    }

    /// The core was handed `frame` from the bus.
    pub fn frame(&mut self, frame: &can_codec::Frame, now: Nanos) {
        self.push(JournalKind::Frame, frame.key(), now);
    }

    /// The core was told the bus could not be read.
    pub fn receive_error(&mut self, now: Nanos) {
        self.push(JournalKind::ReceiveError, 0, now);
    }

    /// The core was told that `frame`, its last output, could not be sent.
    pub fn send_error(&mut self, frame: &can_codec::Frame, now: Nanos) {
        self.push(JournalKind::SendError, frame.key(), now);
    }

    /// Its timer, at `now`.
    pub fn timeout(&mut self, now: Nanos) {
        self.push(JournalKind::Timeout, 0, now);
    }

    /// The supervisor is gone, seen at `now`.
    pub fn supervisor_gone(&mut self, now: Nanos) {
        self.push(JournalKind::SupervisorGone, 0, now);
    }

    /// The process was asked to end, at `now`.
    pub fn terminate(&mut self, now: Nanos) {
        self.push(JournalKind::Terminate, 0, now);
    }

    /// The core was told the transport's counts: the ones that differ from `before`, one
    /// entry each (the topic byte says which).
    pub fn transport(
        &mut self,
        before: &crate::TransportCounts,
        now_counts: &crate::TransportCounts,
        now: Nanos,
    ) {
        if !self.on {
            return;
        }
        for which in crate::TransportCount::ALL {
            let value = now_counts.get(which);
            if value != before.get(which) {
                // the counter's code where a message's topic goes
                self.push_from(
                    JournalKind::Transport,
                    which.code(),
                    value,
                    Sender::Unknown,
                    now,
                );
            }
        }
    }

    /// Its host's event (topic: [`crate::HostEvent::code`]; key and sender:
    /// [`crate::HostEvent::to_journal`]).
    pub fn host(&mut self, event: &crate::HostEvent, now: Nanos) {
        let (key, sender) = event.to_journal();
        self.push_from(JournalKind::Host, event.code(), key, sender, now);
    }

    /// Its next output was asked for, and it had one or not.
    pub fn poll(&mut self, gave_output: bool) {
        self.push(JournalKind::Poll, u64::from(gave_output), 0);
    }

    /// The output the last poll gave was carried out (published, sent) at `now`: its poll's
    /// time, which the replay hands the core (`Core::handle_carried_out`) and a report reads
    /// (the wake-up to publication latency).
    pub fn published(&mut self, now: Nanos) {
        if !self.on {
            return;
        }
        let last = match usize::from(self.batch.count) {
            0 if self.waiting() == 0 => None,
            0 => Some(&mut self.ready[slot(self.batch.seq - 1)].entries[JOURNAL_BATCH - 1]),
            n => Some(&mut self.batch.entries[n - 1]),
        };
        if let Some(e) = last.filter(|e| e.kind == JournalKind::Poll.code()) {
            e.time_ns = now;
        }
    }

    /// The oldest full batch to publish.
    pub fn poll_batch(&mut self) -> Option<JournalBatch> {
        if self.waiting() == 0 {
            return None;
        }
        let b = self.ready[slot(self.oldest_ready)];
        self.oldest_ready += 1;
        Some(b)
    }

    /// Full batches not yet taken.
    fn waiting(&self) -> u64 {
        self.batch.seq - self.oldest_ready
    }

    /// At the end: the full batches that wait, oldest first, then what the current one holds.
    pub fn flush(&mut self) -> impl Iterator<Item = JournalBatch> + '_ {
        let rest = (self.batch.count > 0).then_some(self.batch);
        self.batch.count = 0;
        std::iter::from_fn(|| self.poll_batch()).chain(rest)
    }

    /// Batches dropped because [`READY_BATCHES`] newer ones filled before the shell took them.
    #[must_use]
    pub fn lost_batches(&self) -> u64 {
        self.lost_batches
    }
}

/// What a process was started with beyond its command line: what its core is built with
/// (in the process, and again in a replay from its [`shared_types::ProcessStart`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Started {
    pub pid: u32,
    /// CLOCK_MONOTONIC at its start.
    pub time_ns: Nanos,
    /// How it watches the supervisor that started it (none: no supervisor did).
    pub supervision: Option<crate::Supervision>,
}

impl From<&shared_types::ProcessStart> for Started {
    fn from(p: &shared_types::ProcessStart) -> Self {
        Self {
            pid: p.pid,
            time_ns: p.time_ns,
            supervision: (p.status_timeout_ns > 0).then_some(crate::Supervision {
                status_timeout_ns: p.status_timeout_ns,
                supervisor_pid: p.supervisor_pid,
                system_cycle: p.system_cycle,
            }),
        }
    }
}

/// One step of a journal read back: what to do to the core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Hand it the message of `topic` with `key`, published by `sender`, at `time_ns`.
    Message {
        topic: Topic,
        key: u64,
        sender: Sender,
        time_ns: Nanos,
    },
    Timeout(Nanos),
    SupervisorGone(Nanos),
    /// Hand it the bus frame whose key ([`can_codec::Frame::key`]) is `key`.
    Frame {
        key: u64,
        time_ns: Nanos,
    },
    /// Tell it the bus could not be read (the error's words are not journaled).
    ReceiveError(Nanos),
    /// Tell it its last frame (of key `key`) could not be sent.
    SendError {
        key: u64,
        time_ns: Nanos,
    },
    /// Ask it for its next output; whether it had one, and when it was carried out (a
    /// message published, a frame sent: `Core::handle_carried_out`).
    Poll {
        gave_output: bool,
        carried_out_ns: Option<Nanos>,
    },
    /// Ask it to end.
    Terminate(Nanos),
    /// Tell it its host's event.
    Host {
        event: crate::HostEvent,
        time_ns: Nanos,
    },
    /// Tell it the transport's count `which` is now `value`.
    Transport {
        which: crate::TransportCount,
        value: u64,
        time_ns: Nanos,
    },
}

impl Step {
    /// The time it was made at, if it is an input (a poll has none of its own).
    #[must_use]
    pub fn time_ns(&self) -> Option<Nanos> {
        match *self {
            Self::Message { time_ns, .. }
            | Self::Frame { time_ns, .. }
            | Self::SendError { time_ns, .. }
            | Self::Transport { time_ns, .. }
            | Self::Host { time_ns, .. }
            | Self::Timeout(time_ns)
            | Self::SupervisorGone(time_ns)
            | Self::ReceiveError(time_ns)
            | Self::Terminate(time_ns) => Some(time_ns),
            Self::Poll { .. } => None,
        }
    }
}

/// An entry that is no step.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EntryError {
    #[error(transparent)]
    Kind(#[from] shared_types::UnknownCode),
    #[error("a message entry of no topic (code {0})")]
    Topic(u8),
    #[error("a transport count entry of no counter (code {0})")]
    Counter(u8),
    #[error("a host entry of no event (code {0}, key {1:#x})")]
    Host(u8, u64),
}

impl TryFrom<&JournalEntry> for Step {
    type Error = EntryError;

    fn try_from(e: &JournalEntry) -> Result<Self, EntryError> {
        Ok(match e.kind()? {
            JournalKind::Message => Self::Message {
                topic: Topic::from_code(e.topic).ok_or(EntryError::Topic(e.topic))?,
                key: e.key,
                sender: match e.sender_pid {
                    0 => Sender::Unknown,
                    p => Sender::Pid(p),
                },
                time_ns: e.time_ns,
            },
            JournalKind::Timeout => Self::Timeout(e.time_ns),
            JournalKind::SupervisorGone => Self::SupervisorGone(e.time_ns),
            JournalKind::Poll => Self::Poll {
                gave_output: e.key != 0,
                carried_out_ns: (e.time_ns != 0).then_some(e.time_ns),
            },
            JournalKind::Terminate => Self::Terminate(e.time_ns),
            JournalKind::Transport => Self::Transport {
                which: crate::TransportCount::from_code(e.topic)
                    .ok_or(EntryError::Counter(e.topic))?,
                value: e.key,
                time_ns: e.time_ns,
            },
            JournalKind::Host => Self::Host {
                event: crate::HostEvent::from_journal(
                    e.topic,
                    e.key,
                    match e.sender_pid {
                        0 => Sender::Unknown,
                        p => Sender::Pid(p),
                    },
                )
                .ok_or(EntryError::Host(e.topic, e.key))?,
                time_ns: e.time_ns,
            },
            JournalKind::Frame => Self::Frame {
                key: e.key,
                time_ns: e.time_ns,
            },
            JournalKind::ReceiveError => Self::ReceiveError(e.time_ns),
            JournalKind::SendError => Self::SendError {
                key: e.key,
                time_ns: e.time_ns,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::Reference;

    #[test]
    fn a_journal_fills_batches_in_order_and_flushes_the_rest() {
        let mut j = Journal::new("observer", 7);
        let m = Message::Reference(Reference {
            cycle: 42,
            ..Reference::default()
        });
        for i in 0..JOURNAL_BATCH + 3 {
            j.message(&m, Sender::Pid(31), i as u64);
        }
        let first = j.poll_batch().expect("a full batch");
        assert_eq!((first.seq, first.count, first.name()), (0, 64, "observer"));
        assert_eq!(first.pid, 7);
        assert_eq!(
            Step::try_from(&first.entries[5]),
            Ok(Step::Message {
                topic: Topic::Reference,
                key: 42,
                sender: Sender::Pid(31),
                time_ns: 5
            })
        );
        assert!(j.poll_batch().is_none(), "taken");
        j.timeout(99);
        j.poll(false);
        let rest: Vec<_> = j.flush().collect();
        assert_eq!(rest.len(), 1);
        assert_eq!((rest[0].seq, rest[0].count), (1, 5));
        assert_eq!(Step::try_from(&rest[0].entries[3]), Ok(Step::Timeout(99)));
        assert_eq!(
            Step::try_from(&rest[0].entries[4]),
            Ok(Step::Poll {
                gave_output: false,
                carried_out_ns: None
            })
        );
        assert_eq!(j.flush().count(), 0, "nothing left");
    }

    #[test]
    fn a_backlog_handed_in_one_wake_up_keeps_every_batch() {
        let mut j = Journal::new("observer", 1);
        for i in 0..READY_BATCHES * JOURNAL_BATCH {
            j.timeout(i as u64);
        }
        let seqs: Vec<_> = std::iter::from_fn(|| j.poll_batch())
            .map(|b| b.seq)
            .collect();
        assert_eq!(seqs, (0..READY_BATCHES as u64).collect::<Vec<_>>());
        assert_eq!(j.lost_batches(), 0);
    }

    #[test]
    fn a_batch_not_taken_in_time_is_counted_and_its_number_skipped() {
        let mut j = Journal::new("muscle-node-0", 1);
        for _ in 0..(READY_BATCHES + 1) * JOURNAL_BATCH {
            j.poll(true);
        }
        assert_eq!(j.lost_batches(), 1);
        assert_eq!(j.poll_batch().map(|b| b.seq), Some(1), "the oldest dropped");
        let rest: Vec<_> = j.flush().map(|b| b.seq).collect();
        assert_eq!(rest, (2..=READY_BATCHES as u64).collect::<Vec<_>>());
    }

    #[test]
    fn a_publication_stamps_its_poll_also_across_a_full_batch() {
        let mut j = Journal::new("muscle-node-1", 7);
        for _ in 0..JOURNAL_BATCH - 1 {
            j.timeout(1);
        }
        j.poll(true);
        j.published(555);
        j.poll(true);
        j.published(777);
        let full = j.poll_batch().unwrap();
        assert_eq!(full.entries[JOURNAL_BATCH - 1].time_ns, 555);
        let rest: Vec<_> = j.flush().collect();
        assert_eq!(rest[0].entries[0].time_ns, 777);
        // a timer's entry keeps its time
        j.timeout(9);
        j.published(10);
        assert_eq!(j.flush().next().unwrap().entries[0].time_ns, 9);
    }

    #[test]
    fn frames_and_bus_errors_are_journaled_by_the_frames_key() {
        let mut codec = can_codec::Sender::new();
        let (a, b) = (codec.sync(7), codec.sync(8));
        assert_ne!(a.key(), b.key(), "another cycle, another key");
        let mut j = Journal::new("sim", 3);
        j.frame(&a, 10);
        j.receive_error(11);
        j.send_error(&b, 12);
        let b0 = j.flush().next().unwrap();
        let steps: Vec<_> = b0
            .used()
            .iter()
            .map(|e| Step::try_from(e).unwrap())
            .collect();
        assert_eq!(
            steps,
            [
                Step::Frame {
                    key: a.key(),
                    time_ns: 10
                },
                Step::ReceiveError(11),
                Step::SendError {
                    key: b.key(),
                    time_ns: 12
                }
            ]
        );
    }

    #[test]
    fn a_journal_switched_off_writes_nothing() {
        let mut j = Journal::new("observer", 7);
        j.set_on(false);
        for _ in 0..2 * JOURNAL_BATCH {
            j.timeout(1);
        }
        assert!(j.poll_batch().is_none());
        assert_eq!(j.flush().count(), 0);
    }

    #[test]
    fn an_entry_of_no_kind_or_topic_is_no_step() {
        let e = JournalEntry {
            kind: 10,
            ..JournalEntry::default()
        };
        assert!(matches!(Step::try_from(&e), Err(EntryError::Kind(_))));
        let e = JournalEntry {
            kind: JournalKind::Host.code(),
            topic: 99,
            ..JournalEntry::default()
        };
        assert_eq!(Step::try_from(&e), Err(EntryError::Host(99, 0)));
        let e = JournalEntry {
            kind: JournalKind::Message.code(),
            topic: 200,
            ..JournalEntry::default()
        };
        assert_eq!(Step::try_from(&e), Err(EntryError::Topic(200)));
    }
}
