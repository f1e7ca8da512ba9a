//! `--system`: the whole system in the benchmark's rounds, and the host's noise beside it.
//!
//! A system segment runs the supervisor on a deployment for a number of cycles, as
//! `deploy/launch.sh` does without its recorder, and takes the system's own figures from its
//! topics while it runs: the gateway's cycle latency cycle by cycle (`cycle_times`) and its
//! missing commands (`bus_status`). Idle threads, one per CPU at a priority above every process
//! of the system, sleep to absolute 1 ms deadlines the whole run and do nothing else
//! (`tick_baseline` beside the system): their skipped deadlines in a segment's window are the
//! host's noise in that minute, which the system's missing commands are set against.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::ipc;
use runtime::host_watch::{self, HostWatch, Wake};
use runtime::{Runtime, monotonic_ns};
use shared_types::{BUS_STATUS, BusStatus, CYCLE_TIMES, CycleTimes};

use crate::on_cpu::{self, OnCpu};
use crate::transports::Placement;

/// The idle threads' SCHED_FIFO priority: above every process of the system (the sim's 60,
/// the supervisor's 55, the 1 kHz path's 50), so that only the host delays them.
pub const IDLE_PRIORITY: u8 = 70;
/// The idle threads' CPUs: one on each of the machine's two.
pub const IDLE_CPUS: [usize; 2] = [1, 0];
const IDLE_PERIOD_NS: u64 = host_watch::PERIOD_NS;

/// The idle threads: the host's watch (`runtime::host_watch`) on [`IDLE_CPUS`] at
/// [`IDLE_PRIORITY`], started with the run and read at its end.
pub struct Idle(HostWatch);

/// What one idle thread saw over a window.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct IdleFigures {
    pub cpu: usize,
    pub wakes: u64,
    /// Deadlines skipped (woke more than a period late), counted as `Deadlines` counts them.
    pub skipped: u64,
    /// Wake-ups more than half a period late (a stall a cycle's chain of nodes would not
    /// have finished in).
    pub late_half_period: u64,
    pub late_p99_ns: f64,
    pub late_p999_ns: f64,
    pub late_max_ns: f64,
}

impl IdleFigures {
    #[must_use]
    pub fn skipped_per_10k(&self) -> f64 {
        self.skipped as f64 * 1e4 / self.wakes.max(1) as f64
    }

    #[must_use]
    pub fn late_half_period_per_10k(&self) -> f64 {
        self.late_half_period as f64 * 1e4 / self.wakes.max(1) as f64
    }
}

/// The idle threads' figures per CPU, summed over windows.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct IdleTotals(pub Vec<IdleFigures>);

impl IdleTotals {
    fn add(&mut self, f: &[IdleFigures]) {
        if self.0.is_empty() {
            self.0 = f.to_vec();
            return;
        }
        for (t, x) in self.0.iter_mut().zip(f) {
            t.wakes += x.wakes;
            t.skipped += x.skipped;
            t.late_half_period += x.late_half_period;
            // the tails of the windows: the worst of them
            t.late_p99_ns = t.late_p99_ns.max(x.late_p99_ns);
            t.late_p999_ns = t.late_p999_ns.max(x.late_p999_ns);
            t.late_max_ns = t.late_max_ns.max(x.late_max_ns);
        }
    }

    /// Skipped deadlines per 10,000 of the thread on the gateway's CPU (the first).
    #[must_use]
    pub fn gateway_cpu_per_10k(&self) -> f64 {
        self.0.first().map_or(0.0, IdleFigures::skipped_per_10k)
    }

    /// "CPU 1 x.x, CPU 0 y.y": skipped per 10,000 on each CPU.
    #[must_use]
    pub fn describe(&self) -> String {
        self.0
            .iter()
            .map(|f| format!("CPU {} {:.1}", f.cpu, f.skipped_per_10k()))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl Idle {
    /// Starts one idle thread per CPU of [`IDLE_CPUS`], each with room for `capacity`
    /// wake-ups (allocated now: the loop allocates nothing).
    #[must_use]
    pub fn start(capacity: usize) -> Self {
        let (watch, warnings) = HostWatch::start(&IDLE_CPUS, IDLE_PRIORITY, capacity);
        for w in warnings {
            eprintln!("cycle-bench idle thread: warning: {w}");
        }
        Self(watch)
    }

    /// Stops the threads; each one's wake-ups.
    pub fn finish(self) -> IdleRecord {
        IdleRecord(self.0.finish())
    }
}

/// Every wake-up of each idle thread, by CPU.
pub struct IdleRecord(Vec<(usize, Vec<Wake>)>);

impl IdleRecord {
    /// What each thread saw between `from_ns` and `to_ns` (monotonic).
    #[must_use]
    pub fn window(&self, from_ns: u64, to_ns: u64) -> Vec<IdleFigures> {
        self.0
            .iter()
            .map(|(cpu, wakes)| {
                let mut late: Vec<f64> = Vec::new();
                let (mut skipped, mut late_half_period) = (0, 0);
                for w in wakes
                    .iter()
                    .filter(|w| (from_ns..=to_ns).contains(&w.at_ns))
                {
                    if w.late_ns > IDLE_PERIOD_NS {
                        skipped += w.late_ns / IDLE_PERIOD_NS;
                    }
                    if w.late_ns > IDLE_PERIOD_NS / 2 {
                        late_half_period += 1;
                    }
                    late.push(w.late_ns as f64);
                }
                let wakes = late.len() as u64;
                let d = bench_stats::Distribution::from_ns(&mut late);
                IdleFigures {
                    cpu: *cpu,
                    // a skipped deadline is a wake-up that did not happen: counted as one
                    wakes: wakes + skipped,
                    skipped,
                    late_half_period,
                    late_p99_ns: d.as_ref().map_or(0.0, |d| d.p99_ns),
                    late_p999_ns: d.as_ref().map_or(0.0, |d| d.p999_ns),
                    late_max_ns: d.as_ref().map_or(0.0, |d| d.max_ns),
                }
            })
            .collect()
    }

    /// Adds the window's figures to `totals`.
    pub fn add_window(&self, totals: &mut IdleTotals, from_ns: u64, to_ns: u64) {
        totals.add(&self.window(from_ns, to_ns));
    }
}

/// What one run of the system measured of itself.
#[derive(Debug, Default)]
pub struct SystemSegment {
    /// Cycles in the gateway's cycle times (complete or not).
    pub cycles: u64,
    /// Cycles whose frame went out at the deadline with a command missing.
    pub incomplete: u64,
    /// The commands due and missing between the first and the last bus status.
    pub commands: u64,
    pub missing_commands: u64,
    /// The gateway's deadlines skipped (woke more than a period late).
    pub skipped_deadlines: u64,
    /// Batches of cycle times that did not arrive.
    pub lost_batches: u64,
    /// The latency of the complete cycles, ns.
    pub latencies_ns: Vec<f64>,
    /// The window the bus statuses span (monotonic ns): where the idle threads are read.
    pub window_ns: (u64, u64),
    /// The muscle nodes' time on the CPU and runs, from the first bus status to the last
    /// reading before they ended.
    pub node_on_cpu: OnCpu,
}

/// How the system is run.
pub struct SystemRun<'a> {
    pub deployment: &'a Path,
    pub bin_dir: &'a Path,
    /// Builds A/B: the row says which.
    pub named_by_bin_dir: bool,
    pub period_ns: u64,
}

/// What the gateway's topics said, as it went.
struct Taps {
    cycle_times: Subscriber<ipc::Service, CycleTimes, ()>,
    bus: Subscriber<ipc::Service, BusStatus, ()>,
    next_seq: Option<u64>,
    first_bus: Option<BusStatus>,
    last_bus: Option<BusStatus>,
}

impl Taps {
    fn drain(&mut self, seg: &mut SystemSegment, period_ns: u64) -> anyhow::Result<()> {
        while let Some(b) = self
            .cycle_times
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving cycle times: {e:?}"))?
        {
            if let Some(expected) = self.next_seq {
                seg.lost_batches += b.seq.saturating_sub(expected);
            }
            self.next_seq = Some(b.seq + 1);
            for c in b.used() {
                seg.cycles += 1;
                if c.tick_late_ns > period_ns {
                    seg.skipped_deadlines += c.tick_late_ns / period_ns;
                }
                if c.complete {
                    seg.latencies_ns.push(c.latency_ns as f64);
                } else {
                    seg.incomplete += 1;
                }
            }
        }
        while let Some(s) = self
            .bus
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving bus status: {e:?}"))?
        {
            self.first_bus.get_or_insert(*s);
            self.last_bus = Some(*s);
        }
        Ok(())
    }
}

/// The muscles of the run's robot, from the supervisor's report.
fn muscles_of(out: &Path) -> anyhow::Result<usize> {
    let path = out.join("processes.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let report = cores::supervisor::RunReport::from_json(&text)
        .with_context(|| format!("reading {}", path.display()))?;
    anyhow::ensure!(
        matches!(report.ending, Some(cores::supervisor::Ending::Completed)),
        "the system's run did not complete: {:?}",
        report.ending
    );
    Ok(robot_description::Robot::from_file(&report.robot)
        .with_context(|| format!("the run's robot {}", report.robot.display()))?
        .muscle_count())
}

/// The last lines of the run's log, for an error.
fn tail(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(12)..].join("\n")
}

impl SystemRun<'_> {
    /// The row's name: the system on its deployment file.
    #[must_use]
    pub fn describe(&self) -> String {
        if self.named_by_bin_dir {
            format!(
                "the system on {}, {}",
                self.deployment.display(),
                self.bin_dir.display()
            )
        } else {
            format!("the system on {}", self.deployment.display())
        }
    }

    /// The supervisor's binary, or why it cannot run.
    ///
    /// # Errors
    /// It is not built.
    pub fn check(&self) -> anyhow::Result<PathBuf> {
        let exe = self.bin_dir.join("supervisor");
        if !exe.is_file() {
            exit_status::bail_input!(
                "{} is not built (cargo build --release --bins, or --bin-dir DIR)",
                exe.display()
            );
        }
        if !self.deployment.is_file() {
            exit_status::bail_input!("no deployment file {}", self.deployment.display());
        }
        Ok(exe)
    }

    /// Runs the system for `cycles` cycles under `prefix` and takes its figures.
    ///
    /// # Errors
    /// The system could not start or did not complete its run (the log's end is in the error).
    pub fn segment(&self, prefix: &str, cycles: u64) -> anyhow::Result<SystemSegment> {
        let exe = self.check()?;
        let out = std::env::temp_dir().join(format!("{prefix}-run"));
        let log = std::env::temp_dir().join(format!("{prefix}.log"));
        let _ = std::fs::remove_dir_all(&out);
        let log_file =
            std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        // the taps before the system: they see its first batch
        let rt = Runtime::new(&format!("tool-cycle-bench-{}", std::process::id()), prefix)?;
        let mut taps = Taps {
            cycle_times: rt.subscriber(CYCLE_TIMES)?,
            bus: rt.subscriber(BUS_STATUS)?,
            next_seq: None,
            first_bus: None,
            last_bus: None,
        };
        let mut child = Command::new(&exe)
            .arg("--deployment")
            .arg(self.deployment)
            .arg("--bin-dir")
            .arg(self.bin_dir)
            .args(["--no-table", "--prefix", prefix])
            .args(["--cycles", &cycles.to_string()])
            .arg("--out")
            .arg(&out)
            .stdin(Stdio::null())
            .stdout(log_file.try_clone()?)
            .stderr(log_file)
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        let mut seg = SystemSegment::default();
        // the start-up (a model loaded, memory locked) and the run at 1 kHz, with room
        let until = Instant::now() + Duration::from_mins(2) + Duration::from_millis(cycles * 2);
        // the muscle nodes, once the run has begun: their first reading, and the latest
        let mut nodes: Option<(Vec<u32>, OnCpu, OnCpu)> = None;
        let status = loop {
            taps.drain(&mut seg, self.period_ns)?;
            match &mut nodes {
                None if taps.first_bus.is_some() => {
                    let pids = on_cpu::processes_of("muscle-node", prefix);
                    if let Some(first) = OnCpu::of_all(&pids).filter(|_| !pids.is_empty()) {
                        nodes = Some((pids, first, first));
                    }
                }
                Some((pids, _, latest)) => {
                    if let Some(now) = OnCpu::of_all(pids) {
                        *latest = now;
                    }
                }
                None => {}
            }
            if let Some(status) = child.try_wait()? {
                break status;
            }
            if Instant::now() > until {
                let _ = child.kill();
                let _ = child.wait();
                anyhow::bail!(
                    "the system's run took too long; its log's end:\n{}",
                    tail(&log)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        taps.drain(&mut seg, self.period_ns)?;
        let (first, last) = (taps.first_bus, taps.last_bus);
        drop(taps);
        drop(rt);
        // the taps outlived the system: the system's management file is theirs to remove
        runtime::remove_management_file_if_alone(prefix);
        if !status.success() {
            anyhow::bail!(
                "the supervisor ended with {status}; its log's end:\n{}",
                tail(&log)
            );
        }
        let muscles = muscles_of(&out).with_context(|| tail(&log))?;
        let (Some(first), Some(last)) = (first, last) else {
            anyhow::bail!(
                "no bus status from the gateway; its log's end:\n{}",
                tail(&log)
            );
        };
        seg.commands = last.cycle.saturating_sub(first.cycle) * muscles as u64;
        seg.missing_commands = last.missing_commands.saturating_sub(first.missing_commands);
        seg.window_ns = (first.time_ns, last.time_ns);
        if let Some((_, first, latest)) = nodes {
            seg.node_on_cpu = latest.since(first);
        }
        let _ = std::fs::remove_dir_all(&out);
        let _ = std::fs::remove_file(&log);
        Ok(seg)
    }
}

/// `--stalls-every-ms`: the host's stalls emulated, so that a noisy minute can be had on
/// demand. One thread per CPU of [`IDLE_CPUS`] at [`STALL_PRIORITY`], above the idle threads
/// and every process, sleeps an exponentially distributed time (its mean the argument) and
/// then keeps its CPU busy for a time drawn uniformly from a range (`--stall-us`), as a
/// hypervisor that
/// takes a vCPU away does. Unlike the hypervisor's, the guest's kernel sees these stalls (a
/// task of its own runs); the processes of the 1 kHz path are pinned, so it cannot move them
/// away either way. The draws are seeded: every run stalls alike.
pub struct Stalls {
    stop: Arc<AtomicBool>,
    threads: Vec<(usize, JoinHandle<(u64, u64)>)>,
}

/// The stall threads' SCHED_FIFO priority.
pub const STALL_PRIORITY: u8 = 80;
/// A range of stall lengths from its text, `MIN-MAX` in us (`100-2000`).
///
/// # Errors
/// Not two numbers with the first below the second, at most 100 ms.
pub fn parse_stall_us(text: &str) -> Result<std::ops::Range<u64>, String> {
    let bad = || format!("`{text}`: a stall's length is MIN-MAX in us, e.g. 100-2000");
    let (a, b) = text.split_once('-').ok_or_else(bad)?;
    let (a, b): (u64, u64) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    if a >= b || b > 100_000 {
        return Err(bad());
    }
    Ok(a..b)
}

/// How many stalls a thread made, and their time in all.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct StallCount {
    pub cpu: usize,
    pub stalls: u64,
    pub stalled_ns: u64,
}

impl Stalls {
    /// Starts the stall threads, one stall every `every_ms` on average on each CPU.
    #[must_use]
    pub fn start(every_ms: f64, length_us: std::ops::Range<u64>) -> Self {
        use rand::{RngExt as _, SeedableRng as _};
        let stop = Arc::new(AtomicBool::new(false));
        let threads = IDLE_CPUS
            .iter()
            .map(|&cpu| {
                let stop = Arc::clone(&stop);
                let length_us = length_us.clone();
                let handle = std::thread::spawn(move || {
                    for w in Placement::apply(cpu, STALL_PRIORITY) {
                        eprintln!("cycle-bench stall thread: warning: {w}");
                    }
                    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cpu as u64);
                    let mean_ns = every_ms * 1e6;
                    let (mut stalls, mut stalled_ns) = (0, 0);
                    while !stop.load(Ordering::Relaxed) {
                        let u: f64 = rng.random_range(0.0..1.0);
                        // at most 1 s at a time, so that a stop is seen
                        let gap_ns = (-(1.0 - u).ln() * mean_ns).min(1e9) as u64;
                        runtime::sleep_until(monotonic_ns() + gap_ns);
                        let len_ns = rng.random_range(length_us.clone()) * 1000;
                        let from = monotonic_ns();
                        while monotonic_ns() < from + len_ns {
                            std::hint::spin_loop();
                        }
                        stalls += 1;
                        stalled_ns += monotonic_ns() - from;
                    }
                    (stalls, stalled_ns)
                });
                (cpu, handle)
            })
            .collect();
        Self { stop, threads }
    }

    /// Stops the threads; what each did.
    pub fn finish(self) -> Vec<StallCount> {
        self.stop.store(true, Ordering::Relaxed);
        self.threads
            .into_iter()
            .map(|(cpu, t)| {
                let (stalls, stalled_ns) = t.join().unwrap_or_default();
                StallCount {
                    cpu,
                    stalls,
                    stalled_ns,
                }
            })
            .collect()
    }
}
