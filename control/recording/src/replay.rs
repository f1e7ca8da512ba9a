//! Replaying a recording: a process's journal (what its shell handed its core and asked of
//! it, in order, with the times it gave) drives a new core of the same kind, built from the
//! command line the process started with; every message the new core publishes is compared
//! with the one the recording holds, field by field, bit for bit (the recording's JSON is
//! exact). A lockstep run and a real-time run replay alike: each process is given what it
//! actually received, in the order it received it.
//!
//! [`Recorded`] gathers a recording's journals, process starts and messages; [`replay`]
//! runs one process's journal on a core and says how it ended ([`End`]). Building the core
//! from the command line is the process's own crate's (`observer::build`, ...): this module
//! knows cores, not processes.

use std::collections::{BTreeMap, HashMap};
use std::fmt;

use can_codec::Frame;
use cores::journal::{EntryError, Step};
use cores::{Core, Nanos, Output};
use serde_json::Value;
use shared_types::json::{self, Json as _};
use shared_types::{CanFrame, JournalBatch, Message, ProcessStart, Topic};

use crate::Reading;

/// One process of the run (a restart is another): how it started and its journal.
#[derive(Debug, Clone)]
pub struct ProcessRun {
    pub start: ProcessStart,
    /// Its journal's batches, by number (gaps are the replay's to find).
    pub batches: Vec<JournalBatch>,
}

impl ProcessRun {
    #[must_use]
    pub fn name(&self) -> &str {
        self.start.name()
    }
}

/// A message's place among its topic's: its key (`Message::key`, one message each).
type Identity = (Topic, u64);

fn identity(m: &Message) -> Identity {
    (m.topic(), m.key())
}

/// A frame's place among the bus's: its id, and its cycle and alive counter if it has them.
type FrameIdentity = (u16, Option<(u32, u8)>);

/// What a replay reads from a recording.
#[derive(Debug, Default)]
pub struct Recorded {
    /// The recorded messages of the topics replayed cores take or publish.
    messages: HashMap<Identity, Vec<Message>>,
    /// The emulated bus's frames, by their key (`Frame::key`), and the first of each identity
    /// (what a differing frame is shown against).
    frames: HashMap<u64, Frame>,
    first_as: HashMap<FrameIdentity, Frame>,
    /// Every process that started, in the order of their starts.
    pub processes: Vec<ProcessRun>,
    /// Journal batches of no process start that was recorded.
    pub orphan_batches: u64,
}

/// A recording that cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum RecordedError {
    #[error("message {index} of the recording: {reason}")]
    Message { index: u64, reason: String },
}

/// The topics whose messages a replay needs: what the replayed cores take and publish.
pub const REPLAYED_TOPICS: [Topic; 18] = [
    Topic::MuscleSensors,
    Topic::SupervisorEvents,
    Topic::Heartbeat,
    Topic::RecorderProgress,
    Topic::BusStatus,
    Topic::CycleTimes,
    Topic::Mocap,
    Topic::Faults,
    Topic::DriverStatus,
    Topic::Truth,
    Topic::JointState,
    Topic::Reference,
    Topic::MuscleReferences,
    Topic::MuscleCommands,
    Topic::SupervisorStatus,
    Topic::AdaptiveWeights,
    Topic::WeightsCheckpoint,
    Topic::LengthSamples,
];

impl Recorded {
    /// Reads the journals, the starts and the messages of `reading` (a truncated one up to
    /// where it ends).
    ///
    /// # Errors
    /// A message that is not its topic's.
    pub fn read(reading: &Reading) -> Result<Self, RecordedError> {
        let mut r = Self::default();
        let mut journals: BTreeMap<(String, u32), Vec<JournalBatch>> = BTreeMap::new();
        let bus_channel = crate::channel_of(Topic::CanBus);
        for (index, m) in reading.stream().enumerate() {
            let error = |reason: String| RecordedError::Message {
                index: index as u64,
                reason,
            };
            let m = m.map_err(error)?;
            if m.channel == bus_channel {
                let f = m
                    .json()
                    .map_err(|e| e.to_string())
                    .and_then(|v| CanFrame::read_json(&v).map_err(|e| e.to_string()))
                    .map_err(|e| error(format!("{}: {e}", m.channel)))?;
                let f = Frame {
                    id: f.id,
                    len: f.len,
                    data: f.data,
                };
                r.frames.insert(f.key(), f);
                r.first_as.entry((f.id, f.header())).or_insert(f);
                continue;
            }
            let Some(message) = m
                .message()
                .map_err(|e| error(format!("{}: {e}", m.channel)))?
            else {
                continue;
            };
            match message {
                Message::Journal(b) => journals
                    .entry((b.name().to_owned(), b.pid))
                    .or_default()
                    .push(*b),
                Message::ProcessStart(s) => r.processes.push(ProcessRun {
                    start: *s,
                    batches: Vec::new(),
                }),
                m if REPLAYED_TOPICS.contains(&m.topic()) => {
                    r.messages.entry(identity(&m)).or_default().push(m);
                }
                _ => {}
            }
        }
        for p in &mut r.processes {
            if let Some(mut b) = journals.remove(&(p.start.name().to_owned(), p.start.pid)) {
                b.sort_by_key(|b| b.seq);
                b.dedup_by_key(|b| b.seq);
                p.batches = b;
            }
        }
        r.orphan_batches = journals.values().map(|b| b.len() as u64).sum();
        Ok(r)
    }

    /// The recorded message of `topic` with `key` (the first, if it was published twice).
    #[must_use]
    pub fn input(&self, topic: Topic, key: u64) -> Option<&Message> {
        self.messages.get(&(topic, key)).and_then(|v| v.first())
    }

    /// Whether it holds frames of the bus (a run on the emulated bus, recorded).
    #[must_use]
    pub fn has_frames(&self) -> bool {
        !self.frames.is_empty()
    }

    /// The recorded frame of `key`.
    #[must_use]
    pub fn frame(&self, key: u64) -> Option<&Frame> {
        self.frames.get(&key)
    }

    /// The recorded messages that are what `m` would be.
    fn recorded_as(&self, m: &Message) -> &[Message] {
        self.messages.get(&identity(m)).map_or(&[], Vec::as_slice)
    }
}

/// Where a replayed core first did otherwise than the recorded process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Divergence {
    /// The journal's step (from 0) after which it showed.
    pub step: u64,
    /// The time of the last input before it (CLOCK_MONOTONIC, ns): which of several
    /// processes' divergences came first.
    pub time_ns: Nanos,
    /// The cycle of the output, if it has one.
    pub cycle: Option<u64>,
    pub topic: Topic,
    /// The first field that differs (`muscles[3].force_n`; empty: the output itself).
    pub field: String,
    pub recorded: String,
    pub replayed: String,
}

impl fmt::Display for Divergence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(c) = self.cycle {
            write!(f, "cycle {c}, ")?;
        }
        write!(
            f,
            "/{}{}{}: recorded {}, replayed {} (journal step {})",
            self.topic.spec().name,
            if self.field.is_empty() { "" } else { " " },
            self.field,
            self.recorded,
            self.replayed,
            self.step
        )
    }
}

/// How a replay of one process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// Every step of the journal done, every output as recorded.
    Complete,
    /// An output differs from the recorded one (or one came where the process had none).
    Diverged(Divergence),
    /// A message the process was handed is not in the recording (the recorder lost it): the
    /// replay cannot go on exactly.
    InputNotRecorded { step: u64, topic: Topic, key: u64 },
    /// The journal has a gap (a batch lost): the replay stops where it begins.
    JournalGap { step: u64, missing_batch: u64 },
    /// A journal entry that is no step.
    Damaged { step: u64, error: EntryError },
}

impl End {
    /// Whether the replay checked everything and found it equal.
    #[must_use]
    pub fn is_complete(&self) -> bool {
        *self == Self::Complete
    }

    /// Whether it stopped where the recording lacks what the process had (an input, a
    /// journal batch): the recording's gap, not the process's divergence.
    #[must_use]
    pub fn stopped_at_a_gap(&self) -> bool {
        matches!(
            self,
            Self::InputNotRecorded { .. } | Self::JournalGap { .. }
        )
    }
}

/// What a recording says it lacks, in words: the cycles the recorder itself counted missing
/// from the cycled streams, drains that found the bus's frames' buffer full, or its end before
/// the run's (killed, or never finished). `None` for a recording that says it is whole.
#[must_use]
pub fn declared_loss(reading: &Reading) -> Option<String> {
    if let Some(why) = &reading.truncated {
        return Some(format!("it is truncated ({why})"));
    }
    let Some(recorder) = &reading.recorder else {
        return Some("the recorder did not finish it".to_owned());
    };
    let missing = recorder
        .get("missing_cycles")
        .and_then(|m| m.parse::<u64>().ok())
        .unwrap_or(0);
    let bus_full = recorder
        .get(crate::BUS_FULL_DRAINS)
        .and_then(|m| m.parse::<u64>().ok())
        .unwrap_or(0);
    match (missing, bus_full) {
        (0, 0) => None,
        (0, n) => Some(format!(
            "the recorder found the bus's frames' buffer full {n} times (frames may be lost)"
        )),
        (m, _) => Some(format!("the recorder says it missed {m} cycles")),
    }
}

/// A replay's verdict over its processes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// Every process replayed to its end, every output equal.
    Whole,
    /// No output differs; this many processes stopped at a gap the recording declares (its
    /// loss, in words): everything before it was equal.
    EqualUpToDeclaredLoss { stopped: usize, loss: String },
    /// Some process could not be replayed to its end, and the recording says it is whole (or
    /// the stop is no gap of it): this many.
    Incomplete(usize),
    /// An output differs.
    Diverged,
}

/// The verdict of processes that ended as `ends`, on a recording that declares `loss`.
#[must_use]
pub fn verdict(ends: &[&End], loss: Option<&str>) -> Verdict {
    if ends.iter().any(|e| matches!(e, End::Diverged(_))) {
        return Verdict::Diverged;
    }
    let stopped = ends.iter().filter(|e| !e.is_complete()).count();
    let at_gaps = ends.iter().filter(|e| e.stopped_at_a_gap()).count();
    match loss {
        _ if stopped == 0 => Verdict::Whole,
        Some(loss) if at_gaps == stopped => Verdict::EqualUpToDeclaredLoss {
            stopped,
            loss: loss.to_owned(),
        },
        _ => Verdict::Incomplete(stopped),
    }
}

impl fmt::Display for End {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Complete => f.write_str("bit-identical"),
            Self::Diverged(d) => write!(f, "diverged at {d}"),
            Self::InputNotRecorded { step, topic, key } => write!(
                f,
                "stopped at journal step {step}: its input /{} with key {key} is not in the recording",
                topic.spec().name
            ),
            Self::JournalGap {
                step,
                missing_batch,
            } => write!(
                f,
                "stopped at journal step {step}: journal batch {missing_batch} is not in the recording"
            ),
            Self::Damaged { step, error } => write!(f, "journal step {step}: {error}"),
        }
    }
}

/// What a replay of one process did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    pub steps: u64,
    /// Messages handed to the core.
    pub inputs: u64,
    /// Outputs compared with their recorded selves, and found equal.
    pub equal: u64,
    /// Outputs the recording does not hold (the recorder lost them): not compared.
    pub unrecorded: u64,
    pub end: End,
}

/// Replays `process`'s journal on `core` (new, built as the process built its own),
/// comparing every message it publishes with the recorded one. `progress` is called with the
/// steps done now and then.
pub fn replay(
    core: &mut dyn Core,
    process: &ProcessRun,
    recorded: &Recorded,
    mut progress: impl FnMut(u64),
) -> Outcome {
    let mut o = Outcome {
        steps: 0,
        inputs: 0,
        equal: 0,
        unrecorded: 0,
        end: End::Complete,
    };
    let mut texts = Texts::default();
    // the frame the core gave last: a send error is of it
    let mut last_frame = None;
    // the transport's counts as the core was told them
    let mut transport = cores::TransportCounts::default();
    // the time of the last input
    let mut last_time: Nanos = 0;
    for (n, batch) in process.batches.iter().enumerate() {
        if batch.seq != n as u64 {
            o.end = End::JournalGap {
                step: o.steps,
                missing_batch: n as u64,
            };
            return o;
        }
        for entry in batch.used() {
            let step = o.steps;
            o.steps += 1;
            if step.is_multiple_of(4096) {
                progress(step);
            }
            let step_kind = Step::try_from(entry);
            if let Ok(s) = &step_kind
                && let Some(t) = s.time_ns()
            {
                last_time = t;
            }
            match step_kind {
                Err(error) => {
                    o.end = End::Damaged { step, error };
                    return o;
                }
                Ok(Step::Message {
                    topic,
                    key,
                    sender,
                    time_ns,
                }) => {
                    let Some(m) = recorded.input(topic, key) else {
                        o.end = End::InputNotRecorded { step, topic, key };
                        return o;
                    };
                    o.inputs += 1;
                    core.handle_message_from(m, sender, time_ns);
                }
                Ok(Step::Frame { key, time_ns }) => {
                    let Some(f) = recorded.frame(key) else {
                        o.end = End::InputNotRecorded {
                            step,
                            topic: Topic::CanBus,
                            key,
                        };
                        return o;
                    };
                    o.inputs += 1;
                    core.handle_frame(f, time_ns);
                }
                Ok(Step::ReceiveError(t)) => core.handle_receive_error(JOURNALED_ERROR, t),
                Ok(Step::SendError { key, time_ns }) => {
                    let Some(f) = last_frame.filter(|f: &Frame| f.key() == key) else {
                        o.end = End::Diverged(Divergence {
                            step,
                            time_ns: last_time,
                            cycle: None,
                            topic: Topic::CanBus,
                            field: String::new(),
                            recorded: format!("a send error of frame {key:#018x}"),
                            replayed: "no such frame given last".into(),
                        });
                        return o;
                    };
                    core.handle_send_error(&f, JOURNALED_ERROR, time_ns);
                }
                Ok(Step::Timeout(t)) => core.handle_timeout(t),
                Ok(Step::SupervisorGone(t)) => core.handle_supervisor_gone(t),
                Ok(Step::Terminate(t)) => core.handle_terminate(t),
                Ok(Step::Host { event, time_ns }) => {
                    o.inputs += 1;
                    core.handle_host(&event, time_ns);
                }
                Ok(Step::Transport {
                    which,
                    value,
                    time_ns,
                }) => {
                    transport.set(which, value);
                    core.handle_transport_counts(&transport, time_ns);
                }
                Ok(Step::Poll {
                    gave_output,
                    carried_out_ns,
                }) => {
                    let out = core.poll_output();
                    if out.is_some() != gave_output {
                        o.end = End::Diverged(Divergence {
                            step,
                            time_ns: last_time,
                            cycle: None,
                            topic: Topic::Log,
                            field: String::new(),
                            recorded: if gave_output { "an output" } else { "none" }.into(),
                            replayed: describe(out.as_ref()),
                        });
                        return o;
                    }
                    let compared = match out {
                        Some(Output::Publish(m)) => Some((
                            m.cycle(),
                            m.topic(),
                            compare(&m, recorded.recorded_as(&m), &mut texts),
                        )),
                        Some(Output::Send(f)) => {
                            last_frame = Some(f);
                            Some((
                                f.header().map(|(c, _)| u64::from(c)),
                                Topic::CanBus,
                                compare_frame(&f, recorded),
                            ))
                        }
                        _ => None,
                    };
                    // carried out when the process did (its time journaled)
                    if let (Some(t), true) = (carried_out_ns, compared.is_some()) {
                        core.handle_carried_out(t);
                    }
                    if let Some((cycle, topic, compared)) = compared {
                        match compared {
                            Compared::Equal => o.equal += 1,
                            Compared::Unrecorded => o.unrecorded += 1,
                            Compared::Differs {
                                field,
                                recorded,
                                replayed,
                            } => {
                                o.end = End::Diverged(Divergence {
                                    step,
                                    time_ns: last_time,
                                    cycle,
                                    topic,
                                    field,
                                    recorded,
                                    replayed,
                                });
                                return o;
                            }
                        }
                    }
                }
            }
        }
    }
    progress(o.steps);
    o
}

fn describe(o: Option<&Output>) -> String {
    match o {
        None => "none".into(),
        Some(Output::Publish(m)) => format!("a message on /{}", m.topic().spec().name),
        Some(Output::Log(l)) => format!("the log line {:?}", l.text),
        Some(Output::Exit(e)) => format!("the end ({e:?})"),
        Some(other) => format!("{other:?}"),
    }
}

enum Compared {
    Equal,
    Unrecorded,
    Differs {
        field: String,
        recorded: String,
        replayed: String,
    },
}

/// The words a replay gives a core for a bus error (the journal keeps that there was one, not
/// its words: the cores put them in log lines only, which a replay does not compare).
pub const JOURNALED_ERROR: &str = "(a bus error, as journaled)";

/// `f` against the recorded frames: one of them (by its key), or where it differs from the
/// first recorded frame of its id, cycle and alive counter; unrecorded if there is none.
fn compare_frame(f: &Frame, recorded: &Recorded) -> Compared {
    if recorded.frames.contains_key(&f.key()) {
        return Compared::Equal;
    }
    let Some(first) = recorded.first_as.get(&(f.id, f.header())) else {
        return Compared::Unrecorded;
    };
    let hex = |f: &Frame| {
        f.payload().iter().fold(String::new(), |mut s, b| {
            let _ = std::fmt::Write::write_fmt(&mut s, format_args!("{b:02x}"));
            s
        })
    };
    let at = first
        .payload()
        .iter()
        .zip(f.payload())
        .position(|(a, b)| a != b)
        .map_or_else(|| "len".to_owned(), |i| format!("data[{i}]"));
    Compared::Differs {
        field: format!("frame {:#05x} {at}", f.id),
        recorded: hex(first),
        replayed: hex(f),
    }
}

/// `m` against the recorded messages of its identity: equal to one of them (their JSON, which
/// keeps every bit, the same text), or where it differs from the first.
fn compare(m: &Message, recorded: &[Message], texts: &mut Texts) -> Compared {
    let Some(first) = recorded.first() else {
        return Compared::Unrecorded;
    };
    let Texts {
        replayed,
        recorded: other,
    } = texts;
    replayed.clear();
    json::write_message(m, replayed);
    for r in recorded {
        other.clear();
        json::write_message(r, other);
        if other == replayed {
            return Compared::Equal;
        }
    }
    // it differs: where, against the first
    other.clear();
    json::write_message(first, other);
    let parse = |t: &str| serde_json::from_str::<Value>(t).unwrap_or(Value::Null);
    let (field, recorded, replayed) =
        first_difference(&parse(other), &parse(replayed), String::new())
            // the same values but not the same text: a zero's sign
            .unwrap_or_else(|| (String::new(), other.clone(), replayed.clone()));
    Compared::Differs {
        field,
        recorded,
        replayed,
    }
}

/// The JSON texts of a replayed output and a recorded one, their room kept between outputs.
#[derive(Default)]
struct Texts {
    replayed: String,
    recorded: String,
}

/// The first place where `b` is not `a`: its path, `a`'s value there, `b`'s.
#[must_use]
pub fn first_difference(a: &Value, b: &Value, path: String) -> Option<(String, String, String)> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, v) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(w) => {
                        if let Some(d) = first_difference(v, w, p) {
                            return Some(d);
                        }
                    }
                    None => return Some((p, v.to_string(), "nothing".into())),
                }
            }
            y.keys()
                .find(|k| !x.contains_key(*k))
                .map(|k| (format!("{path}.{k}"), "nothing".into(), y[k].to_string()))
        }
        (Value::Array(x), Value::Array(y)) => {
            for (i, (v, w)) in x.iter().zip(y).enumerate() {
                if let Some(d) = first_difference(v, w, format!("{path}[{i}]")) {
                    return Some(d);
                }
            }
            (x.len() != y.len()).then(|| {
                (
                    path,
                    format!("{} values", x.len()),
                    format!("{} values", y.len()),
                )
            })
        }
        // numbers compare by their text: the exact encoding keeps every bit
        _ => (a != b).then(|| (path, a.to_string(), b.to_string())),
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_stop_at_a_gap_the_recording_declares_is_no_failure_and_one_it_does_not_is() {
        let gap = End::InputNotRecorded {
            step: 254,
            topic: Topic::MuscleSensors,
            key: 74,
        };
        let whole = End::Complete;
        assert_eq!(verdict(&[&whole, &whole], None), Verdict::Whole);
        assert_eq!(
            verdict(
                &[&whole, &gap],
                Some("the recorder says it missed 3 cycles")
            ),
            Verdict::EqualUpToDeclaredLoss {
                stopped: 1,
                loss: "the recorder says it missed 3 cycles".into()
            }
        );
        // the recording says it is whole: the stop is a failure
        assert_eq!(verdict(&[&whole, &gap], None), Verdict::Incomplete(1));
        // a divergence is one, whatever the recording lost
        let diverged = End::Diverged(Divergence {
            step: 3,
            time_ns: 0,
            cycle: None,
            topic: Topic::MuscleCommands,
            field: String::new(),
            recorded: "1".into(),
            replayed: "2".into(),
        });
        assert_eq!(
            verdict(&[&gap, &diverged], Some("it is truncated")),
            Verdict::Diverged
        );
        // a damaged journal entry is no gap of the recording
        let damaged = End::Damaged {
            step: 1,
            error: EntryError::Topic(200),
        };
        assert_eq!(
            verdict(&[&damaged], Some("the recorder says it missed 3 cycles")),
            Verdict::Incomplete(1)
        );
    }
    use std::collections::BTreeMap;
    use std::io::Cursor;

    use cores::journal::Journal;
    use cores::{Nanos, Status};
    use shared_types::{JointState, Reference};

    use super::*;
    use crate::{Recording, RunInfo};

    /// A core whose estimate of a cycle is twice the reference's elbow plus the time it was
    /// handed it: a replay must give it the recorded messages at the recorded times.
    #[derive(Default)]
    struct Doubler {
        out: Vec<Message>,
    }

    impl Core for Doubler {
        fn inputs(&self) -> &'static [Topic] {
            &[Topic::Reference]
        }
        fn outputs(&self) -> &'static [Topic] {
            &[Topic::JointState]
        }
        fn handle_message(&mut self, m: &Message, now: Nanos) {
            if let Message::Reference(r) = m {
                self.out.push(Message::JointState(JointState {
                    cycle: r.cycle,
                    elbow_rad: 2.0 * r.elbow_rad + now as f64 * 1e-9,
                    ..JointState::default()
                }));
            }
        }
        fn handle_timeout(&mut self, _: Nanos) {}
        fn poll_timeout(&self) -> Option<Nanos> {
            None
        }
        fn poll_output(&mut self) -> Option<Output> {
            self.out.pop().map(Output::Publish)
        }
        fn status(&self) -> Status {
            Status::default()
        }
    }

    const CYCLES: u64 = 100;

    fn reference(cycle: u64) -> Message {
        Message::Reference(Reference {
            cycle,
            elbow_rad: 0.01 * cycle as f64,
            ..Reference::default()
        })
    }

    /// A run of the doubler as a shell runs it, recorded: the messages `keep` lets through
    /// (`None` drops one, a changed message replaces it), the journal's batches but `drop`.
    fn run(keep: impl Fn(Message) -> Option<Message>, drop_batch: Option<u64>) -> Vec<u8> {
        let mut core = Doubler::default();
        let mut journal = Journal::new("observer", 42);
        let mut messages = vec![Message::ProcessStart(Box::new(ProcessStart::new(
            "observer",
            42,
            1_000,
            None,
            &["--robot".to_owned(), "r.toml".to_owned()],
        )))];
        for cycle in 1..=CYCLES {
            let r = reference(cycle);
            // a time of its own, as a real-time shell's wake-ups are
            let now = cycle * 1_000_000 + cycle % 7 * 13_000;
            journal.message(&r, cores::Sender::Pid(3), now);
            core.handle_message(&r, now);
            messages.push(r);
            loop {
                let o = core.poll_output();
                journal.poll(o.is_some());
                let Some(Output::Publish(m)) = o else { break };
                messages.push(m);
            }
            messages.extend(journal.poll_batch().map(|b| Message::Journal(Box::new(b))));
        }
        messages.extend(journal.flush().map(|b| Message::Journal(Box::new(b))));
        let run = RunInfo {
            prefix: "test".into(),
            mode: "realtime".into(),
            cycle_ns: 1_000_000,
            version: "0".into(),
            extra: BTreeMap::new(),
        };
        let mut buf = Cursor::new(Vec::new());
        let mut r = Recording::new(&mut buf, &run).unwrap();
        for (i, m) in messages.into_iter().enumerate() {
            if let Message::Journal(b) = &m
                && Some(b.seq) == drop_batch
            {
                continue;
            }
            if let Some(m) = keep(m) {
                r.record(&m, i as u64).unwrap();
            }
        }
        r.finish(&[], &BTreeMap::new()).unwrap();
        buf.into_inner()
    }

    fn replayed(bytes: &[u8]) -> Outcome {
        let reading = Reading::open(bytes).unwrap();
        let recorded = Recorded::read(&reading).unwrap();
        assert_eq!(recorded.processes.len(), 1);
        let p = &recorded.processes[0];
        assert_eq!((p.name(), p.start.pid), ("observer", 42));
        assert_eq!(p.start.args().unwrap(), ["--robot", "r.toml"]);
        replay(&mut Doubler::default(), p, &recorded, |_| {})
    }

    #[test]
    fn a_recorded_run_replays_bit_for_bit_from_its_journal() {
        let o = replayed(&run(Some, None));
        assert_eq!(o.end, End::Complete);
        assert_eq!((o.inputs, o.equal, o.unrecorded), (CYCLES, CYCLES, 0));
        assert_eq!(o.steps, 3 * CYCLES, "a message and two polls a cycle");
    }

    #[test]
    fn an_altered_output_is_found_at_its_cycle_and_field() {
        let o = replayed(&run(
            |m| match m {
                Message::JointState(mut j) if j.cycle == 37 => {
                    j.elbow_rad = f64::from_bits(j.elbow_rad.to_bits() + 1);
                    Some(Message::JointState(j))
                }
                m => Some(m),
            },
            None,
        ));
        let End::Diverged(d) = o.end else {
            panic!("{:?}", o.end)
        };
        assert_eq!(
            (d.cycle, d.topic, d.field.as_str()),
            (Some(37), Topic::JointState, "elbow_rad")
        );
        assert_eq!(o.equal, 36);
        assert!(
            d.to_string()
                .starts_with("cycle 37, /joint_state elbow_rad: recorded "),
            "{d}"
        );
    }

    #[test]
    fn an_input_the_recorder_lost_stops_the_replay_there_and_a_lost_output_is_not_compared() {
        let o = replayed(&run(
            |m| match &m {
                Message::Reference(r) if r.cycle == 60 => None,
                Message::JointState(j) if j.cycle == 20 => None,
                _ => Some(m),
            },
            None,
        ));
        assert_eq!(
            o.end,
            End::InputNotRecorded {
                step: 3 * 59,
                topic: Topic::Reference,
                key: 60
            }
        );
        assert_eq!((o.equal, o.unrecorded), (58, 1));
    }

    #[test]
    fn a_lost_journal_batch_stops_the_replay_where_it_begins() {
        let o = replayed(&run(Some, Some(2)));
        assert_eq!(
            o.end,
            End::JournalGap {
                step: 128,
                missing_batch: 2
            }
        );
    }

    /// A core on the bus: each frame it is handed comes back with its payload's sixth byte
    /// plus the time in ms, under id + 1; a send error makes the next echo carry 0xee.
    #[derive(Default)]
    struct Echo {
        out: Vec<Frame>,
        failed: bool,
    }

    impl Core for Echo {
        fn inputs(&self) -> &'static [Topic] {
            &[]
        }
        fn outputs(&self) -> &'static [Topic] {
            &[]
        }
        fn handle_message(&mut self, _: &Message, _: Nanos) {}
        fn handle_frame(&mut self, f: &Frame, now: Nanos) {
            let mut e = *f;
            e.id += 1;
            e.data[6] = if std::mem::take(&mut self.failed) {
                0xee
            } else {
                f.data[6].wrapping_add((now / 1_000_000) as u8)
            };
            self.out.push(e);
        }
        fn handle_send_error(&mut self, _: &Frame, error: &str, _: Nanos) {
            assert_eq!(error, JOURNALED_ERROR);
            self.failed = true;
        }
        fn handle_timeout(&mut self, _: Nanos) {}
        fn poll_timeout(&self) -> Option<Nanos> {
            None
        }
        fn poll_output(&mut self) -> Option<Output> {
            self.out.pop().map(Output::Send)
        }
        fn status(&self) -> Status {
            Status::default()
        }
    }

    fn on_the_bus(f: &Frame, sender: u32) -> CanFrame {
        CanFrame {
            sender,
            id: f.id,
            len: f.len,
            data: f.data,
        }
    }

    /// A run of the echo on the bus, recorded: SYNC frames of cycles 1..=50 in, its echoes
    /// out (the one of cycle 20 failed to send, so not on the bus); `keep` may drop or change
    /// a frame on its way into the recording.
    fn bus_run(keep: impl Fn(CanFrame) -> Option<CanFrame>) -> Vec<u8> {
        let mut core = Echo::default();
        let mut journal = Journal::new("sim", 9);
        let mut codec = can_codec::Sender::new();
        let run = RunInfo {
            prefix: "test".into(),
            mode: "realtime".into(),
            cycle_ns: 1_000_000,
            version: "0".into(),
            extra: BTreeMap::new(),
        };
        let mut buf = Cursor::new(Vec::new());
        let mut r = Recording::new(&mut buf, &run).unwrap();
        let start = ProcessStart::new("sim", 9, 1_000, None, &[]);
        r.record(&Message::ProcessStart(Box::new(start)), 0)
            .unwrap();
        for cycle in 1..=50_u32 {
            let now = u64::from(cycle) * 1_000_000 + 7_000;
            let f = codec.sync(cycle);
            if let Some(c) = keep(on_the_bus(&f, 1)) {
                r.record_frame(&c, now).unwrap();
            }
            journal.frame(&f, now);
            core.handle_frame(&f, now);
            loop {
                let o = core.poll_output();
                journal.poll(o.is_some());
                let Some(Output::Send(e)) = o else { break };
                if cycle == 20 {
                    journal.send_error(&e, now);
                    core.handle_send_error(&e, JOURNALED_ERROR, now);
                } else if let Some(c) = keep(on_the_bus(&e, 2)) {
                    r.record_frame(&c, now).unwrap();
                }
            }
        }
        for b in journal.flush() {
            r.record(&Message::Journal(Box::new(b)), 0).unwrap();
        }
        r.finish(&[], &BTreeMap::new()).unwrap();
        buf.into_inner()
    }

    fn bus_replayed(bytes: &[u8]) -> Outcome {
        let reading = Reading::open(bytes).unwrap();
        let recorded = Recorded::read(&reading).unwrap();
        assert!(recorded.has_frames());
        replay(
            &mut Echo::default(),
            &recorded.processes[0],
            &recorded,
            |_| {},
        )
    }

    #[test]
    fn a_core_on_the_bus_replays_its_frames_and_its_send_errors_bit_for_bit() {
        let o = bus_replayed(&bus_run(Some));
        assert_eq!(o.end, End::Complete);
        // 50 frames in, 49 echoes on the bus (the failed one was never sent)
        assert_eq!((o.inputs, o.equal, o.unrecorded), (50, 49, 1));
    }

    #[test]
    fn an_altered_frame_is_found_at_its_byte_and_a_lost_one_stops_the_replay() {
        let o = bus_replayed(&bus_run(|mut f| {
            if f.sender == 2 && f.data[0] == 33 {
                f.data[6] ^= 1;
            }
            Some(f)
        }));
        let End::Diverged(d) = o.end else {
            panic!("{:?}", o.end)
        };
        assert_eq!(
            (d.cycle, d.topic, d.field.as_str()),
            (Some(33), Topic::CanBus, "frame 0x081 data[6]")
        );
        let o = bus_replayed(&bus_run(|f| {
            (f.sender == 2 || f.data[0] != 40).then_some(f)
        }));
        assert!(
            matches!(
                o.end,
                End::InputNotRecorded {
                    topic: Topic::CanBus,
                    ..
                }
            ),
            "{:?}",
            o.end
        );
        assert_eq!(o.inputs, 39);
    }

    #[test]
    fn the_first_difference_names_the_field_and_both_values() {
        let a = serde_json::json!({"cycle": 3, "muscles": [{"force_n": 1.0}, {"force_n": 2.0}]});
        let b = serde_json::json!({"cycle": 3, "muscles": [{"force_n": 1.0}, {"force_n": 2.5}]});
        assert_eq!(
            first_difference(&a, &b, String::new()),
            Some(("muscles[1].force_n".into(), "2.0".into(), "2.5".into()))
        );
        assert_eq!(first_difference(&a, &a, String::new()), None);
    }
}
