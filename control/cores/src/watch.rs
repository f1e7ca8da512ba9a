//! Whether the supervisor is still there. Every process it started watches it two ways: its
//! death is seen at once (the shell sees the process re-parented, and tells its core with
//! [`crate::Core::handle_supervisor_gone`]); a supervisor that lives but no longer works (hung,
//! stopped, starved) is seen by its status (published every 20 ms) growing older than the
//! deployment's `supervisor_timeout_ms`. Either way the muscle nodes go to their pretension at
//! once and raise [`shared_types::Alarm::SupervisorLost`]; after [`HOLD_NS`] every process
//! ends, the gateway [`GATEWAY_LAST_NS`] after the nodes and the simulated robot
//! [`SIM_LAST_NS`] after the gateway, so that the drivers' watchdogs cut the voltages after
//! the muscles were held.

use shared_types::{Message, ProcessKind, ProcessName, SupervisorStatus};

use crate::{Exit, Level, MS, Nanos, Outbox, Output, Sender};

/// The status timeout a deployment gets when it states none: a dozen statuses missed (its
/// status comes every 20 ms). A death is seen at once; this bounds a hung supervisor.
pub const DEFAULT_STATUS_TIMEOUT_NS: Nanos = 250 * MS;

/// The shortest status timeout a deployment may set: three statuses.
pub const MIN_STATUS_TIMEOUT_NS: Nanos = 60 * MS;

/// How long the muscles are held at their pretension after the supervisor was lost, before
/// the processes end.
pub const HOLD_NS: Nanos = 500 * MS;

/// The gateway ends this much after the muscle nodes (it keeps the cycle while they hold).
pub const GATEWAY_LAST_NS: Nanos = 200 * MS;

/// The simulated robot (it stands for hardware with no supervisor of its own) ends this much
/// after the gateway: long enough for its drivers' watchdogs to cut and be seen doing so.
pub const SIM_LAST_NS: Nanos = 100 * MS;

/// How a process started by a supervisor watches it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Supervision {
    /// A status older than this means the supervisor no longer works.
    pub status_timeout_ns: Nanos,
    /// The supervisor's process: a status is its only if the transport says this process
    /// published it (anyone can write a status's payload).
    pub supervisor_pid: u32,
    /// The system's cycle when the process was started (the supervisor's newest view of the
    /// gateway's): until a status says more, a message of a cycle more than
    /// [`SYSTEM_CYCLE_LEAD`] beyond it is refused.
    pub system_cycle: u64,
}

/// How far beyond the system's cycle (the supervisor's view, a heartbeat period and a status
/// period old at most: a few hundred cycles, more in a fast lockstep run) a message's cycle may
/// be: a minute of cycles. One further is forged or wild, whoever published it.
pub const SYSTEM_CYCLE_LEAD: u64 = 60_000;

impl Supervision {
    /// By the supervisor `supervisor_pid`, with the default status timeout.
    #[must_use]
    pub fn by(supervisor_pid: u32) -> Self {
        Self {
            status_timeout_ns: DEFAULT_STATUS_TIMEOUT_NS,
            supervisor_pid,
            system_cycle: 0,
        }
    }
}

/// How the supervisor was lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lost {
    /// Its process is gone.
    Died,
    /// Its status stopped coming for this long.
    Silent(Nanos),
}

impl core::fmt::Display for Lost {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Died => f.write_str("the supervisor died"),
            Self::Silent(t) => write!(f, "the supervisor is silent (no status for {} ms)", t / MS),
        }
    }
}

/// One process's watch of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorWatch {
    /// Started by a supervisor (else nothing is watched: a process run by hand or a test).
    supervision: Option<Supervision>,
    /// When its status last came (`None`: not yet).
    heard: Option<Nanos>,
    /// When its death was seen.
    died: Option<Nanos>,
    /// The newest status taken (its own time).
    newest: Option<Nanos>,
    /// Statuses refused (not published by the supervisor) and messages refused (not published
    /// by the process the supervisor's status lists as their publisher).
    refused: u64,
    refused_messages: u64,
    /// The pid of each kind of process (`ProcessKind::ALL`'s order; 0: none) as the newest
    /// status taken lists it, and that status's time.
    publishers: [u32; ProcessKind::ALL.len()],
    listed_at: Option<Nanos>,
    /// The system's cycle: at the start, then as the newest status listed says.
    system_cycle: u64,
}

/// Counts a refusal in `count` and says it (`text` of the count) the 1st, 10th, 100th, ...
/// time: rarely, however many come.
fn refuse(count: &mut u64, out: &mut Outbox, text: impl FnOnce(u64) -> String) {
    *count += 1;
    let mut n = *count;
    while n.is_multiple_of(10) {
        n /= 10;
    }
    if n == 1 {
        out.log(Level::Warn, text(*count));
    }
}

fn index(kind: ProcessKind) -> usize {
    ProcessKind::ALL
        .iter()
        .position(|&k| k == kind)
        .unwrap_or(0)
}

impl SupervisorWatch {
    #[must_use]
    pub fn new(supervision: Option<Supervision>) -> Self {
        Self {
            supervision,
            heard: None,
            died: None,
            newest: None,
            refused: 0,
            refused_messages: 0,
            publishers: [0; ProcessKind::ALL.len()],
            listed_at: None,
            system_cycle: supervision.map_or(0, |s| s.system_cycle),
        }
    }

    /// Whether a status that `sender` published is the supervisor's, to be taken: always for
    /// a process no supervisor started (it has none to prove); else only from the supervisor's
    /// process. A refused one is counted, and said the 1st, 10th, 100th, ... time.
    pub fn takes_status_from(&mut self, sender: Sender, out: &mut Outbox) -> bool {
        let Some(s) = self.supervision else {
            return true;
        };
        if sender.is(s.supervisor_pid) {
            return true;
        }
        refuse(&mut self.refused, out, |n| {
            format!(
                "a supervisor status from {sender}, not the supervisor (pid {}): refused ({n} so far)",
                s.supervisor_pid
            )
        });
        false
    }

    /// Whether to take `message` from `sender`: a status as [`Self::takes_status_from`] says
    /// (a status taken lists who publishes what and the system's cycle); a message of a cycle
    /// more than [`SYSTEM_CYCLE_LEAD`] beyond the system's, never; a message of a topic that
    /// one process publishes (`Topic::publisher`) only from the process the newest status
    /// lists as that, once there is one; any other message. Refusals are counted and said as
    /// statuses' are.
    pub fn takes(&mut self, message: &Message, sender: Sender, out: &mut Outbox) -> bool {
        if let Message::SupervisorStatus(s) = message {
            let taken = self.takes_status_from(sender, out);
            if taken {
                self.list(s);
            }
            return taken;
        }
        let topic = message.topic();
        if self.supervision.is_some()
            && let Some(c) = message.cycle()
            && c > self.system_cycle.saturating_add(SYSTEM_CYCLE_LEAD)
        {
            let system = self.system_cycle;
            refuse(&mut self.refused_messages, out, |n| {
                format!(
                    "/{} of cycle {c} from {sender}, beyond the system's cycle {system}: refused ({n} refused so far)",
                    topic.spec().name
                )
            });
            return false;
        }
        let Some(kind) = topic.publisher() else {
            return true;
        };
        let pid = self.publishers[index(kind)];
        if self.supervision.is_none() || pid == 0 || sender.is(pid) {
            return true;
        }
        refuse(&mut self.refused_messages, out, |n| {
            format!(
                "/{} from {sender}, not the {} (pid {pid}): refused ({n} refused so far)",
                topic.spec().name,
                kind.binary()
            )
        });
        false
    }

    /// Who publishes what, as status `s` lists it (one older than the newest listed: nothing).
    fn list(&mut self, s: &SupervisorStatus) {
        if self.listed_at.is_some_and(|t| s.time_ns < t) {
            return;
        }
        self.listed_at = Some(s.time_ns);
        self.system_cycle = self.system_cycle.max(s.cycle);
        self.publishers = [0; ProcessKind::ALL.len()];
        let listed = usize::from(s.process_count).min(s.processes.len());
        for p in &s.processes[..listed] {
            if let Some(name) = ProcessName::parse(p.name())
                && name.kind != ProcessKind::MuscleNode
            {
                self.publishers[index(name.kind)] = p.pid;
            }
        }
    }

    /// Statuses and messages refused so far.
    #[must_use]
    pub fn refused(&self) -> u64 {
        self.refused + self.refused_messages
    }

    #[must_use]
    pub fn supervised(&self) -> bool {
        self.supervision.is_some()
    }

    /// Its status came.
    pub fn heard(&mut self, now: Nanos) {
        self.heard = Some(self.heard.map_or(now, |h| h.max(now)));
    }

    /// A status of its (of its own time `status_ns`) came at `now`: heard, and whether it is
    /// news. One older than a status taken before (overtaken on the way: the older after the
    /// newer) changes nothing: taken, it would undo the newer's state (a safe stop read as
    /// resumed by the running status sent just before it).
    pub fn take(&mut self, status_ns: Nanos, now: Nanos) -> bool {
        // the status's own time: statuses queued before a stall are old news after it
        self.heard(status_ns.min(now));
        if self.newest.is_some_and(|n| status_ns < n) {
            return false;
        }
        self.newest = Some(status_ns);
        true
    }

    /// Its process was seen gone.
    pub fn died(&mut self, now: Nanos) {
        if self.supervised() {
            self.died = Some(self.died.map_or(now, |d| d.min(now)));
        }
    }

    /// Whether it has been heard at all.
    #[must_use]
    pub fn ever_heard(&self) -> bool {
        self.heard.is_some()
    }

    /// When it counts as gone, if nothing changes (a timer for the core): its death, or its
    /// last status plus the timeout (never, while nothing was heard and nothing died).
    #[must_use]
    pub fn deadline(&self) -> Option<Nanos> {
        let s = self.supervision?;
        let silent = self.heard.map(|t| t + s.status_timeout_ns);
        match (self.died, silent) {
            (Some(d), Some(q)) => Some(d.min(q)),
            (d, q) => d.or(q),
        }
    }

    /// Since when the supervisor is gone, if it is.
    #[must_use]
    pub fn lost_since(&self, now: Nanos) -> Option<Nanos> {
        self.deadline().filter(|&t| now >= t)
    }

    /// How it was lost, if it is.
    #[must_use]
    pub fn lost(&self, now: Nanos) -> Option<Lost> {
        let at = self.lost_since(now)?;
        Some(if self.died == Some(at) {
            Lost::Died
        } else {
            Lost::Silent(self.supervision.map_or(0, |s| s.status_timeout_ns))
        })
    }

    /// When a process ends that waits `after` beyond the loss, if the supervisor stays gone.
    #[must_use]
    pub fn end_at(&self, after: Nanos) -> Option<Nanos> {
        self.deadline().map(|t| t + after)
    }
}

/// The end of a process of the high level when the supervisor is gone (the muscle nodes hold
/// the arm on their own).
pub(crate) fn supervisor_gone(name: &str, lost: Option<Lost>) -> Output {
    Output::Exit(Exit::Failed(format!(
        "{name}: {}",
        lost.unwrap_or(Lost::Died)
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SUPERVISED: Option<Supervision> = Some(Supervision {
        status_timeout_ns: 80 * MS,
        supervisor_pid: 7,
        system_cycle: 0,
    });

    #[test]
    fn only_the_supervisors_statuses_are_taken_and_the_others_are_said_sparingly() {
        let mut w = SupervisorWatch::new(SUPERVISED);
        let mut out = Outbox::with_capacity(4);
        assert!(w.takes_status_from(Sender::Pid(7), &mut out));
        assert!(out.is_empty());
        for _ in 0..120 {
            assert!(!w.takes_status_from(Sender::Pid(8), &mut out));
        }
        assert!(!w.takes_status_from(Sender::Unknown, &mut out));
        assert_eq!(w.refused(), 121);
        let said: Vec<_> = std::iter::from_fn(|| out.pop())
            .map(|o| match o {
                Output::Log(l) => l.text,
                o => panic!("{o:?}"),
            })
            .collect();
        assert_eq!(said.len(), 3, "the 1st, 10th, 100th: {said:?}");
        assert!(
            said[0].starts_with("a supervisor status from pid 8, not the supervisor (pid 7)"),
            "{}",
            said[0]
        );
        // a process no supervisor started takes any
        let mut free = SupervisorWatch::new(None);
        assert!(free.takes_status_from(Sender::Pid(8), &mut out));
    }

    fn status_listing(time_ns: Nanos, listed: &[(&str, u32)]) -> Message {
        let mut s = SupervisorStatus {
            cycle: 0,
            time_ns,
            safety_state: 0,
            reason: [0; 96],
            controller: 0,
            events: 0,
            process_count: 0,
            processes: [shared_types::ProcessStatus::default(); shared_types::MAX_PROCESSES],
        };
        for (i, (name, pid)) in listed.iter().enumerate() {
            s.processes[i].name = shared_types::Heartbeat::name_field(name);
            s.processes[i].pid = *pid;
        }
        s.process_count = listed.len() as u8;
        Message::SupervisorStatus(std::sync::Arc::new(s))
    }

    #[test]
    fn a_stream_is_taken_only_from_the_process_the_status_lists_as_its_publisher() {
        let mut w = SupervisorWatch::new(SUPERVISED);
        let mut out = Outbox::with_capacity(4);
        let sensors = Message::MuscleSensors(std::sync::Arc::new(shared_types::MuscleSensors {
            cycle: 1,
            muscle_count: 0,
            has_elbow: false,
            elbow_rad: 0.0,
            muscles: [shared_types::MuscleSensor::default(); shared_types::MAX_MUSCLES],
        }));
        // before any status: nobody is listed yet
        assert!(w.takes(&sensors, Sender::Pid(99), &mut out));
        let listing = status_listing(10 * MS, &[("can-gateway", 40), ("planner", 41)]);
        assert!(
            !w.takes(&listing, Sender::Pid(99), &mut out),
            "not the supervisor's"
        );
        assert!(
            w.takes(&sensors, Sender::Pid(99), &mut out),
            "so nothing is listed"
        );
        assert!(w.takes(&listing, Sender::Pid(7), &mut out));
        assert!(w.takes(&sensors, Sender::Pid(40), &mut out));
        assert!(!w.takes(&sensors, Sender::Pid(99), &mut out));
        assert!(!w.takes(&sensors, Sender::Unknown, &mut out));
        let reference = Message::Reference(shared_types::Reference::default());
        assert!(w.takes(&reference, Sender::Pid(41), &mut out));
        assert!(!w.takes(&reference, Sender::Pid(40), &mut out));
        // a topic of many publishers, or of none listed, is not checked here
        let command = Message::MuscleCommand(shared_types::MuscleCommand::default());
        assert!(w.takes(&command, Sender::Pid(99), &mut out));
        let estimate = Message::JointState(shared_types::JointState::default());
        assert!(
            w.takes(&estimate, Sender::Pid(99), &mut out),
            "no observer listed"
        );
        // a restarted gateway: taken once a status lists its new pid; an older status lists
        // nothing
        assert!(!w.takes(&sensors, Sender::Pid(50), &mut out));
        let restarted = status_listing(30 * MS, &[("can-gateway", 50)]);
        assert!(w.takes(&restarted, Sender::Pid(7), &mut out));
        assert!(w.takes(
            &status_listing(20 * MS, &[("can-gateway", 40)]),
            Sender::Pid(7),
            &mut out
        ));
        assert!(w.takes(&sensors, Sender::Pid(50), &mut out));
        assert!(!w.takes(&sensors, Sender::Pid(40), &mut out));
        let said: Vec<_> = std::iter::from_fn(|| out.pop())
            .filter_map(|o| match o {
                Output::Log(l) => Some(l.text),
                _ => None,
            })
            .collect();
        assert!(
            said.iter().any(|t| t
                .starts_with("/muscle_sensors from pid 99, not the can-gateway (pid 40): refused")),
            "{said:?}"
        );
        // a process no supervisor started takes any
        let mut free = SupervisorWatch::new(None);
        assert!(free.takes(&listing, Sender::Pid(7), &mut out));
        assert!(free.takes(&sensors, Sender::Pid(99), &mut out));
    }

    fn sensors_of(cycle: u64) -> Message {
        Message::MuscleSensors(std::sync::Arc::new(shared_types::MuscleSensors {
            cycle,
            muscle_count: 0,
            has_elbow: false,
            elbow_rad: 0.0,
            muscles: [shared_types::MuscleSensor::default(); shared_types::MAX_MUSCLES],
        }))
    }

    #[test]
    fn a_message_far_beyond_the_systems_cycle_is_refused_from_anyone_from_the_start() {
        // started at the system's cycle 5000, before any status
        let mut w = SupervisorWatch::new(Some(Supervision {
            system_cycle: 5_000,
            ..SUPERVISED.unwrap()
        }));
        let mut out = Outbox::with_capacity(4);
        assert!(w.takes(&sensors_of(5_001), Sender::Pid(40), &mut out));
        assert!(w.takes(
            &sensors_of(5_000 + SYSTEM_CYCLE_LEAD),
            Sender::Pid(40),
            &mut out
        ));
        assert!(
            !w.takes(
                &sensors_of(5_001 + SYSTEM_CYCLE_LEAD),
                Sender::Pid(40),
                &mut out
            ),
            "beyond the lead, though nobody is listed yet"
        );
        assert!(!w.takes(&sensors_of(5_000 + (1 << 31)), Sender::Pid(40), &mut out));
        let command = Message::MuscleCommand(shared_types::MuscleCommand {
            cycle: u64::MAX,
            ..shared_types::MuscleCommand::default()
        });
        assert!(
            !w.takes(&command, Sender::Pid(40), &mut out),
            "any cycled topic"
        );
        assert_eq!(w.refused(), 3);
        assert!(matches!(out.pop(), Some(Output::Log(l))
            if l.text.starts_with("/muscle_sensors of cycle 65001 from pid 40, beyond the system's cycle 5000: refused")));
        // a status moves the system's cycle on (an older one does not take it back)
        let mut listing = status_listing(10 * MS, &[("can-gateway", 40)]);
        if let Message::SupervisorStatus(s) = &mut listing {
            std::sync::Arc::make_mut(s).cycle = 100_000;
        }
        assert!(w.takes(&listing, Sender::Pid(7), &mut out));
        assert!(w.takes(&sensors_of(150_000), Sender::Pid(40), &mut out));
        assert!(w.takes(
            &status_listing(20 * MS, &[("can-gateway", 40)]),
            Sender::Pid(7),
            &mut out
        ));
        assert!(w.takes(&sensors_of(150_001), Sender::Pid(40), &mut out));
        // a process no supervisor started has no system's cycle to judge by
        let mut free = SupervisorWatch::new(None);
        assert!(free.takes(&sensors_of(1 << 40), Sender::Pid(99), &mut out));
    }

    #[test]
    fn a_supervisor_is_lost_when_its_status_stops_and_only_if_there_was_one() {
        let mut w = SupervisorWatch::new(SUPERVISED);
        assert_eq!(
            w.lost_since(10_000 * MS),
            None,
            "never heard: nothing to lose"
        );
        w.heard(100 * MS);
        assert_eq!(w.lost_since(179 * MS), None);
        assert_eq!(w.lost_since(180 * MS), Some(180 * MS));
        assert_eq!(w.lost(180 * MS), Some(Lost::Silent(80 * MS)));
        w.heard(200 * MS);
        assert_eq!(w.lost_since(250 * MS), None);
        assert_eq!(w.end_at(HOLD_NS), Some(780 * MS));
        w.heard(150 * MS);
        assert_eq!(
            w.deadline(),
            Some(280 * MS),
            "an older status does not move it back"
        );
        let mut free = SupervisorWatch::new(None);
        free.heard(0);
        free.died(5);
        assert_eq!(
            free.lost_since(10_000 * MS),
            None,
            "not started by a supervisor"
        );
    }

    #[test]
    fn a_death_is_a_loss_at_once_heard_or_not() {
        let mut w = SupervisorWatch::new(SUPERVISED);
        w.died(30 * MS);
        assert_eq!(w.lost_since(29 * MS), None);
        assert_eq!(w.lost(30 * MS), Some(Lost::Died));
        let mut w = SupervisorWatch::new(SUPERVISED);
        w.heard(100 * MS);
        w.died(120 * MS);
        assert_eq!(w.lost_since(120 * MS), Some(120 * MS));
        assert_eq!(w.end_at(HOLD_NS), Some(620 * MS));
        w.heard(130 * MS);
        assert_eq!(
            w.lost(140 * MS),
            Some(Lost::Died),
            "a status after the death changes nothing"
        );
        // silent first, the death seen later: lost since the silence
        let mut w = SupervisorWatch::new(SUPERVISED);
        w.heard(0);
        w.died(200 * MS);
        assert_eq!(w.lost(200 * MS), Some(Lost::Silent(80 * MS)));
        assert_eq!(w.lost_since(200 * MS), Some(80 * MS));
    }
}
