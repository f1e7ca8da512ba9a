//! The driver's rules, each on a probe core over a scripted IO: no process, no clock.

use std::collections::VecDeque;

use shared_types::{JournalKind as K, MuscleCommand, RecorderProgress};

use super::*;
use crate::{Level, Status};

const COMMANDS: Topic = Topic::MuscleCommands;
const PROGRESS: Topic = Topic::RecorderProgress;

/// A core that writes down every call made to it, and gives what it is told to.
#[derive(Default)]
struct Probe {
    calls: Vec<String>,
    /// Its outputs, given at the next polls.
    out: VecDeque<Output>,
    timer: Option<Nanos>,
    /// Whether it wants its polled topic (`PROGRESS`) now.
    wants_progress: bool,
    /// It waits for `PROGRESS` (lockstep).
    waiting: bool,
    /// On its timer it gives this output.
    on_timeout: Option<Output>,
    /// On a message it gives this output.
    on_message: Option<Output>,
}

impl Core for Probe {
    fn inputs(&self) -> &'static [Topic] {
        &[COMMANDS, PROGRESS]
    }
    fn outputs(&self) -> &'static [Topic] {
        &[COMMANDS]
    }
    fn polled_inputs(&self) -> &'static [Topic] {
        &[PROGRESS]
    }
    fn wants(&self, topic: Topic) -> bool {
        topic != PROGRESS || self.wants_progress
    }
    fn waits_for(&self) -> Option<Topic> {
        self.waiting.then_some(PROGRESS)
    }
    fn handle_message(&mut self, message: &Message, now: Nanos) {
        let what = match message {
            Message::MuscleCommand(c) => format!("command {}", c.cycle),
            Message::RecorderProgress(p) => format!("progress {}", p.cycle),
            _ => "other".to_owned(),
        };
        self.calls.push(format!("{what} at {now}"));
        if let Some(o) = self.on_message.take() {
            self.out.push_back(o);
        }
    }
    fn handle_message_from(&mut self, message: &Message, sender: Sender, now: Nanos) {
        self.calls.push(format!("from {sender}"));
        self.handle_message(message, now);
    }
    fn handle_frame(&mut self, frame: &Frame, now: Nanos) {
        self.calls.push(format!("frame {:#x} at {now}", frame.id));
    }
    fn handle_receive_error(&mut self, error: &str, _now: Nanos) {
        self.calls.push(format!("receive error: {error}"));
    }
    fn handle_send_error(&mut self, _frame: &Frame, error: &str, _now: Nanos) {
        self.calls.push(format!("send error: {error}"));
    }
    fn handle_timeout(&mut self, now: Nanos) {
        self.calls.push(format!("timeout at {now}"));
        self.timer = None;
        if let Some(o) = self.on_timeout.take() {
            self.out.push_back(o);
        }
    }
    fn handle_supervisor_gone(&mut self, now: Nanos) {
        self.calls.push(format!("supervisor gone at {now}"));
    }
    fn handle_carried_out(&mut self, now: Nanos) {
        self.calls.push(format!("carried out at {now}"));
    }
    fn handle_transport_counts(&mut self, counts: &TransportCounts, _now: Nanos) {
        self.calls
            .push(format!("counts foreign {}", counts.foreign));
    }
    fn handle_terminate(&mut self, now: Nanos) {
        self.calls.push(format!("terminate at {now}"));
    }
    fn handle_host(&mut self, event: &HostEvent, _now: Nanos) {
        self.calls.push(format!("host {}", event.code()));
    }
    fn poll_timeout(&self) -> Option<Nanos> {
        self.timer
    }
    fn poll_output(&mut self) -> Option<Output> {
        let o = self.out.pop_front();
        self.calls.push(format!("poll {}", o.is_some()));
        o
    }
    fn status(&self) -> Status {
        Status::default()
    }
}

/// An IO whose inputs are set beforehand, on a clock that moves 10 ns per look.
#[derive(Default)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "a test's script: each flag one knob"
)]
struct Script {
    now: Nanos,
    terminate: bool,
    gone: bool,
    messages: Vec<(Topic, Message)>,
    frames: VecDeque<Result<Frame, String>>,
    host: VecDeque<HostEvent>,
    counts: TransportCounts,
    budget: Option<u32>,
    published: Vec<Message>,
    sent: Vec<Frame>,
    send_fails: bool,
    rang_readers: u32,
    carried: Vec<String>,
    latencies: Vec<Nanos>,
    said: Vec<String>,
    asked_for: Vec<Topic>,
    look_again: bool,
    journal: Option<Journal>,
    woke: u32,
}

impl Io<Probe> for Script {
    type Error = String;
    fn now(&mut self) -> Nanos {
        self.now += 10;
        self.now
    }
    fn idle_ns(&self) -> Nanos {
        1_000
    }
    fn heartbeat_due(&self) -> Nanos {
        5_000
    }
    fn terminate_requested(&mut self) -> bool {
        self.terminate
    }
    fn supervisor_died(&mut self) -> bool {
        std::mem::take(&mut self.gone)
    }
    fn close_unused(&mut self, _core: &Probe) {}
    fn budget(&mut self, _core: &Probe, topic: Topic) -> u32 {
        if topic == COMMANDS {
            self.budget.unwrap_or(u32::MAX)
        } else {
            u32::MAX
        }
    }
    fn receive(
        &mut self,
        _core: &Probe,
        topic: Topic,
    ) -> Result<Option<(Message, Sender)>, String> {
        let Some(i) = self.messages.iter().position(|(t, _)| *t == topic) else {
            return Ok(None);
        };
        Ok(Some((self.messages.remove(i).1, Sender::Pid(7))))
    }
    fn receive_frame(&mut self, _core: &Probe) -> Result<Option<Frame>, String> {
        self.frames.pop_front().transpose()
    }
    fn transport_counts(&self) -> TransportCounts {
        self.counts
    }
    fn host_event(&mut self, _core: &Probe) -> Option<HostEvent> {
        self.host.pop_front()
    }
    fn publish(&mut self, message: &Message) -> Result<(), String> {
        if matches!(message, Message::RecorderProgress(_)) {
            return Err("no such port".to_owned());
        }
        Ok(())
    }
    fn published(&mut self, message: Message) {
        self.published.push(message);
    }
    fn send(&mut self, frame: &Frame) -> Result<(), String> {
        if self.send_fails {
            return Err("the bus is off".to_owned());
        }
        self.sent.push(*frame);
        Ok(())
    }
    fn sent_frames(&mut self) {
        self.rang_readers += 1;
    }
    fn carry_out(&mut self, _core: &Probe, output: &Output) {
        self.carried.push(format!("{output:?}"));
        if matches!(output, Output::Spawn(_)) {
            self.host.push_back(HostEvent::Spawned {
                index: 0,
                pid: 40,
                cleaned: 0,
            });
        }
    }
    fn measured(&mut self, figure: Measured) {
        if let Measured::Latency(ns) = figure {
            self.latencies.push(ns);
        }
    }
    fn say(&mut self, log: &Log) {
        self.said.push(log.text.clone());
    }
    fn wait_for(&mut self, topic: Topic) -> bool {
        self.asked_for.push(topic);
        self.look_again
    }
    fn journal(&mut self) -> Option<&mut Journal> {
        self.journal.as_mut()
    }
    fn woke(&mut self, _core: &Probe) {
        self.woke += 1;
    }
}

fn command(cycle: u64) -> Message {
    Message::MuscleCommand(MuscleCommand {
        cycle,
        muscle: 0,
        voltage_v: 1.0,
    })
}

fn progress(cycle: u64) -> Message {
    Message::RecorderProgress(RecorderProgress { cycle, pid: 1 })
}

fn frame(id: u16) -> Frame {
    Frame {
        id,
        len: 8,
        data: [0; 64],
    }
}

fn woken(core: &mut Probe, io: &mut Script) -> Option<Exit> {
    let mut d = Driver::new(core);
    d.handle_wake(core, io).expect("the script's ports work")
}

#[test]
fn a_wake_up_hands_over_messages_then_frames_then_host_events_then_polls() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.messages.push((COMMANDS, command(3)));
    io.frames.push_back(Ok(frame(0x10)));
    io.host.push_back(HostEvent::Latch { still_there: true });
    io.counts.foreign = 2;
    io.gone = true;
    assert_eq!(woken(&mut core, &mut io), None);
    assert_eq!(
        core.calls,
        [
            "supervisor gone at 10",
            "from pid 7",
            "command 3 at 10",
            "frame 0x10 at 10",
            "host 5",
            "counts foreign 2",
            "poll false",
        ]
    );
    assert_eq!(io.woke, 1, "a wake-up ends with the heartbeat's look");
}

#[test]
fn the_budget_bounds_the_messages_of_a_wake_up() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.messages = (0..5).map(|c| (COMMANDS, command(c))).collect();
    io.budget = Some(2);
    woken(&mut core, &mut io);
    let taken = core
        .calls
        .iter()
        .filter(|c| c.starts_with("command"))
        .count();
    assert_eq!(taken, 2);
    assert_eq!(io.messages.len(), 3, "the rest wait for the next wake-up");
}

#[test]
fn a_polled_topic_is_taken_only_when_wanted_and_before_each_poll() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.messages.push((PROGRESS, progress(1)));
    woken(&mut core, &mut io);
    assert!(!core.calls.iter().any(|c| c.starts_with("progress")));
    assert_eq!(io.messages.len(), 1, "not wanted: left waiting");
    core.calls.clear();
    core.wants_progress = true;
    woken(&mut core, &mut io);
    assert_eq!(
        core.calls[..3],
        ["from pid 7", "progress 1 at 20", "poll false"]
    );
}

#[test]
fn a_frame_the_bus_cannot_read_is_told_and_ends_the_frames_of_the_wake_up() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.frames.push_back(Err("read failed".to_owned()));
    io.frames.push_back(Ok(frame(0x10)));
    woken(&mut core, &mut io);
    assert!(
        core.calls
            .contains(&"receive error: read failed".to_owned())
    );
    assert!(!core.calls.iter().any(|c| c.starts_with("frame")));
}

#[test]
fn outputs_are_carried_out_and_the_core_told_with_their_time() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    core.out.push_back(Output::Publish(command(9)));
    core.out.push_back(Output::Send(frame(0x20)));
    core.out.push_back(Output::log(Level::Info, "hello"));
    core.out.push_back(Output::Spawn(0));
    woken(&mut core, &mut io);
    assert_eq!(io.published, [command(9)]);
    assert_eq!(io.sent, [frame(0x20)]);
    assert_eq!(
        io.rang_readers, 1,
        "the readers are rung once, after the outputs"
    );
    assert_eq!(io.said, ["hello"]);
    assert_eq!(io.carried, ["Spawn(0)"]);
    // the spawn's event comes back at once, before the next poll
    let i = core
        .calls
        .iter()
        .position(|c| c == "host 0")
        .expect("spawned");
    assert_eq!(core.calls[i + 1], "poll false");
    assert_eq!(
        core.calls
            .iter()
            .filter(|c| c.starts_with("carried out"))
            .count(),
        2
    );
    // each output of a cycle (the command, the frame) timed from the wake-up
    assert_eq!(io.latencies, [10, 20]);
}

#[test]
fn a_failed_send_is_told_to_the_core_and_a_failed_publish_ends_the_loop() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.send_fails = true;
    core.out.push_back(Output::Send(frame(0x20)));
    woken(&mut core, &mut io);
    assert!(
        core.calls
            .contains(&"send error: the bus is off".to_owned())
    );
    assert_eq!(io.rang_readers, 0);
    core.out.push_back(Output::Publish(progress(1)));
    let mut d = Driver::new(&core);
    assert_eq!(
        d.handle_wake(&mut core, &mut io),
        Err("no such port".to_owned())
    );
}

#[test]
fn the_timer_is_handled_when_due_after_the_inputs_outputs_unless_they_ended_the_core() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    core.timer = Some(5);
    core.on_timeout = Some(Output::Publish(command(1)));
    woken(&mut core, &mut io);
    let t = core
        .calls
        .iter()
        .position(|c| c.starts_with("timeout"))
        .expect("due");
    assert_eq!(core.calls[t - 1], "poll false", "after the inputs' outputs");
    assert_eq!(io.published, [command(1)]);

    let (mut core, mut io) = (Probe::default(), Script::default());
    core.timer = Some(5);
    core.on_message = Some(Output::Exit(Exit::Failed("bad".to_owned())));
    io.messages.push((COMMANDS, command(3)));
    assert_eq!(
        woken(&mut core, &mut io),
        Some(Exit::Failed("bad".to_owned()))
    );
    assert!(!core.calls.iter().any(|c| c.starts_with("timeout")));
    assert_eq!(io.woke, 0, "no heartbeat after the end");
}

#[test]
fn the_wait_is_until_the_timer_the_heartbeat_or_the_idle_time() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    let mut d = Driver::new(&core);
    let wait = |d: &mut Driver, core: &mut Probe, io: &mut Script| {
        d.poll_wait(core, io).expect("the script's ports work")
    };
    // the idle time from now (10)
    assert_eq!(
        wait(&mut d, &mut core, &mut io),
        Next::Wait {
            until: 1_010,
            deadline: false
        }
    );
    core.timer = Some(300);
    assert_eq!(
        wait(&mut d, &mut core, &mut io),
        Next::Wait {
            until: 300,
            deadline: true
        }
    );
    io.now = 4_500;
    core.timer = Some(9_000);
    assert_eq!(
        wait(&mut d, &mut core, &mut io),
        Next::Wait {
            until: 5_000,
            deadline: false
        },
        "the heartbeat's"
    );
}

#[test]
fn a_termination_request_is_told_once_and_ends_a_core_that_ends_at_it() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.terminate = true;
    core.out.push_back(Output::log(Level::Info, "bye"));
    let mut d = Driver::new(&core);
    assert_eq!(d.poll_wait(&mut core, &mut io), Ok(Next::Exit(Exit::Done)));
    assert!(d.terminated());
    assert_eq!(core.calls[..2], ["terminate at 10", "poll true"]);
    assert_eq!(io.said, ["bye"], "its outputs carried out first");
}

#[test]
fn a_core_that_waits_for_a_topic_asks_its_publisher_once_and_looks_again() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    core.waiting = true;
    io.look_again = true;
    let mut d = Driver::new(&core);
    d.handle_wake(&mut core, &mut io).expect("works");
    assert_eq!(io.asked_for, [PROGRESS]);
    assert_eq!(d.poll_wait(&mut core, &mut io), Ok(Next::Now));
    d.handle_wake(&mut core, &mut io).expect("works");
    assert_eq!(io.asked_for, [PROGRESS], "asked once while it waits");
    assert!(matches!(
        d.poll_wait(&mut core, &mut io),
        Ok(Next::Wait { .. })
    ));
    core.waiting = false;
    d.handle_wake(&mut core, &mut io).expect("works");
    core.waiting = true;
    d.handle_wake(&mut core, &mut io).expect("works");
    assert_eq!(io.asked_for, [PROGRESS, PROGRESS], "a new wait asks again");
}

#[test]
fn every_call_is_journaled_in_the_order_it_was_made() {
    let (mut core, mut io) = (Probe::default(), Script::default());
    io.journal = Some(Journal::new("probe", 1));
    io.messages.push((COMMANDS, command(3)));
    io.frames.push_back(Ok(frame(0x10)));
    core.timer = Some(5);
    core.on_message = Some(Output::Publish(command(4)));
    woken(&mut core, &mut io);
    let mut journal = io.journal.take().expect("kept");
    let batch = journal.flush().next().expect("a batch");
    let kinds: Vec<_> = batch.entries[..usize::from(batch.count)]
        .iter()
        .map(|e| K::try_from(e.kind).expect("a kind"))
        .collect();
    // the publication's time is its poll's
    assert_eq!(batch.entries[2].time_ns, 20);
    assert_eq!(
        kinds,
        [K::Message, K::Frame, K::Poll, K::Poll, K::Timeout, K::Poll]
    );
}
