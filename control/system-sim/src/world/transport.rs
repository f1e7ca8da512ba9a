//! The simulated transport: the shared memory's topics (each subscriber's buffer, its drops,
//! the message faults and the impostor's forgeries) and the CAN wire (its latency and faults).

use super::{
    DELAYED_KEPT, FORGED_AHEAD, Frame, IMPOSTOR_PID, Input, Message, Nanos, ProcessKind,
    ProcessName, Rc, SIM, SUPERVISOR_PID, SafetyState, Sender, SupInput, Topic, TopicFault,
    WireFault, World,
};

impl World<'_> {
    /// `input` for process `p`, available from `at` (a message into its topic's buffer).
    pub(super) fn deliver(&mut self, p: usize, at: Nanos, input: Input) {
        self.seq += 1;
        let seq = self.seq;
        let in_its_turn = self.running.is_some_and(|(r, _)| r == p);
        let proc = &mut self.procs[p];
        if proc.slot.is_none() && !in_its_turn {
            return;
        }
        // the topic's buffer: its oldest sample is lost when it is full
        if let Input::Message(m, _) = &input {
            let topic = m.topic();
            let depth = topic.spec().buffer;
            if proc.held[topic as usize] >= depth
                && let Some(oldest) = proc
                    .inbox
                    .iter()
                    .position(|(_, _, i)| matches!(i, Input::Message(x, _) if x.topic() == topic))
            {
                proc.inbox.remove(oldest);
                proc.held[topic as usize] -= 1;
                self.outcome.overflows += 1;
            }
            proc.held[topic as usize] += 1;
        }
        let pos = proc
            .inbox
            .iter()
            .rposition(|(t, _, _)| *t <= at)
            .map_or(0, |i| i + 1);
        proc.inbox.insert(pos, (at, seq, input));
        self.wake(p, at);
    }

    /// A message published by process `from` (the supervisor: `None`) at `at`.
    pub(super) fn publish(&mut self, from: Option<usize>, at: Nanos, m: Message) {
        let sender = Sender::Pid(from.map_or(SUPERVISOR_PID, |p| self.procs[p].pid));
        self.impersonate(from, at, &m);
        self.publish_from(from, sender, at, m);
    }

    /// What the impostor of a stopped process sends, at each cycle's sensors: for a muscle
    /// node a command of that cycle at the supply voltage, every 100 cycles a heartbeat in its
    /// name with its pid, and every 50 the supervisor's newest status with the other safety
    /// state and itself as the process it covers for (all it can forge: the payload, not the
    /// transport's record).
    pub(super) fn impersonate(&mut self, from: Option<usize>, at: Nanos, m: &Message) {
        let Some((p, until)) = self.impostor else {
            return;
        };
        let Message::MuscleSensors(s) = m else {
            return;
        };
        if at >= until || from.is_none_or(|g| self.procs[g].name.kind != ProcessKind::Gateway) {
            return;
        }
        let name = self.procs[p].name;
        let forged = Sender::Pid(IMPOSTOR_PID);
        if let Some(muscle) = name.muscle {
            let command = shared_types::MuscleCommand {
                cycle: s.cycle,
                muscle,
                voltage_v: self.bp.robot.muscles[usize::from(muscle)]
                    .motor
                    .supply_voltage_v,
            };
            self.outcome.impostor_messages += 1;
            self.publish_from(None, forged, at, Message::MuscleCommand(command));
        }
        if s.cycle % 50 == 25
            && let Some(real) = &self.last_status
        {
            let mut status = **real;
            status.time_ns = at;
            status.safety_state = if real.safety_state() == Ok(SafetyState::Running) {
                SafetyState::SafeStop.code()
            } else {
                SafetyState::Running.code()
            };
            let listed = usize::from(status.process_count).min(status.processes.len());
            for q in &mut status.processes[..listed] {
                if ProcessName::parse(q.name()) == Some(name) {
                    q.pid = IMPOSTOR_PID;
                }
            }
            self.outcome.impostor_messages += 1;
            let m = Message::SupervisorStatus(std::sync::Arc::new(status));
            self.publish_from(None, forged, at, m);
        }
        if s.cycle % 100 == 0 {
            let mut beat = shared_types::Heartbeat::new(&name.to_string(), self.procs[p].pid);
            beat.cycle = s.cycle;
            beat.cycles_run = s.cycle;
            self.outcome.impostor_messages += 1;
            self.publish_from(None, forged, at, Message::Heartbeat(beat));
        }
    }

    /// A message sent by `sender` (its receivers: everyone but process `from`).
    pub(super) fn publish_from(
        &mut self,
        from: Option<usize>,
        sender: Sender,
        at: Nanos,
        m: Message,
    ) {
        let topic = m.topic();
        // what a process publishes of a cycle far ahead, it took from a forged message
        if let (Some(p), Some(c)) = (from, m.cycle())
            && c >= FORGED_AHEAD / 2
        {
            let who = self.procs[p].name;
            self.violation(
                "a message forged with a cycle far ahead is taken by nobody",
                format!("{who} published {topic:?} of cycle {c}"),
            );
        }
        let shared = Rc::new(m);
        let fault = self
            .topic_faults
            .iter()
            .find(|(t, f)| *t == topic && at < f.until)
            .map(|(_, f)| *f);
        for q in 0..self.procs.len() {
            if Some(q) == from {
                continue;
            }
            let subscribed = match &self.procs[q].slot {
                Some(slot) => super::driven::subscribed(slot.view(), topic),
                // in its turn: its subscriptions as they were when it woke
                None => self
                    .running
                    .is_some_and(|(r, subs)| r == q && subs[topic as usize]),
            };
            if !subscribed {
                continue;
            }
            let mut t = at + self.dice.between(2_000, 25_000);
            let mut copies = 1;
            let mut forged = None;
            if let Some(f) = fault
                && self.dice.chance(f.rate)
            {
                match f.fault {
                    TopicFault::Lost => copies = 0,
                    TopicFault::Late(d) => t += d,
                    TopicFault::Doubled => copies = 2,
                    TopicFault::Reordered(d) => t += self.dice.between(0, d),
                    TopicFault::FutureCycle => forged = ahead(&shared),
                }
            }
            if let Some(f) = forged {
                self.outcome.forged_messages += 1;
                self.deliver(q, t, Input::Message(Rc::new(f), sender));
            }
            for _ in 0..copies {
                self.deliver(q, t, Input::Message(Rc::clone(&shared), sender));
            }
        }
        if matches!(topic, Topic::Heartbeat | Topic::AdaptiveWeights) {
            let t = at + self.dice.between(2_000, 25_000);
            self.sup_send(t, SupInput::Message(Rc::clone(&shared), sender));
        }
    }

    /// A frame sent by the gateway (to the robot) or the robot (to the gateway).
    pub(super) fn send_frame(&mut self, from: usize, at: Nanos, frame: Frame) {
        let Some(to) = (if from == SIM {
            self.procs
                .iter()
                .position(|p| p.name.kind == ProcessKind::Gateway)
        } else {
            Some(SIM)
        }) else {
            return;
        };
        if self.wire_history.len() >= 50 {
            self.wire_history.pop_front();
        }
        // a frame's time on the wire at 1 / 5 Mbit/s
        let mut t = at + self.dice.between(15_000, 60_000);
        let fault = self.wire_faults.iter().find(|f| at < f.until).copied();
        let mut genuine = Some(frame);
        // an injected frame (rejected by the receiver) or, a replay of one that never reached
        // it, the original late (taken or not by the receiver's rules for late frames)
        let mut extra: Option<(Frame, usize)> = None;
        if let Some(f) = fault
            && self.dice.chance(f.rate)
        {
            match f.fault {
                WireFault::Corrupted(bits) => {
                    genuine = None;
                    extra = Some((self.corrupt(&frame, bits), usize::MAX));
                }
                WireFault::Dropped => genuine = None,
                WireFault::Delayed(d) => {
                    t += d;
                    if to == SIM {
                        if self.delayed_to_robot.len() >= DELAYED_KEPT {
                            self.delayed_to_robot.pop_front();
                        }
                        self.delayed_to_robot.push_back((at, d));
                    }
                }
                // a replay of a frame of an earlier cycle (a copy of one of this cycle that
                // overtakes the original is the original, as far as anyone can tell; so is
                // a copy of one that was lost on the way)
                WireFault::Replayed => {
                    let current = frame.header().map_or(0, |h| h.0);
                    let older: Vec<usize> = (0..self.wire_history.len())
                        .filter(|&i| {
                            self.wire_history[i]
                                .0
                                .header()
                                .is_some_and(|h| h.0 < current)
                        })
                        .collect();
                    if !older.is_empty() {
                        let i = older[self.dice.between(0, older.len() as Nanos) as usize];
                        extra = Some((self.wire_history[i].0, i));
                    }
                }
                // a counter within the delta before the original is a gap of lost frames to
                // any receiver: the forged ones jump beyond it
                WireFault::WrongCounter => {
                    if let Some((cycle, alive)) = frame.header() {
                        let jump = self
                            .dice
                            .between(u64::from(can_codec::MAX_COUNTER_DELTA) + 1, 256)
                            as u8;
                        extra = frame
                            .forged(cycle, alive.wrapping_add(jump))
                            .map(|f| (f, usize::MAX));
                    }
                }
                WireFault::FutureCycle => {
                    if let Some((cycle, alive)) = frame.header() {
                        let ahead = self
                            .dice
                            .between(u64::from(can_codec::SYNC_WINDOW) + 1, 0xFFFF_FF00)
                            as u32;
                        extra = frame
                            .forged(cycle.wrapping_add(ahead), alive.wrapping_add(1))
                            .map(|f| (f, usize::MAX));
                    }
                }
            }
        }
        self.wire_history
            .push_back((frame, genuine.is_some().then_some(t)));
        if let Some(f) = genuine {
            self.deliver(to, t, Input::Frame(f, false));
        }
        // `of`: the frame in the history it copies (none: forged or corrupted)
        if let Some((f, of)) = extra {
            let t2 = t + self.dice.between(0, 100_000);
            let injected = match self.wire_history.get_mut(of) {
                Some((_, reaches)) if reaches.is_none_or(|r| r > t2) => {
                    *reaches = Some(t2);
                    false
                }
                _ => true,
            };
            if injected {
                self.outcome.frames_injected += 1;
            }
            self.deliver(to, t2, Input::Frame(f, injected));
        }
    }

    /// `bits` bit flips within the frame's length, drawn until its CRC no longer matches (a
    /// corruption the CRC cannot see, one in 65536, is out of what the codec can reject).
    pub(super) fn corrupt(&mut self, frame: &Frame, bits: u8) -> Frame {
        loop {
            let mut f = *frame;
            let n = usize::from(f.len.max(1)) * 8;
            for _ in 0..bits.max(1) {
                let b = self.dice.between(0, n as Nanos) as usize;
                f.data[b / 8] ^= 1 << (b % 8);
            }
            if f != *frame && !f.crc_matches() {
                return f;
            }
        }
    }
}

/// A well-formed copy of `m` whose cycle is far ahead (none for a message without a cycle).
fn ahead(m: &Message) -> Option<Message> {
    const AHEAD: u64 = FORGED_AHEAD;
    Some(match m {
        Message::MuscleSensors(s) => {
            let mut v = **s;
            v.cycle += AHEAD;
            Message::MuscleSensors(std::sync::Arc::new(v))
        }
        Message::MuscleReferences(r) => {
            let mut v = **r;
            v.cycle += AHEAD;
            Message::MuscleReferences(std::sync::Arc::new(v))
        }
        Message::Mocap(x) => Message::Mocap(shared_types::MocapFrame {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::JointState(x) => Message::JointState(shared_types::JointState {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::Reference(x) => Message::Reference(shared_types::Reference {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::MuscleCommand(x) => Message::MuscleCommand(shared_types::MuscleCommand {
            cycle: x.cycle + AHEAD,
            ..*x
        }),
        Message::LengthSample(s) => {
            let mut v = **s;
            v.cycle += AHEAD;
            v.reading_cycle += AHEAD;
            Message::LengthSample(std::sync::Arc::new(v))
        }
        _ => return None,
    })
}
