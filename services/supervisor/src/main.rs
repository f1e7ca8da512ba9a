//! `supervisor`: starts every process of a deployment file (`deploy/anthrob.toml`) with its
//! real-time settings, watches their heartbeats, reaps them, and shuts the system down when
//! the run completes, a process fails, or on SIGINT/SIGTERM. Before starting, it removes what
//! dead processes of an earlier run of the same prefix left in shared memory; after stopping,
//! it checks that nothing is left. The run's per-process figures go to `OUT/processes.json`.

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use runtime::{Runtime, monotonic_ns};
use shared_types::{
    AdaptiveWeights, ControlRequest, ControlResponse, Heartbeat, SupervisorEvent, SupervisorStatus,
    alarm, command, safety, spec, text_field,
};
use supervisor::{
    Decision, Deployment, Event, Overrides, ProcessSpec, ProcessTable, Refusal, RestartTracker,
    SafetyMachine,
};

#[derive(Debug, Parser)]
#[command(
    name = "supervisor",
    about = "Starts, watches and stops every process of a deployment"
)]
struct Args {
    /// The deployment file: which processes, their arguments, CPUs and priorities.
    #[arg(long, default_value = "deploy/anthrob.toml")]
    deployment: PathBuf,
    /// Results folder (created): processes.json, run.json, and what the processes write there.
    #[arg(long, default_value = "results/latest")]
    out: PathBuf,
    /// Override the file's iceoryx2 prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// Override the file's robot description.
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Override the file's muscle model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Override the file's controller (cfc, dsc, ad-jf, ad-mf, ad-jfmf).
    #[arg(long)]
    controller: Option<String>,
    /// Override the file's mode (lockstep, realtime).
    #[arg(long)]
    mode: Option<String>,
    /// Override the file's bus (emulated, socketcan:IFACE).
    #[arg(long)]
    bus: Option<String>,
    /// Cycles to run (default: the trajectory's duration).
    #[arg(long)]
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
    /// (the dashboard's `s`, `anthrob-fault command start`).
    #[arg(long)]
    wait_for_start: bool,
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(s)) => {
            Signal::try_from(s).map_or_else(|_| format!("signal {s}"), |s| s.to_string())
        }
        _ => "unknown".into(),
    }
}

struct Running {
    name: String,
    child: Child,
    done: Option<ExitStatus>,
    restarts: RestartTracker,
    /// When a dead process is due to be started again.
    restart_at: Option<u64>,
    /// Stopped for a controller switch: started again at once, not a failure.
    switching: bool,
}

/// A controller switch (in a safe stop): the controller process is stopped and started again
/// with the new law; the muscle nodes take their law (CFC's or DSC's force controller) from the
/// supervisor's status while safe-stopped, and are started with it from then on.
fn switch_controller(
    dep: &mut Deployment,
    running: &mut [Running],
    state: u8,
    current: u8,
    to: u8,
) -> Result<String, Refusal> {
    let Some(&name) = supervisor::CONTROLLERS.get(usize::from(to)) else {
        return Err(Refusal(format!("unknown controller {to}")));
    };
    if state != safety::SAFE_STOP {
        return Err(Refusal(format!(
            "a controller switch needs a safe stop first (the system is {})",
            safety::name(state)
        )));
    }
    if to == current {
        return Err(Refusal(format!("{name} is already running")));
    }
    for (p, r) in dep.processes.iter_mut().zip(running.iter_mut()) {
        let Some(at) = p.args.iter().position(|a| a == "--controller") else {
            continue;
        };
        if let Some(value) = p.args.get_mut(at + 1) {
            name.clone_into(value);
        }
        if p.name == "controller" {
            r.switching = true;
            signal(r, Signal::SIGTERM);
        }
    }
    name.clone_into(&mut dep.system.controller);
    Ok(format!(
        "switching to {name}: resume when the controller is up"
    ))
}

fn signal(r: &Running, s: Signal) {
    if r.done.is_none() {
        let _ = kill(Pid::from_raw(r.child.id().cast_signed()), s);
    }
}

/// Starts one process with its real-time settings.
fn spawn(p: &ProcessSpec, bin: &std::path::Path) -> anyhow::Result<Child> {
    Command::new(bin)
        .args(&p.args)
        .env(runtime::realtime::ENV, p.realtime.to_env())
        .spawn()
        .with_context(|| format!("starting {} ({})", p.name, bin.display()))
}

/// The event log on `supervisor_events` (and nothing else: what matters is printed too).
struct EventLog {
    publisher:
        iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, SupervisorEvent, ()>,
    seq: u64,
}

impl EventLog {
    fn say(&mut self, text: &str) {
        self.seq += 1;
        let _ = self.publisher.send_copy(SupervisorEvent {
            seq: self.seq,
            time_ns: monotonic_ns(),
            text: text_field(text),
        });
    }
}

/// Publishes the status and counts it in the cycle latch (the muscle nodes look into the
/// status service only when the count has moved).
fn publish_status(
    publisher: &iceoryx2::port::publisher::Publisher<
        iceoryx2::prelude::ipc::Service,
        SupervisorStatus,
        (),
    >,
    latch: &runtime::CycleLatch,
    table: &ProcessTable,
    safety_state: u8,
    reason: &str,
    controller: u8,
    events: u64,
) {
    let now = monotonic_ns();
    let (processes, process_count) = table.statuses(now);
    let _ = publisher.send_copy(SupervisorStatus {
        time_ns: now,
        safety_state,
        reason: text_field(reason),
        controller,
        events,
        process_count,
        processes,
    });
    latch.status_published();
}

/// Why the run ended.
#[derive(Debug, PartialEq, Eq)]
enum Ending {
    Completed,
    Interrupted,
    /// A stop request.
    Stopped,
    Failed(String),
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(Ending::Completed | Ending::Stopped) => std::process::ExitCode::SUCCESS,
        Ok(Ending::Interrupted) => std::process::ExitCode::from(130),
        Ok(Ending::Failed(why)) => {
            eprintln!("supervisor: {why}");
            std::process::ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("supervisor: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run() -> anyhow::Result<Ending> {
    let args = Args::parse();
    // results and shared memory are the owner's only
    runtime::owner_only();
    let overrides = Overrides {
        prefix: args.prefix.clone(),
        robot: args.robot.clone(),
        model: args.model.clone(),
        controller: args.controller.clone(),
        mode: args.mode.clone(),
        bus: args.bus.clone(),
        cycles: args.cycles,
        bin_dir: args.bin_dir.clone(),
        start_on_request: args.wait_for_start,
    };
    let mut dep = Deployment::load(&args.deployment, &overrides, &args.out)?;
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
        bail!(
            "missing binaries: {} (build them: cargo build --release --bins)",
            missing.join(", ")
        );
    }
    if args.dry_run {
        for (p, b) in dep.processes.iter().zip(&bins) {
            println!(
                "{:<16} ANTHROB_RT=\"{}\" {} {}",
                p.name,
                p.realtime.to_env(),
                b.display(),
                p.args.join(" ")
            );
        }
        return Ok(Ending::Completed);
    }
    std::fs::create_dir_all(&dep.out).with_context(|| dep.out.display().to_string())?;
    let prefix = dep.system.prefix.clone();

    // what dead processes of an earlier run left behind; a live system is not touched
    let mut census = runtime::clean_dead_nodes(&prefix)?;
    // dashboards and tools (fault injection) attach to a system and leave with it; they are
    // no system of their own
    census
        .alive
        .retain(|n| !n.starts_with("tui-") && !n.starts_with("tool-"));
    if !census.alive.is_empty() {
        bail!(
            "a system with prefix `{prefix}` is running (nodes {}): stop it or use another --prefix",
            census.alive.join(", ")
        );
    }
    if !census.removed.is_empty() {
        println!(
            "supervisor: removed the stale resources of {} dead processes of an earlier run ({})",
            census.removed.len(),
            census.removed.join(", ")
        );
    }
    for f in &census.failed {
        eprintln!("supervisor: warning: could not clean up {f}");
    }
    // the wake-up words of an earlier run (harmless, but the new system starts from zero)
    runtime::CycleLatch::remove(&prefix);

    let rt = Runtime::new("supervisor", &prefix)?;
    let latch = runtime::CycleLatch::open(&prefix)?;
    let beats = rt.subscriber::<Heartbeat>(spec("heartbeat").context("heartbeat spec")?)?;
    let mut log = EventLog {
        publisher: rt.publisher::<SupervisorEvent>(spec("supervisor_events").context("spec")?)?,
        seq: 0,
    };
    let status = rt.publisher::<SupervisorStatus>(spec("supervisor_status").context("spec")?)?;
    let control =
        rt.server::<ControlRequest, ControlResponse>(spec("supervisor_control").context("spec")?)?;
    // the controller's adaptive weights, kept for a restarted controller
    let weights_in = rt.subscriber::<AdaptiveWeights>(spec("adaptive_weights").context("spec")?)?;
    let weights_out =
        rt.publisher::<AdaptiveWeights>(spec("weights_checkpoint").context("spec")?)?;
    let mut kept_weights: Option<Box<AdaptiveWeights>> = None;
    let names = dep.names();
    let mut table = ProcessTable::new(&names, 500_000_000);
    let mut running: Vec<Running> = Vec::new();
    let started = Instant::now();
    println!(
        "supervisor: {} processes, prefix {prefix}, {} on {}, {} cycles, {} mode, bus {}",
        dep.processes.len(),
        dep.system.controller,
        dep.system.robot.display(),
        dep.cycles,
        dep.system.mode,
        dep.system.bus
    );
    let mut machine = SafetyMachine::new(dep.start_on_request);
    log.say(&format!("state init: {}", machine.reason()));
    for (p, bin) in dep.processes.iter().zip(&bins) {
        let child = spawn(p, bin)?;
        table.on_spawn(&p.name, child.id(), monotonic_ns());
        running.push(Running {
            name: p.name.clone(),
            child,
            done: None,
            restarts: RestartTracker::default(),
            restart_at: None,
            switching: false,
        });
    }
    let mut controller_index = supervisor::CONTROLLERS
        .iter()
        .position(|c| *c == dep.system.controller)
        .unwrap_or(0) as u8;
    let policy = dep.system.restart_policy();
    let startup = Duration::from_millis(dep.system.startup_timeout_ms);
    let mut last_status = 0u64;
    // a transition is said, logged and published at once (the muscle nodes act on it)
    let take = |machine: &mut SafetyMachine,
                event: Event,
                log: &mut EventLog,
                table: &ProcessTable,
                controller: u8|
     -> Result<(), Refusal> {
        if let Some(t) = machine.on(event)? {
            let text = format!("state {}: {}", safety::name(t.to).to_lowercase(), t.reason);
            if t.to == safety::FAULT {
                eprintln!("supervisor: {text}");
            } else {
                println!("supervisor: {text}");
            }
            log.say(&text);
            publish_status(&status, &latch, table, t.to, &t.reason, controller, log.seq);
        }
        Ok(())
    };
    let ending = loop {
        std::thread::sleep(Duration::from_millis(2));
        // first: a Ctrl-C in the terminal reaches the children too, and their exits are then
        // not failures
        if !rt.keep_running() {
            break Ending::Interrupted;
        }
        let now = monotonic_ns();
        while let Ok(Some(b)) = beats.receive() {
            if table.on_heartbeat(&b, now) && b.alarm != alarm::NONE {
                let _ = take(
                    &mut machine,
                    Event::Alarm {
                        process: b.name().to_owned(),
                        what: alarm::name(b.alarm),
                    },
                    &mut log,
                    &table,
                    controller_index,
                );
            }
        }
        if machine.state() == safety::INIT {
            let not_up = table.not_up();
            if not_up.is_empty() {
                let _ = take(
                    &mut machine,
                    Event::AllUp {
                        processes: names.len(),
                        after_ms: started.elapsed().as_millis() as u64,
                    },
                    &mut log,
                    &table,
                    controller_index,
                );
            } else if started.elapsed() > startup {
                let why = format!(
                    "no heartbeat within {} ms from: {}",
                    startup.as_millis(),
                    not_up.join(", ")
                );
                let _ = take(
                    &mut machine,
                    Event::Failed(why.clone()),
                    &mut log,
                    &table,
                    controller_index,
                );
                break Ending::Failed(why);
            }
        }
        for s in table.update(now) {
            eprintln!("supervisor: {s} sends no heartbeats (stalled)");
            log.say(&format!("{s} stalled: no heartbeat for 500 ms"));
        }
        let mut failed = None;
        let mut completed = false;
        let supervised = matches!(
            machine.state(),
            safety::READY | safety::RUNNING | safety::SAFE_STOP
        );
        for (i, r) in running.iter_mut().enumerate() {
            if r.done.is_none()
                && let Ok(Some(exit)) = r.child.try_wait()
            {
                r.done = Some(exit);
                let how = describe(exit);
                let spec = &dep.processes[i];
                if std::mem::take(&mut r.switching) {
                    // replaced by a controller switch: started again at once with its new law
                    table.on_restart_scheduled(&r.name, how);
                    r.restart_at = Some(now);
                } else if spec.completes_run && exit.success() {
                    table.on_exit(&r.name, how);
                    completed = true;
                } else if spec.restart && supervised {
                    match r.restarts.on_death(&policy, now) {
                        Decision::RestartAt(t) => {
                            let text = format!(
                                "{} died ({how}): restart {} in {} ms",
                                r.name,
                                r.restarts.recent(),
                                (t - now) / 1_000_000
                            );
                            eprintln!("supervisor: {text}");
                            log.say(&text);
                            table.on_restart_scheduled(&r.name, how);
                            r.restart_at = Some(t);
                        }
                        Decision::Escalate => {
                            table.on_exit(&r.name, how.clone());
                            failed.get_or_insert(format!(
                                "{} died ({how}) after {} restarts within {} s: restart budget spent",
                                r.name, policy.budget, policy.window_ns / 1_000_000_000
                            ));
                        }
                    }
                } else {
                    table.on_exit(&r.name, how.clone());
                    failed.get_or_insert(format!("{} exited unexpectedly ({how})", r.name));
                }
            }
        }
        for (i, r) in running.iter_mut().enumerate() {
            if let Some(t) = r.restart_at
                && now >= t
            {
                r.restart_at = None;
                // the dead process's shared memory, sockets and files first
                let census = runtime::clean_dead_nodes(&prefix)?;
                let child = spawn(&dep.processes[i], &bins[i])?;
                let pid = child.id();
                table.on_spawn(&r.name, pid, monotonic_ns());
                let text = format!(
                    "{} restarted (pid {pid}; stale resources of {} removed)",
                    r.name,
                    if census.removed.is_empty() {
                        "no node".to_owned()
                    } else {
                        census.removed.join(", ")
                    }
                );
                println!("supervisor: {text}");
                log.say(&text);
                r.child = child;
                r.done = None;
            }
        }
        while let Ok(Some(request)) = control.receive() {
            let req = *request.payload();
            let answer: Result<String, Refusal> = match req.command {
                command::STOP => take(
                    &mut machine,
                    Event::StopRequest,
                    &mut log,
                    &table,
                    controller_index,
                )
                .map(|()| "stopping the system".to_owned()),
                command::SAFE_STOP => take(
                    &mut machine,
                    Event::SafeStopRequest,
                    &mut log,
                    &table,
                    controller_index,
                )
                .map(|()| "safe stop: every muscle at its pretension".to_owned()),
                command::RESUME => {
                    let blocked = table.resume_blocked();
                    take(
                        &mut machine,
                        Event::ResumeRequest { blocked },
                        &mut log,
                        &table,
                        controller_index,
                    )
                    .map(|()| "resumed".to_owned())
                }
                command::SWITCH_CONTROLLER => switch_controller(
                    &mut dep,
                    &mut running,
                    machine.state(),
                    controller_index,
                    req.controller,
                )
                .inspect(|_| controller_index = req.controller),
                command::START => take(
                    &mut machine,
                    Event::StartRequest,
                    &mut log,
                    &table,
                    controller_index,
                )
                .map(|()| "the run starts".to_owned()),
                c => Err(Refusal(format!("unknown command {c}"))),
            };
            let (accepted, text) = match answer {
                Ok(t) => (true, t),
                Err(Refusal(t)) => (false, t),
            };
            log.say(&format!(
                "request {}: {}",
                if accepted { "accepted" } else { "refused" },
                text
            ));
            let _ = request.send_copy(ControlResponse {
                accepted,
                safety_state: machine.state(),
                text: text_field(&text),
            });
        }
        if machine.state() == safety::DONE && !completed {
            break Ending::Stopped;
        }
        if let Some(f) = failed {
            let _ = take(
                &mut machine,
                Event::Failed(f.clone()),
                &mut log,
                &table,
                controller_index,
            );
            break Ending::Failed(f);
        }
        if completed {
            let _ = take(
                &mut machine,
                Event::Completed { cycles: dep.cycles },
                &mut log,
                &table,
                controller_index,
            );
            break Ending::Completed;
        }
        while let Ok(Some(w)) = weights_in.receive() {
            **kept_weights.get_or_insert_with(|| Box::new(AdaptiveWeights::empty())) = *w;
        }
        if now.saturating_sub(last_status) >= 100_000_000 {
            last_status = now;
            if let Some(w) = &kept_weights {
                let _ = weights_out.send_copy(**w);
            }
            publish_status(
                &status,
                &latch,
                &table,
                machine.state(),
                machine.reason(),
                controller_index,
                log.seq,
            );
        }
    };

    // stop in reverse start order, in two waves: the control processes first, then the first
    // process (the robot's side, the simulated robot), so that it sees what a real robot would:
    // the commands stopping, its drivers' watchdogs cutting; the last heartbeats carry the
    // final figures
    let stop_timeout = Duration::from_millis(dep.system.stop_timeout_ms);
    let waves: [Vec<usize>; 2] = [(1..running.len()).rev().collect(), vec![0]];
    for wave in waves {
        for &i in &wave {
            if let Some(r) = running.get(i) {
                signal(r, Signal::SIGTERM);
            }
        }
        let stopping = Instant::now();
        loop {
            let now = monotonic_ns();
            while let Ok(Some(b)) = beats.receive() {
                table.on_heartbeat(&b, now);
            }
            let mut left = 0;
            for &i in &wave {
                let Some(r) = running.get_mut(i) else {
                    continue;
                };
                if r.done.is_none() {
                    if let Ok(Some(status)) = r.child.try_wait() {
                        r.done = Some(status);
                        table.on_exit(&r.name, describe(status));
                    } else {
                        left += 1;
                    }
                }
            }
            if left == 0 {
                break;
            }
            if stopping.elapsed() > stop_timeout {
                for &i in &wave {
                    let Some(r) = running.get_mut(i) else {
                        continue;
                    };
                    if r.done.is_none() {
                        eprintln!(
                            "supervisor: {} did not stop within {} ms: killed",
                            r.name,
                            stop_timeout.as_millis()
                        );
                        signal(r, Signal::SIGKILL);
                        if let Ok(status) = r.child.wait() {
                            r.done = Some(status);
                            table.on_exit(&r.name, describe(status));
                        }
                    }
                }
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    drop(beats);
    drop(log);
    drop(status);
    drop(control);
    drop((weights_in, weights_out));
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
        print!("{}", table.render(wall_s));
    }
    let report = serde_json::json!({
        "deployment": dep.file,
        "prefix": prefix,
        "robot": dep.system.robot,
        "model": dep.system.model,
        "gains": dep.system.gains,
        "trajectory": dep.system.trajectory,
        "controller": dep.system.controller,
        "mode": dep.system.mode,
        "bus": dep.system.bus,
        "cycles": dep.cycles,
        "wall_s": wall_s,
        "ending": format!("{ending:?}"),
        "cleaned_after_stop": census.removed,
        "leftover_files": leftovers,
        "processes": table.rows(),
    });
    let path = dep.out.join("processes.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| path.display().to_string())?;
    if !leftovers.is_empty() {
        eprintln!(
            "supervisor: warning: left in /dev/shm: {}",
            leftovers.join(", ")
        );
    }
    runtime::remove_management_file_if_alone(&prefix);
    Ok(ending)
}
