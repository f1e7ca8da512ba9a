use std::io::Cursor;
use std::sync::Arc;

use shared_types::{
    Heartbeat, MAX_PROCESSES, MuscleCommand, ProcessStatus, SupervisorStatus, Truth, text_field,
};

use super::*;
use crate::{ReadError, Reading, RunInfo};

fn run() -> RunInfo {
    RunInfo {
        prefix: "test".into(),
        mode: "lockstep".into(),
        cycle_ns: 1_000_000,
        version: "0.1.0".into(),
        extra: BTreeMap::from([("controller".to_owned(), "ad-jfmf".to_owned())]),
    }
}

fn status(state: SafetyState) -> Message {
    Message::SupervisorStatus(std::sync::Arc::new(SupervisorStatus {
        cycle: 0,
        time_ns: 5,
        safety_state: state.code(),
        reason: text_field("because"),
        controller: 4,
        events: 0,
        process_count: 0,
        processes: [ProcessStatus::default(); MAX_PROCESSES],
    }))
}

fn command(cycle: u64, muscle: u8, voltage_v: f64) -> Message {
    Message::MuscleCommand(MuscleCommand {
        cycle,
        muscle,
        voltage_v,
    })
}

fn truth(cycle: u64) -> Message {
    let mut t = Truth {
        cycle,
        muscle_count: 11,
        ..Truth::default()
    };
    t.force_n[3] = f64::NAN;
    t.force_n[4] = -0.0;
    t.force_n[5] = 0.1 + 0.2;
    Message::Truth(Arc::new(t))
}

fn core() -> RecorderCore<Cursor<Vec<u8>>> {
    RecorderCore::new(
        Recording::new(Cursor::new(Vec::new()), &run()).unwrap(),
        1_000,
    )
}

/// `messages` recorded 1 ms apart, with one file attached: the bytes.
fn recorded(messages: &[Message]) -> Vec<u8> {
    let mut buf = Cursor::new(Vec::new());
    let mut r = Recording::new(&mut buf, &run()).unwrap();
    for (i, m) in messages.iter().enumerate() {
        r.record(m, 1_000 + i as u64 * MS).unwrap();
    }
    let files = [("robot.toml".to_owned(), b"[robot]\n".to_vec())];
    r.finish(&files, &BTreeMap::new()).unwrap();
    buf.into_inner()
}

#[test]
fn a_recording_reads_back_bit_for_bit_with_its_times_files_and_counts() {
    let frame = CanFrame {
        sender: 2,
        id: can_codec::SYNC_ID,
        len: 16,
        data: [0; 64],
    };
    let messages = [
        Message::Heartbeat(Heartbeat::new("sim", 7)),
        truth(1),
        command(1, 0, 1.5),
        truth(2),
        command(2, 0, -24.0),
        status(SafetyState::Running),
    ];
    let mut buf = Cursor::new(Vec::new());
    let mut r = Recording::new(&mut buf, &run()).unwrap();
    for (i, m) in messages.iter().enumerate() {
        r.record(m, 1_000 + i as u64).unwrap();
    }
    r.record_frame(&frame, 99).unwrap();
    let files = [("robot.toml".to_owned(), b"[robot]\n".to_vec())];
    let stats = r.finish(&files, &BTreeMap::new()).unwrap();
    assert_eq!(stats.total(), 8, "six messages, the frame raw and decoded");
    let bytes = buf.into_inner();
    let reading = Reading::open(&bytes).unwrap();
    assert!(reading.truncated.is_none());
    assert_eq!(reading.total(), 8);
    assert_eq!(reading.counts["/truth"], 2);
    assert_eq!(reading.counts["/can_bus/decoded"], 1);
    assert_eq!(reading.run["mode"], "lockstep");
    assert_eq!(reading.run["controller"], "ad-jfmf");
    let rec = reading.recorder.as_ref().unwrap();
    assert_eq!(rec["messages"], "8");
    // as `sha256sum` has it
    assert_eq!(
        rec["sha256.robot.toml"],
        "1c563a63846233fab2c885175a1ddfb31b4312d1a04bac9530f1ce5dcc31421d"
    );
    assert_eq!(reading.attachments, files.to_vec());
    let read: Vec<_> = reading.stream().map(Result::unwrap).collect();
    // log time: the cycle's time; without a cycle the newest one recorded
    let times: Vec<u64> = read.iter().map(|m| m.log_time_ns).collect();
    assert_eq!(
        times,
        [
            0, 1_000_000, 1_000_000, 2_000_000, 2_000_000, 2_000_000, 0, 0
        ]
    );
    assert_eq!(read[2].publish_time_ns, 1_002);
    for (m, r) in messages.iter().zip(&read) {
        let back = r.message().unwrap().unwrap();
        let (mut a, mut b) = (String::new(), String::new());
        shared_types::json::write_message(m, &mut a);
        shared_types::json::write_message(&back, &mut b);
        assert_eq!(a, b);
    }
    let Some(Message::Truth(t)) = read[1].message().unwrap() else {
        panic!("truth")
    };
    assert!(t.force_n[3].is_nan());
    assert_eq!(t.force_n[4].to_bits(), (-0.0f64).to_bits());
    assert_eq!(t.force_n[5].to_bits(), (0.1f64 + 0.2).to_bits());
    let decoded = read[7].json().unwrap();
    assert_eq!(decoded["kind"], "sync");
    assert_eq!(decoded["crc_ok"], false);
}

#[test]
fn gaps_in_the_cycled_streams_are_counted_and_the_recorders_own_told_apart() {
    let mut r = Recording::new(Cursor::new(Vec::new()), &run()).unwrap();
    let depth = Topic::MuscleCommands.spec().recorder_buffer;
    // a drain that did not fill the buffer: its gaps are the publisher's
    for c in [1, 2, 5, 6] {
        r.record(&command(c, 3, 0.0), 0).unwrap();
    }
    r.end_drain(Topic::MuscleCommands, 4);
    // one that did: the gap before its first sample (6 -> 9) is the recorder's, the gap
    // within it (10 -> 12) the publisher's
    let full: Vec<u64> = [9, 10]
        .into_iter()
        .chain(12..12 + depth as u64 - 2)
        .collect();
    for &c in &full {
        r.record(&command(c, 3, 0.0), 0).unwrap();
    }
    r.end_drain(Topic::MuscleCommands, full.len());
    // a publisher that starts anew goes back: no gap
    r.record(&command(4, 3, 0.0), 0).unwrap();
    r.end_drain(Topic::MuscleCommands, 1);
    // every fifth cycle: its step is learnt
    for c in [0, 5, 10, 20] {
        r.record(&truth(c), 0).unwrap();
    }
    let s = r.stats();
    let g = s.streams["/muscle_commands/3"];
    assert_eq!(
        (g.received, g.missing, g.missing_after_full_drain),
        (5 + depth as u64, 5, 2)
    );
    assert_eq!(s.streams["/truth"].missing, 1);
    assert_eq!(s.full_drains["/muscle_commands"], 1);
    assert_eq!(s.missing(), (6, 2));
}

#[test]
fn a_truncated_recording_opens_and_says_where_it_ends() {
    let messages: Vec<Message> = (0..5_000).map(truth).collect();
    let bytes = recorded(&messages);
    let cut = &bytes[..bytes.len() * 2 / 3];
    let reading = Reading::open(cut).unwrap();
    assert!(reading.truncated.is_some(), "it ends early");
    assert!(
        reading.recorder.is_none(),
        "no recorder metadata: it was never finished"
    );
    let n = reading.counts.get("/truth").copied().unwrap_or(0);
    assert!(n > 0 && n < 5_000, "{n} of 5000");
    assert_eq!(reading.stream().flatten().count() as u64, n);
}

#[test]
fn what_is_no_recording_of_this_system_is_told_so() {
    assert!(matches!(
        Reading::open(b"[robot]\nname = 1\n"),
        Err(ReadError::NotMcap)
    ));
    let mut buf = Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(&mut buf)
        .unwrap();
    w.finish().unwrap();
    drop(w);
    let e = Reading::open(buf.get_ref()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "an MCAP file, but not a recording of this system (profile `ros2`, not `anthrob`)"
    );
    let mut other = run();
    other.extra.clear();
    let mut buf = Cursor::new(Vec::new());
    let r = Recording::new(&mut buf, &other).unwrap();
    r.finish(&[], &BTreeMap::new()).unwrap();
    let mut bytes = buf.into_inner();
    // the format version as 7: "format_version" then its length-prefixed one-byte value
    assert_eq!(crate::FORMAT_VERSION.len(), 1);
    let key = [
        b"format_version\x01\x00\x00\x00",
        crate::FORMAT_VERSION.as_bytes(),
    ]
    .concat();
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap();
    bytes[at + key.len() - 1] = b'7';
    let e = Reading::open(&bytes).unwrap_err();
    assert!(matches!(e, ReadError::Version(ref v) if v == "7"), "{e}");
}

#[test]
fn the_recorder_ends_after_the_runs_done_or_when_the_supervisor_is_gone() {
    let mut c = core();
    assert_eq!(
        c.ends_at(),
        None,
        "waits for the system as long as it takes"
    );
    c.handle_message(&status(SafetyState::Running), 10 * MS);
    assert_eq!(c.ends_at(), Some(10 * MS + SUPERVISOR_SILENT_NS));
    c.handle_message(&status(SafetyState::Done), 20 * MS);
    c.handle_timeout(20 * MS + AFTER_DONE_NS - 1);
    assert!(c.end().is_none(), "the last words still come");
    c.handle_timeout(20 * MS + AFTER_DONE_NS);
    assert_eq!(c.end(), Some(&RecorderEnd::RunDone));
    assert!(matches!(c.poll_output(), Some(Output::Exit(Exit::Done))));
    let mut c = core();
    c.handle_message(&status(SafetyState::SafeStop), 0);
    c.handle_timeout(SUPERVISOR_SILENT_NS);
    assert_eq!(c.end(), Some(&RecorderEnd::SupervisorGone));
}

fn link(state: shared_types::LinkState, time_ns: u64) -> Message {
    Message::LinkStatus(shared_types::LinkStatus {
        time_ns,
        state: state.code(),
        host: text_field("lab"),
        ..shared_types::LinkStatus::default()
    })
}

#[test]
fn a_remote_recorder_marks_the_links_gaps_and_waits_for_the_link_rather_than_ending() {
    use shared_types::LinkState;
    let mut c = core();
    c.handle_message(&link(LinkState::Up, 0), 0);
    c.handle_message(&status(SafetyState::Running), 10 * MS);
    c.handle_message(&link(LinkState::Lost, 500 * MS), 500 * MS);
    assert_eq!(c.ends_at(), None, "no end while the link is lost");
    c.handle_timeout(10 * MS + 10 * SUPERVISOR_SILENT_NS);
    assert!(c.end().is_none(), "the supervisor's silence is the link's");
    let back = 10 * MS + 10 * SUPERVISOR_SILENT_NS;
    c.handle_message(&link(LinkState::Up, back), back);
    assert_eq!(
        c.ends_at(),
        Some(back + SUPERVISOR_SILENT_NS),
        "the silence counted again from the link's return"
    );
    let gaps = &c.stats().unwrap().link_gaps;
    assert_eq!(gaps.len(), 1);
    assert_eq!(gaps[0].lost_ns, 500 * MS + 1_000, "on the wall clock");
    assert_eq!(gaps[0].back_ns, Some(back + 1_000));
    let mut said = Vec::new();
    while let Some(o) = c.poll_output() {
        if let Output::Log(l) = o {
            said.push(l.text.clone());
        }
    }
    assert_eq!(said.len(), 2, "lost and back, each said once: {said:?}");
    // the supervisor gone with the link up still ends it
    c.handle_timeout(back + SUPERVISOR_SILENT_NS);
    assert_eq!(c.end(), Some(&RecorderEnd::SupervisorGone));
}

/// A disk that fills after `room` bytes.
struct Full {
    inner: Cursor<Vec<u8>>,
    room: usize,
}

impl Write for Full {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.inner.get_ref().len() + buf.len() > self.room {
            return Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "No space left on device",
            ));
        }
        self.inner.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Full {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn a_full_disk_stops_the_recorder_with_the_reason() {
    let w = Full {
        inner: Cursor::new(Vec::new()),
        room: 64 * 1024,
    };
    let mut c = RecorderCore::new(Recording::new(w, &run()).unwrap(), 0);
    let mut k = 0;
    while c.end().is_none() && k < 100_000 {
        c.handle_message(&truth(k), k * MS);
        k += 1;
    }
    let Some(RecorderEnd::Failed(why)) = c.end().cloned() else {
        panic!("it fills: {:?}", c.end())
    };
    assert!(why.contains("No space left on device"), "{why}");
    let outputs: Vec<Output> = std::iter::from_fn(|| c.poll_output()).collect();
    assert!(
        outputs
            .iter()
            .any(|o| matches!(o, Output::Exit(Exit::Failed(t)) if t == &why))
    );
    // it takes no more, and says so without panicking
    c.handle_message(&truth(k), k * MS);
    assert!(c.finish(&[], &BTreeMap::new()).is_none());
}

#[test]
fn run_log_lines_carry_the_wall_time_level_and_who_said_it() {
    let line = Message::Log(Box::new(shared_types::LogLine {
        time_ns: 1_500_000_000,
        level: cores::Level::Warn.code(),
        name: text_field("observer"),
        text: text_field("motion capture lost"),
    }));
    // monotonic 1.5 s, the wall clock 2026-12-17T00:00:00Z at monotonic 0
    let offset = 1_797_465_600_000_000_000i128;
    assert_eq!(
        run_log_line(&line, offset).unwrap(),
        "2026-12-17T00:00:01.5Z warn  observer: motion capture lost"
    );
    let event = Message::SupervisorEvent(shared_types::SupervisorEvent::new(
        1,
        0,
        shared_types::EventKind::State,
        None,
        shared_types::SafetyState::Running,
        "all up",
    ));
    assert_eq!(
        run_log_line(&event, offset).unwrap(),
        "2026-12-17T00:00:00Z event supervisor: state running: all up"
    );
    assert_eq!(run_log_line(&truth(1), offset), None);
}

#[test]
fn the_recorder_takes_every_topic_of_a_core_and_the_bus() {
    let mut expected: Vec<Topic> = Topic::ALL
        .into_iter()
        .filter(|t| !matches!(t, Topic::CanBus))
        .collect();
    let mut recorded = RECORDED_TOPICS.to_vec();
    expected.sort_unstable();
    recorded.sort_unstable();
    assert_eq!(recorded, expected);
    let mut taken = RECORDER_INPUTS.to_vec();
    taken.sort_unstable();
    let mut all = Topic::ALL.to_vec();
    all.sort_unstable();
    assert_eq!(taken, all);
}

/// A log that keeps what was written and how often it was flushed.
#[derive(Clone, Default)]
struct Kept(std::rc::Rc<std::cell::RefCell<(Vec<u8>, usize)>>);

impl std::io::Write for Kept {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().0.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.0.borrow_mut().1 += 1;
        Ok(())
    }
}

/// Its own period: each drain ends on its timer with the progress (the newest cycle it holds,
/// its pid), run.log has the log lines as they came and is flushed every 100 ms, and a drain
/// that took a full buffer's worth of a topic is the recorder's own loss.
#[test]
fn the_recorder_drains_on_its_period_and_says_how_far_it_has_recorded() {
    let log = Kept::default();
    let mut c = core()
        .with_run_log(Box::new(log.clone()))
        .publishing_progress(42);
    assert_eq!(
        c.poll_timeout(),
        Some(0),
        "the first drain at the first wake-up"
    );
    c.handle_message(&truth(7), 0);
    let line = shared_types::LogLine {
        time_ns: 0,
        level: cores::Level::Warn.code(),
        name: text_field("observer"),
        text: text_field("camera late"),
    };
    c.handle_message(&Message::Log(Box::new(line)), 0);
    c.handle_timeout(0);
    let progress: Vec<Output> = std::iter::from_fn(|| c.poll_output()).collect();
    assert!(
        matches!(
            progress.as_slice(),
            [Output::Publish(Message::RecorderProgress(p))] if p.cycle == 7 && p.pid == 42
        ),
        "{progress:?}"
    );
    assert_eq!(c.poll_timeout(), Some(DRAIN_EVERY_NS));
    let (text, flushes) = log.0.borrow().clone();
    assert!(
        String::from_utf8(text)
            .unwrap()
            .ends_with("warn  observer: camera late\n")
    );
    assert_eq!(flushes, 1);
    c.handle_timeout(DRAIN_EVERY_NS);
    assert_eq!(log.0.borrow().1, 1, "not again before 100 ms");
    c.handle_timeout(RUN_LOG_FLUSH_NS);
    assert_eq!(log.0.borrow().1, 2);
    // a drain of the truth's whole buffer: the recorder may have lost some
    let depth = Topic::Truth.spec().recorder_buffer;
    for k in 0..depth {
        c.handle_message(&truth(8 + k as u64), RUN_LOG_FLUSH_NS + 1);
    }
    c.handle_timeout(RUN_LOG_FLUSH_NS + DRAIN_EVERY_NS);
    let full: u64 = c.stats().unwrap().full_drains.values().sum();
    assert_eq!(full, 1, "one drain took the truth's whole buffer");
}
