//! The one driver's IO in the world (`cores::driver::Io`): a process's turn takes its
//! messages from its simulated subscriptions (topic by topic, as iceoryx2's ports hand them)
//! and its frames from the wire, and its outputs go out when its computation ends; the
//! supervisor's host (its children's exits, the operator's requests, its spawns and signals)
//! is simulated the same way. What a core made of an input the faults forged is checked here.

use std::convert::Infallible;

use can_codec::Frame;
use cores::driver::Io;
use cores::{Core, HostEvent, Log, Nanos, Output, Sender, Signal, Status, TransportCounts};
use shared_types::{Command, Message, Topic};

use super::{
    ExitStatus, IMPOSTOR_PID, Input, MS, Process, SUPERVISOR_PID, SupInput, What, World, stopping,
};

/// The operator's pid in the simulation (its requests come from outside the system).
const OPERATOR_PID: u32 = 900;

/// Takes a message from an `Rc` its subscribers share (a copy if others still hold it).
fn owned(m: std::rc::Rc<Message>) -> Message {
    std::rc::Rc::try_unwrap(m).unwrap_or_else(|m| (*m).clone())
}

/// Whether `core`'s process has a subscription to `topic` now: one of its inputs (a port is
/// opened for each), not yet closed (`Core::takes`).
pub(super) fn subscribed(core: &dyn Core, topic: Topic) -> bool {
    core.inputs().contains(&topic) && core.takes(topic)
}

impl Process {
    /// When the first input that wakes its core came: a frame, or a message of a topic it
    /// takes at its wake-ups (a polled topic only while it wants it).
    pub(super) fn waking_input_at(&self, core: &dyn Core) -> Nanos {
        let polled = core.polled_inputs();
        self.inbox
            .iter()
            .find(|(_, _, i)| match i {
                Input::Frame(..) => true,
                Input::Message(m, _) => {
                    let t = m.topic();
                    !polled.contains(&t) || core.wants(t)
                }
            })
            .map_or(Nanos::MAX, |(t, _, _)| *t)
    }

    /// [`Self::waking_input_at`] of its own core.
    pub(super) fn waking_input_at_slot(&self) -> Nanos {
        self.slot
            .as_ref()
            .map_or(Nanos::MAX, |s| self.waking_input_at(s.view()))
    }
}

/// What a core did with a forged input must be checked once it was handed over.
enum Forged {
    /// A supervisor's status from the impostor: the core's rejections before.
    Status { rejected_before: u64 },
    /// A frame the faults made: the core's accepted frames before.
    Frame { frame: Frame, accepted_before: u64 },
}

/// A process's IO in its turn: now at its wake-up, its outputs at `out_at`.
pub(super) struct ProcessIo<'w, 'a> {
    w: &'w mut World<'a>,
    p: usize,
    clock: Nanos,
    out_at: Nanos,
    forged: Option<Forged>,
}

impl<'w, 'a> ProcessIo<'w, 'a> {
    pub(super) fn new(w: &'w mut World<'a>, p: usize, out_at: Nanos) -> Self {
        let clock = w.now;
        Self {
            w,
            p,
            clock,
            out_at,
            forged: None,
        }
    }

    fn proc(&mut self) -> &mut Process {
        &mut self.w.procs[self.p]
    }
}

impl Io<dyn Core + '_> for ProcessIo<'_, '_> {
    type Error = Infallible;

    fn now(&mut self) -> Nanos {
        self.clock
    }

    fn idle_ns(&self) -> Nanos {
        // the world wakes a process for its inputs, its timer, its heartbeat and a SIGTERM
        Nanos::MAX
    }

    fn heartbeat_due(&self) -> Nanos {
        self.w.procs[self.p].beats.next_due()
    }

    fn terminate_requested(&mut self) -> bool {
        self.proc().terminating
    }

    /// The supervisor's death, as its shell sees it (re-parented) when it wakes.
    fn supervisor_died(&mut self) -> bool {
        let died = self.w.sup_died_at.is_some();
        let proc = self.proc();
        let told = died && !proc.told_supervisor_died;
        proc.told_supervisor_died |= told;
        told
    }

    /// A topic it no longer takes is unsubscribed: what waited on it is gone.
    fn close_unused(&mut self, core: &(dyn Core + '_)) {
        if core.inputs().iter().all(|&t| core.takes(t)) {
            return;
        }
        let Process { inbox, held, .. } = self.proc();
        inbox.retain(|(_, _, i)| match i {
            Input::Message(m, _) if !subscribed(core, m.topic()) => {
                held[m.topic() as usize] -= 1;
                false
            }
            _ => true,
        });
    }

    fn receive(
        &mut self,
        core: &(dyn Core + '_),
        topic: Topic,
    ) -> Result<Option<(Message, Sender)>, Infallible> {
        let now = self.clock;
        let Some(i) = self.w.procs[self.p]
            .inbox
            .iter()
            .take_while(|(t, _, _)| *t <= now)
            .position(|(_, _, i)| matches!(i, Input::Message(m, _) if m.topic() == topic))
        else {
            return Ok(None);
        };
        let proc = self.proc();
        let Some((_, _, Input::Message(m, sender))) = proc.inbox.remove(i) else {
            return Ok(None);
        };
        proc.held[topic as usize] -= 1;
        if let Message::SupervisorStatus(s) = &*m {
            if sender == Sender::Pid(SUPERVISOR_PID)
                && let Ok(state) = s.safety_state()
                && proc.told.is_none_or(|(t, _)| s.time_ns >= t)
            {
                proc.told = Some((s.time_ns, state));
                proc.told_stop_at = if stopping(state) {
                    proc.told_stop_at.or(Some(now))
                } else {
                    None
                };
            }
            if sender == Sender::Pid(IMPOSTOR_PID) && !self.w.options.ignore_senders {
                self.forged = Some(Forged::Status {
                    rejected_before: core.status().rejected_inputs,
                });
            }
        }
        Ok(Some((owned(m), sender)))
    }

    fn receive_frame(&mut self, core: &(dyn Core + '_)) -> Result<Option<Frame>, String> {
        let now = self.clock;
        let proc = self.proc();
        let Some(i) = proc
            .inbox
            .iter()
            .take_while(|(t, _, _)| *t <= now)
            .position(|(_, _, i)| matches!(i, Input::Frame(..)))
        else {
            return Ok(None);
        };
        let Some((_, _, Input::Frame(frame, injected))) = proc.inbox.remove(i) else {
            return Ok(None);
        };
        if injected {
            self.forged = Some(Forged::Frame {
                frame,
                accepted_before: core.bus_counters().map_or(0, |c| c.accepted),
            });
        }
        Ok(Some(frame))
    }

    fn received(&mut self, core: &(dyn Core + '_)) {
        let name = self.w.procs[self.p].name;
        match self.forged.take() {
            Some(Forged::Status { rejected_before })
                if core.status().rejected_inputs <= rejected_before =>
            {
                self.w.violation(
                    "a status the supervisor did not publish is taken by nobody",
                    format!("{name} took a supervisor status from pid {IMPOSTOR_PID}"),
                );
            }
            None | Some(Forged::Status { .. }) => {}
            Some(Forged::Frame {
                frame,
                accepted_before,
            }) => {
                if core.bus_counters().map_or(0, |c| c.accepted) > accepted_before {
                    self.w.violation(
                        "every corrupted, stale or replayed frame is rejected",
                        format!(
                            "{name} accepted an injected frame (id {:#x}, header {:?})",
                            frame.id,
                            frame.header()
                        ),
                    );
                } else {
                    self.w.outcome.frames_rejected += 1;
                }
            }
        }
    }

    fn publish(&mut self, _message: &Message) -> Result<(), Infallible> {
        self.clock = self.out_at;
        Ok(())
    }

    fn published(&mut self, message: Message) {
        self.w.publish(Some(self.p), self.out_at, message);
    }

    fn send(&mut self, frame: &Frame) -> Result<(), String> {
        self.clock = self.out_at;
        self.w.send_frame(self.p, self.out_at, *frame);
        Ok(())
    }

    fn say(&mut self, log: &Log) {
        let name = self.w.procs[self.p].name;
        self.w.note(|| format!("{name}: {}", log.text));
    }

    /// The heartbeat when one is due, and what the checks keep of the core's state.
    fn woke(&mut self, core: &(dyn Core + '_)) {
        let (now, out_at) = (self.w.now, self.out_at);
        let status = core.status();
        let passive = core.holds_passive();
        if let Some(beat) = self.proc().beats.poll(&status, now).copied() {
            self.w
                .publish(Some(self.p), out_at, Message::Heartbeat(beat));
        }
        let proc = self.proc();
        proc.passive = passive;
        if status.alarm == shared_types::Alarm::None {
            proc.alarm_since = None;
        } else {
            proc.alarm_since.get_or_insert(now);
        }
    }
}

/// The supervisor's IO in its turn: its inbox, its host (children, requests), its outputs
/// at `out_at`.
pub(super) struct SupervisorIo<'w, 'a> {
    w: &'w mut World<'a>,
    clock: Nanos,
    out_at: Nanos,
}

impl<'w, 'a> SupervisorIo<'w, 'a> {
    pub(super) fn new(w: &'w mut World<'a>, out_at: Nanos) -> Self {
        let clock = w.now;
        Self { w, clock, out_at }
    }
}

impl Io<dyn Core + '_> for SupervisorIo<'_, '_> {
    type Error = Infallible;

    fn now(&mut self) -> Nanos {
        self.clock
    }

    fn idle_ns(&self) -> Nanos {
        Nanos::MAX
    }

    /// Its status is its sign of life: no heartbeat.
    fn heartbeat_due(&self) -> Nanos {
        Nanos::MAX
    }

    fn terminate_requested(&mut self) -> bool {
        false
    }

    fn supervisor_died(&mut self) -> bool {
        false
    }

    fn close_unused(&mut self, _core: &(dyn Core + '_)) {}

    fn receive(
        &mut self,
        _core: &(dyn Core + '_),
        topic: Topic,
    ) -> Result<Option<(Message, Sender)>, Infallible> {
        let now = self.clock;
        let inbox = &mut self.w.sup_inbox;
        let Some(i) = inbox
            .iter()
            .take_while(|(t, _, _)| *t <= now)
            .position(|(_, _, i)| matches!(i, SupInput::Message(m, _) if m.topic() == topic))
        else {
            return Ok(None);
        };
        match inbox.remove(i) {
            Some((_, _, SupInput::Message(m, sender))) => Ok(Some((owned(m), sender))),
            _ => Ok(None),
        }
    }

    /// What it started (told at once), then its children's exits and the operator's
    /// requests as they came.
    fn host_event(&mut self, _core: &(dyn Core + '_)) -> Option<HostEvent> {
        if let Some(e) = self.w.sup_host.pop_front() {
            return Some(e);
        }
        let now = self.clock;
        let inbox = &mut self.w.sup_inbox;
        let i = inbox
            .iter()
            .take_while(|(t, _, _)| *t <= now)
            .position(|(_, _, i)| !matches!(i, SupInput::Message(..)))?;
        match inbox.remove(i)?.2 {
            SupInput::Exit(index, status) => Some(HostEvent::Exited { index, status }),
            SupInput::Request(request) => {
                self.w.sup_request = request.command().ok();
                Some(HostEvent::Request {
                    request,
                    sender: Sender::Pid(OPERATOR_PID),
                })
            }
            SupInput::Message(..) => None,
        }
    }

    fn publish(&mut self, _message: &Message) -> Result<(), Infallible> {
        self.clock = self.out_at;
        Ok(())
    }

    fn published(&mut self, message: Message) {
        if let Message::SupervisorStatus(s) = &message
            && let Ok(state) = s.safety_state()
        {
            self.w.outcome.last_state = Some(state);
            self.w.last_status = Some(std::sync::Arc::clone(s));
        }
        self.w.publish(None, self.out_at, message);
    }

    /// Its spawns, signals and answers; the simulated host holds no latch file, no status
    /// service and no snapshot file.
    fn carry_out(&mut self, _core: &(dyn Core + '_), output: &Output) {
        let (w, out_at) = (&mut *self.w, self.out_at);
        match *output {
            Output::Spawn(i) => {
                w.next_pid += 1;
                let pid = w.next_pid;
                w.procs[i].pid = pid;
                w.sup_host.push_back(HostEvent::Spawned {
                    index: i,
                    pid,
                    cleaned: 0,
                });
                let t = out_at + w.dice.between(MS, 10 * MS);
                w.at(t, What::Start(i));
            }
            Output::Signal(i, Signal::Term) => {
                w.procs[i].terminating = true;
                let t = out_at + w.dice.between(50_000, 3 * MS);
                w.wake(i, t);
            }
            Output::Signal(i, Signal::Kill) => w.end(i, ExitStatus::Signal(9)),
            Output::Answer(a) => {
                let resumed = w.sup_request.take() == Some(Command::Resume) && a.accepted;
                if resumed {
                    w.check_resume();
                    for p in &mut w.procs {
                        p.slept_until = None;
                    }
                }
            }
            _ => {}
        }
    }

    fn say(&mut self, log: &Log) {
        self.w.note(|| format!("supervisor: {}", log.text));
    }
}

/// A core that is handed its messages without who sent them (as if no core checked
/// senders: `Options::ignore_senders`).
pub(super) struct Unchecked<'c>(pub &'c mut dyn Core);

impl Core for Unchecked<'_> {
    fn inputs(&self) -> &'static [Topic] {
        self.0.inputs()
    }
    fn outputs(&self) -> &'static [Topic] {
        self.0.outputs()
    }
    fn takes(&self, topic: Topic) -> bool {
        self.0.takes(topic)
    }
    fn polled_inputs(&self) -> &'static [Topic] {
        self.0.polled_inputs()
    }
    fn wants(&self, topic: Topic) -> bool {
        self.0.wants(topic)
    }
    fn waits_for(&self) -> Option<Topic> {
        self.0.waits_for()
    }
    fn handle_message(&mut self, message: &Message, now: Nanos) {
        self.0.handle_message(message, now);
    }
    fn handle_message_from(&mut self, message: &Message, _sender: Sender, now: Nanos) {
        self.0.handle_message(message, now);
    }
    fn handle_frame(&mut self, frame: &Frame, now: Nanos) {
        self.0.handle_frame(frame, now);
    }
    fn handle_send_error(&mut self, frame: &Frame, error: &str, now: Nanos) {
        self.0.handle_send_error(frame, error, now);
    }
    fn handle_receive_error(&mut self, error: &str, now: Nanos) {
        self.0.handle_receive_error(error, now);
    }
    fn handle_timeout(&mut self, now: Nanos) {
        self.0.handle_timeout(now);
    }
    fn handle_supervisor_gone(&mut self, now: Nanos) {
        self.0.handle_supervisor_gone(now);
    }
    fn handle_carried_out(&mut self, now: Nanos) {
        self.0.handle_carried_out(now);
    }
    fn handle_transport_counts(&mut self, counts: &TransportCounts, now: Nanos) {
        self.0.handle_transport_counts(counts, now);
    }
    fn handle_terminate(&mut self, now: Nanos) {
        self.0.handle_terminate(now);
    }
    fn handle_host(&mut self, event: &HostEvent, now: Nanos) {
        self.0.handle_host(event, now);
    }
    fn ends_at_terminate(&self) -> bool {
        self.0.ends_at_terminate()
    }
    fn measures_latency(&self) -> bool {
        self.0.measures_latency()
    }
    fn poll_timeout(&self) -> Option<Nanos> {
        self.0.poll_timeout()
    }
    fn poll_output(&mut self) -> Option<Output> {
        self.0.poll_output()
    }
    fn status(&self) -> Status {
        self.0.status()
    }
    fn summary(&self) -> Vec<String> {
        self.0.summary()
    }
    fn bus_counters(&self) -> Option<can_codec::Counters> {
        self.0.bus_counters()
    }
    fn holds_passive(&self) -> bool {
        self.0.holds_passive()
    }
}
