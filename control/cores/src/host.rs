//! What a process's host tells its core beyond its ports and its bus ([`HostEvent`]): the
//! processes it started (the supervisor's children), the operator's requests and signal, and
//! what it found when it looked at what it holds for the system (the cycle latch, the status
//! service's publishers). The driver hands each event to the core (`Core::handle_host`) and
//! journals it (`journal::Journal::host`), as it does a message.

use core::fmt;

use shared_types::ControlRequest;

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

/// An event of a process's host, handed to its core.
#[derive(Debug, Clone, PartialEq)]
pub enum HostEvent {
    /// Process `index` was started as `pid`; `cleaned`: the dead nodes whose resources were
    /// removed first (a restart).
    Spawned {
        index: usize,
        pid: u32,
        cleaned: Vec<String>,
    },
    /// Process `index` could not be started: why.
    SpawnFailed { index: usize, error: String },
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
    /// The processes that hold a publisher on the status service (`own`: this process).
    StatusPublishers { publishers: Vec<Sender>, own: u32 },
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
            Self::StatusPublishers { .. } => 6,
        }
    }
}

impl HostEvent {
    /// The event a journal's host entry holds whole (`journal::Journal::host`): `None` for
    /// one it holds only in part (a restart that cleaned names, a failed spawn's words, the
    /// status service's publishers after their count).
    #[must_use]
    pub fn from_journal(code: u8, key: u64, sender: Sender) -> Option<Self> {
        let index = usize::try_from(key & 0xffff).ok()?;
        let high = u32::try_from(key >> 32).ok()?;
        Some(match code {
            0 if high == 0 => Self::Spawned {
                index,
                pid: match sender {
                    Sender::Pid(p) => p,
                    Sender::Unknown => return None,
                },
                cleaned: Vec::new(),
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
                from: match sender {
                    Sender::Pid(p) => p,
                    Sender::Unknown => 0,
                },
            },
            5 => Self::Latch {
                still_there: key != 0,
            },
            6 if high == 0 => Self::StatusPublishers {
                publishers: Vec::new(),
                own: u32::try_from(key & 0xffff_ffff).ok()?,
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
    fn host_events_held_whole_come_back_from_the_journal_and_the_rest_do_not() {
        let whole = [
            HostEvent::Spawned {
                index: 3,
                pid: 77,
                cleaned: Vec::new(),
            },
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
            HostEvent::Latch { still_there: false },
            HostEvent::StatusPublishers {
                publishers: Vec::new(),
                own: 5,
            },
        ];
        for e in &whole {
            let steps = journaled(e);
            let [
                Step::Host {
                    code,
                    key,
                    sender,
                    time_ns: 42,
                },
            ] = steps[..]
            else {
                panic!("{e:?}: {steps:?}");
            };
            assert_eq!(HostEvent::from_journal(code, key, sender).as_ref(), Some(e));
        }
        let partial = [
            HostEvent::Spawned {
                index: 3,
                pid: 77,
                cleaned: vec!["muscle-node-2".into()],
            },
            HostEvent::SpawnFailed {
                index: 1,
                error: "no such file".into(),
            },
        ];
        for e in &partial {
            let steps = journaled(e);
            let [
                Step::Host {
                    code, key, sender, ..
                },
            ] = steps[..]
            else {
                panic!("{e:?}: {steps:?}");
            };
            assert_eq!(HostEvent::from_journal(code, key, sender), None, "{e:?}");
        }
        let two = HostEvent::StatusPublishers {
            publishers: vec![Sender::Pid(5), Sender::Pid(6)],
            own: 5,
        };
        assert_eq!(journaled(&two).len(), 3, "the count, then one entry each");
    }
}
