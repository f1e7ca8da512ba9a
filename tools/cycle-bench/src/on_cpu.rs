//! What the scheduler accounts for a process: its time on a CPU and how many times it ran
//! (`/proc/PID/task/*/schedstat`, the first and third fields). A worker runs once a cycle
//! when it is woken, so its time on the CPU per run is what one wake-up costs it: the
//! wake-up's own cost, its transport's receive and send, and its step. Read from the
//! kernel's accounting, with no tracing that would slow what it measures.

use std::path::Path;

/// On-CPU time and runs of a set of processes (or a difference of two readings).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct OnCpu {
    pub ns: u64,
    pub runs: u64,
}

impl OnCpu {
    /// Every thread of `pid`; `None` if the process is gone.
    #[must_use]
    pub fn of(pid: u32) -> Option<Self> {
        let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
        let mut total = Self::default();
        for t in tasks.flatten() {
            let Some(one) = std::fs::read_to_string(t.path().join("schedstat"))
                .ok()
                .as_deref()
                .and_then(parse)
            else {
                continue;
            };
            total.add(one);
        }
        Some(total)
    }

    /// The sum over `pids`; `None` if one of them is gone.
    #[must_use]
    pub fn of_all(pids: &[u32]) -> Option<Self> {
        pids.iter().try_fold(Self::default(), |mut sum, p| {
            sum.add(Self::of(*p)?);
            Some(sum)
        })
    }

    pub fn add(&mut self, o: Self) {
        self.ns += o.ns;
        self.runs += o.runs;
    }

    /// What ran from `before` to `self`.
    #[must_use]
    pub fn since(self, before: Self) -> Self {
        Self {
            ns: self.ns.saturating_sub(before.ns),
            runs: self.runs.saturating_sub(before.runs),
        }
    }

    /// Time on the CPU per run, us (`None` without runs).
    #[must_use]
    pub fn us_per_run(self) -> Option<f64> {
        (self.runs > 0).then(|| self.ns as f64 / 1e3 / self.runs as f64)
    }
}

/// A schedstat line: on-CPU ns, waiting ns, runs.
fn parse(line: &str) -> Option<OnCpu> {
    let mut f = line.split_whitespace();
    let ns = f.next()?.parse().ok()?;
    let _waiting = f.next()?;
    let runs = f.next()?.parse().ok()?;
    Some(OnCpu { ns, runs })
}

/// The processes running `binary` (its file name) with `--prefix prefix` on their command
/// line: a system's processes of one kind, found without asking its supervisor.
#[must_use]
pub fn processes_of(binary: &str, prefix: &str) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut pids: Vec<u32> = entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            let Ok(raw) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
                return false;
            };
            let args: Vec<&[u8]> = raw.split(|b| *b == 0).collect();
            let runs_binary = args.first().is_some_and(|a| {
                std::str::from_utf8(a)
                    .ok()
                    .and_then(|a| Path::new(a).file_name()?.to_str())
                    == Some(binary)
            });
            runs_binary
                && args
                    .windows(2)
                    .any(|w| w[0] == b"--prefix" && w[1] == prefix.as_bytes())
        })
        .collect();
    pids.sort_unstable();
    pids
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schedstat_line_gives_time_and_runs_and_bad_ones_nothing() {
        assert_eq!(
            parse("123456 789 42\n"),
            Some(OnCpu {
                ns: 123_456,
                runs: 42
            })
        );
        assert_eq!(parse("123456 789"), None);
        assert_eq!(parse("x 1 2"), None);
    }

    #[test]
    fn this_process_has_run_and_a_difference_is_per_run() {
        let me = OnCpu::of(std::process::id()).unwrap();
        assert!(me.ns > 0 && me.runs > 0, "{me:?}");
        let d = OnCpu { ns: 9_000, runs: 3 }.since(OnCpu { ns: 3_000, runs: 1 });
        assert_eq!(d.us_per_run(), Some(3.0));
        assert_eq!(OnCpu::default().us_per_run(), None);
        assert_eq!(OnCpu::of_all(&[std::process::id(), u32::MAX]), None);
    }
}
