//! The system's processes: the one list of them, with their names (heartbeat names, node
//! names, the deployment file's `name`s) and binaries.

use core::fmt;

/// Every process's heartbeat period.
pub const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;

/// A process whose newest heartbeat is older than this is stalled: the supervisor's rule, and
/// the dashboard's while it has no fresh status of the supervisor.
pub const STALLED_AFTER_NS: u64 = 500_000_000;

/// The kinds of process of the system, in start order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ProcessKind {
    /// The simulated robot (or, on a real robot, nothing: its drivers are hardware).
    Sim,
    Gateway,
    Planner,
    Observer,
    Controller,
    /// One per muscle.
    MuscleNode,
}

impl ProcessKind {
    pub const ALL: [ProcessKind; 6] = [
        Self::Sim,
        Self::Gateway,
        Self::Planner,
        Self::Observer,
        Self::Controller,
        Self::MuscleNode,
    ];

    /// The binary that runs it.
    #[must_use]
    pub const fn binary(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Gateway => "can-gateway",
            Self::Planner => "planner",
            Self::Observer => "observer",
            Self::Controller => "controller",
            Self::MuscleNode => "muscle-node",
        }
    }

    /// The kind a binary runs.
    #[must_use]
    pub fn of_binary(binary: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.binary() == binary)
    }

    /// Whether there is one per muscle.
    #[must_use]
    pub const fn per_muscle(self) -> bool {
        matches!(self, Self::MuscleNode)
    }
}

/// One process of the system: its kind and, for a per-muscle process, its muscle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ProcessName {
    pub kind: ProcessKind,
    pub muscle: Option<u8>,
}

impl ProcessName {
    #[must_use]
    pub const fn of(kind: ProcessKind) -> Self {
        Self { kind, muscle: None }
    }

    #[must_use]
    pub const fn muscle_node(muscle: u8) -> Self {
        Self {
            kind: ProcessKind::MuscleNode,
            muscle: Some(muscle),
        }
    }

    /// Its two bytes in a message: its kind's place in [`ProcessKind::ALL`] plus one, then
    /// its muscle (`u8::MAX`: none). Never [`NO_PROCESS`].
    #[must_use]
    pub fn code(self) -> u16 {
        let kind = ProcessKind::ALL
            .iter()
            .position(|&k| k == self.kind)
            .map_or(0, |i| i + 1);
        // six kinds: the place fits a byte
        (u16::try_from(kind).unwrap_or(0) << 8) | u16::from(self.muscle.unwrap_or(u8::MAX))
    }

    /// The process of a message's two bytes: none for [`NO_PROCESS`] or bytes that are no
    /// process (a kind that is none, a muscle on a process that has none, or none on a
    /// muscle node).
    #[must_use]
    pub fn from_code(code: u16) -> Option<Self> {
        let [kind, muscle] = code.to_be_bytes();
        let kind = *ProcessKind::ALL.get(usize::from(kind).checked_sub(1)?)?;
        let muscle = (muscle != u8::MAX).then_some(muscle);
        (kind.per_muscle() == muscle.is_some()).then_some(Self { kind, muscle })
    }

    /// The name a heartbeat carries (`muscle-node-3`), parsed.
    #[must_use]
    pub fn parse(name: &str) -> Option<Self> {
        if let Some(i) = name.strip_prefix("muscle-node-") {
            // digits only, no leading zero (one spelling per muscle), without an allocation
            let canonical = !i.is_empty()
                && i.bytes().all(|b| b.is_ascii_digit())
                && (i == "0" || !i.starts_with('0'));
            let muscle: u8 = i.parse().ok().filter(|_| canonical)?;
            return Some(Self::muscle_node(muscle));
        }
        ProcessKind::ALL
            .into_iter()
            .filter(|k| !k.per_muscle())
            .find(|k| k.binary() == name)
            .map(Self::of)
    }
}

impl fmt::Display for ProcessName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.muscle {
            Some(i) => write!(f, "{}-{i}", self.kind.binary()),
            None => f.write_str(self.kind.binary()),
        }
    }
}

/// A message's two bytes for "no process" ([`ProcessName::code`]).
pub const NO_PROCESS: u16 = 0;

/// Every process of the system for a robot of `muscles` muscles, in start order.
pub fn system_processes(muscles: usize) -> impl Iterator<Item = ProcessName> {
    ProcessKind::ALL.into_iter().flat_map(move |k| {
        let n = if k.per_muscle() { muscles } else { 1 };
        (0..n).map(move |i| {
            if k.per_muscle() {
                ProcessName::muscle_node(i as u8)
            } else {
                ProcessName::of(k)
            }
        })
    })
}

/// Nodes of a system that are no process of it: dashboards (`tui-*`) and tools (`tool-*`,
/// fault injection). They attach to a system and leave with it.
pub const VISITOR_PREFIXES: [&str; 2] = ["tui-", "tool-"];

/// Whether a node name is a visitor's (a dashboard's or a tool's).
#[must_use]
pub fn is_visitor(node: &str) -> bool {
    VISITOR_PREFIXES.iter().any(|p| node.starts_with(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_the_list_is_in_start_order() {
        let all: Vec<String> = system_processes(3).map(|p| p.to_string()).collect();
        assert_eq!(
            all,
            [
                "sim",
                "can-gateway",
                "planner",
                "observer",
                "controller",
                "muscle-node-0",
                "muscle-node-1",
                "muscle-node-2"
            ]
        );
        for p in system_processes(11) {
            assert_eq!(ProcessName::parse(&p.to_string()), Some(p));
        }
        assert_eq!(ProcessName::parse("muscle-node-03"), None);
        assert_eq!(ProcessName::parse("muscle-node"), None);
        assert_eq!(ProcessName::parse("tui-12"), None);
        assert!(is_visitor("tool-fault-7") && !is_visitor("planner"));
    }

    #[test]
    fn a_process_crosses_as_two_bytes_and_bytes_that_are_none_decode_to_none() {
        for p in system_processes(usize::from(u8::MAX)) {
            assert_ne!(p.code(), NO_PROCESS);
            assert_eq!(ProcessName::from_code(p.code()), Some(p), "{p}");
        }
        // every other pair of bytes: none, or a process whose code is that pair
        for code in 0..=u16::MAX {
            if let Some(p) = ProcessName::from_code(code) {
                assert_eq!(p.code(), code);
            }
        }
        assert_eq!(ProcessName::from_code(NO_PROCESS), None);
        // a kind that is none, a muscle on the planner, no muscle on a muscle node
        assert_eq!(ProcessName::from_code(0x07ff), None);
        assert_eq!(ProcessName::from_code(0x0303), None);
        assert_eq!(ProcessName::from_code(0x06ff), None);
    }
}
