//! The supervisor's core in the world: its inbox (its children's exits, heartbeats, requests)
//! and its runs, carrying out what it asks (spawns, signals, statuses).

use super::{
    Command, Core, ExitStatus, MS, Message, Nanos, Output, Signal, SupInput, SupervisorCore, What,
    World,
};

impl World<'_> {
    pub(super) fn sup_send(&mut self, at: Nanos, input: SupInput) {
        if self.supervisor.is_none() {
            return;
        }
        self.seq += 1;
        let pos = self
            .sup_inbox
            .iter()
            .rposition(|(t, _, _)| *t <= at)
            .map_or(0, |i| i + 1);
        self.sup_inbox.insert(pos, (at, self.seq, input));
        self.wake_supervisor(at);
    }

    pub(super) fn wake_supervisor(&mut self, t: Nanos) {
        if self.sup_wake_at <= self.now || t < self.sup_wake_at {
            self.sup_wake_at = t;
            self.at(t, What::RunSupervisor);
        }
    }

    /// A run of the supervisor's core: what came, its timer, what it asks carried out.
    pub(super) fn run_supervisor(&mut self) {
        let now = self.now;
        if self.sup_wake_at <= now {
            self.sup_wake_at = Nanos::MAX;
        }
        if self.supervisor.is_none() {
            return;
        }
        if self.sup_hung_until > now {
            let t = self.sup_hung_until;
            self.wake_supervisor(t);
            return;
        }
        while self.sup_inbox.front().is_some_and(|(t, _, _)| *t <= now) {
            let Some((_, _, input)) = self.sup_inbox.pop_front() else {
                break;
            };
            let Some(sup) = self.supervisor.as_mut() else {
                return;
            };
            match input {
                SupInput::Message(m, _) if self.options.ignore_senders => {
                    sup.handle_message(&m, now);
                }
                SupInput::Message(m, sender) => sup.handle_message_from(&m, sender, now),
                SupInput::Exit(i, status) => sup.handle_exit(i, status, now),
                SupInput::Request(r) => {
                    let command = r.command();
                    let answer = sup.handle_request(&r, now);
                    if command == Ok(Command::Resume) && answer.accepted {
                        self.check_resume();
                        for p in &mut self.procs {
                            p.slept_until = None;
                        }
                    }
                }
            }
        }
        let Some(sup) = self.supervisor.as_mut() else {
            return;
        };
        if sup.poll_timeout().is_some_and(|t| t <= now) {
            sup.handle_timeout(now);
        }
        let out_at = now + self.dice.between(5_000, 40_000);
        loop {
            let Some(sup) = self.supervisor.as_mut() else {
                return;
            };
            let Some(o) = sup.poll_output() else { break };
            match o {
                Output::Spawn(i) => {
                    self.next_pid += 1;
                    let pid = self.next_pid;
                    self.procs[i].pid = pid;
                    if let Some(sup) = self.supervisor.as_mut() {
                        sup.handle_spawned(i, pid, 0, now);
                    }
                    let t = out_at + self.dice.between(MS, 10 * MS);
                    self.at(t, What::Start(i));
                }
                Output::Signal(i, Signal::Term) => {
                    self.procs[i].terminating = true;
                    let t = out_at + self.dice.between(50_000, 3 * MS);
                    self.wake(i, t);
                }
                Output::Signal(i, Signal::Kill) => self.end(i, ExitStatus::Signal(9)),
                Output::Publish(m) => {
                    if let Message::SupervisorStatus(s) = &m
                        && let Ok(state) = s.safety_state()
                    {
                        self.outcome.last_state = Some(state);
                        self.last_status = Some(std::sync::Arc::clone(s));
                    }
                    self.publish(None, out_at, m);
                }
                Output::Log(l) => self.note(|| format!("supervisor: {}", l.text)),
                Output::Exit(_) => {
                    self.sup_finished = true;
                    self.note(|| "the supervisor stopped the system".to_owned());
                }
                // the simulated host holds no latch file, no status service and no snapshot
                // file; its requests are answered where they are handed over
                Output::Send(_)
                | Output::StatusPublished
                | Output::Measured(_)
                | Output::Answer(_)
                | Output::Look
                | Output::Ask(_) => {}
            }
        }
        let next = self
            .supervisor
            .as_ref()
            .and_then(SupervisorCore::poll_timeout)
            .unwrap_or(Nanos::MAX)
            .min(self.sup_inbox.front().map_or(Nanos::MAX, |(t, _, _)| *t));
        if next < Nanos::MAX {
            self.wake_supervisor(next.max(now + 1));
        }
    }
}
