//! When a process sends its heartbeat: every period, and at once when its alarm changes (so
//! that the supervisor hears of an alarm within a cycle, not a heartbeat period).

use shared_types::{Alarm, Heartbeat};

use crate::{Nanos, Status};

/// A process's heartbeat schedule and its heartbeat's core figures (the shell adds its wall
/// clock's: latency, jitter, CPU time).
#[derive(Debug, Clone)]
pub struct Heartbeats {
    beat: Heartbeat,
    period_ns: Nanos,
    last_ns: Option<Nanos>,
    alarm: Alarm,
    /// Heartbeats made so far.
    sent: u64,
}

impl Heartbeats {
    /// The heartbeats of process `name` (`pid`), every `period_ns`.
    #[must_use]
    pub fn new(name: &str, pid: u32, period_ns: Nanos) -> Self {
        Self {
            beat: Heartbeat::new(name, pid),
            period_ns: period_ns.max(1),
            last_ns: None,
            alarm: Alarm::None,
            sent: 0,
        }
    }

    /// When the next one is due (now, before the first).
    #[must_use]
    pub fn next_due(&self) -> Nanos {
        self.last_ns.map_or(0, |t| t.saturating_add(self.period_ns))
    }

    /// The heartbeat to send now, if one is due: a period has passed or the alarm changed.
    pub fn poll(&mut self, status: &Status, now: Nanos) -> Option<&Heartbeat> {
        let due = now >= self.next_due() || status.alarm != self.alarm;
        due.then(|| self.beat_now(status, now))
    }

    /// The heartbeat with the status of now, whether due or not (the last one before exit).
    pub fn beat_now(&mut self, status: &Status, now: Nanos) -> &Heartbeat {
        self.last_ns = Some(now);
        self.alarm = status.alarm;
        let b = &mut self.beat;
        b.cycle = status.cycle;
        b.cycles_run = status.cycles_run;
        b.late_inputs = status.late_inputs;
        b.rejected_inputs = status.rejected_inputs;
        b.deadline_misses = status.deadline_misses;
        b.alarm = status.alarm.code();
        b.law = status.law;
        // the number of the one before, plus one (the first is 0)
        b.seq = self.sent;
        self.sent += 1;
        &self.beat
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MS;

    #[test]
    fn a_heartbeat_every_period_and_at_once_on_an_alarm() {
        let mut h = Heartbeats::new("observer", 7, 100 * MS);
        let mut s = Status::default();
        assert!(h.poll(&s, 5 * MS).is_some(), "the first at once");
        assert!(h.poll(&s, 50 * MS).is_none());
        s.alarm = Alarm::StaleEstimate;
        let b = h.poll(&s, 60 * MS).copied().unwrap();
        assert_eq!(b.alarm(), Ok(Alarm::StaleEstimate));
        assert_eq!((b.pid, b.name()), (7, "observer"));
        assert!(h.poll(&s, 159 * MS).is_none());
        assert!(h.poll(&s, 160 * MS).is_some());
        assert_eq!(h.next_due(), 260 * MS);
    }
}
