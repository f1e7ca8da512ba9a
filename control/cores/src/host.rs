//! What a process's host tells its core beyond its ports and its bus ([`HostEvent`]): the
//! processes it started (the supervisor's children), the operator's requests and signal, and
//! what it found when it looked at what it holds for the system (the cycle latch, the status
//! service's publishers), and the tunnel's: the supervisor's answers to what it forwarded,
//! the messages it copied. The driver hands each event to the core (`Core::handle_host`) and
//! journals it (`journal::Journal::host`), as it does a message.

use core::fmt;

use shared_types::{ControlRequest, ControlResponse};

use crate::Sender;

/// How a process ended, as its parent sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitStatus {
    Code(i32),
    Signal(i32),
}

impl ExitStatus {
    #[must_use]
    pub fn success(self) -> bool {
        self == Self::Code(0)
    }
}

impl fmt::Display for ExitStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Code(c) => write!(f, "exit {c}"),
            Self::Signal(s) => {
                let name = match s {
                    1 => "SIGHUP",
                    2 => "SIGINT",
                    3 => "SIGQUIT",
                    4 => "SIGILL",
                    6 => "SIGABRT",
                    7 => "SIGBUS",
                    8 => "SIGFPE",
                    9 => "SIGKILL",
                    11 => "SIGSEGV",
                    13 => "SIGPIPE",
                    15 => "SIGTERM",
                    _ => return write!(f, "signal {s}"),
                };
                f.write_str(name)
            }
        }
    }
}

/// Why a request handed on to the supervisor (`Output::Ask`) got no answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unanswered {
    /// No supervisor serves requests on this system.
    NoSupervisor,
    /// It could not be sent.
    NotSent,
    /// No answer came within `ms`.
    Timeout { ms: u32 },
}

impl fmt::Display for Unanswered {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoSupervisor => f.write_str("no supervisor serves requests on this system"),
            Self::NotSent => f.write_str("the request could not be sent"),
            Self::Timeout { ms } => write!(f, "timed out after {ms} ms"),
        }
    }
}

/// An event of a process's host, handed to its core. Each fits a journal entry whole
/// (`journal::Journal::host`), so that a replay hands the core the very same; but for the
/// tunnel's [`HostEvent::Answered`], whose text no entry holds (the tunnel, a visitor, writes
/// no journal).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostEvent {
    /// Process `index` was started as `pid`; `cleaned`: how many dead nodes' resources were
    /// removed first (a restart; the host says their names).
    Spawned {
        index: usize,
        pid: u32,
        cleaned: u32,
    },
    /// Process `index` could not be started: the system's error number.
    SpawnFailed { index: usize, errno: i32 },
    /// Process `index` exited.
    Exited { index: usize, status: ExitStatus },
    /// A request on the control port, with who sent it; answered by the core's next
    /// `Output::Answer` (requests are answered in the order they came).
    Request {
        request: ControlRequest,
        sender: Sender,
    },
    /// A safe stop asked for by signal, from process `from` (0: the kernel could not say).
    SafeStopSignal { from: u32 },
    /// The cycle latch looked at: still the one made at the start, or not.
    Latch { still_there: bool },
    /// One of the processes that hold a publisher on the status service (`own`: this
    /// process), one event each.
    StatusPublisher { publisher: Sender, own: u32 },
    /// The tunnel: the supervisor's answer to the request it handed on (`Output::Ask`), or
    /// why none came.
    Answered(Result<ControlResponse, Unanswered>),
    /// The tunnel: `count` more messages copied between the system and the link.
    Mirrored { count: u32 },
}

impl HostEvent {
    /// Its code in the journal (`shared_types::JournalEntry::topic` of a host entry).
    #[must_use]
    pub fn code(&self) -> u8 {
        match self {
            Self::Spawned { .. } => 0,
            Self::SpawnFailed { .. } => 1,
            Self::Exited { .. } => 2,
            Self::Request { .. } => 3,
            Self::SafeStopSignal { .. } => 4,
            Self::Latch { .. } => 5,
            Self::StatusPublisher { .. } => 6,
            Self::Answered(_) => 7,
            Self::Mirrored { .. } => 8,
        }
    }

    /// Its journal entry's key and sender (the code is its topic byte).
    #[must_use]
    pub fn to_journal(&self) -> (u64, Sender) {
        let index = |i: usize| u64::try_from(i).unwrap_or(u64::MAX) & 0xffff;
        match *self {
            Self::Spawned {
                index: i,
                pid,
                cleaned,
            } => (index(i) | u64::from(cleaned) << 32, Sender::Pid(pid)),
            Self::SpawnFailed { index: i, errno } => (
                index(i) | u64::from(errno.cast_unsigned()) << 32,
                Sender::Unknown,
            ),
            Self::Exited { index: i, status } => {
                let (tag, value) = match status {
                    ExitStatus::Code(c) => (0, c),
                    ExitStatus::Signal(s) => (1, s),
                };
                (
                    index(i) | tag << 16 | u64::from(value.cast_unsigned()) << 32,
                    Sender::Unknown,
                )
            }
            Self::Request { request, sender } => (
                u64::from(request.command) | u64::from(request.controller) << 8,
                sender,
            ),
            Self::SafeStopSignal { from } => (0, Sender::Pid(from)),
            Self::Latch { still_there } => (u64::from(still_there), Sender::Unknown),
            Self::StatusPublisher { publisher, own } => (u64::from(own), publisher),
            // no entry holds it, and none is read back as one (the tunnel writes no journal)
            Self::Answered(_) => (0, Sender::Unknown),
            Self::Mirrored { count } => (u64::from(count), Sender::Unknown),
        }
    }
}

impl HostEvent {
    /// The event of a journal's host entry ([`Self::to_journal`]); `None` for an entry that
    /// is no host event.
    #[must_use]
    pub fn from_journal(code: u8, key: u64, sender: Sender) -> Option<Self> {
        let index = usize::try_from(key & 0xffff).ok()?;
        let high = u32::try_from(key >> 32).ok()?;
        let pid = match sender {
            Sender::Pid(p) => Some(p),
            Sender::Unknown => None,
        };
        Some(match code {
            0 => Self::Spawned {
                index,
                pid: pid?,
                cleaned: high,
            },
            1 => Self::SpawnFailed {
                index,
                errno: high.cast_signed(),
            },
            2 => Self::Exited {
                index,
                status: match (key >> 16) & 0xffff {
                    0 => ExitStatus::Code(high.cast_signed()),
                    1 => ExitStatus::Signal(high.cast_signed()),
                    _ => return None,
                },
            },
            3 => Self::Request {
                request: ControlRequest {
                    command: (key & 0xff) as u8,
                    controller: ((key >> 8) & 0xff) as u8,
                },
                sender,
            },
            4 => Self::SafeStopSignal {
                from: pid.unwrap_or(0),
            },
            5 => Self::Latch {
                still_there: key != 0,
            },
            6 => Self::StatusPublisher {
                publisher: sender,
                own: u32::try_from(key).ok()?,
            },
            // an answer's text is in no entry: never rebuilt without it
            8 => Self::Mirrored {
                count: u32::try_from(key).ok()?,
            },
            _ => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::{Journal, Step};

    fn journaled(event: &HostEvent) -> Vec<Step> {
        let mut j = Journal::new("supervisor", 1);
        j.host(event, 42);
        j.flush()
            .flat_map(|b| b.used().to_vec())
            .map(|e| Step::try_from(&e).unwrap())
            .collect()
    }

    #[test]
    fn every_host_event_comes_back_whole_from_the_journal() {
        let events = [
            HostEvent::Spawned {
                index: 3,
                pid: 77,
                cleaned: 0,
            },
            HostEvent::Spawned {
                index: 3,
                pid: 78,
                cleaned: 14,
            },
            HostEvent::SpawnFailed { index: 1, errno: 2 },
            HostEvent::Exited {
                index: 10,
                status: ExitStatus::Code(-1),
            },
            HostEvent::Exited {
                index: 2,
                status: ExitStatus::Signal(11),
            },
            HostEvent::Request {
                request: ControlRequest {
                    command: 3,
                    controller: 4,
                },
                sender: Sender::Pid(9),
            },
            HostEvent::SafeStopSignal { from: 123 },
            HostEvent::SafeStopSignal { from: 0 },
            HostEvent::Latch { still_there: false },
            HostEvent::StatusPublisher {
                publisher: Sender::Pid(66),
                own: 5,
            },
            HostEvent::Mirrored { count: 4096 },
        ];
        for e in &events {
            let steps = journaled(e);
            let [Step::Host { event, time_ns: 42 }] = steps[..] else {
                panic!("{e:?}: {steps:?}");
            };
            assert_eq!(event, *e);
        }
        assert_eq!(HostEvent::from_journal(9, 0, Sender::Unknown), None);
        // the tunnel's answers: no entry holds their text, none is rebuilt without it
        let answer = HostEvent::Answered(Err(Unanswered::Timeout { ms: 2000 }));
        let (key, sender) = answer.to_journal();
        assert_eq!(HostEvent::from_journal(answer.code(), key, sender), None);
        assert_eq!(
            HostEvent::from_journal(2, 7 | 5 << 16, Sender::Unknown),
            None,
            "an exit of no kind"
        );
    }
}
