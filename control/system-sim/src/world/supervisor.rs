//! The supervisor's core in the world: its inbox (its children's exits, heartbeats, requests)
//! and its runs, carrying out what it asks (spawns, signals, statuses).

use cores::driver::Next;

use super::driven::{SupervisorIo, Unchecked};
use super::{Core, Nanos, SupInput, SupervisorCore, What, World};

impl World<'_> {
    pub(super) fn sup_send(&mut self, at: Nanos, input: SupInput) {
        if self.supervisor.is_none() && !self.sup_running {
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

    /// A run of the supervisor's core under the one driver: what came, its timer, what it
    /// asks carried out.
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
        let out_at = now + self.dice.between(5_000, 40_000);
        let (Some(mut sup), Some(mut driver)) = (self.supervisor.take(), self.sup_driver.take())
        else {
            return;
        };
        self.sup_running = true;
        let ignore_senders = self.options.ignore_senders;
        let mut io = SupervisorIo::new(self, out_at);
        let exit = {
            let mut unchecked;
            let core: &mut dyn Core = if ignore_senders {
                unchecked = Unchecked(&mut sup);
                &mut unchecked
            } else {
                &mut sup
            };
            let Ok(exit) = driver.handle_wake(core, &mut io);
            exit.or_else(|| match driver.poll_wait(core, &mut io) {
                Ok(Next::Exit(e)) => Some(e),
                Ok(_) => None,
            })
        };
        self.sup_running = false;
        self.supervisor = Some(sup);
        self.sup_driver = Some(driver);
        if exit.is_some() {
            self.sup_finished = true;
            self.note(|| "the supervisor stopped the system".to_owned());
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
