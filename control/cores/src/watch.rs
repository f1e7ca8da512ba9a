//! Whether the supervisor is still there: every process it started watches its status
//! (published every 20 ms). A status older than [`SUPERVISOR_TIMEOUT_NS`] means the
//! supervisor is gone (dead, or stopped): the muscle nodes go to their pretension at once and
//! raise [`shared_types::Alarm::SupervisorLost`]; after [`HOLD_NS`] every process ends, the
//! gateway last, so that the drivers' watchdogs cut the voltages after the muscles were held.

use crate::{Exit, MS, Nanos, Output};

/// A supervisor whose status is older than this is gone (its status comes every 20 ms).
pub const SUPERVISOR_TIMEOUT_NS: Nanos = 80 * MS;

/// How long the muscles are held at their pretension after the supervisor was lost, before
/// the processes end.
pub const HOLD_NS: Nanos = 500 * MS;

/// The gateway ends this much after the muscle nodes (it keeps the cycle while they hold).
pub const GATEWAY_LAST_NS: Nanos = 200 * MS;

/// One process's watch of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorWatch {
    /// Started by a supervisor (else nothing is watched: a process run by hand or a test).
    supervised: bool,
    /// When its status last came (`None`: not yet).
    heard: Option<Nanos>,
}

impl SupervisorWatch {
    #[must_use]
    pub fn new(supervised: bool) -> Self {
        Self {
            supervised,
            heard: None,
        }
    }

    #[must_use]
    pub fn supervised(&self) -> bool {
        self.supervised
    }

    /// Its status came.
    pub fn heard(&mut self, now: Nanos) {
        self.heard = Some(now);
    }

    /// Whether it has been heard at all.
    #[must_use]
    pub fn ever_heard(&self) -> bool {
        self.heard.is_some()
    }

    /// Since when the supervisor is gone, if it is: its last status older than the timeout.
    #[must_use]
    pub fn lost_since(&self, now: Nanos) -> Option<Nanos> {
        let heard = self.heard.filter(|_| self.supervised)?;
        let lost = heard + SUPERVISOR_TIMEOUT_NS;
        (now >= lost).then_some(lost)
    }

    /// When it would count as gone, if no status comes before (a timer for the core).
    #[must_use]
    pub fn deadline(&self) -> Option<Nanos> {
        self.heard
            .filter(|_| self.supervised)
            .map(|t| t + SUPERVISOR_TIMEOUT_NS)
    }

    /// When a process ends that waits `after` beyond the loss, if the supervisor stays gone.
    #[must_use]
    pub fn end_at(&self, after: Nanos) -> Option<Nanos> {
        self.deadline().map(|t| t + after)
    }
}

/// The end of a process of the high level when the supervisor is gone (the muscle nodes hold
/// the arm on their own).
pub(crate) fn supervisor_gone(name: &str) -> Output {
    Output::Exit(Exit::Failed(format!(
        "{name}: the supervisor is gone (no status for {} ms)",
        crate::watch::SUPERVISOR_TIMEOUT_NS / crate::MS
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_supervisor_is_lost_when_its_status_stops_and_only_if_there_was_one() {
        let mut w = SupervisorWatch::new(true);
        assert_eq!(w.lost_since(10_000 * MS), None, "never heard: nothing to lose");
        w.heard(100 * MS);
        assert_eq!(w.lost_since(179 * MS), None);
        assert_eq!(w.lost_since(180 * MS), Some(180 * MS));
        w.heard(200 * MS);
        assert_eq!(w.lost_since(250 * MS), None);
        assert_eq!(w.end_at(HOLD_NS), Some(780 * MS));
        let mut free = SupervisorWatch::new(false);
        free.heard(0);
        assert_eq!(free.lost_since(10_000 * MS), None, "not started by a supervisor");
    }
}
