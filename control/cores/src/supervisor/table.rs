//! The process table: what the supervisor knows of every process, from its spawn, its
//! heartbeats and its exit. Pure: times come in as arguments.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};
use shared_types::{Alarm, Heartbeat, ProcessState};

/// A process's condition as the supervisor sees it (its code in the status: [`ProcessState`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcessCondition {
    /// Spawned, no heartbeat yet.
    Starting,
    /// Heartbeats arriving.
    Alive,
    /// No heartbeat for longer than the stall bound.
    Stalled,
    /// Exited; how.
    Exited(String),
    /// Died; restarted after its backoff.
    Restarting(String),
}

impl ProcessCondition {
    /// The state the status says.
    #[must_use]
    pub fn state(&self) -> ProcessState {
        match self {
            Self::Starting => ProcessState::Starting,
            Self::Alive => ProcessState::Alive,
            Self::Stalled => ProcessState::Stalled,
            Self::Exited(how) if how == "exit 0" => ProcessState::Finished,
            Self::Exited(_) => ProcessState::Dead,
            Self::Restarting(_) => ProcessState::Restarting,
        }
    }
}

/// One row.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessRow {
    pub name: String,
    pub pid: u32,
    pub state: ProcessCondition,
    pub restarts: u32,
    pub started_ns: u64,
    #[serde(skip)]
    pub last_beat_ns: Option<u64>,
    /// The newest heartbeat's figures.
    pub cycle: u64,
    pub cycles_run: u64,
    pub deadline_misses: u64,
    pub late_inputs: u64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_p999_us: f64,
    pub latency_max_us: f64,
    pub cpu_time_s: f64,
    pub jitter_p50_us: f64,
    pub jitter_p99_us: f64,
    pub jitter_p999_us: f64,
    pub jitter_max_us: f64,
    pub rejected_inputs: u64,
    /// The newest heartbeat's alarm.
    #[serde(skip, default = "no_alarm")]
    pub alarm: Alarm,
}

fn no_alarm() -> Alarm {
    Alarm::None
}

/// A process not heard from for longer than this (two and a half of its heartbeat periods)
/// blocks a resume, though it is not yet stalled: it may be stopped.
pub const SILENT_FOR_RESUME_NS: u64 = 250_000_000;

/// Every process of the deployment.
#[derive(Debug, Clone)]
pub struct ProcessTable {
    rows: Vec<ProcessRow>,
    stall_after_ns: u64,
}

impl ProcessTable {
    /// A table for `names`; a process is stalled after `stall_after_ns` without a heartbeat.
    #[must_use]
    pub fn new(names: &[String], stall_after_ns: u64) -> Self {
        Self {
            rows: names
                .iter()
                .map(|n| ProcessRow {
                    name: n.clone(),
                    pid: 0,
                    state: ProcessCondition::Starting,
                    restarts: 0,
                    started_ns: 0,
                    last_beat_ns: None,
                    cycle: 0,
                    cycles_run: 0,
                    deadline_misses: 0,
                    late_inputs: 0,
                    latency_p50_us: 0.0,
                    latency_p99_us: 0.0,
                    latency_p999_us: 0.0,
                    latency_max_us: 0.0,
                    cpu_time_s: 0.0,
                    jitter_p50_us: 0.0,
                    jitter_p99_us: 0.0,
                    jitter_p999_us: 0.0,
                    jitter_max_us: 0.0,
                    rejected_inputs: 0,
                    alarm: Alarm::None,
                })
                .collect(),
            stall_after_ns,
        }
    }

    fn row(&mut self, name: &str) -> Option<&mut ProcessRow> {
        self.rows.iter_mut().find(|r| r.name == name)
    }

    /// The pid the supervisor started the process `name` as (0: not yet started); `None`: no
    /// process of the system.
    #[must_use]
    pub fn pid_of(&self, name: &str) -> Option<u32> {
        self.rows.iter().find(|r| r.name == name).map(|r| r.pid)
    }

    /// The process the supervisor started as `pid`, if it is one of the system's.
    #[must_use]
    pub fn name_of_pid(&self, pid: u32) -> Option<&str> {
        self.rows
            .iter()
            .find(|r| r.pid == pid && pid != 0)
            .map(|r| r.name.as_str())
    }

    pub fn on_spawn(&mut self, name: &str, pid: u32, now_ns: u64) {
        if let Some(r) = self.row(name) {
            r.pid = pid;
            r.state = ProcessCondition::Starting;
            r.started_ns = now_ns;
            r.last_beat_ns = None;
        }
    }

    /// A heartbeat; ignored unless it comes from the pid the supervisor started under that
    /// name (a stale process of an earlier run, or a tool, cannot pose as one).
    pub fn on_heartbeat(&mut self, beat: &Heartbeat, now_ns: u64) -> bool {
        let us = |ns: u64| ns as f64 / 1e3;
        let Some(r) = self.row(beat.name()) else {
            return false;
        };
        if r.pid != beat.pid
            || matches!(
                r.state,
                ProcessCondition::Exited(_) | ProcessCondition::Restarting(_)
            )
        {
            return false;
        }
        r.state = ProcessCondition::Alive;
        r.last_beat_ns = Some(now_ns);
        r.cycle = beat.cycle;
        r.cycles_run = beat.cycles_run;
        r.deadline_misses = beat.deadline_misses;
        r.late_inputs = beat.late_inputs;
        r.latency_p50_us = us(beat.latency_p50_ns);
        r.latency_p99_us = us(beat.latency_p99_ns);
        r.latency_p999_us = us(beat.latency_p999_ns);
        r.latency_max_us = us(beat.latency_max_ns);
        r.cpu_time_s = beat.cpu_time_ns as f64 / 1e9;
        r.jitter_p50_us = us(beat.jitter_p50_ns);
        r.jitter_p99_us = us(beat.jitter_p99_ns);
        r.jitter_p999_us = us(beat.jitter_p999_ns);
        r.jitter_max_us = us(beat.jitter_max_ns);
        r.rejected_inputs = beat.rejected_inputs;
        // a code that is no alarm is taken as one: the process is not well
        r.alarm = beat.alarm().unwrap_or(Alarm::InvalidInputs);
        true
    }

    pub fn on_exit(&mut self, name: &str, how: String) {
        if let Some(r) = self.row(name) {
            r.state = ProcessCondition::Exited(how);
        }
    }

    /// The process died and will be restarted.
    pub fn on_restart_scheduled(&mut self, name: &str, how: String) {
        if let Some(r) = self.row(name) {
            r.state = ProcessCondition::Restarting(how);
            r.restarts += 1;
        }
    }

    /// The shared-memory form of the table.
    #[must_use]
    pub fn statuses(
        &self,
        now_ns: u64,
    ) -> (
        [shared_types::ProcessStatus; shared_types::MAX_PROCESSES],
        u8,
    ) {
        let mut out = [shared_types::ProcessStatus::default(); shared_types::MAX_PROCESSES];
        for (o, r) in out.iter_mut().zip(&self.rows) {
            *o = shared_types::ProcessStatus {
                name: shared_types::text_field(&r.name),
                pid: r.pid,
                state: r.state.state().code(),
                restarts: r.restarts,
                heartbeat_age_ms: r.last_beat_ns.map_or(u32::MAX, |t| {
                    u32::try_from(now_ns.saturating_sub(t) / 1_000_000).unwrap_or(u32::MAX)
                }),
            };
        }
        (out, self.rows.len().min(shared_types::MAX_PROCESSES) as u8)
    }

    /// Marks processes without a recent heartbeat as stalled (and recovered ones alive).
    /// Returns the names that became stalled.
    pub fn update(&mut self, now_ns: u64, come_up_within_ns: Option<u64>) -> Vec<String> {
        let stall = self.stall_after_ns;
        let mut stalled = Vec::new();
        for r in &mut self.rows {
            if let Some(t) = Self::stalls_at(r, stall, come_up_within_ns)
                && now_ns >= t
            {
                r.state = ProcessCondition::Stalled;
                stalled.push(r.name.clone());
            }
        }
        stalled
    }

    /// When `r` counts as stalled if nothing comes: alive, its last heartbeat and the stall
    /// time; starting (`come_up_within_ns`: a restart, once the system is up), its start and
    /// that time.
    fn stalls_at(r: &ProcessRow, stall_ns: u64, come_up_within_ns: Option<u64>) -> Option<u64> {
        match (r.state.clone(), r.last_beat_ns, come_up_within_ns) {
            (ProcessCondition::Alive, Some(t), _) => Some(t + stall_ns + 1),
            (ProcessCondition::Starting, None, Some(w)) => Some(r.started_ns + w + 1),
            _ => None,
        }
    }

    /// When a process would be stalled (see [`ProcessTable::update`]), if none sends a
    /// heartbeat before.
    #[must_use]
    pub fn next_stall(&self, come_up_within_ns: Option<u64>) -> Option<u64> {
        self.rows
            .iter()
            .filter_map(|r| Self::stalls_at(r, self.stall_after_ns, come_up_within_ns))
            .min()
    }

    /// Why the system cannot resume: processes that are not alive, not heard from for longer
    /// than [`SILENT_FOR_RESUME_NS`], or carry an alarm.
    #[must_use]
    pub fn resume_blocked(&self, now_ns: u64) -> Option<String> {
        let why: Vec<String> = self
            .rows
            .iter()
            .filter_map(|r| {
                let silent_ns = r.last_beat_ns.map_or(0, |t| now_ns.saturating_sub(t));
                if r.state != ProcessCondition::Alive {
                    Some(format!("{} is {:?}", r.name, r.state).to_lowercase())
                } else if silent_ns > SILENT_FOR_RESUME_NS {
                    // not yet stalled, but not heard from: it may be stopped
                    Some(format!(
                        "{} is silent (no heartbeat for {} ms)",
                        r.name,
                        silent_ns / 1_000_000
                    ))
                } else if r.alarm != Alarm::None {
                    Some(format!("{}: {}", r.name, r.alarm))
                } else {
                    None
                }
            })
            .collect();
        (!why.is_empty()).then(|| why.join(", "))
    }

    /// Names of the processes that have not sent a heartbeat yet.
    #[must_use]
    pub fn not_up(&self) -> Vec<String> {
        self.rows
            .iter()
            .filter(|r| r.state == ProcessCondition::Starting)
            .map(|r| r.name.clone())
            .collect()
    }

    #[must_use]
    pub fn rows(&self) -> &[ProcessRow] {
        &self.rows
    }

    /// The table as text: one line per process.
    #[must_use]
    pub fn render(&self, wall_s: f64) -> String {
        let mut out = format!(
            "{:<16} {:>7} {:>4} {:>9} {:>8} {:>8} {:>8} {:>8} {:>7} {:>6} {:>6}  {}\n",
            "process",
            "pid",
            "rst",
            "cycles",
            "p50 us",
            "p99 us",
            "p99.9 us",
            "max us",
            "missed",
            "late",
            "CPU %",
            "state"
        );
        for r in &self.rows {
            let state = match &r.state {
                ProcessCondition::Exited(how) => format!("exited ({how})"),
                ProcessCondition::Restarting(how) => format!("restarting (died: {how})"),
                s => format!("{s:?}").to_lowercase(),
            };
            let _ = writeln!(
                out,
                "{:<16} {:>7} {:>4} {:>9} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>7} {:>6} {:>6.1}  {}",
                r.name,
                r.pid,
                r.restarts,
                r.cycles_run,
                r.latency_p50_us,
                r.latency_p99_us,
                r.latency_p999_us,
                r.latency_max_us,
                r.deadline_misses,
                r.late_inputs,
                if wall_s > 0.0 {
                    100.0 * r.cpu_time_s / wall_s
                } else {
                    0.0
                },
                state
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_follows_heartbeats_of_the_started_pid_only() {
        let names = vec!["sim".to_owned(), "can-gateway".to_owned()];
        let mut t = ProcessTable::new(&names, 500);
        t.on_spawn("sim", 42, 0);
        t.on_spawn("can-gateway", 43, 0);
        assert_eq!(t.not_up(), names);
        let mut beat = Heartbeat {
            pid: 7,
            cycle: 10,
            cycles_run: 11,
            latency_p50_ns: 10_000,
            latency_p99_ns: 20_000,
            latency_max_ns: 30_000,
            latency_p999_ns: 25_000,
            cpu_time_ns: 5_000_000,
            ..Heartbeat::new("sim", 0)
        };
        assert!(!t.on_heartbeat(&beat, 100), "another pid under the name");
        beat.pid = 42;
        assert!(t.on_heartbeat(&beat, 100));
        assert_eq!(t.not_up(), vec!["can-gateway".to_owned()]);
        assert_eq!(t.rows()[0].state, ProcessCondition::Alive);
        assert_eq!(t.rows()[0].latency_p99_us, 20.0);
        assert!(t.update(500, None).is_empty());
        assert_eq!(t.update(601, None), vec!["sim".to_owned()]);
        assert_eq!(t.rows()[0].state, ProcessCondition::Stalled);
        t.on_exit("sim", "SIGKILL".into());
        assert!(!t.on_heartbeat(&beat, 700), "no heartbeats after the exit");
        let text = t.render(1.0);
        assert!(
            text.contains("exited (SIGKILL)") && text.contains("starting"),
            "{text}"
        );
    }
}
