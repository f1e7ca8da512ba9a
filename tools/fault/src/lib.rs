//! Fault injection for a running Anthrob system, usable by a person (the `anthrob-fault`
//! command) and by tests (the fault suite).
//!
//! A [`Probe`] is a node of the system: it finds processes by their heartbeats (name to pid),
//! signals them (kill -9, SIGSTOP/SIGCONT), asks the simulated robot's physical world for
//! faults (the `faults` service: the wire, the sensors, the cameras), sends the supervisor its
//! commands, and watches what the system publishes (supervisor status and events, driver and
//! bus status, heartbeats, the cycle) with the time each arrived.

pub mod host;
pub mod suite;

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use runtime::control::Commander;
use runtime::{Runtime, monotonic_ns};
use shared_types::{
    AdaptiveWeights, BusStatus, ControlRequest, ControlResponse, DriverStatus, EventKind,
    FaultRequest, HEARTBEAT, Heartbeat, JointState, MUSCLE_COMMANDS, MUSCLE_SENSORS, MuscleCommand,
    MuscleSensors, ProcessName, Reference, SafetyState, SupervisorEvent, SupervisorStatus,
};

type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// A supervisor event with the time it was published.
#[derive(Debug, Clone)]
pub struct Logged {
    pub time_ns: u64,
    /// What it is (judged by its values).
    pub event: SupervisorEvent,
    /// Its words (for the suite's tables).
    pub text: String,
}

/// A heartbeat and when it arrived.
#[derive(Debug, Clone, Copy)]
pub struct Beat {
    pub received_ns: u64,
    pub beat: Heartbeat,
}

/// How many of the planner's references a probe keeps for the estimates to come.
const REFERENCES_KEPT: usize = 64;

/// A window of time (from, until; monotonic ns) and each muscle's lowest and highest spindle
/// angle in it.
type SpindleWindow = (u64, u64, [(f64, f64); shared_types::MAX_MUSCLES]);

/// A node of the system that injects faults and watches the outcome.
pub struct Probe {
    rt: Runtime,
    name: String,
    faults: Publisher<ipc::Service, FaultRequest, ()>,
    /// Opened by the first command: a probe that only watches takes none of the operator's
    /// request ports.
    control: Option<Commander>,
    beats: Sub<Heartbeat>,
    status: Sub<SupervisorStatus>,
    events: Sub<SupervisorEvent>,
    drivers: Sub<DriverStatus>,
    bus: Sub<BusStatus>,
    sensors: Sub<MuscleSensors>,
    weights_sub: Sub<AdaptiveWeights>,
    states: Sub<JointState>,
    references: Sub<Reference>,
    truth: Sub<shared_types::Truth>,
    /// The simulated robot's ground truth of every cycle seen, in order: the run's score.
    pub truths: Vec<TruthRow>,
    /// The planner's newest references, for the estimate of the same cycle.
    recent_references: std::collections::VecDeque<Reference>,
    /// The estimated tracking error (|Delta q| of the observer's estimate against the
    /// planner's reference of its cycle) and that cycle, when last known.
    pub estimated_error: Option<(u64, f64)>,
    /// Everything seen so far.
    pub log: Vec<Logged>,
    pub heartbeats: Vec<Beat>,
    pub supervisor: Option<SupervisorStatus>,
    pub driver_status: Vec<DriverStatus>,
    pub bus_status: Option<BusStatus>,
    /// The newest cycle of the gateway's sensors, and when it arrived.
    pub cycle: Option<(u64, u64)>,
    pub last_sensors: Option<MuscleSensors>,
    /// The controller's published adaptive weights, as norms.
    pub weights: Vec<WeightsSeen>,
    /// A process stopped by [`Probe::stop_for`]: its pid and when it goes on (SIGCONT).
    stopped: Option<(u32, u64)>,
    /// [`Probe::track_spindles`]: the window and each muscle's lowest and highest spindle
    /// angle in the samples that arrived in it.
    spindles: Option<SpindleWindow>,
}

/// The simulated robot's ground truth of one cycle, as a probe keeps it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub cycle: u64,
    pub shoulder_wxyz: [f64; 4],
    pub elbow_rad: f64,
    /// The largest true tendon force (NaN: none finite).
    pub max_force_n: f64,
}

/// One publication of the controller's adaptive weights, as the norms of its networks.
#[derive(Debug, Clone, Copy)]
pub struct WeightsSeen {
    pub received_ns: u64,
    pub pid: u32,
    pub cycle: u64,
    pub joint_norm: f64,
    pub muscle_norm: f64,
}

impl WeightsSeen {
    fn of(w: &AdaptiveWeights, received_ns: u64) -> Self {
        let norm = |nets: &[[f64; shared_types::MAX_NEURONS]], n: u16| {
            nets.iter()
                .flat_map(|net| &net[..usize::from(n).min(shared_types::MAX_NEURONS)])
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt()
        };
        let m = usize::from(w.muscle_count).min(w.muscle.len());
        Self {
            received_ns,
            pid: w.pid,
            cycle: w.cycle,
            joint_norm: norm(&w.joint, w.joint_neurons),
            muscle_norm: norm(&w.muscle[..m], w.muscle_neurons),
        }
    }
}

/// A process still stopped by the probe goes on when the probe goes.
impl Drop for Probe {
    fn drop(&mut self) {
        self.go_on();
    }
}

impl std::fmt::Debug for Probe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Probe")
            .field("prefix", &self.rt.prefix())
            .finish_non_exhaustive()
    }
}

impl Probe {
    /// Joins the system `prefix` as node `name`.
    ///
    /// # Errors
    /// The system's services cannot be opened.
    pub fn new(prefix: &str, name: &str) -> anyhow::Result<Self> {
        let rt = Runtime::new(name, prefix)?;
        Ok(Self {
            name: name.to_owned(),
            faults: rt.publisher(shared_types::FAULTS)?,
            control: None,
            beats: rt.subscriber(shared_types::HEARTBEAT)?,
            status: rt.subscriber(shared_types::SUPERVISOR_STATUS)?,
            events: rt.subscriber(shared_types::SUPERVISOR_EVENTS)?,
            drivers: rt.subscriber(shared_types::DRIVER_STATUS)?,
            bus: rt.subscriber(shared_types::BUS_STATUS)?,
            sensors: rt.subscriber(shared_types::MUSCLE_SENSORS)?,
            weights_sub: rt.subscriber(shared_types::ADAPTIVE_WEIGHTS)?,
            states: rt.subscriber(shared_types::JOINT_STATE)?,
            references: rt.subscriber(shared_types::REFERENCE)?,
            truth: rt.subscriber(shared_types::TRUTH)?,
            truths: Vec::new(),
            recent_references: std::collections::VecDeque::with_capacity(REFERENCES_KEPT),
            estimated_error: None,
            rt,
            log: Vec::new(),
            heartbeats: Vec::new(),
            supervisor: None,
            driver_status: Vec::new(),
            bus_status: None,
            cycle: None,
            last_sensors: None,
            weights: Vec::new(),
            stopped: None,
            spindles: None,
        })
    }

    /// Takes in everything published since the last call.
    pub fn poll(&mut self) {
        let now = monotonic_ns();
        // a process stopped for a while goes on when its time has come
        if self.stopped.is_some_and(|(_, until)| now >= until) {
            self.go_on();
        }
        while let Ok(Some(b)) = self.beats.receive() {
            self.heartbeats.push(Beat {
                received_ns: now,
                beat: *b,
            });
        }
        while let Ok(Some(s)) = self.status.receive() {
            self.supervisor = Some(*s);
        }
        while let Ok(Some(e)) = self.events.receive() {
            self.log.push(Logged {
                time_ns: e.time_ns,
                event: *e,
                text: e.words(),
            });
        }
        while let Ok(Some(d)) = self.drivers.receive() {
            self.driver_status.push(*d);
        }
        while let Ok(Some(b)) = self.bus.receive() {
            self.bus_status = Some(*b);
        }
        while let Ok(Some(s)) = self.sensors.receive() {
            self.cycle = Some((s.cycle, now));
            self.last_sensors = Some(*s);
            if let Some((from, until, ranges)) = &mut self.spindles
                && (*from..*until).contains(&now)
            {
                for (r, m) in ranges
                    .iter_mut()
                    .zip(&s.muscles[..usize::from(s.muscle_count)])
                {
                    if m.valid && m.spindle_rad.is_finite() {
                        *r = (r.0.min(m.spindle_rad), r.1.max(m.spindle_rad));
                    }
                }
            }
        }
        while let Ok(Some(w)) = self.weights_sub.receive() {
            self.weights.push(WeightsSeen::of(&w, now));
        }
        while let Ok(Some(r)) = self.references.receive() {
            if self.recent_references.len() == REFERENCES_KEPT {
                self.recent_references.pop_front();
            }
            self.recent_references.push_back(*r);
        }
        while let Ok(Some(t)) = self.truth.receive() {
            // one row per cycle: the drivers' own clock may step the robot between cycles
            if self.truths.last().is_some_and(|l| l.cycle >= t.cycle) {
                continue;
            }
            self.truths.push(TruthRow {
                cycle: t.cycle,
                shoulder_wxyz: t.shoulder_wxyz,
                elbow_rad: t.elbow_rad,
                max_force_n: t.largest_force_n(),
            });
        }
        while let Ok(Some(s)) = self.states.receive() {
            if !s.valid {
                continue;
            }
            if let Some(r) = self.recent_references.iter().find(|r| r.cycle == s.cycle) {
                let configuration = |[w, x, y, z]: [f64; 4], elbow_rad| skeleton::Configuration {
                    shoulder: skeleton::quaternion_wxyz(w, x, y, z),
                    elbow_rad,
                };
                let e = skeleton::joint_error(
                    &configuration(s.shoulder_wxyz, s.elbow_rad),
                    &configuration(r.shoulder_wxyz, r.elbow_rad),
                );
                self.estimated_error = Some((s.cycle, e.norm()));
            }
        }
    }

    /// From now on, each muscle's spindle angles in the samples that arrive between `from_ns`
    /// and `until_ns` are tracked ([`Probe::spindle_travel`]).
    pub fn track_spindles(&mut self, from_ns: u64, until_ns: u64) {
        self.spindles = Some((
            from_ns,
            until_ns,
            [(f64::INFINITY, f64::NEG_INFINITY); shared_types::MAX_MUSCLES],
        ));
    }

    /// How far each muscle's spindle moved in the tracked window (rad; none seen: 0).
    #[must_use]
    pub fn spindle_travel(&self, muscles: usize) -> Vec<f64> {
        self.spindles.map_or_else(
            || vec![0.0; muscles],
            |(_, _, r)| {
                r[..muscles]
                    .iter()
                    .map(|(lo, hi)| (hi - lo).max(0.0))
                    .collect()
            },
        )
    }

    /// Polls for `d` (every millisecond).
    pub fn watch(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.poll();
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Polls until `done` or `timeout`; whether `done` was met.
    pub fn watch_until(&mut self, timeout: Duration, mut done: impl FnMut(&Self) -> bool) -> bool {
        let end = Instant::now() + timeout;
        loop {
            self.poll();
            if done(self) {
                return true;
            }
            if Instant::now() >= end {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// The pid of process `name`, from its heartbeats (waits up to `timeout` for one).
    ///
    /// # Errors
    /// No heartbeat of that name.
    pub fn pid_of(&mut self, name: &str, timeout: Duration) -> anyhow::Result<u32> {
        let newest = |p: &Self| {
            p.heartbeats
                .iter()
                .rev()
                .find(|b| b.beat.name() == name)
                .map(|b| b.beat.pid)
        };
        if !self.watch_until(timeout, |p| newest(p).is_some()) {
            bail!(
                "no heartbeat from `{name}` within {} ms on system `{}`",
                timeout.as_millis(),
                self.rt.prefix()
            );
        }
        newest(self).context("a heartbeat")
    }

    /// Sends `signal` to process `name`; returns its pid and the time of the signal.
    ///
    /// # Errors
    /// No such process.
    pub fn signal(&mut self, name: &str, signal: Signal) -> anyhow::Result<(u32, u64)> {
        let pid = self.pid_of(name, Duration::from_millis(500))?;
        let at = monotonic_ns();
        kill(Pid::from_raw(pid.cast_signed()), signal)
            .with_context(|| format!("{signal} to {name} (pid {pid})"))?;
        Ok((pid, at))
    }

    /// Stops process `name` for `d` (SIGSTOP, then SIGCONT), watching meanwhile; returns the
    /// time of the SIGSTOP.
    ///
    /// # Errors
    /// No such process.
    pub fn stall(&mut self, name: &str, d: Duration) -> anyhow::Result<u64> {
        let at = self.stop_for(name, d)?;
        self.watch(d);
        // the watch's last poll may come just before its time
        self.go_on();
        Ok(at)
    }
    /// The process stopped by [`Probe::stop_for`], if any, goes on (SIGCONT) now.
    fn go_on(&mut self) {
        if let Some((pid, _)) = self.stopped.take() {
            let _ = kill(Pid::from_raw(pid.cast_signed()), Signal::SIGCONT);
        }
    }

    /// Stops process `name` (SIGSTOP) and returns at once; it goes on (SIGCONT) `d` later, at
    /// the first poll after (every watch polls), so that what is tried during the stall is
    /// tried while it lasts. Returns the time of the SIGSTOP.
    ///
    /// # Errors
    /// No such process, or one stopped by it still.
    pub fn stop_for(&mut self, name: &str, d: Duration) -> anyhow::Result<u64> {
        if self.stopped.is_some() {
            bail!("a process stopped by this probe is still stopped");
        }
        let (pid, at) = self.signal(name, Signal::SIGSTOP)?;
        self.stopped = Some((pid, at + d.as_nanos() as u64));
        Ok(at)
    }

    /// Asks the simulated robot for a fault; returns the time it was sent.
    ///
    /// # Errors
    /// Nobody receives faults (no simulated robot on this system).
    pub fn inject(&mut self, request: FaultRequest) -> anyhow::Result<u64> {
        let at = monotonic_ns();
        let receivers = self
            .faults
            .send_copy(request)
            .map_err(|e| anyhow::anyhow!("sending the fault: {e:?}"))?;
        if receivers == 0 {
            bail!(
                "nobody takes faults on system `{}` (no simulated robot)",
                self.rt.prefix()
            );
        }
        Ok(at)
    }

    /// Sends the supervisor a command and waits up to `timeout` for its answer.
    ///
    /// # Errors
    /// No supervisor serves commands, or it did not answer in time.
    pub fn command(
        &mut self,
        request: ControlRequest,
        timeout: Duration,
    ) -> anyhow::Result<ControlResponse> {
        let commander = match self.control.take() {
            Some(c) => c,
            None => Commander::new(self.rt.prefix(), &format!("{}-command", self.name))?,
        };
        let r = commander.send(request, timeout, || self.poll());
        self.control = Some(commander);
        Ok(r?)
    }

    /// The first supervisor event after `since_ns` that `matches`.
    #[must_use]
    pub fn event_after(
        &self,
        since_ns: u64,
        matches: impl Fn(&SupervisorEvent) -> bool,
    ) -> Option<&Logged> {
        self.log
            .iter()
            .find(|e| e.time_ns >= since_ns && matches(&e.event))
    }

    /// The first change to `state` after `since_ns`.
    #[must_use]
    pub fn state_after(&self, since_ns: u64, state: SafetyState) -> Option<&Logged> {
        self.event_after(since_ns, |e| e.is_state(state))
    }

    /// The first change of the safety state after `since_ns`.
    #[must_use]
    pub fn any_state_after(&self, since_ns: u64) -> Option<&Logged> {
        self.event_after(since_ns, |e| e.kind() == Ok(EventKind::State))
    }

    /// The first driver status since `since_ns` that has every driver cut.
    #[must_use]
    pub fn all_cut_since(&self, since_ns: u64) -> Option<&DriverStatus> {
        self.driver_status.iter().find(|d| d.all_cut_ns >= since_ns)
    }

    /// The first heartbeat of `name` after `since_ns` from a pid other than `old_pid`.
    #[must_use]
    pub fn new_pid_beat(&self, name: &str, old_pid: u32, since_ns: u64) -> Option<&Beat> {
        self.heartbeats
            .iter()
            .find(|b| b.received_ns >= since_ns && b.beat.name() == name && b.beat.pid != old_pid)
    }

    /// The system's prefix.
    #[must_use]
    pub fn prefix(&self) -> &str {
        self.rt.prefix()
    }
}

/// What an impostor sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Impersonated {
    pub commands: u64,
    pub heartbeats: u64,
}

/// An impostor of process `name` for `d`: a process of the same user that the supervisor
/// did not start, claiming to be it. Every 100 ms a heartbeat in its name with `pid` (the
/// real process's, as the payload says) and no alarm; for a muscle node, at each cycle's
/// sensors a command of that cycle for its muscle at `voltage_v`.
///
/// # Errors
/// Its ports could not be opened, or a publication failed.
pub fn impersonate(
    prefix: &str,
    name: &str,
    pid: u32,
    voltage_v: f64,
    d: Duration,
) -> anyhow::Result<Impersonated> {
    let rt = Runtime::new(&format!("tool-impostor-{}", std::process::id()), prefix)?;
    let beats = rt.publisher(HEARTBEAT)?;
    let muscle = ProcessName::parse(name).and_then(|p| p.muscle);
    let commands = match muscle {
        Some(_) => Some(rt.publisher(MUSCLE_COMMANDS)?),
        None => None,
    };
    let sensors = rt.subscriber(MUSCLE_SENSORS)?;
    let end = Instant::now() + d;
    let mut next_beat = Instant::now();
    let mut sent = Impersonated::default();
    let failed = |e: &dyn core::fmt::Debug| anyhow::anyhow!("impostor of {name}: {e:?}");
    while Instant::now() < end {
        if Instant::now() >= next_beat {
            beats
                .send_copy(Heartbeat::new(name, pid))
                .map_err(|e| failed(&e))?;
            sent.heartbeats += 1;
            next_beat += Duration::from_millis(100);
        }
        while let Some(s) = sensors.receive().map_err(|e| failed(&e))? {
            if let (Some(muscle), Some(c)) = (muscle, &commands) {
                c.send_copy(MuscleCommand {
                    cycle: s.cycle,
                    muscle,
                    voltage_v,
                })
                .map_err(|e| failed(&e))?;
                sent.commands += 1;
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(sent)
}

/// A busy thread on `cpu` at SCHED_FIFO `priority` for `d`: a real-time hog, above whatever
/// runs there at a lower priority (the kernel's real-time throttling leaves the others 5 % of
/// each second, none of it within 200 ms). Returns at once; the thread ends after `d`.
///
/// # Errors
/// The thread could not be pinned or given the priority (it needs root or CAP_SYS_NICE).
pub fn hog_fifo(
    cpu: usize,
    priority: u8,
    d: Duration,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let (tx, rx) = std::sync::mpsc::channel();
    let h = std::thread::spawn(move || {
        let warnings = runtime::realtime::apply(&runtime::RealtimeSettings {
            cpu: Some(cpu),
            fifo_priority: Some(priority),
            mlock: false,
        });
        let ok = warnings.is_empty();
        let _ = tx.send(warnings);
        if ok {
            spin_until(Instant::now() + d);
        }
    });
    let warnings = rx
        .recv()
        .context("the real-time hog's thread ended before it began")?;
    if !warnings.is_empty() {
        let _ = h.join();
        bail!("real-time hog: {}", warnings.join("; "));
    }
    Ok(h)
}

fn spin_until(end: Instant) {
    let mut x = 0u64;
    while Instant::now() < end {
        for i in 0..10_000u64 {
            x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(i);
        }
        std::hint::black_box(x);
    }
}

/// Holds every CPU of the machine for `d` with a busy thread at the highest SCHED_FIFO priority:
/// what a host that stops its virtual machine does to every process in it (the host's watch,
/// at the same priority, waits too). Returns when every thread has ended.
///
/// # Errors
/// A thread could not be pinned or given the priority (it needs root or CAP_SYS_NICE).
pub fn freeze(d: Duration) -> anyhow::Result<()> {
    let cpus = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = (0..cpus)
        .map(|cpu| hog_fifo(cpu, runtime::host_watch::HIGHEST_PRIORITY, d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    for t in threads {
        let _ = t.join();
    }
    Ok(())
}

/// Busy threads for `d`: a CPU hog.
pub fn hog(threads: usize, d: Duration) {
    let end = Instant::now() + d;
    let handles: Vec<_> = (0..threads)
        .map(|_| std::thread::spawn(move || spin_until(end)))
        .collect();
    for h in handles {
        let _ = h.join();
    }
}
