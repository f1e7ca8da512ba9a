//! `anthrob ctl`: the operator's requests to a running system's supervisor, and its status.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use runtime::control::Commander;
use shared_types::{Command, ControlRequest, ControllerKind, SUPERVISOR_STATUS, field_text};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The system's prefix (as given to the supervisor).
    #[arg(long, default_value_t = runtime::user::default_prefix(), global = true, value_parser = runtime::args::prefix)]
    prefix: String,
    /// How long to wait for the supervisor's answer or status (ms).
    #[arg(long, default_value_t = 2000, global = true)]
    timeout_ms: u64,
    #[command(subcommand)]
    request: Request,
}

#[derive(Debug, clap::Subcommand)]
enum Request {
    /// Start the run of a system that waits for it (`supervisor --wait-for-start`).
    Start,
    /// End the run: the supervisor stops every process in order.
    Stop,
    /// Safe stop: every muscle node passive, the drivers at their pretension; the processes
    /// keep running.
    SafeStop,
    /// Resume after a safe stop (refused while a process is silent or in alarm, with why).
    Resume,
    /// Switch the high-level controller of the running system.
    Switch {
        /// dsc, ad-jf, ad-mf, ad-jfmf (or cfc).
        #[arg(value_parser = runtime::args::controller)]
        controller: ControllerKind,
    },
    /// The supervisor's status: the safety state and why, the controller, each process.
    Status,
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let timeout = Duration::from_millis(args.timeout_ms);
    let name = format!("tool-ctl-{}", std::process::id());
    let request = match args.request {
        Request::Status => return status(&args.prefix, &name, timeout),
        Request::Start => ControlRequest::new(Command::Start, None),
        Request::Stop => ControlRequest::new(Command::Stop, None),
        Request::SafeStop => ControlRequest::new(Command::SafeStop, None),
        Request::Resume => ControlRequest::new(Command::Resume, None),
        Request::Switch { controller } => {
            ControlRequest::new(Command::SwitchController, Some(controller))
        }
    };
    let sent = Commander::new(&args.prefix, &name).and_then(|c| c.send(request, timeout, || {}));
    let r = match sent {
        Ok(r) => r,
        // the request port may be full (its client slots held by other processes): a safe
        // stop has a path that needs none
        Err(e) if matches!(args.request, Request::SafeStop) => {
            return by_signal(&args.prefix, &name, &e, timeout);
        }
        Err(e) => return Err(e.into()),
    };
    println!(
        "{}: {} (system {})",
        if r.accepted { "accepted" } else { "refused" },
        field_text(&r.text),
        r.safety_state().map_or("unknown", |s| s.name())
    );
    Ok(if r.accepted {
        ExitCode::SUCCESS
    } else {
        exit_status::ExitStatus::Failed.into()
    })
}

/// A safe stop by signal to the supervisor the system's cycle latch names (the request port
/// could not carry it: `why`), confirmed by its status within `timeout`.
fn by_signal(
    prefix: &str,
    name: &str,
    why: &runtime::control::CommandError,
    timeout: Duration,
) -> anyhow::Result<ExitCode> {
    let latch = runtime::CycleLatch::attach(prefix)
        .map_err(|e| anyhow::anyhow!("{why}; no safe stop by signal either: {e}"))?;
    let Some(pid) = latch.supervisor_pid() else {
        anyhow::bail!(
            "{why}; no safe stop by signal either: no supervisor created system `{prefix}`'s latch"
        );
    };
    runtime::safe_stop::send(pid).map_err(|e| {
        anyhow::anyhow!("{why}; the safe stop by signal to the supervisor (pid {pid}) failed: {e}")
    })?;
    eprintln!("anthrob: {why}: a safe stop sent by signal to the supervisor (pid {pid})");
    let rt = runtime::Runtime::new(name, prefix)?;
    let mut statuses = rt.subscriber_with_senders(SUPERVISOR_STATUS)?;
    let end = Instant::now() + timeout;
    loop {
        while let Some((s, sender)) = statuses.receive()? {
            if sender.is(pid) && s.safety_state() == Ok(shared_types::SafetyState::SafeStop) {
                println!("accepted: safe stop by signal (system safe-stop)");
                return Ok(ExitCode::SUCCESS);
            }
        }
        if Instant::now() >= end {
            anyhow::bail!(
                "the supervisor (pid {pid}) was sent a safe stop by signal, and its status did not say safe-stop within {} ms",
                timeout.as_millis()
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Prints the first status the supervisor publishes within `timeout`.
fn status(prefix: &str, name: &str, timeout: Duration) -> anyhow::Result<ExitCode> {
    let rt = runtime::Runtime::new(name, prefix)?;
    let statuses = rt.subscriber(SUPERVISOR_STATUS)?;
    let end = Instant::now() + timeout;
    let s = loop {
        if let Some(s) = statuses.receive()? {
            break *s.payload();
        }
        if Instant::now() >= end {
            anyhow::bail!(
                "no status from a supervisor of system `{prefix}` within {} ms (is it running, \
                 with this --prefix?)",
                timeout.as_millis()
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    println!(
        "system {}: {} ({}); controller {}",
        prefix,
        s.safety_state().map_or("unknown", |s| s.name()),
        s.reason(),
        s.controller().map_or("unknown", |c| c.name())
    );
    println!(
        "  {:<16} {:>8} {:<11} {:>8} {:>14}",
        "process", "pid", "state", "restarts", "heartbeat age"
    );
    for p in s.processes() {
        println!(
            "  {:<16} {:>8} {:<11} {:>8} {:>14}",
            p.name(),
            p.pid,
            p.state().map_or("unknown", |s| s.name()),
            p.restarts,
            if p.heartbeat_age_ms == u32::MAX {
                "-".to_owned()
            } else {
                format!("{} ms", p.heartbeat_age_ms)
            }
        );
    }
    Ok(ExitCode::SUCCESS)
}
