//! The fault suite: every fault of the list against the real processes during the paper
//! trajectory in real time, each measured (detection, recovery, worst tracking error and true
//! muscle force during it) and judged against its stated reaction. Independent faults share a
//! system start; faults that end in a safe stop are resumed and the next one follows; a fault
//! that ends the system (the gateway killed) and the start over stale shared memory get their
//! own.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use nalgebra::{Quaternion, UnitQuaternion};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use robot_description::Robot;
use runtime::host_watch::{HostSeen, HostWatch};
use runtime::monotonic_ns;
use serde::Serialize;
use shared_types::{
    Alarm, Command as Request, ControlRequest, ControllerKind, EventKind, FaultKind, FaultRequest,
    ProcessKind, ProcessName, SafetyState,
};
use skeleton::{Configuration, joint_error};
use trajectory::Trajectory;

use crate::host::{self, AfterRow, Verdict};
use crate::{Probe, WeightsSeen};

/// Where the suite finds what it runs.
#[derive(Debug, Clone)]
pub struct SuiteConfig {
    pub bin_dir: PathBuf,
    pub deployment: PathBuf,
    pub robot: PathBuf,
    pub trajectory: PathBuf,
    /// Results of each system start go below (one folder each).
    pub out: PathBuf,
    /// Emulate a host that freezes under load: this long, 1 s into the CPU hog's row
    /// (`anthrob_fault::freeze`).
    pub freeze_in_hog: Option<Duration>,
}

/// One fault's measured outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub fault: String,
    /// The reaction the architecture states for it.
    pub expected: String,
    /// What was seen.
    pub outcome: String,
    /// From injection to the system's first reaction (ms).
    pub detection_ms: Option<f64>,
    /// From injection to normal operation again (ms).
    pub recovery_ms: Option<f64>,
    /// Worst |Delta q| (rad) and largest true muscle force (N) over the row's own watch: from
    /// the injection to its recovery, or the end of the fault plus 0.4-0.5 s (the next fault
    /// starts after it).
    pub worst_error_rad: f64,
    pub worst_force_n: f64,
    /// Whether the stated reaction was seen (on this host: see `host_explained`).
    pub ok: bool,
    /// What the host did over the row: its largest standstill, the hypervisor's steal.
    pub host: Option<HostSeen>,
    /// The row did not go as its fault states, and the host explains it (it stood still
    /// beyond the muscle nodes' stall bound, the system stopped safely and was resumed):
    /// judged on the forces and the resume ([`crate::host`]).
    pub host_explained: bool,
    #[serde(skip)]
    window: Option<(u64, u64)>,
    /// A row whose fault states a safe stop: when its own stop and resume ended (monotonic ns;
    /// `u64::MAX` when it was not resumed). Only a safe stop after it is not the fault's.
    #[serde(skip)]
    own_stop_until: Option<u64>,
}

impl Row {
    fn new(fault: &str, expected: &str) -> Self {
        Self {
            fault: fault.into(),
            expected: expected.into(),
            outcome: String::new(),
            detection_ms: None,
            recovery_ms: None,
            worst_error_rad: f64::NAN,
            worst_force_n: f64::NAN,
            ok: false,
            host: None,
            host_explained: false,
            window: None,
            own_stop_until: None,
        }
    }
}

fn ms(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 / 1e6
}

/// A supervised system started for the suite.
struct System {
    supervisor: Child,
    probe: Option<Probe>,
    /// The ground truth of every cycle, once the probe has left (`System::leave`).
    truths: Vec<crate::TruthRow>,
    out: PathBuf,
    prefix: String,
}

impl System {
    fn start(cfg: &SuiteConfig, tag: &str, cycles: Option<u64>) -> anyhow::Result<Self> {
        let prefix = format!("f{}{tag}", std::process::id());
        let out = cfg.out.join(tag);
        // the suite's own folder of this start: a run of an earlier suite goes (each run
        // its own folder: the supervisor refuses one that holds a run)
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).with_context(|| out.display().to_string())?;
        let file = |name: &str| {
            std::fs::File::create(out.join(name))
                .with_context(|| format!("{name} in {}", out.display()))
        };
        let mut cmd = Command::new(cfg.bin_dir.join("supervisor"));
        cmd.arg("--deployment")
            .arg(&cfg.deployment)
            .arg("--robot")
            .arg(&cfg.robot)
            .args(["--prefix", &prefix, "--mode", "realtime", "--no-table"])
            .arg("--bin-dir")
            .arg(&cfg.bin_dir)
            .arg("--out")
            .arg(&out)
            .stdout(file("supervisor.out")?)
            .stderr(file("supervisor.err")?);
        if let Some(c) = cycles {
            cmd.args(["--cycles", &c.to_string()]);
        }
        // its own process group: a kill -9 of the whole system is one signal
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let supervisor = cmd.spawn().context("starting the supervisor")?;
        // the probe joins once the supervisor has checked for a live system
        std::thread::sleep(Duration::from_millis(300));
        let mut probe = Probe::new(&prefix, &format!("tool-fault-{tag}"))?;
        let up = probe.watch_until(Duration::from_secs(90), |p| {
            p.supervisor
                .is_some_and(|s| s.safety_state() != Ok(SafetyState::Init))
        });
        if !up {
            bail!(
                "the system `{prefix}` did not start within 90 s (see {})",
                out.display()
            );
        }
        if probe.supervisor.map(|s| s.safety_state()) != Some(Ok(SafetyState::Running)) {
            bail!(
                "the system `{prefix}` did not reach running (see {})",
                out.display()
            );
        }
        // the run settles on the first pose
        probe.watch(Duration::from_millis(700));
        Ok(Self {
            supervisor,
            probe: Some(probe),
            truths: Vec::new(),
            out,
            prefix,
        })
    }

    fn probe(&mut self) -> &mut Probe {
        self.probe.as_mut().expect("a probe while the system runs")
    }

    fn cycle(&mut self) -> u64 {
        self.probe().poll();
        self.probe().cycle.map_or(0, |c| c.0)
    }

    /// Waits for the run to end (or stops it after `timeout`), leaves, and returns the
    /// supervisor's exit status and the files it left in /dev/shm.
    /// The probe leaves the system (what it has seen of the ground truth is kept).
    fn leave(&mut self) {
        if let Some(mut p) = self.probe.take() {
            p.poll();
            self.truths.append(&mut p.truths);
        }
    }

    /// Waits for the run's end (stops it after `timeout`): the supervisor's exit code, what
    /// it left in /dev/shm, the run's ground truth.
    fn finish(mut self, timeout: Duration) -> anyhow::Result<Finished> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.supervisor.try_wait()? {
                self.leave();
                return Ok((
                    status.code(),
                    runtime::leftovers(&self.prefix),
                    std::mem::take(&mut self.truths),
                ));
            }
            let ended = self
                .probe
                .as_ref()
                .and_then(|p| p.supervisor)
                .is_some_and(|s| {
                    matches!(s.safety_state(), Ok(SafetyState::Done | SafetyState::Fault))
                });
            if ended {
                // leave before the supervisor checks what is left
                self.leave();
            }
            if Instant::now() >= end
                && let Some(p) = self.probe.as_mut()
            {
                let _ = p.command(
                    ControlRequest::new(Request::Stop, None),
                    Duration::from_secs(1),
                );
            }
            if let Some(p) = self.probe.as_mut() {
                p.watch(Duration::from_millis(5));
            } else {
                std::thread::sleep(Duration::from_millis(5));
            }
            if Instant::now() >= end + Duration::from_secs(20) {
                let _ = self.supervisor.kill();
                bail!("the supervisor of `{}` did not stop", self.prefix);
            }
        }
    }
}

/// How a run of the suite ended: the supervisor's exit code, what was left in /dev/shm, the
/// ground truth of its cycles.
type Finished = (Option<i32>, Vec<String>, Vec<crate::TruthRow>);

/// Waits until the supervisor's status says `state`; the time it was seen.
/// The system's safety state as its newest status says (init before one).
fn state_of(p: &Probe) -> SafetyState {
    p.supervisor.map_or(SafetyState::Init, |s| {
        s.safety_state().unwrap_or(SafetyState::Init)
    })
}

fn wait_state(p: &mut Probe, state: SafetyState, timeout: Duration) -> Option<u64> {
    p.watch_until(timeout, |p| {
        p.supervisor.is_some_and(|s| s.safety_state() == Ok(state))
    })
    .then(monotonic_ns)
}

fn request(kind: FaultKind, muscle: u8, rate: f64, param: f64, duration_ms: u32) -> FaultRequest {
    FaultRequest {
        kind: kind.code(),
        muscle,
        rate,
        param,
        duration_ms,
        seed: 20_141_014,
    }
}

/// kill -9 of a restartable process: the supervisor sees it die, restarts it, the run goes on.
fn kill_restart(sys: &mut System, name: &str) -> anyhow::Result<Row> {
    let mut row = Row::new(
        &format!("kill -9 {name}"),
        "detected, restarted after its backoff, the run goes on",
    );
    let c0 = sys.cycle();
    let p = sys.probe();
    let (pid, at) = p.signal(name, Signal::SIGKILL)?;
    let back = p.watch_until(Duration::from_secs(5), |p| {
        p.new_pid_beat(name, pid, at).is_some()
    });
    let died = p
        .event_after(at, |e| {
            ProcessName::parse(name).is_some_and(|n| e.is(EventKind::Died, n))
        })
        .map(|e| e.time_ns);
    row.detection_ms = died.map(|t| ms(at, t));
    row.recovery_ms = p.new_pid_beat(name, pid, at).map(|b| ms(at, b.received_ns));
    // a restarted controller continues with the adaptive weights of the one before it: its
    // first published weights come within its take-over window and are of the same size
    let before = p.weights.iter().rev().find(|w| w.pid == pid).copied();
    if name == "controller" {
        p.watch_until(Duration::from_secs(3), |p| {
            p.weights.iter().any(|w| w.pid != pid && w.received_ns > at)
        });
    }
    p.watch(Duration::from_millis(500));
    let state = state_of(p);
    row.ok = back && died.is_some() && state == SafetyState::Running;
    let mut weights = String::new();
    if name == "controller" {
        let after = p
            .weights
            .iter()
            .find(|w| w.pid != pid && w.received_ns > at)
            .copied();
        let restarted_ns = p.new_pid_beat(name, pid, at).map(|b| b.received_ns);
        let (taken, text) = took_over_weights(before, after, restarted_ns);
        row.ok &= taken;
        weights = format!("; {text}");
    }
    row.outcome = format!(
        "{}{weights}; {}",
        if back { "restarted" } else { "not restarted" },
        state.name().to_owned()
    );
    let c1 = sys.cycle();
    row.window = Some((c0, c1));
    Ok(row)
}

/// Whether a restarted controller took over its predecessor's weights: its first published
/// weights came well within its 1 s take-over window (a controller that found none publishes
/// only after it) and its muscle networks, which forget slowly, kept at least half their norm.
fn took_over_weights(
    before: Option<WeightsSeen>,
    after: Option<WeightsSeen>,
    restarted_ns: Option<u64>,
) -> (bool, String) {
    match (before, after) {
        (Some(b), Some(a)) => {
            let soon = restarted_ns.is_some_and(|r| a.received_ns.saturating_sub(r) < 800_000_000);
            let kept = b.muscle_norm > 0.0 && a.muscle_norm >= 0.5 * b.muscle_norm;
            (
                soon && kept,
                format!(
                    "adaptive weights {}: muscle networks' norm {:.3} before the kill, {:.3} after (joint {:.3}, {:.3})",
                    if soon && kept {
                        "taken over"
                    } else {
                        "not taken over"
                    },
                    b.muscle_norm,
                    a.muscle_norm,
                    b.joint_norm,
                    a.joint_norm
                ),
            )
        }
        (None, _) => (false, "no adaptive weights seen before the kill".to_owned()),
        (_, None) => (
            false,
            "the restarted controller published no adaptive weights".to_owned(),
        ),
    }
}

/// A stall of `name` that must be ridden through (no safe stop).
fn stall_ride_through(sys: &mut System, name: &str, stall: Duration) -> anyhow::Result<Row> {
    let mut row = Row::new(
        &format!("{name} stalled {} ms (SIGSTOP)", stall.as_millis()),
        "ridden through: references held, no safe stop",
    );
    let c0 = sys.cycle();
    let p = sys.probe();
    let late_before: u64 = late_inputs(p);
    let at = p.stall(name, stall)?;
    p.watch(Duration::from_millis(500));
    let state = state_of(p);
    let late = late_inputs(p).saturating_sub(late_before);
    row.ok = state == SafetyState::Running && p.state_after(at, SafetyState::SafeStop).is_none();
    row.detection_ms = None;
    row.recovery_ms = Some(stall.as_secs_f64() * 1e3);
    row.outcome = format!(
        "{}; muscle nodes ran {late} cycles on held references",
        state.name().to_owned()
    );
    let c1 = sys.cycle();
    row.window = Some((c0, c1));
    Ok(row)
}

/// The newest heartbeat of every muscle node heard after `since_ns`.
fn newest_muscle_beats(p: &Probe, since_ns: u64) -> Vec<&shared_types::Heartbeat> {
    let mut newest: Vec<&shared_types::Heartbeat> = Vec::new();
    for b in p.heartbeats.iter().filter(|b| b.received_ns > since_ns) {
        if b.beat.name().starts_with("muscle-node-") {
            match newest.iter_mut().find(|n| n.name() == b.beat.name()) {
                Some(n) => *n = &b.beat,
                None => newest.push(&b.beat),
            }
        }
    }
    newest
}

/// Of the muscle nodes heard since `since_ns`, how many do not run CFC's force law (by their
/// newest heartbeat), and how many were heard.
fn muscle_laws(p: &Probe, since_ns: u64) -> (usize, usize) {
    let newest = newest_muscle_beats(p, since_ns);
    (newest.iter().filter(|b| b.law != 0).count(), newest.len())
}

/// Cycles the muscle nodes ran on late references, summed over their newest heartbeats.
fn late_inputs(p: &Probe) -> u64 {
    newest_muscle_beats(p, 0)
        .iter()
        .map(|b| b.late_inputs)
        .sum()
}

/// A bus fault at `rate` for `d`: every hit frame rejected (or, lost, counted), loop stable.
fn bus_fault(
    sys: &mut System,
    kind: FaultKind,
    rate: f64,
    param: f64,
    d: Duration,
) -> anyhow::Result<Row> {
    let label = match kind {
        FaultKind::BusFlip if param > 1.0 => format!(
            "CAN frames with {param:.0} bits flipped, {:.0} % of frames",
            rate * 100.0
        ),
        FaultKind::BusFlip => format!("CAN bit flips, {:.0} % of frames", rate * 100.0),
        FaultKind::BusDrop => format!("CAN frames lost, {:.0} %", rate * 100.0),
        FaultKind::BusDelay => format!("CAN frames {param:.0} ms late, {:.0} %", rate * 100.0),
        FaultKind::BusDuplicate => format!("CAN frames doubled, {:.0} %", rate * 100.0),
        FaultKind::BusInsert => format!(
            "well-formed CAN frames inserted (valid CRC and MAC, counter beyond the delta), {:.0} % of frames",
            rate * 100.0
        ),
        _ => format!("CAN frames replayed, {:.0} %", rate * 100.0),
    };
    let mut row = Row::new(
        &format!("{label}, {} s", d.as_secs_f64()),
        match kind {
            FaultKind::BusDrop => {
                "lost frames counted (alive counters), missing commands held, loop stable"
            }
            FaultKind::BusFlip => "every hit frame rejected (CRC) and counted, loop stable",
            FaultKind::BusInsert => {
                "every inserted frame rejected (alive counter out of sequence) and counted, the sender's own taken, loop stable"
            }
            _ => "stale or repeated frames rejected and counted, loop stable",
        },
    );
    let c0 = sys.cycle();
    let p = sys.probe();
    let counts = |p: &Probe| {
        let b = p.bus_status.unwrap_or_default();
        let d = p.driver_status.last().copied().unwrap_or_default();
        [
            b.rejected_crc
                + b.rejected_length
                + b.rejected_unknown
                + b.rejected_repeated
                + b.rejected_stale
                + b.rejected_future
                + b.rejected_sequence
                + b.rejected_mac
                + b.rejected_malformed,
            d.rejected_frames,
            b.rejected_crc + b.rejected_length + b.rejected_malformed + d.rejected_corrupt,
            b.lost,
            d.frames_faulted,
        ]
    };
    p.watch(Duration::from_millis(150));
    let before = counts(p);
    let at = p.inject(request(kind, 0, rate, param, d.as_millis() as u32))?;
    p.watch(d + Duration::from_millis(400));
    let after = counts(p);
    let [gw, drv, corrupt, lost, hit] = std::array::from_fn(|i| after[i] - before[i]);
    let state = state_of(p);
    let stable = state == SafetyState::Running && p.any_state_after(at).is_none();
    row.ok = stable
        && hit > 0
        && match kind {
            // every corrupted frame is rejected where it arrives (by its CRC)
            FaultKind::BusFlip => corrupt == hit,
            FaultKind::BusDrop => lost > 0,
            // one inserted frame per hit, each rejected where it arrives (its counter), none
            // of the senders' own frames with them, nothing taken for lost
            FaultKind::BusInsert => gw + drv == hit && lost == 0,
            // a late frame is stale, a double or a replay repeated or stale where it arrives;
            // the figures are reported, the judgement is the loop's stability
            _ => true,
        };
    row.detection_ms = Some(0.0);
    row.recovery_ms = Some(d.as_secs_f64() * 1e3);
    row.outcome = format!(
        "{hit} frames hit; rejected: {gw} by the gateway, {drv} by the drivers ({corrupt} corrupted); {lost} seen lost; {}",
        state.name().to_owned()
    );
    let c1 = sys.cycle();
    row.window = Some((c0, c1));
    Ok(row)
}

/// The gateway's rejected inputs so far, from its newest heartbeat.
fn gateway_rejections(p: &Probe) -> u64 {
    p.heartbeats
        .iter()
        .rev()
        .find(|b| b.beat.name() == "can-gateway")
        .map_or(0, |b| b.beat.rejected_inputs)
}

/// An impostor of a running muscle node: nothing of it is taken, the run goes on.
fn impostor_ride_through(sys: &mut System, name: &str, d: Duration) -> anyhow::Result<Row> {
    let mut row = Row::new(
        &format!(
            "an impostor beats for {name} and commands its muscle at 24 V for {} s",
            d.as_secs_f64()
        ),
        "its commands dropped by the gateway and its heartbeats by the supervisor (the transport names the sender, not the payload); the run goes on",
    );
    let c0 = sys.cycle();
    let prefix = sys.prefix.clone();
    let p = sys.probe();
    let pid = p.pid_of(name, Duration::from_millis(500))?;
    p.watch(Duration::from_millis(150));
    let rejected_before = gateway_rejections(p);
    let at = monotonic_ns();
    let who = name.to_owned();
    let impostor = std::thread::spawn(move || crate::impersonate(&prefix, &who, pid, 24.0, d));
    p.watch(d + Duration::from_millis(300));
    let sent = impostor
        .join()
        .map_err(|_| anyhow::anyhow!("the impostor thread panicked"))??;
    let dropped = gateway_rejections(p) - rejected_before;
    // the supervisor tells of a sender once: a row run again (`watched`) finds its words
    // from the first run, for the same sender (the impostor runs in this process)
    let target = ProcessName::parse(name);
    let told = p
        .event_after(at, |e| {
            target.is_some_and(|n| e.is(EventKind::Impostor, n))
                && e.detail().starts_with("a heartbeat for")
        })
        .or_else(|| {
            let sender = format!("from pid {}", std::process::id());
            p.event_after(0, |e| {
                target.is_some_and(|n| e.is(EventKind::Impostor, n)) && e.detail().contains(&sender)
            })
        })
        .map(|e| e.text.clone());
    let state = state_of(p);
    // the gateway says so (in the system's log): the processes' stderr is the supervisor's
    let muscle = name.trim_start_matches("muscle-node-");
    let gateway_said = std::fs::read_to_string(sys.out.join("supervisor.err"))
        .unwrap_or_default()
        .lines()
        .find(|l| l.contains(&format!("a command for muscle {muscle} from")))
        .map(str::to_owned);
    // iceoryx2 serves a subscriber's publishers in turn and the gateway stops receiving once
    // a cycle's commands are complete: most of the impostor's samples are lost to its full
    // buffer (the oldest go), the rest are rejected; none is taken
    row.ok = state == SafetyState::Running
        && sys.probe().any_state_after(at).is_none()
        && told.is_some()
        && sent.commands > 0
        && dropped > 0
        && gateway_said.is_some();
    row.detection_ms = Some(0.0);
    row.recovery_ms = Some(d.as_secs_f64() * 1e3);
    row.outcome = format!(
        "{} heartbeats and {} commands sent; the gateway rejected {dropped} of them (the rest lost to its full buffer) and said: {}; the supervisor said: {}; {}",
        sent.heartbeats,
        sent.commands,
        gateway_said
            .as_deref()
            .map_or("nothing", |l| l.trim_start_matches("can-gateway: ")),
        told.as_deref().unwrap_or("nothing"),
        state.name()
    );
    row.window = Some((c0, sys.cycle()));
    Ok(row)
}

/// The goal for every driver at 0 V after the gateway's loss: 5 ms, as the drivers' own
/// cycles (1 kHz).
const CUT_GOAL_DRIVER_CYCLES: u64 = 5;

/// How many of the drivers' own cycles passed from the last command frame to the cut of the
/// last driver, as the drivers report it after `since_ns`.
fn driver_cycles_to_cut(p: &Probe, since_ns: u64) -> Option<u64> {
    p.all_cut_since(since_ns)
        .map(|d| d.all_cut_step.saturating_sub(d.last_command_step))
}

/// A fault the system must answer with a safe stop; cleared, then resumed.
fn safe_stop_and_resume(
    sys: &mut System,
    label: &str,
    expected: &str,
    inject: impl FnOnce(&mut Probe) -> anyhow::Result<u64>,
    pretension_n: &[f64],
    faulty: Option<usize>,
) -> anyhow::Result<Row> {
    let mut row = Row::new(label, expected);
    let c0 = sys.cycle();
    let p = sys.probe();
    let at = inject(p)?;
    let stopped = wait_state(p, SafetyState::SafeStop, Duration::from_secs(3));
    let event = p.state_after(at, SafetyState::SafeStop).cloned();
    row.detection_ms = event.as_ref().map(|e| ms(at, e.time_ns));
    // a resume while the fault lasts (200 ms into the safe stop) is refused, with its cause
    p.watch(Duration::from_millis(200));
    let early = p.command(
        ControlRequest::new(Request::Resume, None),
        Duration::from_secs(1),
    )?;
    let early_text = shared_types::field_text(&early.text).to_owned();
    // the passive state: every muscle at its pretension (taken 700 ms into the safe stop,
    // while the faults of 1 s still last)
    p.watch(Duration::from_millis(500));
    let passive_at = passive_worst(p, pretension_n, faulty);
    let passive = passive_at.map(|w| w.1);
    p.watch(Duration::from_millis(500));
    // resume: refused while the cause lasts, so asked again
    let (resumed, refusal) = resume_within(p, Duration::from_secs(4))?;
    row.recovery_ms = resumed.map(|t| ms(at, t));
    row.own_stop_until = Some(resumed.unwrap_or(u64::MAX));
    let rejoined = rejoin(p, resumed);
    let state = state_of(p);
    row.ok = stopped.is_some()
        && !early.accepted
        && resumed.is_some()
        && rejoined.is_some()
        && state == SafetyState::Running
        && passive.is_some_and(|e| e < PASSIVE_BOUND_N);
    row.outcome = format!(
        "{}; a resume during the fault {}; passive: forces within {} of the pretension; {}",
        event.map_or_else(|| "no safe stop".to_owned(), |e| e.text),
        if early.accepted {
            "accepted".to_owned()
        } else {
            format!("refused ({early_text})")
        },
        passive_at.map_or_else(|| "-".to_owned(), |(i, e)| format!("{e:.1} N (muscle {i})")),
        if resumed.is_some() {
            format!("resumed; {}", rejoined_text(rejoined))
        } else {
            format!("not resumed: {refusal}")
        }
    );
    let c1 = sys.cycle();
    row.window = Some((c0, c1));
    Ok(row)
}

/// Asks the supervisor to resume until it accepts, for up to `timeout`: when it accepted
/// (monotonic ns), or its last refusal.
fn resume_within(p: &mut Probe, timeout: Duration) -> anyhow::Result<(Option<u64>, String)> {
    let mut refusal = String::new();
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        let r = p.command(
            ControlRequest::new(Request::Resume, None),
            Duration::from_secs(1),
        )?;
        if r.accepted {
            return Ok((Some(monotonic_ns()), refusal));
        }
        shared_types::field_text(&r.text).clone_into(&mut refusal);
        p.watch(Duration::from_millis(200));
    }
    Ok((None, refusal))
}

/// How many times a row is run again when the host stood still during it and it did not go
/// as stated (or only the host explains it): the freeze kept it from testing its fault alone,
/// so it is tried once more, and the second run is judged (both runs are said).
const HOST_RETRIES: usize = 1;

/// How many resumes settle a system that the host stops again while it rejoins.
const SETTLE_RESUMES: usize = 4;

/// Runs one row of a start that goes on after it, with the host watched over it ([`watched_once`]);
/// a row the host stood still in and that did not go as stated on its own is run once more
/// ([`HOST_RETRIES`]), and the second run is the one judged.
fn watched(
    watch: &HostWatch,
    sys: &mut System,
    mut f: impl FnMut(&mut System) -> anyhow::Result<Row>,
) -> anyhow::Result<Row> {
    let mut row = watched_once(watch, sys, &mut f)?;
    for _ in 0..HOST_RETRIES {
        // the host stood still during the row: whatever came of it, the row did not test its
        // fault alone
        let froze = row
            .host
            .is_some_and(|h| h.stood_still_for(host::FREEZE_BOUND_MS));
        if !row.host_explained && (row.ok || !froze) {
            break;
        }
        let first = row.outcome.clone();
        row = watched_once(watch, sys, &mut f)?;
        row.outcome = format!("{} (run again: its first run {first})", row.outcome);
    }
    Ok(row)
}

/// Runs one row with the host watched over it; then settles: a system left in a safe stop is
/// resumed (and rejoins the trajectory) before the next row, so one row's outcome never decides
/// the next ones', and the row is judged against its host ([`host::judge`]).
fn watched_once(
    watch: &HostWatch,
    sys: &mut System,
    f: &mut impl FnMut(&mut System) -> anyhow::Result<Row>,
) -> anyhow::Result<Row> {
    let mark = watch.mark();
    let mut row = f(sys)?;
    let p = sys.probe();
    p.poll();
    let mut resumed_after = None;
    let mut resumes = 0;
    while state_of(p) == SafetyState::SafeStop && resumes < SETTLE_RESUMES {
        let tried = watch.mark();
        // give the cause its clearing (a window of sensors, a restarted process's first beat)
        let (resumed, refusal) = resume_within(p, Duration::from_secs(6))?;
        let rejoined = rejoin(p, resumed);
        resumes += 1;
        let again = if resumes > 1 {
            format!(" ({resumes} resumes: the host stood still while it rejoined)")
        } else {
            String::new()
        };
        resumed_after = Some(match (resumed, rejoined) {
            (Some(_), Some(_)) => format!("resumed before the next row{again}"),
            (Some(_), None) => format!("resumed before the next row, then stopped again{again}"),
            (None, _) => format!("not resumed before the next row: {refusal}"),
        });
        // stopped again: resumed again only when the host stood still meanwhile
        let host_stopped_it = watch
            .since(tried.earlier_by(host::FREEZE_SURFACES_WITHIN_MS * 1_000_000))
            .stood_still_for(host::FREEZE_BOUND_MS);
        if rejoined.is_some() || resumed.is_none() || !host_stopped_it {
            break;
        }
    }
    let seen = watch.since(mark.earlier_by(host::FREEZE_SURFACES_WITHIN_MS * 1_000_000));
    // a safe stop the row's fault does not state: in a row that rides its fault through, any;
    // in one that states a safe stop, one after its own resume
    let after = AfterRow {
        safe_stop: p
            .state_after(
                row.own_stop_until.unwrap_or(mark.at_ns),
                SafetyState::SafeStop,
            )
            .map(|e| e.text.clone()),
        running_again: state_of(p) == SafetyState::Running,
    };
    let verdict = host::judge(row.ok, &seen, &after);
    if let Some(text) = &resumed_after {
        row.outcome = format!("{}; {text}", row.outcome);
    }
    if verdict == Verdict::HostExplained {
        row.expected = format!("{}; {}", row.expected, host::stated_for_freeze(&seen));
        row.outcome = format!(
            "{}; {}: {}",
            row.outcome,
            host::describe(&seen),
            after.safe_stop.as_deref().unwrap_or("-")
        );
        row.host_explained = true;
        // judged on the forces over the freeze and the resume too
        row.window = row.window.map(|(a, _)| (a, sys.cycle()));
    }
    row.ok = verdict != Verdict::NotAsStated;
    row.host = Some(seen);
    Ok(row)
}

/// The cycles of the starts that go on from row to row: ten minutes, more than any host makes
/// the rows and the resumes that settle them last (a host that stands still every few
/// seconds stops the system each time). Start 1 is stopped after its last row, start 2 ends
/// in its last row's fault.
const RUN_UNTIL_STOPPED_CYCLES: u64 = 600_000;

/// How far from its pretension a muscle may be in the passive state: the arm settles under
/// gravity on compliant tendons, so the force controllers chase a moving length for a while;
/// a muscle still tracking the run would be tens of newtons away.
const PASSIVE_BOUND_N: f64 = 15.0;

/// After a resume the controller rejoins the trajectory from the sagged arm over 1.875 s per
/// rad of sag ([`trajectory::Rejoin`]); a row waits for that and half a second more (at least
/// 1 s, at most 8 s), so that the next fault starts from a tracking arm and the catch-up is
/// this row's, and checks that the system still runs then.
const REJOIN_SETTLE_S: f64 = 0.5;

/// After a resume at `resumed` (monotonic ns): the wait above; the estimated error at its end,
/// or `None` when the system stopped again.
fn rejoin(p: &mut Probe, resumed: Option<u64>) -> Option<f64> {
    let t = resumed?;
    // |vec(Q^-1 Q_d)| = sin(angle / 2): the angle is at most pi times it
    let sag_rad = p
        .estimated_error
        .map_or(0.0, |(_, e)| std::f64::consts::PI * e);
    let wait_s =
        (1.875 * sag_rad / trajectory::Rejoin::PEAK_RATE_RAD_S + REJOIN_SETTLE_S).clamp(1.0, 8.0);
    p.watch(Duration::from_secs_f64(wait_s));
    (state_of(p) == SafetyState::Running && p.state_after(t, SafetyState::SafeStop).is_none())
        .then(|| p.estimated_error.map_or(f64::NAN, |e| e.1))
}

fn rejoined_text(rejoined: Option<f64>) -> String {
    rejoined.map_or_else(
        || "stopped again while rejoining the trajectory".to_owned(),
        |e| format!("rejoined the trajectory (estimated error then {e:.3} rad)"),
    )
}

/// The largest |force - pretension| of the muscles whose sensors read valid (None: no data).
/// The muscle farthest from its pretension, and how far.
fn passive_worst(p: &Probe, pretension_n: &[f64], faulty: Option<usize>) -> Option<(usize, f64)> {
    let s = p.last_sensors?;
    let mut worst = (0, 0.0f64);
    for (i, pre) in pretension_n.iter().enumerate() {
        if faulty == Some(i) {
            continue;
        }
        let m = &s.muscles[i];
        if m.valid && m.force_n.is_finite() && m.force_n.abs() < 500.0 {
            let e = (m.force_n - pre).abs();
            if e > worst.1 {
                worst = (i, e);
            }
        }
    }
    Some(worst)
}

/// The worst tracking error and largest true force of each row's window, from the simulated
/// robot's ground truth (`/truth`, as the probe saw it). A window the truth does not cover
/// whole is said in the row's outcome.
fn score(rows: &mut [Row], truths: &[crate::TruthRow], robot: &Robot, traj: &Trajectory) {
    let has_elbow = robot.elbow.is_some();
    let dt = robot.driver.cycle_s;
    let by_cycle: Vec<(u64, f64, f64)> = truths
        .iter()
        .map(|t| {
            let [w, x, y, z] = t.shoulder_wxyz;
            let truth = Configuration {
                shoulder: UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z)),
                elbow_rad: t.elbow_rad,
            };
            let r = traj.sample(t.cycle as f64 * dt).restricted(has_elbow);
            (t.cycle, joint_error(&truth, &r.alpha).norm(), t.max_force_n)
        })
        .collect();
    let bound = FORCE_TOLERANCE
        * robot
            .muscles
            .iter()
            .map(|m| m.force_max_n)
            .fold(0.0, f64::max);
    for row in rows {
        let Some((a, b)) = row.window else { continue };
        let (mut e, mut f, mut seen) = (0.0f64, 0.0f64, 0u64);
        for &(c, err, force) in &by_cycle {
            if c >= a && c <= b {
                e = e.max(err);
                f = f.max(force);
                seen += 1;
            }
        }
        row.worst_error_rad = e;
        row.worst_force_n = f;
        let cycles = b.saturating_sub(a) + 1;
        if seen < cycles {
            row.outcome = format!(
                "{} (the ground truth of {seen} of its {cycles} cycles seen)",
                row.outcome
            );
        }
        if f > bound {
            row.ok = false;
            row.outcome = format!(
                "{}; a true muscle force of {f:.1} N, beyond {bound:.0} N",
                row.outcome
            );
        }
    }
}

/// How far past `force_max_n` a row's worst true force may be: a muscle's own law never
/// drives it past (its force ceiling), but the arm's motion, driven by the others and by
/// gravity, stretches a tendon a little further than its motor unwinds at once.
const FORCE_TOLERANCE: f64 = 1.05;

/// The host's watch has room for this long a suite (about 5 minutes here).
const SUITE_ROOM_S: u64 = 1200;

/// Runs every fault; progress on stderr.
///
/// # Errors
/// A system that does not start, or a process to signal that is not there.
pub fn run(cfg: &SuiteConfig, progress: &indicatif::ProgressBar) -> anyhow::Result<Vec<Row>> {
    let robot = Robot::from_file(&cfg.robot)?;
    let traj = Trajectory::from_file(&cfg.trajectory)?;
    let pretension: Vec<f64> = robot.muscles.iter().map(|m| m.pretension_n).collect();
    let mut rows = Vec::new();
    // the host watched beside every row (room for the suite's length, generously)
    let (watch, warnings) = HostWatch::on_every_cpu(SUITE_ROOM_S);
    for w in warnings {
        progress.println(format!("anthrob-fault suite: the host's watch: {w}"));
    }

    // 1: independent faults the run rides through or recovers from
    progress.set_message("start 1: restarts, stalls, bus faults, hogs");
    let mut sys = System::start(cfg, "a", Some(RUN_UNTIL_STOPPED_CYCLES))?;
    let mut a = Vec::new();
    for name in ["muscle-node-3", "controller", "observer", "planner"] {
        a.push(watched(&watch, &mut sys, |sys| kill_restart(sys, name))?);
        progress.inc(1);
    }
    a.push(watched(&watch, &mut sys, |sys| {
        stall_ride_through(sys, "controller", Duration::from_millis(50))
    })?);
    progress.inc(1);
    for (kind, rate, param) in [
        (FaultKind::BusFlip, 0.01, 0.0),
        // several bits at once (a burst): still every hit frame rejected by its CRC
        (FaultKind::BusFlip, 0.01, 5.0),
        (FaultKind::BusDrop, 0.01, 0.0),
        (FaultKind::BusDelay, 0.01, 3.0),
        (FaultKind::BusDuplicate, 0.01, 0.0),
        (FaultKind::BusInsert, 0.01, 0.0),
    ] {
        a.push(watched(&watch, &mut sys, |sys| {
            bus_fault(sys, kind, rate, param, Duration::from_secs(1))
        })?);
        progress.inc(1);
    }
    a.push(watched(&watch, &mut sys, |sys| {
        let mut row = Row::new(
            "motion capture dropout 300 ms",
            "ridden through: the observer predicts from the last frame",
        );
        let c0 = sys.cycle();
        let p = sys.probe();
        let at = p.inject(request(FaultKind::MocapDropout, 0, 0.0, 0.0, 300))?;
        p.watch(Duration::from_millis(800));
        let state = state_of(p);
        row.ok = state == SafetyState::Running && p.any_state_after(at).is_none();
        row.recovery_ms = Some(300.0);
        state.name().clone_into(&mut row.outcome);
        row.window = Some((c0, sys.cycle()));
        Ok(row)
    })?);
    progress.inc(1);
    a.push(watched(&watch, &mut sys, |sys| {
        let mut row = Row::new(
            "CPU hog: 2 busy threads for 2 s",
            "ridden through (the real-time processes have priority where permitted)",
        );
        let c0 = sys.cycle();
        let hog = std::thread::spawn(|| crate::hog(2, Duration::from_secs(2)));
        let freeze = cfg.freeze_in_hog.map(|d| {
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_secs(1));
                crate::freeze(d)
            })
        });
        let p = sys.probe();
        let at = monotonic_ns();
        p.watch(Duration::from_millis(2200));
        let _ = hog.join();
        if let Some(f) = freeze {
            f.join()
                .map_err(|_| anyhow::anyhow!("the freeze's thread panicked"))??;
        }
        let state = state_of(p);
        row.ok = state == SafetyState::Running && p.any_state_after(at).is_none();
        row.recovery_ms = Some(2000.0);
        state.name().clone_into(&mut row.outcome);
        row.window = Some((c0, sys.cycle()));
        Ok(row)
    })?);
    progress.inc(1);
    a.push(watched(&watch, &mut sys, |sys| {
        impostor_ride_through(sys, "muscle-node-3", Duration::from_secs(1))
    })?);
    progress.inc(1);
    // last of this start: the arm is thrown off by replays (docs/FAULTS.md), and what follows
    // a fault in its window would be charged to it
    a.push(watched(&watch, &mut sys, |sys| {
        bus_fault(sys, FaultKind::BusReplay, 0.01, 0.0, Duration::from_secs(1))
    })?);
    progress.inc(1);
    let out_a = sys.out.clone();
    let (code, left, truths) = sys.finish(Duration::from_secs(1))?;
    score(&mut a, &truths, &robot, &traj);
    rows.extend(a);
    rows.push(clean_row("run 1 ends", code, 0, &out_a, &left)?);

    // 2: faults that end in a safe stop, each resumed
    progress.set_message("start 2: safe stops and resumes");
    let mut sys = System::start(cfg, "b", Some(RUN_UNTIL_STOPPED_CYCLES))?;
    let mut b = Vec::new();
    let sensor = |kind: FaultKind, muscle: u8, param: f64, d: u32| {
        move |p: &mut Probe| p.inject(request(kind, muscle, 0.0, param, d))
    };
    b.push(watched(&watch, &mut sys, |sys| safe_stop_and_resume(
        sys,
        "muscle 5's force sensor reads NaN for 1 s",
        "rejected and counted; beyond 10 of the window's 100 cycles a safe stop; resumed once the window is clean",
        sensor(FaultKind::SensorNan, 5, 0.0, 1000),
        &pretension,
        Some(5),
    ))?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        safe_stop_and_resume(
            sys,
            "muscle 2's force sensor reads 900 N for 1 s",
            "out of range: rejected and counted; a safe stop; resumed when clear",
            sensor(FaultKind::SensorRange, 2, 900.0, 1000),
            &pretension,
            Some(2),
        )
    })?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        safe_stop_and_resume(
            sys,
            "muscle 4's sensors stuck for 1 s",
            "a force that stops moving is rejected after 50 cycles; a safe stop; resumed",
            sensor(FaultKind::SensorStuck, 4, 0.0, 1000),
            &pretension,
            Some(4),
        )
    })?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| safe_stop_and_resume(
        sys,
        "CAN frames lost, 50 %, 1 s",
        "degraded, not dead: the sensor streams' windowed supervision (10 lost or rejected of 100 cycles) raises the alarm, a safe stop; resumed once the window is clean",
        |p: &mut Probe| p.inject(request(FaultKind::BusDrop, 0, 0.5, 0.0, 1000)),
        &pretension,
        None,
    ))?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        safe_stop_and_resume(
            sys,
            "motion capture dropout 1 s",
            "beyond 500 ms the observer's alarm: a safe stop; resumed",
            sensor(FaultKind::MocapDropout, 0, 0.0, 1000),
            &pretension,
            None,
        )
    })?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| safe_stop_and_resume(
        sys,
        "controller stalled 800 ms (SIGSTOP)",
        "references held; beyond 500 ms without a heartbeat (or with references 500 ms old) the muscles' pretension and a safe stop; resumed",
        |p: &mut Probe| p.stop_for("controller", Duration::from_millis(800)),
        &pretension,
        None,
    ))?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        let prefix = sys.prefix.clone();
        let mut impostor = None;
        let mut row = safe_stop_and_resume(
            sys,
            "muscle-node-6 stopped 1 s (SIGSTOP) while an impostor beats for it and commands its muscle at 24 V",
            "the impostor's heartbeats are not the node's: a safe stop (its stall, or the arm's error first), no resume while the node is silent; its commands are dropped: its muscle not driven; resumed",
            |p: &mut Probe| {
                let pid = p.pid_of("muscle-node-6", Duration::from_millis(500))?;
                let at = p.stop_for("muscle-node-6", Duration::from_secs(1))?;
                p.track_spindles(at + 100_000_000, at + 1_000_000_000);
                impostor = Some(std::thread::spawn(move || {
                    crate::impersonate(&prefix, "muscle-node-6", pid, 24.0, Duration::from_secs(1))
                }));
                Ok(at)
            },
            &pretension,
            Some(6),
        )?;
        let sent = impostor
            .map(std::thread::JoinHandle::join)
            .transpose()
            .map_err(|_| anyhow::anyhow!("the impostor thread panicked"))?
            .transpose()?
            .unwrap_or_default();
        // while the node is stopped, from 100 ms in (past the hold, the arm's fall begun):
        // its muscle at 0 V moves no more than the passive ones; at the impostor's 24 V its
        // spindle would wind on for the whole second
        let travel = sys.probe().spindle_travel(pretension.len());
        let others = travel
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 6)
            .map(|(_, t)| *t)
            .fold(0.0, f64::max);
        row.ok &= travel[6] <= others.max(0.1);
        row.ok &= sent.commands > 0;
        row.outcome = format!(
            "{}; the impostor sent {} heartbeats and {} commands; while the node was stopped its muscle's spindle moved {:.2} rad, the others' at most {others:.2} rad",
            row.outcome, sent.heartbeats, sent.commands, travel[6]
        );
        Ok(row)
    })?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        let mut hog = None;
        let row = safe_stop_and_resume(
            sys,
            "a SCHED_FIFO 70 busy thread on CPU 0 for 1 s (above everything there)",
            "the processes pinned to CPU 0 get no CPU (the supervisor moves to CPU 1): beyond 500 ms without their heartbeats a safe stop; its muscle nodes wake passive (they slept through the stall); resumed",
            |_: &mut Probe| {
                let at = monotonic_ns();
                hog = Some(crate::hog_fifo(0, 70, Duration::from_secs(1))?);
                Ok(at)
            },
            &pretension,
            None,
        )?;
        if let Some(h) = hog {
            let _ = h.join();
        }
        Ok(row)
    })?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| safe_stop_and_resume(
        sys,
        "simulated robot silent 1 s (SIGSTOP): no sensor frames",
        "the muscle nodes reject the missing sensors: a safe stop; the gateway reports the lost bus after 500 ms; resumed",
        |p: &mut Probe| p.stop_for("sim", Duration::from_secs(1)),
        &pretension,
        None,
    ))?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        let mut row = Row::new(
            "safe-stop request, controller switch to cfc, resume",
            "every muscle at its pretension; the controller restarted with CFC, every muscle node on CFC's force law; resumed",
        );
        let c0 = sys.cycle();
        let p = sys.probe();
        let at = monotonic_ns();
        let stop = p.command(
            ControlRequest::new(Request::SafeStop, None),
            Duration::from_secs(1),
        )?;
        let stopped = wait_state(p, SafetyState::SafeStop, Duration::from_secs(1));
        row.detection_ms = stopped.map(|t| ms(at, t));
        p.watch(Duration::from_millis(1200));
        let passive = passive_worst(p, &pretension, None).map(|w| w.1);
        let old = p.pid_of("controller", Duration::from_millis(500))?;
        let switch = p.command(
            ControlRequest::new(Request::SwitchController, Some(ControllerKind::Cfc)),
            Duration::from_secs(1),
        )?;
        let switched = p.watch_until(Duration::from_secs(5), |p| {
            p.new_pid_beat("controller", old, at).is_some() && muscle_laws(p, at).0 == 0
        });
        let (not_on_cfc, nodes) = muscle_laws(p, at);
        p.watch(Duration::from_millis(300));
        let resume = p.command(
            ControlRequest::new(Request::Resume, None),
            Duration::from_secs(1),
        )?;
        let t = monotonic_ns();
        row.recovery_ms = Some(ms(at, t));
        row.own_stop_until = Some(if resume.accepted { t } else { u64::MAX });
        let rejoined = rejoin(p, resume.accepted.then_some(t));
        let s = p.supervisor;
        let state = s.map_or(SafetyState::Init, |s| {
            s.safety_state().unwrap_or(SafetyState::Init)
        });
        let controller = s.map_or(0, |s| s.controller);
        // what follows the resume is the new law's rejoin of the trajectory: a second safe
        // stop is reported and fails the row
        let again = p.state_after(t, SafetyState::SafeStop).map(|e| e.text.clone());
        row.ok = stop.accepted
            && stopped.is_some()
            && switch.accepted
            && switched
            && resume.accepted
            && rejoined.is_some()
            && controller == 0
            && nodes == pretension.len()
            && not_on_cfc == 0
            && passive.is_some_and(|e| e < PASSIVE_BOUND_N);
        row.outcome = format!(
            "passive within {} N of the pretension; switch: {}; {} of {nodes} muscle nodes on CFC's force law; resume {}; then {}",
            passive.map_or_else(|| "-".to_owned(), |e| format!("{e:.1}")),
            shared_types::field_text(&switch.text),
            nodes - not_on_cfc,
            if resume.accepted {
                format!("accepted, {}", rejoined_text(rejoined))
            } else {
                "refused".to_owned()
            },
            again.unwrap_or_else(|| state.name().to_owned())
        );
        row.window = Some((c0, sys.cycle()));
        Ok(row)
    })?);
    progress.inc(1);
    b.push(watched(&watch, &mut sys, |sys| {
        // a muscle node stopped beyond its heartbeat's timeout: a safe stop; going on, it
        // does not carry on from before the stall it slept through
        let stall = Duration::from_secs(2);
        let stopped_at = std::cell::Cell::new(None);
        let mut row = safe_stop_and_resume(
            sys,
            "muscle-node-3 stalled 2 s (SIGSTOP)",
            "beyond 500 ms without a heartbeat a safe stop; going on, the node holds its muscle passive (it slept through the stall) until the resume; resumed",
            |p: &mut Probe| {
                let at = p.stall("muscle-node-3", stall)?;
                stopped_at.set(Some(at));
                Ok(at)
            },
            &pretension,
            None,
        )?;
        let p = sys.probe();
        let went_on = stopped_at
            .get()
            .filter(|&at| p.event_after(at, |e| e.is(EventKind::Stalled, ProcessName::muscle_node(3))).is_some())
            .map(|at| at + stall.as_nanos() as u64);
        let first_after = |since: u64| {
            p.heartbeats
                .iter()
                .find(|b| b.received_ns > since && b.beat.name() == "muscle-node-3")
        };
        // the node's first heartbeat after the stall says it slept through it
        let cont = went_on;
        let said = cont
            .and_then(first_after)
            .map(|b| b.beat.alarm() == Ok(Alarm::Stalled));
        let max_v = cont.map(|t| {
            p.driver_status
                .iter()
                .filter(|d| d.time_ns >= t && d.time_ns < t + 500_000_000)
                .map(|d| d.max_abs_voltage_v)
                .fold(0.0, f64::max)
        });
        row.ok &= went_on.is_some() && said == Some(true);
        row.outcome = format!(
            "{}; its first heartbeat after: {}; largest voltage in the 500 ms after {}",
            row.outcome,
            match said {
                Some(true) => "stalled",
                Some(false) => "no alarm",
                None => "none",
            },
            max_v.map_or_else(|| "-".to_owned(), |v| format!("{v:.1} V"))
        );
        Ok(row)
    })?);
    progress.inc(1);
    {
        // what a restartable process that keeps dying escalates to
        let mut row = Row::new(
            "muscle-node-1 killed 6 times within a minute",
            "restarted 5 times (the budget), then a fault: the system stops",
        );
        let c0 = sys.cycle();
        let p = sys.probe();
        let at = monotonic_ns();
        let mut fault_at = None;
        for _ in 0..6 {
            let Ok((pid, t)) = p.signal("muscle-node-1", Signal::SIGKILL) else {
                break;
            };
            p.watch_until(Duration::from_secs(3), |p| {
                p.new_pid_beat("muscle-node-1", pid, t).is_some()
                    || p.supervisor
                        .is_some_and(|s| s.safety_state() == Ok(SafetyState::Fault))
            });
            if let Some(e) = p.state_after(at, SafetyState::Fault) {
                fault_at = Some(e.time_ns);
                break;
            }
        }
        if fault_at.is_none() {
            p.watch(Duration::from_millis(200));
            fault_at = p.state_after(at, SafetyState::Fault).map(|e| e.time_ns);
        }
        row.detection_ms = fault_at.map(|t| ms(at, t));
        row.ok = fault_at.is_some()
            && p.event_after(at, |e| {
                e.is_state(SafetyState::Fault) && e.detail().contains("restart budget spent")
            })
            .is_some();
        row.outcome = p
            .state_after(at, SafetyState::Fault)
            .map_or_else(|| "no fault".to_owned(), |e| e.text.clone());
        row.window = Some((c0, sys.cycle()));
        b.push(row);
        progress.inc(1);
    }
    let out_b = sys.out.clone();
    let (code, left, truths) = sys.finish(Duration::from_secs(10))?;
    score(&mut b, &truths, &robot, &traj);
    rows.extend(b);
    rows.push(clean_row("run 2 ends (fault)", code, 1, &out_b, &left)?);

    // 3: the gateway killed: the drivers cut, the system faults
    progress.set_message("start 3: the gateway killed");
    let mut sys = System::start(cfg, "c", Some(40_000))?;
    {
        let mut row = Row::new(
            "kill -9 can-gateway",
            "the drivers' watchdogs cut the voltage; the supervisor faults and stops the system",
        );
        let c0 = sys.cycle();
        let p = sys.probe();
        let (_, at) = p.signal("can-gateway", Signal::SIGKILL)?;
        let cut = p.watch_until(Duration::from_secs(2), |p| p.all_cut_since(at).is_some());
        // and the supervisor's answer, which may come after the cut
        p.watch_until(Duration::from_secs(2), |p| {
            p.state_after(at, SafetyState::Fault).is_some()
        });
        let cut_ns = p.all_cut_since(at).map(|d| d.all_cut_ns);
        let fault_at = p.state_after(at, SafetyState::Fault).map(|e| e.time_ns);
        row.detection_ms = fault_at.map(|t| ms(at, t));
        row.recovery_ms = cut_ns.map(|t| ms(at, t));
        let last_command = p.all_cut_since(at).map(|d| d.last_command_ns);
        // the goal (5 ms) on the robot's own clock: the wall clock is the VM's, which stalls
        let driver_cycles = driver_cycles_to_cut(p, at);
        row.ok =
            cut && fault_at.is_some() && driver_cycles.is_some_and(|n| n <= CUT_GOAL_DRIVER_CYCLES);
        row.outcome = format!(
            "every driver at 0 V {} driver cycles after the last command frame (wall clock: {} after the kill, {} after the last command frame); {}",
            driver_cycles.map_or_else(|| "-".to_owned(), |n| n.to_string()),
            cut_ns.map_or_else(|| "-".to_owned(), |t| format!("{:.1} ms", ms(at, t))),
            cut_ns
                .zip(last_command)
                .map_or_else(|| "-".to_owned(), |(t, c)| format!("{:.1} ms", ms(c, t))),
            p.state_after(at, SafetyState::Fault)
                .map_or_else(|| "no fault".to_owned(), |e| e.text.clone())
        );
        row.window = Some((c0, c0 + 100));
        rows.extend(end_faulted_run(sys, row, "run 3", &robot, &traj)?);
        progress.inc(1);
    }

    // 3b: the gateway stopped: the cycle stops, the drivers cut, the system faults
    progress.set_message("start 3b: the gateway stalled");
    let mut sys = System::start(cfg, "g", Some(40_000))?;
    {
        let mut row = Row::new(
            "can-gateway stalled 1 s (SIGSTOP)",
            "the drivers' watchdogs cut the voltage; beyond 500 ms without a heartbeat the supervisor faults (the cycle cannot go on from where it stopped) and stops the system",
        );
        let c0 = sys.cycle();
        let p = sys.probe();
        let at = p.stall("can-gateway", Duration::from_secs(1))?;
        p.watch_until(Duration::from_secs(2), |p| {
            p.state_after(at, SafetyState::Fault).is_some()
        });
        let cut_ns = p.all_cut_since(at).map(|d| d.all_cut_ns);
        let fault = p.state_after(at, SafetyState::Fault).cloned();
        row.detection_ms = fault.as_ref().map(|e| ms(at, e.time_ns));
        row.recovery_ms = cut_ns.map(|t| ms(at, t));
        let driver_cycles = driver_cycles_to_cut(p, at);
        row.ok = cut_ns.is_some()
            && driver_cycles.is_some_and(|n| n <= CUT_GOAL_DRIVER_CYCLES)
            && fault.is_some()
            && p.event_after(at, |e| {
                e.is(EventKind::Stalled, ProcessName::of(ProcessKind::Gateway))
            })
            .is_some();
        row.outcome = format!(
            "every driver at 0 V {} driver cycles after the last command frame (wall clock: {} after the stop); {}",
            driver_cycles.map_or_else(|| "-".to_owned(), |n| n.to_string()),
            cut_ns.map_or_else(|| "-".to_owned(), |t| format!("{:.1} ms", ms(at, t))),
            fault.map_or_else(|| "no fault".to_owned(), |e| e.text)
        );
        row.window = Some((c0, c0 + 100));
        rows.extend(end_faulted_run(sys, row, "run 3b", &robot, &traj)?);
        progress.inc(1);
    }

    // 3c: the supervisor killed alone: nothing runs on unwatched
    progress.set_message("start 3c: the supervisor killed");
    let mut sys = System::start(cfg, "s", Some(40_000))?;
    {
        let mut row = Row::new(
            "kill -9 supervisor",
            "its processes see its death at their next wake: every muscle node passive (supervisor lost), then every process ends and every driver cuts (recovery column: all ended)",
        );
        let c0 = sys.cycle();
        let sup = sys.supervisor.id();
        let p = sys
            .probe
            .as_mut()
            .context("a probe while the system runs")?;
        let mut pids: Vec<(String, u32)> = Vec::new();
        for b in p.heartbeats.iter().rev() {
            let name = b.beat.name().to_owned();
            if !pids.iter().any(|(n, _)| *n == name) {
                pids.push((name, b.beat.pid));
            }
        }
        let nodes = pids
            .iter()
            .filter(|(n, _)| n.starts_with("muscle-node"))
            .count();
        let at = monotonic_ns();
        kill(Pid::from_raw(sup.cast_signed()), Signal::SIGKILL)
            .context("kill -9 of the supervisor")?;
        let alive = |pid: u32| runtime::shell::parent_of(pid).is_some();
        let passive_heard = |p: &Probe| {
            p.heartbeats
                .iter()
                .filter(|b| b.received_ns >= at && b.beat.alarm() == Ok(Alarm::SupervisorLost))
                .map(|b| b.beat.pid)
                .collect::<std::collections::BTreeSet<_>>()
        };
        let passive = p.watch_until(Duration::from_secs(1), |p| passive_heard(p).len() >= nodes);
        let passive_ns = passive.then(monotonic_ns);
        let ended = p.watch_until(Duration::from_secs(5), |_| {
            pids.iter().all(|(_, pid)| !alive(*pid))
        });
        let ended_ns = ended.then(monotonic_ns);
        let cut_ns = p.all_cut_since(at).map(|d| d.all_cut_ns);
        let _ = sys.supervisor.wait();
        row.detection_ms = passive_ns.map(|t| ms(at, t));
        row.recovery_ms = ended_ns.map(|t| ms(at, t));
        row.ok = passive && ended && cut_ns.is_some() && nodes > 0;
        row.outcome = format!(
            "{} of {nodes} muscle nodes said supervisor lost; {} of {} processes ended; every driver at 0 V {} after the kill",
            passive_heard(p).len(),
            pids.iter().filter(|(_, pid)| !alive(*pid)).count(),
            pids.len(),
            cut_ns.map_or_else(|| "-".to_owned(), |t| format!("{:.1} ms", ms(at, t))),
        );
        row.window = Some((c0, c0 + 100));
        let prefix = sys.prefix.clone();
        sys.leave();
        let mut s = vec![row];
        score(&mut s, &sys.truths, &robot, &traj);
        rows.extend(s);
        // what the killed supervisor left: removed by the next start (run 4 shows it)
        let _ = runtime::clean_dead_nodes(&prefix);
        runtime::remove_management_file_if_alone(&prefix);
        progress.inc(1);
    }

    // 4: the whole system killed, then started over its stale shared memory
    progress.set_message("start 4: kill -9 of everything, start again");
    let sys = System::start(cfg, "d", Some(40_000))?;
    {
        let mut row = Row::new(
            "kill -9 of the whole system, then a new start",
            "the new start removes the dead processes' shared memory and runs",
        );
        let prefix = sys.prefix.clone();
        let pgid = sys.supervisor.id();
        drop(sys.probe);
        let mut supervisor = sys.supervisor;
        nix::sys::signal::killpg(
            nix::unistd::Pid::from_raw(pgid.cast_signed()),
            Signal::SIGKILL,
        )
        .context("kill -9 of the system's process group")?;
        let _ = supervisor.wait();
        std::thread::sleep(Duration::from_millis(200));
        let stale = runtime::leftovers(&prefix).len();
        let t0 = Instant::now();
        let out = cfg.out.join("d2");
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out)?;
        let second = Command::new(cfg.bin_dir.join("supervisor"))
            .arg("--deployment")
            .arg(&cfg.deployment)
            .arg("--robot")
            .arg(&cfg.robot)
            .args(["--prefix", &prefix, "--mode", "realtime", "--no-table"])
            .args(["--cycles", "2000"])
            .arg("--bin-dir")
            .arg(&cfg.bin_dir)
            .arg("--out")
            .arg(&out)
            .output()
            .context("starting the supervisor again")?;
        let stdout = String::from_utf8_lossy(&second.stdout);
        let removed = stdout
            .lines()
            .find(|l| l.contains("removed the stale resources of"))
            .map(str::to_owned);
        let left = runtime::leftovers(&prefix);
        row.recovery_ms = Some(t0.elapsed().as_secs_f64() * 1e3);
        row.ok = stale > 0 && removed.is_some() && second.status.success() && left.is_empty();
        row.outcome = format!(
            "{stale} files left by the killed run; {}; second run {}; {} files left after it",
            removed.as_deref().map_or("nothing removed", |l| {
                l.split_once("supervisor: ").map_or(l, |(_, said)| said)
            }),
            if second.status.success() {
                "completed"
            } else {
                "failed"
            },
            left.len()
        );
        runtime::remove_management_file_if_alone(&prefix);
        rows.push(row);
        progress.inc(1);
    }
    Ok(rows)
}

/// The number of faults [`run`] measures (for a progress bar).
pub const FAULTS: u64 = 31;

/// The end of a system started for one fault that ends it: the run is waited for, the row
/// scored on the ground truth (its recovery column the time until every driver is at 0 V), and the
/// shutdown checked (a fault: exit 1).
fn end_faulted_run(
    sys: System,
    row: Row,
    run: &str,
    robot: &Robot,
    traj: &Trajectory,
) -> anyhow::Result<[Row; 2]> {
    let out = sys.out.clone();
    let (code, left, truths) = sys.finish(Duration::from_secs(10))?;
    let mut one = [row];
    score(&mut one, &truths, robot, traj);
    let [mut row] = one;
    row.expected.push_str(" (recovery column: time to 0 V)");
    let end = clean_row(&format!("{run} ends (fault)"), code, 1, &out, &left)?;
    Ok([row, end])
}

/// How the processes of a run may have ended: by themselves (0), with a reason said (1), on
/// the supervisor's SIGTERM before their end (130, interrupted), or killed by the supervisor's
/// or the suite's signal. A panic (101) or a crash is never as stated.
const ENDINGS_AS_STATED: [&str; 5] = ["exit 0", "exit 1", "exit 130", "SIGTERM", "SIGKILL"];

/// The endings of the run's processes (`processes.json` in `out`) that are not as stated.
fn bad_endings(out: &Path) -> anyhow::Result<Vec<String>> {
    let path = out.join("processes.json");
    let report = cores::supervisor::RunReport::from_json(
        &std::fs::read_to_string(&path).with_context(|| path.display().to_string())?,
    )
    .with_context(|| path.display().to_string())?;
    Ok(report
        .endings()
        .into_iter()
        .filter(|(_, how)| !ENDINGS_AS_STATED.contains(how))
        .map(|(name, how)| format!("{name} ({how})"))
        .collect())
}

/// A row for a system's end: the supervisor's exit code is the one its ending gives (0
/// completed, 1 a fault), no process of it panicked or crashed, nothing is left in shared
/// memory.
fn clean_row(
    label: &str,
    code: Option<i32>,
    expected_code: i32,
    out: &Path,
    left: &[String],
) -> anyhow::Result<Row> {
    let mut row = Row::new(
        &format!("{label}: shutdown"),
        &format!(
            "every process stopped (supervisor exit {expected_code}, no panic or crash), no shared memory left"
        ),
    );
    let bad = bad_endings(out)?;
    row.ok = left.is_empty() && code == Some(expected_code) && bad.is_empty();
    row.outcome = format!(
        "supervisor exit {}; {}; {} files left in /dev/shm",
        code.map_or_else(|| "by signal".to_owned(), |c| c.to_string()),
        if bad.is_empty() {
            "every process ended as stated".to_owned()
        } else {
            format!("ended otherwise: {}", bad.join(", "))
        },
        left.len()
    );
    row.worst_error_rad = f64::NAN;
    row.worst_force_n = f64::NAN;
    Ok(row)
}

/// The table as Markdown.
#[must_use]
pub fn markdown(rows: &[Row]) -> String {
    let f = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.1}"));
    let g = |v: f64, p: usize| {
        if v.is_finite() {
            format!("{v:.p$}")
        } else {
            "-".to_owned()
        }
    };
    let mut s = String::from(
        "| fault | stated reaction | detection [ms] | recovery [ms] | worst error [rad] | worst force [N] | host's largest gap [ms] | outcome | as stated |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.fault,
            r.expected,
            f(r.detection_ms),
            f(r.recovery_ms),
            g(r.worst_error_rad, 3),
            g(r.worst_force_n, 0),
            f(r.host.map(|h| h.largest_gap_ms)),
            r.outcome.replace('|', "/"),
            match (r.ok, r.host_explained) {
                (true, false) => "yes",
                (true, true) => "yes, for this host",
                (false, _) => "**no**",
            }
        );
    }
    s
}

/// The goals the issue set, against what was measured.
fn goals(rows: &[Row]) -> String {
    let find = |needle: &str| rows.iter().find(|r| r.fault.contains(needle));
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.1} ms"));
    let kills: Vec<&Row> = rows
        .iter()
        .filter(|r| r.fault.starts_with("kill -9 ") && r.expected.starts_with("detected"))
        .collect();
    let worst = |f: fn(&Row) -> Option<f64>| {
        kills
            .iter()
            .filter_map(|r| f(r))
            .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.max(v))))
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "- kill -9 of a restartable process detected within 20 ms, restarted within 500 ms: worst detection {}, worst restart (first heartbeat of the new process) {}.",
        fmt(worst(|r| r.detection_ms)),
        fmt(worst(|r| r.recovery_ms))
    );
    if let Some(r) = find("stalled 50 ms") {
        let _ = writeln!(
            s,
            "- a 50 ms stall of the controller ridden through without a safe stop: {}.",
            if r.ok { "yes" } else { "**no**" }
        );
    }
    if let Some(r) = find("bit flips") {
        let _ = writeln!(
            s,
            "- 1 % bit flips: every corrupted frame rejected, loop stable: {} ({}).",
            if r.ok { "yes" } else { "**no**" },
            r.outcome
        );
    }
    if let Some(r) = find("kill -9 supervisor") {
        let _ = writeln!(
            s,
            "- supervisor killed: every muscle passive within 100 ms, then every process ended: passive (every node's alarm heard) {}, all ended {} ({}).",
            fmt(r.detection_ms),
            fmt(r.recovery_ms),
            r.outcome
        );
    }
    if let Some(r) = find("muscle-node-3 stalled 2 s") {
        let _ = writeln!(
            s,
            "- a stalled muscle node is a safe stop, and it does not carry on from before the stall: {} ({}).",
            if r.ok { "yes" } else { "**no**" },
            r.outcome
        );
    }
    if let Some(r) = find("kill -9 can-gateway") {
        let _ = writeln!(
            s,
            "- gateway killed: drivers at zero voltage within 5 ms (5 of the drivers' cycles): {} on the wall clock ({}).",
            fmt(r.recovery_ms),
            r.outcome
        );
    }
    s
}

/// docs/FAULTS.md: what the suite is, the goals against the figures, the table.
#[must_use]
pub fn document(rows: &[Row]) -> String {
    let mut s = String::from(
        "# Faults\n\n\
Written by `anthrob-fault suite --table docs/FAULTS.md` (after `cargo build --release --bins`; \
`--bin-dir target/debug` takes the test profile's binaries that `cargo test` builds); \
`cargo test -p system-tests --test faults` runs the same suite and checks every row. \
`--freeze-in-hog-ms 150` emulates a host that freezes under load (every CPU held at the highest \
real-time priority 1 s into the CPU hog's row), for the judgement below.\n\n\
The suite starts the real system six times (supervisor, simulated full arm, 16 processes, \
emulated CAN bus, real time, the paper trajectory with adaptive DSC) and injects each fault with \
the `anthrob-fault` tool: process faults by signal, faults of the physical world (the CAN wire, \
the sensors, the cameras) through the simulated robot. Independent faults share a start; faults \
answered by a safe stop are each resumed; the gateway's death, its stall, the supervisor's death \
and the start over stale shared memory get their own.\n\n\
Columns: *detection* from the injection to the system's first reaction (the supervisor's event, \
or for bus faults the receiving codec, which rejects on arrival); *recovery* from the injection to \
normal operation (a restarted process's first heartbeat, an accepted resume, the end of the \
fault; for the gateway, the time until every driver is at 0 V; for the supervisor's death, \
until every process has ended); *worst error* |Delta q| and \
*worst force* (true muscle force) over the row's own watch (the injection to recovery, or the \
fault's end plus 0.4-0.5 s, and for a resumed row the controller's rejoin of the trajectory \
after it; the next fault starts after it), from the simulated robot's ground truth (`/truth`); \
a row whose worst force is more than 5 % beyond `force_max_n` is not as stated (a muscle's own \
law never drives its force past the bound; the arm's motion can stretch a tendon a little \
further). Times are wall-clock on a 2-vCPU VM that stalls for tens of milliseconds, except where \
a row counts the drivers' own cycles; a row's figures are one run's.\n\n\
*Host's largest gap*: beside every row a thread on each CPU at the highest real-time priority \
sleeps to absolute 1 ms deadlines (`runtime::host_watch`); the longest it went without waking \
is how long the host itself stood still (a hypervisor can hold the whole virtual machine, \
whatever the priorities inside it: about 100 ms when the guest uses both CPUs flat out, on some \
machines of this kind); a row's window starts 1 s before the row, so that a freeze between two \
rows counts for the stop it causes in the second. After every row of a start that goes on, a \
system left in a safe stop is resumed before the next row (again, up to 4 times, while the host \
keeps stopping it). A row that the host stood still in and that did not go as stated (or only \
because of the host) is run once more, and the second run is the one in the table (the first is \
said in its outcome). A row that did not go as its fault states is charged to the host only when \
the host stood still for at least the muscle nodes' stall bound (100 ms: a node whose cycles \
stop that long holds its muscle passive and the system stops safely), the system stopped safely \
and was resumed; such a row says so (*yes, for this host*) and is judged on its forces and its \
resume. Any other failure fails the row.\n\n## Goals\n\n",
    );
    s.push_str(&goals(rows));
    s.push_str("\n## Every fault\n\n");
    s.push_str(&markdown(rows));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_or_a_crash_in_a_run_is_no_shutdown_as_stated() {
        let dir = std::env::temp_dir().join(format!("anthrob-endings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |states: &[&str]| {
            use cores::supervisor::{ProcessCondition, ProcessTable, RunReport};
            let names: Vec<String> = (0..states.len()).map(|i| format!("p{i}")).collect();
            let mut processes = ProcessTable::new(&names, 0).rows().to_vec();
            for (p, s) in processes.iter_mut().zip(states) {
                p.state = ProcessCondition::Exited((*s).to_owned());
            }
            let report = RunReport {
                schema: RunReport::SCHEMA,
                deployment: "deploy/anthrob.toml".into(),
                prefix: "t".into(),
                robot: "r.toml".into(),
                model: "m.json".into(),
                gains: "g.toml".into(),
                trajectory: "t.toml".into(),
                controller: shared_types::ControllerKind::Dsc,
                mode: "realtime".into(),
                bus: "emulated".into(),
                cycles: 1,
                wall_s: 0.0,
                ending: None,
                cleaned_after_stop: Vec::new(),
                leftover_files: Vec::new(),
                processes,
            };
            std::fs::write(dir.join("processes.json"), report.to_json().unwrap()).unwrap();
        };
        write(&ENDINGS_AS_STATED);
        assert!(bad_endings(&dir).unwrap().is_empty());
        let row = clean_row("run", Some(0), 0, &dir, &[]).unwrap();
        assert!(row.ok, "{}", row.outcome);
        // the supervisor's code must be the ending's
        assert!(!clean_row("run", Some(2), 1, &dir, &[]).unwrap().ok);
        write(&["exit 0", "exit 101", "SIGSEGV"]);
        assert_eq!(
            bad_endings(&dir).unwrap(),
            ["p1 (exit 101)", "p2 (SIGSEGV)"]
        );
        let row = clean_row("run", Some(0), 0, &dir, &[]).unwrap();
        assert!(
            !row.ok && row.outcome.contains("exit 101"),
            "{}",
            row.outcome
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
