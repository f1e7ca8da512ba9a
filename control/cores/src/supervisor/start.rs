//! What the supervisor decides before it starts its system: whether the deployment's robot can
//! follow its trajectory ([`judge_feasibility`]), and what to make of the live processes it
//! finds under its prefix ([`StartCore`]): none, a running system (refused), or the remains of
//! a run whose supervisor died, which end on their own (`crate::watch`): it says what it
//! found, waits for them, kills those that do not end in time, and counts again. Pure: the
//! shell looks in `/proc` and iceoryx2's records, kills and sleeps; times are arguments.

use std::collections::VecDeque;

use crate::{Level, Log, Nanos};

/// How long the processes of a run whose supervisor died take to end on their own: their
/// hold, the gateway and the simulated robot after it (`crate::watch`), with time to spare.
pub const ORPHANS_END_WITHIN_NS: Nanos = 3_000_000_000;
/// How often the shell looks whether the remains have ended.
pub const LOOK_EVERY_NS: Nanos = 20_000_000;
/// After the kill, the time the kernel takes to reap them before the census is taken again.
pub const REAPED_WITHIN_NS: Nanos = 100_000_000;

/// Whether a run may start on its trajectory's feasibility (`summary` says the check's
/// figures): a feasible one starts and says so, an infeasible one starts only when allowed
/// (said as a warning) and is refused otherwise (bad input, the flag that allows it named).
///
/// # Errors
/// The refusal's words when the trajectory is infeasible and that is not allowed.
pub fn judge_feasibility(summary: String, feasible: bool, allowed: bool) -> Result<Log, String> {
    match (feasible, allowed) {
        (true, _) => Ok(Log {
            level: Level::Info,
            text: summary,
        }),
        (false, true) => Ok(Log {
            level: Level::Warn,
            text: format!("{summary}; run anyway (--allow-infeasible)"),
        }),
        (false, false) => Err(format!("{summary} (--allow-infeasible runs it anyway)")),
    }
}

/// What the shell found of a live node of the census.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Found {
    /// A remain of a run whose supervisor (this pid) is gone.
    Orphan { supervisor_pid: u32 },
    /// In its exit (its environment already gone, not yet a zombie) or gone since the count.
    Ending,
    /// A live process of a running system (or one whose pid is not known).
    Live,
}

/// One live node of the census.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Member {
    pub name: String,
    pub pid: Option<u32>,
    pub found: Found,
}

/// The census of a prefix: its live nodes, and the dead ones whose resources were removed or
/// could not be.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Census {
    pub alive: Vec<Member>,
    pub removed: Vec<String>,
    pub failed: Vec<String>,
    /// Services a dead run's creators left unfinished (every open of one would fail), removed.
    pub removed_services: Vec<String>,
}

/// What the start asks of its shell.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StartOutput {
    Log(Log),
    /// Which of these pids are still there: remains of the dead run, or still in their exit
    /// (answer with [`StartCore::handle_left`]).
    Look(Vec<u32>),
    /// SIGKILL to this pid.
    Kill(u32),
    /// Take the census again (answer with [`StartCore::handle_census`]).
    Recount,
    /// Nothing of another run is alive: the system may start.
    Ready,
    /// A system of this prefix is running: the start is refused with these words.
    Refused(String),
}

/// A process the start waits for.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Remain {
    name: String,
    pid: u32,
    /// A remain of the dead run (killed beyond the bound); a process in its exit is not.
    killable: bool,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Phase {
    /// Before the first census.
    Counting,
    /// Waiting since `since` for the remains to end; the next look at `look_at` (none: asked,
    /// the answer awaited).
    Waiting {
        since: Nanos,
        look_at: Option<Nanos>,
    },
    /// Killed the stuck ones; the census again at `at`.
    Reaping {
        at: Nanos,
    },
    /// Asked for the census again.
    Recounting,
    Done,
}

/// The census of a start, the visitors (dashboards and tools attach to a system and leave
/// with it) aside.
#[derive(Debug)]
pub struct StartCore {
    prefix: String,
    orphans_end_within_ns: Nanos,
    phase: Phase,
    /// What it waits for: the remains of the dead run, and processes in their exit.
    remains: Vec<Remain>,
    /// The first census's clean-up (its live nodes aside), said with the last one's.
    first_clean_up: Census,
    out: VecDeque<StartOutput>,
}

impl StartCore {
    /// The start of the system of `prefix`: take the census first.
    #[must_use]
    pub fn new(prefix: &str) -> Self {
        Self::with_bound(prefix, ORPHANS_END_WITHIN_NS)
    }

    /// The same with another bound for the remains to end on their own (for the simulation's
    /// test that a broken bound is caught).
    #[must_use]
    pub fn with_bound(prefix: &str, orphans_end_within_ns: Nanos) -> Self {
        Self {
            prefix: prefix.to_owned(),
            orphans_end_within_ns,
            phase: Phase::Counting,
            remains: Vec::new(),
            first_clean_up: Census::default(),
            out: VecDeque::from([StartOutput::Recount]),
        }
    }

    /// A census, taken when asked ([`StartOutput::Recount`]).
    pub fn handle_census(&mut self, mut census: Census, now: Nanos) {
        census
            .alive
            .retain(|m| !shared_types::processes::is_visitor(&m.name));
        match self.phase {
            Phase::Counting => {
                self.remains = census
                    .alive
                    .iter()
                    .filter_map(|m| match (m.pid, &m.found) {
                        (Some(pid), Found::Orphan { .. }) => Some(Remain {
                            name: m.name.clone(),
                            pid,
                            killable: true,
                        }),
                        (Some(pid), Found::Ending) => Some(Remain {
                            name: m.name.clone(),
                            pid,
                            killable: false,
                        }),
                        _ => None,
                    })
                    .collect();
                let others_live = census.alive.iter().any(|m| m.found == Found::Live);
                if self.remains.is_empty() || others_live {
                    self.conclude(&census);
                    return;
                }
                let mut supervisors: Vec<String> = census
                    .alive
                    .iter()
                    .filter_map(|m| match m.found {
                        Found::Orphan { supervisor_pid } => Some(supervisor_pid.to_string()),
                        _ => None,
                    })
                    .collect();
                supervisors.sort();
                supervisors.dedup();
                let names = |killable: bool| -> Vec<&str> {
                    self.remains
                        .iter()
                        .filter(|r| r.killable == killable)
                        .map(|r| r.name.as_str())
                        .collect()
                };
                let (orphans, ending) = (names(true), names(false));
                let mut said = Vec::new();
                if !orphans.is_empty() {
                    said.push(format!(
                        "{} processes of a run whose supervisor (pid {}) died are still ending ({}): waiting for them",
                        orphans.len(),
                        supervisors.join(", "),
                        orphans.join(", ")
                    ));
                }
                if !ending.is_empty() {
                    said.push(format!(
                        "{} processes are in their exit ({}): waiting for them",
                        ending.len(),
                        ending.join(", ")
                    ));
                }
                for text in said {
                    self.say(Level::Warn, text);
                }
                self.first_clean_up = Census {
                    alive: Vec::new(),
                    ..census
                };
                self.phase = Phase::Waiting {
                    since: now,
                    look_at: Some(now),
                };
            }
            Phase::Recounting => {
                let first = std::mem::take(&mut self.first_clean_up);
                census.removed.extend(first.removed);
                census.failed.extend(first.failed);
                census.removed_services.extend(first.removed_services);
                self.conclude(&census);
            }
            // a census not asked for changes nothing
            _ => {}
        }
    }

    /// Which of the remains asked about ([`StartOutput::Look`]) are still remains.
    pub fn handle_left(&mut self, left: &[u32], now: Nanos) {
        let Phase::Waiting { since, .. } = self.phase else {
            return;
        };
        self.remains.retain(|r| left.contains(&r.pid));
        if self.remains.is_empty() {
            self.say(
                Level::Info,
                format!(
                    "they ended on their own within {} ms",
                    now.saturating_sub(since) / 1_000_000
                ),
            );
            self.recount();
        } else if now.saturating_sub(since) >= self.orphans_end_within_ns {
            let names: Vec<&str> = self.remains.iter().map(|r| r.name.as_str()).collect();
            let within_s = self.orphans_end_within_ns as f64 / 1e9;
            let killed: Vec<u32> = self
                .remains
                .iter()
                .filter(|r| r.killable)
                .map(|r| r.pid)
                .collect();
            self.say(
                Level::Warn,
                if killed.is_empty() {
                    format!(
                        "{} of them did not end within {within_s} s ({})",
                        names.len(),
                        names.join(", ")
                    )
                } else {
                    format!(
                        "{} of them did not end within {within_s} s: killed ({})",
                        names.len(),
                        names.join(", ")
                    )
                },
            );
            // a process in its exit is its own run's to end: never killed by this one
            self.remains.clear();
            for pid in killed {
                self.out.push_back(StartOutput::Kill(pid));
            }
            self.phase = Phase::Reaping {
                at: now + REAPED_WITHIN_NS,
            };
        } else {
            self.phase = Phase::Waiting {
                since,
                look_at: Some(now + LOOK_EVERY_NS),
            };
        }
    }

    /// The time has come ([`Self::poll_timeout`]).
    pub fn handle_timeout(&mut self, now: Nanos) {
        match self.phase {
            Phase::Waiting {
                look_at: Some(at),
                since,
            } if now >= at => {
                self.out.push_back(StartOutput::Look(
                    self.remains.iter().map(|r| r.pid).collect(),
                ));
                // asked; the answer sets the next look
                self.phase = Phase::Waiting {
                    since,
                    look_at: None,
                };
            }
            Phase::Reaping { at } if now >= at => self.recount(),
            _ => {}
        }
    }

    #[must_use]
    pub fn poll_timeout(&self) -> Option<Nanos> {
        match self.phase {
            Phase::Waiting { look_at, .. } => look_at,
            Phase::Reaping { at } => Some(at),
            _ => None,
        }
    }

    pub fn poll_output(&mut self) -> Option<StartOutput> {
        self.out.pop_front()
    }

    /// Whether it has decided ([`StartOutput::Ready`] or [`StartOutput::Refused`]).
    #[must_use]
    pub fn is_done(&self) -> bool {
        self.phase == Phase::Done
    }

    fn recount(&mut self) {
        self.phase = Phase::Recounting;
        self.out.push_back(StartOutput::Recount);
    }

    fn say(&mut self, level: Level, text: String) {
        self.out.push_back(StartOutput::Log(Log { level, text }));
    }

    fn conclude(&mut self, census: &Census) {
        self.phase = Phase::Done;
        if !census.alive.is_empty() {
            let names: Vec<&str> = census.alive.iter().map(|m| m.name.as_str()).collect();
            let prefix = &self.prefix;
            self.out.push_back(StartOutput::Refused(format!(
                "a system with prefix `{prefix}` is running (nodes {}): stop it or use another --prefix",
                names.join(", ")
            )));
            return;
        }
        if !census.removed.is_empty() {
            self.say(
                Level::Info,
                format!(
                    "removed the stale resources of {} dead processes of an earlier run ({})",
                    census.removed.len(),
                    census.removed.join(", ")
                ),
            );
        }
        if !census.removed_services.is_empty() {
            self.say(
                Level::Info,
                format!(
                    "removed {} services a dead run left unfinished ({})",
                    census.removed_services.len(),
                    census.removed_services.join(", ")
                ),
            );
        }
        for f in &census.failed {
            self.say(Level::Warn, format!("warning: could not clean up {f}"));
        }
        self.out.push_back(StartOutput::Ready);
    }
}

#[cfg(test)]
#[path = "start_tests.rs"]
mod tests;
