//! The host's own stillness, measured beside a system: one thread per CPU at the highest
//! SCHED_FIFO priority that sleeps to absolute 1 ms deadlines and does nothing else. Nothing in
//! the guest can delay it but the host (a hypervisor that holds the virtual machine, the
//! kernel's own work), so the largest gap between two of its wake-ups is how long the host
//! stood still, and the kernel's steal counter says how much of it the hypervisor took.
//!
//! The fault suite judges each row against it (a reaction a freeze of the host explains is not
//! the system's failure), and the cycle benchmark sets the system's missing commands against
//! it. The threads record into room allocated at the start: their loop allocates nothing.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::{Deadlines, monotonic_ns};

/// The watch's period: its deadlines and the resolution of the gaps it sees.
pub const PERIOD_NS: u64 = 1_000_000;

/// One wake-up of a watch thread: when, and how late for its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    pub at_ns: u64,
    pub late_ns: u64,
}

/// What the watch saw of the host over a window.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct HostSeen {
    /// The largest time between two wake-ups of one thread (or from the window's start to its
    /// first), over every CPU: one period when the host never stood still.
    pub largest_gap_ms: f64,
    /// The CPU that saw it.
    pub gap_cpu: usize,
    /// Ticks (USER_HZ, 10 ms each) the hypervisor took from the guest's CPUs over the window.
    pub steal_ticks: u64,
    /// Whether the threads ran at real-time priority; without it (no permission) a gap also
    /// holds the guest's own scheduling.
    pub realtime: bool,
}

impl HostSeen {
    /// Whether the host stood still for at least `bound_ms` in one piece.
    #[must_use]
    pub fn stood_still_for(&self, bound_ms: f64) -> bool {
        self.largest_gap_ms >= bound_ms
    }
}

/// The largest gap between consecutive wake-ups in `wakes` (in time order) within
/// `from_ns..=to_ns`, the window's start counting as a wake-up (a freeze that began before the
/// window and ended in it counts from the window's start).
#[must_use]
pub fn largest_gap_ns(wakes: &[Wake], from_ns: u64, to_ns: u64) -> u64 {
    let mut last = from_ns;
    let mut gap = 0;
    for w in wakes.iter().filter(|w| w.at_ns > from_ns) {
        if w.at_ns > to_ns {
            // the freeze that outlasted the window, up to its end
            gap = gap.max(to_ns.saturating_sub(last));
            return gap;
        }
        gap = gap.max(w.at_ns - last);
        last = w.at_ns;
    }
    gap
}

/// The steal ticks of every CPU together (`/proc/stat`, the `cpu` line's eighth field); `None`
/// where the kernel does not say.
#[must_use]
pub fn steal_ticks() -> Option<u64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    parse_steal(&stat)
}

fn parse_steal(stat: &str) -> Option<u64> {
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    line.split_whitespace().nth(8)?.parse().ok()
}

/// A point in time to measure the host from (see [`HostWatch::since`]).
#[derive(Debug, Clone, Copy)]
pub struct Mark {
    pub at_ns: u64,
    steal: Option<u64>,
}

impl Mark {
    /// The same mark moved `ns` earlier: a window that also holds what came just before it
    /// (the watch's records reach back to its start).
    #[must_use]
    pub fn earlier_by(self, ns: u64) -> Self {
        Self {
            at_ns: self.at_ns.saturating_sub(ns),
            ..self
        }
    }
}

/// The watch threads, one per CPU, from [`HostWatch::start`] until dropped.
#[derive(Debug)]
pub struct HostWatch {
    stop: Arc<AtomicBool>,
    records: Vec<(usize, Arc<Mutex<Vec<Wake>>>)>,
    threads: Vec<JoinHandle<()>>,
    realtime: bool,
}

impl HostWatch {
    /// One thread on each of `cpus` at `priority` (SCHED_FIFO), each with room for `capacity`
    /// wake-ups (a thread that fills it stops recording). Returns the watch and a warning per
    /// thread whose placement could not be applied (it then runs unpinned or at normal
    /// priority, and says so in what it sees).
    #[must_use]
    pub fn start(cpus: &[usize], priority: u8, capacity: usize) -> (Self, Vec<String>) {
        let stop = Arc::new(AtomicBool::new(false));
        // each thread's warnings, and whether it runs at real-time priority
        let (tx, rx) = std::sync::mpsc::channel::<(Vec<String>, bool)>();
        let mut records = Vec::new();
        let mut threads = Vec::new();
        for &cpu in cpus {
            let record = Arc::new(Mutex::new(Vec::with_capacity(capacity)));
            records.push((cpu, Arc::clone(&record)));
            let stop = Arc::clone(&stop);
            let tx = tx.clone();
            threads.push(std::thread::spawn(move || {
                let settings = crate::RealtimeSettings {
                    cpu: Some(cpu),
                    fifo_priority: Some(priority),
                    mlock: false,
                };
                let warnings = crate::realtime::apply(&settings);
                let fifo = matches!(
                    thread_priority::thread_schedule_policy(),
                    Ok(thread_priority::ThreadSchedulePolicy::Realtime(_))
                );
                let _ = tx.send((warnings, fifo));
                drop(tx);
                let mut deadlines = Deadlines::new(Duration::from_nanos(PERIOD_NS));
                while !stop.load(Ordering::Relaxed) {
                    let late_ns = deadlines.wait();
                    let wake = Wake {
                        at_ns: monotonic_ns(),
                        late_ns,
                    };
                    if let Ok(mut r) = record.lock()
                        && r.len() < r.capacity()
                    {
                        r.push(wake);
                    }
                }
            }));
        }
        drop(tx);
        let (mut warnings, mut realtime) = (Vec::new(), true);
        for (w, fifo) in rx {
            warnings.extend(w);
            realtime &= fifo;
        }
        (
            Self {
                stop,
                records,
                threads,
                realtime,
            },
            warnings,
        )
    }

    /// One thread on every CPU of the machine at the highest SCHED_FIFO priority, with room
    /// for `seconds` of wake-ups.
    #[must_use]
    pub fn on_every_cpu(seconds: u64) -> (Self, Vec<String>) {
        let cpus: Vec<usize> =
            (0..std::thread::available_parallelism().map_or(1, usize::from)).collect();
        Self::start(
            &cpus,
            HIGHEST_PRIORITY,
            (seconds * 1_000_000_000 / PERIOD_NS) as usize,
        )
    }

    /// Now, to measure from.
    #[must_use]
    pub fn mark(&self) -> Mark {
        Mark {
            at_ns: monotonic_ns(),
            steal: steal_ticks(),
        }
    }

    /// What the host did from `mark` until now.
    #[must_use]
    pub fn since(&self, mark: Mark) -> HostSeen {
        let to_ns = monotonic_ns();
        let mut seen = self.window(mark.at_ns, to_ns);
        seen.steal_ticks = match (mark.steal, steal_ticks()) {
            (Some(a), Some(b)) => b.saturating_sub(a),
            _ => 0,
        };
        seen
    }

    /// The largest gap over `from_ns..=to_ns` (monotonic ns), steal not counted.
    #[must_use]
    pub fn window(&self, from_ns: u64, to_ns: u64) -> HostSeen {
        let mut seen = HostSeen {
            realtime: self.realtime,
            ..HostSeen::default()
        };
        for (cpu, record) in &self.records {
            let gap = record
                .lock()
                .map_or(0, |r| largest_gap_ns(&r, from_ns, to_ns));
            let gap_ms = gap as f64 / 1e6;
            if gap_ms > seen.largest_gap_ms {
                seen.largest_gap_ms = gap_ms;
                seen.gap_cpu = *cpu;
            }
        }
        seen
    }

    /// Every wake-up of each thread so far, by CPU.
    #[must_use]
    pub fn wakes(&self) -> Vec<(usize, Vec<Wake>)> {
        self.records
            .iter()
            .map(|(cpu, r)| (*cpu, r.lock().map(|r| r.clone()).unwrap_or_default()))
            .collect()
    }

    /// Stops the threads; every wake-up each recorded, by CPU.
    #[must_use]
    pub fn finish(mut self) -> Vec<(usize, Vec<Wake>)> {
        self.stop_threads();
        self.wakes()
    }

    fn stop_threads(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for HostWatch {
    fn drop(&mut self) {
        self.stop_threads();
    }
}

/// The shortest stillness of the host that the system is not specified to ride through: a
/// muscle node whose own cycles stop for longer than its stall bound holds its muscle passive,
/// and the supervisor stops the system safely. Shorter freezes must be ridden through.
pub const FREEZE_BOUND_MS: f64 = cores::muscle_node::STALL_BOUND_MS as f64;

/// SCHED_FIFO's highest priority on Linux: above every process of the system and every
/// thread a fault of the suite runs.
pub const HIGHEST_PRIORITY: u8 = 99;

#[cfg(test)]
mod tests {
    use super::*;

    fn wakes(at_ms: &[u64]) -> Vec<Wake> {
        at_ms
            .iter()
            .map(|&t| Wake {
                at_ns: t * 1_000_000,
                late_ns: 0,
            })
            .collect()
    }

    #[test]
    fn the_largest_gap_is_between_wakes_inside_the_window() {
        let w = wakes(&[1, 2, 3, 104, 105, 106, 300]);
        assert_eq!(largest_gap_ns(&w, 0, 200_000_000), 101_000_000);
        // outside the window it does not count
        assert_eq!(largest_gap_ns(&w, 104_000_000, 200_000_000), 94_000_000);
        assert_eq!(largest_gap_ns(&w, 104_000_000, 106_000_000), 1_000_000);
    }

    #[test]
    fn a_freeze_across_the_window_edges_counts_inside_it() {
        let w = wakes(&[1, 2, 150, 151]);
        // begun before the window: from its start
        assert_eq!(largest_gap_ns(&w, 50_000_000, 151_000_000), 100_000_000);
        // not ended at its end: up to its end
        assert_eq!(largest_gap_ns(&w, 0, 100_000_000), 98_000_000);
    }

    #[test]
    fn steal_is_the_cpu_lines_eighth_field() {
        let stat = "cpu  10 0 20 300 4 0 1 77 0 0\ncpu0 5 0 10 150 2 0 1 40 0 0\n";
        assert_eq!(parse_steal(stat), Some(77));
        assert_eq!(parse_steal("intr 1 2 3\n"), None);
    }

    #[test]
    fn the_watch_records_its_wakes_and_measures_between_them() {
        let (watch, _warnings) = HostWatch::start(&[0], HIGHEST_PRIORITY, 1000);
        let mark = watch.mark();
        let end = std::time::Instant::now() + Duration::from_secs(30);
        while watch.wakes()[0].1.len() < 5 && std::time::Instant::now() < end {
            std::thread::sleep(Duration::from_millis(5));
        }
        let seen = watch.since(mark);
        let wakes = watch.finish();
        assert!(wakes[0].1.len() >= 5, "{}", wakes[0].1.len());
        // a gap between its wake-ups, each wake-up in time order
        assert!(seen.largest_gap_ms > 0.0, "{seen:?}");
        assert!(wakes[0].1.windows(2).all(|w| w[0].at_ns <= w[1].at_ns));
    }
}
