//! The supervisor's shell: its command line ([`Args`]), the run it plans from the deployment
//! ([`plan`]: the run's folder, its fixed files, the binaries, the feasibility check), the
//! start over an earlier run's remains ([`start_over_remains`]), its host ([`Host`]: the
//! processes it starts and reaps, the operator's requests and signal, the cycle latch, the
//! snapshots of `processes.json`), which the one driver runs with its core
//! ([`cores::supervisor::SupervisorCore`]), and the end ([`finish`]: what is left cleaned
//! up, the table, the report).

use std::collections::VecDeque;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use cores::supervisor::start::{Census, Found, Member, StartCore, StartOutput, judge_feasibility};
use cores::supervisor::{Deployment, Ending, ExitStatus, Overrides, RunReport, SupervisorCore};
use cores::{HostEvent, Level, Log, Nanos, Output, Signal};
use exit_status::OrBadInput as _;
use nix::sys::signal::{Signal as Sig, kill};
use nix::unistd::Pid;
use runtime::args::ModeArg;
use runtime::monotonic_ns;
use runtime::shell::Shell;
use shared_types::{ControlRequest, ControlResponse, ControllerKind, SUPERVISOR_CONTROL};

/// The process's name (and its identity claim's).
pub const NAME: &str = "supervisor";

/// How often the children's exits are looked for.
const REAP_EVERY: Duration = Duration::from_millis(2);

#[derive(Debug, Parser)]
#[command(
    name = "supervisor",
    version,
    about = "Starts, watches and stops every process of a deployment"
)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent flags of a command line"
)]
pub struct Args {
    /// The deployment file: which processes, their arguments, CPUs and priorities.
    #[arg(long, default_value = "deploy/anthrob.toml")]
    deployment: PathBuf,
    /// The run's folder (created; refused when it holds an earlier run): processes.json,
    /// the run's fixed files (run-files/), and what the processes write there. Default: a new
    /// folder results/<UTC date>-<time>-<controller>, with results/latest a link to it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Override the file's iceoryx2 prefix.
    #[arg(long, value_parser = runtime::args::prefix)]
    prefix: Option<String>,
    /// Override the file's robot description.
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Override the file's muscle model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Override the file's gains.
    #[arg(long)]
    gains: Option<PathBuf>,
    /// Override the file's trajectory.
    #[arg(long)]
    trajectory: Option<PathBuf>,
    /// Override the file's controller.
    #[arg(long, value_parser = runtime::args::controller)]
    controller: Option<ControllerKind>,
    /// Override the file's mode.
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// Override the file's bus (emulated, socketcan:IFACE).
    #[arg(long, value_parser = |s: &str| s.parse::<can_bus::BusChoice>().map(|_| s.to_owned()))]
    bus: Option<String>,
    /// Cycles to run (default: the trajectory's duration).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    cycles: Option<u64>,
    /// Override the file's directory of process binaries.
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Check the deployment and print the processes it would start, start nothing.
    #[arg(long)]
    dry_run: bool,
    /// Do not print the per-process table at the end (`anthrob report` prints it).
    #[arg(long)]
    pub no_table: bool,
    /// Wait in Ready, every process up and the gateway holding cycle 0, for a start request
    /// (the dashboard's `s`, `anthrob ctl start`).
    #[arg(long)]
    wait_for_start: bool,
    /// Run a trajectory the robot cannot follow (one that needs more torque somewhere than
    /// the muscles can make within their force bounds, `anthrob validate TRAJECTORY --robot
    /// ROBOT`); without it such a run is refused.
    #[arg(long)]
    allow_infeasible: bool,
}

/// Where the runs go when no `--out` is given.
const RESULTS: &str = "results";

fn exit_status(status: std::process::ExitStatus) -> ExitStatus {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => ExitStatus::Code(c),
        (None, Some(s)) => ExitStatus::Signal(s),
        _ => ExitStatus::Code(-1),
    }
}

pub fn say(level: Level, text: impl Into<String>) {
    runtime::shell::say(
        NAME,
        &Log {
            level,
            text: text.into(),
        },
    );
}

/// The census of the prefix, each live node as `/proc` shows it (for [`StartCore`]).
fn census_of(prefix: &str) -> anyhow::Result<Census> {
    let c = runtime::clean_dead_nodes(prefix)?;
    let found = |pid: Option<u32>| {
        let Some(pid) = pid else { return Found::Live };
        if let Some(link) = runtime::shell::orphaned(pid) {
            Found::Orphan {
                supervisor_pid: link.pid(),
            }
        } else if runtime::shell::parent_of(pid).is_some() && !runtime::shell::exiting(pid) {
            Found::Live
        } else {
            // in its exit: its environment (the supervisor's link) may already be gone
            Found::Ending
        }
    };
    Ok(Census {
        alive: c
            .alive
            .iter()
            .map(|n| Member {
                name: n.name.clone(),
                pid: n.pid,
                found: found(n.pid),
            })
            .collect(),
        removed: c.removed,
        failed: c.failed,
        removed_services: c.removed_services,
    })
}

/// What dead processes of an earlier run left is removed and the remains of a run whose
/// supervisor died are waited for ([`StartCore`] decides); a live system is refused.
pub fn start_over_remains(prefix: &str) -> anyhow::Result<()> {
    let mut start = StartCore::new(prefix);
    loop {
        while let Some(o) = start.poll_output() {
            match o {
                StartOutput::Recount => start.handle_census(census_of(prefix)?, monotonic_ns()),
                StartOutput::Look(pids) => {
                    let left: Vec<u32> = pids
                        .into_iter()
                        .filter(|&pid| {
                            runtime::shell::orphaned(pid).is_some() || runtime::shell::exiting(pid)
                        })
                        .collect();
                    start.handle_left(&left, monotonic_ns());
                }
                StartOutput::Kill(pid) => {
                    let _ = kill(Pid::from_raw(pid.cast_signed()), Sig::SIGKILL);
                }
                StartOutput::Log(l) => runtime::shell::say("supervisor", &l),
                StartOutput::Ready => return Ok(()),
                StartOutput::Refused(why) => bail!(why),
            }
        }
        let Some(at) = start.poll_timeout() else {
            bail!("the start's census stopped without a decision");
        };
        std::thread::sleep(Duration::from_nanos(at.saturating_sub(monotonic_ns())));
        start.handle_timeout(monotonic_ns());
    }
}

/// Whether the deployment's robot can follow its trajectory (said either way); an error
/// (bad input) when it cannot and that is not allowed.
fn feasible_or_allowed(dep: &Deployment, allowed: bool) -> anyhow::Result<()> {
    let s = &dep.system;
    let robot = robot_description::Robot::from_file(&s.robot).bad_input()?;
    let trajectory = trajectory::Trajectory::from_file(&s.trajectory).bad_input()?;
    let model = muscle_model::MuscleModel::load(&s.model).bad_input()?;
    let check = feasibility::check(
        &robot,
        &trajectory,
        &model,
        feasibility::Settings::default(),
    )
    .with_context(|| s.robot.display().to_string())
    .bad_input()?;
    let said = format!(
        "{} for {}: {}",
        s.trajectory.display(),
        s.robot.display(),
        check.summary(&trajectory)
    );
    match judge_feasibility(said, check.feasible(), allowed) {
        Ok(said) => runtime::shell::say("supervisor", &said),
        Err(why) => exit_status::bail_input!("{why}"),
    }
    Ok(())
}

/// The deployment's overrides the command line gives.
fn overrides(args: &Args) -> Overrides {
    Overrides {
        prefix: args.prefix.clone(),
        user_prefix: Some(runtime::user::default_prefix()),
        robot: args.robot.clone(),
        model: args.model.clone(),
        gains: args.gains.clone(),
        trajectory: args.trajectory.clone(),
        controller: args.controller.map(|c| c.name().to_owned()),
        mode: args.mode.map(|m| cores::Mode::from(m).name().to_owned()),
        bus: args.bus.clone(),
        cycles: args.cycles,
        bin_dir: args.bin_dir.clone(),
        start_on_request: args.wait_for_start,
    }
}

/// The core of a recorded run's supervisor, as it made its own: from its command line
/// (`args`), the run's fixed files (`files`: the deployment and the files it names, as
/// [`Deployment::pin`] wrote them) and its start (`anthrob replay`).
///
/// # Errors
/// The fixed files cannot be read or do not make a deployment.
pub fn build(
    args: &Args,
    files: &Path,
    started: &cores::journal::Started,
) -> anyhow::Result<SupervisorCore> {
    use cores::supervisor::deployment::PINNED_FILES;
    let pinned = files.join(PINNED_FILES[0]);
    let text = std::fs::read_to_string(&pinned).with_context(|| pinned.display().to_string())?;
    let overrides = Overrides {
        robot: Some(files.join(PINNED_FILES[1])),
        model: Some(files.join(PINNED_FILES[2])),
        gains: Some(files.join(PINNED_FILES[3])),
        trajectory: Some(files.join(PINNED_FILES[4])),
        ..overrides(args)
    };
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from(RESULTS));
    let dep = Deployment::from_text(&text, &pinned, &overrides, &out)?;
    Ok(SupervisorCore::new(
        cores::supervisor::SupervisorConfig::of(&dep),
        started.time_ns,
    ))
}

/// A run ready to start: its deployment (pinned in its folder), the binary of each process,
/// and the supervisor's identity claim on the system (taken before the folder was made).
#[derive(Debug)]
pub struct Plan {
    pub dep: Deployment,
    pub bins: Vec<PathBuf>,
    pub claim: runtime::claim::Claim,
}

/// Reads and checks the deployment with the command line's overrides, takes the system's
/// identity claim, makes the run's folder and fixes the run's files in it. None for a dry
/// run (the processes it would start are printed).
///
/// # Errors
/// Bad input (exit 2): the deployment, a missing binary, an infeasible trajectory; the
/// claim held by another supervisor; the run's folder.
pub fn plan(args: &Args) -> anyhow::Result<Option<Plan>> {
    let overrides = overrides(args);
    // the run's folder is named once the deployment is known (its controller), and made only
    // for a run (not for a dry run)
    let results = Path::new(RESULTS);
    let stamp = runtime::run_folder::utc_stamp(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs().cast_signed()),
    );
    let planned = |controller: &str| {
        args.out
            .clone()
            .unwrap_or_else(|| results.join(format!("{stamp}-{controller}")))
    };
    let dep = Deployment::load(&args.deployment, &overrides, &planned("default")).bad_input()?;
    let dep = if args.out.is_some() {
        dep
    } else {
        Deployment::load(
            &args.deployment,
            &overrides,
            &planned(dep.controller.name()),
        )
        .bad_input()?
    };
    // what this user may not apply is left out of every process's settings and said once
    let permitted = runtime::realtime::permitted();
    let (dep, left_out) = dep.within(&permitted);
    if let Some(said) = left_out.describe(dep.processes.len()) {
        say(Level::Warn, said);
    }
    let bins: Vec<PathBuf> = dep
        .processes
        .iter()
        .map(|p| dep.system.bin_dir.join(p.binary()))
        .collect();
    let missing: Vec<String> = bins
        .iter()
        .filter(|b| !b.is_file())
        .map(|b| b.display().to_string())
        .collect();
    if !missing.is_empty() {
        return Err(exit_status::bad_input(anyhow::anyhow!(
            "missing binaries: {} (build them: cargo build --release --bins)",
            missing.join(", ")
        )));
    }
    feasible_or_allowed(&dep, args.allow_infeasible)?;
    if args.dry_run {
        for (p, b) in dep.processes.iter().zip(&bins) {
            println!(
                "{:<16} ANTHROB_RT=\"{}\" {} {}",
                p.name.to_string(),
                p.realtime.to_env(),
                b.display(),
                p.argv().join(" ")
            );
        }
        return Ok(None);
    }
    // one supervisor per system: a second one is refused before it touches anything
    let claim = runtime::claim::Claim::take(&dep.system.prefix, NAME)?;
    let out = if let Some(o) = &args.out {
        runtime::run_folder::claim_run_folder(o).bad_input()?;
        o.clone()
    } else {
        let o = runtime::run_folder::new_run_folder(results, &stamp, dep.controller.name())?;
        if let Err(e) = runtime::run_folder::mark_latest(results, &o) {
            say(
                Level::Warn,
                format!(
                    "warning: {}: {e} (the run is in {})",
                    results.join(runtime::run_folder::LATEST).display(),
                    o.display()
                ),
            );
        }
        o
    };
    // the run's files fixed at its start: a restart reads what the run started with
    let (dep, _) = dep
        .pin(&out)
        .with_context(|| format!("fixing the run's files in {}", out.display()))?
        // the pinned deployment is read again from its files: left out again, said above
        .within(&permitted);
    // the run's bus key, which the gateway and the drivers are given (`--bus-key`)
    runtime::bus_key::make(
        &out.join(cores::supervisor::deployment::PINNED_DIR)
            .join(runtime::bus_key::FILE_NAME),
    )
    .bad_input()?;
    say(
        Level::Info,
        format!(
            "the run's folder: {} (its files fixed in {}/)",
            out.display(),
            cores::supervisor::deployment::PINNED_DIR
        ),
    );
    Ok(Some(Plan { dep, bins, claim }))
}

/// What the supervisor's process does for its core beyond its ports: it starts, signals and
/// reaps the processes, answers the operator, takes the signalled safe stop, keeps the cycle
/// latch, and writes the snapshots of `processes.json`. Every event it has goes to the core
/// through the driver, which journals it.
pub struct Host {
    dep: Deployment,
    bins: Vec<PathBuf>,
    children: Vec<Option<Child>>,
    /// Requests taken and not yet answered, oldest first (the core answers in order).
    unanswered: VecDeque<runtime::senders::RequestFrom<ControlRequest, ControlResponse>>,
    events: VecDeque<HostEvent>,
    control: runtime::senders::ServerWithSenders<ControlRequest, ControlResponse>,
    safe_stop: runtime::safe_stop::SafeStopSignal,
    latch: runtime::CycleLatch,
    status_service: runtime::PubSubService<shared_types::SupervisorStatus>,
    snapshots: runtime::BackgroundWriter,
    snapshot_failed: bool,
    report_path: PathBuf,
    started: Instant,
}

impl core::fmt::Debug for Host {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Host").finish_non_exhaustive()
    }
}

impl Host {
    /// Opens what the supervisor holds for the system: the cycle latch (made here,
    /// exclusively, before anything is started: its processes only attach to it), the
    /// signalled safe stop, the request port, the status service's record of its publishers.
    ///
    /// # Errors
    /// A port or the latch cannot be had.
    pub fn open(shell: &Shell, dep: Deployment, bins: Vec<PathBuf>) -> anyhow::Result<Self> {
        let rt = &shell.rt;
        let prefix = &dep.system.prefix;
        let latch = runtime::CycleLatch::create(prefix)?;
        let ports = (|| -> anyhow::Result<_> {
            Ok((
                // the operator's safe stop that needs no slot of the request port (the latch
                // names this process to `anthrob ctl safe-stop`)
                runtime::safe_stop::SafeStopSignal::install(rt)?,
                // requests with who sent them: the system's own processes do not command it
                rt.server_with_senders(SUPERVISOR_CONTROL)?,
                rt.service(shared_types::SUPERVISOR_STATUS)?,
            ))
        })();
        // a start that cannot have its ports leaves no latch behind
        let (safe_stop, control, status_service) = match ports {
            Ok(p) => p,
            Err(e) => {
                drop(latch);
                runtime::CycleLatch::remove(prefix);
                return Err(e);
            }
        };
        let report_path = dep.out.join("processes.json");
        Ok(Self {
            children: (0..dep.processes.len()).map(|_| None).collect(),
            dep,
            bins,
            unanswered: VecDeque::new(),
            events: VecDeque::new(),
            control,
            safe_stop,
            latch,
            status_service,
            // written by a thread: an fsync on a busy disk takes longer than the processes
            // wait for the supervisor's status
            snapshots: runtime::BackgroundWriter::new(&report_path),
            snapshot_failed: false,
            report_path,
            started: Instant::now(),
        })
    }

    /// Starts process `index` as the core has it now; a restart first removes what the dead
    /// process left (its shared memory, sockets and files).
    fn spawn(&mut self, core: &SupervisorCore, index: usize) -> HostEvent {
        let cleaned = if core.cleans_before_spawn(index) {
            match runtime::clean_dead_nodes(&self.dep.system.prefix) {
                Ok(c) => {
                    if !c.removed.is_empty() {
                        say(
                            Level::Info,
                            format!(
                                "before {} starts again: removed the stale resources of {}",
                                core.process(index).name,
                                c.removed.join(", ")
                            ),
                        );
                    }
                    u32::try_from(c.removed.len()).unwrap_or(u32::MAX)
                }
                Err(e) => {
                    say(Level::Warn, format!("warning: cleaning up: {e}"));
                    0
                }
            }
        } else {
            0
        };
        // a process started is told the system's cycle of its start
        let link = runtime::shell::SupervisorLink {
            supervision: self
                .dep
                .system
                .supervision_by(std::process::id(), core.system_cycle()),
        }
        .to_env();
        let (p, bin) = (core.process(index), &self.bins[index]);
        match Command::new(bin)
            .args(p.argv())
            .env(runtime::realtime::ENV, p.realtime.to_env())
            // the child watches this supervisor and ends when it is gone
            .env(runtime::shell::SUPERVISOR_ENV, link)
            .spawn()
        {
            Ok(child) => {
                let pid = child.id();
                self.children[index] = Some(child);
                HostEvent::Spawned {
                    index,
                    pid,
                    cleaned,
                }
            }
            Err(e) => {
                say(Level::Warn, format!("{}: {e}", bin.display()));
                HostEvent::SpawnFailed {
                    index,
                    // an error of no number (none that spawn gives) as EIO
                    errno: e.raw_os_error().unwrap_or(5),
                }
            }
        }
    }

    /// A look at what it holds for the system (told to the core), and the table's snapshot.
    fn look(&mut self, core: &SupervisorCore) {
        // the latch removed or replaced: a process started now would not hear the system
        self.events.push_back(HostEvent::Latch {
            still_there: self.latch.still_there(),
        });
        // another process publishing beside it (one that made the service first)
        for publisher in runtime::senders::publishers(&self.status_service) {
            self.events.push_back(HostEvent::StatusPublisher {
                publisher,
                own: std::process::id(),
            });
        }
        let wall_s = self.started.elapsed().as_secs_f64();
        let failure =
            match RunReport::of(&self.dep, core, wall_s, None, Vec::new(), Vec::new()).to_json() {
                Ok(text) => {
                    self.snapshots.offer(text);
                    self.snapshots.failure()
                }
                Err(e) => Some(e.to_string()),
            };
        if let Some(e) = failure
            && !std::mem::replace(&mut self.snapshot_failed, true)
        {
            say(
                Level::Warn,
                format!(
                    "warning: {}: {e} (the snapshots stop being said)",
                    self.report_path.display()
                ),
            );
        }
    }
}

impl runtime::driver::Wake<SupervisorCore> for Host {
    fn idle(&self) -> Duration {
        REAP_EVERY
    }

    fn wait(&mut self, _core: &SupervisorCore, until: Nanos, _deadline: bool) {
        std::thread::sleep(Duration::from_nanos(until.saturating_sub(monotonic_ns())));
    }

    fn host_event(&mut self, _core: &SupervisorCore) -> Option<HostEvent> {
        if let Some(e) = self.events.pop_front() {
            return Some(e);
        }
        for (index, c) in self.children.iter_mut().enumerate() {
            if let Some(child) = c
                && let Ok(Some(exit)) = child.try_wait()
            {
                *c = None;
                return Some(HostEvent::Exited {
                    index,
                    status: exit_status(exit),
                });
            }
        }
        if let Ok(Some((request, sender))) = self.control.receive() {
            let event = HostEvent::Request {
                request: *request.payload(),
                sender,
            };
            self.unanswered.push_back((request, sender));
            return Some(event);
        }
        self.safe_stop
            .take()
            .map(|from| HostEvent::SafeStopSignal { from })
    }

    fn carry_out(&mut self, core: &SupervisorCore, output: &Output) {
        match *output {
            Output::Spawn(i) => {
                let e = self.spawn(core, i);
                self.events.push_back(e);
            }
            Output::Signal(i, s) => {
                if let Some(child) = &self.children[i] {
                    let sig = match s {
                        Signal::Term => Sig::SIGTERM,
                        Signal::Kill => Sig::SIGKILL,
                    };
                    let _ = kill(Pid::from_raw(child.id().cast_signed()), sig);
                }
            }
            Output::StatusPublished => self.latch.status_published(),
            Output::Answer(a) => {
                if let Some((request, _)) = self.unanswered.pop_front() {
                    let _ = request.send_copy(a);
                }
            }
            Output::Look => self.look(core),
            _ => {}
        }
    }
}

/// After the core's end: what killed processes left is removed and nothing else may be left,
/// the latch goes, the table is printed (unless `no_table`), and the report is written over
/// the last snapshot. Returns how the run ended.
///
/// # Errors
/// The report cannot be written; the remains cannot be counted.
pub fn finish(
    shell: Shell,
    host: Host,
    core: &SupervisorCore,
    no_table: bool,
) -> anyhow::Result<Ending> {
    let ending = core
        .ending()
        .cloned()
        .unwrap_or_else(|| Ending::Failed("the supervisor ended without a reason".into()));
    let wall_s = host.started.elapsed().as_secs_f64();
    let Host {
        dep,
        snapshots,
        report_path,
        control,
        status_service,
        ..
    } = host;
    let prefix = dep.system.prefix.clone();
    drop((control, status_service));
    drop(shell);
    // a killed process leaves its resources: remove them, then check nothing else is left
    let census = runtime::clean_dead_nodes(&prefix)?;
    // every process of the system has stopped: the wake-up words go with it
    runtime::CycleLatch::remove(&prefix);
    // an attached dashboard detaches within 100 ms of the system's last node
    let mut leftovers = runtime::leftovers(&prefix);
    let waiting = Instant::now();
    while !leftovers.is_empty() && waiting.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(20));
        leftovers = runtime::leftovers(&prefix);
    }
    if !no_table {
        // a closed terminal loses the table, never the run's report
        let _ = write!(std::io::stdout().lock(), "{}", core.table().render(wall_s));
    }
    let last = RunReport::of(
        &dep,
        core,
        wall_s,
        Some(ending.clone()),
        census.removed,
        leftovers.clone(),
    );
    // the last snapshot written first, then the report over it
    let _ = snapshots.finish();
    runtime::file_writer::write_atomically(&report_path, &last.to_json()?)
        .with_context(|| report_path.display().to_string())?;
    if !leftovers.is_empty() {
        say(
            Level::Warn,
            format!("warning: left in /dev/shm: {}", leftovers.join(", ")),
        );
    }
    runtime::remove_management_file_if_alone(&prefix);
    Ok(ending)
}
