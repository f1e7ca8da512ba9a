//! `supervisor`: starts every process of a deployment file (`deploy/anthrob.toml`) with its
//! real-time settings, watches their heartbeats, reaps them, and shuts the system down when
//! the run completes, a process fails, or on SIGINT/SIGTERM ([`cores::supervisor`] decides
//! all of it). Before starting, it removes what dead processes of an earlier run of the same
//! prefix left in shared memory; after stopping, it checks that nothing is left. The run's
//! per-process figures go to `OUT/processes.json`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use cores::supervisor::start::{Census, Found, Member, StartCore, StartOutput, judge_feasibility};
use cores::supervisor::{
    Deployment, Ending, ExitStatus, Overrides, RunReport, SupervisorConfig, SupervisorCore,
};
use cores::{Core as _, Level, Log, Output, Signal};
use exit_status::OrBadInput as _;
use nix::sys::signal::{Signal as Sig, kill};
use nix::unistd::Pid;
use runtime::args::ModeArg;
use runtime::{Runtime, monotonic_ns};
use shared_types::{
    ADAPTIVE_WEIGHTS, ControllerKind, HEARTBEAT, Message, SUPERVISOR_CONTROL, SUPERVISOR_EVENTS,
    SUPERVISOR_STATUS, WEIGHTS_CHECKPOINT,
};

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
struct Args {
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
    no_table: bool,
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

fn say(level: Level, text: impl Into<String>) {
    runtime::shell::say(
        "supervisor",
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
fn start_over_remains(prefix: &str) -> anyhow::Result<()> {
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

/// Starts one process with its real-time settings.
fn spawn(p: &cores::supervisor::ProcessSpec, bin: &Path, link: &str) -> std::io::Result<Child> {
    Command::new(bin)
        .args(p.argv())
        .env(runtime::realtime::ENV, p.realtime.to_env())
        // the child watches this supervisor and ends when it is gone
        .env(runtime::shell::SUPERVISOR_ENV, link)
        .spawn()
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(Ending::Completed | Ending::Stopped) => std::process::ExitCode::SUCCESS,
        Ok(Ending::Interrupted) => exit_status::ExitStatus::Interrupted.into(),
        Ok(Ending::Failed(why)) => {
            say(Level::Error, why);
            std::process::ExitCode::FAILURE
        }
        Err(e) => {
            say(Level::Error, format!("error: {e:#}"));
            exit_status::status_of(&e).into()
        }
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

fn run() -> anyhow::Result<Ending> {
    let args: Args = exit_status::parse();
    // results and shared memory are the owner's only
    runtime::owner_only();
    let overrides = Overrides {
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
    };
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
        .map(|p| dep.system.bin_dir.join(&p.binary))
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
                p.name,
                p.realtime.to_env(),
                b.display(),
                p.argv().join(" ")
            );
        }
        return Ok(Ending::Completed);
    }
    // one supervisor per system: a second one is refused before it touches anything
    let _claim = runtime::claim::Claim::take(&dep.system.prefix, "supervisor")?;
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
    say(
        Level::Info,
        format!(
            "the run's folder: {} (its files fixed in {}/)",
            out.display(),
            cores::supervisor::deployment::PINNED_DIR
        ),
    );
    let prefix = dep.system.prefix.clone();

    // what dead processes of an earlier run left behind; a live system is not touched
    start_over_remains(&prefix)?;
    // the wake-up words of an earlier run (harmless, but the new system starts from zero)
    runtime::CycleLatch::remove(&prefix);

    let rt = Runtime::new("supervisor", &prefix)?;
    // the supervisor's status is what every process watches: it runs above the high level,
    // so a loaded machine does not make it look gone
    for w in runtime::realtime::apply(&dep.system.supervisor_realtime()) {
        say(Level::Warn, format!("warning: {w}"));
    }
    // a process started is told the system's cycle of its start
    let link = |system_cycle| {
        runtime::shell::SupervisorLink {
            supervision: dep.system.supervision_by(std::process::id(), system_cycle),
        }
        .to_env()
    };
    // made here, exclusively, before anything is started: its processes only attach to it
    let latch = runtime::CycleLatch::create(&prefix)?;
    // the operator's safe stop that needs no slot of the request port (the latch names this
    // process to `anthrob ctl safe-stop`)
    let safe_stop = runtime::safe_stop::SafeStopSignal::install(&rt)?;
    // who sent a heartbeat or weights is the transport's record, checked by the core
    let mut beats = rt.subscriber_with_senders(HEARTBEAT)?;
    let events = rt.publisher(SUPERVISOR_EVENTS)?;
    let status = rt.publisher(SUPERVISOR_STATUS)?;
    let status_service = rt.service(SUPERVISOR_STATUS)?;
    // requests with who sent them: the system's own processes do not command it
    let control = rt.server_with_senders(SUPERVISOR_CONTROL)?;
    // the controller's adaptive weights, kept for a restarted controller
    let mut weights_in = rt.subscriber_with_senders(ADAPTIVE_WEIGHTS)?;
    let weights_out = rt.publisher(WEIGHTS_CHECKPOINT)?;
    // its core's log lines for recorders, as every shell's
    let log = rt.publisher(shared_types::LOG)?;
    say(
        Level::Info,
        format!(
            "{} processes, prefix {prefix}, {} on {}, {} cycles, {} mode, bus {}",
            dep.processes.len(),
            dep.controller,
            dep.system.robot.display(),
            dep.cycles,
            dep.system.mode,
            dep.system.bus
        ),
    );
    let started = Instant::now();
    let mut core = SupervisorCore::new(SupervisorConfig::of(&dep), monotonic_ns());
    let mut children: Vec<Option<Child>> = (0..core.process_count()).map(|_| None).collect();
    let mut interrupted = false;
    let report = |core: &SupervisorCore, ending: Option<Ending>, removed, left| RunReport {
        schema: RunReport::SCHEMA,
        deployment: dep.file.clone(),
        prefix: prefix.clone(),
        robot: dep.system.robot.clone(),
        model: dep.system.model.clone(),
        gains: dep.system.gains.clone(),
        trajectory: dep.system.trajectory.clone(),
        controller: core.controller(),
        mode: dep.system.mode.clone(),
        bus: dep.system.bus.clone(),
        cycles: dep.cycles,
        wall_s: started.elapsed().as_secs_f64(),
        ending,
        cleaned_after_stop: removed,
        leftover_files: left,
        processes: core.table().rows().to_vec(),
    };
    let report_path = dep.out.join("processes.json");
    // the snapshots while the run goes on: a run killed with everything leaves its last one
    let mut snapshot_failed = false;
    let mut snapshots = runtime::BackgroundWriter::new(&report_path);
    loop {
        if core.snapshot_due(monotonic_ns()) {
            // the latch removed or replaced: a process started now would not hear the system
            core.handle_latch(latch.still_there(), monotonic_ns());
            // another process publishing beside it (one that made the service first)
            core.handle_status_publishers(
                &runtime::senders::publishers(&status_service),
                std::process::id(),
                monotonic_ns(),
            );
            // written by a thread: an fsync on a busy disk takes longer than the processes
            // wait for this loop's status
            let failure = match report(&core, None, Vec::new(), Vec::new()).to_json() {
                Ok(text) => {
                    snapshots.offer(text);
                    snapshots.failure()
                }
                Err(e) => Some(e.to_string()),
            };
            if let Some(e) = failure
                && !std::mem::replace(&mut snapshot_failed, true)
            {
                say(
                    Level::Warn,
                    format!(
                        "warning: {}: {e} (the snapshots stop being said)",
                        report_path.display()
                    ),
                );
            }
        }
        let now = monotonic_ns();
        let until = core.poll_timeout().unwrap_or(u64::MAX);
        // the children's exits are looked for every 2 ms
        std::thread::sleep(Duration::from_nanos(
            until.saturating_sub(now).min(2_000_000),
        ));
        let now = monotonic_ns();
        // a Ctrl-C in the terminal reaches the children too; the core stops the rest
        if !interrupted && !rt.keep_running() {
            interrupted = true;
            core.handle_interrupt(now);
        }
        while let Ok(Some((b, sender))) = beats.receive() {
            core.handle_heartbeat_from(&b, sender, now);
        }
        for (i, c) in children.iter_mut().enumerate() {
            if let Some(child) = c
                && let Ok(Some(exit)) = child.try_wait()
            {
                *c = None;
                core.handle_exit(i, exit_status(exit), now);
            }
        }
        while let Ok(Some((request, sender))) = control.receive() {
            let answer = core.handle_request_from(request.payload(), sender, now);
            let _ = request.send_copy(answer);
        }
        if let Some(from) = safe_stop.take() {
            core.handle_safe_stop_signal(from, now);
        }
        while let Ok(Some((w, sender))) = weights_in.receive() {
            core.handle_weights_from(&w, sender, now);
        }
        if core.poll_timeout().is_some_and(|t| t <= now) {
            core.handle_timeout(now);
        }
        let mut finished = false;
        while let Some(o) = core.poll_output() {
            match o {
                Output::Spawn(i) => {
                    // a restart: the dead process's shared memory, sockets and files first
                    let cleaned = if core.cleans_before_spawn(i) {
                        runtime::clean_dead_nodes(&prefix).map_or_else(
                            |e| {
                                say(Level::Warn, format!("warning: cleaning up: {e}"));
                                Vec::new()
                            },
                            |c| c.removed,
                        )
                    } else {
                        Vec::new()
                    };
                    match spawn(core.process(i), &bins[i], &link(core.system_cycle())) {
                        Ok(child) => {
                            let pid = child.id();
                            children[i] = Some(child);
                            core.handle_spawned(i, pid, &cleaned, monotonic_ns());
                        }
                        Err(e) => core.handle_spawn_failed(
                            i,
                            &format!("{} ({e})", bins[i].display()),
                            monotonic_ns(),
                        ),
                    }
                }
                Output::Signal(i, s) => {
                    if let Some(child) = &children[i] {
                        let sig = match s {
                            Signal::Term => Sig::SIGTERM,
                            Signal::Kill => Sig::SIGKILL,
                        };
                        let _ = kill(Pid::from_raw(child.id().cast_signed()), sig);
                    }
                }
                Output::Publish(Message::SupervisorStatus(s)) => {
                    let _ = status.send_copy(*s);
                }
                Output::Publish(Message::SupervisorEvent(e)) => {
                    let _ = events.send_copy(e);
                }
                Output::Publish(Message::WeightsCheckpoint(w)) => {
                    let _ = weights_out.send_copy(*w);
                }
                Output::StatusPublished => latch.status_published(),
                Output::Log(l) => {
                    runtime::shell::say("supervisor", &l);
                    let _ = log.send_copy(runtime::shell::log_line("supervisor", &l));
                }
                Output::Exit(_) => finished = true,
                _ => {}
            }
        }
        if finished {
            break;
        }
    }
    let ending = core
        .ending()
        .cloned()
        .unwrap_or_else(|| Ending::Failed("the supervisor ended without a reason".into()));
    let wall_s = started.elapsed().as_secs_f64();
    drop((beats, events, status, control, weights_in, weights_out, log));
    drop(status_service);
    drop(rt);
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
    if !args.no_table {
        // a closed terminal loses the table, never the run's report
        let _ = write!(std::io::stdout().lock(), "{}", core.table().render(wall_s));
    }
    let last = report(
        &core,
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
