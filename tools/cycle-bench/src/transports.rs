//! The same cycle over each transport: the gateway's side (sensors out, the eleven answers in)
//! and the workers' (a muscle's step on its sensors, its command back).

use core::ffi::c_void;
use core::ptr::NonNull;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use runtime::{CycleLatch, Doorbell, Inbox, RealtimeSettings, Runtime, monotonic_ns};
use shared_types::{
    MAX_MUSCLES, MUSCLE_COMMANDS, MUSCLE_SENSORS, MuscleCommand, MuscleSensor, MuscleSensors,
    WAKE_GATEWAY, WAKE_MUSCLES,
};

use crate::work::{
    MUSCLES, Muscle, MuscleInputs, SENSORS_BYTES, decode_command, decode_sensors, encode_command,
    encode_sensors,
};

/// The transports, in the order of a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, clap::ValueEnum)]
pub enum Transport {
    /// (a) the shipped path: iceoryx2 publish-subscribe, woken through the cycle latch
    Latch,
    /// (b) iceoryx2 publish-subscribe, woken through iceoryx2's events
    Events,
    /// (c) Unix domain datagram sockets, no shared memory
    Uds,
    /// (d) Zenoh publish-subscribe over a Unix socket (its shared memory for payloads of 64
    /// bytes and more: the sensors)
    Zenoh,
    /// (e) the shipped primitives with the workers as threads of the gateway's process
    Threads,
    /// (f) one thread running the eleven steps in sequence
    Sequential,
    /// (g) the cycle latch alone, worker processes that only set their bit: no iceoryx2
    /// sample, no step (the floor of (a): `wake_floor`'s chain in this benchmark's rounds)
    Floor,
    /// (h) the cycle latch with the cycle's data in one shared page, read and written in
    /// place: (a) without iceoryx2's samples
    Slots,
}

impl Transport {
    pub const ALL: [Self; 8] = [
        Self::Latch,
        Self::Events,
        Self::Uds,
        Self::Zenoh,
        Self::Threads,
        Self::Sequential,
        Self::Floor,
        Self::Slots,
    ];

    #[must_use]
    pub fn letter(self) -> char {
        match self {
            Self::Latch => 'a',
            Self::Events => 'b',
            Self::Uds => 'c',
            Self::Zenoh => 'd',
            Self::Threads => 'e',
            Self::Sequential => 'f',
            Self::Floor => 'g',
            Self::Slots => 'h',
        }
    }

    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            Self::Latch => "iceoryx2, cycle latch (shipped)",
            Self::Events => "iceoryx2, iceoryx2 events",
            Self::Uds => "Unix datagram sockets",
            Self::Zenoh => "Zenoh (unixsock, shm)",
            Self::Threads => "iceoryx2 + latch, threads",
            Self::Sequential => "one thread, in sequence",
            Self::Floor => "the latch alone, no work (the floor)",
            Self::Slots => "the latch and a shared page, no iceoryx2",
        }
    }

    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Latch => "latch",
            Self::Events => "events",
            Self::Uds => "uds",
            Self::Zenoh => "zenoh",
            Self::Threads => "threads",
            Self::Sequential => "sequential",
            Self::Floor => "floor",
            Self::Slots => "slots",
        }
    }
}

/// Where a process or thread of the cycle runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Placement {
    pub gateway_cpu: usize,
    /// Worker `i` on `worker_cpus[i % len]`.
    pub worker_cpus: [usize; 2],
    pub priority: u8,
}

impl Placement {
    /// As `deploy/anthrob.toml` places the 1 kHz path: the gateway on CPU 1, the muscle nodes
    /// on CPUs 1 and 0 in turn, all at SCHED_FIFO 50.
    pub const SHIPPED: Self = Self {
        gateway_cpu: 1,
        worker_cpus: [1, 0],
        priority: 50,
    };

    #[must_use]
    pub fn worker_cpu(&self, i: usize) -> usize {
        self.worker_cpus[i % self.worker_cpus.len()]
    }

    /// Pins the calling thread and sets its priority; what could not be applied is returned.
    #[must_use]
    pub fn apply(cpu: usize, priority: u8) -> Vec<String> {
        RealtimeSettings::parse(&format!("cpu={cpu} priority={priority}"))
            .map_or_else(|e| vec![e], |s| runtime::realtime::apply(&s))
    }
}

/// The gateway's side of one transport.
pub trait Gateway {
    /// Cycle `k`: the sensors out, then the answers in until `limit_ns` (monotonic). Each
    /// muscle's voltage goes into `volts` (NaN for one that did not come). True if all came.
    ///
    /// # Errors
    /// The transport failed (not a late answer: that is a false).
    fn cycle(
        &mut self,
        k: u64,
        sensors: &[MuscleInputs; MUSCLES],
        limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool>;

    /// The worker processes (for their CPU time), none for threads.
    fn worker_pids(&self) -> Vec<u32>;
}

/// What a worker is told on its command line.
#[derive(Debug, Clone)]
pub struct WorkerArgs {
    pub transport: Transport,
    pub prefix: String,
    pub index: usize,
    pub cpu: usize,
    pub priority: u8,
    pub robot: PathBuf,
    pub gains: PathBuf,
}

impl WorkerArgs {
    /// The eleven workers of `transport`, placed.
    fn all<'a>(
        transport: Transport,
        prefix: &'a str,
        placement: Placement,
        robot: &'a Path,
        gains: &'a Path,
    ) -> impl Iterator<Item = Self> + 'a {
        (0..MUSCLES).map(move |i| Self {
            transport,
            prefix: prefix.to_owned(),
            index: i,
            cpu: placement.worker_cpu(i),
            priority: placement.priority,
            robot: robot.to_owned(),
            gains: gains.to_owned(),
        })
    }

    /// This worker's muscle controller.
    fn muscle(&self) -> anyhow::Result<Muscle> {
        let (r, g) = robot_and_gains(&self.robot, &self.gains)?;
        Ok(Muscle::new(&r, &g, self.index))
    }

    /// Pins the calling thread to this worker's CPU at its priority (what could not be
    /// applied is said).
    fn place(&self) {
        for w in Placement::apply(self.cpu, self.priority) {
            eprintln!("cycle-bench worker {}: warning: {w}", self.index);
        }
    }

    fn to_args(&self) -> Vec<String> {
        vec![
            "--worker".into(),
            self.transport.name().into(),
            "--prefix".into(),
            self.prefix.clone(),
            "--index".into(),
            self.index.to_string(),
            "--cpu".into(),
            self.cpu.to_string(),
            "--priority".into(),
            self.priority.to_string(),
            "--robot".into(),
            self.robot.display().to_string(),
            "--gains".into(),
            self.gains.display().to_string(),
        ]
    }
}

/// Worker processes, stopped (SIGTERM, then SIGKILL) when dropped.
pub struct Workers(Vec<Child>);

impl Workers {
    fn spawn(args: impl Iterator<Item = WorkerArgs>) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("the benchmark's own binary")?;
        let mut children = Vec::new();
        for a in args {
            let child = Command::new(&exe)
                .args(a.to_args())
                .spawn()
                .with_context(|| format!("starting {} worker {}", a.transport.name(), a.index))?;
            children.push(child);
        }
        Ok(Self(children))
    }

    fn pids(&self) -> Vec<u32> {
        self.0.iter().map(Child::id).collect()
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        for c in &self.0 {
            if let Ok(pid) = i32::try_from(c.id()) {
                let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
            }
        }
        let until = Instant::now() + Duration::from_secs(2);
        for c in &mut self.0 {
            while Instant::now() < until {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn robot_and_gains(
    robot: &Path,
    gains: &Path,
) -> anyhow::Result<(robot_description::Robot, controllers::Gains)> {
    let r = robot_description::Robot::from_file(robot)?;
    let g = controllers::Gains::from_file(gains)?;
    anyhow::ensure!(
        r.muscle_count() >= MUSCLES,
        "{}: {} muscles, the cycle has {MUSCLES}",
        robot.display(),
        r.muscle_count()
    );
    Ok((r, g))
}

/// Answer `(cycle, muscle, voltage)` into `volts` if it is one of cycle `k` not yet in; true
/// if it was taken.
fn take_answer(volts: &mut [f64; MUSCLES], k: u64, (cycle, muscle, v): (u64, usize, f64)) -> bool {
    let fresh = cycle == k && volts.get(muscle).is_some_and(|x| x.is_nan());
    if fresh {
        volts[muscle] = v;
    }
    fresh
}

// ---- (f) one thread ----

/// The eleven steps in sequence in the gateway's thread.
pub struct Sequential {
    muscles: Vec<Muscle>,
}

impl Sequential {
    /// # Errors
    /// The robot or the gains file.
    pub fn new(robot: &Path, gains: &Path) -> anyhow::Result<Self> {
        let (r, g) = robot_and_gains(robot, gains)?;
        Ok(Self {
            muscles: (0..MUSCLES).map(|i| Muscle::new(&r, &g, i)).collect(),
        })
    }
}

impl Gateway for Sequential {
    fn cycle(
        &mut self,
        _k: u64,
        sensors: &[MuscleInputs; MUSCLES],
        _limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool> {
        for ((m, s), v) in self.muscles.iter_mut().zip(sensors).zip(volts.iter_mut()) {
            *v = m.step(*s);
        }
        Ok(true)
    }

    fn worker_pids(&self) -> Vec<u32> {
        Vec::new()
    }
}

// ---- (a), (b), (e) iceoryx2 ----

fn sensors_message(k: u64, s: &[MuscleInputs; MUSCLES]) -> MuscleSensors {
    let mut m = MuscleSensors {
        cycle: k,
        muscle_count: MUSCLES as u8,
        has_elbow: true,
        elbow_rad: 0.0,
        muscles: [MuscleSensor::default(); MAX_MUSCLES],
    };
    for (o, x) in m.muscles.iter_mut().zip(s) {
        o.force_n = x.force_n;
        o.spindle_velocity_rad_s = x.spindle_velocity_rad_s;
        o.valid = true;
    }
    m
}

/// How the iceoryx2 workers are woken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wakeup {
    Latch,
    Events,
}

/// The gateway of (a), (b) and (e).
pub struct Iceoryx {
    wakeup: Wakeup,
    latch: CycleLatch,
    /// Dropped first, the runtime's node last of them.
    ports: Option<IceoryxPorts>,
    workers: Option<Workers>,
    threads: Vec<std::thread::JoinHandle<anyhow::Result<()>>>,
    stop: Arc<AtomicBool>,
    prefix: String,
}

struct IceoryxPorts {
    ring_muscles: Doorbell,
    inbox: Inbox,
    sensors:
        iceoryx2::port::publisher::Publisher<iceoryx2::service::ipc::Service, MuscleSensors, ()>,
    commands:
        iceoryx2::port::subscriber::Subscriber<iceoryx2::service::ipc::Service, MuscleCommand, ()>,
    // the runtime last: its node outlives the ports
    _rt: Runtime,
}

impl Iceoryx {
    /// (a) with `threads` false, (e) with it true; (b) is [`Iceoryx::with_events`].
    ///
    /// # Errors
    /// The shared memory or a worker could not be set up.
    pub fn with_latch(
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
        threads: bool,
    ) -> anyhow::Result<Self> {
        let transport = if threads {
            Transport::Threads
        } else {
            Transport::Latch
        };
        Self::new(transport, Wakeup::Latch, prefix, placement, robot, gains)
    }

    /// (b).
    ///
    /// # Errors
    /// As [`Iceoryx::with_latch`].
    pub fn with_events(
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        Self::new(
            Transport::Events,
            Wakeup::Events,
            prefix,
            placement,
            robot,
            gains,
        )
    }

    fn new(
        transport: Transport,
        wakeup: Wakeup,
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        CycleLatch::remove(prefix);
        let rt = Runtime::new("bench-gateway", prefix)?;
        let latch = CycleLatch::open(prefix)?;
        let sensors = rt.publisher(MUSCLE_SENSORS)?;
        let commands = rt.subscriber(MUSCLE_COMMANDS)?;
        let ring_muscles = Doorbell::open(&rt, WAKE_MUSCLES)?;
        let inbox = Inbox::open(&rt, WAKE_GATEWAY)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (mut workers, mut threads) = (None, Vec::new());
        let args = WorkerArgs::all(transport, prefix, placement, robot, gains);
        if transport == Transport::Threads {
            for a in args {
                let stop = Arc::clone(&stop);
                threads.push(std::thread::spawn(move || {
                    iceoryx_worker(&a, Wakeup::Latch, &stop)
                }));
            }
        } else {
            workers = Some(Workers::spawn(args)?);
        }
        Ok(Self {
            wakeup,
            latch,
            ports: Some(IceoryxPorts {
                ring_muscles,
                inbox,
                sensors,
                commands,
                _rt: rt,
            }),
            workers,
            threads,
            stop,
            prefix: prefix.to_owned(),
        })
    }

    fn ports(&self) -> anyhow::Result<&IceoryxPorts> {
        self.ports.as_ref().context("the ports are closed")
    }

    /// Takes the commands waiting; true once all of cycle `k` are in.
    fn take(&self, k: u64, volts: &mut [f64; MUSCLES], got: &mut usize) -> anyhow::Result<bool> {
        while let Some(c) = self
            .ports()?
            .commands
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving commands: {e:?}"))?
        {
            if take_answer(volts, k, (c.cycle, usize::from(c.muscle), c.voltage_v)) {
                *got += 1;
            }
        }
        Ok(*got == MUSCLES)
    }
}

impl Gateway for Iceoryx {
    fn cycle(
        &mut self,
        k: u64,
        sensors: &[MuscleInputs; MUSCLES],
        limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool> {
        volts.fill(f64::NAN);
        let mut got = 0;
        if self.wakeup == Wakeup::Latch {
            self.latch.open_commands(k);
        }
        let ports = self.ports()?;
        ports
            .sensors
            .send_copy(sensors_message(k, sensors))
            .map_err(|e| anyhow::anyhow!("publishing the sensors: {e:?}"))?;
        match self.wakeup {
            Wakeup::Latch => {
                self.latch.ring_muscles();
                // every bit set (the commands are published) or the deadline: what is in
                let _ = self.latch.wait_commands_until(k, MUSCLES, limit_ns);
                self.take(k, volts, &mut got)
            }
            Wakeup::Events => {
                ports.ring_muscles.ring();
                loop {
                    if self.take(k, volts, &mut got)? {
                        return Ok(true);
                    }
                    let now = monotonic_ns();
                    if now >= limit_ns {
                        return Ok(false);
                    }
                    self.ports()?
                        .inbox
                        .wait_precise(Duration::from_nanos(limit_ns - now));
                }
            }
        }
    }

    fn worker_pids(&self) -> Vec<u32> {
        self.workers.as_ref().map_or_else(Vec::new, Workers::pids)
    }
}

impl Drop for Iceoryx {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // the latch's waits time out within 20 ms
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        self.workers = None;
        CycleLatch::remove(&self.prefix);
        // the gateway's node is the last: with it gone the system's files can go
        self.ports = None;
        runtime::remove_management_file_if_alone(&self.prefix);
    }
}

/// An iceoryx2 worker (a process, or a thread of (e)): its sensors, its step, its command.
///
/// # Errors
/// The shared memory, or the robot and gains files.
fn iceoryx_worker(a: &WorkerArgs, wakeup: Wakeup, stop: &AtomicBool) -> anyhow::Result<()> {
    let mut muscle = a.muscle()?;
    let rt = Runtime::new(&format!("bench-worker-{}", a.index), &a.prefix)?;
    a.place();
    let latch = CycleLatch::open(&a.prefix)?;
    // the rings counted from before the subscription: a publication in between is then
    // received (the count is at least what is there), never left behind for good
    let mut seen = latch.muscles_generation();
    let sensors = rt.subscriber(MUSCLE_SENSORS)?;
    let out = rt.publisher(MUSCLE_COMMANDS)?;
    let inbox = Inbox::open(&rt, WAKE_MUSCLES)?;
    let ring_gateway = Doorbell::open(&rt, WAKE_GATEWAY)?;
    while rt.keep_running() && !stop.load(Ordering::Relaxed) && !stopping() {
        let budget = match wakeup {
            Wakeup::Latch => match latch.wait_muscles(&mut seen, Duration::from_millis(20)) {
                0 => continue,
                rings => rings,
            },
            Wakeup::Events => {
                if !inbox.wait(Duration::from_millis(20)) {
                    continue;
                }
                u32::MAX
            }
        };
        for _ in 0..budget {
            let Some(s) = sensors
                .receive()
                .map_err(|e| anyhow::anyhow!("receiving the sensors: {e:?}"))?
            else {
                break;
            };
            let x = s.muscles[a.index];
            let v = muscle.step(MuscleInputs {
                force_n: x.force_n,
                spindle_velocity_rad_s: x.spindle_velocity_rad_s,
            });
            out.send_copy(MuscleCommand {
                cycle: s.cycle,
                muscle: a.index as u8,
                voltage_v: v,
            })
            .map_err(|e| anyhow::anyhow!("publishing the command: {e:?}"))?;
            match wakeup {
                Wakeup::Latch => latch.command_in(s.cycle, a.index, MUSCLES),
                Wakeup::Events => ring_gateway.ring(),
            }
        }
    }
    Ok(())
}

/// The iceoryx2 worker process of `a`.
///
/// # Errors
/// As [`iceoryx_worker`].
pub fn iceoryx_worker_process(a: &WorkerArgs) -> anyhow::Result<()> {
    let wakeup = if a.transport == Transport::Events {
        Wakeup::Events
    } else {
        Wakeup::Latch
    };
    iceoryx_worker(a, wakeup, &AtomicBool::new(false))
}

// ---- (g) the latch alone ----

/// The fresh latch of (g) and (h) and their worker processes: the workers ended and the latch
/// removed when dropped.
struct LatchedWorkers {
    latch: CycleLatch,
    workers: Option<Workers>,
    prefix: String,
}

impl LatchedWorkers {
    fn start(
        transport: Transport,
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        CycleLatch::remove(prefix);
        let latch = CycleLatch::open(prefix)?;
        let workers = Workers::spawn(WorkerArgs::all(transport, prefix, placement, robot, gains))?;
        Ok(Self {
            latch,
            workers: Some(workers),
            prefix: prefix.to_owned(),
        })
    }

    fn pids(&self) -> Vec<u32> {
        self.workers.as_ref().map_or_else(Vec::new, Workers::pids)
    }
}

impl Drop for LatchedWorkers {
    fn drop(&mut self) {
        self.workers = None;
        CycleLatch::remove(&self.prefix);
    }
}

/// The gateway of (g): the latch opened for the cycle and rung, the workers' bits awaited;
/// nothing is published or received and no step runs.
pub struct Floor {
    cycle: LatchedWorkers,
    /// The rings so far: ring n is the latch's cycle n - 1 (a cycle `k` may be tried again).
    rings: u64,
}

impl Floor {
    /// # Errors
    /// The latch or a worker could not be set up.
    pub fn new(
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            cycle: LatchedWorkers::start(Transport::Floor, prefix, placement, robot, gains)?,
            rings: 0,
        })
    }
}

impl Gateway for Floor {
    fn cycle(
        &mut self,
        _k: u64,
        _sensors: &[MuscleInputs; MUSCLES],
        limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool> {
        let k = self.rings;
        self.rings += 1;
        let latch = &self.cycle.latch;
        latch.open_commands(k);
        latch.ring_muscles();
        let all = latch.wait_commands_until(k, MUSCLES, limit_ns);
        if all {
            volts.fill(0.0);
        } else {
            let bits = latch.commands_of(k);
            for (i, v) in volts.iter_mut().enumerate() {
                *v = if bits & (1 << i) != 0 { 0.0 } else { f64::NAN };
            }
        }
        Ok(all)
    }

    fn worker_pids(&self) -> Vec<u32> {
        self.cycle.pids()
    }
}

/// A worker of (g): each ring, its bit of the cycle the ring stands for (ring n is cycle
/// n - 1: the gateway counts its rings from a fresh latch), nothing else.
///
/// # Errors
/// The latch could not be opened.
pub fn floor_worker(a: &WorkerArgs) -> anyhow::Result<()> {
    let latch = CycleLatch::open(&a.prefix)?;
    a.place();
    let mut seen = latch.muscles_generation();
    while !stopping() {
        if latch.wait_muscles(&mut seen, Duration::from_millis(20)) > 0 {
            latch.command_in(u64::from(seen.wrapping_sub(1)), a.index, MUSCLES);
        }
    }
    Ok(())
}

// ---- (h) the latch and the cycle's data in one shared page ----

/// The cycle's data written and read in place, beside the latch: the cycle, each muscle's
/// sensors and each muscle's voltage, as `f64` bits in atomics. The latch's futex words order
/// them (the gateway writes the sensors before it rings, a worker its voltage before its bit).
#[repr(C)]
struct SlotWords {
    cycle: AtomicU64,
    force_n: [AtomicU64; MUSCLES],
    spindle_velocity_rad_s: [AtomicU64; MUSCLES],
    voltage_v: [AtomicU64; MUSCLES],
}

const SLOT_PAGE_BYTES: usize = 4096;
const _: () = assert!(std::mem::size_of::<SlotWords>() <= SLOT_PAGE_BYTES);

/// The shared page of (h): created by its gateway, opened by its workers.
struct SlotPage {
    map: NonNull<c_void>,
    name: String,
    owner: bool,
}

impl SlotPage {
    fn open(prefix: &str, create: bool) -> anyhow::Result<Self> {
        use nix::sys::mman::{MapFlags, ProtFlags, mmap, shm_open};
        use nix::sys::stat::Mode;
        let name = format!("/anthrob_{prefix}_bench_slots");
        let flags = if create {
            nix::fcntl::OFlag::O_RDWR | nix::fcntl::OFlag::O_CREAT | nix::fcntl::OFlag::O_TRUNC
        } else {
            nix::fcntl::OFlag::O_RDWR
        };
        let fd = shm_open(name.as_str(), flags, Mode::S_IRUSR | Mode::S_IWUSR)
            .with_context(|| format!("opening {name}"))?;
        if create {
            nix::unistd::ftruncate(&fd, i64::try_from(SLOT_PAGE_BYTES)?)
                .with_context(|| format!("sizing {name}"))?;
        }
        let len = std::num::NonZeroUsize::new(SLOT_PAGE_BYTES).context("the page's size")?;
        // SAFETY: a new shared mapping of a file opened and sized here (by the gateway before
        // any worker starts); it overlaps nothing of this process and stays mapped until
        // `drop` unmaps it
        #[allow(unsafe_code)]
        let map = unsafe {
            mmap(
                None,
                len,
                ProtFlags::PROT_READ | ProtFlags::PROT_WRITE,
                MapFlags::MAP_SHARED,
                &fd,
                0,
            )
        }
        .with_context(|| format!("mapping {name}"))?;
        Ok(Self {
            map,
            name,
            owner: create,
        })
    }

    fn words(&self) -> &SlotWords {
        // SAFETY: the mapping is page aligned, SLOT_PAGE_BYTES long (more than `SlotWords`)
        // and lives as long as `self`; `SlotWords` is atomics only, valid for every bit
        // pattern (a fresh page is zeros), and every process reaches it through them
        #[allow(unsafe_code)]
        unsafe {
            self.map.cast::<SlotWords>().as_ref()
        }
    }
}

impl Drop for SlotPage {
    fn drop(&mut self) {
        // SAFETY: the mapping `open` made, unmapped once; no reference from `words`
        // outlives `self`
        #[allow(unsafe_code)]
        let _ = unsafe { nix::sys::mman::munmap(self.map, SLOT_PAGE_BYTES) };
        if self.owner {
            let _ = nix::sys::mman::shm_unlink(self.name.as_str());
        }
    }
}

/// The gateway of (h): the sensors written into the page, the latch rung, the workers' bits
/// awaited, the voltages read from the page; no iceoryx2 sample.
pub struct Slots {
    /// Dropped first: the workers end before the page goes.
    cycle: LatchedWorkers,
    page: SlotPage,
}

impl Slots {
    /// # Errors
    /// The latch, the page or a worker could not be set up.
    pub fn new(
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        // the page before the workers, who open it
        let page = SlotPage::open(prefix, true)?;
        Ok(Self {
            cycle: LatchedWorkers::start(Transport::Slots, prefix, placement, robot, gains)?,
            page,
        })
    }
}

impl Gateway for Slots {
    fn cycle(
        &mut self,
        k: u64,
        sensors: &[MuscleInputs; MUSCLES],
        limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool> {
        let w = self.page.words();
        for (i, s) in sensors.iter().enumerate() {
            w.force_n[i].store(s.force_n.to_bits(), Ordering::Relaxed);
            w.spindle_velocity_rad_s[i]
                .store(s.spindle_velocity_rad_s.to_bits(), Ordering::Relaxed);
        }
        w.cycle.store(k, Ordering::Release);
        let latch = &self.cycle.latch;
        latch.open_commands(k);
        latch.ring_muscles();
        let all = latch.wait_commands_until(k, MUSCLES, limit_ns);
        let bits = latch.commands_of(k);
        for (i, v) in volts.iter_mut().enumerate() {
            *v = if bits & (1 << i) != 0 {
                f64::from_bits(w.voltage_v[i].load(Ordering::Acquire))
            } else {
                f64::NAN
            };
        }
        Ok(all)
    }

    fn worker_pids(&self) -> Vec<u32> {
        self.cycle.pids()
    }
}

/// A worker of (h): each ring, its sensors read from the page, its step, its voltage written
/// there and its bit set.
///
/// # Errors
/// The latch, the page, or the robot and gains files.
pub fn slots_worker(a: &WorkerArgs) -> anyhow::Result<()> {
    let mut muscle = a.muscle()?;
    let latch = CycleLatch::open(&a.prefix)?;
    let page = SlotPage::open(&a.prefix, false)?;
    a.place();
    let w = page.words();
    let mut seen = latch.muscles_generation();
    while !stopping() {
        if latch.wait_muscles(&mut seen, Duration::from_millis(20)) == 0 {
            continue;
        }
        let k = w.cycle.load(Ordering::Acquire);
        let v = muscle.step(MuscleInputs {
            force_n: f64::from_bits(w.force_n[a.index].load(Ordering::Relaxed)),
            spindle_velocity_rad_s: f64::from_bits(
                w.spindle_velocity_rad_s[a.index].load(Ordering::Relaxed),
            ),
        });
        w.voltage_v[a.index].store(v.to_bits(), Ordering::Release);
        latch.command_in(k, a.index, MUSCLES);
    }
    Ok(())
}

// ---- (c) Unix domain sockets ----

fn socket_dir(prefix: &str) -> PathBuf {
    std::env::temp_dir().join(format!("anthrob-bench-{prefix}"))
}

fn worker_socket(prefix: &str, i: usize) -> PathBuf {
    socket_dir(prefix).join(format!("worker-{i}"))
}

/// Waits until `fd` is readable or `timeout` passes (nanosecond resolution, unlike a socket's
/// receive timeout).
fn readable(fd: std::os::fd::BorrowedFd<'_>, timeout: Duration) -> bool {
    use nix::poll::{PollFd, PollFlags, ppoll};
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    let ts = nix::sys::time::TimeSpec::from_duration(timeout);
    matches!(ppoll(&mut fds, Some(ts), None), Ok(n) if n > 0)
}

/// The gateway of (c): one datagram to each worker, one back from each.
pub struct Uds {
    socket: UnixDatagram,
    workers: Workers,
    dir: PathBuf,
}

impl Uds {
    /// # Errors
    /// The sockets or a worker could not be set up.
    pub fn new(
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        let dir = socket_dir(prefix);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let socket = UnixDatagram::bind(dir.join("gateway"))
            .with_context(|| format!("binding a socket in {}", dir.display()))?;
        socket.set_nonblocking(true)?;
        let workers = Workers::spawn(WorkerArgs::all(
            Transport::Uds,
            prefix,
            placement,
            robot,
            gains,
        ))?;
        // every worker's socket bound
        let until = Instant::now() + Duration::from_secs(10);
        while (0..MUSCLES).any(|i| !worker_socket(prefix, i).exists()) {
            anyhow::ensure!(
                Instant::now() < until,
                "the socket workers did not start within 10 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(Self {
            socket,
            workers,
            dir,
        })
    }
}

impl Gateway for Uds {
    fn cycle(
        &mut self,
        k: u64,
        sensors: &[MuscleInputs; MUSCLES],
        limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool> {
        use std::os::fd::AsFd as _;
        volts.fill(f64::NAN);
        let msg = encode_sensors(k, sensors);
        for i in 0..MUSCLES {
            // a worker gone or its queue full: its answer is missing
            let _ = self
                .socket
                .send_to(&msg, self.dir.join(format!("worker-{i}")));
        }
        let mut got = 0;
        let mut buf = [0u8; 64];
        loop {
            match self.socket.recv(&mut buf) {
                Ok(n) => {
                    if let Some(answer) = decode_command(&buf[..n])
                        && take_answer(volts, k, answer)
                    {
                        got += 1;
                        if got == MUSCLES {
                            return Ok(true);
                        }
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    let now = monotonic_ns();
                    if now >= limit_ns {
                        return Ok(false);
                    }
                    readable(self.socket.as_fd(), Duration::from_nanos(limit_ns - now));
                }
                Err(e) => return Err(e).context("receiving a command"),
            }
        }
    }

    fn worker_pids(&self) -> Vec<u32> {
        self.workers.pids()
    }
}

impl Drop for Uds {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A socket worker process.
///
/// # Errors
/// Its socket, or the robot and gains files.
pub fn uds_worker(a: &WorkerArgs) -> anyhow::Result<()> {
    let mut muscle = a.muscle()?;
    a.place();
    let path = worker_socket(&a.prefix, a.index);
    let socket =
        UnixDatagram::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let gateway = socket_dir(&a.prefix).join("gateway");
    socket.set_read_timeout(Some(Duration::from_millis(20)))?;
    let mut buf = [0u8; SENSORS_BYTES + 8];
    while !stopping() {
        let n = match socket.recv(&mut buf) {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e).context("receiving the sensors"),
        };
        let Some((k, x)) = decode_sensors(&buf[..n], a.index) else {
            continue;
        };
        let v = muscle.step(x);
        let _ = socket.send_to(&encode_command(k, a.index, v), &gateway);
    }
    Ok(())
}

// ---- (d) Zenoh ----

fn zenoh_endpoint(prefix: &str) -> String {
    format!(
        "unixsock-stream/{}",
        std::env::temp_dir()
            .join(format!("anthrob-bench-{prefix}.zenoh"))
            .display()
    )
}

/// A peer of the benchmark's Zenoh network: no scouting, the gateway listens on a Unix socket
/// and the workers connect to it; payloads of 64 bytes and more through Zenoh's shared memory.
fn zenoh_config(prefix: &str, listen: bool) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))
    };
    set(&mut c, "mode", r#""peer""#)?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    let endpoint = format!(r#"["{}"]"#, zenoh_endpoint(prefix));
    if listen {
        set(&mut c, "listen/endpoints", &endpoint)?;
    } else {
        set(&mut c, "connect/endpoints", &endpoint)?;
    }
    set(&mut c, "transport/shared_memory/enabled", "true")?;
    set(
        &mut c,
        "transport/shared_memory/transport_optimization/message_size_threshold",
        "64",
    )?;
    Ok(c)
}

fn zenoh_error(what: &str) -> impl Fn(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("zenoh: {what}: {e}")
}

type ZenohSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The gateway of (d).
pub struct Zenoh {
    sensors: zenoh::pubsub::Publisher<'static>,
    commands: ZenohSubscriber,
    workers: Workers,
    _session: zenoh::Session,
    socket: PathBuf,
}

impl Zenoh {
    /// # Errors
    /// The session or a worker could not be set up.
    pub fn new(
        prefix: &str,
        placement: Placement,
        robot: &Path,
        gains: &Path,
    ) -> anyhow::Result<Self> {
        use zenoh::Wait as _;
        let socket = std::env::temp_dir().join(format!("anthrob-bench-{prefix}.zenoh"));
        let _ = std::fs::remove_file(&socket);
        let session = zenoh::open(zenoh_config(prefix, true)?)
            .wait()
            .map_err(zenoh_error("opening the gateway's session"))?;
        let sensors = session
            .declare_publisher(format!("anthrob-bench/{prefix}/sensors"))
            .express(true)
            .wait()
            .map_err(zenoh_error("the sensors' publisher"))?;
        let commands = session
            .declare_subscriber(format!("anthrob-bench/{prefix}/command/*"))
            .wait()
            .map_err(zenoh_error("the commands' subscriber"))?;
        let workers = Workers::spawn(WorkerArgs::all(
            Transport::Zenoh,
            prefix,
            placement,
            robot,
            gains,
        ))?;
        Ok(Self {
            sensors,
            commands,
            workers,
            _session: session,
            socket,
        })
    }
}

impl Gateway for Zenoh {
    fn cycle(
        &mut self,
        k: u64,
        sensors: &[MuscleInputs; MUSCLES],
        limit_ns: u64,
        volts: &mut [f64; MUSCLES],
    ) -> anyhow::Result<bool> {
        use zenoh::Wait as _;
        volts.fill(f64::NAN);
        let start = Instant::now();
        let start_ns = monotonic_ns();
        self.sensors
            .put(encode_sensors(k, sensors).to_vec())
            .wait()
            .map_err(zenoh_error("publishing the sensors"))?;
        let deadline = start + Duration::from_nanos(limit_ns.saturating_sub(start_ns));
        let mut got = 0;
        while got < MUSCLES {
            let Some(s) = self
                .commands
                .recv_deadline(deadline)
                .map_err(zenoh_error("receiving a command"))?
            else {
                return Ok(false);
            };
            let bytes = s.payload().to_bytes();
            if let Some(answer) = decode_command(&bytes)
                && take_answer(volts, k, answer)
            {
                got += 1;
            }
        }
        Ok(true)
    }

    fn worker_pids(&self) -> Vec<u32> {
        self.workers.pids()
    }
}

impl Drop for Zenoh {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.socket);
    }
}

/// A Zenoh worker process.
///
/// # Errors
/// Its session, or the robot and gains files.
pub fn zenoh_worker(a: &WorkerArgs) -> anyhow::Result<()> {
    use zenoh::Wait as _;
    let mut muscle = a.muscle()?;
    let session = zenoh::open(zenoh_config(&a.prefix, false)?)
        .wait()
        .map_err(zenoh_error("opening a worker's session"))?;
    let sensors = session
        .declare_subscriber(format!("anthrob-bench/{}/sensors", a.prefix))
        .wait()
        .map_err(zenoh_error("the sensors' subscriber"))?;
    let out = session
        .declare_publisher(format!("anthrob-bench/{}/command/{}", a.prefix, a.index))
        .express(true)
        .wait()
        .map_err(zenoh_error("the command's publisher"))?;
    // the cycle's thread only, after the session's threads started: Zenoh's own threads keep
    // the default scheduling (inherited SCHED_FIFO made them starve the CPU)
    a.place();
    while !stopping() {
        let Some(s) = sensors
            .recv_timeout(Duration::from_millis(20))
            .map_err(zenoh_error("receiving the sensors"))?
        else {
            continue;
        };
        let bytes = s.payload().to_bytes();
        let Some((k, x)) = decode_sensors(&bytes, a.index) else {
            continue;
        };
        let v = muscle.step(x);
        out.put(encode_command(k, a.index, v).to_vec())
            .wait()
            .map_err(zenoh_error("publishing the command"))?;
    }
    drop((out, sensors));
    session
        .close()
        .wait()
        .map_err(zenoh_error("closing a worker's session"))
}

/// Set by SIGTERM in a worker process: its loop ends.
static STOPPING: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigterm(_: i32) {
    STOPPING.store(true, Ordering::Relaxed);
}

/// A worker's SIGTERM ends its loop (at its next wake-up, at most 20 ms later).
///
/// # Errors
/// The handler could not be installed.
pub fn stop_on_sigterm() -> anyhow::Result<()> {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let action = SigAction::new(
        SigHandler::Handler(on_sigterm),
        SaFlags::empty(),
        SigSet::empty(),
    );
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe
    #[allow(unsafe_code)]
    unsafe {
        sigaction(Signal::SIGTERM, &action)?;
    }
    Ok(())
}

fn stopping() -> bool {
    STOPPING.load(Ordering::Relaxed)
}

/// How long a gateway may take to hear from every worker at the start.
pub const START_TIMEOUT: Duration = Duration::from_secs(20);
